"""A small synthetic episode: a reach-grasp-lift motion seen by a fixed and a moving camera.

It needs no simulator, so tests of every room and the set-up check can build real episode files
from it. The scene is a flat table at z = ``TABLE_Z`` seen from above; the images are procedural
but consistent with the intrinsics, extrinsics and depth.
"""

from __future__ import annotations

import numpy as np

from srvt_data.episode import CameraFrame, CameraInfo, Episode, EpisodeInfo, EpisodeMeta, KeyPose, Step, Transform
from srvt_data.geometry import matrix_to_quat_xyzw

TABLE_Z = 0.8
JOINTS = [f"joint{i}" for i in range(1, 8)]


def look_down_extrinsic(position: np.ndarray) -> Transform:
    """Camera-to-world for an optical frame at ``position`` looking straight down (-z world)."""
    # optical axes: x right -> world +x, y down -> world -y, z forward -> world -z
    rot = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    return Transform(position, matrix_to_quat_xyzw(rot))


def pinhole_intrinsics(size: int, fovy_deg: float = 60.0) -> np.ndarray:
    f = 0.5 * size / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])


def render_table(cam_pos: np.ndarray, K: np.ndarray, size: int, cube_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RGB (checker table, red cube footprint) and float32 depth for a downward camera."""
    h = cam_pos[2] - TABLE_Z
    v, u = np.mgrid[0:size, 0:size] + 0.5
    x = cam_pos[0] + (u - K[0, 2]) * h / K[0, 0]
    y = cam_pos[1] - (v - K[1, 2]) * h / K[1, 1]
    checker = ((np.floor(x / 0.05) + np.floor(y / 0.05)) % 2).astype(np.uint8)
    rgb = np.stack([120 + 60 * checker, 100 + 60 * checker, 80 + 40 * checker], axis=-1).astype(np.uint8)
    cube = (np.abs(x - cube_xy[0]) < 0.025) & (np.abs(y - cube_xy[1]) < 0.025)
    rgb[cube] = (200, 30, 30)
    depth = np.full((size, size), h, dtype=np.float32)
    depth[cube] = np.float32(h - 0.05)
    return rgb, depth


def make_sample_episode(steps: int = 40, image_size: int = 64, seed: int = 0, fps: float = 20.0,
                        camera_every: int = 1) -> Episode:
    """Build the synthetic episode (deterministic per ``seed``)."""
    rng = np.random.default_rng(seed)
    cube = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), TABLE_Z + 0.025])
    start = np.array([0.0, 0.0, TABLE_Z + 0.3])
    waypoints = [start, cube + [0, 0, 0.1], cube, cube, cube + [0, 0, 0.2]]
    grip = [False, False, False, True, True]
    n_seg = len(waypoints) - 1
    bounds = np.linspace(0, steps - 1, n_seg + 1).round().astype(int)
    K = pinhole_intrinsics(image_size)
    front = look_down_extrinsic(np.array([0.0, 0.0, TABLE_Z + 0.7]))
    info = EpisodeInfo(
        meta=EpisodeMeta(id=f"sample_{seed:04d}", task="SampleLift", env="synthetic", robot="Panda",
                         controller="OSC_POSE", fps=fps, seed=seed, source="srvt_data.sample", device="scripted"),
        instruction="lift the red cube",
        joint_names=list(JOINTS),
        action_names=["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"],
        action_space="osc_pose_delta",
        cameras={
            "overhead": CameraInfo("overhead", image_size, image_size, K, extrinsic=front),
            "wrist": CameraInfo("wrist", image_size, image_size, K, extrinsic=None),
        },
        base_pose=Transform(np.array([-0.56, 0.0, 0.912]), np.array([0.0, 0.0, 0.0, 1.0])),
        sim={"generator": "srvt_data.sample"},
        attachments={"model.xml": b"<mujoco model='sample'/>"},
    )
    down = matrix_to_quat_xyzw(np.diag([1.0, -1.0, -1.0]))
    out: list[Step] = []
    prev = start
    for i in range(steps):
        seg = min(np.searchsorted(bounds, i, side="right") - 1, n_seg - 1)
        a = (i - bounds[seg]) / max(bounds[seg + 1] - bounds[seg], 1)
        pos = waypoints[seg] + a * (waypoints[seg + 1] - waypoints[seg])
        closed = grip[seg + 1] if i >= bounds[seg + 1] else grip[seg]
        held = closed and i > bounds[3]
        cube_now = pos - [0, 0, 0.0] if held else cube
        q = 0.1 * np.sin(np.arange(7) + i / 10)
        cams = {}
        if i % camera_every == 0:
            rgb, depth = render_table(front.translation, K, image_size, cube_now[:2])
            wrist_pose = look_down_extrinsic(pos + [0, 0, 0.05])
            wrgb, wdepth = render_table(wrist_pose.translation, K, image_size, cube_now[:2])
            cams = {"overhead": CameraFrame(rgb, depth), "wrist": CameraFrame(wrgb, wdepth, wrist_pose)}
        out.append(Step(
            index=i, time_ns=int(round(i * 1e9 / fps)), joint_positions=q, joint_velocities=q * 0.01,
            eef_pose=Transform(pos, down), gripper_width=0.0 if closed else 0.08, gripper_closed=bool(closed),
            action=np.concatenate([(pos - prev) * 10, np.zeros(3), [1.0 if closed else -1.0]]),
            sim_state=np.concatenate([[i / fps], q, pos, cube_now]), cameras=cams,
        ))
        prev = pos
    expert = [KeyPose(int(b), out[int(b)].time_ns, "expert", name)
              for b, name in zip(bounds[1:], ["pre-grasp", "grasp", "close", "lift"], strict=True)]
    ep = Episode(info, out, expert_waypoints=expert)
    ep.info.meta.success = True
    ep.info.meta.steps = steps
    return ep
