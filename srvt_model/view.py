"""srvt-view: an episode (and optionally what a policy makes of it) in rerun, saved as a .rrd file.

    srvt-view demos/Lift_seed000000.mcap --out lift.rrd
    srvt-view demos/Lift_seed000000.mcap --policy.path CKPT --out lift_policy.rrd
    rerun lift.rrd                                   # open it where a display is available

Logged on the ``step`` and ``time`` timelines:

* ``world/cameras/C``: each camera's pose (camera-to-world, OpenCV axes), pinhole, RGB and depth;
* ``world/points``: the fused point cloud of the step's cameras (cropped to the scene bounds);
* ``world/eef``: the gripper pose, ``robot/gripper_width`` and ``robot/gripper_closed`` scalars;
* ``world/key_poses`` and ``world/expert_waypoints`` (static) with a text log entry at each;
* with ``--policy.path``, at every step that has all the policy's cameras (key poses only with
  ``--policy-at keyposes``): ``policy/views/V/rgb`` the rendered virtual views, ``policy/views/V/heatmap``
  the translation heatmap of each view (last stage), and ``world/policy/predicted`` the predicted
  gripper pose (``world/policy/next_key_pose``: the episode's next key pose, for comparison).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
import rerun as rr
import torch

from srvt_data.episode import EpisodeInfo, KeyPose, Step
from srvt_data.geometry import depth_in_metres
from srvt_data.mcap_io import EpisodeFormatError, EpisodeReader
from srvt_model.checkpoint import load_policy
from srvt_model.live import batch_from_step
from srvt_model.pointcloud import DEFAULT_BOUNDS, SceneBounds, crop_to_bounds, fuse_cameras


# --- episode content ------------------------------------------------------------------------------
def step_cloud(step: Step, info: EpisodeInfo, bounds: SceneBounds | None, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Fused world cloud of a step's cameras: points (N, 3) m and colours (N, 3) in [0, 1]."""
    frames = []
    for cam, frame in step.cameras.items():
        cam_info = info.cameras[cam]
        if frame.rgb is None or frame.depth is None:
            continue
        extrinsic = cam_info.extrinsic if cam_info.extrinsic is not None else frame.extrinsic
        frames.append((frame.rgb, depth_in_metres(frame.depth, cam_info.depth_scale), cam_info.K, extrinsic.matrix()))
    if not frames:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    points, colors = fuse_cameras(frames)
    if bounds is not None:
        points, colors = crop_to_bounds(points, colors, bounds)
    if len(points) > max_points:
        keep = np.random.default_rng(0).choice(len(points), max_points, replace=False)
        points, colors = points[keep], colors[keep]
    return points, colors


def log_pose(rec, path: str, translation: np.ndarray, quat_xyzw: np.ndarray, axis_length: float = 0.08) -> None:
    rec.log(path, rr.Transform3D(translation=translation, quaternion=rr.Quaternion(xyzw=quat_xyzw)),
            rr.TransformAxes3D(axis_length))


def log_static(rec, info: EpisodeInfo, key_poses: list[KeyPose], waypoints: list[KeyPose], poses: dict[int, Step]) -> None:
    """Camera intrinsics, fixed extrinsics and key-pose markers (timeless)."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for cam, ci in info.cameras.items():
        rec.log(f"world/cameras/{cam}", rr.Pinhole(image_from_camera=ci.K, resolution=[ci.width, ci.height],
                                                   camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1),
                static=True)
        if ci.extrinsic is not None:
            rec.log(f"world/cameras/{cam}", rr.Transform3D(translation=ci.extrinsic.translation,
                                                           quaternion=rr.Quaternion(xyzw=ci.extrinsic.rotation)),
                    static=True)
    for name, marks, colour in (("key_poses", key_poses, (255, 200, 0)), ("expert_waypoints", waypoints, (0, 200, 255))):
        marks = [k for k in marks if k.index in poses]
        if marks:
            rec.log(f"world/{name}", rr.Points3D([poses[k.index].eef_pose.translation for k in marks], radii=0.008,
                                                 colors=colour, labels=[f"{k.index}: {k.reason or k.method}" for k in marks]),
                    static=True)


def log_step(rec, step: Step, info: EpisodeInfo, bounds: SceneBounds | None, max_points: int) -> None:
    log_pose(rec, "world/eef", step.eef_pose.translation, step.eef_pose.rotation)
    rec.log("robot/gripper_width", rr.Scalars(step.gripper_width))
    rec.log("robot/gripper_closed", rr.Scalars(float(step.gripper_closed)))
    for cam, frame in step.cameras.items():
        entity = f"world/cameras/{cam}"
        if frame.extrinsic is not None:  # a moving camera
            rec.log(entity, rr.Transform3D(translation=frame.extrinsic.translation,
                                           quaternion=rr.Quaternion(xyzw=frame.extrinsic.rotation)))
        if frame.rgb is not None:
            rec.log(f"{entity}/rgb", rr.Image(frame.rgb))
        if frame.depth is not None:
            rec.log(f"{entity}/depth", rr.DepthImage(depth_in_metres(frame.depth, info.cameras[cam].depth_scale), meter=1.0))
    if step.cameras:
        points, colors = step_cloud(step, info, bounds, max_points)
        rec.log("world/points", rr.Points3D(points, colors=colors, radii=0.003))


# --- policy internals -----------------------------------------------------------------------------
def policy_views(policy, batch: dict) -> dict[str, np.ndarray]:
    """What S-RVT sees and predicts for one observation batch (B = 1).

    Returns ``views`` (V, S, S, 3) uint8 rendered virtual views, ``heatmaps`` (V, H, W) float
    probabilities of the last stage, ``view_names`` and ``action`` (8,) the predicted key pose.
    """
    net = policy.net
    with torch.no_grad():
        points, colors, mask = policy._cloud(batch)
        text, text_valid = policy._instructions(batch, points.shape[0])
        occluder = net.occluders(points, colors, mask) if net.config.spr else None
        images = net.renderer.render(net.bounds.to_cube(points), colors, net._view_masks(mask.bool(), occluder))
        out = net.forward(points, colors, mask, text, text_valid, occluder=occluder)
        action = policy.select_action(batch)[0]
    heat = out.heat_logits[-1][0]
    prob = torch.sigmoid(heat) if net.config.focal else torch.softmax(heat.flatten(1), -1).view_as(heat)
    rgb = ((images[0, :, 3:6].permute(0, 2, 3, 1) + 1.0) * 127.5).clamp(0, 255).to(torch.uint8)
    return {"views": rgb.numpy(), "heatmaps": prob.numpy(), "view_names": list(net.config.views),
            "action": action.numpy()}


def heat_image(prob: np.ndarray) -> np.ndarray:
    """(H, W) probabilities -> (H, W) uint8 scaled to the map's own maximum."""
    top = float(prob.max())
    return (255.0 * prob / top).astype(np.uint8) if top > 0 else np.zeros(prob.shape, np.uint8)


