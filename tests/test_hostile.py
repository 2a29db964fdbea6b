"""Hostile input (issue 11): values no sensor or arm can produce, impossible parameters, bad
stop times, broken SSPs, model files and output paths are refused BEFORE any work starts, with
one line on stderr and exit status 2, nothing written, no stray files; every JSON is strict.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from mrm_cosim.cli import main
from mrm_cosim.cosim import Master, ScenarioError, load_scenario
from mrm_cosim.params import ParameterError

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "scenarios" / "smoke.toml"


# ---------------------------------------------------------------- helpers


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def refused(capsys, args: list[str], pattern: str) -> str:
    """``main(args)`` exits 2 with one stderr line matching ``pattern``."""
    rc = main([str(a) for a in args])
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert rc == 2, err
    assert len(err) == 1, err
    assert re.search(pattern, err[0]), err[0]
    return err[0]


def _strict(text: str):
    def bad(c):
        raise ValueError(f"not strict JSON: {c}")

    return json.loads(text, parse_constant=bad)


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mrm_cosim.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300,
                          env=None if env is None else {**os.environ, **env})


@pytest.fixture(scope="module")
def data_file(tmp_path_factory) -> Path:
    """A valid 3 s synthetic measurement file at 1 kHz."""
    from mrm_cosim.diagnosis.synth import synthesize, write_measurements

    p = tmp_path_factory.mktemp("data") / "m.csv"
    write_measurements(p, synthesize([], duration=3.0))
    return p


def _with_cell(src: Path, dst: Path, column: str, value: str, line: int = 51) -> Path:
    lines = src.read_text().splitlines()
    head = lines[0].split(",")
    row = lines[line - 1].split(",")
    row[head.index(column)] = value
    lines[line - 1] = ",".join(row)
    dst.write_text("\n".join(lines) + "\n")
    return dst


# ---------------------------------------------------------------- measurement values (S1, T1)


@pytest.mark.parametrize("column, value, what", [
    ("q_meas_1", "1e300", r"line 51, column q_meas_1: .*\|q_meas\| <= 100 rad"),
    ("q_ref_2", "-101", r"line 51, column q_ref_2: .*100 rad"),
    ("current_1", "1e300", r"line 51, column current_1: .*<= 342.857 A, 100 x tau_max / K_t"),
    ("tau_cmd_2", "13", r"line 51, column tau_cmd_2: .*<= 12 N.m"),
    ("theta_meas_1", "-2e4", r"line 51, column theta_meas_1: .*<= 10000 rad"),
])
def test_absurd_value_refused_by_line_and_column(capsys, data_file, tmp_path, column, value,
                                                 what):
    bad = _with_cell(data_file, tmp_path / "bad.csv", column, value)
    before = _files(tmp_path)
    for cmd in ("compare", "diagnose"):
        refused(capsys, [cmd, bad, "--json", tmp_path / "r.json"], what)
    assert _files(tmp_path) == before


def test_every_column_absurd_refused(capsys, data_file, tmp_path):
    lines = data_file.read_text().splitlines()
    body = [",".join([r.split(",")[0]] + ["1e300"] * (len(r.split(",")) - 1))
            for r in lines[1:]]
    p = tmp_path / "all.csv"
    p.write_text("\n".join([lines[0]] + body) + "\n")
    refused(capsys, ["compare", p], r"line 2, column q_ref_1: 1e\+300 rad is beyond")


def test_nanosecond_period_refused(capsys, tmp_path):
    from mrm_cosim.measurements.io import REQUIRED

    rows = [",".join(REQUIRED)] + [",".join([repr(k * 1e-9)] + ["0.1"] * (len(REQUIRED) - 1))
                                   for k in range(3000)]
    p = tmp_path / "ns.csv"
    p.write_text("\n".join(rows) + "\n")
    refused(capsys, ["compare", p], r"line 3, column time: sample period 1e-09 s is under 1e-06")


def test_bound_follows_the_model(tmp_path, data_file):
    """The current bound is 100 x tau_max / K_t of the arm the file is compared with."""
    from mrm_cosim.measurements import MeasurementError, load_measurements
    from mrm_cosim.params import ArmParams

    p = _with_cell(data_file, tmp_path / "c.csv", "current_1", "400")
    with pytest.raises(MeasurementError, match="line 51, column current_1"):
        load_measurements(p)
    assert load_measurements(p, arm=ArmParams(K_t=0.02))["current_1"][49] == 400.0


def test_unbalanced_quote_named_where_it_starts(tmp_path):
    from mrm_cosim.measurements import MeasurementError, load_measurements
    from mrm_cosim.measurements.io import REQUIRED

    rows = [",".join(REQUIRED)] + [",".join([repr(k * 1e-3)] + ["0.1234567"] *
                                            (len(REQUIRED) - 1)) for k in range(3000)]
    rows[301] = rows[301].replace("0.1", '"0.1', 1)  # line 302
    p = tmp_path / "q.csv"
    p.write_text("\n".join(rows) + "\n")
    with pytest.raises(MeasurementError, match=r"line 302: a quoted field starts here .*"
                                               r"unbalanced quote"):
        load_measurements(p)


def test_duration_rule_in_seconds(capsys, data_file, tmp_path):
    """U6: 3 s sampled every 2 ms is enough; the refusal says seconds."""
    lines = data_file.read_text().splitlines()
    p2 = tmp_path / "2ms.csv"
    p2.write_text("\n".join([lines[0]] + lines[1::2]) + "\n")
    assert main(["compare", str(p2), "--json", str(tmp_path / "c.json")]) == 0
    _strict((tmp_path / "c.json").read_text())
    capsys.readouterr()
    short = tmp_path / "short.csv"
    short.write_text("\n".join(lines[:1500]) + "\n")
    refused(capsys, ["compare", short], r"1.498 s of data .*needs at least 2 s$")


# ---------------------------------------------------------------- strict JSON (Rule)


def test_json_is_strict_even_with_nan(tmp_path, capsys):
    from mrm_cosim import cli

    p = tmp_path / "sub" / "r.json"
    cli._write_json(str(p), {"score": float("nan"), "x": np.float64(np.inf),
                             "v": np.array([1.0, np.nan]), "_hidden": 1})
    got = _strict(p.read_text())
    assert got == {"score": None, "x": None, "v": [1.0, None]}
    assert not list(tmp_path.rglob("*.part"))


# ---------------------------------------------------------------- model files (S2, S5, T5, U4)


@pytest.mark.parametrize("text, what", [
    ("[effects]\nstrib_f_1 = 1e300\n", r"strib_f_1 = 1e\+300 is outside its allowed range"),
    ("[effects]\nstrib_f_1 = true\n", r"\[effects\] strib_f_1 = true: a number is expected"),
    ("[arm]\nm1 = \"heavy\"\n", r"\[arm\] m1 = 'heavy': a number is expected, found str"),
    ("[arm]\nm1 = [1.0]\n", r"\[arm\] m1 = \[1.0\]: a number is expected, found list"),
    ("arm = 5\n", r"arm must be a table"),
    ("[arm]\nm1 = -1.0\n", r"m1 = -1.0 is outside its allowed range"),
    (b"# caf\xe9\n[arm]\n", r"line 1: not UTF-8 text"),
])
def test_model_file_refused_naming_the_file(tmp_path, text, what):
    from mrm_cosim.diagnosis.improve import load_model

    p = tmp_path / "model.toml"
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    with pytest.raises(ParameterError, match=f"^model file {re.escape(str(p))}: .*{what}"):
        load_model(p)


def test_cli_model_with_absurd_friction_refused(capsys, data_file, tmp_path):
    m = tmp_path / "m.toml"
    m.write_text("[effects]\nstrib_f_1 = 1e300\n")
    refused(capsys, ["compare", data_file, "--model", m, "--json", tmp_path / "o.json"],
            r"model file .*m.toml: parameter strib_f_1 = 1e\+300 is outside .*\[0, 10\]")
    assert not (tmp_path / "o.json").exists()


def test_save_model_creates_missing_folders(tmp_path):
    from mrm_cosim.diagnosis.improve import load_model, save_model
    from mrm_cosim.params import ArmParams, Effects

    p = save_model(tmp_path / "a" / "b" / "m.toml", ArmParams(m_p=0.3),
                   Effects(strib_f_1=0.01))
    arm, eff = load_model(p)
    assert arm.m_p == 0.3 and eff.strib_f_1 == 0.01
    assert not list(tmp_path.rglob("*.part"))


# ---------------------------------------------------------------- scenarios (B1, S5, T2, T3, T8)


def _scenario(tmp_path: Path, sub: tuple[str, str] | None = None) -> Path:
    text = SMOKE.read_text()
    if sub is not None:
        assert sub[0] in text
        text = text.replace(*sub)
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


BAD_PARAMS = [
    (("seed = 0 }", "seed = 0, m1 = -1.0 }"), r"components.plant.parameters: parameter m1 = "
                                             r"-1.0 is outside its allowed range \(0, inf\)"),
    (("n_sub = 10", "n_sub = 0"), r"parameter n_sub = 0 is outside .*\[1, 10000\]"),
    (("method = 4, h_s = 1e-3 }           # 4", "method = 99, h_s = 1e-3 } #"),
     r"components.estimator_1.parameters: parameter method = 99 is outside"),
    (("kind = 0, h = 1e-3 }     #", "kind = 7, h = 1e-3 } #"),
     r"components.controller_1.parameters: parameter kind = 7 is outside"),
    (("h_s = 1e-3, n_sub", "h_s = -1e-3, n_sub"), r"parameter h_s = -0.001 is outside"),
    (("seed = 0 }", "seed = 0, m1 = true }"), r"parameters.m1 = true: m1 is a Real, not a "
                                             r"boolean"),
    (("n_sub = 10", 'n_sub = "ten"'), r"parameters.n_sub = 'ten' is not a finite number"),
    (("stop_time = 1.0", "stop_time = 1e20"), r"stop_time = 1e\+20 is 1e\+23 communication "
                                             r"steps .*at most 1e\+08"),
    (("stop_time = 1.0", "stop_time = 1e13"), r"at most 1e\+08 steps"),
]


@pytest.mark.parametrize("sub, what", BAD_PARAMS)
def test_scenario_parameter_refused_while_loading(fmu_dir, tmp_path, sub, what):
    with pytest.raises(ScenarioError, match=what) as ei:
        load_scenario(_scenario(tmp_path, sub), fmu_dir=fmu_dir)
    assert len(ei.value.problems) == 1, ei.value.problems


def test_cli_run_out_of_range_writes_nothing(fmu_dir, tmp_path):
    out = tmp_path / "out"
    p = _scenario(tmp_path, ("seed = 0 }", "seed = 0, m1 = -1.0 }"))
    for cmd in (["run", p, "--fmu-dir", fmu_dir, "--out", out],
                ["export-ssp", p, "--fmu-dir", fmu_dir, "-o", tmp_path / "x.ssp"]):
        r = _cli(*cmd)
        assert r.returncode == 2, r.stderr
        err = [x for x in r.stderr.splitlines() if x.strip()]
        assert len(err) == 1 and "m1 = -1.0 is outside" in err[0], err
    assert not out.exists() and not (tmp_path / "x.ssp").exists()


@pytest.mark.parametrize("stop, what", [
    (float("inf"), r"stop time = inf is not a finite number"),
    (float("nan"), r"stop time = nan is not a finite number"),
    (1e20, r"at most 1e\+08 steps"),
])
def test_stop_time_override_is_finite_and_fits(fmu_dir, tmp_path, stop, what):
    sc = load_scenario(SMOKE, fmu_dir=fmu_dir)
    with pytest.raises(ScenarioError, match=what):
        Master(sc, stop_time=stop)
    from mrm_cosim.cosim.ssp import export_ssp

    with pytest.raises(ScenarioError, match=what):
        export_ssp(sc, tmp_path / "never-written.ssp", stop_time=stop)
    assert not list(tmp_path.iterdir())


def test_unreadable_scenario_is_one_line(monkeypatch, capsys, tmp_path):
    p = _scenario(tmp_path)

    def deny(self, *a, **k):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_text", deny)
    refused(capsys, ["run", p], r"s.toml: 1 problem: \(1\) cannot read: Permission denied")


def test_articles(fmu_dir, tmp_path):
    p = _scenario(tmp_path, ('"plant.q_1", "plant.q_2",', '"plant.q_1", "plant.q_2", '
                                                        '"plant.m1",'))
    text = p.read_text().replace('"controller_1.tau_cmd -> plant.tau_cmd_1"',
                                 '"controller_1.tau_cmd -> plant.q_1"')
    p.write_text(text)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p, fmu_dir=fmu_dir)
    msg = str(ei.value)
    assert "plant.q_1 is an output, not an input" in msg
    assert "plant.m1 is a parameter" in msg
    assert " a input" not in msg and " a output" not in msg


# ---------------------------------------------------------------- SSP (T4, U1, U2, D3)


@pytest.fixture(scope="module")
def ssp_file(fmu_dir, tmp_path_factory) -> Path:
    from mrm_cosim.cosim.ssp import export_ssp

    sc = load_scenario(SMOKE, fmu_dir=fmu_dir)
    return export_ssp(sc, tmp_path_factory.mktemp("ssp") / "smoke.ssp", stop_time=0.05)


def _edited(src: Path, dst: Path, old: str, new: str) -> Path:
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                text, n = re.subn(old, new, data.decode(), count=1)
                assert n == 1, old
                data = text.encode()
            zo.writestr(item, data)
    return dst


def _ssp_temps() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).glob("mrm-ssp-*")}


@pytest.mark.parametrize("old, new, what", [
    ('baseStepSize="0.001"', 'baseStepSize="abc"', r"baseStepSize = 'abc' is not a number"),
    # the values as the SSD holds them; a regular expression (re.sub) on the file
    ('baseStepSize="0.001"', 'baseStepSize="nan"', r"baseStepSize = 'nan' is not a finite"),
    ('baseStepSize="0.001"', 'baseStepSize="0"', r"baseStepSize = 0.0 is not a positive"),
    ('baseStepSize="0.001"', 'baseStepSize="-0.001"', r"baseStepSize = -0.001 is not a pos"),
    ('stopTime="0.05"', 'stopTime="abc"', r"stopTime = 'abc' is not a number"),
    ('stopTime="0.05"', 'stopTime="NaN"', r"stopTime = 'NaN' is not a finite number"),
    ('stopTime="0.05"', 'stopTime="-1.0"', r"stopTime = -1.0 is not after the start time"),
    ('stopTime="0.05"', 'stopTime="1e20"', r"at most 1e\+08 steps"),
    (r'(name="method">\s*<ssv:Integer value=)"4"', r'\1"x4"', r"method = 'x4' is not an int"),
    (r'(name="h_s">\s*<ssv:Real value=)"0.001"', r'\1"nan"', r"h_s = 'nan' is not a finite"),
    (r'(name="method">\s*<ssv:Integer value=)"4"', r'\1"99"', r"method = 99 is outside"),
])
def test_ssp_values_refused_by_name(ssp_file, tmp_path, old, new, what):
    before = _ssp_temps()
    p = _edited(ssp_file, tmp_path / "bad.ssp", old, new)
    with pytest.raises(ScenarioError, match=what):
        load_scenario(p)
    assert _ssp_temps() == before  # D3: no temporary folder left behind


def test_ssp_archive_faults_named(ssp_file, tmp_path):
    trunc = tmp_path / "trunc.ssp"
    trunc.write_bytes(ssp_file.read_bytes()[:200000])
    with pytest.raises(ScenarioError, match=r"trunc.ssp: .*not a readable SSP \(zip\) archive, "
                                            r"truncated or damaged") as ei:
        load_scenario(trunc)
    assert "mrm-ssp-" not in str(ei.value) and "No such file" not in str(ei.value)
    nossd = tmp_path / "nossd.ssp"
    with zipfile.ZipFile(nossd, "w") as z:
        z.writestr("other.xml", "<a/>")
    with pytest.raises(ScenarioError, match=r"the archive has no SystemStructure.ssd"):
        load_scenario(nossd)


def test_failed_ssp_run_leaves_no_temp_folder(fmu_dir, tmp_path):
    """A run that fails in an FMU exits through os._exit, which skips atexit."""
    from mrm_cosim.cosim.ssp import export_ssp

    s = tmp_path / "div.toml"
    s.write_text(f"""
