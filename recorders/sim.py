"""robosuite environments for recording: construction, cameras, state-first stepping, replay render.

The recorder drives robosuite with cameras switched *off* in the observation pipeline and renders
them itself, only at the steps the rendering policy asks for (state-first recording). Live and
replay rendering go through the same :class:`SceneRenderer`, so a replayed state renders exactly
the image the live run would have rendered.

Conventions produced here (those of ``srvt_data.episode``):

* RGB ``(H, W, 3) uint8`` rows top-down, depth ``(H, W) float32`` metric z-depth in metres.
* ``K`` from the camera's vertical field of view, principal point at ``(W/2, H/2)``.
* Extrinsics are camera-to-world with OpenCV axes (x right, y down, z forward).
* ``Step.eef_pose`` is the pose of the gripper's grip site in the world frame.
* ``Step.gripper_closed`` is the gripper *command* in effect at the step (``action[-1] > 0``).
"""

from __future__ import annotations

import ctypes.util
import functools
import json
import logging
import os
from dataclasses import dataclass, field
from typing import Any


def _choose_gl_backend() -> None:
    """Default ``MUJOCO_GL`` to EGL, or OSMesa where no EGL library exists. Must run before mujoco."""
    if "MUJOCO_GL" in os.environ:
        return
    backend = "egl" if ctypes.util.find_library("EGL") else "osmesa"
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)


_choose_gl_backend()

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import robosuite  # noqa: E402
from robosuite import macros  # noqa: E402
from robosuite.controllers import load_composite_controller_config  # noqa: E402
from robosuite.utils.binding_utils import MjRenderContextOffscreen, MjSim  # noqa: E402
from robosuite.utils.camera_utils import (  # noqa: E402
    get_camera_extrinsic_matrix,
    get_camera_intrinsic_matrix,
    get_real_depth_map,
)

from srvt_data.episode import (  # noqa: E402
    CameraFrame,
    CameraInfo,
    EpisodeInfo,
    EpisodeMeta,
    Step,
    Transform,
)
from srvt_data.geometry import matrix_to_quat_xyzw  # noqa: E402

logging.getLogger("robosuite_logs").setLevel(logging.WARNING)  # one INFO line per env otherwise

# Top-down images from robosuite's own observables too (we flip our own renders explicitly).
macros.IMAGE_CONVENTION = "opencv"

ACTION_NAMES_OSC_POSE = ["eef_dx", "eef_dy", "eef_dz", "eef_drx", "eef_dry", "eef_drz", "gripper"]
ACTION_SPACE_OSC_POSE = (
    "OSC_POSE delta in the robot base frame, each in [-1, 1]: position x0.05 m, axis-angle x0.5 rad; "
    "gripper -1 open, +1 close"
)
DEFAULT_CAMERAS = ("agentview", "frontview", "birdview", "robot0_eye_in_hand")


@dataclass
class SimConfig:
    """What to build: a robosuite task with a robot, a controller and cameras.

    ``controller`` is None for the robot's default composite controller (OSC_POSE for Panda), a
    composite controller name (``BASIC``) or a path to a controller ``.json``. ``image_size`` is
    ``(height, width)``. ``env_kwargs`` go to ``robosuite.make`` unchanged. ``model_seed`` seeds
    what robosuite randomises while building the model (Lift's cube size): the model is built
    once and reset softly per episode, so an episode depends on its seed alone.
    """

    task: str = "Lift"
    robot: str = "Panda"
    controller: str | None = None
    cameras: tuple[str, ...] = ("agentview",)
    image_size: tuple[int, int] = (128, 128)
    control_freq: int = 20
    horizon: int = 500
    model_seed: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)


def load_controller_config(controller: str | None, robot: str) -> dict:
    """The composite controller config robosuite will use; experts need an OSC_POSE delta arm."""
    if controller is not None and controller.endswith(".json") and not os.path.isfile(controller):
        raise FileNotFoundError(f"{controller}: controller config file not found")
    try:
        config = load_composite_controller_config(controller=controller, robot=robot)
    except AssertionError:
        raise ValueError(f"unknown controller {controller!r}: give a composite controller name "
                         f"(e.g. BASIC) or a controller .json file") from None
    arm = config.get("body_parts", {}).get("right", {})
    if arm.get("type") != "OSC_POSE" or arm.get("input_type", "delta") != "delta":
        raise ValueError(
            f"controller {controller or 'default'}: the right arm must be OSC_POSE with delta input "
            f"(got type={arm.get('type')!r}, input_type={arm.get('input_type')!r})"
        )
    return config


