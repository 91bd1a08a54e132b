"""ROS bag import: synthetic bags in every storage kind checked field by field, real bags, bad input."""

from __future__ import annotations

import io
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image as PILImage
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from converters import ros_messages, rosbag_import
from converters import synthetic_bag as sb
from converters.mapping import MappingError, load_mapping, mapping_from_dict
from converters.mcap_import_cli import mcap_main
from converters.rosbag import Bag, BagError, import_bags
from srvt_data.mcap_io import read_episode

STORAGES = ["ros1", "sqlite3", "mcap", "bare-mcap"]


@pytest.fixture
def settle_often(monkeypatch):
    """Settle every 50 ms of log time with a 5 ms lateness allowance (the bags log 3 ms late), so a
    1 s bag goes through ~20 settles: every streaming boundary case, not just the final flush."""
    monkeypatch.setattr(rosbag_import, "SETTLE_EVERY_NS", 50_000_000)
    monkeypatch.setattr(rosbag_import, "LATE_NS", 5_000_000)


def bag_path(root: Path, storage: str) -> Path:
    return root / {"ros1": "rec.bag", "bare-mcap": "rec.mcap"}.get(storage, "rec")


def full_mapping(**overrides) -> dict:
    m = {
        "world_frame": "world",
        "base_frame": "base",
        "cameras": {
            "front": {"image": "/front/color/image_raw", "depth": "/front/depth/image_raw",
                      "camera_info": "/front/color/camera_info"},
            "side": {"image": "/side/image/compressed", "depth": "/side/depth/compressedDepth",
                     "camera_info": "/side/camera_info",
                     "extrinsic": {"translation": sb.SIDE_EXTRINSIC[0].tolist(),
                                   "rotation": sb.SIDE_EXTRINSIC[1].tolist()}},
            "wrist": {"image": "/wrist/image/compressed", "depth": "/wrist/depth/image",
                      "camera_info": "/wrist/camera_info"},
        },
        "joints": {"topic": "/joint_states"},
        "eef": {"frame": "tool0"},
        "gripper": {"topic": "/gripper/width", "field": "data", "close_below": 0.02, "open_above": 0.05},
        "instruction": {"topic": "/instruction"},
        "sync": {"reference": "/side/image/compressed", "method": "nearest", "tolerance": 0.02},
    }
    m.update(overrides)
    return m


def compose(a, b):
    ra = Rotation.from_quat(a[1])
    return ra.apply(b[0]) + a[0], (ra * Rotation.from_quat(b[1])).as_quat()


def same_rotation(q1, q2, atol=1e-9) -> bool:
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < atol


@pytest.fixture(scope="module", params=[*STORAGES, "ros1-streaming"])
def imported(request, tmp_path_factory):
    """A synthetic bag (front camera frame 3 dropped) in one storage kind, imported with the full mapping.

    ``ros1-streaming`` imports with many small settles instead of one at the end of the bag.
    """
    storage = request.param.split("-streaming")[0]
    root = tmp_path_factory.mktemp(request.param)
    bag = bag_path(root, storage)
    truth = sb.write_synthetic_bag(bag, storage, drop=(3,))
    with pytest.MonkeyPatch.context() as mp:
        if request.param.endswith("-streaming"):
            mp.setattr(rosbag_import, "SETTLE_EVERY_NS", 50_000_000)
            mp.setattr(rosbag_import, "LATE_NS", 5_000_000)
        reports = import_bags([bag], mapping_from_dict(full_mapping()), root / "out")
    return truth, reports[0], read_episode(reports[0].episodes[0].path)


