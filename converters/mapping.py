"""The mapping file of ``srvt-convert mcap --from rosbag``: which bag topics become which episode fields.

A mapping is a small YAML file (``srvt-convert mcap --inspect BAG`` proposes one)::

    world_frame: world                  # TF frame the episode is expressed in
    base_frame: base_link               # optional: robot base (EpisodeInfo.base_pose)
    cameras:
      front:                            # camera name in the episode ([A-Za-z0-9_]+)
        image: /camera/color/image_raw          # sensor_msgs/Image or CompressedImage (jpeg/png)
        depth: /camera/aligned_depth/image_raw  # Image 16UC1 (mm) / 32FC1 (m), or compressedDepth
        camera_info: /camera/color/camera_info
        frame: camera_color_optical_frame       # optional; default: the camera_info frame_id
        extrinsic:                              # optional fixed calibration instead of TF
          parent: world                         # camera-to-parent, OpenCV optical axes
          translation: [0.5, 0.0, 1.2]
          rotation: [1.0, 0.0, 0.0, 0.0]        # quaternion x, y, z, w
    joints: {topic: /joint_states, names: [joint1, joint2]}   # names: optional subset and order
    eef: {frame: tool0}                 # from /tf + /tf_static; or {topic: /eef_pose} (PoseStamped)
    gripper: {topic: /gripper/joint_states, field: position, joint: finger_joint,
              scale: 1.0, offset: 0.0, close_below: 0.01, open_above: 0.02}
    instruction: "put the cube in the bowl"   # or {topic: /instruction} (std_msgs/String)
    action: {topic: /arm/command, field: data}  # optional; default: the next step's eef pose
    sync: {reference: /camera/color/image_raw, method: nearest, tolerance: 0.05, stamp: header}
    split: {by: whole}                  # whole | gap (gap: seconds) | marker (marker: topic)
    episode: {task: pick_cube, robot: xArm7, fps: null}

``load_mapping(path)`` returns a :class:`Mapping`; every problem (an unknown key, a wrong type, a
value out of range) raises :class:`MappingError` with one line naming the file and the key.
"""

from __future__ import annotations

import re
import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import yaml

_CAMERA_NAME = re.compile(r"^[A-Za-z0-9_]+$")


class MappingError(ValueError):
    """A bad mapping file; ``str()`` is one line naming the file, the key and the problem."""


@dataclass
class FixedExtrinsic:
    """A calibrated camera pose: camera optical frame (OpenCV axes) in ``parent``."""

    translation: list[float]
    rotation: list[float]
    parent: str = ""  # empty: the mapping's world_frame


@dataclass
class CameraMapping:
    image: str | None = None
    depth: str | None = None
    camera_info: str | None = None
    frame: str | None = None
    extrinsic: FixedExtrinsic | None = None


@dataclass
class JointsMapping:
    topic: str
    names: list[str] | None = None


@dataclass
class EefMapping:
    """End-effector pose: the TF frame ``frame`` in the world, or a PoseStamped ``topic``."""

    frame: str | None = None
    topic: str | None = None


@dataclass
class GripperMapping:
    """``width = value * scale + offset`` (metres) with ``value`` read at ``field`` of ``topic``.

    ``field`` is a dotted path with optional indices (``position[0]``, ``data``); for a JointState
    ``joint`` picks the entry by name. The closed state follows a hysteresis: it closes when the
    width falls below ``close_below`` and opens again when it rises above ``open_above``.
    """

    topic: str
    field: str = "position"
    joint: str | None = None
    scale: float = 1.0
    offset: float = 0.0
    close_below: float = 0.01
    open_above: float = 0.02


@dataclass
class TopicField:
    topic: str
    field: str = "data"


@dataclass
class SyncPolicy:
    """How messages are matched to steps.

    Steps happen at the messages of ``reference`` (default: the first camera's image topic, else
    the joint states). Other streams are sampled at each step time: ``nearest`` takes the closest
    message within ``tolerance`` seconds; ``interpolate`` interpolates low-dimensional streams
    (joints, gripper, TF: slerp for rotations) between bracketing messages at most 2 x tolerance
    apart (images are always nearest). ``stamp`` chooses header stamps or bag log times.
    """

    reference: str | None = None
    method: Literal["nearest", "interpolate"] = "nearest"
    tolerance: float = 0.05
    stamp: Literal["header", "log"] = "header"


