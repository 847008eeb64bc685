"""``workbench simulate friction``: RMS errors and estimates as JSON, blow-ups, bad input."""

from __future__ import annotations

import json

import pytest

from workbench.cli import main


def test_adaptive_run_writes_rms_and_estimates(tmp_path, capsys):
    out = tmp_path / "adaptive.json"
    argv = ["simulate", "friction", "--controller", "adaptive", "--trajectory", "vstep", "--duration", "2",
            "--adapt", "3", "--seed", "4", "--json", str(out)]
    assert main(argv) == 0
    result = json.loads(out.read_text())
    assert result["status"] == "ok" and result["controller"] == "adaptive"
    assert 0 < result["rms"]["velocity"] < 4e-3  # below the trajectory's own RMS speed
    est = result["final_estimates"]
    assert len(est["k"]) == 4 and len(est["beta"]) == 4 and est["m"] > 0
    assert "RMS velocity error" in capsys.readouterr().out
    again = tmp_path / "again.json"
    assert main(argv[:-1] + [str(again)]) == 0
    assert json.loads(again.read_text()) == result  # same seed, same numbers


def test_pid_beats_pd_on_a_position_step(tmp_path):
    rms = {}
    for controller in ("pd", "pid"):
        out = tmp_path / f"{controller}.json"
        assert main(["simulate", "friction", "--controller", controller, "--trajectory", "pstep", "--duration", "3",
                     "--json", str(out)]) == 0
        result = json.loads(out.read_text())
        assert result["final_estimates"] is None
        rms[controller] = result["rms"]["position"]
    assert rms["pid"] < rms["pd"]  # PD's error at rest is F / k_P; PID integrates it away


def test_blow_up_exits_1_with_null_numbers(tmp_path, capsys):
    out = tmp_path / "wild.json"
    assert main(["simulate", "friction", "--controller", "adaptive", "--trajectory", "vstep", "--duration", "1",
                 "--adapt", "1", "--gain", "gamma_slip=1e8,gamma_stick=1e8", "--json", str(out)]) == 1
    result = json.loads(out.read_text())
    assert result["status"].startswith("diverged at") and result["rms"]["velocity"] is None
    assert result["final_estimates"] is None
    assert "diverged" in capsys.readouterr().out


@pytest.mark.parametrize("flags, fragment", [
    (["--controller", "adaptive", "--gain", "kappa=0"], "kappa"),
    (["--controller", "adaptive", "--gain", "eta_Delta=1"], "eta_Delta must be a finite number > 1"),
    (["--controller", "adaptive", "--gain", "gamma_m=-2"], "gamma_m"),
    (["--controller", "adaptive", "--gain", "nonsense=2"], "unknown setting"),
    (["--controller", "adaptive", "--initial-beta", "0.3,0"], "--initial-beta: 2 coefficient(s) for --order 4"),
    (["--controller", "pd", "--kp", "-1"], "k_P"),
    (["--controller", "pd", "--ki", "5"], "--ki applies to --controller pid only"),
    (["--controller", "pd", "--gain", "kappa=1"], "--gain applies to --controller adaptive only"),
    (["--controller", "pid", "--duration", "0"], "--duration"),
    (["--controller", "pid", "--noise", "-1"], "--noise"),
    (["--controller", "pid", "--seed", "-3"], "--seed"),
    (["--controller", "foo"], "--controller"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, flags, fragment, capsys):
    out = tmp_path / "x.json"
    assert main(["simulate", "friction", "--trajectory", "ramp", "--json", str(out), "--adapt", "0",
                 "--duration", "0.5"] + flags) == 2
    assert fragment in capsys.readouterr().err and not out.exists()
