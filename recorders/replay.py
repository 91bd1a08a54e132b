"""Render camera frames into a recorded episode from its sim state and MJCF (``srvt-render``).

The episode is rewritten atomically: read with ``EpisodeReader``, write a complete new file
beside it with ``EpisodeWriter``, then ``os.replace`` it over the original. Frames of cameras
that are not re-rendered are kept as they were (and those of a re-rendered camera at the steps
not selected, when its size is unchanged).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from recorders.sim import ReplayRenderer
from srvt_data.mcap_io import EpisodeFormatError, EpisodeReader, EpisodeWriter


@dataclass(frozen=True)
class RenderRequest:
    """Which cameras to render, at what size ``(height, width)``, at which steps.

    ``steps`` is ``every``, ``every-N`` or ``keyposes`` (the union of the episode's key poses and
    expert waypoints, plus the first step).
    """

    cameras: tuple[str, ...]
    size: tuple[int, int] = (128, 128)
    steps: str = "every"


def _selected(steps: str, index: int, keyposes: set[int]) -> bool:
    if steps == "every":
        return True
    if steps == "keyposes":
        return index == 0 or index in keyposes
    if steps.startswith("every-") and steps[6:].isdigit() and int(steps[6:]) >= 1:
        return index % int(steps[6:]) == 0
    raise ValueError(f"steps {steps!r}: use every, every-N or keyposes")


def render_episode(path: str | os.PathLike, request: RenderRequest, progress: bool = True) -> int:
    """Render ``request`` into the episode at ``path`` in place; returns the number of steps rendered."""
    path = Path(path)
    _selected(request.steps, 0, set())  # validate before touching anything
    tmp = path.with_name(path.name + ".render.mcap")
    rendered = 0
    with EpisodeReader(path) as reader:
        info = reader.info
        xml = info.attachments.get("model.xml")
        if xml is None:
            raise EpisodeFormatError(path, "has no model.xml attachment; it cannot be re-rendered")
        replay = ReplayRenderer(xml, info.attachments.get("model_overrides.json"))
        height, width = request.size
        try:
            cameras = dict(info.cameras)
            # frames of a requested camera survive at unselected steps only if its size is unchanged
            same_size = {n for n in request.cameras
                         if n in cameras and (cameras[n].height, cameras[n].width) == (height, width)}
            for name in request.cameras:
                cameras[name] = replay.camera_info(name, height, width)
            new_info = replace(info, cameras=cameras)
            keyposes = {k.index for k in [*reader.key_poses, *reader.expert_waypoints]}
            steps = tqdm(reader.iter_steps(), total=info.meta.steps or None, desc=f"render {path.name}",
                         disable=not progress, unit="step")
            with EpisodeWriter(tmp, new_info) as writer:
                for step in steps:
                    frames = {k: v for k, v in step.cameras.items() if k not in request.cameras or k in same_size}
                    if _selected(request.steps, step.index, keyposes):
                        if step.sim_state is None:
                            raise EpisodeFormatError(path, f"step {step.index} has no /sim/state to render from")
                        for name in request.cameras:
                            frames[name] = replay.render(step.sim_state, name, height, width)
                        rendered += 1
                    step.cameras = frames
                    writer.write_step(step)
                writer.finish(success=info.meta.success, key_poses=reader.key_poses or None,
                              expert_waypoints=reader.expert_waypoints or None)
        finally:
            replay.close()
    os.replace(tmp, path)
    return rendered

