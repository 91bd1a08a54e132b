"""Write a small synthetic robot recording as a ROS1 bag, a rosbag2 (sqlite3 or mcap) or a bare .mcap.

It holds every message type the importer reads, so tests and the benchmark can check an import
field by field against what was written (:class:`BagTruth`):

* ``front``: ``Image`` rgb8 + ``Image`` 16UC1 depth (mm), fixed camera on ``/tf_static``.
* ``side``: ``CompressedImage`` png + ``compressedDepth`` 32FC1 (quantised inverse depth), fixed
  camera with no TF (the mapping gives its calibration).
* ``wrist``: ``CompressedImage`` jpeg + ``Image`` 32FC1 depth (m), moving: ``tool0`` on ``/tf``
  (``base -> tool0``) plus a static ``tool0 -> wrist_optical``.
* ``/joint_states`` (``JointState``, 7 arm joints + ``finger_joint``) and ``/tf`` at twice the
  camera rate, ``/gripper/width`` (``Float32``), ``/eef_pose`` (``PoseStamped``),
  ``/arm/command`` (``Float64MultiArray``), ``/instruction`` (``String``), ``/episode_start``
  (``Empty`` markers), and ``/diagnostics_blob`` of a custom message type.

Camera messages carry header stamps ``t0 + i / fps``; their log times lag by 3 ms, so importers
that sync on header stamps and those that sync on log times give different answers.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image as PILImage
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import get_types_from_msg
from scipy.spatial.transform import Rotation

T0 = 1_700_000_000 * 1_000_000_000
LOG_LAG = 3_000_000
JOINTS = [f"joint{i}" for i in range(1, 8)] + ["finger_joint"]
BLOB_TYPE = "custom_msgs/msg/Blob"
BLOB_DEF = "uint8[] payload\nstring note\n"
TOPICS = {
    "front_image": "/front/color/image_raw", "front_depth": "/front/depth/image_raw",
    "front_info": "/front/color/camera_info",
    "side_image": "/side/image/compressed", "side_depth": "/side/depth/compressedDepth",
    "side_info": "/side/camera_info",
    "wrist_image": "/wrist/image/compressed", "wrist_depth": "/wrist/depth/image",
    "wrist_info": "/wrist/camera_info",
    "joints": "/joint_states", "gripper": "/gripper/width", "eef": "/eef_pose", "action": "/arm/command",
    "instruction": "/instruction", "marker": "/episode_start", "blob": "/diagnostics_blob",
}
SIDE_EXTRINSIC = (np.array([0.8, -0.4, 1.1]), Rotation.from_euler("xyz", [-2.2, 0.0, 0.6]).as_quat())
FRONT_EXTRINSIC = (np.array([1.2, 0.0, 1.0]), Rotation.from_euler("xyz", [-1.9, 0.0, 1.57]).as_quat())
WRIST_IN_TOOL = (np.array([0.0, 0.05, 0.02]), Rotation.from_euler("z", 0.3).as_quat())
BASE_IN_WORLD = (np.array([-0.5, 0.0, 0.9]), np.array([0.0, 0.0, 0.0, 1.0]))
DEPTH_MAX = 10.0
DEPTH_QUANT = 100.0


@dataclass
class BagTruth:
    """What was written. Times are header stamps (ns); arrays are per camera frame unless noted."""

    frame_times: np.ndarray                       # (N,) camera stamps (all cameras share them)
    joint_times: np.ndarray                       # (2N,) joint state / TF stamps
    joint_positions: np.ndarray                   # (2N, 8)
    joint_velocities: np.ndarray                  # (2N, 8)
    joint_efforts: np.ndarray                     # (2N, 8)
    tool_in_base: np.ndarray                      # (2N, 7) translation + quaternion xyzw
    gripper_width: np.ndarray                     # (N,) at frame times
    action: np.ndarray                            # (N, 7) at frame times
    rgb: dict[str, list[np.ndarray]] = field(default_factory=dict)
    depth: dict[str, list[np.ndarray]] = field(default_factory=dict)
    K: dict[str, np.ndarray] = field(default_factory=dict)  # ROS convention (centres at integers)
    marker_times: list[int] = field(default_factory=list)
    instruction: str = "put the red block in the bowl"
    size: tuple[int, int] = (24, 32)


def _compressed_depth_32f(depth: np.ndarray) -> bytes:
    """image_transport compressedDepth for 32FC1: header (format, quantA, quantB) + inverse-depth PNG."""
    quant_a = DEPTH_QUANT * (DEPTH_QUANT + 1.0) / 2.0
    quant_b = 1.0 - quant_a / DEPTH_MAX
    inv = np.where(np.isfinite(depth) & (depth > 0), quant_a / depth + quant_b, 0.0)
    png = io.BytesIO()
    PILImage.fromarray(np.clip(np.round(inv), 0, 65535).astype(np.uint16)).save(png, format="PNG")
    return struct.pack("<iff", 0, quant_a, quant_b) + png.getvalue()


def decode_compressed_depth_truth(depth: np.ndarray) -> np.ndarray:
    """What a lossless decoder must return for ``_compressed_depth_32f(depth)`` (quantisation only)."""
    quant_a = DEPTH_QUANT * (DEPTH_QUANT + 1.0) / 2.0
    quant_b = 1.0 - quant_a / DEPTH_MAX
    inv = np.clip(np.round(quant_a / depth + quant_b), 0, 65535).astype(np.float32)
    return (np.float32(quant_a) / (inv - np.float32(quant_b))).astype(np.float32)


def _encode(img: np.ndarray, fmt: str) -> bytes:
    buf = io.BytesIO()
    PILImage.fromarray(img).save(buf, format=fmt, **({"quality": 95} if fmt == "JPEG" else {}))
    return buf.getvalue()


class _Msgs:
    """Message constructors for one typestore (ROS1 and ROS2 differ in Header and CameraInfo)."""

    def __init__(self, ros2: bool):
        self.ros2 = ros2
        self.store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
        self.store.register(get_types_from_msg(BLOB_DEF, BLOB_TYPE))
        if "tf2_msgs/msg/TFMessage" not in self.store.fielddefs:  # the Noetic store lacks tf2_msgs
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n",
                                                   "tf2_msgs/msg/TFMessage"))
        self.T = self.store.types

    def header(self, t: int, frame: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        if self.ros2:
            return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    def image(self, t, frame, arr: np.ndarray, encoding: str):
        h, w = arr.shape[:2]
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](header=self.header(t, frame), height=h, width=w, encoding=encoding,
                                               is_bigendian=0, step=data.size // h, data=data)

    def compressed(self, t, frame, data: bytes, fmt: str):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t, frame), format=fmt,
                                                         data=np.frombuffer(data, dtype=np.uint8).copy())

    def camera_info(self, t, frame, K: np.ndarray, size: tuple[int, int]):
        h, w = size
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        P = np.hstack([K, np.zeros((3, 1))]).reshape(-1)
        names = ("d", "k", "r", "p") if self.ros2 else ("D", "K", "R", "P")
        arrays = dict(zip(names, (np.array([0.1, -0.05, 0.0, 0.0, 0.0]), K.reshape(-1), np.eye(3).reshape(-1), P),
                          strict=True))
        return self.T["sensor_msgs/msg/CameraInfo"](header=self.header(t, frame), height=h, width=w,
                                                    distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi,
                                                    **arrays)

    def transform(self, t, parent, child, pose):
        V, Q = self.T["geometry_msgs/msg/Vector3"], self.T["geometry_msgs/msg/Quaternion"]
        tr, q = pose
        tf = self.T["geometry_msgs/msg/Transform"](translation=V(x=tr[0], y=tr[1], z=tr[2]),
                                                   rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3]))
        return self.T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child,
                                                            transform=tf)

    def tf(self, transforms):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def pose_stamped(self, t, frame, pose):
        P, Q = self.T["geometry_msgs/msg/Point"], self.T["geometry_msgs/msg/Quaternion"]
        tr, q = pose
        return self.T["geometry_msgs/msg/PoseStamped"](
            header=self.header(t, frame),
            pose=self.T["geometry_msgs/msg/Pose"](position=P(x=tr[0], y=tr[1], z=tr[2]),
                                                  orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3])))


def _compose(a, b):
    """(translation, quaternion) a * b."""
    ra = Rotation.from_quat(a[1])
    return ra.apply(b[0]) + a[0], (ra * Rotation.from_quat(b[1])).as_quat()


def write_synthetic_bag(path: str | Path, storage: str = "ros1", *, frames: int = 12, size: tuple[int, int] = (24, 32),
                        fps: float = 10.0, seed: int = 0, markers: tuple[int, ...] = (), drop: tuple[int, ...] = (),
                        gap_after: int | None = None, gap_s: float = 0.0,
                        cameras: tuple[str, ...] = ("front", "side", "wrist"), late: tuple[int, ...] = ()) -> BagTruth:
    """Write the recording to ``path`` (ROS1: a ``.bag``; rosbag2: a folder; bare mcap: a ``.mcap``).

    ``storage`` is ``ros1``, ``sqlite3``, ``mcap`` (rosbag2 folders) or ``bare-mcap``. ``markers``:
    frame indices at which an ``/episode_start`` marker is published; ``drop``: frame indices of
    the ``front`` camera left out (dropped frames); ``gap_after``/``gap_s``: a pause after that frame;
    ``cameras``: which of the three cameras to write; ``late``: frame indices whose ``front`` images
    are logged 0.5 s after their stamp (a slow driver).
    """
    path = Path(path)
    rng = np.random.default_rng(seed)
    ros2 = storage != "ros1"
    M = _Msgs(ros2)
    h, w = size
    period = int(round(1e9 / fps))
    frame_times = T0 + np.arange(frames, dtype=np.int64) * period
    if gap_after is not None:
        frame_times[gap_after + 1:] += int(gap_s * 1e9)
    joint_times = np.sort(np.concatenate([frame_times, frame_times + period // 2]))
    n_j = len(joint_times)
    phase = np.linspace(0, 2 * np.pi, n_j)
    joint_positions = 0.5 * np.sin(phase[:, None] + np.arange(8))
    joint_velocities = 0.1 * np.cos(phase[:, None] + np.arange(8))
    joint_efforts = rng.normal(size=(n_j, 8))
    tool = np.hstack([np.stack([0.4 + 0.1 * np.sin(phase), 0.1 * np.cos(phase), 0.3 + 0.05 * phase], axis=1),
                      Rotation.from_euler("xyz", np.stack([np.pi + 0 * phase, 0.2 * np.sin(phase), phase], 1)).as_quat()])
    gripper = np.clip(0.08 * np.cos(np.linspace(0, np.pi, frames)) + 0.0, 0.0, 0.08)
    action = rng.normal(size=(frames, 7))
    Ks = {name: np.array([[30.0 + k, 0, w / 2 - 0.5], [0, 30.0 + k, h / 2 - 0.5], [0, 0, 1]])
          for k, name in enumerate(("front", "side", "wrist")) if name in cameras}
    truth = BagTruth(frame_times, joint_times, joint_positions, joint_velocities, joint_efforts, tool, gripper, action,
                     K=Ks, marker_times=[int(frame_times[i]) - 1 for i in markers], size=size)

    msgs: list[tuple[str, str, int, object]] = []  # (topic, type, log time, message)

    def add(topic_key, msgtype, log_t, msg):
        msgs.append((TOPICS.get(topic_key, topic_key), msgtype, int(log_t), msg))

    statics = [M.transform(T0, "world", "base", BASE_IN_WORLD),
               M.transform(T0, "world", "front_optical", FRONT_EXTRINSIC),
               M.transform(T0, "tool0", "wrist_optical", WRIST_IN_TOOL)]
    add("/tf_static", "tf2_msgs/msg/TFMessage", T0 - period, M.tf(statics))
    add("instruction", "std_msgs/msg/String", T0 - period, M.T["std_msgs/msg/String"](data=truth.instruction))
    for name in cameras:
        frame = f"{name}_optical"
        add(f"{name}_info", "sensor_msgs/msg/CameraInfo", T0 - period, M.camera_info(T0 - period, frame, Ks[name], size))
    for i, t in enumerate(joint_times):
        add("joints", "sensor_msgs/msg/JointState", t + LOG_LAG, M.T["sensor_msgs/msg/JointState"](
            header=M.header(int(t), ""), name=list(JOINTS), position=joint_positions[i],
            velocity=joint_velocities[i], effort=joint_efforts[i]))
        pose = (tool[i, :3], tool[i, 3:])
        add("/tf", "tf2_msgs/msg/TFMessage", t + LOG_LAG, M.tf([M.transform(int(t), "base", "tool0", pose)]))
        add("eef", "geometry_msgs/msg/PoseStamped", t + LOG_LAG, M.pose_stamped(int(t), "base", pose))
    for i, t in enumerate(frame_times):
        t = int(t)
        v, u = np.mgrid[0:h, 0:w]
        rgb = np.stack([(u * 7 + i * 5) % 256, (v * 11 + i * 3) % 256, 128 + 100 * np.sin(u / 5 + v / 7 + i / 3)],
                       -1).astype(np.uint8)
        depth_m = (0.5 + 0.01 * u + 0.02 * v + 0.01 * i).astype(np.float32)
        if "front" in cameras and i not in drop:
            truth.rgb.setdefault("front", []).append(rgb)
            truth.depth.setdefault("front", []).append(np.round(depth_m * 1000).astype(np.uint16))
            lag = LOG_LAG + (500_000_000 if i in late else 0)
            add("front_image", "sensor_msgs/msg/Image", t + lag, M.image(t, "front_optical", rgb, "rgb8"))
            add("front_depth", "sensor_msgs/msg/Image", t + LOG_LAG,
                M.image(t, "front_optical", truth.depth["front"][-1], "16UC1"))
        if "side" in cameras:
            _side(add, M, truth, t, rgb, depth_m)
        if "wrist" in cameras:
            _wrist(add, M, truth, t, i, u, v, depth_m)
        add("gripper", "std_msgs/msg/Float32", t + LOG_LAG, M.T["std_msgs/msg/Float32"](data=float(gripper[i])))
        layout = M.T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        add("action", "std_msgs/msg/Float64MultiArray", t + LOG_LAG,
            M.T["std_msgs/msg/Float64MultiArray"](layout=layout, data=action[i]))
        add("blob", BLOB_TYPE, t + LOG_LAG, M.T[BLOB_TYPE](payload=np.arange(4, dtype=np.uint8), note="x"))
    for t in truth.marker_times:
        add("marker", "std_msgs/msg/Empty", t, M.T["std_msgs/msg/Empty"]())
    msgs.sort(key=lambda m: m[2])
    _write(path, storage, M, msgs)
    return truth


def _side(add, M: _Msgs, truth: BagTruth, t: int, rgb: np.ndarray, depth_m: np.ndarray) -> None:
    side = np.ascontiguousarray(rgb[::-1])
    truth.rgb.setdefault("side", []).append(side)
    truth.depth.setdefault("side", []).append(depth_m + 1.0)
    add("side_image", "sensor_msgs/msg/CompressedImage", t + LOG_LAG,
        M.compressed(t, "side_optical", _encode(side, "PNG"), "rgb8; png compressed bgr8"))
    add("side_depth", "sensor_msgs/msg/CompressedImage", t + LOG_LAG,
        M.compressed(t, "side_optical", _compressed_depth_32f(depth_m + 1.0), "32FC1; compressedDepth png"))


def _wrist(add, M: _Msgs, truth: BagTruth, t: int, i: int, u: np.ndarray, v: np.ndarray, depth_m: np.ndarray) -> None:
    wrist = np.stack([128 + 60 * np.sin(u / 4 + i / 3), 128 + 60 * np.cos(v / 4), 128 + 60 * np.sin((u + v) / 6)],
                     -1).astype(np.uint8)  # smooth: JPEG keeps it within a few levels
    truth.rgb.setdefault("wrist", []).append(wrist)
    truth.depth.setdefault("wrist", []).append(depth_m * 0.5)
    add("wrist_image", "sensor_msgs/msg/CompressedImage", t + LOG_LAG,
        M.compressed(t, "wrist_optical", _encode(wrist, "JPEG"), "jpeg"))
    add("wrist_depth", "sensor_msgs/msg/Image", t + LOG_LAG, M.image(t, "wrist_optical", depth_m * 0.5, "32FC1"))


def _write(path: Path, storage: str, M: _Msgs, msgs) -> None:
    ser = M.store.serialize_cdr if M.ros2 else M.store.serialize_ros1
    if storage == "ros1":
        writer = Writer1(path)
    elif storage in ("sqlite3", "mcap", "bare-mcap"):
        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        target = path.with_name(path.name + ".rosbag2") if storage == "bare-mcap" else path
        writer = Writer2(target, version=9, storage_plugin=plugin)
    else:
        raise ValueError(f"storage must be ros1, sqlite3, mcap or bare-mcap, not {storage!r}")
    with writer:
        conns = {}
        for topic, msgtype, _, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=M.store)
        for topic, msgtype, t, msg in msgs:
            writer.write(conns[topic], t, ser(msg, msgtype))
    if storage == "bare-mcap":
        inner = next(target.glob("*.mcap"))
        inner.rename(path)
        for p in target.iterdir():
            p.unlink()
        target.rmdir()
