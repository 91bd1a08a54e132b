"""The episode model: what one recorded demonstration holds, independent of any file format.

Conventions (the same in every room of the toolkit):

* Times are integer nanoseconds (``time_ns``); every message of one control step shares it.
* Poses and transforms are ``translation (3,) float64`` plus ``rotation (4,) float64`` as a unit
  quaternion in **x, y, z, w** order (the Foxglove/ROS order).
* A camera extrinsic is the pose of the camera's optical frame (OpenCV axes: x right, y down,
  z forward) in the world frame, i.e. the camera-to-world transform.
* RGB images are ``(H, W, 3) uint8`` rows top-down; depth is ``(H, W) float32`` metres or
  ``(H, W) uint16`` millimetres (``CameraInfo.depth_scale`` gives metres per unit).
* ``gripper_closed`` is the binary open/close state the key-pose extractors and datasets use;
  ``gripper_width`` is the measured opening in metres.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

FORMAT_VERSION = "1.0"
_NAME = re.compile(r"^[A-Za-z0-9_]+$")


@dataclass
class Transform:
    """A rigid transform: translation (3,) and quaternion xyzw (4,), both float64."""

    translation: np.ndarray
    rotation: np.ndarray

    def __post_init__(self) -> None:
        self.translation = np.asarray(self.translation, dtype=np.float64).reshape(3)
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(4)

    @classmethod
    def identity(cls) -> Transform:
        return cls(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> Transform:
        from srvt_data.geometry import matrix_to_quat_xyzw

        matrix = np.asarray(matrix, dtype=np.float64)
        return cls(matrix[:3, 3].copy(), matrix_to_quat_xyzw(matrix[:3, :3]))

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix (float64)."""
        from srvt_data.geometry import quat_xyzw_to_matrix

        out = np.eye(4)
        out[:3, :3] = quat_xyzw_to_matrix(self.rotation)
        out[:3, 3] = self.translation
        return out


@dataclass
class CameraInfo:
    """Static description of one camera.

    ``K`` is the 3x3 intrinsic matrix; ``D`` the distortion coefficients of ``distortion_model``.
    ``extrinsic`` is the camera-to-world transform of a fixed camera, or None for a moving camera
    (then every ``CameraFrame`` carries its own extrinsic).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"
    extrinsic: Transform | None = None
    depth_scale: float = 1.0

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ValueError(f"camera name {self.name!r} must match {_NAME.pattern}")
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.D = np.asarray(self.D, dtype=np.float64).reshape(-1)

    @property
    def frame_id(self) -> str:
        return f"{self.name}_optical_frame"


@dataclass
class CameraFrame:
    """One camera's images at one step; any part may be missing (state-first recording)."""

    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    extrinsic: Transform | None = None


@dataclass
class Step:
    """Everything recorded at one control step (index ``index``, time ``time_ns``)."""

    index: int
    time_ns: int
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    eef_pose: Transform
    gripper_width: float
    gripper_closed: bool
    action: np.ndarray
    joint_efforts: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sim_state: np.ndarray | None = None
    cameras: dict[str, CameraFrame] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.joint_positions = np.asarray(self.joint_positions, dtype=np.float64).reshape(-1)
        self.joint_velocities = np.asarray(self.joint_velocities, dtype=np.float64).reshape(-1)
        self.joint_efforts = np.asarray(self.joint_efforts, dtype=np.float64).reshape(-1)
        self.action = np.asarray(self.action, dtype=np.float64).reshape(-1)
        if self.sim_state is not None:
            self.sim_state = np.asarray(self.sim_state, dtype=np.float64).reshape(-1)


@dataclass
class KeyPose:
    """A key-pose annotation: the step index, its time, the method that chose it and why."""

    index: int
    time_ns: int
    method: str
    reason: str = ""


@dataclass
class EpisodeMeta:
    """The ``episode`` metadata record. ``extra`` holds free-form string pairs."""

    id: str
    task: str
    env: str = ""
    robot: str = ""
    controller: str = ""
    fps: float = 20.0
    seed: int | None = None
    success: bool | None = None
    source: str = ""
    device: str = ""
    steps: int = 0
    format_version: str = FORMAT_VERSION
    extra: dict[str, str] = field(default_factory=dict)


@dataclass
class EpisodeInfo:
    """What is known about an episode before its first step: everything but the steps.

    ``eef_frame`` names the frame ``Step.eef_pose`` is expressed in; ``base_pose`` is the robot
    base in the world. ``sim`` is the ``sim`` metadata record (env config, library versions).
    ``attachments`` maps a file name (``model.xml``, ``controller.json``) to its bytes.
    """

    meta: EpisodeMeta
    instruction: str = ""
    joint_names: list[str] = field(default_factory=list)
    action_names: list[str] = field(default_factory=list)
    action_space: str = ""
    cameras: dict[str, CameraInfo] = field(default_factory=dict)
    eef_frame: str = "world"
    base_pose: Transform = field(default_factory=Transform.identity)
    sim: dict[str, str] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)


@dataclass
class Episode:
    """A whole episode in memory (for small episodes and tests; large ones are streamed)."""

    info: EpisodeInfo
    steps: list[Step] = field(default_factory=list)
    key_poses: list[KeyPose] = field(default_factory=list)
    expert_waypoints: list[KeyPose] = field(default_factory=list)

    @property
    def meta(self) -> EpisodeMeta:
        return self.info.meta
