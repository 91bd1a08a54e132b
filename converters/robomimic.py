"""robomimic / robosuite demonstration files (hdf5) -> MCAP episodes, one per demo.

Layouts read (with h5py; nothing is unpickled):

* robomimic: ``data.attrs["env_args"]`` (JSON: env_name, env_kwargs), ``data/demo_N/{states,
  actions, rewards, dones}``, ``obs/`` and ``next_obs/`` groups, ``attrs["model_file"]``.
* robosuite 1.4 (``collect_human_demonstrations``): ``data.attrs["env"]``, ``["env_info"]`` (JSON),
  ``["repository_version"]``; ``demo_N/{states, actions}``, ``attrs["model_file"]`` (the MJCF).
* robosuite 1.0: the same plus ``joint_torques``; ``model_file`` only *names* an XML kept beside
  the hdf5 (``models/NAME`` or ``NAME``). When it is not there, the current robosuite model of the
  task is used if its state size matches (with a warning: fixed parts may have moved since).

Each step gets ``sim_state`` (states[i]: time, qpos, qvel), ``action`` (actions[i]); joint
positions and velocities, the grip-site pose and the finger width come from replaying the state in
MuJoCo (robosuite's ``MjSim``: ``set_state_from_flattened`` + ``forward``) on the stored model,
whose asset paths are re-pointed at the installed robosuite. When no model is usable, they come
from ``obs/`` (``robot0_joint_pos``, ``robot0_eef_pos``/``_quat``, ``robot0_gripper_qpos``).
``gripper_closed`` is the command ``action[-1] > 0`` (as the recorder writes it). The model is
attached as ``model.xml``, so ``srvt-render`` (recorders.replay) can render missing cameras; the
importer calls it for ``cameras=...``. Stored ``obs/*_image`` frames are imported as cameras
(robosuite's OpenGL images are bottom-up: they are flipped to top-down).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from srvt_data.episode import CameraFrame, CameraInfo, EpisodeInfo, EpisodeMeta, Step, Transform
from srvt_data.geometry import matrix_to_quat_xyzw
from srvt_data.mcap_io import EpisodeWriter

OSC_ACTION_NAMES = ["eef_dx", "eef_dy", "eef_dz", "eef_drx", "eef_dry", "eef_drz", "gripper"]
# Asset folders robosuite renamed between the versions that wrote demos and the installed one.
_ASSET_RENAMES = {"/models/assets/mounts/": "/models/assets/bases/"}


class RobomimicError(Exception):
    """A demo file that cannot be imported; ``str()`` is one line naming the file."""


@dataclass
class DemoFile:
    """What the file says about its demos (no arrays loaded)."""

    path: Path
    env_name: str
    env_kwargs: dict
    layout: str           # "robomimic", "robosuite-1.4", "robosuite-1.0"
    version: str
    demos: list[str]


@dataclass
class RobomimicOptions:
    demos: list[str] | None = None          # default: all, in numeric order
    cameras: tuple[str, ...] = ()           # render these by replay after the import
    image_size: tuple[int, int] = (128, 128)
    render_steps: str = "every"             # every, every-N or keyposes (recorders.replay)
    fps: float | None = None                # default: env control_freq, else 20
    compression: str = "lz4"


@dataclass
class DemoReport:
    path: Path
    demo: str
    steps: int
    model: str            # where the model came from
    state_source: str     # "replay" or "obs"
    cameras: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        cams = f", cameras {', '.join(self.cameras)}" if self.cameras else ", no cameras"
        lines = [f"  {self.path.name}: {self.demo}, {self.steps} steps, model {self.model}, "
                 f"robot state from {self.state_source}{cams}"]
        return "\n".join(lines + [f"    warning: {w}" for w in self.warnings])


def _demo_key(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else 1 << 30, name)


def _attr(attrs, key: str, default=None):
    value = attrs.get(key, default)
    return value.decode() if isinstance(value, bytes) else value


def read_demo_file(path: str | os.PathLike) -> DemoFile:
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise RobomimicError(f"{path}: not a readable hdf5 file ({e})") from None
    with f:
        if "data" not in f:
            raise RobomimicError(f"{path}: no 'data' group (not a robomimic/robosuite demo file)")
        data = f["data"]
        demos = sorted((k for k in data if isinstance(data[k], h5py.Group) and "states" in data[k]), key=_demo_key)
        if not demos:
            raise RobomimicError(f"{path}: 'data' holds no demo with a 'states' dataset")
        version = str(_attr(data.attrs, "repository_version", ""))
        if "env_args" in data.attrs:
            args = json.loads(_attr(data.attrs, "env_args"))
            return DemoFile(path, args.get("env_name", ""), args.get("env_kwargs", {}), "robomimic", version, demos)
        if "env" in data.attrs:
            info = json.loads(_attr(data.attrs, "env_info", "{}"))
            layout = "robosuite-1.0" if version.startswith("1.0") or "joint_torques" in data[demos[0]] else "robosuite-1.4"
            return DemoFile(path, str(_attr(data.attrs, "env")), info, layout, version, demos)
        raise RobomimicError(f"{path}: 'data' has neither env_args (robomimic) nor env (robosuite) attributes")


# --- the model ------------------------------------------------------------------------------------


def repoint_assets(xml: str) -> tuple[str, list[str]]:
    """Point mesh/texture ``file=`` paths of another machine's robosuite at the installed one.

    Returns the new XML and the paths that still do not exist.
    """
    import robosuite

    root_dir = Path(robosuite.__file__).parent
    root = ET.fromstring(xml)
    missing = []
    for el in root.iter():
        file = el.get("file")
        if not file or "/robosuite/" not in file:
            continue
        new = os.path.normpath(f"{root_dir}/{file.rsplit('/robosuite/', 1)[1]}")
        if not os.path.exists(new):
            for old, renamed in _ASSET_RENAMES.items():
                new = new.replace(old, renamed)
        if not os.path.exists(new):
            missing.append(new)
        el.set("file", new)
    return ET.tostring(root, encoding="unicode"), missing


def _current_model(env_name: str, robots) -> str:
    """The installed robosuite's MJCF of the task (no renderer), as the recorder stores it."""
    import robosuite

    env = robosuite.make(env_name, robots=robots, has_renderer=False, has_offscreen_renderer=False,
                         use_camera_obs=False, ignore_done=True)
    try:
        xml = env.model.get_xml()
        for processor in getattr(env, "_xml_processors", []):
            xml = processor(xml)
        return xml
    finally:
        env.close()


