"""The MCAP episode format: exact round trips, streaming, crash safety, interoperability."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from srvt_data import topics as T
from srvt_data.episode import CameraFrame, CameraInfo, Episode, EpisodeInfo, EpisodeMeta, KeyPose, Step, Transform
from srvt_data.mcap_io import (
    EpisodeFormatError,
    EpisodeReader,
    EpisodeWriter,
    part_path,
    read_episode,
    rewrite_annotations,
    salvage,
    write_episode,
)
from srvt_data.sample import make_sample_episode

# --- exact comparison ---------------------------------------------------------------------------


def assert_same(a, b, where="episode"):
    """Bit-exact equality of episodes: arrays by dtype, shape and bytes; floats by their bits."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        assert a.tobytes() == b.tobytes(), f"{where}: array bytes differ"
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b) or sorted(a) == sorted(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert isinstance(b, float) and np.float64(a).tobytes() == np.float64(b).tobytes(), f"{where}: {a!r} != {b!r}"
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


# --- hypothesis strategies ----------------------------------------------------------------------

names = st.from_regex(r"[a-z][a-z0-9_]{0,8}", fullmatch=True)
texts = st.text(st.characters(blacklist_categories=("Cs",)), max_size=20)
f64 = st.floats(allow_nan=True, allow_infinity=True, width=64)
small_ints = st.integers(0, 2**31)


def vec(n):
    return arrays(np.float64, n, elements=f64)


@st.composite
def transforms(draw):
    return Transform(draw(vec(3)), draw(vec(4)))


@st.composite
def episodes(draw):
    cams = {}
    for name in draw(st.lists(names, max_size=2, unique=True)):
        w, h = draw(st.integers(1, 6)), draw(st.integers(1, 6))
        depth_dtype = draw(st.sampled_from([np.float32, np.uint16]))
        cams[name] = (CameraInfo(name, w, h, draw(arrays(np.float64, (3, 3), elements=f64)), draw(vec(draw(st.integers(0, 8)))),
                                 draw(st.sampled_from(["plumb_bob", "rational_polynomial"])),
                                 draw(st.one_of(st.none(), transforms())),
                                 draw(st.sampled_from([1.0, 0.001]))), depth_dtype)
    n_joints = draw(st.integers(0, 4))
    n_action = draw(st.integers(0, 5))
    meta = EpisodeMeta(
        id=draw(texts), task=draw(texts), env=draw(texts), robot=draw(texts), controller=draw(texts),
        fps=draw(st.floats(1e-3, 1e4)), seed=draw(st.one_of(st.none(), st.integers(-(2**40), 2**40))),
        success=draw(st.one_of(st.none(), st.booleans())), source=draw(texts), device=draw(texts),
        extra=draw(st.dictionaries(names, texts, max_size=3)),
    )
    info = EpisodeInfo(
        meta=meta, instruction=draw(texts), joint_names=draw(st.lists(names, min_size=n_joints, max_size=n_joints)),
        action_names=draw(st.lists(names, max_size=3)), action_space=draw(texts),
        cameras={k: c for k, (c, _) in cams.items()}, eef_frame=draw(st.sampled_from(["world", "base"])),
        base_pose=draw(transforms()), sim=draw(st.dictionaries(names, texts, max_size=3)),
        attachments=draw(st.dictionaries(st.sampled_from(["model.xml", "controller.json", "notes.bin"]),
                                         st.binary(max_size=64), max_size=3)),
    )
    n_steps = draw(st.integers(0, 4))
    times = sorted(draw(st.lists(st.integers(0, 2**62), min_size=n_steps, max_size=n_steps, unique=True)))
    has_efforts = draw(st.booleans()) and n_joints > 0
    steps = []
    for i, t in enumerate(times):
        frames = {}
        for name, (cam, depth_dtype) in cams.items():
            if not draw(st.booleans()):
                continue
            rgb = draw(st.one_of(st.none(), arrays(np.uint8, (cam.height, cam.width, 3))))
            depth = draw(st.one_of(st.none(), arrays(depth_dtype, (cam.height, cam.width))))
            if rgb is None and depth is None:
                continue
            ext = draw(transforms()) if cam.extrinsic is None else None
            frames[name] = CameraFrame(rgb, depth, ext)
        steps.append(Step(
            index=i * draw(st.integers(1, 3)) + i, time_ns=t, joint_positions=draw(vec(n_joints)),
            joint_velocities=draw(vec(n_joints)), joint_efforts=draw(vec(n_joints)) if has_efforts else np.zeros(0),
            eef_pose=draw(transforms()), gripper_width=draw(f64), gripper_closed=draw(st.booleans()),
            action=draw(vec(n_action)), sim_state=draw(st.one_of(st.none(), vec(draw(st.integers(0, 6))))),
            cameras=frames,
        ))
    for prev, step in zip(steps, steps[1:]):
        step.index = max(step.index, prev.index + 1)
    kps = [KeyPose(draw(small_ints), draw(st.integers(0, 2**62)), draw(names), draw(texts)) for _ in range(draw(st.integers(0, 3)))]
    wps = [KeyPose(draw(small_ints), draw(st.integers(0, 2**62)), "expert", draw(texts)) for _ in range(draw(st.integers(0, 2)))]
    meta.steps = n_steps
    return Episode(info, steps, kps, wps)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(ep=episodes(), compression=st.sampled_from(["none", "lz4", "zstd"]), rgb_format=st.sampled_from(["raw", "png"]))
def test_round_trip_is_bit_exact(tmp_path_factory, ep, compression, rgb_format):
    path = tmp_path_factory.mktemp("rt") / "ep.mcap"
    write_episode(path, ep, compression=compression, rgb_format=rgb_format)
    assert not part_path(path).exists()
    back = read_episode(path)
    assert_same(ep, back)


# --- reading subsets ----------------------------------------------------------------------------


def test_time_range_and_camera_subset(tmp_path):
    ep = make_sample_episode(steps=20, image_size=16)
    path = write_episode(tmp_path / "ep.mcap", ep)
    with EpisodeReader(path) as r:
        t0, t1 = ep.steps[5].time_ns, ep.steps[9].time_ns
        part = list(r.iter_steps(start_ns=t0, end_ns=t1, cameras=["wrist"]))
        assert [s.index for s in part] == [5, 6, 7, 8]
        assert all(set(s.cameras) == {"wrist"} for s in part)
        assert_same(part[0].cameras["wrist"], ep.steps[5].cameras["wrist"])
        low = list(r.iter_steps(images=False))
        assert len(low) == 20 and all(not s.cameras for s in low)
        with pytest.raises(EpisodeFormatError, match="no camera"):
            list(r.iter_steps(cameras=["nope"]))


def test_state_first_steps_without_images(tmp_path):
    ep = make_sample_episode(steps=12, image_size=8, camera_every=4)
    back = read_episode(write_episode(tmp_path / "ep.mcap", ep))
    assert [s.index for s in back.steps if s.cameras] == [0, 4, 8]
    assert_same(ep, back)


def test_streaming_reader_memory_is_bounded(tmp_path):
    """A ~100 MB episode is read with a peak far below its size (one chunk at a time)."""
    ep = make_sample_episode(steps=1, image_size=256)
    info, step = ep.info, ep.steps[0]
    path = tmp_path / "big.mcap"
    with EpisodeWriter(path, info, compression="none") as w:
        for i in range(220):
            w.write_step(dataclasses.replace(step, index=i, time_ns=i * 50_000_000))
        w.finish()
    size = path.stat().st_size
    assert size > 100e6
    tracemalloc.start()
    with EpisodeReader(path) as r:
        n = sum(1 for _ in r.iter_steps())
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert n == 220
    assert peak < 0.25 * size, f"peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"


# --- crash safety -------------------------------------------------------------------------------

KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    from srvt_data.mcap_io import EpisodeWriter, write_episode
    from srvt_data.sample import make_sample_episode
    out = sys.argv[1]
    write_episode(f"{out}/ep0.mcap", make_sample_episode(steps=10, image_size=16, seed=0))
    ep = make_sample_episode(steps=40, image_size=16, seed=1)
    w = EpisodeWriter(f"{out}/ep1.mcap", ep.info, chunk_bytes=1)  # one chunk per step
    for step in ep.steps[:25]:
        w.write_step(step)
    print("wrote 25", flush=True)
    time.sleep(60)
    """
)


def test_sigkill_keeps_earlier_episodes_and_salvages(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "wrote 25"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert_same(read_episode(tmp_path / "ep0.mcap"), make_sample_episode(steps=10, image_size=16, seed=0))
    part = tmp_path / "ep1.mcap.part"
    assert part.exists() and not (tmp_path / "ep1.mcap").exists()
    with pytest.raises(EpisodeFormatError, match="salvage"):
        EpisodeReader(part)
    report = salvage(part)
    assert report.output == tmp_path / "ep1.mcap" and report.steps == 25
    back = read_episode(report.output)
    original = make_sample_episode(steps=40, image_size=16, seed=1)
    assert back.info.meta.steps == 25 and back.info.meta.extra["salvaged_from"] == "ep1.mcap.part"
    assert_same(back.steps, original.steps[:25])
    assert_same(back.info.attachments, original.info.attachments)


@pytest.mark.parametrize("fraction", [0.3, 0.55, 0.8, 0.97])
def test_truncated_file_salvages_whole_steps(tmp_path, fraction):
    ep = make_sample_episode(steps=30, image_size=16)
    path = tmp_path / "ep.mcap"
    with EpisodeWriter(path, ep.info, chunk_bytes=3000) as w:
        for s in ep.steps:
            w.write_step(s)
        w.finish(success=True)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap.part"
    cut.write_bytes(data[: int(len(data) * fraction)])
    report = salvage(cut)
    assert 0 < report.steps <= 30 and report.bytes_kept + report.bytes_lost == int(len(data) * fraction)
    back = read_episode(report.output)
    assert_same(back.steps, ep.steps[: report.steps])
    assert not list(tmp_path.glob("*.salvage*"))


def test_exception_inside_writer_leaves_nothing(tmp_path):
    ep = make_sample_episode(steps=5, image_size=8)
    with pytest.raises(RuntimeError):
        with EpisodeWriter(tmp_path / "ep.mcap", ep.info) as w:
            w.write_step(ep.steps[0])
            raise RuntimeError("recorder crashed")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_inconsistent_steps(tmp_path):
    ep = make_sample_episode(steps=3, image_size=8)
    with EpisodeWriter(tmp_path / "ep.mcap", ep.info) as w:
        w.write_step(ep.steps[1])
        with pytest.raises(ValueError, match="indices must increase"):
            w.write_step(ep.steps[0])
        bad = dataclasses.replace(ep.steps[2], cameras={"overhead": CameraFrame(rgb=np.zeros((3, 3, 3), np.uint8))})
        with pytest.raises(ValueError, match="rgb must be uint8"):
            w.write_step(bad)
        bad = dataclasses.replace(ep.steps[2], cameras={"wrist": CameraFrame(rgb=ep.steps[2].cameras["wrist"].rgb)})
        with pytest.raises(ValueError, match="needs a per-frame extrinsic"):
            w.write_step(bad)


def test_rewrite_annotations_keeps_everything_else(tmp_path):
    ep = make_sample_episode(steps=15, image_size=8)
    path = write_episode(tmp_path / "ep.mcap", ep)
    new = [KeyPose(3, ep.steps[3].time_ns, "peract", "gripper"), KeyPose(14, ep.steps[14].time_ns, "peract", "last")]
    rewrite_annotations(path, key_poses=new)
    back = read_episode(path)
    assert_same(back.key_poses, new)
    assert_same(dataclasses.replace(back, key_poses=[]), ep)
    rewrite_annotations(path, key_poses=new[:1])
    assert_same(read_episode(path).key_poses, new[:1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.mcap"]


# --- interoperability ---------------------------------------------------------------------------


def test_files_follow_the_mcap_spec_and_foxglove_schemas(tmp_path):
    """A generic reader validates every CRC and decodes every message from the embedded schemas."""
    from google.protobuf.descriptor_pb2 import FileDescriptorSet
    from mcap.reader import NonSeekingReader
    from mcap_protobuf.decoder import DecoderFactory

    import foxglove_schemas_protobuf.JointStates_pb2 as fox_js

    path = write_episode(tmp_path / "ep.mcap", make_sample_episode(steps=6, image_size=8), compression="zstd")
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        seen = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = (schema, decoded)
    assert set(seen) >= {T.JOINT_STATES, T.EEF_POSE, T.GRIPPER, T.ACTION, T.SIM_STATE, T.TF, T.TF_STATIC,
                         T.INSTRUCTION, T.color_topic("wrist"), T.depth_topic("wrist"), T.camera_info_topic("overhead")}
    for topic, (schema, decoded) in seen.items():
        assert schema.name in T.expected_schemas(topic)
        assert decoded.DESCRIPTOR.full_name == schema.name
        if schema.name.startswith("foxglove."):
            # the embedded definition is exactly Foxglove's published one
            ours = {fd.name: fd for fd in FileDescriptorSet.FromString(schema.data).file}
            msg_file = ours[f"foxglove/{schema.name.split('.')[1]}.proto"]
            module = __import__(f"foxglove_schemas_protobuf.{schema.name.split('.')[1]}_pb2", fromlist=["x"])
            assert msg_file.SerializeToString() == module.DESCRIPTOR.serialized_pb
    assert seen[T.JOINT_STATES][1].joints[0].name == "joint1"
    assert fox_js.DESCRIPTOR.name == "foxglove/JointStates.proto"



@pytest.mark.parametrize("dtype,shape,encoding", [(np.uint8, (3, 5, 3), "rgb8"), (np.uint16, (300, 7), "16UC1"),
                                                  (np.float32, (2, 2), "32FC1"), (np.uint8, (0, 4, 3), "rgb8")])
def test_raw_image_view_parses_as_the_full_message(dtype, shape, encoding):
    """The one-copy serialisation decodes to the same RawImage as protobuf's own (varint lengths > 1 byte too)."""
    from srvt_data import schemas as pb
    from srvt_data.mcap_io import RawImageView

    rng = np.random.default_rng(0)
    array = rng.integers(0, 255, size=shape).astype(dtype)
    view = RawImageView(123_456_789_012, "cam_optical", array[:, ::1], encoding)
    parsed = pb.RawImage.FromString(view.SerializeToString())
    assert parsed == view.to_message()
    assert parsed.data == array.tobytes() and parsed.step == array.strides[0]
    assert (parsed.height, parsed.width, parsed.encoding) == (shape[0], shape[1], encoding)
    assert parsed.timestamp.ToNanoseconds() == 123_456_789_012
    # a non-contiguous view is made contiguous first
    strided = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)[:, ::2]
    assert pb.RawImage.FromString(RawImageView(0, "c", strided, "rgb8").SerializeToString()).data == strided.tobytes()

