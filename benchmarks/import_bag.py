"""Bag import throughput against reading and deserialising the same bag with rosbags alone.

One run, same machine, same bag: a synthetic RealSense-like recording (``converters.synthetic_bag``:
one camera, raw ``Image`` rgb8 + aligned 16UC1 depth, CameraInfo, JointState and /tf at twice the
camera rate, gripper, instruction), written in the chosen storage.

* baseline: ``rosbags.highlevel.AnyReader`` opening the bag and deserialising every message.
* ours: ``converters.rosbag.import_bags`` (one streaming pass: sync, frame assignment, image decode,
  episode writing through EpisodeWriter on a background thread with the chosen compression, atomic
  commit).
* for reference, the floor set by the output: ``write_episode`` of the imported episode, already in
  memory (EpisodeWriter alone: serialising, chunking, CRCs, compression, the file write).

Frames are camera frames (one RGB + one depth image); the best of ``--repeats`` runs each,
interleaved so that load spikes hit both alike. Target: ratio (ours / baseline) >= 0.5.

    .venv/bin/python benchmarks/import_bag.py [--frames 150] [--size 480x640] [--storage mcap] [--compression lz4]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from converters.mapping import mapping_from_dict
from converters.rosbag import import_bags
from converters.synthetic_bag import write_synthetic_bag
from srvt_data.mcap_io import read_episode, write_episode

MAPPING = {
    "world_frame": "world",
    "base_frame": "base",
    "cameras": {"front": {"image": "/front/color/image_raw", "depth": "/front/depth/image_raw",
                          "camera_info": "/front/color/camera_info"}},
    "joints": {"topic": "/joint_states"},
    "eef": {"frame": "tool0"},
    "gripper": {"topic": "/gripper/width", "field": "data", "close_below": 0.02, "open_above": 0.05},
    "instruction": {"topic": "/instruction"},
    "sync": {"reference": "/front/color/image_raw", "tolerance": 0.01},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--size", default="480x640", help="HEIGHTxWIDTH")
    ap.add_argument("--storage", default="mcap", choices=("ros1", "sqlite3", "mcap", "bare-mcap"))
    ap.add_argument("--compression", default="lz4", choices=("none", "lz4", "zstd"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    h, w = (int(x) for x in args.size.lower().split("x"))

    tmp = Path(tempfile.mkdtemp(prefix="srvt-bench-bag-"))
    try:
        bag = tmp / {"ros1": "bench.bag", "bare-mcap": "bench.mcap"}.get(args.storage, "bench")
        write_synthetic_bag(bag, args.storage, frames=args.frames, size=(h, w), fps=30.0, cameras=("front",))
        mapping = mapping_from_dict(MAPPING)
        store = get_typestore(Stores.ROS1_NOETIC if args.storage == "ros1" else Stores.ROS2_HUMBLE)

        def baseline() -> None:
            with AnyReader([bag], default_typestore=store) as reader:
                for conn, _, raw in reader.messages():
                    reader.deserialize(raw, conn.msgtype)

        frames = {}

        def ours() -> None:
            report = import_bags([bag], mapping, tmp / "out", compression=args.compression)[0]
            frames["n"] = report.episodes[0].frames["front"]

        best = [float("inf"), float("inf")]
        for _ in range(args.repeats):
            for i, fn in enumerate((baseline, ours)):
                shutil.rmtree(tmp / "out", ignore_errors=True)  # outside the timed region
                t = time.perf_counter()
                fn()
                best[i] = min(best[i], time.perf_counter() - t)
        assert frames["n"] == args.frames, f"imported {frames['n']} of {args.frames} frames"
        episode = read_episode(next((tmp / "out").glob("*.mcap")))
        writer_only = float("inf")
        for _ in range(args.repeats):
            (tmp / "copy.mcap").unlink(missing_ok=True)
            t = time.perf_counter()
            write_episode(tmp / "copy.mcap", episode, compression=args.compression)
            writer_only = min(writer_only, time.perf_counter() - t)
        del episode
        size_mb = sum(p.stat().st_size for p in ([bag] if bag.is_file() else bag.iterdir())) / 1e6
        base_fps, our_fps = args.frames / best[0], args.frames / best[1]
        print(f"bag: {args.storage}, {args.frames} frames of {w}x{h} rgb8 + 16UC1 depth, {size_mb:.0f} MB; "
              f"episode compression {args.compression}; best of {args.repeats}")
        print(f"rosbags read + deserialise : {base_fps:8.1f} frames/s  ({best[0]:.2f} s)")
        print(f"srvt import (bag -> episode): {our_fps:8.1f} frames/s  ({best[1]:.2f} s)")
        print(f"EpisodeWriter alone (floor) : {args.frames / writer_only:8.1f} frames/s  ({writer_only:.2f} s)")
        ratio = our_fps / base_fps
        print(f"ratio {ratio:.2f} (target >= 0.5): {'ok' if ratio >= 0.5 else 'BELOW TARGET'}; "
              f"writing the episode alone allows at most {min(1.0, best[0] / writer_only):.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
