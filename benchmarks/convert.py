"""srvt-convert lerobot throughput against bare LeRobotDataset writing of the same frames.

One run: our converter (reading the MCAP episodes, building frames, writing the dataset) against
``LeRobotDataset.create`` + ``add_frame`` + ``save_episode`` + ``finalize`` fed with the very same
frames already in memory; then the speed-up of 2 worker shards + aggregation over 1.
Target: ratio >= 0.9.

    .venv/bin/python benchmarks/convert.py [--episodes 8] [--steps 60] [--size 64]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--size", type=int, default=64)
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="srvt-bench-convert-"))
    os.environ.setdefault("HF_HOME", str(tmp / "hf"))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from converters.lerobot import ExportConfig, build_features, convert, episode_frames, reference_info
    from srvt_data.mcap_io import write_episode
    from srvt_data.sample import make_sample_episode

    files = [write_episode(tmp / "eps" / f"ep{i:03d}.mcap", make_sample_episode(steps=args.steps, image_size=args.size, seed=i))
             for i in range(args.episodes)]
    cfg = dict(repo_id="bench/convert", samples="all", action_mode="step")
    # warm-up: lerobot imports parts of torch lazily on the first save_episode (seconds)
    convert(files[:1], ExportConfig(root=tmp / "warmup", **cfg), progress=False)

    t = time.perf_counter()
    convert(files, ExportConfig(root=tmp / "ours", **cfg), progress=False)
    t_ours = time.perf_counter() - t

    ref_cfg = ExportConfig(root=tmp / "bare", **cfg)
    ref = reference_info(files, ref_cfg)
    frames = [list(episode_frames(f, ref_cfg, ref)) for f in files]
    n = sum(map(len, frames))
    t = time.perf_counter()
    ds = LeRobotDataset.create("bench/bare", fps=int(ref.meta.fps), features=build_features(ref, ref_cfg),
                               root=tmp / "bare", use_videos=False)
    for episode in frames:
        for frame in episode:
            ds.add_frame(dict(frame))
        ds.save_episode()
    ds.finalize()
    t_bare = time.perf_counter() - t

    t = time.perf_counter()
    convert(files, ExportConfig(root=tmp / "ours2", workers=2, **cfg), progress=False)
    t_two = time.perf_counter() - t

    print(f"{args.episodes} episodes x {args.steps} steps, 2 RGB-D cameras {args.size}x{args.size}, {n} frames, lossless images")
    print(f"ours (MCAP -> dataset)       {n / t_ours:7.1f} frames/s")
    print(f"bare add_frame/save_episode  {n / t_bare:7.1f} frames/s (frames already in memory)")
    print(f"ratio ours/bare              {t_bare / t_ours:7.2f}   (target >= 0.9)")
    print(f"2 workers                    {n / t_two:7.1f} frames/s, speed-up {t_ours / t_two:.2f}x over 1 worker")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