def test_import_matches_what_was_written(imported):
    truth, report, ep = imported
    n = len(truth.frame_times)
    assert len(report.episodes) == 1 and len(ep.steps) == n
    # times: header stamps, relative to the first step; the absolute start is kept
    assert [s.time_ns for s in ep.steps] == (truth.frame_times - truth.frame_times[0]).tolist()
    assert ep.meta.extra["start_time_ns"] == str(truth.frame_times[0])
    assert ep.meta.fps == pytest.approx(10.0)
    assert ep.info.instruction == truth.instruction
    assert ep.info.joint_names == sb.JOINTS
    base_t, base_q = sb.BASE_IN_WORLD
    np.testing.assert_allclose(ep.info.base_pose.translation, base_t)
    for i, step in enumerate(ep.steps):
        j = 2 * i  # joint states run at twice the camera rate, every other one at the frame stamp
        np.testing.assert_array_equal(step.joint_positions, truth.joint_positions[j])
        np.testing.assert_array_equal(step.joint_velocities, truth.joint_velocities[j])
        np.testing.assert_array_equal(step.joint_efforts, truth.joint_efforts[j])
        t, q = compose(sb.BASE_IN_WORLD, (truth.tool_in_base[j, :3], truth.tool_in_base[j, 3:]))
        np.testing.assert_allclose(step.eef_pose.translation, t, atol=1e-9)
        assert same_rotation(step.eef_pose.rotation, q)
        assert step.gripper_width == pytest.approx(truth.gripper_width[i], abs=1e-7)  # Float32 on the wire
        # the width only falls, so the hysteresis closes once below close_below and stays closed
        assert step.gripper_closed == bool(truth.gripper_width[i] < 0.02)
        nxt = ep.steps[min(i + 1, n - 1)]
        np.testing.assert_allclose(step.action[:3], nxt.eef_pose.translation)
        assert step.action[7] == (1.0 if nxt.gripper_closed else -1.0)


def test_camera_calibration(imported):
    truth, _, ep = imported
    h, w = truth.size
    for name in ("front", "side", "wrist"):
        cam = ep.info.cameras[name]
        expected = truth.K[name].copy()
        expected[:2, 2] += 0.5  # ROS pixel centres at integers -> ours at u + 0.5
        np.testing.assert_allclose(cam.K, expected)
        np.testing.assert_allclose(cam.D, [0.1, -0.05, 0, 0, 0])
        assert (cam.width, cam.height) == (w, h)
    assert ep.info.cameras["front"].depth_scale == 0.001
    assert ep.info.cameras["side"].depth_scale == 1.0 and ep.info.cameras["wrist"].depth_scale == 1.0
    front, side = ep.info.cameras["front"].extrinsic, ep.info.cameras["side"].extrinsic
    np.testing.assert_allclose(front.translation, sb.FRONT_EXTRINSIC[0])
    assert same_rotation(front.rotation, sb.FRONT_EXTRINSIC[1])
    np.testing.assert_allclose(side.translation, sb.SIDE_EXTRINSIC[0])
    assert same_rotation(side.rotation, sb.SIDE_EXTRINSIC[1])
    assert ep.info.cameras["wrist"].extrinsic is None  # moving: per frame


def test_camera_frames(imported):
    truth, report, ep = imported
    front_i = 0
    for i, step in enumerate(ep.steps):
        if i == 3:
            assert "front" not in step.cameras  # dropped in the bag
        else:
            f = step.cameras["front"]
            np.testing.assert_array_equal(f.rgb, truth.rgb["front"][front_i])
            assert f.depth.dtype == np.uint16
            np.testing.assert_array_equal(f.depth, truth.depth["front"][front_i])
            front_i += 1
        side = step.cameras["side"]
        np.testing.assert_array_equal(side.rgb, truth.rgb["side"][i])  # png: lossless
        np.testing.assert_allclose(side.depth, sb.decode_compressed_depth_truth(truth.depth["side"][i]), rtol=1e-6)
        np.testing.assert_allclose(side.depth, truth.depth["side"][i], rtol=0.01)  # within quantisation
        wrist = step.cameras["wrist"]
        assert np.abs(wrist.rgb.astype(int) - truth.rgb["wrist"][i]).mean() < 4  # jpeg
        assert wrist.depth.dtype == np.float32
        np.testing.assert_array_equal(wrist.depth, truth.depth["wrist"][i])
        j = 2 * i
        tool = (truth.tool_in_base[j, :3], truth.tool_in_base[j, 3:])
        t, q = compose(compose(sb.BASE_IN_WORLD, tool), sb.WRIST_IN_TOOL)
        np.testing.assert_allclose(wrist.extrinsic.translation, t, atol=1e-9)
        assert same_rotation(wrist.extrinsic.rotation, q)
    assert report.episodes[0].frames == {"front": len(ep.steps) - 1, "side": len(ep.steps), "wrist": len(ep.steps)}
    assert report.dropped_frames["/front/color/image_raw"] == 1
    assert report.dropped_frames["/side/image/compressed"] == 0
    assert "~1 frame(s) dropped" in str(report)


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory):
    root = tmp_path_factory.mktemp("ros1_plain")
    bag = root / "plain.bag"
    return bag, sb.write_synthetic_bag(bag, "ros1")


