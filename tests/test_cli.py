"""The ``tendonlab`` command line: exit codes, outputs, one-line error messages.

Runs are short (--duration 0.05 on two_link). Most tests call ``main([...])`` in-process;
two run the real console script / interpreter in a subprocess to check the exit code and
that no traceback reaches stderr.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tendonlab.cli import main
from tendonlab.presets import load_preset
from tendonlab.sim.result import NPZ_DOC

# keys the NPZ of a closed-loop run must have (README's table, tendonlab.sim.result.NPZ_DOC)
NPZ_KEYS = ("t", "q", "q_d", "e", "theta", "tension", "tau_a", "eta_f", "eta_L", "phi_r_hat",
            "phi_1_hat", "phi_2_hat", "phi_r", "phi_1", "phi_2", "qdot", "thetadot", "thetadot_hat",
            "V", "preset_toml", "version")

SHORT = ["--duration", "0.05"]


@pytest.fixture(scope="module")
def base():
    return load_preset("two_link")


@pytest.fixture(scope="module")
def base_text(base):
    """two_link.toml with its URDF path made absolute (so copies work from tmp_path)."""
    src = base.file.read_text()
    rel = 'urdf = "../assets/two_link.urdf"'
    assert rel in src
    return src.replace(rel, f'urdf = "{base.urdf}"')


def _variant(tmp_path, base_text, name, old, new):
    """Copy of the preset with one line replaced: ``old`` is a literal or ``^key`` (that key's line)."""
    if old.startswith("^"):
        text, count = re.subn(rf"^{re.escape(old[1:])}\s*=.*$", new, base_text, flags=re.M)
    else:
        count = base_text.count(old)
        text = base_text.replace(old, new)
    assert count == 1, (old, count)
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("tendonlab: error: "), err
    assert "Traceback" not in err
    return lines[0]


# ------------------------------------------------------------------------------------------
# good runs
# ------------------------------------------------------------------------------------------

def test_run_writes_npz_csv_and_png(tmp_path, capsys):
    out, csv, png = tmp_path / "run.npz", tmp_path / "run.csv", tmp_path / "run.png"
    rc = main(["run", "two_link", *SHORT, "--out", str(out), "--csv", str(csv), "--plot", str(png)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "Traceback" not in captured.err
    # the summary: error per joint, parameter errors, tensions, gain conditions, real-time factor
    for word in ("shoulder", "elbow", "RMS", "φ_r", "φ1", "φ2", "tension", "gain conditions",
                 "real time", "dt vs fast mode"):
        assert word in captured.out, word
    assert any(mark in captured.out for mark in ("✓", "✗", "cannot be certified"))
    with np.load(out) as z:
        missing = set(NPZ_KEYS) - set(z.files)
        assert not missing, missing
        undocumented = set(z.files) - set(NPZ_DOC)      # the README's table is generated from NPZ_DOC
        assert not undocumented, undocumented
        k = len(z["t"])
        assert k >= 40 and z["t"][-1] == pytest.approx(0.05)
        assert z["q"].shape == (k, 2) and z["tension"].shape == (k, 3)
        assert z["phi_1"].shape == (6,) and z["phi_1_hat"].shape == (k, 6)
        import tendonlab
        assert "two_link.urdf" in str(z["preset_toml"]) and str(z["version"]) == tendonlab.__version__
        assert str(z["status"]) == "ok"
        reloaded = load_preset_from_text(tmp_path, str(z["preset_toml"]))
        assert reloaded.gains == load_preset("two_link").gains
    header = csv.read_text().splitlines()[0].split(",")
    assert header[0] == "t" and "q_1" in header and "tau_a_3" in header
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape[0] == k and data.shape[1] == len(header)
    _check_png(png)


def load_preset_from_text(tmp_path, text):
    """The NPZ's preset TOML loads back (its URDF path is absolute)."""
    p = tmp_path / "exported.toml"
    p.write_text(text)
    return load_preset(p)


def _check_png(path: Path):
    import matplotlib.image as mpimg
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 500 and img.shape[1] > 800
    gray = img[..., :3].mean(axis=2)
    # non-trivial content: many pixels are not background, many distinct levels
    assert (gray < 0.9).mean() > 0.02
    assert len(np.unique(np.round(gray, 2))) > 20


def test_quiet_run_prints_nothing(capsys):
    rc = main(["run", "two_link", *SHORT, "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0 and captured.out == "" and "Traceback" not in captured.err


def test_overrides_reach_the_run(tmp_path):
    out = tmp_path / "k.npz"
    assert main(["run", "two_link", *SHORT, "-q", "--set", "gains.Ks=12.5",
                 "--set", "adaptation.frozen=true", "--out", str(out)]) == 0
    with np.load(out) as z:
        toml = str(z["preset_toml"])
        assert "Ks = 12.5" in toml and "frozen = true" in toml
        np.testing.assert_array_equal(z["phi_1_hat"][0], z["phi_1_hat"][-1])    # frozen


def test_presets_lists_them(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    assert "two_link" in out and "three_link" in out and load_preset("two_link").name[:20] in out


def test_torque_replay_via_cli(tmp_path, capsys):
    from tendonlab.sim.simulation import Simulation
    sim = Simulation(load_preset("two_link"))
    tau0 = sim.R_a * sim.tensions(sim.x[None, :])[0]
    csv = tmp_path / "tau.csv"
    csv.write_text("t,tau_1,tau_2,tau_3\n" + f"0,{tau0[0]},{tau0[1]},{tau0[2]}\n"
                   + f"0.02,{tau0[0] + 0.1},{tau0[1]},{tau0[2]}\n" + f"0.04,{tau0[0]},{tau0[1]},{tau0[2]}\n")
    out, png = tmp_path / "r.npz", tmp_path / "r.png"
    rc = main(["run", "two_link", "--torque-csv", str(csv), "--out", str(out), "--plot", str(png)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "open-loop" in captured.out
    with np.load(out) as z:
        assert {"t", "q", "qdot", "theta", "thetadot", "tension", "tau_a", "preset_toml", "version"} <= set(z.files)
        assert z["t"][-1] == pytest.approx(0.04)          # default duration = last row's t
        assert z["tau_a"][:, 0].max() == pytest.approx(tau0[0] + 0.1)
    _check_png(png)


# ------------------------------------------------------------------------------------------
# bad input: exit 2, one line naming file, key and value
# ------------------------------------------------------------------------------------------

def _bad_files(tmp_path, base_text, base):
    t2_elbow = '    { joint = "elbow", radius = 0.02, side = 1 },\n'
    t3_elbow = '{ joint = "elbow", radius = 0.02, side = -1 }'
    assert base_text.count(t2_elbow) == 1 and base_text.count(t3_elbow) == 1
    rank = tmp_path / "rank.toml"       # every tendon crosses the shoulder only: J_j has rank 1
    rank.write_text(base_text.replace(t2_elbow, "").replace(t3_elbow, '{ joint = "shoulder", radius = 0.01, side = 1 }'))
    return {
        # name: (path, [fragments the message must contain])
        "malformed TOML": (_variant(tmp_path, base_text, "toml", "^dt", "dt = = 0.001"),
                           ["toml.toml", "<toml>", "invalid TOML", "line"]),
        "unknown key": (_variant(tmp_path, base_text, "unknown", "^kn6", "kn6 = 2.0\nkn7 = 3.0"),
                        ["unknown.toml", "gains.kn7", "3.0", "unknown key"]),
        "wrong type": (_variant(tmp_path, base_text, "type", "^kf", 'kf = "soft"'),
                       ["type.toml", "gains.kf", "'soft'", "expected a number"]),
        "non-positive dt": (_variant(tmp_path, base_text, "dt0", "^dt", "dt = 0.0"),
                            ["dt0.toml", "dt = 0.0", "must be > 0"]),
        "rank-deficient routing": (rank, ["rank.toml", "tendons", "rank 1 < n = 2"]),
        "joint not in URDF": (_variant(tmp_path, base_text, "joint", "^joints", 'joints = ["shoulder", "wrist"]'),
                              ["joint.toml", "joints", "'wrist'", "not in two_link.urdf"]),
        "missing URDF": (_variant(tmp_path, base_text, "urdf", "^urdf", f'urdf = "{tmp_path / "missing.urdf"}"'),
                         ["urdf.toml", "urdf", "missing.urdf", "not found"]),
        "bad enum": (_variant(tmp_path, base_text, "enum", "^mode", 'mode = "sometimes"'),
                     ["enum.toml", "pretension.mode", "'sometimes'", "must be one of"]),
    }


BAD_FILES = ["malformed TOML", "unknown key", "wrong type", "non-positive dt", "rank-deficient routing",
             "joint not in URDF", "missing URDF", "bad enum"]


@pytest.mark.parametrize("case", BAD_FILES)
def test_bad_preset_file_exits_2_with_one_line(tmp_path, base_text, base, capsys, case):
    path, fragments = _bad_files(tmp_path, base_text, base)[case]
    rc = main(["run", str(path), *SHORT])
    err = capsys.readouterr().err
    assert rc == 2
    line = _one_error_line(err)
    assert str(path) in line
    for frag in fragments:
        assert frag in line, (frag, line)


@pytest.mark.parametrize("args, fragments", [
    (["--set", "gains.Ks=-3"], ["two_link.toml", "gains.Ks", "-3", "must be > 0"]),
    (["--set", "gains.kf=0"], ["two_link.toml", "gains.kf", "0", "must be > 0"]),
    (["--set", "dt=0"], ["two_link.toml", "dt", "0", "must be > 0"]),
    (["--set", "gains.kx=1"], ["gains.kx", "1", "unknown preset key", "two_link.toml"]),
    (["--set", "gains.Ks"], ["--set", "'gains.Ks'", "KEY=VALUE"]),
    (["--set", "gains.Ks="], ["--set", "gains.Ks", "no value"]),
    (["--set", "gains.Ks=abc"], ["two_link.toml", "gains.Ks", "'abc'", "expected a number"]),
    (["--set", "initial.e0=[0.1]"], ["two_link.toml", "initial.e0", "[0.1]", "wrong length"]),
    (["--duration", "-1"], ["--duration", "-1", "positive"]),
    (["--out", "/nonexistent-dir/x.npz"], ["--out", "/nonexistent-dir/x.npz", "does not exist"]),
])
def test_bad_override_exits_2_with_one_line(capsys, args, fragments):
    rc = main(["run", "two_link", *SHORT, *args])
    line = _one_error_line(capsys.readouterr().err)
    assert rc == 2
    for frag in fragments:
        assert frag in line, (frag, line)


def test_missing_preset_file_and_name(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert main(["run", str(missing)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(missing) in line and "not found" in line
    assert main(["run", "no_such_preset"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "'no_such_preset'" in line and "two_link" in line      # lists the available ones


@pytest.mark.parametrize("text, fragments", [
    ("t,tau_1,tau_2\n0,1,2\n", ["row 1", "expected 4 columns"]),
    ("t,tau_1,tau_2,tau_3\n0,1,2,3\n0.1,1,oops,3\n", ["row 3, column 3", "'oops'", "not a finite number"]),
    ("t,tau_1,tau_2,tau_3\n0,1,2,3\n0,1,2,3\n", ["row 3, column 1", "strictly increasing"]),
    ("0,1,2,3\n", ["row 1", "header row is required"]),
])
def test_bad_torque_csv_exits_2(tmp_path, capsys, text, fragments):
    p = tmp_path / "tau.csv"
    p.write_text(text)
    assert main(["run", "two_link", "--torque-csv", str(p)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(p) in line
    for frag in fragments:
        assert frag in line, (frag, line)


def test_argparse_errors_exit_2(capsys):
    assert main(["run"]) == 2
    assert main(["run", "two_link", "--duration", "soon"]) == 2
    assert main(["frobnicate"]) == 2
    assert "Traceback" not in capsys.readouterr().err


# ------------------------------------------------------------------------------------------
# divergence: exit 1, data up to the divergence still written
# ------------------------------------------------------------------------------------------

def test_divergence_exits_1_and_still_writes(tmp_path, capsys):
    out, csv, png = tmp_path / "div.npz", tmp_path / "div.csv", tmp_path / "div.png"
    # dt = 2 ms: |λ_fast|·dt ≈ 13, far outside RK4's stability region -> blows up in a few steps
    rc = main(["run", "two_link", "--duration", "0.5", "--set", "dt=0.002", "--quiet",
               "--out", str(out), "--csv", str(csv), "--plot", str(png)])
    captured = capsys.readouterr()
    assert rc == 1
    assert "Traceback" not in captured.err
    assert "tendonlab: simulation diverged at t = " in captured.err
    # warnings (here: dt too large for the fast mode) are clean one-liners too
    assert "UserWarning" not in captured.err
    assert all(ln.startswith("tendonlab: ") for ln in captured.err.splitlines() if ln.strip())
    with np.load(out) as z:
        assert str(z["status"]).startswith("simulation diverged")
        assert 0 <= z["t"][-1] < 0.5 and len(z["t"]) >= 1
        assert np.isfinite(z["q"]).all()
        assert set(NPZ_KEYS) <= set(z.files)
    assert csv.exists() and png.exists()


# ------------------------------------------------------------------------------------------
# bench and serve
# ------------------------------------------------------------------------------------------

def test_bench_prints_rates(capsys):
    rc = main(["bench", "two_link", "--seconds", "0.1"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "two_link" in out and "steps/s" in out and "real time" in out


def test_run_bench_rows():
    from tendonlab.bench import run_bench
    (row,) = run_bench(["one_link"], seconds=0.05)
    assert row["preset"] == "one_link"
    for key in ("closed_steps_per_s", "closed_rtf", "plant_steps_per_s", "plant_rtf", "cost_ratio"):
        assert np.isfinite(row[key]) and row[key] > 0, key
    assert row["closed_rtf"] == pytest.approx(row["closed_steps_per_s"] * row["dt"])
    assert row["cost_ratio"] > 1.0            # the controller costs something on top of the plant


def test_serve_delegates_to_the_dashboard(monkeypatch, capsys):
    import tendonlab.dashboard as dash
    calls = []
    monkeypatch.setattr(dash, "serve", lambda preset, **kw: calls.append((preset, kw)))
    assert main(["serve", "one_link", "--host", "127.0.0.1", "--port", "0"]) == 0
    (preset, kw), = calls
    assert preset.file.stem == "one_link" and kw["host"] == "127.0.0.1" and kw["port"] == 0
    assert "building" in capsys.readouterr().err      # the good call says it is compiling
    assert main(["serve", "no_such_preset"]) == 2
    _one_error_line(capsys.readouterr().err)
    assert len(calls) == 1


# ------------------------------------------------------------------------------------------
# the real console script, in a subprocess
# ------------------------------------------------------------------------------------------

def _cli_cmd():
    exe = shutil.which("tendonlab", path=os.path.dirname(sys.executable)) or shutil.which("tendonlab")
    if exe:
        return [exe]
    return [sys.executable, "-c", "from tendonlab.cli import main; raise SystemExit(main())"]


def test_console_script_exit_codes(tmp_path):
    out = tmp_path / "s.npz"
    env = dict(os.environ, COLUMNS="120")
    good = subprocess.run(_cli_cmd() + ["run", "two_link", *SHORT, "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert good.returncode == 0, good.stderr
    assert "Traceback" not in good.stderr and out.exists()
    assert "real time" in good.stdout
    bad = subprocess.run(_cli_cmd() + ["run", "two_link", "--set", "gains.Ks=-1"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert bad.returncode == 2
    line = _one_error_line(bad.stderr)
    assert "gains.Ks" in line and "-1" in line and "two_link.toml" in line
    usage = subprocess.run([sys.executable, "-c", "from tendonlab.cli import main; raise SystemExit(main())",
                            "run", "two_link", "--duration"], capture_output=True, text=True, timeout=300)
    assert usage.returncode == 2 and "Traceback" not in usage.stderr