[experiment]
stop_time = 1.0
step = 1e-3
[components.plant]
fmu = "{fmu_dir / 'MRMPlant.fmu'}"
[components.plant.parameters]
b_delta_1 = -0.064          # anti-damped motor: the plant diverges after about 0.2 s
theta_dot0_1 = 100.0
n_sub = 1
tau_cmd_1 = 0.0
tau_cmd_2 = 0.0
[record]
variables = ["plant.q_1"]
""")
    ssp = export_ssp(load_scenario(s, fmu_dir=fmu_dir), tmp_path / "div.ssp")
    tmp = tmp_path / "tmp"  # the run's own temporary folder: nothing else writes there
    tmp.mkdir()
    r = _cli("run", ssp, "--out", tmp_path / "out", "--no-plots", env={"TMPDIR": str(tmp)})
    assert r.returncode == 1, r.stderr
    assert list(tmp.iterdir()) == []


# ---------------------------------------------------------------- output paths (D1, D2, T7)


def test_synth_output_paths(capsys, tmp_path):
    (tmp_path / "x.csv").mkdir()
    (tmp_path / "f").write_text("a file")
    before = _files(tmp_path)
    base = ["synth", "--duration", "1", "-o"]
    refused(capsys, base + [tmp_path / "x.csv"], r"-o .*x.csv: is a folder, expected a file")
    refused(capsys, base + [tmp_path / "f" / "y.csv"], r"its parent .*f is a file, not a folder")
    refused(capsys, base + ["/proc/y.csv"], r"-o /proc/y.csv: cannot write in folder /proc")
    refused(capsys, base + ["/proc/self/y/z.csv"], r"cannot write in folder /proc/self")
    assert _files(tmp_path) == before


def test_read_only_folder_refused(capsys, tmp_path, data_file, fmu_dir):
    ro = Path("/sys")  # mounted read-only, even for root (chmod does not stop root)
    try:
        (ro / ".probe").touch()
        pytest.skip("/sys is writable here")
    except OSError:
        pass
    refused(capsys, ["synth", "--duration", "1", "-o", ro / "y.csv"],
            r"cannot write in folder /sys \(")
    refused(capsys, ["compare", data_file, "--json", ro / "r.json"], r"--json /sys/r.json")
    refused(capsys, ["improve", data_file, "--add", "stribeck", "--save-model", ro / "m.toml"],
            r"--save-model /sys/m.toml: cannot write")
    refused(capsys, ["run", SMOKE, "--fmu-dir", fmu_dir, "--out", ro / "out"],
            r"--out /sys/out: cannot write")


def test_compare_output_paths(capsys, data_file, tmp_path):
    (tmp_path / "dir.json").mkdir()
    (tmp_path / "file").write_text("x")
    before = _files(tmp_path)
    refused(capsys, ["compare", data_file, "--json", tmp_path / "dir.json"],
            r"--json .*dir.json: is a folder, expected a file")
    refused(capsys, ["compare", data_file, "--json", tmp_path / "file" / "r.json"],
            r"--json .*: its parent .*file is a file")
    refused(capsys, ["compare", data_file, "--report", tmp_path / "file"],
            r"--report .*file: is a file, expected a folder")
    refused(capsys, ["diagnose", data_file, "--json", "/proc/r.json"], r"--json /proc/r.json")
    refused(capsys, ["compare", data_file, "--json", data_file],
            r"is the input file .*refusing to overwrite it")
    refused(capsys, ["improve", data_file, "--add", "stribeck", "--save-model",
                     tmp_path / "file" / "m.toml"], r"--save-model .*its parent .*is a file")
    assert _files(tmp_path) == before
    assert not list(tmp_path.rglob("*.part"))


def test_run_and_replay_out_checked_first(capsys, fmu_dir, data_file, tmp_path):
    f = tmp_path / "taken"
    f.write_text("keep me")
    refused(capsys, ["run", SMOKE, "--fmu-dir", fmu_dir, "--out", f, "--stop-time", "0.01"],
            r"--out .*taken: is a file, expected a folder")
    refused(capsys, ["replay", data_file, "--out", f], r"--out .*taken: is a file")
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "results.csv").mkdir()
    refused(capsys, ["replay", data_file, "--out", tmp_path / "o"],
            r"results.csv: is a folder, expected a file")
    refused(capsys, ["export-ssp", SMOKE, "--fmu-dir", fmu_dir, "-o", tmp_path / "o"],
            r"-o .*o: is a folder, expected a file")
    refused(capsys, ["export-ssp", SMOKE, "--fmu-dir", fmu_dir, "-o", "/proc/x.ssp"],
            r"-o /proc/x.ssp: cannot write")
    assert f.read_text() == "keep me"


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_replay_stop_time_checked(capsys, data_file, tmp_path, value):
    refused(capsys, ["replay", data_file, "--stop-time", value, "--out", tmp_path / "o"],
            r"--stop-time .*: must be a finite number of seconds > 0")
    assert not (tmp_path / "o").exists()


def test_synth_seed_checked(capsys, tmp_path):
    refused(capsys, ["synth", "--seed", "-1", "-o", tmp_path / "s.csv"],
            r"--seed -1: must be an integer in \[0, ")
    assert not list(tmp_path.iterdir())


ARM3 = REPO / "mrm_cosim" / "data" / "arms" / "example_3joint.toml"
_VARY = "controller_1.k_p=uniform(90,110)"


@pytest.mark.parametrize("args, option", [
    (["compare", "DATA", "--json", ""], "--json"),
    (["compare", "DATA", "--report", ""], "--report"),
    (["compare", "DATA", "--model", ""], "--model"),
    (["compare", ""], "data"),
    (["diagnose", "DATA", "--arm", ARM3, "--json", ""], "--json"),
    (["diagnose", "DATA", "--arm", ""], "--arm"),
    (["diagnose", ""], "DATA"),
    (["diagnose", "DATA", "DATA", "--out", ""], "--out"),
    (["improve", "DATA", "--add", "stribeck", "--save-model", ""], "--save-model"),
    (["improve", "DATA", "--add", "stribeck", "--json", ""], "--json"),
    (["improve", "DATA", "--add", "stribeck", "--report", ""], "--report"),
    (["synth", "--duration", "1", "-o", ""], "-o"),
    (["synth", "--duration", "1", "-o", "s.csv", "--arm", ""], "--arm"),
    (["build", "--out", ""], "--out"),
    (["build", "--arm", ""], "--arm"),
    (["scenario", "--arm", ARM3, "-o", "s.toml", "--fmu-dir", ""], "--fmu-dir"),
    (["scenario", "--arm", ARM3, "-o", ""], "-o"),
    (["replay", "DATA", "--out", ""], "--out"),
    (["replay", "", "--out", "r"], "data"),
    (["run", SMOKE, "--out", ""], "--out"),
    (["run", SMOKE, "--fmu-dir", ""], "--fmu-dir"),
    (["run", ""], "scenario"),
    (["export-ssp", SMOKE, "-o", ""], "-o"),
    (["export-container", SMOKE, "-o", ""], "-o"),
    (["sweep", SMOKE, "--vary", _VARY, "--out", ""], "--out"),
    (["sweep", SMOKE, "--vary", _VARY, "--out", "sw", "--sweep-file", ""], "--sweep-file"),
    (["figures", ""], "results"),
    (["figures", "r.csv", "--out", ""], "--out"),
])
def test_an_empty_path_is_refused_by_its_option(capsys, data_file, tmp_path, monkeypatch,
                                                 args, option):
    """D3: an empty path names no file. ``--json ""`` and ``--save-model ""`` were silently
    skipped (exit 0, nothing written), ``scenario --fmu-dir ""`` wrote a scenario on the
    current folder and an empty input was read as the current folder: every path option of
    every command refuses it by name, before any work, and nothing is written."""
    monkeypatch.chdir(tmp_path)
    argv = [data_file if a == "DATA" else a for a in args]
    refused(capsys, argv, rf"^mrm-cosim: error: {re.escape(option)}: empty path")
    assert list(tmp_path.iterdir()) == []


def test_save_model_must_be_the_model_format(capsys, data_file, tmp_path):
    """D2: ``improve --save-model`` writes TOML (a model file, or with ``--arm`` an arm file);
    a measurement suffix or none is refused in one line before the fit, and nothing is written
    or overwritten."""
    keep = tmp_path / "old.csv"
    keep.write_text("keep me")
    base = ["improve", data_file, "--add", "coulomb_viscous", "--save-model"]
    for name in ("out.csv", "out.csv.gz", "out.json", "out", keep.name):
        refused(capsys, base + [tmp_path / name],
                r"--save-model .*: the improved model is a TOML model file; name it .toml")
    refused(capsys, base + [tmp_path / "arm.csv", "--arm", ARM3],
            r"--save-model .*arm.csv: the improved model is a TOML arm file; name it .toml")
    (tmp_path / "dir.toml").mkdir()
    refused(capsys, base + [tmp_path / "dir.toml"], r"--save-model .*dir.toml: is a folder")
    assert _files(tmp_path) == {"old.csv", "dir.toml"}
    assert keep.read_text() == "keep me"
    assert main([str(a) for a in base + [tmp_path / "m.TOML"]]) == 0  # any case of .toml
    assert (tmp_path / "m.TOML").is_file()


def test_save_model_and_json_create_their_folders(capsys, data_file, tmp_path):
    j = tmp_path / "a" / "r.json"
    m = tmp_path / "b" / "c" / "m.toml"
    assert main(["improve", str(data_file), "--add", "coulomb_viscous", "--json", str(j),
                 "--save-model", str(m)]) == 0
    _strict(j.read_text())
    assert m.is_file()
    assert main(["compare", str(data_file), "--model", str(m)]) == 0


def test_two_outputs_on_one_path_refused(capsys, data_file, tmp_path):
    p = tmp_path / "r"
    refused(capsys, ["compare", data_file, "--json", p, "--report", p],
            r"--json and --report both name")
    refused(capsys, ["improve", data_file, "--add", "stribeck", "--json", p,
                     "--save-model", p], r"--json and --save-model both name")
    assert not p.exists()


@pytest.mark.parametrize("command", ["export-ssp", "export-container"])
def test_export_onto_a_component_fmu_is_refused(fmu_dir, tmp_path, capsys, command):
    """-o naming one of the scenario's own FMUs would replace it by the archive (hostile pass)."""
    import shutil

    fmus = tmp_path / "fmus"
    shutil.copytree(fmu_dir, fmus)
    before = (fmus / "MRMPlant.fmu").read_bytes()
    refused(capsys, [command, SMOKE, "--fmu-dir", fmus, "-o", fmus / "MRMPlant.fmu"],
            r"-o .*MRMPlant.fmu: is the input file .*MRMPlant.fmu; refusing to overwrite it")
    assert (fmus / "MRMPlant.fmu").read_bytes() == before