@pytest.mark.parametrize("streaming", [False, True])
def test_interpolated_sync_at_joint_rate(ros1_bag, tmp_path, streaming, request):
    if streaming:
        request.getfixturevalue("settle_often")
    bag, truth = ros1_bag
    m = mapping_from_dict(full_mapping(sync={"reference": "/joint_states", "method": "interpolate", "tolerance": 0.06}))
    report = import_bags([bag], m, tmp_path / "out")[0]
    ep = read_episode(report.episodes[0].path)
    assert len(ep.steps) == len(truth.joint_times)
    # Float32 has no header: the gripper runs on log times (stamp + 3 ms), the joints on header stamps
    gripper_times = (truth.frame_times + sb.LOG_LAG).astype(float)
    for k, step in enumerate(ep.steps):
        i, odd = divmod(k, 2)
        expected = np.interp(float(truth.joint_times[k]), gripper_times, truth.gripper_width.astype(np.float32))
        assert step.gripper_width == pytest.approx(expected, abs=1e-7)
        np.testing.assert_array_equal(step.joint_positions, truth.joint_positions[k])
        if odd:
            assert step.cameras == {}  # each image goes to its nearest step only
        else:
            np.testing.assert_array_equal(step.cameras["front"].rgb, truth.rgb["front"][i])


def test_nearest_sync_drops_steps_out_of_tolerance(ros1_bag, tmp_path):
    bag, truth = ros1_bag
    m = mapping_from_dict(full_mapping(sync={"reference": "/joint_states", "method": "nearest", "tolerance": 0.02}))
    report = import_bags([bag], m, tmp_path / "out")[0]
    assert report.episodes[0].steps == len(truth.frame_times)  # the mid-way joint states have no gripper sample
    assert report.dropped_steps == {"no gripper (/gripper/width) within 0.02 s": len(truth.frame_times)}


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_pose_topic_and_action_topic(tmp_path, storage):
    """eef from a PoseStamped in the base frame (composed with TF), action from a Float64MultiArray."""
    bag = bag_path(tmp_path, storage)
    truth = sb.write_synthetic_bag(bag, storage, frames=6)
    m = mapping_from_dict(full_mapping(eef={"topic": "/eef_pose"}, action={"topic": "/arm/command", "field": "data"}))
    ep = read_episode(import_bags([bag], m, tmp_path / "out")[0].episodes[0].path)
    assert ep.info.action_names == [f"data[{i}]" for i in range(7)]
    for i, step in enumerate(ep.steps):
        np.testing.assert_array_equal(step.action, truth.action[i])
        t, q = compose(sb.BASE_IN_WORLD, (truth.tool_in_base[2 * i, :3], truth.tool_in_base[2 * i, 3:]))
        np.testing.assert_allclose(step.eef_pose.translation, t, atol=1e-9)
        assert same_rotation(step.eef_pose.rotation, q)


def test_log_time_stamps(ros1_bag, tmp_path):
    bag, truth = ros1_bag
    m = mapping_from_dict(full_mapping(sync={"reference": "/side/image/compressed", "stamp": "log", "tolerance": 0.02}))
    ep = read_episode(import_bags([bag], m, tmp_path / "out")[0].episodes[0].path)
    assert ep.meta.extra["start_time_ns"] == str(truth.frame_times[0] + sb.LOG_LAG)


@pytest.mark.parametrize("streaming", [False, True])
def test_split_by_gap_and_marker(tmp_path, streaming, request):
    if streaming:
        request.getfixturevalue("settle_often")
    gap_bag = tmp_path / "gap.bag"
    sb.write_synthetic_bag(gap_bag, "ros1", gap_after=5, gap_s=3.0, markers=(4, 8))
    by_gap = import_bags([gap_bag], mapping_from_dict(full_mapping(split={"by": "gap", "gap": 1.0})), tmp_path / "g")[0]
    assert [e.steps for e in by_gap.episodes] == [6, 6]
    assert [e.path.name for e in by_gap.episodes] == ["gap_000.mcap", "gap_001.mcap"]
    second = read_episode(by_gap.episodes[1].path)
    assert second.steps[0].time_ns == 0 and second.steps[0].index == 0
    by_marker = import_bags([gap_bag], mapping_from_dict(full_mapping(split={"by": "marker", "marker": "/episode_start"})),
                            tmp_path / "m")[0]
    assert [e.steps for e in by_marker.episodes] == [4, 4, 4]
    whole = import_bags([gap_bag], mapping_from_dict(full_mapping()), tmp_path / "w")[0]
    assert [e.steps for e in whole.episodes] == [12]
    assert len(whole.time_gaps) == 1 and whole.time_gaps[0][1] == pytest.approx(3.1)
    assert "1 time gap(s) in the reference stream: 3.10 s at 0.50 s" in str(whole)


