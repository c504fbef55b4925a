"""The README's main job, `unireflex demo` (frozen DP vs UniReflex + DP on its default episode),
and `unireflex teleop` (shortened to one wiping pass), end to end."""

import json

from unireflex_drake.cli import DEMO_SEED, DEMO_TASK, main


def test_demo_shows_the_frozen_policy_failing_and_unireflex_succeeding(tmp_path, capsys):
    """What the README's first paragraph says the first command shows."""
    assert main(["demo", "--out", str(tmp_path), "--quiet"]) == 0
    stem = f"{DEMO_TASK}_dp_seed{DEMO_SEED}"
    assert (tmp_path / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((tmp_path / f"{stem}_summary.json").read_text())
    frozen, unireflex = summary["frozen"]["result"], summary["unireflex"]["result"]
    assert frozen["phase_I"] == unireflex["phase_I"] == 1.0
    assert frozen["phase_II"] == 0.0 and unireflex["phase_II"] == 1.0
    assert unireflex["safety_stops"] == 0.0 and unireflex["F_err"] < frozen["F_err"]
    # Wipe (Curve)'s Phase II band: half to twice its 12.6 N target force.
    assert summary["force_band_N"] == [0.5 * 12.6, 2.0 * 12.6]
    assert "wrote" in capsys.readouterr().out


def test_teleop_writes_the_force_plot_and_summary(tmp_path, capsys):
    rc = main(["teleop", "--out", str(tmp_path), "--quiet", "--override", "{teleop: {passes: 1}}"])
    assert rc == 0
    png = tmp_path / "wipe_incline_demo_force.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((tmp_path / "wipe_incline_demo_summary.json").read_text())
    assert summary["phase_II_s"] > 1.0 and summary["contact_fraction_phase_II"] > 0.9
    assert summary["max_normal_force_N"] > summary["mean_phase_II_normal_force_N"] > 1.0
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporary files
    assert "wrote" in capsys.readouterr().out


def test_bad_input_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    assert main(["teleop", "--out", str(tmp_path), "--override", "{teleop: {pases: 2}}"]) == 2
    assert "pases" in capsys.readouterr().err
    assert main(["teleop", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert "wipe_incline_demo" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written