class SceneRenderer:
    """Renders RGB-D images of fixed or moving cameras of one ``MjSim``, top-down and metric.

    Visual meshes only (geom group 1, as robosuite renders them), sites hidden, so images depend on
    the MuJoCo state alone and replay renders equal live renders.
    """

    def __init__(self, sim: MjSim) -> None:
        self.sim = sim
        if sim._render_context_offscreen is None:
            MjRenderContextOffscreen(sim, device_id=-1)
        vopt = sim._render_context_offscreen.vopt
        vopt.geomgroup[:] = 0
        vopt.geomgroup[1] = 1
        vopt.sitegroup[:] = 0

    def camera_info(self, name: str, height: int, width: int) -> CameraInfo:
        model = self.sim.model
        if name not in model.camera_names:
            raise ValueError(f"camera {name!r} not in the model (has {', '.join(model.camera_names)})")
        K = get_camera_intrinsic_matrix(self.sim, name, height, width)
        extrinsic = None if self.is_moving(name) else self.extrinsic(name)
        return CameraInfo(name=name, width=width, height=height, K=K, extrinsic=extrinsic, depth_scale=1.0)

    def is_moving(self, name: str) -> bool:
        """A camera is moving when it hangs from any body but the world (e.g. the wrist camera)."""
        model = self.sim.model
        return bool(model.cam_bodyid[model.camera_name2id(name)] != 0)

    def extrinsic(self, name: str) -> Transform:
        """Camera-to-world, OpenCV axes, at the current state."""
        return Transform.from_matrix(get_camera_extrinsic_matrix(self.sim, name))

    def render(self, name: str, height: int, width: int) -> CameraFrame:
        """One RGB-D frame: rgb (H, W, 3) uint8 and depth (H, W) float32 metres, rows top-down.

        The frame carries its extrinsic only for a moving camera (a fixed one's is in CameraInfo).
        """
        # several renderers may live in one process (live + replay): make ours the current GL context
        self.sim._render_context_offscreen.gl_ctx.make_current()
        rgb, depth = self.sim.render(camera_name=name, height=height, width=width, depth=True)
        depth_m = get_real_depth_map(self.sim, np.clip(depth, 0.0, 1.0)).astype(np.float32)
        return CameraFrame(rgb=np.ascontiguousarray(rgb[::-1]), depth=np.ascontiguousarray(depth_m[::-1]),
                           extrinsic=self.extrinsic(name) if self.is_moving(name) else None)