def test_messages_logged_too_late_are_reported(tmp_path, settle_often):
    bag = tmp_path / "late.bag"
    sb.write_synthetic_bag(bag, "ros1", late=(4,))
    report = import_bags([bag], mapping_from_dict(full_mapping()), tmp_path / "out")[0]
    ep = read_episode(report.episodes[0].path)
    assert [i for i, s in enumerate(ep.steps) if s.cameras["front"].rgb is None] == [4]
    assert all(s.cameras["front"].depth is not None for s in ep.steps)  # its depth came on time
    assert report.skipped == {"/front/color/image_raw: stamped more than 0.005 s before it was logged": 1}


# --- bad input --------------------------------------------------------------------------------------


def test_missing_topic_lists_existing_topics(ros1_bag, tmp_path):
    bag, _ = ros1_bag
    m = mapping_from_dict(full_mapping(joints={"topic": "/robot/joint_states"}))
    with pytest.raises(BagError) as err:
        import_bags([bag], m, tmp_path / "out")
    msg = str(err.value)
    assert "\n" not in msg and "/robot/joint_states (joints.topic) is not in the bag" in msg
    assert "/joint_states (sensor_msgs/msg/JointState)" in msg and "/tf (tf2_msgs/msg/TFMessage)" in msg
    assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == []


def test_wrong_message_type_is_an_error(ros1_bag, tmp_path):
    bag, _ = ros1_bag
    with pytest.raises(BagError, match=r"joints.topic topic /gripper/width is std_msgs/msg/Float32, expected sensor_msgs"):
        import_bags([bag], mapping_from_dict(full_mapping(joints={"topic": "/gripper/width"})), tmp_path / "out")


def test_unknown_message_type_is_skipped_with_a_warning(tmp_path):
    bag = tmp_path / "rec"
    sb.write_synthetic_bag(bag, "sqlite3", frames=4)
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as con:  # as if recorded without the custom package's definitions
        con.execute("DELETE FROM message_definitions WHERE topic_type = ?", (sb.BLOB_TYPE,))
    report = import_bags([bag], mapping_from_dict(full_mapping()), tmp_path / "out")[0]
    assert report.episodes[0].steps == 4
    assert "skipped topic(s) of unknown message type: /diagnostics_blob (custom_msgs/msg/Blob)" in str(report)


def test_failure_mid_write_leaves_nothing(ros1_bag, tmp_path, monkeypatch):
    bag, _ = ros1_bag
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("user data")
    calls = {"n": 0}
    real = ros_messages.decode_color

    def flaky(msg, msgtype):
        calls["n"] += 1
        if calls["n"] > 10:
            raise RuntimeError("disk on fire")
        return real(msg, msgtype)

    monkeypatch.setattr(ros_messages, "decode_color", flaky)
    with pytest.raises(RuntimeError, match="disk on fire"):
        import_bags([bag], mapping_from_dict(full_mapping()), out)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temp folder left beside it


def test_existing_episodes_are_not_overwritten(ros1_bag, tmp_path):
    bag, _ = ros1_bag
    m = mapping_from_dict(full_mapping())
    import_bags([bag], m, tmp_path / "out")
    before = (tmp_path / "out" / "plain_000.mcap").stat().st_mtime_ns
    with pytest.raises(BagError, match="already holds plain_000.mcap"):
        import_bags([bag], m, tmp_path / "out")
    assert (tmp_path / "out" / "plain_000.mcap").stat().st_mtime_ns == before


def test_documented_mapping_example_loads():
    import converters.mapping as mapping_module

    doc = mapping_module.__doc__
    example = doc.split("::\n", 1)[1].split("\n\n``load_mapping", 1)[0]
    m = mapping_from_dict(yaml.safe_load(example))
    assert m.cameras["front"].extrinsic.parent == "world" and m.gripper.joint == "finger_joint"
    assert m.sync.reference == "/camera/color/image_raw" and m.split.by == "whole"


