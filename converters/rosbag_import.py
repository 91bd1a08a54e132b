"""The streaming bag importer: one pass over a bag, steps settled behind a moving time boundary.

Messages arrive in log-time order. Low-dimensional ones (joints, TF, gripper, poses, camera_info,
instruction, markers) go into time-series buffers; images stay serialised in a buffer with their
header stamp (read from the raw bytes). Every few seconds of log time (or 64 MB of images) the
importer *settles* what can no longer change. With ``L`` the current log time and a lateness
allowance ``LATE`` (header stamps may trail log times by up to 1 s), every message stamped before
``B = L - LATE`` has arrived; then

* reference stamps ``t < B - 2 tol`` become **final** steps: their low-dimensional samples need
  data within ``t + 2 tol`` only; steps without data within tolerance are dropped (reported);
* images stamped ``< B - tol`` are **assigned**: each to its nearest final or still-open step
  within ``tol``; an image whose nearest step is final is kept when it is that step's nearest
  image (so each step holds at most one image per stream, and each image goes to one step);
  one whose nearest step is still open waits for the next settle;
* final steps get their images decoded (only the assigned ones) and are written in order through
  :class:`~srvt_data.mcap_io.EpisodeWriter`; the last step is held until the next one is known,
  because the default action of a step is the *next* step's end-effector pose;
* buffers older than the boundary are pruned, so memory stays bounded by the boundary window.

Messages stamped before an already settled boundary are skipped and reported as late.
"""

from __future__ import annotations

import bisect
from collections import Counter, defaultdict, deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from converters import ros_messages as rm
from converters.mapping import Mapping
from converters.timesync import SampleBuffer, Series, TfTree, pose_matrices
from srvt_data.episode import CameraFrame, CameraInfo, EpisodeInfo, EpisodeMeta, Step, Transform
from srvt_data.mcap_io import EpisodeWriter

LATE_NS = 1_000_000_000         # header stamps may trail log times by this much
SETTLE_EVERY_NS = 2_000_000_000  # settle at least every 2 s of log time ...
SETTLE_BYTES = 64 << 20          # ... or when this many image bytes are buffered
END = 1 << 62

NEXT_EEF_POSE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]
NEXT_EEF_POSE_SPACE = ("next_eef_pose: the next step's end-effector pose in the world frame "
                       "(position m, quaternion xyzw) and gripper command (+1 closed, -1 open)")
_EXPECTED = {
    "image": rm.IMAGE_TYPES, "depth": rm.IMAGE_TYPES, "camera_info": (rm.CAMERA_INFO,),
    "joints.topic": (rm.JOINT_STATE,), "eef.topic": (rm.POSE_STAMPED,),
}


class BagError(Exception):
    """A recording that cannot be imported with its mapping; ``str()`` is one line."""


@dataclass
class EpisodeSummary:
    path: Path
    steps: int
    duration_s: float
    frames: dict[str, int]


@dataclass
class BagReport:
    """What one bag gave: episodes, and everything that did not fit (for the printed summary)."""

    source: Path
    storage: str = ""
    episodes: list[EpisodeSummary] = field(default_factory=list)
    dropped_steps: Counter = field(default_factory=Counter)      # reason -> count
    dropped_frames: dict[str, int] = field(default_factory=dict)  # topic -> frames missing from its rate
    unused_frames: Counter = field(default_factory=Counter)       # topic -> frames matched to no step
    time_gaps: list[tuple[float, float]] = field(default_factory=list)  # (at s, gap s) in the reference
    skipped: Counter = field(default_factory=Counter)              # "topic: why" -> count
    warnings: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        total = sum(e.steps for e in self.episodes)
        out = [f"{self.source} ({self.storage}): {len(self.episodes)} episode(s), {total} steps"]
        for e in self.episodes:
            frames = ", ".join(f"{k} {v}" for k, v in e.frames.items()) or "no images"
            out.append(f"  {e.path.name}: {e.steps} steps, {e.duration_s:.2f} s, frames: {frames}")
        for reason, n in sorted(self.dropped_steps.items()):
            out.append(f"  dropped {n} step(s): {reason}")
        for topic, n in self.dropped_frames.items():
            if n:
                out.append(f"  {topic}: ~{n} frame(s) dropped (gaps longer than 1.5x its median period)")
        for topic, n in sorted(self.unused_frames.items()):
            if n:
                out.append(f"  {topic}: {n} frame(s) matched no step within tolerance")
        if self.time_gaps:
            gaps = ", ".join(f"{g:.2f} s at {t:.2f} s" for t, g in self.time_gaps[:5])
            more = f" (+{len(self.time_gaps) - 5} more)" if len(self.time_gaps) > 5 else ""
            out.append(f"  {len(self.time_gaps)} time gap(s) in the reference stream: {gaps}{more}")
        for what, n in sorted(self.skipped.items()):
            out.append(f"  skipped {n} message(s) on {what}")
        out.extend(f"  warning: {w}" for w in self.warnings)
        return out

    def __str__(self) -> str:
        return "\n".join(self.lines())


