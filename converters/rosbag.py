"""ROS1 ``.bag``, rosbag2 folders (sqlite3, mcap) and bare ROS2 ``.mcap`` -> MCAP episodes.

Read with ``rosbags`` (no ROS install). A :class:`~converters.mapping.Mapping` says which topics
become which episode fields; ``srvt-convert mcap --inspect BAG`` (:func:`inspect_text`) proposes one.

* :class:`Bag` opens a recording with the workarounds real bags need (typestores, the rosbag2
  QoS quirk, messages that only deserialise with the default typestore).
* :func:`import_bags` imports bags with one pass each (:class:`converters.rosbag_import.BagImporter`:
  time sync, episode splitting, image decoding, EpisodeWriter) into a temporary folder beside
  ``--out`` and moves the episodes in only when every bag imported: on any error nothing is
  left in ``--out``.

Conventions applied (those of srvt_data.episode): quaternions xyzw; camera extrinsics are
camera-to-world of the OpenCV optical frame; ``K`` gets +0.5 px on cx, cy (ROS puts pixel centres at
integer coordinates, we at u + 0.5; see converters.ros_messages); depth uint16 mm with
``depth_scale`` 0.001 or float32 m with 1.0; step times relative to the episode's first step (the
absolute bag time is kept in ``meta.extra["start_time_ns"]``). Without an action topic, a step's
action is the next step's end-effector pose and gripper command (``next_eef_pose``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections import Counter
from contextlib import suppress
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore
from tqdm import tqdm

from converters import ros_messages as rm
from converters.mapping import BagOverview, Mapping, propose_mapping
from converters.rosbag_import import BagError, BagImporter, BagReport, EpisodeSummary

__all__ = ["Bag", "BagError", "BagReport", "EpisodeSummary", "TopicStats", "import_bag", "import_bags",
           "inspect_text", "overview", "storage_kind"]


# --- opening a recording -----------------------------------------------------------------------


_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's safe loader when built in


def storage_kind(path: Path) -> str:
    """'ros1', 'rosbag2/sqlite3', 'rosbag2/mcap', 'mcap' (bare ROS2 file) or 'sqlite3' (bare .db3)."""
    if path.is_dir():
        meta = path / "metadata.yaml"
        if not meta.is_file():
            raise BagError(f"{path}: a folder without metadata.yaml is not a rosbag2 recording")
        try:
            info = (yaml.load(meta.read_text(), Loader=_YAML_LOADER) or {}).get("rosbag2_bagfile_information") or {}
        except (yaml.YAMLError, AttributeError) as e:
            raise BagError(f"{meta}: not a rosbag2 metadata file ({type(e).__name__})") from None
        return f"rosbag2/{info.get('storage_identifier', '?')}"
    return {".bag": "ros1", ".mcap": "mcap", ".db3": "sqlite3"}.get(path.suffix, "")


@dataclass
class TopicStats:
    topic: str
    msgtype: str
    count: int
    first_ns: int = 0
    last_ns: int = 0
    known: bool = True

    @property
    def rate_hz(self) -> float:
        span = self.last_ns - self.first_ns
        return (self.count - 1) * 1e9 / span if self.count > 1 and span > 0 else 0.0


@cache
def default_typestore(ros2: bool):
    """ROS2 Humble's or ROS1 Noetic's typestore, built once per process (AnyReader only reads it,
    and it keeps the deserialisers it generates, so every later bag reuses them)."""
    return get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)


class Bag:
    """One recording opened with rosbags' AnyReader plus the workarounds real bags need.

    * Typestores: the bag's own message definitions first, then ROS2 Humble / ROS1 Noetic.
    * rosbag2 folders whose metadata.yaml QoS profiles differ from the storage's (rosbags then
      matches no connection and yields nothing) are read from their storage files directly.
    * Messages that do not deserialise with the bag's definitions are retried with the default
      typestore; ``deserialize`` raises MessageError when both fail.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag file or folder")
        self.storage = storage_kind(self.path)
        if not self.storage:
            raise BagError(f"{self.path}: not a bag (expected a .bag or .mcap/.db3 file, or a rosbag2 folder)")
        self.ros2 = self.storage != "ros1"
        self.default_typestore = default_typestore(self.ros2)
        self.notes: list[str] = []
        self.metadata_counts: dict[str, int] = {}
        self.reader = self._open([self.path])
        if self.path.is_dir():
            files = self._storage_files_if_qos_mismatch()
            if files:
                self.reader.close()
                self.reader = self._open(files)
        self.topics: dict[str, TopicStats] = {}
        for name, info in self.reader.topics.items():
            self.topics[name] = TopicStats(name, info.msgtype or "?", info.msgcount, known=self.known(info.msgtype))

    def _open(self, paths: list[Path]) -> AnyReader:
        try:
            reader = AnyReader(paths, default_typestore=self.default_typestore)
            reader.open()
        except (AnyReaderError, OSError, KeyError, ValueError) as e:
            raise BagError(f"{self.path}: rosbags cannot open it ({e})") from None
        return reader

    def _storage_files_if_qos_mismatch(self) -> list[Path]:
        """The storage files, when rosbags would match none of a topic's messages (else [])."""
        folder = self.reader.readers[0].storage  # rosbags' DirectoryReader
        self.metadata_counts = {c.topic: c.msgcount for c in folder.connections}
        stored = [(c.topic, c.msgtype, c.ext) for s in folder.storages for c in s.connections]
        unmatched = [c.topic for c in folder.connections if c.msgcount and (c.topic, c.msgtype, c.ext) not in stored]
        files = [Path(getattr(s, "path", "")) for s in folder.storages]
        if unmatched and not folder.metadata.compression_mode and all(f.is_file() for f in files):
            self.notes.append(f"metadata.yaml QoS profiles of {', '.join(sorted(unmatched))} differ from the storage's: "
                              f"read {len(files)} storage file(s) directly")
            return files
        return []

    def known(self, msgtype: str | None) -> bool:
        return bool(msgtype) and (msgtype in self.reader.typestore.fielddefs or msgtype in self.default_typestore.fielddefs)

    def deserialize(self, raw, msgtype: str):
        with suppress(Exception):  # the bag's own definitions first
            return self.reader.deserialize(raw, msgtype)
        try:
            if self.ros2:
                return self.default_typestore.deserialize_cdr(raw, msgtype)
            return self.default_typestore.deserialize_ros1(raw, msgtype)
        except Exception as e:
            raise rm.MessageError(f"does not deserialise as {msgtype} ({type(e).__name__}: {e})") from None

    def messages(self, topics=None):
        """(topic, msgtype, log_time_ns, raw bytes) in log-time order, for ``topics`` (None: all)."""
        conns = [c for c in self.reader.connections if topics is None or c.topic in topics]
        if topics is not None and not conns:
            return
        for conn, t, raw in self.reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, t, raw

    def scan(self) -> dict[str, TopicStats]:
        """Read every message once (no deserialising) for exact counts and first/last times."""
        stats = {name: TopicStats(name, s.msgtype, 0, known=s.known) for name, s in self.topics.items()}
        for topic, _, t, _ in self.messages():
            s = stats[topic]
            s.first_ns = t if s.count == 0 else s.first_ns
            s.last_ns = t
            s.count += 1
        return stats

    def close(self) -> None:
        self.reader.close()

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- inspect -------------------------------------------------------------------------------------

