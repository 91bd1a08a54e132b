"""Decoding deserialised ROS messages (rosbags objects) into episode arrays, ROS1 and ROS2 alike.

* Colour: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8, 8UC3 as bgr8) or
  ``sensor_msgs/CompressedImage`` (JPEG, PNG) -> ``(H, W, 3) uint8`` RGB, rows top-down.
* Depth: ``Image`` 16UC1/mono16 (millimetres) -> ``(H, W) uint16``; 32FC1 (metres) -> ``float32``;
  ``CompressedImage`` in image_transport's ``compressedDepth`` format (12-byte header + PNG; 16UC1
  stored as is, 32FC1 as quantised inverse depth) or a plain 16-bit PNG.
* ``CameraInfo`` -> K, D, model, size. ROS1 names the fields ``K/D``, ROS2 ``k/d``. ROS/OpenCV put
  pixel *centres* at integer coordinates; our convention (srvt_data.geometry) puts pixel u over
  [u, u+1) with its centre at u + 0.5, so the principal point moves by +0.5 px: cx + 0.5, cy + 0.5.
"""

from __future__ import annotations

import io
import re
import struct

import numpy as np
from PIL import Image as PILImage

from srvt_data.episode import Transform

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
STRING = "std_msgs/msg/String"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
# Messages whose first field is a std_msgs/Header: their stamp can be read from the raw bytes.
HEADER_FIRST = (IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, JOINT_STATE, POSE_STAMPED)

_COLOR_CHANNELS = {"rgb8": (3, False), "bgr8": (3, True), "8UC3": (3, True), "rgba8": (4, False),
                   "bgra8": (4, True), "mono8": (1, False), "8UC1": (1, False)}
_DEPTH_DTYPES = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}


class MessageError(ValueError):
    """A message that cannot be turned into episode data (one line, no path: the caller adds it)."""


