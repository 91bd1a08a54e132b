"""Episode files: one episode per MCAP file, Foxglove protobuf schemas (layout in srvt_data.topics).

* ``EpisodeWriter`` streams steps into ``NAME.mcap.part`` and renames it to ``NAME.mcap`` on
  ``finish()``. Chunks are closed only between steps, so a killed writer leaves a ``.part`` whose
  complete chunks hold complete steps: ``salvage()`` recovers them.
* ``EpisodeReader`` validates the layout on open and streams steps chunk by chunk (bounded memory),
  optionally over a time range and a camera subset.
* ``rewrite_annotations()`` replaces the key-pose annotations by copying every other record
  byte-for-byte into a new file and renaming it over the old one.

Every problem with an input file raises ``EpisodeFormatError(path, message)``.
"""

from __future__ import annotations

import io
import json
import mimetypes
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from srvt_data import schemas as pb
from srvt_data import topics as T
from srvt_data.episode import (
    CameraFrame,
    CameraInfo,
    Episode,
    EpisodeInfo,
    EpisodeMeta,
    KeyPose,
    Step,
    Transform,
)

LIBRARY = "srvt_data 0.1"
MCAP_MAGIC = MCAP0_MAGIC
COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
DEFAULT_CHUNK_BYTES = 4 << 20
_NEVER = 1 << 62  # chunk size handed to mcap.Writer: we close chunks ourselves, between steps
_DEPTH_ENCODINGS = {np.dtype("<f4"): "32FC1", np.dtype("<u2"): "16UC1"}
_DEPTH_DTYPES = {v: k for k, v in _DEPTH_ENCODINGS.items()}
_SCHEMA_CLASSES = {
    cls.DESCRIPTOR.full_name: cls
    for cls in (
        pb.RawImage, pb.CompressedImage, pb.CameraCalibration, pb.FrameTransforms, pb.JointStates,
        pb.PoseInFrame, pb.Log, pb.Gripper, pb.Action, pb.FloatArray, pb.Instruction, pb.KeyPoses,
    )
}


class EpisodeFormatError(Exception):
    """A file that is not a valid episode; ``str()`` is one line naming the file and the problem."""

    def __init__(self, path: str | os.PathLike, message: str):
        self.path = Path(path)
        self.message = message
        super().__init__(f"{self.path}: {message}")


def part_path(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".part")


# --- metadata records ---------------------------------------------------------------------------


def meta_to_record(meta: EpisodeMeta) -> dict[str, str]:
    """EpisodeMeta -> the string map of the ``episode`` metadata record (floats via repr: exact)."""
    out: dict[str, str] = {}
    for f in fields(EpisodeMeta):
        value = getattr(meta, f.name)
        if f.name == "extra" or value is None:
            continue
        if isinstance(value, bool):
            out[f.name] = "true" if value else "false"
        elif isinstance(value, float):
            out[f.name] = repr(value)
        else:
            out[f.name] = str(value)
    out.update({f"extra.{k}": v for k, v in meta.extra.items()})
    return out


def meta_from_record(record: dict[str, str]) -> EpisodeMeta:
    known = {f.name for f in fields(EpisodeMeta)}
    kw: dict = {"extra": {k[6:]: v for k, v in record.items() if k.startswith("extra.")}}
    for key, value in record.items():
        if key not in known or key == "extra":
            continue
        if key == "fps":
            kw[key] = float(value)
        elif key in ("seed", "steps"):
            kw[key] = int(value)
        elif key == "success":
            kw[key] = value == "true"
        else:
            kw[key] = value
    kw.setdefault("id", "")
    kw.setdefault("task", "")
    return EpisodeMeta(**kw)


# --- message builders ---------------------------------------------------------------------------


def _frame_transform(msg, t: int, parent: str, child: str, tf: Transform) -> None:
    ft = msg.transforms.add(parent_frame_id=parent, child_frame_id=child)
    ft.timestamp.FromNanoseconds(t)
    x, y, z = tf.translation.tolist()
    ft.translation.x, ft.translation.y, ft.translation.z = x, y, z
    qx, qy, qz, qw = tf.rotation.tolist()
    ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = qx, qy, qz, qw


def _transform_of(ft) -> Transform:
    return Transform(
        np.array([ft.translation.x, ft.translation.y, ft.translation.z]),
        np.array([ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w]),
    )


def _keyposes_msg(t: int, key_poses: Iterable[KeyPose]):
    msg = pb.KeyPoses()
    msg.timestamp.FromNanoseconds(t)
    for kp in key_poses:
        m = msg.key_poses.add(index=kp.index, method=kp.method, reason=kp.reason)
        m.time.FromNanoseconds(kp.time_ns)
    return msg


