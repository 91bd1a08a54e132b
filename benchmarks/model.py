"""S-RVT model costs, measured in one run:
1. renderer throughput (4 views, 224 px, 60k points) of the torch S-PR z-buffer against a plain
   NumPy z-buffer reference (same splat rule, results compared pixel for pixel);
2. occlusion-filter cost per frame;
3. forward + backward time per sample and parameter count for the CPU config and the paper config
   (dim 512, 8 layers, 224 px, sr 4).

    .venv/bin/python benchmarks/model.py [--threads 1] [--repeats 3] [--device cpu]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch

from srvt_model.network import SRVTModelConfig, SRVTNetwork
from srvt_model.occlusion import occluder_mask
from srvt_model.pointcloud import DEFAULT_BOUNDS
from srvt_model.renderer import VIEW_SETS, PointRenderer, RendererConfig, numpy_zbuffer
from srvt_model.synthetic import BoxScenes


def _best_time(fn, repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def renderer_benchmark(points: int, size: int, repeats: int, device: str) -> None:
    g = torch.Generator().manual_seed(0)
    cube = torch.rand(1, points, 3, generator=g) * 2 - 1
    colors = torch.rand(1, points, 3, generator=g)
    mask = torch.ones(1, points, dtype=torch.bool)
    renderer = PointRenderer(RendererConfig(VIEW_SETS[4], size, 1.34))
    c, col, m = cube.to(device), colors.to(device), mask.to(device)

    def torch_zbuffer():
        out = renderer.zbuffer(c, m)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return out

    def torch_render():
        out = renderer.render(c, col, m)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return out

    uv, depth = renderer.views.project(cube[0])
    uv_np, depth_np = uv.numpy(), depth.numpy()

    def numpy_ref():
        return [numpy_zbuffer(uv_np[:, v], depth_np[:, v], size, 1.34) for v in range(4)]

    t_torch, t_render, t_np = (_best_time(torch_zbuffer, repeats), _best_time(torch_render, repeats),
                               _best_time(numpy_ref, repeats))
    same = all(np.array_equal(a, b) for a, b in zip(torch_zbuffer()[0][0].cpu().numpy(), numpy_ref()))
    print(f"renderer, {points} points, 4 views of {size} px, splat 1.34 px ({device}):")
    print(f"  torch z-buffer   {t_torch * 1000:8.1f} ms/frame  {1 / t_torch:7.1f} frames/s")
    print(f"  torch 10-channel {t_render * 1000:8.1f} ms/frame  {1 / t_render:7.1f} frames/s")
    print(f"  NumPy z-buffer   {t_np * 1000:8.1f} ms/frame  {1 / t_np:7.1f} frames/s")
    print(f"  speed-up torch/NumPy z-buffer: {t_np / t_torch:.2f}x; identical visible points: {same}")


def occlusion_benchmark(repeats: int) -> None:
    scenes = BoxScenes(bounds=DEFAULT_BOUNDS, table_z=0.8, table_points=54000, points_per_box=2000)
    points, colors, *_ = scenes.sample(1, np.random.default_rng(0))
    p, c = points[0].numpy(), colors[0].numpy()
    t = _best_time(lambda: occluder_mask(p, c), repeats)
    print(f"occlusion filter (voxel 1 cm, DBSCAN + RANSAC, open3d), {len(p)} points: {t * 1000:.0f} ms/frame")


def model_benchmark(name: str, cfg: SRVTModelConfig, batch: int, repeats: int, device: str, points: int) -> None:
    torch.manual_seed(0)
    net = SRVTNetwork(cfg).to(device)
    scenes = BoxScenes(bounds=cfg.bounds, table_z=cfg.bounds[2] + 0.05, table_points=points - 3 * (points // 20),
                       points_per_box=points // 20)
    pts, cols, mask, texts, pos, quat, grip = scenes.sample(batch, np.random.default_rng(0))
    pts, cols, mask, pos, quat, grip = (x.to(device) for x in (pts, cols, mask, pos, quat, grip))
    ids, valid = net.encode_instructions(texts)
    occ = net.occluders(pts, cols, mask) if cfg.spr else None

    def step():
        net.zero_grad(set_to_none=True)
        total, _ = net.loss(net(pts, cols, mask, ids, valid, target_pos=pos, occluder=occ), pos, quat, grip)
        total.backward()
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    t = _best_time(step, repeats)
    mvt = sum(_count(s) for s in net.stages)
    print(f"{name}: {_count(net) / 1e6:.2f} M parameters ({mvt / 1e6:.2f} M S-MVT, {_count(net.text_encoder) / 1e6:.2f} M text), "
          f"forward+backward {t / batch * 1000:.0f} ms/sample (batch {batch}, {points} points, {device}); "
          f"views {cfg.num_views} x {cfg.image_size} px, heatmaps {cfg.heatmap_size} px, dim {cfg.dim}, depth {cfg.depth}; "
          f"process peak RSS so far {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.1f} GiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--points", type=int, default=60000)
    ap.add_argument("--paper-batch", type=int, default=1)
    ap.add_argument("--skip-paper", action="store_true", help="skip the paper config (slow on a CPU)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    renderer_benchmark(args.points, 224, args.repeats, args.device)
    occlusion_benchmark(args.repeats)
    model_benchmark("CPU config", SRVTModelConfig.cpu_small(bounds=DEFAULT_BOUNDS), 8, args.repeats, args.device, 4000)
    if not args.skip_paper:
        model_benchmark("paper config", SRVTModelConfig.paper(), args.paper_batch, max(1, args.repeats - 2),
                        args.device, args.points)


if __name__ == "__main__":
    main()
