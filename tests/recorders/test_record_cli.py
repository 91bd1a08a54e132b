"""srvt-record end to end: files, summary, interrupted runs and resuming; the render policy."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from recorders.cli import record_main, record_parser
from recorders.record import RenderPolicy
from srvt_data.mcap_io import EpisodeReader, read_episode

_RECORD = "from recorders.cli import record_main; import sys; sys.exit(record_main())"


def _record_process(out: Path, episodes: int) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen(
        [sys.executable, "-c", _RECORD, "--task", "Lift", "--episodes", str(episodes), "--out", str(out),
         "--cameras", "none", "--render", "none"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _wait_for_files(out: Path, count: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while len(list(out.glob("*.mcap"))) < count:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "recorder too slow"
        time.sleep(0.05)


def _valid(path: Path) -> bool:
    with EpisodeReader(path) as r:
        return r.info.meta.success is True and r.info.meta.steps == sum(1 for _ in r.iter_steps(images=False))


def test_render_policy():
    assert [RenderPolicy.parse("every-3").renders(i, False) for i in range(4)] == [True, False, False, True]
    keyposes = RenderPolicy.parse("keyposes")
    assert keyposes.renders(0, False) and keyposes.renders(7, True) and not keyposes.renders(7, False)
    assert not RenderPolicy.parse("none").renders(0, True)
    with pytest.raises(ValueError, match="render policy 'every-0'"):
        RenderPolicy.parse("every-0")


def test_record_cli_writes_episodes_and_summary(tmp_path, capsys):
    out = tmp_path / "demos"
    args = ["--task", "Lift", "--episodes", "2", "--out", str(out), "--cameras", "agentview",
            "--image-size", "32", "--render", "keyposes", "--seed", "10"]
    assert record_main(args) == 0
    summary = capsys.readouterr().out
    assert "success 2/2" in summary and "s/episode" in summary
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["Lift_seed000010.mcap", "Lift_seed000011.mcap"]
    ep = read_episode(files[0])
    assert ep.meta.seed == 10 and ep.meta.task == "Lift" and ep.info.instruction
    rendered = [s.index for s in ep.steps if s.cameras]
    assert rendered == [0] + [k.index for k in ep.expert_waypoints]
    assert set(ep.info.attachments) >= {"model.xml", "controller.json"}
    # a second run finds the episodes on disk and records nothing
    assert record_main(args) == 0
    assert "skipped 2 episodes already on disk" in capsys.readouterr().out


def test_record_cli_rejects_bad_input(tmp_path, capsys):
    assert record_main(["--task", "Lift", "--out", str(tmp_path), "--render", "sometimes"]) == 2
    assert "render policy 'sometimes'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        record_parser().parse_args(["--task", "Lift", "--out", str(tmp_path), "--image-size", "big"])
    assert record_main(["--task", "Lift", "--out", str(tmp_path), "--controller", "OSC_POSE"]) == 2
    assert "unknown controller 'OSC_POSE'" in capsys.readouterr().err
    assert record_main(["--task", "Lift", "--out", str(tmp_path), "--controller", "missing.json"]) == 2
    assert "missing.json: controller config file not found" in capsys.readouterr().err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_killed_recording_keeps_finished_episodes(tmp_path, sig):
    """Killing the recorder loses at most the episode in progress; a re-run completes the set."""
    out = tmp_path / "demos"
    proc = _record_process(out, episodes=40)
    _wait_for_files(out, 2, proc)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    finished = sorted(out.glob("*.mcap"))
    assert len(finished) >= 2 and all(_valid(f) for f in finished)
    parts = list(out.glob("*.part"))
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and not parts  # Ctrl-C discards the episode in progress
    assert len(parts) <= 1
    # resume: the finished episodes are kept as they are, the rest is recorded
    before = {f: f.stat().st_mtime_ns for f in finished}
    assert record_main(["--task", "Lift", "--episodes", str(len(finished) + 1), "--out", str(out),
                        "--cameras", "none", "--render", "none"]) == 0
    assert all(f.stat().st_mtime_ns == t for f, t in before.items())
    assert len(list(out.glob("*.mcap"))) == len(finished) + 1


@pytest.mark.slow
def test_parallel_workers_record_the_same_episodes(tmp_path):
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    common = ["--task", "Lift", "--episodes", "2", "--cameras", "none", "--render", "none"]
    assert record_main([*common, "--out", str(serial)]) == 0
    assert record_main([*common, "--out", str(parallel), "--workers", "2"]) == 0
    for a in sorted(serial.glob("*.mcap")):
        ea, eb = read_episode(a), read_episode(parallel / a.name)
        assert len(ea.steps) == len(eb.steps)
        assert all((sa.sim_state == sb.sim_state).all() for sa, sb in zip(ea.steps, eb.steps))
