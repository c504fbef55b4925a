"""The README's main job, `unireflex demo`, end to end (shortened to one wiping pass)."""

import json

from unireflex_drake.cli import main


def test_demo_writes_the_force_plot_and_summary(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path), "--quiet", "--override", "{teleop: {passes: 1}}"])
    assert rc == 0
    png = tmp_path / "wipe_incline_demo_force.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((tmp_path / "wipe_incline_demo_summary.json").read_text())
    assert summary["phase_II_s"] > 1.0 and summary["contact_fraction_phase_II"] > 0.9
    assert summary["max_normal_force_N"] > summary["mean_phase_II_normal_force_N"] > 1.0
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporary files
    assert "wrote" in capsys.readouterr().out


def test_bad_input_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--override", "{teleop: {pases: 2}}"]) == 2
    assert "pases" in capsys.readouterr().err
    assert main(["demo", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert "wipe_incline_demo" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written