def _keyposes_of(msg) -> list[KeyPose]:
    return [KeyPose(k.index, k.time.ToNanoseconds(), k.method, k.reason) for k in msg.key_poses]


def _varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


class RawImageView:
    """A ``foxglove.RawImage`` whose pixels stay in their numpy array until serialisation.

    ``SerializeToString()`` gives bytes that parse as the full RawImage (protobuf accepts fields in
    any order, so ``data`` goes after the others), copying the pixels once instead of three times
    (``tobytes``, the message field, the serialisation). It has the message's ``DESCRIPTOR``, so
    schema registration (ours and ``mcap_protobuf``'s) treats it as a RawImage.
    """

    DESCRIPTOR = pb.RawImage.DESCRIPTOR
    _DATA_TAG = _varint((DESCRIPTOR.fields_by_name["data"].number << 3) | 2)  # wire type 2: length-delimited

    def __init__(self, t: int, frame_id: str, array: np.ndarray, encoding: str):
        self.array = np.ascontiguousarray(array)
        self.header = pb.RawImage(frame_id=frame_id, width=self.array.shape[1], height=self.array.shape[0],
                                  encoding=encoding, step=self.array.strides[0])
        self.header.timestamp.FromNanoseconds(t)

    def SerializeToString(self) -> bytes:  # noqa: N802 (protobuf's name)
        pixels = self.array.reshape(-1).view(np.uint8)  # a flat byte view, no copy
        return b"".join((self.header.SerializeToString(), self._DATA_TAG, _varint(pixels.nbytes), pixels))

    def to_message(self):
        """The equivalent protobuf message (a copy of the pixels)."""
        msg = pb.RawImage()
        msg.CopyFrom(self.header)
        msg.data = self.array.tobytes()
        return msg


# --- low-level sink shared by the writer, the rewriter and salvage ---------------------------------