_TF_SAMPLE = 2000  # /tf messages read for the frame tree


def overview(bag: Bag, progress: bool = False) -> BagOverview:
    """One pass over the bag: exact per-topic counts and rates, the TF tree, joint names, frame ids."""
    stats = {name: TopicStats(name, s.msgtype, 0, known=s.known) for name, s in bag.topics.items()}
    ov = BagOverview(topics=[])
    tf_seen = Counter()
    firsts = {rm.JOINT_STATE, rm.CAMERA_INFO, *rm.IMAGE_TYPES}
    bar = tqdm(total=sum(s.count for s in bag.topics.values()), desc=f"scan {bag.path.name}", unit="msg",
               disable=not progress, leave=False)
    for topic, msgtype, t, raw in bag.messages():
        bar.update()
        st = stats[topic]
        st.first_ns = t if st.count == 0 else st.first_ns
        st.last_ns = t
        st.count += 1
        want_tf = msgtype in rm.TF_TYPES and tf_seen[topic] < _TF_SAMPLE
        if not (want_tf or (msgtype in firsts and st.count == 1)):
            continue
        try:
            msg = bag.deserialize(raw, msgtype)
        except rm.MessageError:
            continue
        if want_tf:
            tf_seen[topic] += 1
            for ts in msg.transforms:
                child = rm.frame_name(ts.child_frame_id)
                ov.tf_parents.setdefault(child, rm.frame_name(ts.header.frame_id))
                if topic.endswith("tf_static"):
                    ov.tf_static.add(child)
        elif msgtype == rm.JOINT_STATE:
            ov.joint_names[topic] = list(msg.name)
        else:
            ov.frame_ids[topic] = msg.header.frame_id
    bar.close()
    ov.topics = [(s.topic, s.msgtype, s.count, s.rate_hz) for s in sorted(stats.values(), key=lambda s: s.topic)]
    return ov