def log_policy(rec, policy, step: Step, info: EpisodeInfo, next_key: Step | None) -> None:
    batch = batch_from_step(step, info, policy.config.camera_names(), policy.config.depth_unit)
    seen = policy_views(policy, batch)
    for name, view, prob in zip(seen["view_names"], seen["views"], seen["heatmaps"]):
        rec.log(f"policy/views/{name}/rgb", rr.Image(view))
        rec.log(f"policy/views/{name}/heatmap", rr.Image(heat_image(prob)))
    action = seen["action"]
    log_pose(rec, "world/policy/predicted", action[:3], action[3:7], axis_length=0.12)
    rec.log("world/policy/predicted/closed", rr.Scalars(float(action[7])))
    if next_key is not None:
        log_pose(rec, "world/policy/next_key_pose", next_key.eef_pose.translation, next_key.eef_pose.rotation,
                 axis_length=0.12)


# --- the command ----------------------------------------------------------------------------------
def view_episode(path: Path, out: Path, policy=None, policy_at: str = "all", max_points: int = 20000,
                 crop: bool = True) -> Path:
    """Log an episode (and a policy's view of it) into ``out`` (.rrd, written atomically)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    with EpisodeReader(path) as reader:
        info, key_poses, waypoints = reader.info, reader.key_poses, reader.expert_waypoints
        if policy is not None:
            missing = [c for c in policy.config.camera_names() if c not in info.cameras]
            if missing:
                raise ValueError(f"{path}: the policy needs cameras {missing}, the episode has {sorted(info.cameras)}")
        bounds = None if not crop else SceneBounds(tuple(policy.config.bounds) if policy is not None else DEFAULT_BOUNDS)
        rec = rr.RecordingStream("srvt-view", recording_id=info.meta.id or Path(path).stem)
        rec.save(tmp)
        try:
            states = {s.index: s for s in reader.iter_steps(images=False)}  # robot state of every step
            log_static(rec, info, key_poses, waypoints, states)
            if len(states) > 1:
                trajectory = [s.eef_pose.translation for s in states.values()]
                rec.log("world/eef_trajectory", rr.LineStrips3D([trajectory], radii=0.002), static=True)
            events: dict[int, list[str]] = {}
            for k in key_poses + waypoints:
                events.setdefault(k.index, []).append(f"{k.method} key pose: {k.reason}")
            marked = sorted(events)
            for step in reader.iter_steps(images=True):
                rec.set_time("step", sequence=step.index)
                rec.set_time("time", duration=step.time_ns * 1e-9)
                log_step(rec, step, info, bounds, max_points)
                for text in events.get(step.index, []):
                    rec.log("events", rr.TextLog(text))
                wanted = policy is not None and (policy_at == "all" or step.index in events)
                if wanted and all(c in step.cameras for c in policy.config.camera_names()):
                    later = [i for i in marked if i > step.index]
                    log_policy(rec, policy, step, info, states[later[0]] if later else None)
        except BaseException:
            rec.disconnect()
            tmp.unlink(missing_ok=True)
            raise
        rec.flush()
        rec.disconnect()
    os.replace(tmp, out)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="srvt-view", description=__doc__.split("\n\n")[0])
    ap.add_argument("episode", type=Path, help="episode .mcap")
    ap.add_argument("--out", type=Path, default=None, help="output .rrd (default: EPISODE.rrd beside the episode)")
    ap.add_argument("--policy.path", dest="policy_path", default=None, help="checkpoint to visualise on the episode")
    ap.add_argument("--policy-at", choices=("all", "keyposes"), default="all",
                    help="run the policy at every step with its cameras, or only at key poses")
    ap.add_argument("--max-points", type=int, default=20000, help="points logged per fused cloud")
    ap.add_argument("--full-cloud", action="store_true", help="do not crop the cloud to the scene bounds")
    args = ap.parse_args(argv)
    out = args.out or args.episode.with_suffix(".rrd")
    try:
        policy = None
        if args.policy_path is not None:
            policy = load_policy(args.policy_path)
        view_episode(args.episode, out, policy, args.policy_at, args.max_points, crop=not args.full_cloud)
    except (FileNotFoundError, ValueError, EpisodeFormatError) as exc:
        print(f"srvt-view: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
