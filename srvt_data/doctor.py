"""Invariant checks of an episode file (``srvt-doctor``).

Checked: the layout (via EpisodeReader), monotonic step times, one step = one time (every step
message of a step index shares one log time and every step has each low-dimensional topic once),
image sizes and byte counts against the camera info, finite numbers, unit quaternions, and the
``steps`` count of the metadata.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np

from srvt_data import schemas as pb
from srvt_data import topics as T
from srvt_data.mcap_io import EpisodeFormatError, EpisodeReader

MAX_PER_KIND = 5  # problems of one kind listed before summarising the rest


class _Problems:
    def __init__(self, path: Path):
        self.path = path
        self.lines: list[str] = []
        self._kinds: Counter[str] = Counter()

    def add(self, kind: str, message: str) -> None:
        self._kinds[kind] += 1
        if self._kinds[kind] <= MAX_PER_KIND:
            self.lines.append(f"{self.path}: {message}")

    def finish(self) -> list[str]:
        for kind, n in self._kinds.items():
            if n > MAX_PER_KIND:
                self.lines.append(f"{self.path}: ... and {n - MAX_PER_KIND} more {kind} problems")
        return self.lines


def _finite(values) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=np.float64))))


def check_episode(path: str | os.PathLike) -> list[str]:
    """Return one line per problem found in the episode file (empty when it is healthy)."""
    path = Path(path)
    problems = _Problems(path)
    try:
        reader = EpisodeReader(path)
    except EpisodeFormatError as e:
        return [str(e)]
    with reader:
        info = reader.info
        cams = info.cameras
        step_time: dict[int, int] = {}
        per_step: Counter[tuple[int, str]] = Counter()
        last_time = -1
        topics = [t for t in reader.channels if T.expected_schemas(t) and t not in T.ANNOTATION_TOPICS]
        try:
            for topic, message, msg in reader._messages(topics, log_time_order=False):
                t, seq = message.log_time, message.sequence
                if topic in T.EPISODE_TOPICS or topic.endswith("/camera_info"):
                    continue
                if t < last_time:
                    problems.add("time", f"{topic} at {t} ns comes after a message at {last_time} ns (times must not go back)")
                last_time = max(last_time, t)
                if step_time.setdefault(seq, t) != t:
                    problems.add("step", f"step {seq} has messages at {step_time[seq]} and {t} ns (one step = one time)")
                per_step[(seq, topic)] += 1
                _check_message(problems, topic, seq, msg, info, cams)
        except EpisodeFormatError as e:
            problems.add("decode", e.message)
        times = Counter(step_time.values())
        for t, n in times.items():
            if n > 1:
                problems.add("step", f"{n} step indices share the time {t} ns")
        for seq in step_time:
            for topic in T.STEP_TOPICS:
                if per_step[(seq, topic)] != 1:
                    problems.add("step", f"step {seq} has {per_step[(seq, topic)]} messages on {topic}, expected 1")
        if info.meta.steps != len(step_time):
            problems.add("meta", f"metadata says {info.meta.steps} steps, the file holds {len(step_time)}")
        for kp in (*reader.key_poses, *reader.expert_waypoints):
            if kp.index not in step_time:
                problems.add("annotation", f"{kp.method} key pose at step {kp.index} names no recorded step")
    return problems.finish()


def _check_message(problems: _Problems, topic: str, seq: int, msg, info, cams) -> None:
    where = f"step {seq} {topic}"
    if isinstance(msg, pb.JointStates):
        if len(msg.joints) != len(info.joint_names):
            problems.add("joints", f"{where}: {len(msg.joints)} joints for {len(info.joint_names)} names")
        if not _finite([v for j in msg.joints for v in (j.position, j.velocity, j.effort)]):
            problems.add("finite", f"{where}: non-finite joint value")
    elif isinstance(msg, pb.PoseInFrame):
        p, o = msg.pose.position, msg.pose.orientation
        if not _finite([p.x, p.y, p.z, o.x, o.y, o.z, o.w]):
            problems.add("finite", f"{where}: non-finite pose")
        elif abs(np.linalg.norm([o.x, o.y, o.z, o.w]) - 1.0) > 1e-6:
            problems.add("quaternion", f"{where}: orientation is not a unit quaternion")
    elif isinstance(msg, pb.Gripper):
        if not _finite([msg.width]):
            problems.add("finite", f"{where}: non-finite gripper width")
    elif isinstance(msg, (pb.Action, pb.FloatArray)):
        values = msg.values if isinstance(msg, pb.Action) else msg.data
        if not _finite(values):
            problems.add("finite", f"{where}: non-finite value")
        if isinstance(msg, pb.Action) and info.action_names and len(values) != len(info.action_names):
            problems.add("action", f"{where}: {len(values)} values for {len(info.action_names)} action names")
    elif isinstance(msg, pb.RawImage):
        cam = cams.get(T.CAMERA_TOPIC.match(topic)["cam"])
        if cam is None:
            problems.add("image", f"{where}: no camera_info for this camera")
            return
        if (msg.width, msg.height) != (cam.width, cam.height):
            problems.add("image", f"{where}: image {msg.width}x{msg.height}, camera_info {cam.width}x{cam.height}")
        bpp = {"rgb8": 3, "32FC1": 4, "16UC1": 2}.get(msg.encoding)
        if bpp is None:
            problems.add("image", f"{where}: unsupported encoding {msg.encoding!r}")
        elif msg.step != msg.width * bpp or len(msg.data) != msg.step * msg.height:
            problems.add("image", f"{where}: {len(msg.data)} bytes with step {msg.step} do not fit {msg.width}x{msg.height} {msg.encoding}")
        elif msg.encoding == "32FC1" and not _finite(np.frombuffer(msg.data, "<f4")):
            problems.add("finite", f"{where}: non-finite depth")
