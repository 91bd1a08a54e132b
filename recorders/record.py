"""Record scripted-expert demonstrations into MCAP episodes, one file per seed.

State first: every control step writes joints, end-effector pose, gripper, action and the MuJoCo
state; cameras are rendered by a :class:`RenderPolicy` (every step, every N steps, only at the
expert's key poses, or never; ``srvt-render`` fills frames in later from the sim state).

Crash safety comes from the episode writer: an episode is written to ``NAME.mcap.part`` and
renamed on completion, so a killed run loses only the episode in progress. Re-running the same
command skips the episodes already on disk (same seed, same episode).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorders.experts import Expert, make_expert
from recorders.sim import SimConfig, SimEnv
from srvt_data.episode import KeyPose
from srvt_data.mcap_io import EpisodeWriter

RENDER_MODES = ("every", "every-N", "keyposes", "none")


@dataclass(frozen=True)
class RenderPolicy:
    """When to render cameras: ``every`` step, every ``n`` steps, at ``keyposes`` only, or ``none``.

    Key-pose rendering also renders the first step (the observation a policy starts from).
    """

    mode: str = "every"
    n: int = 1

    @classmethod
    def parse(cls, text: str) -> RenderPolicy:
        """``every`` | ``every-N`` (N >= 1) | ``keyposes`` | ``none``."""
        if text in ("every", "keyposes", "none"):
            return cls(text)
        if text.startswith("every-") and text[6:].isdigit() and int(text[6:]) >= 1:
            return cls("every-n", int(text[6:]))
        raise ValueError(f"render policy {text!r}: use one of every, every-N (e.g. every-5), keyposes, none")

    def renders(self, index: int, at_waypoint: bool) -> bool:
        if self.mode == "every":
            return True
        if self.mode == "every-n":
            return index % self.n == 0
        if self.mode == "keyposes":
            return index == 0 or at_waypoint
        return False


@dataclass
class RecordConfig:
    """One recording run: ``episodes`` seeds starting at ``seed``, written under ``out``."""

    sim: SimConfig = field(default_factory=SimConfig)
    episodes: int = 10
    out: Path = Path("demos")
    seed: int = 0
    workers: int = 1
    render: RenderPolicy = field(default_factory=RenderPolicy)
    keep_failed: bool = False
    compression: str = "lz4"


@dataclass
class EpisodeResult:
    """What recording one seed gave: success, steps, wall seconds, and the file (None if dropped)."""

    seed: int
    success: bool
    steps: int
    seconds: float
    rendered_steps: int = 0
    path: Path | None = None
    skipped: bool = False


def episode_path(out: Path, task: str, seed: int) -> Path:
    return Path(out) / f"{task}_seed{seed:06d}.mcap"


def record_episode(sim: SimEnv, expert: Expert, seed: int, path: Path | None, render: RenderPolicy,
                   keep_failed: bool = False, compression: str = "lz4") -> EpisodeResult:
    """Record one expert episode from seed ``seed`` into ``path`` (kept only on success unless
    ``keep_failed``). With ``path=None`` nothing is written (success checks, benchmarks)."""
    start = time.perf_counter()
    sim.reset(seed)
    expert.reset(sim)
    writer = None
    if path is not None:
        info = sim.episode_info(episode_id=f"{sim.config.task}-seed{seed}", instruction=expert.instruction)
        writer = EpisodeWriter(path, info, compression=compression)
    waypoints: list[KeyPose] = []
    steps = rendered = 0
    try:
        for index in range(sim.config.horizon):
            _check_stop()
            decision = expert.act(sim)
            if decision is None:
                break
            draw = writer is not None and render.renders(index, decision.waypoint is not None)
            step = sim.observe(index, decision.action, render=draw)
            rendered += bool(step.cameras)
            if decision.waypoint is not None:
                waypoints.append(KeyPose(index, step.time_ns, "expert", decision.waypoint))
            if writer is not None:
                writer.write_step(step)
            steps += 1
            if expert.done:  # the final step holds the last key pose; nothing more to apply
                break
            sim.step(decision.action)
        success = sim.success()
        kept = None
        if writer is not None:
            if success or keep_failed:
                kept = writer.finish(success=success, expert_waypoints=waypoints)
            else:
                writer.abort()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    return EpisodeResult(seed, success, steps, time.perf_counter() - start, rendered, kept)


# --- Ctrl-C between control steps ---------------------------------------------------------------
# A KeyboardInterrupt raised inside robosuite's numba-compiled controller surfaces as a SystemError;
# so SIGINT only sets a flag, and the episode loop raises KeyboardInterrupt at the next step.
_STOP = {"requested": False}


def _request_stop(signum, frame) -> None:
    _STOP["requested"] = True


def _check_stop() -> None:
    if _STOP["requested"]:
        _STOP["requested"] = False
        raise KeyboardInterrupt


# --- parallel runs ------------------------------------------------------------------------------
_WORKER: dict = {}


def _worker_init(config: RecordConfig) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER["previous_sigint"] = signal.signal(signal.SIGINT, _request_stop)
    _WORKER["config"] = config
    _WORKER["sim"] = SimEnv(config.sim)


def _worker_record(seed: int) -> EpisodeResult:
    config: RecordConfig = _WORKER["config"]
    path = episode_path(config.out, config.sim.task, seed)
    return record_episode(_WORKER["sim"], make_expert(config.sim.task), seed, path, config.render,
                          config.keep_failed, config.compression)


def record(config: RecordConfig) -> Iterator[EpisodeResult]:
    """Record every seed of ``config`` (in worker processes when ``workers > 1``), yielding results
    as episodes finish. Seeds whose episode file already exists are yielded as ``skipped``."""
    make_expert(config.sim.task)  # fail fast on a task without an expert
    Path(config.out).mkdir(parents=True, exist_ok=True)
    seeds = []
    for seed in range(config.seed, config.seed + config.episodes):
        path = episode_path(config.out, config.sim.task, seed)
        if path.exists():
            yield EpisodeResult(seed, True, 0, 0.0, 0, path, skipped=True)
        else:
            seeds.append(seed)
    if not seeds:
        return
    if config.workers <= 1:
        _worker_init(config)
        try:
            for seed in seeds:
                yield _worker_record(seed)
                _check_stop()
        finally:
            _WORKER.pop("sim").close()
            signal.signal(signal.SIGINT, _WORKER.pop("previous_sigint"))
            _STOP["requested"] = False
        return
    context = mp.get_context("spawn")
    with context.Pool(min(config.workers, len(seeds)), initializer=_worker_init, initargs=(config,)) as pool:
        try:
            yield from pool.imap_unordered(_worker_record, seeds)
        except BaseException:
            pool.terminate()
            raise


def summarize(results: list[EpisodeResult], wall: float) -> str:
    """One paragraph: success rate, steps, seconds per episode, files written."""
    run = [r for r in results if not r.skipped]
    skipped = len(results) - len(run)
    lines = []
    if run:
        ok = sum(r.success for r in run)
        steps = np.array([r.steps for r in run])
        secs = np.array([r.seconds for r in run])
        lines.append(f"success {ok}/{len(run)} ({100.0 * ok / len(run):.1f}%), steps per episode "
                     f"{steps.mean():.0f} (min {steps.min()}, max {steps.max()}), "
                     f"{secs.mean():.2f} s/episode ({steps.sum() / max(secs.sum(), 1e-9):.0f} steps/s per worker), "
                     f"wall {wall:.1f} s")
        rendered = sum(r.rendered_steps for r in run)
        lines.append(f"wrote {sum(r.path is not None for r in run)} episode files"
                     + (f", rendered {rendered} steps" if rendered else ""))
    if skipped:
        lines.append(f"skipped {skipped} episodes already on disk")
    return "\n".join(lines) if lines else "nothing to record"