class SimEnv:
    """One robosuite task, stepped with state-first recording in mind.

    ``env`` is the raw robosuite environment (experts read privileged object poses from it).
    Typical use::

        sim = SimEnv(SimConfig(task="Lift"))
        sim.reset(seed=0)
        step = sim.observe(index=0, action=a, render=True)   # state before applying a
        sim.step(a)
    """

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.controller_config = load_controller_config(config.controller, config.robot)
        kwargs = dict(
            robots=config.robot,
            controller_configs=self.controller_config,
            has_renderer=False,
            has_offscreen_renderer=True,
            use_camera_obs=False,
            control_freq=config.control_freq,
            horizon=config.horizon,
            ignore_done=True,
            reward_shaping=False,
            # soft resets keep the compiled model and its GL context (a hard reset re-uploads every
            # texture: ~2 s per episode in software GL); episodes stay deterministic per seed
            hard_reset=False,
        )
        kwargs.update(config.env_kwargs)
        np.random.seed(config.model_seed)
        try:
            self.env = robosuite.make(config.task, **kwargs)
        except Exception as exc:
            raise ValueError(f"robosuite.make({config.task!r}) failed: {exc}") from exc
        self.robot = self.env.robots[0]
        self.renderer: SceneRenderer | None = None
        self.seed: int | None = None

    # --- episode lifecycle -----------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """Reset to the initial state of episode ``seed`` (same seed, same state)."""
        np.random.seed(seed)
        self.env.rng = np.random.default_rng(seed)
        self.env.reset()
        self.seed = seed
        self.renderer = SceneRenderer(self.env.sim)
        height, width = self.config.image_size
        for name in self.config.cameras:
            self.renderer.camera_info(name, height, width)  # fail early on unknown cameras

    def step(self, action: np.ndarray) -> None:
        """One control step. Afterwards kinematics match the new qpos: ``mj_step`` integrates after
        computing positions, so without the ``forward`` poses and images would lag the recorded
        state by one physics substep (and replayed renders would differ from live ones)."""
        self.env.step(np.asarray(action, dtype=np.float64))
        self.env.sim.forward()

    def success(self) -> bool:
        return bool(self.env._check_success())

    def close(self) -> None:
        self.renderer = None
        self.env.close()

    def model_xml(self) -> str:
        """The MJCF the live sim was compiled from (robosuite's model after its XML processors).

        Not ``sim.model.get_xml()``: MuJoCo's saved XML rounds values (camera poses move by ~3 um,
        which changes pixels), while recompiling this string reproduces the live model exactly.
        """
        xml = self.env.model.get_xml()
        for processor in getattr(self.env, "_xml_processors", []):
            xml = processor(xml)
        return xml

    # --- what gets recorded ----------------------------------------------------------------------
    @property
    def dt_ns(self) -> int:
        return int(round(1e9 / self.config.control_freq))

    @property
    def joint_names(self) -> list[str]:
        return list(self.robot.robot_joints) + list(self.robot.gripper_joints["right"])

    def eef_pose(self) -> Transform:
        """The grip site (the point OSC_POSE controls) in the world frame."""
        sid = self.robot.eef_site_id["right"]
        data = self.env.sim.data
        return Transform(data.site_xpos[sid].copy(), matrix_to_quat_xyzw(data.site_xmat[sid].reshape(3, 3)))

    def gripper_width(self) -> float:
        """Distance between the two finger joints' positions (m), Panda-style parallel gripper."""
        idx = self.robot._ref_gripper_joint_pos_indexes["right"]
        q = self.env.sim.data.qpos[idx]
        return float(abs(q[0] - q[1])) if len(q) == 2 else float(np.sum(np.abs(q)))

    def sim_state(self) -> np.ndarray:
        """Flattened MuJoCo state (time, qpos, qvel) (1 + nq + nv,) float64."""
        return self.env.sim.get_state().flatten()

    def render_cameras(self, cameras: tuple[str, ...] | None = None,
                       image_size: tuple[int, int] | None = None) -> dict[str, CameraFrame]:
        assert self.renderer is not None, "reset() first"
        height, width = image_size or self.config.image_size
        return {name: self.renderer.render(name, height, width) for name in (cameras or self.config.cameras)}

    def observe(self, index: int, action: np.ndarray, render: bool = False) -> Step:
        """The Step at the current state; ``action`` is the command about to be applied from it."""
        data = self.env.sim.data
        pos_idx = list(self.robot._ref_joint_pos_indexes) + list(self.robot._ref_gripper_joint_pos_indexes["right"])
        vel_idx = list(self.robot._ref_joint_vel_indexes) + list(self.robot._ref_gripper_joint_vel_indexes["right"])
        action = np.asarray(action, dtype=np.float64)
        return Step(
            index=index,
            time_ns=index * self.dt_ns,
            joint_positions=data.qpos[pos_idx].copy(),
            joint_velocities=data.qvel[vel_idx].copy(),
            joint_efforts=data.qfrc_actuator[vel_idx].copy(),
            eef_pose=self.eef_pose(),
            gripper_width=self.gripper_width(),
            gripper_closed=bool(action[-1] > 0),
            action=action,
            sim_state=self.sim_state(),
            cameras=self.render_cameras() if render and self.config.cameras else {},
        )

    def episode_info(self, episode_id: str, instruction: str, source: str = "scripted",
                     device: str = "") -> EpisodeInfo:
        """Everything known before the first step; call after :meth:`reset`."""
        assert self.renderer is not None, "reset() first"
        xml = self.model_xml()
        height, width = self.config.image_size
        cameras = {name: self.renderer.camera_info(name, height, width) for name in self.config.cameras}
        base_body = self.env.sim.model.body_name2id(self.robot.robot_model.root_body)
        data = self.env.sim.data
        base_pose = Transform(data.xpos[base_body].copy(),
                              matrix_to_quat_xyzw(data.xmat[base_body].reshape(3, 3)))
        env_config = dict(task=self.config.task, robot=self.config.robot, control_freq=self.config.control_freq,
                          horizon=self.config.horizon, env_kwargs=self.config.env_kwargs,
                          cameras=list(self.config.cameras), image_size=list(self.config.image_size))
        meta = EpisodeMeta(
            id=episode_id, task=self.config.task, env=f"robosuite/{self.config.task}", robot=self.config.robot,
            controller="OSC_POSE", fps=float(self.config.control_freq), seed=self.seed, source=source,
            device=device,
        )
        return EpisodeInfo(
            meta=meta,
            instruction=instruction,
            joint_names=self.joint_names,
            action_names=list(ACTION_NAMES_OSC_POSE),
            action_space=ACTION_SPACE_OSC_POSE,
            cameras=cameras,
            eef_frame="world",
            base_pose=base_pose,
            sim={
                "env_config": json.dumps(env_config, sort_keys=True, default=str),
                "robosuite": robosuite.__version__,
                "mujoco": mujoco.__version__,
                "mujoco_gl": os.environ.get("MUJOCO_GL", ""),
                "state_layout": "time, qpos[nq], qvel[nv]",
                "render_geomgroups": "1",
            },
            attachments={
                "model.xml": xml.encode(),
                "model_overrides.json": json.dumps(model_overrides(self.env.sim.model._model, xml)).encode(),
                "controller.json": json.dumps(self.controller_config, indent=2, sort_keys=True).encode(),
            },
        )