def frame_name(frame_id: str) -> str:
    """TF frame ids without the leading slash of old ROS1 tf."""
    return frame_id.lstrip("/")


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time (ROS2 ``nanosec``, ROS1 via rosbags also ``nanosec``) -> ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def raw_header_stamp(raw: bytes | memoryview, ros2: bool) -> int:
    """The header stamp (ns) of a serialised header-first message, without deserialising it.

    ROS1: ``uint32 seq, uint32 sec, uint32 nsec``; CDR: a 4-byte encapsulation header (byte 1 is
    1 for little endian), then ``int32 sec, uint32 nanosec``.
    """
    if ros2:
        endian = "<" if raw[1] == 1 else ">"
        sec, nsec = struct.unpack_from(endian + "iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return sec * 1_000_000_000 + nsec


def _pixels(msg, dtype: np.dtype, channels: int) -> np.ndarray:
    """Image.data -> (H, W[, C]) honouring ``step`` (row padding) and ``is_bigendian``."""
    dtype = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < step * h:
        raise MessageError(f"{msg.encoding} image {w}x{h}: {data.size} bytes with step {step} (need {row} per row)")
    rows = data[: step * h].reshape(h, step)[:, :row]
    out = np.ascontiguousarray(rows).view(dtype).reshape((h, w, channels) if channels > 1 else (h, w))
    return out.astype(dtype.newbyteorder("="), copy=False)


def decode_color(msg, msgtype: str) -> np.ndarray:
    """Image or CompressedImage -> (H, W, 3) uint8 RGB."""
    if msgtype == COMPRESSED_IMAGE:
        fmt = msg.format.lower()
        if "compresseddepth" in fmt:
            raise MessageError(f"colour topic carries compressedDepth ({msg.format!r}); map it as depth")
        try:
            img = PILImage.open(io.BytesIO(np.asarray(msg.data, dtype=np.uint8).tobytes()))
            return np.asarray(img.convert("RGB"))
        except OSError as e:
            raise MessageError(f"compressed image ({msg.format!r}) does not decode: {e}") from None
    enc = msg.encoding
    if enc not in _COLOR_CHANNELS:
        raise MessageError(f"colour encoding {enc!r} is not supported (use one of {', '.join(_COLOR_CHANNELS)})")
    channels, bgr = _COLOR_CHANNELS[enc]
    px = _pixels(msg, np.uint8, channels)
    if channels == 1:
        return np.repeat(px[..., None], 3, axis=2)
    px = px[..., :3]
    return np.ascontiguousarray(px[..., ::-1] if bgr else px)


_DEPTH_FORMAT = re.compile(r"^\s*(?P<enc>[0-9A-Za-z]+)\s*;\s*compresseddepth(?:\s+(?P<codec>\w+))?", re.I)


def decode_depth(msg, msgtype: str) -> np.ndarray:
    """Image (16UC1 mm / 32FC1 m) or CompressedImage (compressedDepth / 16-bit png) -> depth array.

    Returns ``(H, W) uint16`` millimetres or ``(H, W) float32`` metres (NaN where invalid).
    """
    if msgtype == IMAGE:
        if msg.encoding not in _DEPTH_DTYPES:
            raise MessageError(f"depth encoding {msg.encoding!r} is not supported (16UC1 mm or 32FC1 m)")
        return _pixels(msg, np.dtype(_DEPTH_DTYPES[msg.encoding]), 1)
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    m = _DEPTH_FORMAT.match(msg.format)
    if m is None:  # image_transport "compressed" of a 16-bit image: a plain PNG
        return _png16(data, msg.format)
    enc, codec = m["enc"], (m["codec"] or "png").lower()
    if codec != "png":
        raise MessageError(f"compressedDepth codec {codec!r} is not supported (png only)")
    if len(data) < 12:
        raise MessageError("compressedDepth message shorter than its 12-byte header")
    quant_a, quant_b = struct.unpack_from("<ff", data, 4)
    raw = _png16(data[12:], msg.format)
    if enc.upper() in ("16UC1", "MONO16"):
        return raw
    if enc.upper() != "32FC1":
        raise MessageError(f"compressedDepth of {enc!r} is not supported (16UC1 or 32FC1)")
    with np.errstate(divide="ignore"):
        depth = (quant_a / (raw.astype(np.float32) - np.float32(quant_b))).astype(np.float32)
    depth[raw == 0] = np.nan
    return depth


def _png16(data: bytes, fmt: str) -> np.ndarray:
    try:
        img = PILImage.open(io.BytesIO(data))
        img.load()
    except OSError as e:
        raise MessageError(f"depth image ({fmt!r}) does not decode as PNG: {e}") from None
    arr = np.asarray(img)
    if arr.ndim != 2:
        raise MessageError(f"depth PNG ({fmt!r}) has {arr.shape[2]} channels, expected one 16-bit channel")
    return arr.astype(np.uint16, copy=False)


def camera_intrinsics(msg) -> dict:
    """CameraInfo -> ``{width, height, K (3, 3) in our pixel convention, D, distortion_model}``."""
    k = getattr(msg, "k", None)
    if k is None:
        k = msg.K
    d = getattr(msg, "d", None)
    if d is None:
        d = msg.D
    K = np.asarray(k, dtype=np.float64).reshape(3, 3).copy()
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise MessageError(f"camera_info has no intrinsics (K = {K.reshape(-1).tolist()})")
    K[0, 2] += 0.5  # ROS: pixel centres at integers; ours: at u + 0.5
    K[1, 2] += 0.5
    return {"width": int(msg.width), "height": int(msg.height), "K": K,
            "D": np.asarray(d, dtype=np.float64), "distortion_model": msg.distortion_model or "plumb_bob"}


def transform_of(tf) -> Transform:
    """geometry_msgs/Transform -> Transform."""
    t, r = tf.translation, tf.rotation
    return Transform(np.array([t.x, t.y, t.z]), np.array([r.x, r.y, r.z, r.w]))


def pose_of(pose) -> Transform:
    """geometry_msgs/Pose -> Transform."""
    p, o = pose.position, pose.orientation
    return Transform(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]))


_PATH_PART = re.compile(r"^(?P<name>[A-Za-z_]\w*)(?P<index>(?:\[-?\d+\])*)$")


def read_field(msg, path: str, joint: str | None = None):
    """The value at a dotted ``path`` (``position[0]``, ``header.stamp.sec``, ``data``).

    With ``joint``, the message must be a JointState and the last array is indexed by that name.
    """
    value = msg
    parts = path.split(".")
    for i, part in enumerate(parts):
        m = _PATH_PART.match(part)
        if m is None:
            raise MessageError(f"field path {path!r}: bad part {part!r}")
        try:
            value = getattr(value, m["name"])
        except AttributeError:
            names = [n for n in getattr(value, "__dataclass_fields__", {}) if not n.startswith("__")]
            raise MessageError(f"field {m['name']!r} of {path!r} not in the message (has {', '.join(names)})") from None
        for idx in re.findall(r"\[(-?\d+)\]", m["index"]):
            try:
                value = value[int(idx)]
            except (IndexError, TypeError):
                raise MessageError(f"field path {path!r}: index {idx} out of range") from None
        if joint is not None and i == len(parts) - 1:
            names = list(getattr(msg, "name", []))
            if joint not in names:
                raise MessageError(f"joint {joint!r} not in the message's names {names}")
            value = value[names.index(joint)]
    return value
