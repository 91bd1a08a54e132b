"""Key-pose extraction: PerAct heuristic pinned on hand-made sequences, AWE properties, signals,
scoring and the annotate-an-episode round trip."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from srvt_data import keyposes as kp

FAST = settings(max_examples=50, deadline=None)
MOVING, STILL = 1.0, 0.0  # joint speeds (rad/s) above / below the 0.1 stop threshold


def velocities(t: int, still: list[int] | range = ()) -> np.ndarray:
    """(t, 7) joint velocities, moving except at the ``still`` frames."""
    v = np.full((t, 7), MOVING)
    v[list(still)] = STILL
    return v


def gripper(t: int, closed_from: int | None = None) -> np.ndarray:
    closed = np.zeros(t, dtype=bool)
    if closed_from is not None:
        closed[closed_from:] = True
    return closed


# ------------------------------------------------------------------------------ PerAct heuristic


def test_peract_gripper_change_and_last_frame():
    keys = kp.peract_keyposes(velocities(12), gripper(12, closed_from=5))
    assert keys.tolist() == [5, 11]


def test_peract_moving_robot_gets_only_the_last_frame():
    assert kp.peract_keyposes(velocities(8), gripper(8)).tolist() == [7]


def test_peract_stop_buffer_spaces_stops_five_frames_apart():
    # still from frame 3 to 15: a stop at 3 sets the buffer to 4, it reaches 0 again at frame 8
    keys = kp.peract_keyposes(velocities(20, still=range(3, 16)), gripper(20))
    assert keys.tolist() == [3, 8, 13, 19]
    # a larger buffer spaces them further
    keys = kp.peract_keyposes(velocities(20, still=range(3, 16)), gripper(20), stop_buffer=6)
    assert keys.tolist() == [3, 10, 19]


def test_peract_robot_at_rest_at_frame_zero_delays_the_first_stop():
    # frame 0 is tested like any frame: it "stops" (not a key pose) and arms the buffer
    keys = kp.peract_keyposes(velocities(20, still=range(20)), gripper(20))
    assert keys.tolist() == [5, 10, 15, 19]


def test_peract_no_stop_on_the_second_to_last_frame():
    # frame 8 of 10 is still, but a stop needs i+1 to exist and not be the last frame
    assert kp.peract_keyposes(velocities(10, still=[8]), gripper(10)).tolist() == [9]
    # frame 7 = T-3 is the last frame that can stop
    assert kp.peract_keyposes(velocities(10, still=[7]), gripper(10)).tolist() == [7, 9]


def test_peract_no_stop_next_to_a_gripper_change():
    # still at frame 6, gripper closes at 8: the window 4..7 is constant -> stop;
    # still at frame 6, gripper closes at 7: the window 4..7 changes -> no stop
    assert kp.peract_keyposes(velocities(14, still=[6]), gripper(14, 8)).tolist() == [6, 8, 13]
    assert kp.peract_keyposes(velocities(14, still=[6]), gripper(14, 7)).tolist() == [7, 13]
    # closing at 5 puts frame 4 (= i-2) in the other state
    assert kp.peract_keyposes(velocities(14, still=[6]), gripper(14, 5)).tolist() == [5, 13]


def test_peract_drops_the_second_to_last_when_last_two_are_adjacent():
    # gripper change at 8 and last frame 9 are adjacent: 8 is dropped
    assert kp.peract_keyposes(velocities(10), gripper(10, closed_from=8)).tolist() == [9]
    # not adjacent: both kept
    assert kp.peract_keyposes(velocities(10), gripper(10, closed_from=7)).tolist() == [7, 9]


def test_peract_window_is_clipped_for_the_first_frames():
    # Gripper open until frame 7, closed at the end. The reference code reads frames -1 and -2
    # (the end of the episode, closed) when testing frame 1 and so misses this stop.
    keys = kp.peract_keyposes(velocities(10, still=[1]), gripper(10, closed_from=7))
    assert keys.tolist() == [1, 7, 9]
    # frame 1's clipped window is frames 0..2: a gripper closing at 2 prevents the stop
    assert kp.peract_keyposes(velocities(10, still=[1]), gripper(10, closed_from=2)).tolist() == [2, 9]


def test_peract_stop_threshold_is_inclusive():
    v = np.full((10, 7), MOVING)
    v[4] = 0.1
    assert kp.peract_keyposes(v, gripper(10)).tolist() == [4, 9]
    v[4, 3] = 0.1001
    assert kp.peract_keyposes(v, gripper(10)).tolist() == [9]


def test_peract_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="joint velocities"):
        kp.peract_keyposes(np.zeros((5, 7)), gripper(6))


# ------------------------------------------------------------------------------ signals


def test_hysteresis_follows_the_two_thresholds():
    width = np.array([0.08, 0.05, 0.03, 0.05, 0.07, 0.05])
    closed = kp.gripper_closed_from_width(width, close_below=0.04, open_above=0.06)
    assert closed.tolist() == [False, False, True, True, False, False]


def test_hysteresis_ignores_noise_that_a_single_threshold_chatters_on():
    rng = np.random.default_rng(1)
    width = np.concatenate([np.full(40, 0.08), np.linspace(0.08, 0.045, 10), np.full(40, 0.045)])
    width += rng.normal(0.0, 0.004, width.shape)
    width[50:] = 0.045 + rng.uniform(-0.006, 0.006, 40)
    single = width < 0.05  # one threshold inside the noise band
    assert len(kp.gripper_change_frames(single)) > 1
    closed = kp.gripper_closed_from_width(width, close_below=0.052, open_above=0.07)
    assert len(kp.gripper_change_frames(closed)) == 1
    assert not closed[:40].any() and closed[-30:].all()


def test_gripper_signal_from_width_uses_the_episode_range():
    # a gripper that closes on a 4 cm object (never below 0.04) is still "closed" at the end
    width = np.concatenate([np.full(10, 0.08), np.full(10, 0.04)])
    config = kp.make_config("awe", gripper_source="width")
    closed = kp.gripper_closed_signal(np.zeros(20, bool), width, config)
    assert kp.gripper_change_frames(closed).tolist() == [10]
    # a width that barely moves is one state (open)
    still = kp.gripper_closed_signal(np.zeros(20, bool), 0.05 + 0.001 * np.sin(np.arange(20)), config)
    assert not still.any()


def test_derived_velocity_is_exact_on_lines_and_close_on_noisy_sines():
    times = np.cumsum(np.r_[0.0, np.full(59, 0.05)])
    line = np.outer(times, [0.3, -1.2])
    assert np.allclose(kp.derive_joint_velocities(line, times), [0.3, -1.2])

    rng = np.random.default_rng(0)
    times = np.cumsum(np.r_[0.0, rng.uniform(0.045, 0.055, 199)])  # uneven real-robot clock
    q = np.stack([np.sin(2 * times), 0.5 * np.cos(3 * times)], axis=1)
    true_v = np.stack([2 * np.cos(2 * times), -1.5 * np.sin(3 * times)], axis=1)
    noisy = q + rng.normal(0.0, 3e-3, q.shape)
    def rms(v):
        return np.sqrt(np.mean((v - true_v) ** 2))

    raw = rms(np.gradient(noisy, times, axis=0))  # ~0.044 rad/s
    smooth = rms(kp.derive_joint_velocities(noisy, times))  # ~0.020 rad/s
    assert smooth < 0.03 and smooth < 0.6 * raw


def test_derived_velocity_feeds_peract_when_velocities_are_missing():
    # a robot that moves, pauses 10 frames, moves again: no recorded velocities
    t = 40
    times = np.arange(t) * 0.05
    q = np.zeros((t, 7))
    q[:, 0] = np.concatenate([np.linspace(0, 1, 15), np.full(10, 1.0), np.linspace(1, 2, 15)])
    traj = kp.Trajectory(
        time_ns=(times * 1e9).astype(np.int64), joint_positions=q, joint_velocities=np.full((t, 7), np.nan),
        eef_positions=np.zeros((t, 3)), eef_quats=np.tile([0, 0, 0, 1.0], (t, 1)),
        gripper_closed=np.zeros(t, bool), gripper_width=np.full(t, 0.08),
    )
    v = kp.joint_velocities_for(traj, kp.make_config("peract"))
    assert np.all(np.isfinite(v)) and np.abs(v[18:22]).max() < 0.1 < np.abs(v[5:10, 0]).min()
    keys = [k.index for k in kp.extract_keyposes(traj, "peract")]
    assert keys[-1] == t - 1 and any(14 <= k <= 24 for k in keys[:-1])
    with pytest.raises(ValueError, match="missing"):
        kp.joint_velocities_for(traj, kp.make_config("peract", velocity_source="recorded"))


# ------------------------------------------------------------------------------ AWE


@st.composite
def noisy_paths(draw):
    """A random-walk end-effector path (positions + quaternions), forced frames and a budget."""
    t = draw(st.integers(3, 60))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0.0, draw(st.sampled_from([0.001, 0.005, 0.02])), (t, 3)), axis=0)
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0.0, 0.05, (t, 3)), axis=0)).as_quat()
    forced = np.unique(rng.integers(1, t, size=draw(st.integers(0, 3))))
    budget = draw(st.floats(0.0005, 0.05))
    return pos, rot, forced, budget


def _valid(keys: np.ndarray, t: int, forced: np.ndarray) -> None:
    assert keys.tolist() == sorted(set(keys.tolist()))
    assert keys.min() >= 1 and keys[-1] == t - 1
    assert set(forced.tolist()) <= set(keys.tolist())


@FAST
@given(noisy_paths(), st.sampled_from(["segment", "interpolation"]))
def test_awe_every_frame_within_budget_forced_frames_kept_and_dp_no_longer_than_greedy(path, error):
    pos, rot, forced, budget = path
    dp = kp.awe_waypoints_dp(pos, rot, forced, budget, rot_scale=0.05, error=error)
    greedy = kp.awe_waypoints_greedy(pos, rot, forced, budget, rot_scale=0.05, error=error)
    for keys in (dp, greedy):
        _valid(keys, len(pos), forced)
        # checked with the scipy-Slerp reference, not the vectorised code the DP used
        assert kp.reconstruction_errors(pos, rot, keys, 0.05, error).max() <= budget + 1e-12
    assert len(dp) <= len(greedy)


@FAST
@given(noisy_paths(), st.floats(1.05, 10.0))
def test_awe_dp_count_does_not_grow_with_the_budget(path, factor):
    pos, rot, forced, budget = path
    small = kp.awe_waypoints_dp(pos, rot, forced, budget)
    large = kp.awe_waypoints_dp(pos, rot, forced, budget * factor)
    assert len(large) <= len(small)


@st.composite
def polylines(draw):
    """A noise-free piecewise-linear path at constant speed per segment, with a constant-rate
    rotation per segment: (positions, quaternions, interior corner frames)."""
    n = draw(st.integers(1, 5))  # segments
    lengths = draw(st.lists(st.integers(2, 25), min_size=n, max_size=n))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    corners = rng.uniform(-0.3, 0.3, (n + 1, 3))
    for k in range(1, n):  # real corners: long legs, a turn of at least 20 degrees
        a, b = corners[k] - corners[k - 1], corners[k + 1] - corners[k]
        cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        assume(np.linalg.norm(a) > 0.03 and np.linalg.norm(b) > 0.03 and cos < np.cos(np.deg2rad(20)))
    frames = np.concatenate([[0], np.cumsum(lengths)])
    key_rot = Rotation.from_rotvec(rng.normal(0.0, 0.6, (n + 1, 3)))
    quats = Slerp(frames, key_rot)(np.arange(frames[-1] + 1)).as_quat()
    pos = np.concatenate(
        [corners[k] + np.outer(np.arange(lengths[k]) / lengths[k], corners[k + 1] - corners[k]) for k in range(n)]
        + [corners[-1:]]
    )
    return pos, quats, frames[1:-1]


@FAST
@given(polylines(), st.sampled_from(["segment", "interpolation"]))
def test_awe_recovers_the_corners_of_a_noise_free_polyline(path, error):
    pos, quats, corners = path
    expected = np.r_[corners, len(pos) - 1].tolist()
    assert kp.awe_waypoints_dp(pos, quats, None, 1e-7, error=error).tolist() == expected
    assert kp.awe_waypoints_dp(pos, None, None, 1e-7, error=error).tolist() == expected
    # greedy too without orientation (the worst point of a polyline is always a corner)
    assert kp.awe_waypoints_greedy(pos, None, None, 1e-7, error=error).tolist() == expected


def test_vectorised_segment_errors_match_the_slerp_reference():
    rng = np.random.default_rng(3)
    pos = np.cumsum(rng.normal(0, 0.01, (40, 3)), axis=0)
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.1, (40, 3)), axis=0)).as_quat()
    for error in ("segment", "interpolation"):
        for a in (0, 7, 30):
            worst, squares = kp.segment_errors_from(a, pos, rot, 39, 0.05, error)
            ref = [kp.reconstruction_errors(pos[a : b + 1], rot[a : b + 1], [b - a], 0.05, error)
                   for b in range(a + 1, 40)]
            np.testing.assert_allclose(worst, [r.max() for r in ref], atol=1e-9)
            np.testing.assert_allclose(squares, [np.sum(r**2) for r in ref], atol=1e-12)


def test_awe_segment_error_ignores_speed_but_interpolation_error_does_not():
    # a straight line travelled fast then slow: one segment geometrically, not in time
    x = np.concatenate([np.linspace(0, 0.18, 10, endpoint=False), np.linspace(0.18, 0.2, 11)])
    pos = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    assert kp.awe_waypoints_dp(pos, None, None, 0.005, error="segment").tolist() == [20]
    assert len(kp.awe_waypoints_dp(pos, None, None, 0.005, error="interpolation")) > 1


def test_awe_is_fast_enough_for_long_episodes():
    import time

    rng = np.random.default_rng(0)
    pos = np.cumsum(rng.normal(0, 0.003, (400, 3)), axis=0)
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.01, (400, 3)), axis=0)).as_quat()
    start = time.perf_counter()
    keys = kp.awe_waypoints_dp(pos, rot, None, 0.01)
    assert time.perf_counter() - start < 10.0  # ~1.2 s measured on one core
    assert kp.reconstruction_errors(pos, rot, keys).max() <= 0.01


# ------------------------------------------------------------------------------ scoring


def test_match_is_one_to_one_within_tolerance():
    s = kp.match_keyposes([10, 12], [11], tolerance=2)
    assert (s.matched, s.precision, s.recall) == (1, 0.5, 1.0)
    s = kp.match_keyposes([10], [9, 11], tolerance=2)
    assert (s.matched, s.precision, s.recall) == (1, 1.0, 0.5)
    assert kp.match_keyposes([10], [13], tolerance=2).matched == 0
    assert kp.match_keyposes([10], [12], tolerance=2).matched == 1


def test_match_finds_the_most_pairs_then_the_smallest_offsets():
    # matching 7 to its nearest (6) would leave 5 alone; the best matching pairs 5-6 and 7-8
    assert kp.match_keyposes([5, 7], [6, 8], tolerance=1).matched == 2
    s = kp.match_keyposes([10], [8, 11], tolerance=2)
    assert s.matched == 1 and s.mean_offset == 1.0


def test_scores_pool_over_episodes_and_handle_empty_sets():
    total = kp.match_keyposes([1, 5], [1, 9]) + kp.match_keyposes([3], [3])
    assert (total.matched, total.predicted, total.true) == (2, 3, 3)
    assert total.precision == pytest.approx(2 / 3) and total.recall == pytest.approx(2 / 3)
    empty = kp.match_keyposes([], [4])
    assert (empty.precision, empty.recall) == (1.0, 0.0)


# ------------------------------------------------------------------------------ configs, episodes


def test_make_config_rejects_unknown_methods_and_parameters():
    assert kp.make_config("awe", budget=0.02).budget == 0.02
    with pytest.raises(ValueError, match="unknown key-pose method"):
        kp.make_config("magic")
    with pytest.raises(ValueError, match="no parameter"):
        kp.make_config("peract", budget=0.1)
    with pytest.raises(ValueError, match="variant"):
        kp.make_config("awe", variant="beam")


def test_annotate_episode_writes_key_poses_back(tmp_path):
    mcap_io = pytest.importorskip("srvt_data.mcap_io")
    from srvt_data.sample import make_sample_episode

    path = tmp_path / "ep.mcap"
    mcap_io.write_episode(path, make_sample_episode(steps=40, image_size=16))
    expert = [k.index for k in mcap_io.read_episode(path).expert_waypoints]

    for method, params, label in [("awe", {}, "awe-dp"), ("awe", {"variant": "greedy"}, "awe-greedy"),
                                  ("peract", {}, "peract"), ("expert", {}, "expert")]:
        returned = kp.annotate_episode(path, method, **params)
        with mcap_io.EpisodeReader(path) as r:
            stored = r.key_poses
            assert [k.index for k in r.expert_waypoints] == expert  # untouched
            steps = list(r.iter_steps(images=False))
        assert [(k.index, k.time_ns, k.method, k.reason) for k in stored] == \
               [(k.index, k.time_ns, k.method, k.reason) for k in returned]
        assert {k.method for k in stored} == {label} and stored[-1].index == len(steps) - 1
        assert all(k.time_ns == steps[k.index].time_ns for k in stored)
    # the synthetic reach-grasp-lift is piecewise linear at constant speeds: AWE finds exactly the
    # expert's waypoints, the gripper closing at the third one
    awe = kp.annotate_episode(path, "awe")
    assert [k.index for k in awe] == expert
    assert [k.reason for k in awe] == ["error", "error", "gripper", "last"]


def test_annotate_episode_errors_name_the_file(tmp_path):
    mcap_io = pytest.importorskip("srvt_data.mcap_io")
    from srvt_data.sample import make_sample_episode

    ep = make_sample_episode(steps=20, image_size=16)
    ep.expert_waypoints = []
    path = tmp_path / "no_expert.mcap"
    mcap_io.write_episode(path, ep)
    with pytest.raises(ValueError, match="no_expert.mcap: this episode has no expert waypoints"):
        kp.annotate_episode(path, "expert")
    with pytest.raises(ValueError, match="no parameter"):
        kp.annotate_episode(path, "awe", stop_velocity=0.2)