class _McapSink:
    """An mcap.Writer whose chunks close only at step boundaries (after ``chunk_bytes``)."""

    def __init__(self, stream, compression: str, chunk_bytes: int):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, not {compression!r}")
        self.writer = Writer(stream, chunk_size=_NEVER, compression=COMPRESSIONS[compression])
        self.writer.start(profile="", library=LIBRARY)
        self.chunk_bytes = chunk_bytes
        self._pending = 0
        self._schema_ids: dict[tuple[str, bytes], int] = {}
        self._channel_ids: dict[str, int] = {}

    def schema(self, name: str, data: bytes) -> int:
        key = (name, data)
        if key not in self._schema_ids:
            self._schema_ids[key] = self.writer.register_schema(name=name, encoding="protobuf", data=data)
        return self._schema_ids[key]

    def channel(self, topic: str, schema_id: int, metadata: dict[str, str] | None = None,
                encoding: str = "protobuf") -> int:
        if topic not in self._channel_ids:
            self._channel_ids[topic] = self.writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=schema_id, metadata=metadata or {}
            )
        return self._channel_ids[topic]

    def has_channel(self, topic: str) -> bool:
        return topic in self._channel_ids

    def message(self, channel_id: int, t: int, data: bytes, sequence: int = 0, publish_time: int | None = None) -> None:
        self.writer.add_message(channel_id, log_time=t, data=data,
                                publish_time=t if publish_time is None else publish_time, sequence=sequence)
        self._pending += len(data)

    def step_boundary(self) -> None:
        """Called between steps: close the chunk once it is large enough."""
        if self._pending >= self.chunk_bytes:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Close the chunk now (keeps small per-episode records in chunks of their own, so a
        reader opening the file decompresses a few hundred bytes instead of a full chunk)."""
        self.writer.flush()
        self._pending = 0


class _TypedSink(_McapSink):
    """Adds protobuf-message convenience on top of the raw sink."""

    _fds_cache: dict[str, bytes] = {}

    def typed_channel(self, topic: str, cls, metadata: dict[str, str] | None = None) -> int:
        name = cls.DESCRIPTOR.full_name
        data = self._fds_cache.get(name)
        if data is None:
            data = self._fds_cache[name] = pb.file_descriptor_set(cls)
        return self.channel(topic, self.schema(name, data), metadata)

    def write(self, topic: str, msg, t: int, sequence: int = 0, metadata: dict[str, str] | None = None) -> None:
        self.message(self.typed_channel(topic, type(msg), metadata), t, msg.SerializeToString(), sequence)


def step_messages(info: EpisodeInfo, step: Step, rgb_format: str = "raw") -> list[tuple[str, object, dict | None]]:
    """The protobuf messages of one step as ``(topic, message, channel metadata)``, in write order.

    The caller has validated the step against ``info`` (EpisodeWriter.write_step does).
    """
    t = int(step.time_ns)
    out: list[tuple[str, object, dict | None]] = []

    js = pb.JointStates()
    js.timestamp.FromNanoseconds(t)
    efforts = step.joint_efforts.tolist() if len(step.joint_efforts) else None
    for i, (name, p, v) in enumerate(zip(info.joint_names, step.joint_positions.tolist(),
                                         step.joint_velocities.tolist(), strict=True)):
        j = js.joints.add(name=name, position=p, velocity=v)
        if efforts is not None:
            j.effort = efforts[i]
    out.append((T.JOINT_STATES, js, None))

    pose = pb.PoseInFrame(frame_id=info.eef_frame)
    pose.timestamp.FromNanoseconds(t)
    x, y, z = step.eef_pose.translation.tolist()
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
    qx, qy, qz, qw = step.eef_pose.rotation.tolist()
    pose.pose.orientation.x, pose.pose.orientation.y = qx, qy
    pose.pose.orientation.z, pose.pose.orientation.w = qz, qw
    out.append((T.EEF_POSE, pose, None))

    grip = pb.Gripper(width=float(step.gripper_width), closed=bool(step.gripper_closed))
    grip.timestamp.FromNanoseconds(t)
    out.append((T.GRIPPER, grip, None))

    act = pb.Action(values=step.action.tolist())
    act.timestamp.FromNanoseconds(t)
    out.append((T.ACTION, act, None))

    if step.sim_state is not None:
        sim = pb.FloatArray(data=step.sim_state.tolist())
        sim.timestamp.FromNanoseconds(t)
        out.append((T.SIM_STATE, sim, None))

    tf = pb.FrameTransforms()
    _frame_transform(tf, t, info.eef_frame, T.EEF_FRAME, step.eef_pose)
    for name, frame in step.cameras.items():
        cam = info.cameras[name]
        if cam.extrinsic is None:
            _frame_transform(tf, t, T.WORLD_FRAME, cam.frame_id, frame.extrinsic)
        if frame.rgb is not None:
            if rgb_format == "png":
                msg = pb.CompressedImage(frame_id=cam.frame_id, format="png", data=_encode_png(frame.rgb))
                msg.timestamp.FromNanoseconds(t)
            else:
                msg = RawImageView(t, cam.frame_id, frame.rgb, "rgb8")
            out.append((T.color_topic(name), msg, None))
        if frame.depth is not None:
            encoding = _DEPTH_ENCODINGS[frame.depth.dtype]
            metadata = {"unit": "m" if encoding == "32FC1" else "mm", "depth_scale": repr(float(cam.depth_scale))}
            out.append((T.depth_topic(name), RawImageView(t, cam.frame_id, frame.depth, encoding), metadata))
    out.append((T.TF, tf, None))
    return out


# --- writer -----------------------------------------------------------------------------------


class EpisodeWriter:
    """Stream one episode into ``path`` (via ``path.part``).

    >>> with EpisodeWriter("ep.mcap", info) as w:
    ...     for step in steps: w.write_step(step)
    ...     w.finish(success=True, key_poses=[...])

    Leaving the ``with`` block without ``finish()`` (an exception, Ctrl-C) deletes the ``.part``;
    a killed process leaves it behind for ``salvage()``.
    """

    def __init__(self, path: str | os.PathLike, info: EpisodeInfo, *, compression: str = "lz4",
                 chunk_bytes: int = DEFAULT_CHUNK_BYTES, rgb_format: str = "raw"):
        if rgb_format not in ("raw", "png"):
            raise ValueError(f"rgb_format must be 'raw' or 'png', not {rgb_format!r}")
        self.path = Path(path)
        if not (np.isfinite(info.meta.fps) and info.meta.fps > 0):
            raise ValueError(f"{self.path}: fps must be a positive number, not {info.meta.fps!r}")
        self.part = part_path(self.path)
        self.info = info
        self.rgb_format = rgb_format
        self._index = -1
        self._time: int | None = None
        self._count = 0
        self._done = False
        self.part.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.part, "wb")
        try:
            self._sink = _TypedSink(self._file, compression, chunk_bytes)
            self._open_records()
        except BaseException:
            self.abort()
            raise

    def _open_records(self) -> None:
        info, sink = self.info, self._sink
        sink.typed_channel(T.JOINT_STATES, pb.JointStates, {"names": json.dumps(info.joint_names)})
        sink.typed_channel(T.EEF_POSE, pb.PoseInFrame, {"frame_id": info.eef_frame})
        sink.typed_channel(T.GRIPPER, pb.Gripper)
        sink.typed_channel(T.ACTION, pb.Action, {"names": json.dumps(info.action_names), "space": info.action_space})
        for cam in info.cameras.values():
            sink.typed_channel(T.camera_info_topic(cam.name), pb.CameraCalibration,
                               {"depth_scale": repr(float(cam.depth_scale)),
                                "moving": "true" if cam.extrinsic is None else "false"})
        sink.writer.add_metadata("sim", dict(info.sim))
        sink.writer.add_metadata("episode", meta_to_record(info.meta))
        for name, data in info.attachments.items():
            media = mimetypes.guess_type(name)[0] or "application/octet-stream"
            sink.writer.add_attachment(create_time=0, log_time=0, name=name, media_type=media, data=bytes(data))

    def _episode_messages(self, t: int) -> None:
        """Messages written once, at the first step's time: instruction, calibration, static TF."""
        info, sink = self.info, self._sink
        msg = pb.Instruction(text=info.instruction)
        msg.timestamp.FromNanoseconds(t)
        sink.write(T.INSTRUCTION, msg, t)
        tf = pb.FrameTransforms()
        _frame_transform(tf, t, T.WORLD_FRAME, T.BASE_FRAME, info.base_pose)
        for cam in info.cameras.values():
            cal = pb.CameraCalibration(frame_id=cam.frame_id, width=cam.width, height=cam.height,
                                       distortion_model=cam.distortion_model, D=cam.D.tolist(),
                                       K=cam.K.reshape(-1).tolist(), R=np.eye(3).reshape(-1).tolist())
            cal.P.extend(np.hstack([cam.K, np.zeros((3, 1))]).reshape(-1).tolist())
            cal.timestamp.FromNanoseconds(t)
            sink.write(T.camera_info_topic(cam.name), cal, t)
            if cam.extrinsic is not None:
                _frame_transform(tf, t, T.WORLD_FRAME, cam.frame_id, cam.extrinsic)
        sink.write(T.TF_STATIC, tf, t)
        sink.close_chunk()

    def write_step(self, step: Step) -> None:
        t = int(step.time_ns)
        if step.index <= self._index:
            raise ValueError(f"{self.path}: step index {step.index} after {self._index}: indices must increase")
        if self._time is not None and t <= self._time:
            raise ValueError(f"{self.path}: step {step.index} time {t} ns is not after the previous step's {self._time}")
        if t < 0:
            raise ValueError(f"{self.path}: step {step.index} has a negative time")
        if len(step.joint_positions) != len(self.info.joint_names):
            raise ValueError(f"{self.path}: step {step.index} has {len(step.joint_positions)} joint positions "
                             f"for {len(self.info.joint_names)} joint names")
        for name, frame in step.cameras.items():
            self._check_frame(step.index, name, frame)
        if self._count == 0:
            self._episode_messages(t)
        for topic, msg, metadata in step_messages(self.info, step, self.rgb_format):
            self._sink.write(topic, msg, t, step.index, metadata)
        self._sink.step_boundary()
        self._index, self._time = step.index, t
        self._count += 1

    def _check_frame(self, seq: int, name: str, frame: CameraFrame) -> None:
        cam = self.info.cameras.get(name)
        if cam is None:
            raise ValueError(f"{self.path}: camera {name!r} is not in the episode's cameras {sorted(self.info.cameras)}")
        if frame.rgb is None and frame.depth is None:
            raise ValueError(f"{self.path}: camera {name!r} frame at step {seq} has no image; leave it out of Step.cameras")
        if cam.extrinsic is None and frame.extrinsic is None:
            raise ValueError(f"{self.path}: moving camera {name!r} needs a per-frame extrinsic")
        if cam.extrinsic is not None and frame.extrinsic is not None:
            raise ValueError(f"{self.path}: camera {name!r} is fixed; its extrinsic lives in CameraInfo")
        shape = (cam.height, cam.width)
        rgb, depth = frame.rgb, frame.depth
        if rgb is not None and (rgb.dtype != np.uint8 or rgb.shape != (*shape, 3)):
            raise ValueError(f"{self.path}: camera {name!r} rgb must be uint8 {(*shape, 3)}, got {rgb.dtype} {rgb.shape}")
        if depth is not None and (depth.dtype not in _DEPTH_ENCODINGS or depth.shape != shape):
            raise ValueError(f"{self.path}: camera {name!r} depth must be float32 (m) or uint16 (mm) "
                             f"{shape}, got {depth.dtype} {depth.shape}")

    def finish(self, success: bool | None = None, key_poses: list[KeyPose] | None = None,
               expert_waypoints: list[KeyPose] | None = None) -> Path:
        """Write annotations and final metadata, close the file and rename it into place."""
        if self._done:
            raise RuntimeError(f"{self.path}: finish() called twice")
        t = self._time if self._time is not None else 0
        if self._count == 0:
            self._episode_messages(t)
        _write_annotations(self._sink, t, key_poses, expert_waypoints)
        meta = self.info.meta
        record = meta_to_record(EpisodeMeta(**{**meta.__dict__, "steps": self._count,
                                               "success": meta.success if success is None else success}))
        self._sink.writer.add_metadata("episode", record)
        self._sink.writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.part, self.path)
        self._done = True
        return self.path

    def abort(self) -> None:
        """Discard the episode in progress (removes the .part)."""
        self._done = True
        if not self._file.closed:
            self._file.close()
        self.part.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc) -> None:
        if not self._done:
            self.abort()