def test_an_fmu_of_another_version_is_named_for_a_rebuild(fmu_dir):
    """A stale build (an estimator FMU declaring a parameter this version has not) is refused
    with the advice to rebuild, not as the user's unknown parameter."""
    from dataclasses import replace
    from types import SimpleNamespace

    from mrm_cosim.cosim.scenario import _read_fmu, check_parameter_ranges

    path = fmu_dir / "RarkfEstimator.fmu"
    info = _read_fmu(str(path), path.stat().st_mtime)
    old = SimpleNamespace(name="W_old", causality="parameter", start="1e-7", type="Real")
    stale = replace(info, variables={**info.variables, "W_old": old})
    (msg,) = check_parameter_ranges("estimator_1", stale, {})
    assert re.search(r"components.estimator_1: RarkfEstimator.fmu declares parameters this "
                     r"version of mrm-cosim does not know \(W_old\): it was built by another "
                     r"version; rebuild it", msg), msg
    assert check_parameter_ranges("estimator_1", info, {}) == []


@pytest.mark.parametrize("args, pattern", [
    (["scenario", "--arm", "a.toml", "-o", "s.toml", "--stop-time", "abc"],
     r"^mrm-cosim scenario: error: argument --stop-time: invalid float value: 'abc'"),
    (["build", "--fmi", "4"], r"^mrm-cosim build: error: argument --fmi: invalid choice"),
    (["synth", "--duration", "2"], r"^mrm-cosim synth: error: .*-o"),
    (["nonsense"], r"^mrm-cosim: error: argument command: invalid choice"),
])
def test_option_errors_are_one_line(capsys, args, pattern):
    """argparse's own refusals (a wrong type, a missing option, an unknown command) are one
    line and exit 2, like every other refusal (README, "Bad input")."""
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1, err
    assert re.search(pattern, err[0]), err[0]
