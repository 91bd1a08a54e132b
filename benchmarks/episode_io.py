"""Episode writer/reader throughput against the bare `mcap` Writer/reader on the same messages.

One run, same machine, same compression, same chunk size, best of ``--repeats``:

* write: our EpisodeWriter (validation, step-aligned chunks, episode records) against the bare
  ``mcap_protobuf`` Writer writing the very same protobuf messages (built by the same
  ``step_messages`` function in both loops). Also shown, as a floor: the raw ``mcap.Writer``
  copying the already-serialized bytes of our file (no message building at all).
* read: our ``EpisodeReader.iter_steps`` (decode, per-step numpy arrays) against mcap's
  ``iter_decoded_messages`` with the ``mcap_protobuf`` decoder over the same file.

Target: write and read ratios >= 0.8.

    .venv/bin/python benchmarks/episode_io.py [--steps 200] [--size 128] [--compression lz4]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.writer import Writer as ProtobufWriter

from srvt_data.mcap_io import COMPRESSIONS, DEFAULT_CHUNK_BYTES, EpisodeReader, EpisodeWriter, step_messages
from srvt_data.sample import make_sample_episode


def best_times(repeats: int, *fns) -> list[float]:
    """Best wall time of each function, running them interleaved so load spikes hit all alike."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--size", type=int, default=128, help="camera image size (2 RGB-D cameras)")
    ap.add_argument("--compression", default="lz4", choices=sorted(COMPRESSIONS))
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()

    ep = make_sample_episode(steps=args.steps, image_size=args.size)
    tmp = Path(tempfile.mkdtemp(prefix="srvt-bench-io-"))
    ours, bare, raw = tmp / "ours.mcap", tmp / "bare.mcap", tmp / "raw.mcap"

    def write_ours():
        with EpisodeWriter(ours, ep.info, compression=args.compression) as w:
            for s in ep.steps:
                w.write_step(s)
            w.finish(success=True)

    write_ours()
    with open(ours, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        records = list(r.iter_messages(log_time_order=False))

    def write_bare():
        with open(bare, "wb") as f:
            w = ProtobufWriter(f, chunk_size=DEFAULT_CHUNK_BYTES, compression=COMPRESSIONS[args.compression])
            for s in ep.steps:
                for topic, msg, _ in step_messages(ep.info, s):
                    w.write_message(topic, msg, s.time_ns, s.time_ns, s.index)
            w.finish()

    def write_raw():
        with open(raw, "wb") as f:
            w = Writer(f, chunk_size=DEFAULT_CHUNK_BYTES, compression=COMPRESSIONS[args.compression])
            w.start()
            ids = {}
            for s in summary.schemas.values():
                ids[("s", s.id)] = w.register_schema(s.name, s.encoding, s.data)
            for c in summary.channels.values():
                ids[("c", c.id)] = w.register_channel(c.topic, c.message_encoding, ids[("s", c.schema_id)], c.metadata)
            for _, c, m in records:
                w.add_message(ids[("c", c.id)], m.log_time, m.data, m.publish_time, m.sequence)
            w.finish()

    def read_ours():
        with EpisodeReader(ours) as rd:
            for _ in rd.iter_steps():
                pass

    def read_bare():
        with open(ours, "rb") as f:
            for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                pass

    t_wo, t_wb, t_ww = best_times(args.repeats, write_ours, write_bare, write_raw)
    t_ro, t_rb = best_times(args.repeats, read_ours, read_bare)
    mb = ours.stat().st_size / 1e6
    print(f"{args.steps} steps, 2 RGB-D cameras {args.size}x{args.size}, {len(records)} messages, "
          f"{args.compression}, file {mb:.1f} MB (best of {args.repeats})")
    print(f"write  ours {args.steps / t_wo:8.1f} steps/s   bare mcap_protobuf {args.steps / t_wb:8.1f} steps/s   ratio {t_wb / t_wo:.2f}")
    print(f"       (floor: raw mcap.Writer copying pre-serialized bytes {args.steps / t_ww:8.1f} steps/s, ratio {t_ww / t_wo:.2f})")
    print(f"read   ours {args.steps / t_ro:8.1f} steps/s   bare mcap_protobuf {args.steps / t_rb:8.1f} steps/s   ratio {t_rb / t_ro:.2f}")
    print("target: both ratios >= 0.8")


if __name__ == "__main__":
    main()