def _write_annotations(sink: _TypedSink, t: int, key_poses, expert_waypoints) -> None:
    sink.close_chunk()
    for topic, poses in ((T.KEY_POSES, key_poses), (T.EXPERT_WAYPOINTS, expert_waypoints)):
        if poses is None:
            continue
        sink.write(topic, _keyposes_msg(t, poses), t)
        for kp in poses:  # human-readable copies for Foxglove's Log panel
            log = pb.Log(level=pb.Log.INFO, name=topic.rsplit("/", 1)[-1],
                         message=f"step {kp.index}: {kp.method} {kp.reason}".strip())
            log.timestamp.FromNanoseconds(kp.time_ns)
            sink.write(T.ANNOTATION_LOG, log, kp.time_ns)


def _encode_png(rgb: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _decode_png(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


# --- reader -----------------------------------------------------------------------------------


class EpisodeReader:
    """Open an episode file, validate its layout, and stream its steps.

    ``info``, ``key_poses`` and ``expert_waypoints`` are read on open (a few small messages);
    ``iter_steps`` reads chunk by chunk, so memory stays bounded by the chunk size.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")
        except OSError as e:
            raise EpisodeFormatError(self.path, e.strerror or str(e)) from None
        try:
            self._open()
        except EpisodeFormatError:
            self._file.close()
            raise
        except Exception as e:  # anything the mcap/protobuf stack raises on a broken file
            self._file.close()
            raise EpisodeFormatError(self.path, f"not a readable MCAP episode ({type(e).__name__}: {e})") from None

    def _fail(self, message: str) -> EpisodeFormatError:
        return EpisodeFormatError(self.path, message)

    def _open(self) -> None:
        head = self._file.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise self._fail("not an MCAP file (bad magic bytes at the start)")
        self._file.seek(-len(MCAP_MAGIC), os.SEEK_END)
        if self._file.read() != MCAP_MAGIC:
            raise self._fail(f"truncated or unfinished recording (no MCAP footer); recover it with "
                             f"`srvt-doctor --salvage {self.path}`")
        self._file.seek(0)
        self._reader = make_reader(self._file)
        summary = self._reader.get_summary()
        if summary is None:
            raise self._fail("no summary section: the recording was not finished (salvage with `srvt-doctor --salvage`)")
        self.summary = summary
        self.channels: dict[str, Channel] = {c.topic: c for c in summary.channels.values()}
        for topic, ch in self.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            allowed = T.expected_schemas(topic)
            if not allowed:
                continue  # foreign topics are allowed and ignored
            name = schema.name if schema else "(none)"
            if name not in allowed or ch.message_encoding != "protobuf" or schema.encoding != "protobuf":
                raise self._fail(f"channel {topic} has schema {name} ({ch.message_encoding}), expected {' or '.join(allowed)}")
        missing = [t for t in T.STEP_TOPICS if t not in self.channels]
        if missing:
            raise self._fail(f"missing channel(s) {', '.join(missing)}: not an srvt episode")

        meta_records: dict[str, dict[str, str]] = {}
        for m in self._reader.iter_metadata():
            meta_records[m.name] = dict(m.metadata)  # the last record of a name wins
        if "episode" not in meta_records:
            raise self._fail("no 'episode' metadata record")
        attachments = {a.name: bytes(a.data) for a in self._reader.iter_attachments()}

        ch = self.channels
        action_md = ch[T.ACTION].metadata
        info = EpisodeInfo(
            meta=meta_from_record(meta_records["episode"]),
            joint_names=json.loads(ch[T.JOINT_STATES].metadata.get("names", "[]")),
            action_names=json.loads(action_md.get("names", "[]")),
            action_space=action_md.get("space", ""),
            eef_frame=ch[T.EEF_POSE].metadata.get("frame_id", T.WORLD_FRAME),
            sim=meta_records.get("sim", {}),
            attachments=attachments,
        )
        self.key_poses: list[KeyPose] = []
        self.expert_waypoints: list[KeyPose] = []
        statics: dict[str, Transform] = {}
        calibrations = {}
        once = [t for t in (*T.EPISODE_TOPICS, T.KEY_POSES, T.EXPERT_WAYPOINTS) if t in ch]
        once += [t for t in ch if (m := T.CAMERA_TOPIC.match(t)) and m["kind"] == "camera_info"]
        for topic, _, msg in self._messages(once, log_time_order=False):
            if topic == T.INSTRUCTION:
                info.instruction = msg.text
            elif topic == T.TF_STATIC:
                for ft in msg.transforms:
                    statics[ft.child_frame_id] = _transform_of(ft)
            elif topic == T.KEY_POSES:
                self.key_poses = _keyposes_of(msg)
            elif topic == T.EXPERT_WAYPOINTS:
                self.expert_waypoints = _keyposes_of(msg)
            else:
                calibrations.setdefault(T.CAMERA_TOPIC.match(topic)["cam"], (topic, msg))
        info.base_pose = statics.get(T.BASE_FRAME, Transform.identity())
        for cam_name, (topic, cal) in calibrations.items():
            md = ch[topic].metadata
            frame_id = f"{cam_name}_optical_frame"
            info.cameras[cam_name] = CameraInfo(
                name=cam_name, width=cal.width, height=cal.height, K=np.array(cal.K), D=np.array(cal.D),
                distortion_model=cal.distortion_model, depth_scale=float(md.get("depth_scale", "1.0")),
                extrinsic=None if md.get("moving") == "true" else statics.get(frame_id),
            )
        self.info = info

    def _messages(self, topics: list[str], start_ns: int | None = None, end_ns: int | None = None,
                  log_time_order: bool = True) -> Iterator[tuple[str, Message, object]]:
        if not topics:
            return
        for schema, channel, message in self._reader.iter_messages(
            topics=topics, starting_at=start_ns, ending_before=end_ns, log_time_order=log_time_order
        ):
            cls = _SCHEMA_CLASSES[schema.name]
            try:
                msg = cls.FromString(message.data)
            except DecodeError:
                raise self._fail(f"message on {channel.topic} at {message.log_time} ns does not decode as {schema.name}") from None
            yield channel.topic, message, msg

    @property
    def topic_counts(self) -> dict[str, int]:
        stats = self.summary.statistics
        counts = stats.channel_message_counts if stats else {}
        return {c.topic: counts.get(cid, 0) for cid, c in self.summary.channels.items()}

    def iter_steps(self, start_ns: int | None = None, end_ns: int | None = None,
                   cameras: Iterable[str] | None = None, images: bool = True) -> Iterator[Step]:
        """Yield the steps with ``start_ns <= time_ns < end_ns``.

        ``cameras`` restricts images to those cameras (default: all); ``images=False`` skips them.
        """
        try:
            yield from self._iter_steps(start_ns, end_ns, cameras, images)
        except EpisodeFormatError:
            raise
        except Exception as e:
            raise self._fail(f"corrupt data ({type(e).__name__}: {e})") from None

    def _iter_steps(self, start_ns, end_ns, cameras, images) -> Iterator[Step]:
        cams = list(self.info.cameras) if cameras is None else list(cameras)
        unknown = [c for c in cams if c not in self.info.cameras]
        if unknown:
            raise self._fail(f"no camera(s) {unknown}; it has {sorted(self.info.cameras)}")
        topics = [*T.STEP_TOPICS, T.SIM_STATE, T.TF]
        if images:
            topics += [t for c in cams for t in (T.color_topic(c), T.depth_topic(c))]
        topics = [t for t in topics if t in self.channels]
        current: dict[str, object] = {}
        seq = time = None
        for topic, message, msg in self._messages(topics, start_ns, end_ns):
            if message.log_time != time and time is not None:
                yield self._assemble(seq, time, current, cams)
                current = {}
            time, seq = message.log_time, message.sequence
            current[topic] = msg
        if time is not None:
            yield self._assemble(seq, time, current, cams)

    def _assemble(self, seq: int, t: int, parts: dict[str, object], cams: list[str]) -> Step:
        missing = [topic for topic in T.STEP_TOPICS if topic not in parts]
        if missing:
            raise self._fail(f"step {seq} at {t} ns lacks {', '.join(missing)}")
        js, pose, grip, act = (parts[topic] for topic in T.STEP_TOPICS)
        joints = list(js.joints)
        p, o = pose.pose.position, pose.pose.orientation
        sim = parts.get(T.SIM_STATE)
        moving = {}
        if T.TF in parts:
            moving = {ft.child_frame_id: ft for ft in parts[T.TF].transforms}
        frames: dict[str, CameraFrame] = {}
        for cam in cams:
            color, depth = parts.get(T.color_topic(cam)), parts.get(T.depth_topic(cam))
            if color is None and depth is None:
                continue
            info = self.info.cameras[cam]
            ft = moving.get(info.frame_id)
            frames[cam] = CameraFrame(
                rgb=None if color is None else self._image(color, info, "rgb8"),
                depth=None if depth is None else self._image(depth, info, None),
                extrinsic=None if ft is None else _transform_of(ft),
            )
        return Step(
            index=seq,
            time_ns=t,
            joint_positions=np.array([j.position for j in joints]),
            joint_velocities=np.array([j.velocity for j in joints]),
            joint_efforts=np.array([j.effort for j in joints]) if joints and joints[0].HasField("effort") else np.zeros(0),
            eef_pose=Transform(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])),
            gripper_width=grip.width,
            gripper_closed=grip.closed,
            action=np.array(act.values, dtype=np.float64),
            sim_state=None if sim is None else np.array(sim.data, dtype=np.float64),
            cameras=frames,
        )

    def _image(self, msg, cam: CameraInfo, want: str | None) -> np.ndarray:
        if isinstance(msg, pb.CompressedImage):
            if msg.format != "png":
                raise self._fail(f"camera {cam.name}: compressed image format {msg.format!r} is not lossless png")
            img = _decode_png(msg.data)
        else:
            if want == "rgb8" and msg.encoding != "rgb8":
                raise self._fail(f"camera {cam.name}: color encoding {msg.encoding!r}, expected rgb8")
            if want is None and msg.encoding not in _DEPTH_DTYPES:
                raise self._fail(f"camera {cam.name}: depth encoding {msg.encoding!r}, expected 32FC1 or 16UC1")
            dtype = np.dtype(np.uint8) if want == "rgb8" else _DEPTH_DTYPES[msg.encoding]
            channels = 3 if want == "rgb8" else 1
            row = msg.width * channels * dtype.itemsize
            if msg.step != row or len(msg.data) != row * msg.height:
                raise self._fail(f"camera {cam.name}: image of {len(msg.data)} bytes does not match "
                                 f"{msg.width}x{msg.height} {msg.encoding} (step {msg.step})")
            img = np.frombuffer(msg.data, dtype=dtype).reshape(msg.height, msg.width, *((3,) if channels == 3 else ()))
        if img.shape[:2] != (cam.height, cam.width):
            raise self._fail(f"camera {cam.name}: image is {img.shape[1]}x{img.shape[0]}, camera_info says {cam.width}x{cam.height}")
        return img

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> EpisodeReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_episode(path: str | os.PathLike, **kw) -> Episode:
    """Read a whole episode into memory (``kw`` as for ``EpisodeReader.iter_steps``)."""
    with EpisodeReader(path) as r:
        return Episode(r.info, list(r.iter_steps(**kw)), r.key_poses, r.expert_waypoints)


def write_episode(path: str | os.PathLike, episode: Episode, **kw) -> Path:
    """Write a whole in-memory episode (``kw`` as for ``EpisodeWriter``)."""
    with EpisodeWriter(path, episode.info, **kw) as w:
        for step in episode.steps:
            w.write_step(step)
        return w.finish(success=episode.meta.success, key_poses=episode.key_poses or None,
                        expert_waypoints=episode.expert_waypoints or None)


# --- byte-exact copies: annotation rewrite and salvage ------------------------------------------


class _Copier:
    """Copies raw MCAP records into a step-chunked sink, remapping schema and channel ids."""

    def __init__(self, sink: _TypedSink):
        self.sink = sink
        self._schema_map: dict[int, int] = {}
        self._channel_map: dict[int, int] = {}
        self._last_time: int | None = None

    def schema(self, s: Schema) -> None:
        self._schema_map[s.id] = self.sink.schema(s.name, s.data)

    def channel(self, c: Channel) -> None:
        sid = self._schema_map.get(c.schema_id, 0)
        self._channel_map[c.id] = self.sink.channel(c.topic, sid, dict(c.metadata), c.message_encoding)

    def message(self, m: Message) -> None:
        if self._last_time is not None and m.log_time != self._last_time:
            self.sink.step_boundary()
        self._last_time = m.log_time
        self.sink.message(self._channel_map[m.channel_id], m.log_time, m.data, m.sequence, m.publish_time)

    def metadata(self, m: Metadata) -> None:
        self.sink.writer.add_metadata(m.name, dict(m.metadata))

    def attachment(self, a: Attachment) -> None:
        self.sink.writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, bytes(a.data))


def _compression_of(reader) -> str:
    summary = reader.get_summary()
    codes = {ci.compression for ci in summary.chunk_indexes} if summary else set()
    return {"": "none", "lz4": "lz4", "zstd": "zstd"}.get(next(iter(codes), "lz4"), "lz4")


def rewrite_annotations(path: str | os.PathLike, key_poses: list[KeyPose] | None = None,
                        expert_waypoints: list[KeyPose] | None = None) -> Path:
    """Replace the key-pose (and optionally expert-waypoint) annotations of an episode in place.

    All other records are copied byte for byte; the new file is renamed over the old one.
    """
    path = Path(path)
    with EpisodeReader(path) as r:
        keep_waypoints = r.expert_waypoints if expert_waypoints is None else expert_waypoints
        keep_keyposes = r.key_poses if key_poses is None else key_poses
        had = {T.KEY_POSES: key_poses is not None or T.KEY_POSES in r.channels,
               T.EXPERT_WAYPOINTS: expert_waypoints is not None or T.EXPERT_WAYPOINTS in r.channels}
        tmp = part_path(path)
        last = 0
        try:
            with open(tmp, "wb") as f:
                sink = _TypedSink(f, _compression_of(r._reader), DEFAULT_CHUNK_BYTES)
                copy = _Copier(sink)
                summary = r.summary
                for s in summary.schemas.values():
                    copy.schema(s)
                for c in summary.channels.values():
                    if c.topic not in T.ANNOTATION_TOPICS:
                        copy.channel(c)
                for m in r._reader.iter_metadata():
                    copy.metadata(m)
                for a in r._reader.iter_attachments():
                    copy.attachment(a)
                for _, channel, message in r._reader.iter_messages(log_time_order=False):
                    if channel.topic in T.ANNOTATION_TOPICS:
                        continue
                    copy.message(message)
                    last = max(last, message.log_time)
                sink.step_boundary()
                _write_annotations(sink, last, keep_keyposes if had[T.KEY_POSES] else None,
                                   keep_waypoints if had[T.EXPERT_WAYPOINTS] else None)
                sink.writer.finish()
                f.flush()
                os.fsync(f.fileno())
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    os.replace(tmp, path)
    return path


@dataclass
class SalvageReport:
    source: Path
    output: Path
    steps: int
    messages: int
    bytes_kept: int
    bytes_lost: int
    reason: str

    def __str__(self) -> str:
        return (f"{self.source}: salvaged {self.steps} steps ({self.messages} messages) into {self.output}; "
                f"lost {self.bytes_lost} of {self.bytes_kept + self.bytes_lost} bytes after the last complete chunk "
                f"({self.reason})")


def salvage(source: str | os.PathLike, output: str | os.PathLike | None = None, *, overwrite: bool = False) -> SalvageReport:
    """Recover the complete chunks of a truncated/killed episode file into a valid episode.

    ``output`` defaults to the source name without ``.part`` (``x.mcap.part`` -> ``x.mcap``), or
    ``x.salvaged.mcap`` for a damaged ``x.mcap``. The writer closes chunks only between steps and
    a chunk is used only when it is complete and its CRC matches, so only whole steps are kept.
    """
    source = Path(source)
    if output is None:
        name = source.name
        output = source.with_name(name[: -len(".part")] if name.endswith(".part") else name.replace(".mcap", ".salvaged.mcap"))
    output = Path(output)
    if output.exists() and not overwrite:
        raise FileExistsError(f"{output}: exists; choose another output or overwrite")
    size = source.stat().st_size
    tmp = output.with_name(output.name + ".salvage-tmp")  # never the source's own .part name
    joint_channels: set[int] = set()
    steps = messages = kept = 0
    reason = "the file ended cleanly"
    episode_record: dict[str, str] | None = None
    try:
        with open(source, "rb") as src, open(tmp, "wb") as dst:
            sink = _TypedSink(dst, "lz4", DEFAULT_CHUNK_BYTES)
            copy = _Copier(sink)
            try:
                for record in StreamReader(src, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        copy.schema(record)
                    elif isinstance(record, Channel):
                        copy.channel(record)
                        if record.topic == T.JOINT_STATES:
                            joint_channels.add(record.id)
                    elif isinstance(record, Message):
                        copy.message(record)
                        messages += 1
                        steps += record.channel_id in joint_channels
                    elif isinstance(record, Metadata):
                        if record.name == "episode":
                            episode_record = dict(record.metadata)
                        else:
                            copy.metadata(record)
                    elif isinstance(record, Attachment):
                        copy.attachment(record)
                    kept = src.tell()
            except Exception as e:  # truncation, CRC mismatch, garbage: keep what came before
                reason = f"{type(e).__name__} after byte {kept}"
            if episode_record is None:
                raise EpisodeFormatError(source, "no 'episode' metadata record before the damage: nothing to salvage")
            meta = meta_from_record(episode_record)
            meta.steps = steps
            meta.extra = {**meta.extra, "salvaged_from": source.name}
            sink.step_boundary()
            sink.writer.add_metadata("episode", meta_to_record(meta))
            sink.writer.finish()
            dst.flush()
            os.fsync(dst.fileno())
        os.replace(tmp, output)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return SalvageReport(source, output, steps, messages, kept, size - kept, reason)