def _replay_for(xml: str, cache: dict) -> _Replay:
    """One compiled model per distinct XML (compiling loads every mesh: seconds)."""
    key = ("replay", xml)
    if key not in cache:
        cache.clear() if len(cache) > 8 else None
        cache[key] = _Replay(xml)
    return cache[key]


class _Replay:
    """Reads robot state out of flattened MuJoCo states of one model."""

    def __init__(self, xml: str):
        from robosuite.utils.binding_utils import MjSim

        self.sim = MjSim.from_xml_string(xml)
        model = self.sim.model
        names = [model.joint_id2name(i) for i in range(model.njnt)]
        arm = [n for n in names if re.fullmatch(r"robot0_joint\d+", n or "")]
        fingers = [n for n in names if n and n.startswith("gripper0_") and "finger_joint" in n]
        if not arm:
            raise ValueError("no robot0_joint* joints in the model")
        self.joint_names = arm + fingers
        self.finger_qpos = [model.get_joint_qpos_addr(n) for n in fingers]
        self.qpos = [model.get_joint_qpos_addr(n) for n in self.joint_names]
        self.qvel = [model.get_joint_qvel_addr(n) for n in self.joint_names]
        sites = [model.site_id2name(i) for i in range(model.nsite)]
        grip = [s for s in sites if s and s.startswith("gripper0_") and s.endswith("grip_site")]
        if not grip:
            raise ValueError("no gripper0_*grip_site site in the model")
        self.site = model.site_name2id(grip[0])
        base = [model.body_id2name(i) for i in range(model.nbody)]
        self.base_body = model.body_name2id("robot0_base") if "robot0_base" in base else 0
        self.state_size = 1 + model.nq + model.nv

    def set(self, state: np.ndarray) -> None:
        self.sim.set_state_from_flattened(state)
        self.sim.forward()

    def robot(self) -> tuple[np.ndarray, np.ndarray, Transform, float]:
        data = self.sim.data
        q = np.array([data.qpos[a] for a in self.qpos], dtype=np.float64)
        v = np.array([data.qvel[a] for a in self.qvel], dtype=np.float64)
        pose = Transform(data.site_xpos[self.site].copy(), matrix_to_quat_xyzw(data.site_xmat[self.site].reshape(3, 3)))
        f = [data.qpos[a] for a in self.finger_qpos]
        width = float(abs(f[0] - f[1])) if len(f) == 2 else float(np.sum(np.abs(f)))
        return q, v, pose, width

    def base_pose(self) -> Transform:
        data = self.sim.data
        return Transform(data.xpos[self.base_body].copy(), matrix_to_quat_xyzw(data.xmat[self.base_body].reshape(3, 3)))