# Model fields that change images and that robosuite edits after compiling (Door moves its door).
_RENDER_FIELDS = ("body_pos", "body_quat", "geom_pos", "geom_quat", "geom_size", "geom_rgba", "geom_matid",
                  "mat_rgba", "cam_pos", "cam_quat", "cam_fovy", "light_pos", "light_dir")


@functools.lru_cache(maxsize=4)
def _compile(xml: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(xml)


def model_overrides(live: mujoco.MjModel, xml: str) -> dict[str, dict[str, list[float]]]:
    """Rows of render-relevant model fields where ``live`` differs from a fresh compile of ``xml``.

    Returns ``{field: {row index (str): values}}``; :func:`apply_model_overrides` puts them back.
    """
    fresh = _compile(xml)
    out: dict[str, dict[str, list[float]]] = {}
    for name in _RENDER_FIELDS:
        a, b = np.asarray(getattr(live, name)), np.asarray(getattr(fresh, name))
        if a.shape != b.shape:
            raise ValueError(f"model field {name}: live {a.shape} vs compiled {b.shape}; model.xml is stale")
        rows = np.flatnonzero(np.any((a != b).reshape(a.shape[0], -1), axis=1)) if a.size else []
        if len(rows):
            out[name] = {str(int(i)): np.atleast_1d(a[i]).astype(float).tolist() for i in rows}
    return out


def apply_model_overrides(model: mujoco.MjModel, overrides: dict[str, dict[str, list[float]]]) -> None:
    for name, rows in overrides.items():
        if name not in _RENDER_FIELDS:
            raise ValueError(f"model_overrides.json: unknown field {name!r}")
        field_array = getattr(model, name)
        for index, values in rows.items():
            field_array[int(index)] = np.asarray(values).reshape(np.shape(field_array[int(index)]))


class ReplayRenderer:
    """Renders recorded sim states from an episode's ``model.xml`` (no robosuite env needed).

    ``overrides`` is the episode's ``model_overrides.json`` (runtime model edits, see
    :func:`model_overrides`).
    ``render(state, camera, height, width)`` gives the same frame live rendering gave at that state.
    """

    def __init__(self, model_xml: str | bytes, overrides: dict | bytes | None = None) -> None:
        if isinstance(model_xml, bytes):
            model_xml = model_xml.decode()
        try:
            self.sim = MjSim.from_xml_string(model_xml)
        except Exception as exc:
            raise ValueError(f"model.xml does not load in MuJoCo: {exc}") from exc
        if isinstance(overrides, bytes):
            overrides = json.loads(overrides.decode())
        apply_model_overrides(self.sim.model._model, overrides or {})
        self.renderer = SceneRenderer(self.sim)

    @property
    def state_size(self) -> int:
        return 1 + self.sim.model.nq + self.sim.model.nv

    def set_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape[0] != self.state_size:
            raise ValueError(f"sim state has {state.shape[0]} values, model.xml needs {self.state_size}")
        self.sim.set_state_from_flattened(state)
        self.sim.forward()

    def camera_info(self, name: str, height: int, width: int) -> CameraInfo:
        return self.renderer.camera_info(name, height, width)

    def render(self, state: np.ndarray, name: str, height: int, width: int) -> CameraFrame:
        self.set_state(state)
        return self.renderer.render(name, height, width)

    def close(self) -> None:
        self.renderer = None
        self.sim.free()

