"""Key poses: which frames of a demonstration a key-pose policy should learn to predict.

Three extractors, each a pure function on arrays (no file I/O), plus scoring and one function
that annotates an episode file:

* ``peract``  the PerAct/ARM heuristic (James et al. 2022, Shridhar et al. 2023): gripper
  changes, "the robot stopped" frames and the last frame.
* ``awe``     AWE waypoints (Shi et al. 2023): the fewest frames such that interpolating the
  end-effector pose between them (linear in position, slerp in orientation) reconstructs every
  frame within an error budget; exact dynamic programming or the greedy "add the worst frame".
* ``expert``  the waypoints the scripted expert recorded (ground truth where it exists).

Conventions: ``T`` frames, frame 0 is the start and never a key pose; extracted key poses are
sorted frame indices in ``1..T-1`` that always end with ``T-1``. Gripper state is ``closed (T,) bool``; a
"gripper-change frame" is a frame ``i`` with ``closed[i] != closed[i-1]`` (the first frame in the
new state). Quaternions are x, y, z, w (see ``srvt_data.episode``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Literal, get_args, get_origin, get_type_hints

import numpy as np
from numpy.polynomial import polynomial as P
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation, Slerp

from srvt_data.episode import KeyPose, Step

# --------------------------------------------------------------------------------------------
# Configs (one per method; every field has a default that works on our recorded episodes)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GripperSignal:
    """Where the binary gripper state comes from.

    ``gripper_source="state"`` uses the recorded ``Step.gripper_closed``; ``"width"`` derives it
    from the measured ``Step.gripper_width`` with hysteresis (real robots, noisy widths): the
    thresholds are fractions of the episode's width range [min, max], closed below
    ``close_fraction``, open above ``open_fraction``, unchanged in between. An episode whose
    width moves less than ``min_travel`` metres is treated as never changing state (open).
    """

    gripper_source: Literal["state", "width"] = "state"
    close_fraction: float = 0.4
    open_fraction: float = 0.6
    min_travel: float = 0.005


@dataclass(frozen=True)
class PerActConfig(GripperSignal):
    """PerAct/ARM heuristic parameters.

    ``stop_velocity``: a frame is "stopped" when every joint speed is <= this (rad/s).
    ``stop_buffer``: frames a new stop is suppressed after one (the reference uses 4).
    ``velocity_source``: "recorded" joint velocities, "derived" from positions (a local
    polynomial of order ``smooth_polyorder`` fitted over ``smooth_window`` frames on the real time
    stamps, see ``derive_joint_velocities``), or "auto": derived when any recorded velocity is
    missing or non-finite.
    """

    stop_velocity: float = 0.1
    stop_buffer: int = 4
    velocity_source: Literal["auto", "recorded", "derived"] = "auto"
    smooth_window: int = 9
    smooth_polyorder: int = 3


@dataclass(frozen=True)
class AWEConfig(GripperSignal):
    """AWE waypoint parameters.

    ``budget`` (metres): the largest allowed reconstruction error of any frame, where a frame's
    error is ``max(position error, rot_scale * orientation error in radians)``; ``rot_scale``
    (metres per radian) trades the two (0 ignores orientation).
    ``error``: "segment" measures the position error as the distance to the straight segment
    between two waypoints (AWE's geometric error, indifferent to speed along the path);
    "interpolation" as the distance to the time-linear interpolation at that frame.
    Orientation is always compared with the slerp at the frame's time fraction.
    ``variant``: "dp" (exact minimum count) or "greedy" (add the worst frame; an upper bound).

    The defaults were chosen on recorded expert episodes (``benchmarks/keyposes.py``):
    "interpolation" sees where the expert slows down
    at a target, which "segment" misses when the robot arrives and then dwells; with a 2 cm
    budget recall within +-2 frames stayed >= 0.9 on every task of Lift, Stack,
    NutAssemblySquare, PickPlaceCan and Door, on tuning and held-out seeds (2.5 cm lost Door's
    slow final approaches).
    """

    budget: float = 0.02
    rot_scale: float = 0.05
    error: Literal["interpolation", "segment"] = "interpolation"
    variant: Literal["dp", "greedy"] = "dp"


@dataclass(frozen=True)
class ExpertConfig:
    """The expert's recorded waypoints; nothing to tune."""


METHODS: dict[str, type] = {"peract": PerActConfig, "awe": AWEConfig, "expert": ExpertConfig}
DEFAULT_METHOD = "awe"


def make_config(method: str, **params) -> PerActConfig | AWEConfig | ExpertConfig:
    """The config of ``method`` with ``params`` overriding its defaults (one-line errors)."""
    if method not in METHODS:
        raise ValueError(f"unknown key-pose method {method!r}; choose one of {sorted(METHODS)}")
    cls = METHODS[method]
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise ValueError(f"method {method!r} has no parameter(s) {unknown}; it takes {sorted(names)}")
    config = cls(**params)
    _validate(config)
    return config


def _validate(config) -> None:
    """One-line errors for values outside a field's ``Literal`` choices or numeric range."""
    for name, hint in get_type_hints(type(config)).items():
        choices = get_args(hint) if get_origin(hint) is Literal else ()
        if choices and getattr(config, name) not in choices:
            raise ValueError(f"{name} must be one of {list(choices)}, not {getattr(config, name)!r}")
    if isinstance(config, GripperSignal) and not 0.0 <= config.close_fraction < config.open_fraction <= 1.0:
        raise ValueError("need 0 <= close_fraction < open_fraction <= 1")
    if isinstance(config, PerActConfig) and (config.stop_velocity < 0 or config.smooth_window < 2):
        raise ValueError("stop_velocity must be >= 0 and smooth_window >= 2")
    if isinstance(config, AWEConfig) and (config.budget < 0 or config.rot_scale < 0):
        raise ValueError("budget and rot_scale must be >= 0")


# --------------------------------------------------------------------------------------------
# Signals: gripper state and joint velocities for real-robot data
# --------------------------------------------------------------------------------------------


def gripper_closed_from_width(width: np.ndarray, close_below: float, open_above: float) -> np.ndarray:
    """Binary gripper state from noisy widths with hysteresis: (T,) float -> (T,) bool.

    The state turns closed when the width drops below ``close_below`` and open when it rises
    above ``open_above`` (``close_below < open_above``); in between it keeps its previous value.
    The initial state is closed when ``width[0]`` is nearer ``close_below`` than ``open_above``.
    """
    width = np.asarray(width, dtype=np.float64).reshape(-1)
    if not close_below < open_above:
        raise ValueError(f"hysteresis needs close_below < open_above, got {close_below} and {open_above}")
    closed = np.empty(width.shape, dtype=bool)
    state = bool(width.size) and width[0] < 0.5 * (close_below + open_above)
    for i, w in enumerate(width):
        if w < close_below:
            state = True
        elif w > open_above:
            state = False
        closed[i] = state
    return closed


def gripper_closed_signal(closed: np.ndarray, width: np.ndarray, config: GripperSignal) -> np.ndarray:
    """The gripper state a method uses: recorded ``closed (T,)`` or hysteresis on ``width (T,)``."""
    if config.gripper_source == "state":
        return np.asarray(closed, dtype=bool).reshape(-1)
    width = np.asarray(width, dtype=np.float64).reshape(-1)
    lo, hi = float(np.min(width)), float(np.max(width))
    if hi - lo < config.min_travel:
        return np.zeros(width.shape, dtype=bool)
    return gripper_closed_from_width(
        width, lo + config.close_fraction * (hi - lo), lo + config.open_fraction * (hi - lo)
    )


def gripper_change_frames(closed: np.ndarray) -> np.ndarray:
    """Frames ``i >= 1`` whose gripper state differs from frame ``i-1``: (T,) bool -> (K,) int."""
    closed = np.asarray(closed, dtype=bool).reshape(-1)
    return np.flatnonzero(closed[1:] != closed[:-1]) + 1


def derive_joint_velocities(
    positions: np.ndarray, times_s: np.ndarray, window: int = 9, polyorder: int = 3
) -> np.ndarray:
    """Joint velocities from positions: (T, J) positions, (T,) seconds -> (T, J) per second.

    A Savitzky-Golay differentiator that honours uneven time stamps (real robots): around every
    frame, a polynomial of order ``polyorder`` is fitted by least squares to the ``window``
    nearest frames (centred, shifted inwards at the ends; ``numpy.polynomial``) and its slope at
    the frame is the velocity. Episodes shorter than the window use all their frames.
    """
    positions = np.asarray(positions, dtype=np.float64)
    times_s = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if positions.ndim != 2 or positions.shape[0] != times_s.shape[0]:
        raise ValueError(f"positions must be (T, J) and times (T,), got {positions.shape} and {times_s.shape}")
    t = positions.shape[0]
    if t < 2:
        return np.zeros_like(positions)
    if np.any(np.diff(times_s) <= 0):
        raise ValueError("time stamps must be strictly increasing to derive velocities")
    window = max(2, min(window, t))
    order = min(polyorder, window - 1)
    out = np.empty_like(positions)
    for i in range(t):
        lo = min(max(0, i - window // 2), t - window)
        dt = times_s[lo : lo + window] - times_s[i]
        out[i] = P.polyfit(dt, positions[lo : lo + window], order)[1]  # slope at dt = 0
    return out


# --------------------------------------------------------------------------------------------
# PerAct / ARM heuristic
# --------------------------------------------------------------------------------------------


def peract_keyposes(
    joint_velocities: np.ndarray, closed: np.ndarray, stop_velocity: float = 0.1, stop_buffer: int = 4
) -> np.ndarray:
    """PerAct/ARM key poses: (T, J) joint velocities, (T,) bool gripper closed -> (K,) int.

    Frame ``i > 0`` is a key pose when the gripper state changed from ``i-1``, when ``i`` is the
    last frame, or when the robot stopped at ``i``:

    * every joint speed ``|v| <= stop_velocity``;
    * the gripper state is equal over frames ``i-2 .. i+1``, the window clipped to frames that
      exist (for ``i < 2`` it starts at frame 0, where the reference code wraps to the end of the
      episode); ``i+1`` must exist and not be the last frame, so ``i <= T-3``;
    * the stop buffer is <= 0. It is set to ``stop_buffer`` at a stopped frame and decreases by
      one at every other frame, so two stops are at least ``stop_buffer + 1`` frames apart.
      As in the reference, frame 0 is tested too: a robot at rest at the start delays the
      first stop.

    Finally, when the last two key poses are adjacent frames the second-to-last is dropped.
    """
    v = np.asarray(joint_velocities, dtype=np.float64)
    closed = np.asarray(closed, dtype=bool).reshape(-1)
    t = closed.shape[0]
    if v.ndim != 2 or v.shape[0] != t:
        raise ValueError(f"joint velocities must be (T, J) with T={t}, got {v.shape}")
    slow = np.all(np.abs(v) <= stop_velocity, axis=1)
    keys: list[int] = []
    buffer = 0
    for i in range(t):
        window = closed[max(0, i - 2) : i + 2]
        stopped = bool(buffer <= 0 and slow[i] and i <= t - 3 and np.all(window == closed[i]))
        buffer = stop_buffer if stopped else buffer - 1
        if i > 0 and (closed[i] != closed[i - 1] or i == t - 1 or stopped):
            keys.append(i)
    if len(keys) > 1 and keys[-1] - 1 == keys[-2]:
        keys.pop(-2)
    return np.asarray(keys, dtype=np.int64)


# --------------------------------------------------------------------------------------------
# AWE waypoints
# --------------------------------------------------------------------------------------------


def _check_poses(positions: np.ndarray, quats: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must be (T, 3), got {positions.shape}")
    if quats is not None:
        quats = np.asarray(quats, dtype=np.float64)
        if quats.shape != (positions.shape[0], 4):
            raise ValueError(f"quaternions must be (T, 4) xyzw, got {quats.shape}")
    return positions, quats


def segment_errors_from(
    a: int,
    positions: np.ndarray,
    quats: np.ndarray | None,
    end: int,
    rot_scale: float = 0.05,
    error: str = "segment",
    block: int = 48,
) -> tuple[np.ndarray, np.ndarray]:
    """Reconstruction errors of every segment starting at frame ``a``: -> 2 x (end - a,) float.

    Entry ``j`` is the segment ``(a, b = a + 1 + j)`` for ``b`` in ``a+1 .. end``, whose frames
    strictly between ``a`` and ``b`` are reconstructed from the poses at ``a`` and ``b`` alone:
    returns the largest frame error and the sum of squared frame errors (both 0 for
    ``b = a + 1``). ``positions (T, 3)``, ``quats (T, 4)`` xyzw or None. Segments are evaluated
    ``block`` ends at a time on (B, F) arrays (B ends x the F frames before the last of them), so
    a row costs about (end - a)^2 / 2 element operations.
    """
    ends = np.arange(a + 1, end + 1)
    w = positions[a + 1 : end] - positions[a]  # (F, 3) frame offsets from the start
    ww = np.einsum("fk,fk->f", w, w)
    rel = None
    if quats is not None and rot_scale > 0:
        inv_a = Rotation.from_quat(quats[a]).inv()
        rel = (inv_a * Rotation.from_quat(quats[a + 1 : end + 1])).as_quat()  # (F + 1, 4) in a's frame
    worst, squares = np.zeros(ends.size), np.zeros(ends.size)
    for lo in range(0, ends.size, block):
        b = ends[lo : lo + block]  # (B,)
        f = np.arange(a + 1, b[-1])  # (F,) frames inside the longest segment of the block
        if f.size == 0:
            continue
        n = f.size
        d = positions[b] - positions[a]  # (B, 3) chord of each segment
        s = (f[None, :] - a) / (b[:, None] - a)  # (B, F) time fraction of each frame
        wd = d @ w[:n].T  # (B, F)
        dd = np.einsum("bk,bk->b", d, d)[:, None]  # (B, 1)
        if error == "segment":
            u = np.clip(np.divide(wd, dd, out=np.zeros_like(wd), where=dd > 0), 0.0, 1.0)
        else:
            u = s
        err = np.sqrt(np.maximum(ww[None, :n] - 2.0 * u * wd + u * u * dd, 0.0))  # (B, F)
        if rel is not None:
            rotvec = Rotation.from_quat(rel[b - a - 1]).as_rotvec()  # (B, 3) segment rotation
            theta = np.linalg.norm(rotvec, axis=1, keepdims=True)  # (B, 1)
            axis = np.divide(rotvec, theta, out=np.zeros_like(rotvec), where=theta > 0)
            # w of slerp(s)^-1 * frame = cos(s theta/2) w_f + sin(s theta/2) (axis . xyz_f)
            half = 0.5 * s * theta
            cos_err = np.cos(half) * rel[None, :n, 3] + np.sin(half) * (axis @ rel[:n, :3].T)
            err = np.maximum(err, 2.0 * rot_scale * np.arccos(np.minimum(np.abs(cos_err), 1.0)))
        err[f[None, :] >= b[:, None]] = 0.0  # only frames strictly inside each segment count
        worst[lo : lo + b.size] = err.max(axis=1)
        squares[lo : lo + b.size] = np.einsum("bf,bf->b", err, err)
    return worst, squares


def reconstruction_errors(
    positions: np.ndarray,
    quats: np.ndarray | None,
    waypoints: np.ndarray,
    rot_scale: float = 0.05,
    error: str = "segment",
) -> np.ndarray:
    """Per-frame error of reconstructing the path from frame 0 and ``waypoints``: -> (T,) float.

    The reference implementation (scipy ``Slerp`` per segment), used by the greedy variant and
    to check the vectorised segment errors. ``waypoints`` must be sorted and end at ``T-1``.
    """
    positions, quats = _check_poses(positions, quats)
    out = np.zeros(positions.shape[0])
    knots = np.concatenate([[0], np.asarray(waypoints, dtype=np.int64)])
    for a, b in zip(knots[:-1], knots[1:]):
        if b - a < 2:
            continue
        frames = np.arange(a + 1, b)
        s = (frames - a) / (b - a)
        d, w = positions[b] - positions[a], positions[frames] - positions[a]
        if error == "segment":
            dd = float(d @ d)
            u = np.clip(w @ d / dd, 0.0, 1.0) if dd > 0 else np.zeros_like(s)
        else:
            u = s
        err = np.linalg.norm(w - u[:, None] * d, axis=1)
        if quats is not None and rot_scale > 0:
            slerp = Slerp([a, b], Rotation.from_quat(quats[[a, b]]))
            angle = (slerp(frames).inv() * Rotation.from_quat(quats[frames])).magnitude()
            err = np.maximum(err, rot_scale * angle)
        out[frames] = err
    return out


def _forced(t: int, forced: np.ndarray | None) -> np.ndarray:
    forced = np.asarray([] if forced is None else forced, dtype=np.int64)
    if forced.size and (forced.min() < 1 or forced.max() > t - 1):
        raise ValueError(f"forced frames must lie in 1..{t - 1}")
    return np.union1d(forced, [t - 1]).astype(np.int64)


def awe_waypoints_dp(
    positions: np.ndarray,
    quats: np.ndarray | None = None,
    forced: np.ndarray | None = None,
    budget: float = 0.01,
    rot_scale: float = 0.05,
    error: str = "segment",
) -> np.ndarray:
    """Fewest AWE waypoints by exact dynamic programming: (T, 3), (T, 4) | None -> (K,) int.

    ``forced`` frames (gripper changes) and the last frame are always waypoints; frame 0 is the
    implicit start. ``cost[b]`` = fewest waypoints ending at ``b`` = 1 + min over feasible
    starts ``a`` (segment error <= ``budget``, no forced frame strictly inside) of ``cost[a]``;
    among equally short solutions the one with the smallest total squared error wins, which puts
    the waypoints where the path really turns (count alone leaves them anywhere feasible).
    Segments never cross a forced frame, so each row of segment errors stops at the next one:
    O(T^2) segments, each vectorised.
    """
    positions, quats = _check_poses(positions, quats)
    t = positions.shape[0]
    if t < 2:
        return np.zeros(0, dtype=np.int64)
    forced = _forced(t, forced)
    count = np.full(t, np.inf)
    total = np.full(t, np.inf)
    parent = np.full(t, -1, dtype=np.int64)
    count[0], total[0] = 0.0, 0.0
    # seg[a] holds the errors of (a, a+1 .. next forced frame at or after a+1)
    for a in range(t - 1):
        if not np.isfinite(count[a]):
            continue
        stop = int(forced[np.searchsorted(forced, a + 1)])
        errs, sq = segment_errors_from(a, positions, quats, stop, rot_scale, error)
        ends = np.arange(a + 1, stop + 1)
        ok = errs <= budget
        new_count, new_total = count[a] + 1.0, total[a] + sq
        better = ok & ((new_count < count[ends]) | ((new_count == count[ends]) & (new_total < total[ends])))
        b = ends[better]
        count[b], total[b], parent[b] = new_count, new_total[better], a
    path = []
    b = t - 1
    while b > 0:
        path.append(b)
        b = int(parent[b])
    return np.asarray(path[::-1], dtype=np.int64)


def awe_waypoints_greedy(
    positions: np.ndarray,
    quats: np.ndarray | None = None,
    forced: np.ndarray | None = None,
    budget: float = 0.01,
    rot_scale: float = 0.05,
    error: str = "segment",
) -> np.ndarray:
    """AWE waypoints by greedy refinement: (T, 3), (T, 4) | None -> (K,) int.

    Starts from the forced frames and the last frame, then adds the worst-reconstructed frame
    (the lowest index among equal errors) until every frame is within ``budget``. Never fewer
    waypoints than ``awe_waypoints_dp``.
    """
    positions, quats = _check_poses(positions, quats)
    t = positions.shape[0]
    if t < 2:
        return np.zeros(0, dtype=np.int64)
    waypoints = _forced(t, forced)
    while True:
        errs = reconstruction_errors(positions, quats, waypoints, rot_scale, error)
        worst = int(np.argmax(errs))
        if errs[worst] <= budget:
            return waypoints
        waypoints = np.union1d(waypoints, [worst])


def awe_keyposes(positions: np.ndarray, quats: np.ndarray | None, closed: np.ndarray, config: AWEConfig) -> np.ndarray:
    """AWE key poses with gripper-change frames forced: (T, 3), (T, 4), (T,) bool -> (K,) int."""
    select = awe_waypoints_dp if config.variant == "dp" else awe_waypoints_greedy
    return select(
        positions, quats, gripper_change_frames(closed), config.budget, config.rot_scale, config.error
    )


# --------------------------------------------------------------------------------------------
# Scoring against ground truth
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MatchScore:
    """One-to-one matches between predicted and true key-pose frames within +-``tolerance``.

    ``precision = matched / predicted`` and ``recall = matched / true``; an empty denominator
    counts as 1.0 (nothing claimed wrongly / nothing to find). Scores add up (``+``) so that a
    task's score pools its episodes' matches.
    """

    matched: int
    predicted: int
    true: int
    offset_sum: int = 0

    @property
    def precision(self) -> float:
        return self.matched / self.predicted if self.predicted else 1.0

    @property
    def recall(self) -> float:
        return self.matched / self.true if self.true else 1.0

    @property
    def mean_offset(self) -> float:
        """Mean |predicted - true| frames over the matched pairs (0 when none)."""
        return self.offset_sum / self.matched if self.matched else 0.0

    def __add__(self, other: MatchScore) -> MatchScore:
        return MatchScore(
            self.matched + other.matched,
            self.predicted + other.predicted,
            self.true + other.true,
            self.offset_sum + other.offset_sum,
        )


def match_keyposes(predicted: np.ndarray, true: np.ndarray, tolerance: int = 2) -> MatchScore:
    """Match predicted to true frame indices one-to-one within +-``tolerance`` frames.

    ``predicted (P,)`` and ``true (G,)`` int. The matching has the most pairs possible and,
    among those, the smallest total frame offset (``scipy.optimize.linear_sum_assignment`` on
    offsets, pairs beyond the tolerance priced above any feasible total); remaining ties (e.g. a
    prediction exactly between two true frames) go to the assignment solver's deterministic
    choice, which does not change any count.
    """
    predicted = np.asarray(predicted, dtype=np.int64).reshape(-1)
    true = np.asarray(true, dtype=np.int64).reshape(-1)
    if predicted.size == 0 or true.size == 0:
        return MatchScore(0, predicted.size, true.size)
    offset = np.abs(predicted[:, None] - true[None, :])
    feasible = offset <= tolerance
    penalty = (tolerance + 1) * (min(predicted.size, true.size) + 1)
    rows, cols = linear_sum_assignment(np.where(feasible, offset, penalty))
    keep = feasible[rows, cols]
    return MatchScore(int(keep.sum()), predicted.size, true.size, int(offset[rows, cols][keep].sum()))


# --------------------------------------------------------------------------------------------
# Episodes: arrays from steps, extraction, annotation
# --------------------------------------------------------------------------------------------


@dataclass
class Trajectory:
    """The low-dimensional signals of one episode, stacked over its ``T`` steps.

    ``time_ns (T,) int64``, ``joint_positions (T, J)``, ``joint_velocities (T, J)`` (NaN where
    not recorded), ``eef_positions (T, 3)``, ``eef_quats (T, 4)`` xyzw, ``gripper_closed (T,)
    bool``, ``gripper_width (T,)`` metres.
    """

    time_ns: np.ndarray
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    eef_positions: np.ndarray
    eef_quats: np.ndarray
    gripper_closed: np.ndarray
    gripper_width: np.ndarray

    @classmethod
    def from_steps(cls, steps) -> Trajectory:
        """Stack an iterable of ``Step`` (images ignored) into arrays."""
        rows: list[Step] = list(steps)
        if not rows:
            raise ValueError("an episode with no steps has no key poses")
        j = rows[0].joint_positions.size
        vel = np.full((len(rows), j), np.nan)
        for i, s in enumerate(rows):
            if s.joint_velocities.size == j:
                vel[i] = s.joint_velocities
        return cls(
            time_ns=np.array([s.time_ns for s in rows], dtype=np.int64),
            joint_positions=np.stack([s.joint_positions for s in rows]),
            joint_velocities=vel,
            eef_positions=np.stack([s.eef_pose.translation for s in rows]),
            eef_quats=np.stack([s.eef_pose.rotation for s in rows]),
            gripper_closed=np.array([s.gripper_closed for s in rows], dtype=bool),
            gripper_width=np.array([s.gripper_width for s in rows], dtype=np.float64),
        )

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])


def joint_velocities_for(traj: Trajectory, config: PerActConfig) -> np.ndarray:
    """Recorded or derived (T, J) joint velocities, as ``config.velocity_source`` asks."""
    recorded_ok = bool(np.all(np.isfinite(traj.joint_velocities)))
    if config.velocity_source == "recorded" or (config.velocity_source == "auto" and recorded_ok):
        if not recorded_ok:
            raise ValueError("joint velocities are missing; use velocity_source='derived' or 'auto'")
        return traj.joint_velocities
    return derive_joint_velocities(
        traj.joint_positions, traj.time_ns * 1e-9, config.smooth_window, config.smooth_polyorder
    )


def extract_keyposes(
    traj: Trajectory,
    method: str = DEFAULT_METHOD,
    config: PerActConfig | AWEConfig | None = None,
    expert_waypoints: list[KeyPose] | None = None,
) -> list[KeyPose]:
    """Key poses of one trajectory as annotations (index, time, method, reason).

    ``reason`` is "gripper" for a gripper-change frame, "last" for the last frame, else "stop"
    (peract), "error" (awe) or the expert's own reason. ``expert`` needs ``expert_waypoints``.
    """
    config = config if config is not None else make_config(method)
    if method == "expert":
        if not expert_waypoints:
            raise ValueError("this episode has no expert waypoints")
        return [KeyPose(k.index, k.time_ns, "expert", k.reason) for k in sorted(expert_waypoints, key=lambda k: k.index)]
    closed = gripper_closed_signal(traj.gripper_closed, traj.gripper_width, config)
    if method == "peract":
        frames = peract_keyposes(joint_velocities_for(traj, config), closed, config.stop_velocity, config.stop_buffer)
        other, label = "stop", "peract"
    elif method == "awe":
        frames = awe_keyposes(traj.eef_positions, traj.eef_quats, closed, config)
        other, label = "error", f"awe-{config.variant}"
    else:
        raise ValueError(f"unknown key-pose method {method!r}; choose one of {sorted(METHODS)}")
    changes = set(gripper_change_frames(closed).tolist())
    last = len(traj) - 1

    def reason(i: int) -> str:
        return "gripper" if i in changes else "last" if i == last else other

    return [KeyPose(int(i), int(traj.time_ns[i]), label, reason(int(i))) for i in frames]


def annotate_episode(path: str | Path, method: str = DEFAULT_METHOD, **params) -> list[KeyPose]:
    """Extract key poses from the episode at ``path`` and write them into its annotations.

    Streams the steps without images, runs ``method`` ("peract", "awe", "expert") with
    ``params`` overriding the method's config defaults (see ``PerActConfig``, ``AWEConfig``),
    rewrites the file's key-pose annotations atomically and returns the key poses.
    Errors name the file.
    """
    from srvt_data.mcap_io import EpisodeReader, rewrite_annotations

    config = make_config(method, **params)
    with EpisodeReader(path) as reader:
        expert = list(reader.expert_waypoints)
        traj = None if method == "expert" else Trajectory.from_steps(reader.iter_steps(images=False))
    try:
        key_poses = extract_keyposes(traj, method, config, expert)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    rewrite_annotations(path, key_poses=key_poses)
    return key_poses