def _model_for(demo_file: DemoFile, group: h5py.Group, state_size: int, cache: dict) -> tuple[str | None, str, list[str]]:
    """(model xml or None, where it came from, warnings)."""
    raw = _attr(group.attrs, "model_file", None)
    warnings: list[str] = []
    if raw and raw.lstrip().startswith("<"):
        xml, missing = repoint_assets(raw)
        if missing:
            return None, "stored (assets missing)", [f"model_file assets not found: {', '.join(missing[:3])}"]
        return xml, "stored model_file", warnings
    if raw:
        for candidate in (demo_file.path.parent / "models" / raw, demo_file.path.parent / raw):
            if candidate.is_file():
                xml, missing = repoint_assets(candidate.read_text())
                if not missing:
                    return xml, f"{candidate.name} beside the file", warnings
        warnings.append(f"model_file {raw!r} is only a name and no such file is beside {demo_file.path.name}")
    key = ("current", demo_file.env_name)
    if key not in cache:
        try:
            cache[key] = _current_model(demo_file.env_name, demo_file.env_kwargs.get("robots", "Panda"))
        except Exception as e:  # robosuite raises many kinds for unknown envs/robots
            cache[key] = None
            warnings.append(f"robosuite could not build {demo_file.env_name!r} ({type(e).__name__}: {e})")
    xml = cache[key]
    if xml is None:
        return None, "none", warnings
    import robosuite

    size = _replay_for(xml, cache).state_size
    if size != state_size:
        warnings.append(f"robosuite {robosuite.__version__}'s {demo_file.env_name} model has state size {size}, "
                        f"the demo {state_size}: no replay")
        return None, "none", warnings
    warnings.append(f"replayed on robosuite {robosuite.__version__}'s {demo_file.env_name} model (same state size); "
                    f"poses may differ from the recording where the model changed")
    return xml, f"robosuite {robosuite.__version__} {demo_file.env_name}", warnings


# --- import ---------------------------------------------------------------------------------------


def _instruction(task: str) -> str:
    """The recorder's instruction for the task (its scripted expert's), so imports match recordings."""
    from recorders.experts import EXPERTS

    expert = EXPERTS.get(task)
    return expert.instruction if expert is not None else ""


def _robots(robots) -> str:
    return ",".join(map(str, robots)) if isinstance(robots, (list, tuple)) else str(robots)


def _obs_cameras(group: h5py.Group) -> list[str]:
    obs = group.get("obs")
    return sorted(k[: -len("_image")] for k in obs if k.endswith("_image")) if obs is not None else []