@dataclass
class SplitPolicy:
    """``whole``: one episode per bag; ``gap``: a new episode after ``gap`` seconds without a
    reference message; ``marker``: a new episode at every message on ``marker``."""

    by: Literal["whole", "gap", "marker"] = "whole"
    gap: float = 2.0
    marker: str | None = None


@dataclass
class EpisodeDefaults:
    task: str = ""
    robot: str = ""
    controller: str = ""
    fps: float | None = None  # default: the reference stream's median rate


@dataclass
class Mapping:
    cameras: dict[str, CameraMapping] = field(default_factory=dict)
    world_frame: str = "world"
    base_frame: str | None = None
    joints: JointsMapping | None = None
    eef: EefMapping | None = None
    gripper: GripperMapping | None = None
    instruction: str | TopicField | None = None
    action: TopicField | None = None
    sync: SyncPolicy = field(default_factory=SyncPolicy)
    split: SplitPolicy = field(default_factory=SplitPolicy)
    episode: EpisodeDefaults = field(default_factory=EpisodeDefaults)
    source: str = ""  # the file it was loaded from (not a YAML key)

    def topics(self) -> dict[str, str]:
        """Every topic the mapping reads, as ``{topic: the key that names it}``."""
        out: dict[str, str] = {}
        for name, cam in self.cameras.items():
            for key in ("image", "depth", "camera_info"):
                if getattr(cam, key):
                    out[getattr(cam, key)] = f"cameras.{name}.{key}"
        for key, value in (("joints", self.joints), ("eef", self.eef), ("gripper", self.gripper),
                           ("action", self.action), ("instruction", self.instruction)):
            topic = getattr(value, "topic", None)
            if topic:
                out.setdefault(topic, f"{key}.topic")
        if self.sync.reference:
            out.setdefault(self.sync.reference, "sync.reference")
        if self.split.by == "marker" and self.split.marker:
            out.setdefault(self.split.marker, "split.marker")
        return out

    @property
    def uses_tf(self) -> bool:
        return bool((self.eef and self.eef.frame) or self.base_frame
                    or any(c.extrinsic is None or c.extrinsic.parent not in ("", self.world_frame)
                           for c in self.cameras.values()))


# --- loading ------------------------------------------------------------------------------------


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp) if a is not type(None))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is list:
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    if origin is dict:
        return "a mapping"
    if isinstance(tp, type) and hasattr(tp, "__dataclass_fields__"):
        return "a mapping"
    return {str: "a string", float: "a number", int: "an integer", bool: "true/false"}.get(tp, str(tp))