def inspect_text(bag: Bag, progress: bool = False) -> str:
    """The ``--inspect`` report: a topic table (type, count, rate), notes and a proposed mapping."""
    ov = overview(bag, progress)
    width = max([len(t) for t, *_ in ov.topics] + [5])
    lines = [f"{bag.path} ({bag.storage})", f"{'topic':<{width}}  {'type':<40} {'count':>7} {'rate Hz':>8}"]
    for topic, msgtype, count, rate in ov.topics:
        flag = "" if bag.topics[topic].known else "   (unknown type: skipped)"
        lines.append(f"{topic:<{width}}  {msgtype:<40} {count:>7} {rate:>8.2f}{flag}")
    for topic, expected in sorted(bag.metadata_counts.items()):
        got = next((c for t, _, c, _ in ov.topics if t == topic), 0)
        if got != expected:
            lines.append(f"note: {topic}: metadata.yaml says {expected} message(s), the storage holds {got}")
    lines.extend(f"note: {n}" for n in bag.notes)
    if ov.tf_parents:
        lines.append(f"TF frames: {', '.join(sorted(set(ov.tf_parents) | set(ov.tf_parents.values())))}")
    lines += ["", "# --- proposed mapping (save as mapping.yaml and edit) ---", propose_mapping(ov)]
    return "\n".join(lines)


# --- the import -------------------------------------------------------------------------------------


def import_bag(bag: Bag, mapping: Mapping, out_dir: str | os.PathLike, *, compression: str = "lz4",
               rgb_format: str = "raw", progress: bool = False, prefix: str | None = None) -> BagReport:
    """Import one opened bag into ``out_dir`` (episodes ``{prefix}_{k:03d}.mcap``), not atomically."""
    return BagImporter(bag, mapping, Path(out_dir), prefix=prefix or _stem(bag.path), compression=compression,
                       rgb_format=rgb_format, progress=progress).run()


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".bag", ".mcap", ".db3"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name) or "bag"


def import_bags(paths: list[str | os.PathLike], mapping: Mapping, out: str | os.PathLike, *,
                compression: str = "lz4", rgb_format: str = "raw", progress: bool = False) -> list[BagReport]:
    """Import every bag into ``out`` atomically: all episodes appear, or none (and no temp files).

    Episodes are named ``{bag stem}_{k:03d}.mcap``; an existing ``out`` must not already hold those
    names. Raises BagError (one line) on the first bag that cannot be imported.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stems = [_stem(Path(p)) for p in paths]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise BagError(f"bags with the same name {dupes} would write the same episode files; rename one")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.importing-", dir=out.parent))
    reports = []
    try:
        for path in paths:
            with Bag(path) as bag:
                reports.append(import_bag(bag, mapping, tmp, compression=compression, rgb_format=rgb_format,
                                          progress=progress))
        _commit(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for report in reports:
        for e in report.episodes:
            e.path = out / e.path.name
    return reports


def _commit(tmp: Path, out: Path) -> None:
    """Move the finished episodes from ``tmp`` into ``out`` (a rename when ``out`` is new)."""
    if not out.exists():
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp made it private
        os.replace(tmp, out)
        return
    if not out.is_dir():
        raise BagError(f"{out}: exists and is not a folder")
    clash = sorted(p.name for p in tmp.iterdir() if (out / p.name).exists())
    if clash:
        raise BagError(f"{out}: already holds {', '.join(clash[:3])}{' ...' if len(clash) > 3 else ''}; "
                       f"choose another --out or remove them")
    for p in sorted(tmp.iterdir()):
        os.replace(p, out / p.name)