def _import_demo(demo_file: DemoFile, f: h5py.File, demo: str, out_dir: Path, options: RobomimicOptions,
                 cache: dict) -> DemoReport:
    group = f["data"][demo]
    states = np.asarray(group["states"], dtype=np.float64)
    actions = np.asarray(group["actions"], dtype=np.float64)
    if states.ndim != 2 or actions.ndim != 2 or len(states) != len(actions):
        raise RobomimicError(f"{demo_file.path}: {demo} has states {states.shape} and actions {actions.shape}; "
                             f"expected (T, S) and (T, A) with the same T")
    torques = np.asarray(group["joint_torques"], dtype=np.float64) if "joint_torques" in group else None
    xml, model_source, warnings = _model_for(demo_file, group, states.shape[1], cache)
    replay = None
    if xml is not None:
        replay = _replay_for(xml, cache)
        if replay.state_size != states.shape[1]:
            warnings.append(f"model state size {replay.state_size} != demo state size {states.shape[1]}: no replay")
            replay = None
    obs = group.get("obs")
    if replay is None and (obs is None or "robot0_joint_pos" not in obs or "robot0_eef_pos" not in obs):
        raise RobomimicError(f"{demo_file.path}: {demo} has no usable model ({model_source}) and no robot0_* "
                             f"observations: robot state unknown ({'; '.join(warnings)})")
    fps = options.fps or float(demo_file.env_kwargs.get("control_freq", 20))
    cams = _obs_cameras(group)
    cameras: dict[str, CameraInfo] = {}
    if cams and replay is not None:
        from robosuite.utils.camera_utils import get_camera_extrinsic_matrix, get_camera_intrinsic_matrix

        replay.set(states[0])
        for cam in cams:
            h, w = obs[f"{cam}_image"].shape[1:3]
            cam_id = replay.sim.model.camera_name2id(cam)
            fixed = replay.sim.model.cam_bodyid[cam_id] == 0
            cameras[cam] = CameraInfo(cam, w, h, get_camera_intrinsic_matrix(replay.sim, cam, h, w),
                                      extrinsic=Transform.from_matrix(get_camera_extrinsic_matrix(replay.sim, cam))
                                      if fixed else None)
    elif cams:
        warnings.append(f"obs images {cams} skipped: no model for their intrinsics")
        cams = []
    if replay is not None:
        replay.set(states[0])
        joint_names, base = replay.joint_names, replay.base_pose()
    else:
        n_j = obs["robot0_joint_pos"].shape[1]
        joint_names, base = [f"robot0_joint{i + 1}" for i in range(n_j)], Transform.identity()
    ep_id = f"{demo_file.path.stem}_{demo}"
    info = EpisodeInfo(
        meta=EpisodeMeta(id=ep_id, task=demo_file.env_name, env=f"robosuite/{demo_file.env_name}",
                         robot=_robots(demo_file.env_kwargs.get("robots", "")), controller="OSC_POSE", fps=fps,
                         source=f"{demo_file.layout}:{demo_file.path.name}", device="human",
                         extra={"demo": demo, "repository_version": demo_file.version}),
        instruction=_instruction(demo_file.env_name),
        joint_names=joint_names,
        action_names=list(OSC_ACTION_NAMES) if actions.shape[1] == 7 else [f"a{i}" for i in range(actions.shape[1])],
        action_space="OSC_POSE delta (robosuite demo actions)",
        cameras=cameras, eef_frame="world", base_pose=base,
        sim={"env_config": json.dumps({"task": demo_file.env_name, "env_kwargs": demo_file.env_kwargs}, default=str),
             "state_layout": "time, qpos[nq], qvel[nv]", "model_source": model_source,
             "demo_file_layout": demo_file.layout},
        attachments={"model.xml": xml.encode()} if xml is not None else {},
    )
    path = out_dir / f"{ep_id}.mcap"
    dt = int(round(1e9 / fps))
    with EpisodeWriter(path, info, compression=options.compression) as writer:
        for i in range(len(states)):
            if replay is not None:
                replay.set(states[i])
                q, v, pose, width = replay.robot()
            else:
                q = np.asarray(obs["robot0_joint_pos"][i], dtype=np.float64)
                v = np.asarray(obs["robot0_joint_vel"][i], dtype=np.float64) if "robot0_joint_vel" in obs else np.zeros_like(q)
                pose = Transform(obs["robot0_eef_pos"][i], obs["robot0_eef_quat"][i])
                g = np.asarray(obs["robot0_gripper_qpos"][i]) if "robot0_gripper_qpos" in obs else np.zeros(2)
                width = float(abs(g[0] - g[1])) if len(g) == 2 else float(np.sum(np.abs(g)))
            frames = {}
            for cam in cams:
                rgb = np.ascontiguousarray(np.asarray(obs[f"{cam}_image"][i], dtype=np.uint8)[::-1])
                extrinsic = None
                if cameras[cam].extrinsic is None:
                    from robosuite.utils.camera_utils import get_camera_extrinsic_matrix

                    extrinsic = Transform.from_matrix(get_camera_extrinsic_matrix(replay.sim, cam))
                frames[cam] = CameraFrame(rgb=rgb, extrinsic=extrinsic)
            effort = np.zeros(0)
            if torques is not None:  # robosuite 1.0 stores arm torques only: fingers get 0
                effort = np.zeros(len(q))
                effort[: min(len(q), torques.shape[1])] = torques[i, : len(q)]
            writer.write_step(Step(
                index=i, time_ns=i * dt, joint_positions=q, joint_velocities=v,
                joint_efforts=effort, eef_pose=pose,
                gripper_width=width, gripper_closed=bool(actions[i, -1] > 0), action=actions[i],
                sim_state=states[i], cameras=frames,
            ))
        writer.finish(success=None)
    return DemoReport(path, demo, len(states), model_source, "replay" if replay is not None else "obs", cams, warnings)


