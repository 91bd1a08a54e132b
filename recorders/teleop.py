"""Teleoperation: robosuite input devices recorded through the same episode writer as the experts.

Every device yields robosuite's command structure, the dict ``Device.input2action()`` returns:
``{"right_delta": (6,) in [-1, 1], "right_gripper": (1,) -1 open / +1 close, "right_abs": ...}``,
or None when the operator asks for a reset (which ends the episode). ``RobosuiteDevice`` wraps
``robosuite.devices.Keyboard`` (needs a display and pynput) or ``SpaceMouse`` (needs hidapi and the
device); ``ScriptedDevice`` replays a list of such commands, so the whole path is testable headless.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from recorders.record import EpisodeResult, RenderPolicy
from recorders.sim import SimEnv
from srvt_data.episode import KeyPose
from srvt_data.mcap_io import EpisodeWriter

Command = dict[str, np.ndarray]


class TeleopDevice(Protocol):
    name: str

    def start(self) -> None: ...

    def command(self) -> Command | None: ...


def command_to_action(command: Command, arm: str = "right") -> np.ndarray:
    """robosuite's device dict -> our OSC_POSE action (7,): delta (6,) then gripper (1,)."""
    delta = np.asarray(command[f"{arm}_delta"], dtype=np.float64).reshape(6)
    gripper = np.asarray(command[f"{arm}_gripper"], dtype=np.float64).reshape(-1)[:1]
    return np.clip(np.concatenate([delta, gripper]), -1.0, 1.0)


class RobosuiteDevice:
    """A robosuite device (``keyboard`` or ``spacemouse``) bound to a :class:`SimEnv`'s robosuite env."""

    def __init__(self, sim: SimEnv, kind: str = "keyboard", pos_sensitivity: float = 1.0,
                 rot_sensitivity: float = 1.0) -> None:
        self.name = kind
        try:
            if kind == "keyboard":
                from robosuite.devices import Keyboard as device_class
            elif kind == "spacemouse":
                from robosuite.devices import SpaceMouse as device_class
            else:
                raise ValueError(f"unknown teleop device {kind!r}: use keyboard or spacemouse")
            self.device = device_class(env=sim.env, pos_sensitivity=pos_sensitivity,
                                       rot_sensitivity=rot_sensitivity)
        except (ImportError, OSError) as exc:
            hint = "a display and pynput" if kind == "keyboard" else "hidapi and a connected SpaceMouse"
            reason = (str(exc).splitlines() or [type(exc).__name__])[0]
            raise RuntimeError(f"teleop device {kind!r} is unavailable ({reason}); it needs {hint}") from exc

    def start(self) -> None:
        self.device.start_control()

    def command(self) -> Command | None:
        return self.device.input2action()


@dataclass
class ScriptedDevice:
    """Plays back commands (robosuite's dict structure); None in the list means "reset" (stop)."""

    commands: list[Command | None] = field(default_factory=list)
    name: str = "scripted"

    def __post_init__(self) -> None:
        self._iter: Iterator[Command | None] = iter(())

    @classmethod
    def from_actions(cls, actions: Iterable[np.ndarray], arm: str = "right") -> ScriptedDevice:
        """Commands from (7,) actions: 6 deltas then the gripper."""
        commands = []
        for a in actions:
            a = np.asarray(a, dtype=np.float64)
            commands.append({f"{arm}_delta": a[:6], f"{arm}_gripper": a[6:7], f"{arm}_abs": np.zeros(6)})
        return cls(commands)

    def start(self) -> None:
        self._iter = iter(self.commands)

    def command(self) -> Command | None:
        return next(self._iter, None)


def record_teleop(sim: SimEnv, device: TeleopDevice, seed: int, path: Path, instruction: str,
                  render: RenderPolicy, max_steps: int | None = None, keep_failed: bool = True,
                  marked: Iterable[int] = ()) -> EpisodeResult:
    """Record one teleoperated episode until the device asks for a reset or ``max_steps``.

    ``marked`` are step indices the operator flagged as key poses (saved as expert waypoints with
    method ``operator``); they also trigger key-pose rendering.
    """
    start = time.perf_counter()
    sim.reset(seed)
    device.start()
    marked = set(marked)
    info = sim.episode_info(episode_id=f"{sim.config.task}-teleop-seed{seed}", instruction=instruction,
                            source="teleop", device=device.name)
    waypoints: list[KeyPose] = []
    steps = rendered = 0
    with EpisodeWriter(path, info) as writer:
        for index in range(max_steps or sim.config.horizon):
            command = device.command()
            if command is None:
                break
            action = command_to_action(command)
            step = sim.observe(index, action, render=render.renders(index, index in marked))
            rendered += bool(step.cameras)
            if index in marked:
                waypoints.append(KeyPose(index, step.time_ns, "operator", "marked by the operator"))
            writer.write_step(step)
            steps += 1
            sim.step(action)
        success = sim.success()
        kept = None
        if success or keep_failed:
            kept = writer.finish(success=success, expert_waypoints=waypoints)
    return EpisodeResult(seed, success, steps, time.perf_counter() - start, rendered, kept)
