"""srvt-keyposes writes key poses into each episode, and srvt-inspect shows them."""

import pytest

from srvt_data.cli import inspect_main, keyposes_main
from srvt_data.mcap_io import read_episode, write_episode
from srvt_data.sample import make_sample_episode


def test_keyposes_cli_annotates_every_episode(tmp_path, capsys):
    for i in range(2):
        write_episode(tmp_path / f"ep{i}.mcap", make_sample_episode(steps=40, image_size=8, seed=i))
    assert keyposes_main([str(tmp_path), "--method", "awe"]) == 0
    out = capsys.readouterr().out
    assert "ep0.mcap: 4 key poses (awe) at steps [10, 20, 29, 39]" in out
    for i in range(2):
        ep = read_episode(tmp_path / f"ep{i}.mcap")
        # the sample's straight segments meet at its expert waypoints: AWE recovers them exactly
        assert [k.index for k in ep.key_poses] == [k.index for k in ep.expert_waypoints]
    assert inspect_main([str(tmp_path / "ep0.mcap")]) == 0
    assert "key poses: 4 (awe-dp) at steps [10, 20, 29, 39]" in capsys.readouterr().out


def test_keyposes_cli_rejects_unknown_parameter(tmp_path, capsys):
    write_episode(tmp_path / "ep.mcap", make_sample_episode(steps=10, image_size=8))
    with pytest.raises(SystemExit) as exit_info:
        keyposes_main([str(tmp_path), "--set", "nope=1"])
    assert exit_info.value.code == 2
    assert "has no parameter(s) ['nope']" in capsys.readouterr().err