def import_robomimic(paths: list[str | os.PathLike], out: str | os.PathLike, options: RobomimicOptions | None = None,
                     progress: bool = False) -> list[DemoReport]:
    """Import every demo of every file into ``out`` atomically (all episodes appear, or none).

    Episodes are named ``{file stem}_{demo}.mcap``. With ``options.cameras``, the cameras are then
    rendered into each episode by replay (recorders.replay.render_episode, i.e. ``srvt-render``).
    """
    from converters.rosbag import BagError, _commit

    options = options or RobomimicOptions()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.importing-", dir=out.parent))
    reports: list[DemoReport] = []
    cache: dict = {}
    try:
        for p in paths:
            demo_file = read_demo_file(p)
            demos = options.demos or demo_file.demos
            unknown = [d for d in demos if d not in demo_file.demos]
            if unknown:
                raise RobomimicError(f"{demo_file.path}: no demo(s) {unknown}; it has {', '.join(demo_file.demos)}")
            with h5py.File(demo_file.path, "r") as f:
                for demo in tqdm(demos, desc=demo_file.path.name, unit="demo", disable=not progress):
                    reports.append(_import_demo(demo_file, f, demo, tmp, options, cache))
        if options.cameras:
            _render(reports, options, progress)
        try:
            _commit(tmp, out)
        except BagError as e:
            raise RobomimicError(str(e)) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for r in reports:
        r.path = out / r.path.name
    return reports


def _render(reports: list[DemoReport], options: RobomimicOptions, progress: bool) -> None:
    from recorders.replay import RenderRequest, render_episode

    request = RenderRequest(cameras=tuple(options.cameras), size=tuple(options.image_size), steps=options.render_steps)
    for r in reports:
        if r.model == "none" or r.state_source != "replay":
            r.warnings.append("no model: cameras not rendered")
            continue
        try:
            render_episode(r.path, request, progress=progress)
        except Exception as e:  # bad camera names, no GL context, ...: one line either way
            raise RobomimicError(f"{r.path.name}: rendering {', '.join(options.cameras)} failed "
                                 f"({type(e).__name__}: {e})") from None
        r.cameras = sorted(set(r.cameras) | set(options.cameras))
