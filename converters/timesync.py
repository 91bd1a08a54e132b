"""Sampling time series at step times, and a TF tree built from /tf + /tf_static.

Everything is vectorised over the query times ``t`` (M,) int64 nanoseconds. A sample is *valid*
when the policy finds data close enough:

* ``nearest``: the closest sample is at most ``tol`` away.
* ``interpolate``: ``t`` lies between two samples at most ``2 * tol`` apart (linear for vectors,
  slerp for quaternions); otherwise it falls back to ``nearest``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass
class Series:
    """Samples ``values`` (N, D) float64 at sorted ``times`` (N,) int64 ns."""

    times: np.ndarray
    values: np.ndarray

    @classmethod
    def build(cls, times, values) -> Series:
        times = np.asarray(times, dtype=np.int64)
        values = np.asarray(values, dtype=np.float64).reshape(len(times), -1)
        order = np.argsort(times, kind="stable")
        return cls(times[order], values[order])

    def __len__(self) -> int:
        return len(self.times)

    def _brackets(self, t: np.ndarray):
        """Indices of the samples at or before (lo) and after (hi) each t, clipped into range."""
        hi = np.searchsorted(self.times, t, side="right")
        lo = np.clip(hi - 1, 0, len(self) - 1)
        hi = np.clip(hi, 0, len(self) - 1)
        return lo, hi

    def nearest_index(self, t: np.ndarray, tol: int) -> tuple[np.ndarray, np.ndarray]:
        """(index of the nearest sample (M,), valid (M,)) for query times t."""
        t = np.asarray(t, dtype=np.int64)
        if len(self) == 0:
            return np.zeros(len(t), dtype=np.int64), np.zeros(len(t), dtype=bool)
        lo, hi = self._brackets(t)
        d_lo, d_hi = np.abs(t - self.times[lo]), np.abs(self.times[hi] - t)
        idx = np.where(d_hi < d_lo, hi, lo)
        return idx, np.minimum(d_lo, d_hi) <= tol

    def sample(self, t: np.ndarray, method: str, tol: int, quaternion: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Values at t: ((M, D) float64, valid (M,) bool). ``quaternion``: values are xyzw rows."""
        t = np.asarray(t, dtype=np.int64)
        idx, valid = self.nearest_index(t, tol)
        if len(self) == 0:
            return np.full((len(t), self.values.shape[1]), np.nan), valid
        out = self.values[idx].copy()
        if method != "interpolate":
            return out, valid
        lo, hi = self._brackets(t)
        t0, t1 = self.times[lo], self.times[hi]
        between = (t0 <= t) & (t <= t1) & (t1 > t0) & (t1 - t0 <= 2 * tol)
        if between.any():
            a = ((t - t0) / np.where(t1 > t0, t1 - t0, 1))[between]
            v0, v1 = self.values[lo[between]], self.values[hi[between]]
            out[between] = slerp(v0, v1, a) if quaternion else v0 + a[:, None] * (v1 - v0)
        return out, valid | between


def slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Row-wise slerp of xyzw quaternions (M, 4) by fractions a (M,)."""
    r0 = Rotation.from_quat(q0)
    delta = (r0.inv() * Rotation.from_quat(q1)).as_rotvec()
    return (r0 * Rotation.from_rotvec(delta * np.asarray(a)[:, None])).as_quat()


def pose_matrices(values: np.ndarray) -> np.ndarray:
    """(M, 7) rows of translation + quaternion xyzw -> (M, 4, 4) transforms."""
    out = np.tile(np.eye(4), (len(values), 1, 1))
    good = np.isfinite(values).all(axis=1)
    if good.any():
        out[good, :3, :3] = Rotation.from_quat(values[good, 3:7]).as_matrix()
    out[:, :3, 3] = values[:, :3]
    return out


class SampleBuffer:
    """Samples that arrive over time (mostly in time order) for a streaming reader.

    ``series()`` is the sorted :class:`Series` (cached until the next ``add``); ``prune(before)``
    forgets samples older than ``before`` but keeps the last one before it (for bracketing).
    """

    def __init__(self) -> None:
        self.times: list[int] = []
        self.rows: list[np.ndarray] = []
        self._series: Series | None = None

    def __len__(self) -> int:
        return len(self.times)

    def add(self, t: int, row) -> None:
        self.times.append(int(t))
        self.rows.append(np.asarray(row, dtype=np.float64).reshape(-1))
        self._series = None

    def series(self) -> Series:
        if self._series is None:
            width = len(self.rows[0]) if self.rows else 1
            values = np.stack(self.rows) if self.rows else np.zeros((0, width))
            self._series = Series.build(self.times, values)
        return self._series

    def prune(self, before: int) -> None:
        if not self.times:
            return
        s = self.series()
        keep = max(int(np.searchsorted(s.times, before, side="left")) - 1, 0)
        if keep:
            self._series = Series(s.times[keep:], s.values[keep:])
            self.times, self.rows = list(self._series.times), list(self._series.values)


class TfTree:
    """A TF tree: each frame has one parent; edges are static or time series of poses.

    ``lookup(target, source, t)`` gives ``T_target_source`` (M, 4, 4): it maps points in ``source``
    coordinates to ``target`` coordinates (for target = world, source = camera: camera-to-world).
    """

    def __init__(self) -> None:
        self.parents: dict[str, str] = {}
        self.static: dict[str, np.ndarray] = {}  # child -> (7,) translation + quaternion
        self._edges: dict[str, SampleBuffer] = {}
        self.conflicts: set[str] = set()

    def add(self, parent: str, child: str, t: int, translation, rotation, static: bool) -> None:
        if child in self.parents and self.parents[child] != parent:
            self.conflicts.add(f"{child} (parents {self.parents[child]} and {parent})")
            return
        self.parents[child] = parent
        row = np.concatenate([np.asarray(translation, float), np.asarray(rotation, float)])
        if static:
            self.static[child] = row
        else:
            self._edges.setdefault(child, SampleBuffer()).add(t, row)

    @property
    def dynamic(self) -> dict[str, Series]:
        """Moving edges (a frame on /tf_static is static even if it also appears on /tf)."""
        return {c: b.series() for c, b in self._edges.items() if c not in self.static}

    def prune(self, before: int) -> None:
        for buffer in self._edges.values():
            buffer.prune(before)

    @property
    def frames(self) -> set[str]:
        return set(self.parents) | set(self.parents.values())

    @property
    def roots(self) -> list[str]:
        return sorted({p for p in self.parents.values() if p not in self.parents})

    def chain(self, frame: str) -> list[str]:
        """Frames from ``frame`` up to its root (inclusive)."""
        out = [frame]
        while out[-1] in self.parents and len(out) <= len(self.parents):
            out.append(self.parents[out[-1]])
        return out

    def _path(self, target: str, source: str) -> tuple[list[str], list[str]] | None:
        """Edges (child frames) from source up to the common ancestor, and from target up to it."""
        up_s, up_t = self.chain(source), self.chain(target)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            return None
        return up_s[: up_s.index(common)], up_t[: up_t.index(common)]

    def connected(self, target: str, source: str) -> bool:
        return target == source or self._path(target, source) is not None

    def is_static(self, target: str, source: str) -> bool:
        path = self._path(target, source)
        return path is not None and all(c in self.static for c in (*path[0], *path[1]))

    def lookup(self, target: str, source: str, t: np.ndarray, method: str, tol: int) -> tuple[np.ndarray, np.ndarray]:
        """(T_target_source (M, 4, 4), valid (M,)); invalid where a moving edge has no sample."""
        t = np.asarray(t, dtype=np.int64)
        valid = np.ones(len(t), dtype=bool)
        path = self._path(target, source)
        if path is None:
            return np.tile(np.eye(4), (len(t), 1, 1)), np.zeros(len(t), dtype=bool)
        from_source, from_target = path
        dynamic = self.dynamic

        def up(children: list[str]) -> np.ndarray:
            nonlocal valid
            acc = np.tile(np.eye(4), (len(t), 1, 1))
            for child in children:  # acc = T_parent_child @ acc, walking towards the ancestor
                if child in self.static:
                    edge = pose_matrices(self.static[child][None])[0]
                    acc = edge @ acc
                elif child in dynamic:
                    series = dynamic[child]
                    pos, ok_p = Series(series.times, series.values[:, :3]).sample(t, method, tol)
                    quat, ok_q = Series(series.times, series.values[:, 3:]).sample(t, method, tol, quaternion=True)
                    ok = ok_p & ok_q
                    valid &= ok
                    vals = np.where(ok[:, None], np.hstack([pos, quat]), np.array([0, 0, 0, 0, 0, 0, 1.0]))
                    acc = pose_matrices(vals) @ acc
            return acc

        ancestor_from_source = up(from_source)
        ancestor_from_target = up(from_target)
        return np.linalg.inv(ancestor_from_target) @ ancestor_from_source, valid