@pytest.mark.parametrize("text, message", [
    ("camras: {}\n", "unknown key camras (expected one of: cameras,"),
    ("cameras: {front: {imgae: /x, camera_info: /i}}\n", "unknown key cameras.front.imgae"),
    ("joints: {topic: /j}\nsync: {tolerance: fast}\n", "sync.tolerance must be a number, got 'fast'"),
    ("joints: {topic: /j}\nsync: {method: spline}\n", "sync.method must be one of 'nearest', 'interpolate'"),
    ("joints: {topic: /j}\ngripper: {topic: /g, close_below: 0.5, open_above: 0.1}\n", "must not exceed"),
    ("joints: {}\n", "joints.topic is required"),
    ("joints: {topic: /j}\nsplit: {by: marker}\n", "split.by marker needs split.marker"),
    ("joints: [\n", "not valid YAML"),
])
def test_mapping_errors_are_one_line(tmp_path, text, message):
    path = tmp_path / "mapping.yaml"
    path.write_text(text)
    with pytest.raises(MappingError) as err:
        load_mapping(path)
    assert message in str(err.value) and str(err.value).startswith(str(path)) and "\n" not in str(err.value)


# --- CLI and --inspect ------------------------------------------------------------------------------


def test_inspect_proposes_a_mapping_that_imports(ros1_bag, tmp_path, capsys):
    bag, truth = ros1_bag
    assert mcap_main(["--inspect", str(bag), "--quiet"]) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("/joint_states "))
    assert row.split()[1:] == ["sensor_msgs/msg/JointState", "24", "20.00"]
    proposal = text.split("(save as mapping.yaml and edit) ---\n", 1)[1]
    mapping_file = tmp_path / "mapping.yaml"
    mapping_file.write_text(proposal)
    m = load_mapping(mapping_file)
    assert m.cameras["front_color"].frame == "front_optical" and m.eef.frame == "tool0"
    assert m.gripper.joint == "finger_joint" and m.base_frame == "base"
    assert mcap_main(["--from", "rosbag", str(bag), "--mapping", str(mapping_file), "--out", str(tmp_path / "o"),
                      "--quiet"]) == 0
    ep = read_episode(tmp_path / "o" / "plain_000.mcap")
    assert len(ep.steps) == len(truth.frame_times) and set(ep.info.cameras) == {"front_color", "side", "wrist"}
    assert ep.info.attachments["mapping.yaml"] == mapping_file.read_bytes()