# --- bad input through the command-line tools ---------------------------------------------------


def _wrong_schema_file(path: Path) -> None:
    from mcap.writer import Writer

    from srvt_data import schemas as pb

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foxglove.Log", "protobuf", pb.file_descriptor_set(pb.Log))
        w.register_channel(T.JOINT_STATES, "protobuf", sid)
        w.add_metadata("episode", {"id": "x", "task": "t"})
        w.finish()


@pytest.mark.parametrize("kind", ["random", "header", "truncated", "wrong_schema", "missing"])
@pytest.mark.parametrize("tool", ["srvt-inspect", "srvt-doctor"])
def test_corrupt_input_gives_one_line_error(tmp_path, kind, tool):
    path = tmp_path / "bad.mcap"
    if kind == "random":
        path.write_bytes(np.random.default_rng(0).bytes(5000))
    elif kind == "header":
        path.write_bytes(b"\x89MCAP0\r")
    elif kind == "truncated":
        good = write_episode(tmp_path / "good.mcap", make_sample_episode(steps=5, image_size=8)).read_bytes()
        path.write_bytes(good[: len(good) // 2])
    elif kind == "wrong_schema":
        _wrong_schema_file(path)
    exe = Path(sys.executable).parent / tool
    out = subprocess.run([str(exe), str(path)], capture_output=True, text=True, timeout=120)
    text = (out.stdout + out.stderr).strip()
    assert out.returncode == 1, text
    assert "Traceback" not in text
    assert len(text.splitlines()) == 1, text
    assert str(path) in text
    if kind == "wrong_schema":
        assert "has schema foxglove.Log" in text and "expected foxglove.JointStates" in text


def test_doctor_reports_problems(tmp_path):
    from srvt_data.doctor import check_episode

    ep = make_sample_episode(steps=8, image_size=8)
    good = write_episode(tmp_path / "good.mcap", ep)
    assert check_episode(good) == []
    ep.steps[3].action[0] = np.nan
    ep.steps[4].eef_pose.rotation[:] = [0, 0, 0, 2.0]
    ep.expert_waypoints.append(KeyPose(99, 0, "expert", "bogus"))
    problems = check_episode(write_episode(tmp_path / "bad.mcap", ep))
    text = "\n".join(problems)
    assert "step 3 /action: non-finite value" in text
    assert "step 4 /robot/eef_pose: orientation is not a unit quaternion" in text
    assert "step 99 names no recorded step" in text
    assert all(line.startswith(str(tmp_path / "bad.mcap")) for line in problems)


def test_inspect_and_doctor_cli(tmp_path):
    from srvt_data.cli import doctor_main, inspect_main

    ep = make_sample_episode(steps=8, image_size=8)
    ep.key_poses = [KeyPose(7, ep.steps[7].time_ns, "peract", "last")]
    write_episode(tmp_path / "a.mcap", ep)
    (tmp_path / "b.mcap.part").write_bytes(b"")
    assert doctor_main([str(tmp_path)]) == 0
    assert inspect_main([str(tmp_path / "a.mcap"), "--topics"]) == 0


def test_inspect_summary_text(tmp_path):
    from srvt_data.cli import summarize

    ep = make_sample_episode(steps=8, image_size=8)
    ep.key_poses = [KeyPose(7, ep.steps[7].time_ns, "peract", "last")]
    with EpisodeReader(write_episode(tmp_path / "a.mcap", ep)) as r:
        text = summarize(r)
    assert "steps 8" in text and "success yes" in text and "lift the red cube" in text
    assert "camera wrist: 8x8 moving, 8 rgb / 8 depth frames" in text
    assert "key poses: 1 (peract) at steps [7]" in text
    assert "expert waypoints: 4 (expert)" in text


def test_salvage_cli(tmp_path):
    from srvt_data.cli import doctor_main

    ep = make_sample_episode(steps=10, image_size=8)
    data = write_episode(tmp_path / "x.mcap", ep).read_bytes()
    (tmp_path / "x.mcap").unlink()
    (tmp_path / "y.mcap.part").write_bytes(data[: len(data) * 3 // 4])
    assert doctor_main(["--salvage", str(tmp_path / "y.mcap.part")]) == 0
    assert read_episode(tmp_path / "y.mcap").steps
    assert doctor_main(["--salvage", str(tmp_path / "y.mcap.part")]) == 1  # refuses to overwrite
    os.remove(tmp_path / "y.mcap")