@dataclass
class _Image:
    """A buffered image message (still serialised)."""

    topic: str
    stamp: int
    msgtype: str
    raw: bytes


@dataclass
class _Planned:
    """A final, valid step before writing: its time, its samples and its camera frames."""

    t: int
    joints: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    eef: Transform
    width: float
    action: np.ndarray | None
    frames: dict[str, CameraFrame] = field(default_factory=dict)
    closed: bool = False


@dataclass
class _Episode:
    writer: EpisodeWriter
    first_t: int
    times: list[int] = field(default_factory=list)
    frames: Counter = field(default_factory=Counter)
    closed: bool = False


def _gripper_state(width: float, previous: bool | None, close_below: float, open_above: float) -> bool:
    """Hysteresis: closes below ``close_below``, opens above ``open_above``, else keeps its state."""
    if width < close_below:
        return True
    if width > open_above:
        return False
    return width < 0.5 * (close_below + open_above) if previous is None else previous


def dropped_frames(stamps: np.ndarray) -> int:
    """Frames missing from a stream: gaps longer than 1.5x the median period, counted in periods."""
    if len(stamps) < 3:
        return 0
    dt = np.diff(np.sort(stamps))
    period = np.median(dt)
    if period <= 0:
        return 0
    gaps = dt[dt > 1.5 * period]
    return int(np.sum(np.round(gaps / period) - 1))


def as_depth(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth in the camera's declared unit: uint16 mm (scale 0.001) or float32 m (scale 1.0)."""
    if depth_scale == 1.0:
        return depth.astype(np.float32) * (np.float32(0.001) if depth.dtype == np.uint16 else np.float32(1.0))
    if depth.dtype == np.uint16:
        return depth
    mm = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


class _WriteBehind:
    """Runs episode-writer calls in order on one background thread, at most ``depth`` in flight.

    File writes, lz4 and the chunk CRCs release the GIL, so writing overlaps reading and decoding.
    Errors surface in the caller at a later ``submit`` or at ``drain``.
    """

    def __init__(self, depth: int = 8):
        self.depth = depth
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="srvt-episode-writer")
        self.pending: deque = deque()

    def submit(self, fn, *args) -> None:
        self.pending.append(self.pool.submit(fn, *args))
        while len(self.pending) > self.depth:
            self.pending.popleft().result()

    def drain(self) -> None:
        while self.pending:
            self.pending.popleft().result()

    def close(self) -> None:
        """Stop: wait for the running call, drop the queued ones (after an error)."""
        self.pool.shutdown(wait=True, cancel_futures=True)


