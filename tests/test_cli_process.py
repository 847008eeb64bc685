"""The installed ``workbench`` console script run as a user runs it: exit codes, one-line messages, signals.

Each case starts a fresh process (no shared state with the test process), so the exit code and the
standard error are what a shell sees.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from workbench.errors import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_TERMINATED

SCRIPT = Path(sys.executable).with_name("workbench")
pytestmark = pytest.mark.skipif(not SCRIPT.exists(), reason=f"console script not installed next to {sys.executable}")


def run(*argv, cwd=None, env=None, timeout=120):
    environment = {**os.environ, "MPLBACKEND": "Agg", **(env or {})}
    return subprocess.run([str(SCRIPT), *map(str, argv)], capture_output=True, text=True, cwd=cwd,
                          env=environment, timeout=timeout)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("inputs")
    t = np.arange(200) * 0.01
    records = {
        "torsional.csv": ("t,u,y", np.column_stack([t, np.sin(t), np.cos(t)])),
        "stribeck.csv": ("v,f", np.column_stack([np.linspace(-1, 1, 200), np.sign(np.linspace(-1, 1, 200))])),
        "gms.csv": ("t,u,v", np.column_stack([t, np.sin(t), np.sin(3 * t)])),
        "damper.csv": ("t,x,v,F", np.column_stack([t, np.sin(t), np.ones_like(t), np.cos(t)])),
        "road.csv": ("t,zr_dot", np.column_stack([t, 0.01 * np.sin(t)])),
    }
    for name, (header, table) in records.items():
        np.savetxt(folder / name, table, delimiter=",", header=header, comments="")
    t = 1.7e9 + np.arange(200) * 0.01
    np.savetxt(folder / "epoch_gap.csv", np.column_stack([np.concatenate([t[:100], t[100:] + 0.1]), t, t]),
               delimiter=",", header="t,u,y", comments="", fmt="%.17g")
    jitter = t + 0.001 * np.random.default_rng(0).uniform(-1, 1, t.size)
    np.savetxt(folder / "epoch_jitter.csv", np.column_stack([jitter, t, t]), delimiter=",", header="t,u,v",
               comments="", fmt="%.17g")
    (folder / "comma.csv").write_text("t,x,v,F\n0,0,1,0\n0.01,0,02,1,0\n")
    (folder / "late_road.csv").write_text("t,zr_dot\n" + "".join(f"{1 + k * 1e-3!r},0.0\n" for k in range(60000)))
    (folder / "plant.json").write_text(json.dumps({"J1": 2e-3, "C1": 1e-3, "J2": 2e-3, "C2": 1e-3, "K1": 1.0}))
    (folder / "a_file").write_text("not a folder\n")
    return folder


# (argv with {f} the input folder, fragment of the one-line message); every case must exit 2 and write nothing
BAD_INPUT = [
    (["frobnicate"], "invalid choice"),
    (["reproduce", "all", "nosuchstudy"], "unknown study 'nosuchstudy'"),
    (["reproduce", "pem", "--seed", "-3"], "--seed"),
    (["reproduce", "pem", "--out", "{f}/a_file/sub"], "--out"),
    (["reproduce", "pem", "--out", "{f}/a_file"], "--out"),
    (["identify", "torsional", "--data", "{f}/torsional.csv", "--json", "{f}/torsional.csv"], "is the input file"),
    (["identify", "torsional", "--data", "{f}/torsional.csv", "--json", "{f}/a_file/out.json"], "is a file"),
    (["identify", "torsional", "--data", "{f}/torsional.csv", "--plot", "{f}/a_file/stem"], "--plot"),
    (["identify", "torsional", "--data", "{f}/torsional.csv", "--json", "{f}"], "is a folder"),
    (["identify", "torsional", "--data", "{f}/torsional.csv", "--initial", "J1=1e-3,J1=2e-3"], "J1"),
    (["identify", "torsional", "--data", "{f}/torsional.csv", "--order", "3"], "--order belongs to 'identify stribeck'"),
    (["identify", "torsional", "--data", "{f}/missing.csv"], "no such file"),
    (["identify", "torsional", "--data", "{f}/epoch_gap.csv"], "gap"),
    (["identify", "gms", "--data", "{f}/epoch_jitter.csv"], "not uniformly sampled"),
    (["identify", "mr-damper", "--data", "{f}/comma.csv"], "decimal comma"),
    (["simulate", "suspension", "--controller", "passive-low", "--road", "{f}/late_road.csv"], "must start at 0"),
    (["identify", "stribeck", "--data", "{f}/stribeck.csv", "--json", "{f}/stribeck.csv"], "is the input file"),
    (["identify", "stribeck", "--data", "{f}/stribeck.csv", "--order", "0"], "--order"),
    (["identify", "gms", "--data", "{f}/gms.csv", "--json", "{f}/gms.csv"], "is the input file"),
    (["identify", "gms", "--data", "{f}/gms.csv", "--blocks", "1-10000000000"], "--blocks"),
    (["identify", "gms", "--data", "{f}/gms.csv", "--mass", "-1"], "--mass"),
    (["identify", "mr-damper", "--data", "{f}/damper.csv", "--json", "{f}/damper.csv"], "is the input file"),
    (["tune", "ift", "--ratio", "1:1", "--method", "thesis", "--plant", "{f}/plant.json", "--json", "{f}/plant.json"],
     "is the input file"),
    (["tune", "ift", "--ratio", "1:1", "--method", "thesis", "--duration", "1e9"], "--duration"),
    (["tune", "ift", "--ratio", "2:1", "--method", "thesis"], "--ratio"),
    (["simulate", "friction", "--controller", "pd", "--trajectory", "vstep", "--duration", "1e9"], "--duration"),
    (["simulate", "friction", "--controller", "pd", "--trajectory", "vstep", "--json", "{f}"], "is a folder"),
    (["simulate", "suspension", "--controller", "passive-low", "--json", "{f}"], "is a folder"),
    (["simulate", "suspension", "--controller", "lq", "--rms-velocity", "1e308"], "--rms-velocity"),
    (["simulate", "suspension", "--controller", "skyhook", "--sprung-mass", "1e300"], "--sprung-mass"),
    (["simulate", "friction", "--controller", "pd", "--trajectory", "vstep", "--kp", "abc"], "--kp"),
    (["tune", "ift", "--ratio", "1:1", "--method", "thesis", "--initial", "KP=1e308"], "destabilises"),
    (["simulate", "suspension", "--controller", "passive-low", "--road", "{f}/road.csv", "--json", "{f}/road.csv"],
     "is the input file"),
]


@pytest.mark.parametrize("argv, fragment", BAD_INPUT, ids=[" ".join(a[:3]) + f" #{i}" for i, (a, _) in enumerate(BAD_INPUT)])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(files, argv, fragment):
    before = {p.name: p.read_bytes() for p in files.iterdir() if p.is_file()}
    listing = sorted(p.name for p in files.iterdir())
    result = run(*[a.format(f=files) for a in argv], cwd=files)
    assert result.returncode == EXIT_BAD_INPUT, result.stderr
    assert fragment in result.stderr, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert "np.float" not in result.stderr and "array(" not in result.stderr, result.stderr  # no internal reprs
    assert sorted(p.name for p in files.iterdir()) == listing  # nothing written, nothing removed
    assert {p.name: p.read_bytes() for p in files.iterdir() if p.is_file()} == before


def test_internal_error_is_one_line_pointing_to_a_log(tmp_path):
    # A corrupt compile cache entry is a real internal failure a user can meet: a library that is not a library.
    logs = tmp_path / "logs"
    code = ("import sys; from workbench import cli; "
            "cli._list = lambda: (_ for _ in ()).throw(RuntimeError('boom\\nsecond line')); "
            "sys.exit(cli.main(['list']))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env={**os.environ, "WORKBENCH_LOG_DIR": str(logs)}, timeout=60)
    assert result.returncode == EXIT_INTERNAL
    assert result.stderr.count("\n") == 1 and "RuntimeError: boom" in result.stderr and "second line" not in result.stderr
    (log,) = logs.iterdir()
    assert str(log) in result.stderr and "Traceback" in log.read_text() and "second line" in log.read_text()


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, EXIT_TERMINATED), (signal.SIGINT, EXIT_INTERRUPTED)])
def test_signal_during_reproduce_keeps_the_previous_result_and_no_partial_folder(tmp_path, signum, code):
    out = tmp_path / "out"
    first = run("reproduce", "stribeck", "--quick", "--out", out, timeout=300)
    assert first.returncode == 0, first.stderr
    before = (out / "stribeck" / "result.json").read_bytes()
    process = subprocess.Popen([str(SCRIPT), "reproduce", "stribeck", "--quick", "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "MPLBACKEND": "Agg"})
    deadline = time.monotonic() + 120
    while not any(p.name.startswith(".stribeck.partial-") for p in out.iterdir()):
        assert process.poll() is None, "the study ended before the signal could be sent"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    time.sleep(0.3)  # inside the study's work
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == code, err
    assert err.strip().splitlines()[-1].startswith("workbench: ") and "Traceback" not in err, err
    assert sorted(p.name for p in out.iterdir()) == ["stribeck"]
    assert (out / "stribeck" / "result.json").read_bytes() == before


@pytest.mark.parametrize("curve, code", [("polynomial", 0), ("exponential", 1)])
def test_identify_exit_code_follows_the_verdict(tmp_path, curve, code):
    """0 for a record the model describes (validated), 1 for one it does not (an estimate, not validated)."""
    rng = np.random.default_rng(11)
    v = rng.uniform(-2e-3, 2e-3, 300)
    speed = np.abs(v) / 2e-3
    clean = (1.0 + 0.8 * (1 - speed) ** 3 + 0.3 * speed if curve == "polynomial"
             else 0.5 + 1.0 * np.exp(-(np.abs(v) / 1e-4) ** 1.5))
    np.savetxt(tmp_path / "s.csv", np.column_stack([v, clean + 0.01 * rng.standard_normal(v.size)]),
               delimiter=",", header="v,f", comments="")
    result = run("identify", "stribeck", "--data", tmp_path / "s.csv", "--json", tmp_path / "fit.json")
    assert result.returncode == code, result.stdout + result.stderr
    payload = json.loads((tmp_path / "fit.json").read_text())
    assert payload["validated"] is (code == 0) and payload["success"] is (code == 0) and payload["converged"]
    assert bool(payload["warnings"]) is (code == 1)