def test_cli_error_is_one_line(ros1_bag, tmp_path, capsys):
    bag, _ = ros1_bag
    mapping_file = tmp_path / "m.yaml"
    mapping_file.write_text(yaml.safe_dump(full_mapping(joints={"topic": "/nope"})))
    assert mcap_main(["--from", "rosbag", str(bag), "--mapping", str(mapping_file), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("srvt-convert mcap: error:") and "/nope" in err and "\n" not in err


# --- real bags from other projects (../shared/fixtures) -----------------------------------------------


def test_real_aruco_camera_bag(shared_fixtures, tmp_path):
    bag = shared_fixtures / "ros1" / "aruco_marker.bag"
    m = mapping_from_dict({
        "cameras": {"raspicam": {"image": "/raspicam_node/image/compressed", "camera_info": "/raspicam_node/camera_info",
                                 "extrinsic": {"translation": [0, 0, 1], "rotation": [1, 0, 0, 0]}}},
        "sync": {"tolerance": 0.1},
    })
    report = import_bags([bag], m, tmp_path / "out")[0]
    ep = read_episode(report.episodes[0].path)
    with AnyReader([bag]) as r:  # what rosbags alone reads from the bag
        msgs = {c.topic: r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()}
    info, img = msgs["/raspicam_node/camera_info"], msgs["/raspicam_node/image/compressed"]
    cam = ep.info.cameras["raspicam"]
    assert (cam.width, cam.height) == (1280, 720) and cam.distortion_model == "plumb_bob"
    np.testing.assert_allclose(cam.K, np.asarray(info.K).reshape(3, 3) + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    np.testing.assert_allclose(cam.D, info.D)
    assert len(ep.steps) == 1
    rgb = ep.steps[0].cameras["raspicam"].rgb
    expected = np.asarray(PILImage.open(io.BytesIO(img.data.tobytes())).convert("RGB"))
    assert rgb.shape == (720, 1280, 3) and rgb.std() > 10
    np.testing.assert_array_equal(rgb, expected)


def test_real_fetch_joint_states(shared_fixtures, tmp_path):
    bag = shared_fixtures / "ros1" / "fetch_calibration_poses.bag"
    m = mapping_from_dict({"joints": {"topic": "calibration_joint_states"}})
    report = import_bags([bag], m, tmp_path / "out")[0]
    ep = read_episode(report.episodes[0].path)
    with AnyReader([bag]) as r:
        msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()]
    stamps = sorted({ros_messages.stamp_ns(x.header.stamp) for x in msgs})
    assert len(ep.steps) == len(stamps) and not report.dropped_steps
    assert ep.info.joint_names == list(msgs[0].name) and len(ep.info.joint_names) == 15
    by_stamp = {ros_messages.stamp_ns(x.header.stamp): x for x in msgs}
    for step in ep.steps:
        src = by_stamp[step.time_ns + stamps[0]]
        np.testing.assert_array_equal(step.joint_positions, src.position)


def test_real_old_tf_bag(shared_fixtures, tmp_path):
    bag = shared_fixtures / "ros1" / "turtlesim_tf_lz4.bag"
    m = mapping_from_dict({"world_frame": "world", "eef": {"frame": "turtle1"},
                           "sync": {"reference": "/turtle1/pose", "stamp": "log", "tolerance": 0.05}})
    report = import_bags([bag], m, tmp_path / "out")[0]
    ep = read_episode(report.episodes[0].path)
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == "/turtle1/pose"]
        poses = {t: r.deserialize(raw, c.msgtype) for c, t, raw in r.messages(connections=conns)}
    assert len(ep.steps) + sum(report.dropped_steps.values()) == len(set(poses))
    assert len(ep.steps) > 1000
    start = int(ep.meta.extra["start_time_ns"])
    err = [np.hypot(s.eef_pose.translation[0] - poses[s.time_ns + start].x,
                    s.eef_pose.translation[1] - poses[s.time_ns + start].y) for s in ep.steps]
    assert np.median(err) < 0.02  # tf is broadcast from the pose, at nearly the same time


def test_real_talker_sqlite3_counts_match_metadata(shared_fixtures, tmp_path):
    path = shared_fixtures / "ros2" / "talker_sqlite3"
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    expected = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    with Bag(path) as bag:
        assert {t: s.count for t, s in bag.scan().items()} == expected
        raw = next(raw for topic, _, _, raw in bag.messages({"/rosout"}))
        assert bag.deserialize(raw, "rcl_interfaces/msg/Log").msg.startswith("Publishing")
    m = mapping_from_dict({"instruction": {"topic": "/topic"}, "sync": {"reference": "/topic", "stamp": "log"}})
    report = import_bags([path], m, tmp_path / "out")[0]
    ep = read_episode(report.episodes[0].path)
    assert len(ep.steps) == expected["/topic"] and ep.info.instruction == "Hello, world! 0"


def test_real_split_mcap_bag_counts(shared_fixtures):
    with Bag(shared_fixtures / "ros2" / "wbag_mcap_split") as bag:
        assert sum(s.count for s in bag.scan().values()) == 6074


def test_typestore_reads_its_own_messages():
    """The raw-stamp shortcut agrees with rosbags' deserialiser for both wire formats."""
    for store, ser in ((Stores.ROS1_NOETIC, "serialize_ros1"), (Stores.ROS2_HUMBLE, "serialize_cdr")):
        ts = get_typestore(store)
        T = ts.types
        stamp = T["builtin_interfaces/msg/Time"](sec=1_700_000_123, nanosec=456_789)
        header = T["std_msgs/msg/Header"](**({"seq": 7} if store == Stores.ROS1_NOETIC else {}), stamp=stamp, frame_id="c")
        msg = T["sensor_msgs/msg/CompressedImage"](header=header, format="jpeg", data=np.zeros(3, np.uint8))
        raw = getattr(ts, ser)(msg, "sensor_msgs/msg/CompressedImage")
        assert ros_messages.raw_header_stamp(raw, store == Stores.ROS2_HUMBLE) == 1_700_000_123_000_456_789