class BagImporter:
    """Imports one opened :class:`converters.rosbag.Bag` with one Mapping into ``out_dir``."""

    def __init__(self, bag, mapping: Mapping, out_dir: Path, *, prefix: str, compression: str = "lz4",
                 rgb_format: str = "raw", progress: bool = False):
        self.bag, self.m, self.out_dir, self.prefix = bag, mapping, Path(out_dir), prefix
        self.compression, self.rgb_format, self.progress = compression, rgb_format, progress
        self.report = BagReport(bag.path, bag.storage)
        self.report.warnings.extend(bag.notes)
        self.tol = int(round(mapping.sync.tolerance * 1e9))
        self.late = LATE_NS if mapping.sync.stamp == "header" else 0
        self.reference = mapping.sync.reference or next(
            (c.image or c.depth for c in mapping.cameras.values()), mapping.joints.topic if mapping.joints else None)
        # streams
        self.image_topics = {t: (name, kind) for name, c in mapping.cameras.items()
                             for kind, t in (("rgb", c.image), ("depth", c.depth)) if t}
        self.images: dict[str, list[_Image]] = defaultdict(list)
        self.image_bytes = 0
        self.stamps: dict[str, list[int]] = defaultdict(list)  # every image stamp, for the dropped-frame count
        self.infos: dict[str, tuple[dict, str]] = {}
        self.depth_scale: dict[str, float] = {}
        self.tf = TfTree()
        self.joint_names: list[str] | None = None
        self.joints = {k: SampleBuffer() for k in ("position", "velocity", "effort")}
        self.eef = SampleBuffer()
        self.eef_frames: set[str] = set()
        self.gripper = SampleBuffer()
        self.action = SampleBuffer()
        self.instruction: list[tuple[int, str]] = []
        self.markers: list[int] = []
        self.open_steps: list[int] = []   # reference stamps not final yet (sorted on use)
        self.all_steps: list[int] = []    # every reference stamp, for the gap report
        self.counts: Counter = Counter()
        # settling
        self.final_until = -END           # steps before this stamp are final
        self.assigned_until = -END        # images before this stamp are assigned
        self.last_final: int | None = None
        self.held: _Planned | None = None
        self.episode: _Episode | None = None
        self.episode_count = 0
        self.cameras: dict[str, CameraInfo] | None = None
        self._stack = ExitStack()
        self._writes = _WriteBehind()

    def fail(self, message: str) -> BagError:
        return BagError(f"{self.bag.path}: {message}")

    # --- before reading -------------------------------------------------------------------------------
    def check_topics(self) -> None:
        if self.reference is None:
            raise self.fail("nothing to take step times from: map a camera, the joints or sync.reference")
        topics = self.bag.topics
        mapped = self.m.topics()
        mapped.setdefault(self.reference, "sync.reference")
        missing = [(t, key) for t, key in mapped.items() if t not in topics]
        if missing:
            listing = ", ".join(f"{t} ({s.msgtype})" for t, s in sorted(topics.items()))
            t, key = missing[0]
            raise self.fail(f"mapped topic {t} ({key}) is not in the bag; it has: {listing}")
        for topic, key in mapped.items():
            msgtype = topics[topic].msgtype
            want = _EXPECTED.get(key.rsplit(".", 1)[-1] if key.startswith("cameras.") else key)
            if want and msgtype not in want:
                raise self.fail(f"{key} topic {topic} is {msgtype}, expected {' or '.join(want)}")
            if not self.bag.known(msgtype):
                raise self.fail(f"{key} topic {topic} has type {msgtype} with no definition in the bag or the "
                                f"{'ROS2 Humble' if self.bag.ros2 else 'ROS1 Noetic'} typestore")
        for name, cam in self.m.cameras.items():
            if not cam.camera_info:
                raise self.fail(f"cameras.{name}.camera_info is required (the intrinsics)")
        unknown = sorted(f"{t} ({s.msgtype})" for t, s in topics.items() if not s.known and t not in mapped)
        if unknown:
            self.report.warnings.append(f"skipped topic(s) of unknown message type: {', '.join(unknown)}")
        if self.m.uses_tf and not any(s.msgtype in rm.TF_TYPES for s in topics.values()):
            needs = [k for k, used in (("eef.frame", self.m.eef and self.m.eef.frame), ("base_frame", self.m.base_frame))
                     if used] + [f"cameras.{n} (no fixed extrinsic)" for n, c in self.m.cameras.items()
                                 if c.extrinsic is None or c.extrinsic.parent not in ("", self.m.world_frame)]
            raise self.fail(f"{', '.join(needs)} need TF, but the bag has no /tf or /tf_static topic; "
                            f"give a fixed calibration (cameras.NAME.extrinsic) instead")

    # --- the pass ---------------------------------------------------------------------------------------
    def run(self) -> BagReport:
        self.check_topics()
        m = self.m
        tf_topics = {t for t, s in self.bag.topics.items() if s.msgtype in rm.TF_TYPES}  # small; always read
        self.roles: dict[str, list[str]] = defaultdict(list)
        for cam in m.cameras.values():
            self.roles[cam.camera_info].append("camera_info")
        for key, value in (("joints", m.joints), ("eef", m.eef), ("gripper", m.gripper), ("action", m.action),
                           ("instruction", m.instruction)):
            if getattr(value, "topic", None):
                self.roles[value.topic].append(key)
        if m.split.by == "marker":
            self.roles[m.split.marker].append("marker")
        if self.reference not in self.image_topics:
            self.roles[self.reference].append("reference")
        wanted = set(self.image_topics) | tf_topics | set(self.roles)
        total = sum(self.bag.topics[t].count for t in wanted)
        bar = tqdm(total=total, desc=self.bag.path.name, unit="msg", disable=not self.progress, leave=False)
        last_settle = None
        with self._stack:  # leaving it early aborts the open episode file (its .part is removed)
            try:
                for topic, msgtype, t, raw in self.bag.messages(wanted):
                    bar.update()
                    self.counts[topic] += 1
                    if topic in self.image_topics:
                        self._on_image(topic, msgtype, t, raw)
                    else:
                        self._on_lowdim(topic, msgtype, t, raw, topic in tf_topics)
                    last_settle = t if last_settle is None else last_settle
                    if self.image_bytes > SETTLE_BYTES or t - last_settle > SETTLE_EVERY_NS:
                        self.settle(t - self.late)
                        last_settle = t
                bar.close()
                self.settle(END)
                self.flush()
                self._writes.drain()
            finally:
                self._writes.close()
        self._final_report(wanted)
        return self.report

    def _time(self, msg, log_time: int) -> int:
        if self.m.sync.stamp == "header":
            header = getattr(msg, "header", None)
            if header is not None:
                t = rm.stamp_ns(header.stamp)
                if t > 0:
                    return t
        return log_time

    def _on_image(self, topic: str, msgtype: str, t: int, raw) -> None:
        stamp = rm.raw_header_stamp(raw, self.bag.ros2) if self.m.sync.stamp == "header" else 0
        stamp = stamp if stamp > 0 else t
        self.stamps[topic].append(stamp)
        if topic == self.reference:
            self._add_step(stamp)
        if stamp < self.assigned_until:
            self.report.skipped[f"{topic}: stamped more than {self.late / 1e9:g} s before it was logged"] += 1
            return
        name, kind = self.image_topics[topic]
        if kind == "depth" and name not in self.depth_scale:
            try:
                first = rm.decode_depth(self.bag.deserialize(raw, msgtype), msgtype)
                self.depth_scale[name] = 0.001 if first.dtype == np.uint16 else 1.0
            except rm.MessageError as e:
                raise self.fail(f"cameras.{name}.depth {topic}: {e}") from None
        self.images[topic].append(_Image(topic, stamp, msgtype, bytes(raw)))
        self.image_bytes += len(raw)

    def _add_step(self, stamp: int) -> None:
        if stamp < self.final_until:
            self.report.skipped[f"{self.reference}: stamped more than {self.late / 1e9:g} s before it was logged"] += 1
            return
        self.open_steps.append(stamp)
        self.all_steps.append(stamp)

    def _on_lowdim(self, topic: str, msgtype: str, t: int, raw, is_tf: bool) -> None:
        try:
            msg = self.bag.deserialize(raw, msgtype)
            if is_tf:
                static = topic.endswith("tf_static")
                for ts in msg.transforms:
                    stamp = rm.stamp_ns(ts.header.stamp) if self.m.sync.stamp == "header" else t
                    tf = ts.transform
                    self.tf.add(rm.frame_name(ts.header.frame_id), rm.frame_name(ts.child_frame_id), stamp or t,
                                (tf.translation.x, tf.translation.y, tf.translation.z),
                                (tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w), static)
            for role in self.roles.get(topic, ()):
                self._on_role(role, topic, msg, t)
        except rm.MessageError as e:
            self.report.skipped[f"{topic}: {e}"] += 1

    def _on_role(self, role: str, topic: str, msg, t: int) -> None:
        m, when = self.m, self._time(msg, t)
        if role == "camera_info":
            if topic not in self.infos:
                self.infos[topic] = (rm.camera_intrinsics(msg), rm.frame_name(msg.header.frame_id))
        elif role == "joints":
            self._on_joints(msg, when)
        elif role == "eef":
            pose = rm.pose_of(msg.pose)
            self.eef_frames.add(rm.frame_name(msg.header.frame_id))
            self.eef.add(when, np.concatenate([pose.translation, pose.rotation]))
        elif role == "gripper":
            value = rm.read_field(msg, m.gripper.field, m.gripper.joint)
            self.gripper.add(when, [float(value) * m.gripper.scale + m.gripper.offset])
        elif role == "action":
            values = np.atleast_1d(np.asarray(rm.read_field(msg, m.action.field), dtype=np.float64))
            if len(self.action) and len(values) != len(self.action.rows[0]):
                raise rm.MessageError(f"action field {m.action.field} changes length "
                                      f"({len(self.action.rows[0])} -> {len(values)})")
            self.action.add(when, values)
        elif role == "instruction":
            self.instruction.append((when, str(rm.read_field(msg, m.instruction.field))))
        elif role == "marker":
            bisect.insort(self.markers, when)
        elif role == "reference":
            self._add_step(when)

    def _on_joints(self, msg, when: int) -> None:
        names = list(msg.name)
        if self.joint_names is None:
            wanted = self.m.joints.names or names
            missing = [n for n in wanted if n not in names]
            if missing:
                raise self.fail(f"joints.names {missing} are not in {self.m.joints.topic}'s names {names}")
            self.joint_names = list(wanted)
        for key in ("position", "velocity", "effort"):
            values = getattr(msg, key)
            lookup = dict(zip(names, values, strict=False)) if len(values) else {}
            default = 0.0 if key == "velocity" and not len(values) else np.nan
            self.joints[key].add(when, [lookup.get(n, default) for n in self.joint_names])

    # --- settling -----------------------------------------------------------------------------------------
    def settle(self, boundary: int) -> None:
        """Finalise the steps before ``boundary - 2 tol`` and assign the images before ``boundary - tol``."""
        final_until = boundary - 2 * self.tol if boundary < END else END
        assign_until = boundary - self.tol if boundary < END else END
        steps = np.unique(np.array(self.open_steps, dtype=np.int64))
        if len(steps) < len(self.open_steps):
            self.report.dropped_steps["duplicate reference stamps"] += len(self.open_steps) - len(steps)
        if self.last_final is not None and len(steps) and steps[0] <= self.last_final:
            dup = steps <= self.last_final
            self.report.dropped_steps["duplicate reference stamps"] += int(dup.sum())
            steps = steps[~dup]
        final = steps[steps < final_until]
        still_open = steps[steps >= final_until]
        self.open_steps = still_open.tolist()
        planned = self._plan(final)
        self._assign(planned, still_open, assign_until)
        for p in planned:
            self._emit(p)
        self.final_until, self.assigned_until = final_until, assign_until
        if len(final):
            self.last_final = int(final[-1])
        if boundary < END:
            keep_from = boundary - 4 * self.tol - LATE_NS
            for buffer in (*self.joints.values(), self.eef, self.gripper, self.action):
                buffer.prune(keep_from)
            self.tf.prune(keep_from)

    def _plan(self, t: np.ndarray) -> list[_Planned]:
        """Sample the low-dimensional streams at final step times; steps lacking data are dropped."""
        if len(t) == 0:
            return []
        m, method, tol = self.m, self.m.sync.method, self.tol
        valid = np.ones(len(t), dtype=bool)

        def need(ok: np.ndarray, what: str) -> None:
            nonlocal valid
            bad = valid & ~ok
            if bad.any():
                self.report.dropped_steps[f"no {what} within {m.sync.tolerance} s"] += int(bad.sum())
            valid &= ok

        joints = None
        if m.joints:
            pos, ok = self._sample(self.joints["position"], t, f"joints.topic {m.joints.topic}")
            vel, ok_v = self._sample(self.joints["velocity"], t, f"joints.topic {m.joints.topic}")
            eff, _ = self._sample(self.joints["effort"], t, f"joints.topic {m.joints.topic}")
            need(ok & np.isfinite(pos).all(axis=1) & ok_v & np.isfinite(vel).all(axis=1), f"joint states ({m.joints.topic})")
            joints = (pos, vel, eff)
        eef, ok = self._eef(t)
        need(ok, "end-effector pose")
        width = np.zeros(len(t))
        if m.gripper:
            g, ok = self._sample(self.gripper, t, f"gripper.topic {m.gripper.topic}")
            need(ok, f"gripper ({m.gripper.topic})")
            width = g[:, 0]
        action = None
        if m.action:
            if not len(self.action):
                raise self.fail(f"action.topic {m.action.topic} has no messages before {t[0] / 1e9:.3f} s")
            action, ok = self.action.series().sample(t, "nearest", tol)
            need(ok, f"action ({m.action.topic})")
        out = []
        for i in np.flatnonzero(valid):
            j = None if joints is None else tuple(a[i] for a in joints)
            out.append(_Planned(int(t[i]), j, Transform.from_matrix(eef[i]), float(width[i]),
                                None if action is None else action[i]))
        return out

    def _sample(self, buffer: SampleBuffer, t: np.ndarray, what: str):
        if not len(buffer):
            raise self.fail(f"{what} has no messages before {t[0] / 1e9:.3f} s (stamp of the first step)")
        return buffer.series().sample(t, self.m.sync.method, self.tol)

    def _eef(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 4, 4) world <- eef and validity."""
        m = self.m
        if m.eef is None:
            return np.tile(np.eye(4), (len(t), 1, 1)), np.ones(len(t), dtype=bool)
        if m.eef.frame:
            self._need_frames([m.eef.frame], "eef.frame")
            return self.tf.lookup(m.world_frame, m.eef.frame, t, m.sync.method, self.tol)
        if not len(self.eef):
            raise self.fail(f"eef.topic {m.eef.topic} has no messages before {t[0] / 1e9:.3f} s")
        if len(self.eef_frames) != 1:
            raise self.fail(f"eef.topic {m.eef.topic} changes frame_id ({sorted(self.eef_frames)})")
        series = self.eef.series()
        pos, ok_p = Series(series.times, series.values[:, :3]).sample(t, m.sync.method, self.tol)
        quat, ok_q = Series(series.times, series.values[:, 3:]).sample(t, m.sync.method, self.tol, quaternion=True)
        pose, ok = pose_matrices(np.hstack([pos, quat])), ok_p & ok_q
        frame = next(iter(self.eef_frames))
        if frame and frame != m.world_frame:
            self._need_frames([frame], "eef.topic frame_id")
            world_frame, ok_w = self.tf.lookup(m.world_frame, frame, t, m.sync.method, self.tol)
            pose, ok = world_frame @ pose, ok & ok_w
        return pose, ok

    def _need_frames(self, frames: list[str], key: str) -> None:
        known = self.tf.frames
        for f in [self.m.world_frame, *frames]:
            if f not in known:
                raise self.fail(f"{key}: TF frame {f!r} is not in the bag's TF tree "
                                f"(frames: {', '.join(sorted(known)) or 'none'})")
            if not self.tf.connected(self.m.world_frame, f):
                raise self.fail(f"{key}: TF frame {f!r} is not connected to world_frame {self.m.world_frame!r}")

    def _assign(self, planned: list[_Planned], still_open: np.ndarray, assign_until: int) -> None:
        """Give each buffered image (stamped before ``assign_until``) to its nearest step."""
        final_t = np.array([p.t for p in planned], dtype=np.int64)
        candidates = np.concatenate([final_t, still_open])
        is_final = np.concatenate([np.ones(len(final_t), bool), np.zeros(len(still_open), bool)])
        order = np.argsort(candidates, kind="stable")
        candidates, is_final = candidates[order], is_final[order]
        position = np.full(len(order), -1)
        position[np.flatnonzero(is_final)] = np.arange(len(final_t))  # sorted final -> index into planned
        for topic, buffered in self.images.items():
            ready = [im for im in buffered if im.stamp < assign_until]
            waiting = [im for im in buffered if im.stamp >= assign_until]
            if ready and len(candidates):
                stamps = np.array([im.stamp for im in ready], dtype=np.int64)
                nearest, ok = Series(candidates, np.zeros((len(candidates), 1))).nearest_index(stamps, self.tol)
                best: dict[int, tuple[int, int]] = {}
                for k in range(len(ready)):
                    c = int(nearest[k])
                    if not ok[k]:
                        self.report.unused_frames[topic] += 1
                    elif not is_final[c]:
                        waiting.append(ready[k])  # its step is not final yet
                    else:
                        d = abs(int(stamps[k]) - int(candidates[c]))
                        if c in best:
                            self.report.unused_frames[topic] += 1
                            if d >= best[c][1]:
                                continue
                        best[c] = (k, d)
                for c, (k, _) in best.items():
                    self._decode_into(planned[position[c]], ready[k])
            elif ready:
                self.report.unused_frames[topic] += len(ready)
            self.images[topic] = waiting
        self.image_bytes = sum(len(im.raw) for b in self.images.values() for im in b)

    def _decode_into(self, step: _Planned, im: _Image) -> None:
        name, kind = self.image_topics[im.topic]
        try:
            msg = self.bag.deserialize(im.raw, im.msgtype)
            frame = step.frames.get(name) or CameraFrame()
            if kind == "rgb":
                frame.rgb = rm.decode_color(msg, im.msgtype)
            else:
                frame.depth = as_depth(rm.decode_depth(msg, im.msgtype), self.depth_scale.get(name, 0.001))
            if self._moving(name):
                mat, ok = self.tf.lookup(self.m.world_frame, self._camera_frame(name), np.array([im.stamp]),
                                         self.m.sync.method, self.tol)
                if not ok[0]:
                    raise rm.MessageError(f"no TF for {self._camera_frame(name)} within tolerance")
                frame.extrinsic = Transform.from_matrix(mat[0])
            step.frames[name] = frame
        except rm.MessageError as e:
            self.report.skipped[f"{im.topic}: {e}"] += 1

    # --- cameras ------------------------------------------------------------------------------------------
    def _camera_frame(self, name: str) -> str:
        cam = self.m.cameras[name]
        info = self.infos.get(cam.camera_info)
        return cam.frame or (info[1] if info else "")

    def _moving(self, name: str) -> bool:
        cams = self._camera_infos()
        return cams[name].extrinsic is None

    def _camera_infos(self) -> dict[str, CameraInfo]:
        """CameraInfo per camera, decided once (at the first step written)."""
        if self.cameras is not None:
            return self.cameras
        out = {}
        for name, cam in self.m.cameras.items():
            if cam.camera_info not in self.infos:
                raise self.fail(f"cameras.{name}.camera_info {cam.camera_info} has no message before the first step")
            intr, _ = self.infos[cam.camera_info]
            out[name] = CameraInfo(name=name, width=intr["width"], height=intr["height"], K=intr["K"], D=intr["D"],
                                   distortion_model=intr["distortion_model"],
                                   depth_scale=self.depth_scale.get(name, 0.001 if cam.depth else 1.0),
                                   extrinsic=self._fixed_extrinsic(name))
        self.cameras = out
        return out

    def _fixed_extrinsic(self, name: str) -> Transform | None:
        """Camera-to-world of a fixed camera (calibration or static TF); None for a moving one."""
        cam, world = self.m.cameras[name], self.m.world_frame
        t0 = np.zeros(1, np.int64)
        if cam.extrinsic is not None:
            ext = cam.extrinsic
            fixed = Transform(np.array(ext.translation), np.array(ext.rotation)).matrix()
            parent = ext.parent or world
            if parent != world:
                self._need_frames([parent], f"cameras.{name}.extrinsic.parent")
                if not self.tf.is_static(world, parent):
                    raise self.fail(f"cameras.{name}.extrinsic.parent {parent!r} moves in TF; "
                                    f"a fixed calibration needs a static parent")
                fixed = self.tf.lookup(world, parent, t0, "nearest", self.tol)[0][0] @ fixed
            return Transform.from_matrix(fixed)
        frame = self._camera_frame(name)
        if not frame:
            raise self.fail(f"cameras.{name}: no frame_id in its camera_info; set cameras.{name}.frame")
        self._need_frames([frame], f"cameras.{name}.frame")
        if self.tf.is_static(world, frame):
            return Transform.from_matrix(self.tf.lookup(world, frame, t0, "nearest", self.tol)[0][0])
        return None

    def _check_frames(self, step: _Planned) -> None:
        for name, frame in list(step.frames.items()):
            cam = self.cameras[name]
            for kind, img in (("image", frame.rgb), ("depth", frame.depth)):
                if img is not None and img.shape[:2] != (cam.height, cam.width):
                    raise self.fail(f"cameras.{name}.{kind} is {img.shape[1]}x{img.shape[0]} but its camera_info "
                                    f"says {cam.width}x{cam.height} (depth must be registered to the colour camera)")

    # --- writing --------------------------------------------------------------------------------------------
    def _emit(self, step: _Planned) -> None:
        """Queue a final step; write the held one now that its successor (or a new episode) is known."""
        if self.held is not None:
            ends_episode = self._starts_episode(self.held.t, step.t)
            self._write(self.held, None if ends_episode else step)
        self.held = step

    def flush(self) -> None:
        """Write the held last step (it ends its episode)."""
        if self.held is not None:
            held, self.held = self.held, None
            self._write(held, None)

    def _starts_episode(self, previous: int, t: int) -> bool:
        split = self.m.split
        if split.by == "gap":
            return t - previous > int(split.gap * 1e9)
        if split.by == "marker":
            i = bisect.bisect_left(self.markers, previous + 1)
            return i < len(self.markers) and self.markers[i] <= t
        return False

    def _write(self, step: _Planned, nxt: _Planned | None) -> None:
        previous = None
        if self.episode is None:
            self._open_episode(step)
        else:
            previous = self._last_closed
        g = self.m.gripper
        step.closed = _gripper_state(step.width, previous, g.close_below, g.open_above) if g else False
        self._last_closed = step.closed
        if nxt is not None and g:
            nxt.closed = _gripper_state(nxt.width, step.closed, g.close_below, g.open_above)
        ep = self.episode
        if step.action is not None:
            action = step.action
        else:
            target = nxt or step
            action = np.concatenate([target.eef.translation, target.eef.rotation, [1.0 if target.closed else -1.0]])
        self._check_frames(step)
        pos, vel, eff = step.joints if step.joints is not None else (np.zeros(0), np.zeros(0), np.zeros(0))
        self._writes.submit(self._write_step, ep.writer, Step(
            index=len(ep.times), time_ns=step.t - ep.first_t, joint_positions=pos, joint_velocities=vel,
            joint_efforts=eff if np.isfinite(eff).all() else np.zeros(0), eef_pose=step.eef,
            gripper_width=step.width, gripper_closed=step.closed, action=action, cameras=step.frames,
        ))
        ep.times.append(step.t)
        ep.frames.update(list(step.frames))
        if nxt is None:  # the last step of its episode
            self._close_episode()

    def _write_step(self, writer: EpisodeWriter, step: Step) -> None:  # on the writer thread
        try:
            writer.write_step(step)
        except ValueError as e:
            raise self.fail(str(e)) from None

    def _open_episode(self, first: _Planned) -> None:
        m = self.m
        ep_id = f"{self.prefix}_{self.episode_count:03d}"
        self.episode_count += 1
        instruction = ""
        if isinstance(m.instruction, str):
            instruction = m.instruction
        elif m.instruction is not None and self.instruction:
            texts = sorted(self.instruction)  # the latest before the episode starts, else the first after
            before = [text for t, text in texts if t <= first.t]
            instruction = before[-1] if before else texts[0][1]
        base = Transform.identity()
        if m.base_frame:
            self._need_frames([m.base_frame], "base_frame")
            mat, _ = self.tf.lookup(m.world_frame, m.base_frame, np.array([first.t]), "nearest", END)
            base = Transform.from_matrix(mat[0])
        if m.action:
            action_names = [f"{m.action.field}[{i}]" for i in range(len(first.action))]
            action_space = f"{m.action.topic} {m.action.field}"
        else:
            action_names, action_space = list(NEXT_EEF_POSE_NAMES), NEXT_EEF_POSE_SPACE
        meta = EpisodeMeta(id=ep_id, task=m.episode.task or self.prefix, env="real", robot=m.episode.robot,
                           controller=m.episode.controller, fps=float(m.episode.fps or 30.0),
                           source=f"rosbag:{self.bag.path.name}", device=self.bag.storage,
                           extra={"start_time_ns": str(first.t)})
        attachments = {}
        if m.source and Path(m.source).is_file():
            attachments["mapping.yaml"] = Path(m.source).read_bytes()
        info = EpisodeInfo(meta=meta, instruction=instruction, joint_names=list(self.joint_names or []),
                           action_names=action_names, action_space=action_space, cameras=self._camera_infos(),
                           eef_frame="world", base_pose=base, attachments=attachments,
                           sim={"importer": "converters.rosbag", "bag": str(self.bag.path), "world_frame": m.world_frame})
        writer = self._stack.enter_context(EpisodeWriter(self.out_dir / f"{ep_id}.mcap", info,
                                                         compression=self.compression, rgb_format=self.rgb_format))
        self.episode = _Episode(writer, first.t)
        self._last_closed = None

    def _close_episode(self) -> None:
        """Finish the open episode's file and record it in the report."""
        ep = self.episode
        if ep is None:
            return
        self.episode = None
        if not self.m.episode.fps and len(ep.times) > 1:  # the episode's own median rate
            ep.writer.info.meta.fps = float(1e9 / np.median(np.diff(ep.times)))
        self._writes.submit(ep.writer.finish)
        self.report.episodes.append(EpisodeSummary(ep.writer.path, len(ep.times), (ep.times[-1] - ep.first_t) / 1e9,
                                                   dict(ep.frames)))

    def _final_report(self, wanted: set[str]) -> None:
        r = self.report
        for topic in self.image_topics:
            r.dropped_frames[topic] = dropped_frames(np.array(self.stamps[topic], dtype=np.int64))
        times = np.sort(np.array(self.all_steps, dtype=np.int64))
        if len(times) > 1:
            dt = np.diff(times)
            period = np.median(dt)
            gap_limit = int(self.m.split.gap * 1e9) if self.m.split.by == "gap" else None
            for i in np.flatnonzero(dt > max(3 * period, self.tol)):
                if gap_limit is None or dt[i] <= gap_limit:
                    r.time_gaps.append(((times[i] - times[0]) / 1e9, dt[i] / 1e9))
        if not self.all_steps:
            raise self.fail(f"reference topic {self.reference} has no messages")
        for topic in sorted(wanted):
            expected = self.bag.metadata_counts.get(topic, self.bag.topics[topic].count)
            if self.counts[topic] != expected:
                r.warnings.append(f"{topic}: read {self.counts[topic]} message(s), the bag's index says {expected}")
        if self.tf.conflicts:
            r.warnings.append(f"TF frames with two parents (kept the first): {', '.join(sorted(self.tf.conflicts))}")
        if not self.m.gripper:
            r.warnings.append("no gripper mapping: gripper width 0 and open at every step")
        if self.m.eef is None:
            r.warnings.append("no eef mapping: end-effector pose is the identity at every step")
