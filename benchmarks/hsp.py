"""HSP vs the dense argmax: peak memory of each and their agreement, measured in one run.

Each method runs in its own fresh subprocess on the same heatmaps; its memory is the growth of
the process's peak resident set size (ru_maxrss) during the call. Agreement is checked on random
unimodal heatmaps at equal effective resolution (the lattice = the heatmap resolution).

    .venv/bin/python benchmarks/hsp.py [--res 224] [--views 4] [--trials 10]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import torch


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB


def _child(method: str, res: int, views: int, seed: int) -> None:
    from srvt_model.hsp import dense_argmax, hierarchical_argmax
    from srvt_model.renderer import VIEW_SETS, OrthographicViews
    from srvt_model.synthetic import unimodal_heatmaps

    torch.set_num_threads(1)
    v = OrthographicViews(VIEW_SETS[views], res)
    hm = unimodal_heatmaps(v, res, 1, torch.Generator().manual_seed(seed))
    fn = dense_argmax if method == "dense" else hierarchical_argmax
    fn(hm[:, :, :8, :8].contiguous(), OrthographicViews(VIEW_SETS[views], 8))  # warm up kernels
    before = _peak_rss_bytes()
    start = time.perf_counter()
    point = fn(hm, v)
    seconds = time.perf_counter() - start
    print(json.dumps({"extra_bytes": _peak_rss_bytes() - before, "seconds": seconds, "point": point[0].tolist()}))


def _run(method: str, res: int, views: int, seed: int) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", method, "--res", str(res), "--views", str(views),
                          "--seed", str(seed)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=224, help="heatmap resolution = lattice cells per axis")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--trials", type=int, default=5, help="memory-measured trials (dense at res^3 each)")
    ap.add_argument("--agreement-trials", type=int, default=200, help="extra in-process trials at --agreement-res")
    ap.add_argument("--agreement-res", type=int, default=64)
    ap.add_argument("--sr-res", type=int, default=896, help="also run HSP alone at the paper's sr 4 x 224 (0: skip)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--child", choices=["dense", "hsp"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child, args.res, args.views, args.seed)
        return

    from srvt_model.hsp import dense_argmax, hierarchical_argmax, hsp_num_points
    from srvt_model.renderer import VIEW_SETS, OrthographicViews
    from srvt_model.synthetic import unimodal_heatmaps

    print(f"res {args.res}^3 lattice, {args.views} views, one heatmap set per trial")
    agree, dense_mem, hsp_mem, dense_t, hsp_t = 0, [], [], [], []
    for t in range(args.trials):
        d, h = _run("dense", args.res, args.views, args.seed + t), _run("hsp", args.res, args.views, args.seed + t)
        agree += d["point"] == h["point"]
        dense_mem.append(d["extra_bytes"])
        hsp_mem.append(h["extra_bytes"])
        dense_t.append(d["seconds"])
        hsp_t.append(h["seconds"])
    dm, hm_ = max(dense_mem), max(hsp_mem)
    print(f"dense: peak extra memory {dm / 2**20:8.1f} MiB, {sum(dense_t) / len(dense_t):.3f} s, {args.res**3} points")
    print(f"HSP  : peak extra memory {hm_ / 2**20:8.1f} MiB, {sum(hsp_t) / len(hsp_t):.3f} s, {hsp_num_points(args.res)} points")
    print(f"memory ratio HSP/dense: {hm_ / max(dm, 1):.4%} (target <= 2%), points ratio {hsp_num_points(args.res) / args.res**3:.4%}")
    print(f"agreement at res {args.res}: {agree}/{args.trials}")
    if args.sr_res:
        big = _run("hsp", args.sr_res, args.views, args.seed)
        print(f"HSP at res {args.sr_res}: peak extra memory {big['extra_bytes'] / 2**20:.1f} MiB, {big['seconds']:.3f} s, "
              f"{hsp_num_points(args.sr_res)} points; dense would score {args.sr_res**3} points "
              f"(~{dm * (args.sr_res / args.res) ** 3 / 2**30:.0f} GiB extrapolated)")
    g = torch.Generator().manual_seed(args.seed)
    torch.set_num_threads(1)
    ok = 0
    for _ in range(args.agreement_trials):
        views = OrthographicViews(VIEW_SETS[args.views], args.agreement_res)
        hm = unimodal_heatmaps(views, args.agreement_res, 1, g)
        ok += bool(torch.equal(dense_argmax(hm, views), hierarchical_argmax(hm, views)))
    print(f"agreement at res {args.agreement_res}: {ok}/{args.agreement_trials}")


if __name__ == "__main__":
    main()