def _convert(tp: Any, value: Any, where: str, src: str) -> Any:
    """Check ``value`` against the type hint ``tp`` and build dataclasses; raise MappingError."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _convert(arg, value, where, src)
            except MappingError as e:
                errors.append(e)
        if len(errors) == 1:
            raise errors[0]
        raise MappingError(f"{src}: {where} must be {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise MappingError(f"{src}: {where} must be {_type_name(tp)}, got {value!r}")
        return value
    if origin is list:
        if not isinstance(value, list):
            raise MappingError(f"{src}: {where} must be {_type_name(tp)}, got {value!r}")
        (item,) = typing.get_args(tp)
        return [_convert(item, v, f"{where}[{i}]", src) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise MappingError(f"{src}: {where} must be a mapping, got {value!r}")
        _, item = typing.get_args(tp)
        return {str(k): _convert(item, v, f"{where}.{k}", src) for k, v in value.items()}
    if isinstance(tp, type) and hasattr(tp, "__dataclass_fields__"):
        return _build(tp, value, where, src)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MappingError(f"{src}: {where} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise MappingError(f"{src}: {where} must be a string, got {value!r}")
        return value
    if tp is bool and not isinstance(value, bool):
        raise MappingError(f"{src}: {where} must be true/false, got {value!r}")
    return value


def _build(cls: type, data: Any, where: str, src: str) -> Any:
    if not isinstance(data, dict):
        raise MappingError(f"{src}: {where or 'the file'} must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls) if f.name != "source"]
    prefix = f"{where}." if where else ""
    unknown = [k for k in data if k not in names]
    if unknown:
        raise MappingError(f"{src}: unknown key {prefix}{unknown[0]} (expected one of: {', '.join(names)})")
    kwargs = {}
    for f in fields(cls):
        if f.name in data:
            kwargs[f.name] = _convert(hints[f.name], data[f.name], prefix + f.name, src)
        elif f.default is MISSING and f.default_factory is MISSING:
            raise MappingError(f"{src}: {prefix}{f.name} is required")
    return cls(**kwargs)


def _validate(m: Mapping, src: str) -> None:
    for name, cam in m.cameras.items():
        if not _CAMERA_NAME.match(name):
            raise MappingError(f"{src}: camera name {name!r} must match [A-Za-z0-9_]+")
        if not (cam.image or cam.depth):
            raise MappingError(f"{src}: cameras.{name} needs an image or a depth topic")
        ext = cam.extrinsic
        if ext is not None and (len(ext.translation) != 3 or len(ext.rotation) != 4):
            raise MappingError(f"{src}: cameras.{name}.extrinsic needs translation [x, y, z] and rotation [qx, qy, qz, qw]")
        if ext is not None and abs(sum(q * q for q in ext.rotation) - 1.0) > 1e-3:
            raise MappingError(f"{src}: cameras.{name}.extrinsic.rotation must be a unit quaternion (x, y, z, w)")
    if m.gripper and m.gripper.close_below > m.gripper.open_above:
        raise MappingError(f"{src}: gripper.close_below ({m.gripper.close_below}) must not exceed "
                           f"gripper.open_above ({m.gripper.open_above})")
    if m.eef and bool(m.eef.frame) == bool(m.eef.topic):
        raise MappingError(f"{src}: eef needs exactly one of frame (TF) or topic (PoseStamped)")
    if m.sync.tolerance <= 0:
        raise MappingError(f"{src}: sync.tolerance must be positive (seconds), got {m.sync.tolerance}")
    if m.split.by == "marker" and not m.split.marker:
        raise MappingError(f"{src}: split.by marker needs split.marker (a topic)")
    if m.split.by == "gap" and m.split.gap <= 0:
        raise MappingError(f"{src}: split.gap must be positive (seconds), got {m.split.gap}")
    if m.episode.fps is not None and m.episode.fps <= 0:
        raise MappingError(f"{src}: episode.fps must be positive, got {m.episode.fps}")
    if not (m.cameras or m.joints or m.sync.reference):
        raise MappingError(f"{src}: map at least one camera or the joint states (nothing to import)")


def mapping_from_dict(data: Any, source: str = "<mapping>") -> Mapping:
    """Build and validate a Mapping from parsed YAML (``source`` names it in errors)."""
    if data is None:
        data = {}
    m = _build(Mapping, data, "", source)
    m.source = source
    _validate(m, source)
    return m


def load_mapping(path: str | Path) -> Mapping:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise MappingError(f"{path}: cannot read the mapping file ({e.strerror or e})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark else ""
        raise MappingError(f"{path}: not valid YAML{at} ({getattr(e, 'problem', None) or e})") from None
    return mapping_from_dict(data, str(path))


# --- the proposal printed by `srvt-convert mcap --inspect` ---------------------------------------


@dataclass
class BagOverview:
    """What ``--inspect`` learnt from a bag: topics ``(name, type, count, rate Hz)``, the TF tree
    (``child -> parent``, static children) and the joint names of each JointState topic."""

    topics: list[tuple[str, str, int, float]]
    tf_parents: dict[str, str] = field(default_factory=dict)
    tf_static: set[str] = field(default_factory=set)
    joint_names: dict[str, list[str]] = field(default_factory=dict)
    frame_ids: dict[str, str] = field(default_factory=dict)  # topic -> header frame_id (cameras)


_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_EEF_HINTS = ("tcp", "tool", "eef", "ee_link", "end_effector", "grip", "hand", "flange", "wrist")


def _camera_name(namespace: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]+", "_", namespace.strip("/")).strip("_")
    return name or "camera"


def _propose_cameras(ov: BagOverview) -> dict[str, dict]:
    types = {t: ty for t, ty, _, _ in ov.topics}
    images = [t for t, ty in types.items() if ty in _IMAGE_TYPES]
    infos = [t for t, ty in types.items() if ty == "sensor_msgs/msg/CameraInfo"]
    colour = [t for t in images if "depth" not in t.lower()]
    depth = [t for t in images if "depth" in t.lower()]

    def rank(topic: str) -> tuple:  # raw before compressed, rectified colour first
        return ("compressed" in topic.lower(), "rect" not in topic, "image_raw" not in topic, topic)

    cams: dict[str, dict] = {}
    used_depth: set[str] = set()
    for info in sorted(infos):
        ns = info.rsplit("/", 1)[0]
        mine = sorted((t for t in colour if t.startswith(ns + "/")), key=rank)
        if not mine:
            continue
        top = "/" + ns.strip("/").split("/")[0]
        mine_depth = sorted((t for t in depth if t.startswith(top + "/") and t not in used_depth),
                            key=lambda t: ("aligned" not in t, "compressed" in t.lower(), t))
        cam = {"image": mine[0], "camera_info": info}
        if mine_depth:
            cam["depth"] = mine_depth[0]
            used_depth.add(mine_depth[0])
        cams[_camera_name(ns)] = cam
    return cams


def propose_mapping(ov: BagOverview) -> str:
    """A mapping YAML for the bag, with comments; it loads with :func:`mapping_from_dict`."""
    types = {t: ty for t, ty, _, _ in ov.topics}
    counts = {t: n for t, _, n, _ in ov.topics}
    cams = _propose_cameras(ov)
    joints = sorted((t for t, ty in types.items() if ty == "sensor_msgs/msg/JointState"), key=lambda t: -counts[t])
    frames = set(ov.tf_parents) | set(ov.tf_parents.values())
    roots = sorted({p for p in ov.tf_parents.values() if p not in ov.tf_parents})
    leaves = sorted(c for c in ov.tf_parents if c not in set(ov.tf_parents.values()))
    eef = next((f for hint in _EEF_HINTS for f in leaves + sorted(frames) if hint in f.lower()), None)
    base = next((f for f in sorted(frames) if "base" in f.lower() and f not in roots), None)
    texts = [t for t, ty in types.items() if ty == "std_msgs/msg/String"]
    instruction = next((t for t in texts if any(k in t.lower() for k in ("instruction", "task", "language", "prompt"))), None)

    out = ["# srvt-convert mcap mapping, proposed by --inspect: check every line before importing.",
           f"world_frame: {roots[0] if roots else 'world'}" + ("" if roots else "   # no TF in this bag")]
    if base:
        out.append(f"base_frame: {base}")
    if cams:
        out.append("cameras:")
        for name, cam in cams.items():
            out.append(f"  {name}:")
            for key in ("image", "depth", "camera_info"):
                if key in cam:
                    out.append(f"    {key}: {cam[key]}")
            frame = ov.frame_ids.get(cam["camera_info"], "")
            if frame and frame.lstrip("/") in frames:
                out.append(f"    frame: {frame.lstrip('/')}   # pose from TF")
            else:
                out.append(f"    extrinsic:   # no TF for frame {frame or '?'}: fill in the calibration "
                           "(camera optical frame in world_frame)")
                out.append("      translation: [0.0, 0.0, 0.0]")
                out.append("      rotation: [0.0, 0.0, 0.0, 1.0]")
    else:
        out.append("cameras: {}   # no Image/CompressedImage topic with a CameraInfo beside it")
    if joints:
        out.append(f"joints: {{topic: {joints[0]}}}")
        fingers = [n for n in ov.joint_names.get(joints[0], []) if "finger" in n.lower() or "gripper" in n.lower()]
        if fingers:
            out.append(f"gripper: {{topic: {joints[0]}, field: position, joint: {fingers[0]}, "
                       "close_below: 0.01, open_above: 0.02}   # check the thresholds (metres)")
    if eef:
        out.append(f"eef: {{frame: {eef}}}")
    elif leaves:
        out.append(f"# eef: {{frame: ...}}   # TF leaves: {', '.join(leaves[:8])}")
    out.append(f"instruction: {{topic: {instruction}}}" if instruction else 'instruction: ""   # the task in words')
    reference = next(iter(cams.values()))["image"] if cams else (joints[0] if joints else None)
    if reference is None:
        chatter = {"/rosout", "/rosout_agg", "/parameter_events"}
        candidates = {t: n for t, n in counts.items() if t not in chatter} or counts
        reference = max(candidates, key=candidates.get) if candidates else None
    out.append(f"sync: {{reference: {reference}, method: nearest, tolerance: 0.05, stamp: header}}")
    out.append("split: {by: whole}   # or {by: gap, gap: 2.0} or {by: marker, marker: /topic}")
    out.append("episode: {task: '', robot: ''}")
    return "\n".join(out) + "\n"
