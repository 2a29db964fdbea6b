"""The co-simulation master: scenario checks, stepping orders, delays, multi-rate, recording,
errors, the command line, and agreement with the monolithic loop."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from mrm_cosim.cosim import (
    Master,
    ScenarioError,
    gauss_seidel_order,
    load_scenario,
    read_csv,
    write_csv,
)
from mrm_cosim.monolithic import run_closed_loop

REPO = Path(__file__).resolve().parents[1]
SCEN = REPO / "scenarios"
PROJECT_FMUS = ("MRMPlant", "RarkfEstimator", "DecentralizedController", "TrajectoryGenerator")


@pytest.fixture(scope="module")
def fmus(fmu_dir) -> Path:
    missing = [m for m in PROJECT_FMUS if not (fmu_dir / f"{m}.fmu").exists()]
    assert not missing, f"build_all did not build {missing}"
    return fmu_dir


@pytest.fixture(scope="module")
def smoke(fmus):
    return load_scenario(SCEN / "smoke.toml", fmu_dir=fmus)


@pytest.fixture(scope="module")
def smoke_runs(smoke):
    """The smoke scenario (1 s) in both orders."""
    return {alg: Master(smoke, algorithm=alg).run() for alg in ("jacobi", "gauss-seidel")}


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _write_toml(tmp_path: Path, data: dict, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(tomli_w.dumps(data))
    return p


def multirate_smoke(stop_time: float | None = None) -> dict:
    """The smoke scenario as data, at a 0.1 ms communication step: the plant at h_s = 0.1 ms
    with one RK4 sub-step, controllers and estimators every 10th point (their 1 ms sample)."""
    data = tomllib.loads((SCEN / "smoke.toml").read_text())
    data["experiment"]["step"] = 1e-4
    if stop_time is not None:
        data["experiment"]["stop_time"] = stop_time
    comps = data["components"]
    comps["plant"]["parameters"].update(h_s=1e-4, n_sub=1)
    for c in ("controller_1", "controller_2", "estimator_1", "estimator_2"):
        comps[c]["every"] = 10
    return data


def test_scenarios_load_and_check(fmus):
    for f in ("smoke.toml", "paper_2dof.toml"):
        sc = load_scenario(SCEN / f, fmu_dir=fmus)
        assert set(sc.components) == {"trajectory", "controller_1", "controller_2", "plant",
                                      "estimator_1", "estimator_2"}
    paper = load_scenario(SCEN / "paper_2dof.toml", fmu_dir=fmus)
    assert paper.stop_time == 80.0 and paper.step == 1e-3
    rec = {f"{i}.{v}" for i, v in paper.record}
    assert {"plant.q_1", "plant.q_2", "plant.tau_f_1", "plant.tau_f_2", "trajectory.q_d_1",
            "trajectory.q_d_2", "estimator_1.tau_hat", "estimator_2.tau_hat"} <= rec


def test_smoke_runs_and_records(smoke_runs):
    r = smoke_runs["jacobi"]
    assert r.stopped is None
    assert len(r.time) == 1001 and r.time[0] == 0.0 and r.time[-1] == pytest.approx(1.0)
    for name, col in r.columns.items():
        assert np.all(np.isfinite(col)), name
    # the arm follows the 0.5 rad reference (ramped in over the first second)
    e = r["plant.q_1"] - r["trajectory.q_d_1"]
    assert np.abs(e).max() < 0.05


def test_gauss_seidel_order_from_the_wiring(smoke):
    m = Master(smoke, algorithm="gauss-seidel")
    assert m.order_used == ["estimator_1", "controller_1", "estimator_2", "controller_2",
                            "plant", "trajectory"]
    # a plain chain: dependency order, sources last
    assert gauss_seidel_order(["c", "b", "a"], Counter({("a", "b"): 1, ("b", "c"): 1})) == \
        ["b", "c", "a"]
    # a loop is opened at the member driving most connections, which then steps last
    assert gauss_seidel_order(["x", "y"], Counter({("x", "y"): 3, ("y", "x"): 1})) == ["y", "x"]


def test_byte_identical_results_twice(smoke, tmp_path):
    files = []
    for k in range(2):
        r = Master(smoke, stop_time=0.3).run()
        files.append(write_csv(r, tmp_path / f"r{k}.csv").read_bytes())
    assert files[0] == files[1]
    back = read_csv(tmp_path / "r0.csv")
    assert list(back)[0] == "time" and len(back["time"]) == 301


def test_the_closed_loop_is_the_same_with_native_steps_python_steps_and_no_buffer(fmus,
                                                                                 monkeypatch):
    """The paper's 2-DOF closed loop (two estimators and two controllers, each an interleaved
    pair of instances of one FMU, and the trajectory generator, whose steps the shim runs
    natively: docs/native_hosts.md) gives the same results to the last bit with the native
    steps, with every step in Python (MRM_COSIM_NATIVE_STEP=0) and without the shim's buffer
    (MRM_COSIM_SHIM_BUFFER=0), in both stepping orders."""
    paper = load_scenario(SCEN / "paper_2dof.toml", fmu_dir=fmus)
    runs = {}
    for key, buffer, native in (("native", "1", "1"), ("python", "1", "0"),
                                ("forwarded", "0", "1")):
        monkeypatch.setenv("MRM_COSIM_SHIM_BUFFER", buffer)
        monkeypatch.setenv("MRM_COSIM_NATIVE_STEP", native)
        for alg in ("jacobi", "gauss-seidel"):
            runs[key, alg] = Master(paper, algorithm=alg, stop_time=0.4).run()
    for alg in ("jacobi", "gauss-seidel"):
        ref = runs["native", alg]
        assert not ref.stopped and len(ref.time) == 401
        assert np.ptp(ref.columns["controller_1.tau_cmd"]) > 0  # the loop moves
        for key in ("python", "forwarded"):
            got = runs[key, alg]
            assert set(got.columns) == set(ref.columns)
            for name, col in ref.columns.items():
                np.testing.assert_array_equal(got.columns[name], col, err_msg=f"{key} {name}")


def test_gauss_seidel_equals_monolithic_loop(smoke_runs):
    """Gauss-Seidel in the derived order (estimator, controller, plant, trajectory) sees, at
    every communication point t_k, the sensors and the reference of t_k and drives the plant
    over [t_k, t_k+1] with the command computed from them: the monolithic loop without delay,
    with the same code inside. The true link angles agree to round-off (1e-12 relative to their
    range, measured 2e-14) -- differences only from the order of floating-point operations in
    the FMU adapters. The command/estimate rows are shifted by one point: an FMU's output after
    the step from t_k (recorded at t_k+1) is the value computed for t_k."""
    ref = run_closed_loop(1.0, delay_samples=0)
    r = smoke_runs["gauss-seidel"]
    for k, col in (("q_1", "plant.q_1"), ("q_2", "plant.q_2"), ("tau_f_1", "plant.tau_f_1"),
                   ("tau_f_2", "plant.tau_f_2")):
        a, b = r[col][:-1], ref[k]
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), k
    for k, col in (("tau_hat_1", "estimator_1.tau_hat"), ("tau_cmd_2", "controller_2.tau_cmd")):
        a, b = r[col][1:], ref[k]
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), k
    # Jacobi delays the loop: it is not the monolithic loop (1e-4 .. 1e-2 relative after 1 s)
    j = smoke_runs["jacobi"]
    assert np.abs(j["plant.q_1"][:-1] - ref["q_1"]).max() > 1e-6


def test_multirate_fine_communication_step(fmus, tmp_path):
    """0.1 ms communication step, plant at h_s = 0.1 ms (1 RK4 sub-step, the same 0.1 ms
    integration step as the 1 ms / 10 sub-step plant), controllers and estimators every 10th
    point (their 1 ms sample); Gauss-Seidel: no loop delay, the same closed loop as at 1 ms to
    integration-order differences."""
    data = multirate_smoke(stop_time=0.5)
    sc = load_scenario(_write_toml(tmp_path, data), fmu_dir=fmus)
    assert sc.step == 1e-4 and sc.stop_time == 0.5
    assert sc.components["controller_1"].every == 10
    r = Master(sc, algorithm="gauss-seidel").run()
    assert r.stopped is None and len(r.time) == 5001
    coarse = Master(load_scenario(SCEN / "smoke.toml", fmu_dir=fmus), algorithm="gauss-seidel",
                    stop_time=0.5).run()
    q_fine = r["plant.q_1"][::10]
    assert np.abs(q_fine - coarse["plant.q_1"]).max() < 1e-3
    # a step that the plant cannot take is refused before running
    data["components"]["plant"]["parameters"].update(h_s=1e-3, n_sub=10)
    with pytest.raises(ScenarioError, match=r"plant steps 0.0001 s .* h_s = 0.001"):
        load_scenario(_write_toml(tmp_path, data, "b.toml"), fmu_dir=fmus)


BAD_STRUCTURE = """
connections = ["plant.theta_meas_1 -> est.theta_meas"]
[experiment]
stop_time = -1.0
step = 0.0
[components.plant]
fmu = "nowhere/Unknown.fmu"
[components.est]
fmu = "{est}"
"""

BAD_WIRING = """
connections = [
  "plant.theta_mea_1 -> est.theta_meas",
  "plant.q_meas_1 -> est.q_meas",
  "plant.q_1 -> est.q_meas",
  "est.tau_hat -> plant.q_2",
  "est.robust_mode -> plant.tau_cmd_1",
  "ghost.y -> est.current",
]
[experiment]
stop_time = 1.0
step = 1e-3
[components.plant]
fmu = "{plant}"
[components.est]
fmu = "{est}"
[record]
variables = ["plant.q_3"]
"""


def test_bad_structure_lists_every_problem(fmus, tmp_path):
    p = _write(tmp_path, BAD_STRUCTURE.format(est=fmus / "RarkfEstimator.fmu"))
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    for part in (r"step = 0.0 must be a number > 0", r"stop_time = -1.0 is not after",
                 r"no FMU at .*nowhere/Unknown.fmu", r"input est.q_meas is not connected"):
        with pytest.raises(ScenarioError, match=part):
            raise ei.value
    assert msg.count("(") >= 4 and len(ei.value.problems) >= 4


def test_bad_wiring_lists_every_problem(fmus, tmp_path):
    p = _write(tmp_path, BAD_WIRING.format(plant=fmus / "MRMPlant.fmu",
                                           est=fmus / "RarkfEstimator.fmu"))
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    probs = "\n".join(ei.value.problems)
    for part in ("has no variable 'theta_mea_1' (did you mean 'theta_meas_1'?)",
                 "input est.q_meas has 2 drivers",
                 "plant.q_2 is an output, not an input",
                 "type mismatch, Integer -> Real",
                 "unknown instance 'ghost'",
                 "input plant.tau_cmd_2 is not connected",
                 "recorded variable plant.q_3"):
        assert part in probs, part
    with pytest.raises(ScenarioError, match="drivers"):
        raise ei.value


def test_stop_time_override_checked(smoke):
    with pytest.raises(ScenarioError, match="not after the start time"):
        Master(smoke, stop_time=-1.0)
    with pytest.raises(ScenarioError, match="whole number of communication steps"):
        Master(smoke, stop_time=0.0105)


def test_missing_project_fmu_names_the_build_command(tmp_path):
    p = _write(tmp_path, (SCEN / "smoke.toml").read_text())  # ../build/fmus from tmp_path
    with pytest.raises(ScenarioError, match="not built yet: run `mrm-cosim build --out"):
        load_scenario(p)


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mrm_cosim.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def test_cli_refuses_bad_scenario(fmus, tmp_path):
    p = _write(tmp_path, BAD_WIRING.format(plant=fmus / "MRMPlant.fmu",
                                           est=fmus / "RarkfEstimator.fmu"))
    r = _cli("run", str(p), "--out", str(tmp_path / "out"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "drivers" in r.stderr
    assert not (tmp_path / "out").exists()


def test_cli_run_writes_csv_and_plots(fmus, tmp_path):
    out = tmp_path / "out"
    r = _cli("run", str(SCEN / "smoke.toml"), "--fmu-dir", str(fmus), "--out", str(out),
             "--stop-time", "0.2", "--algorithm", "gauss-seidel")
    assert r.returncode == 0, r.stderr
    data = read_csv(out / "results.csv")
    assert len(data["time"]) == 201 and "estimator_2.tau_hat" in data
    assert (out / "tracking.png").exists() and len(list(out.glob("*.png"))) >= 3


DIVERGE = """
[experiment]
stop_time = 1.0
step = 1e-3
[components.plant]
fmu = "{plant}"
[components.plant.parameters]
b_delta_1 = -0.064          # total viscous friction -0.06: the motor is anti-damped
theta_dot0_1 = 100.0
n_sub = 1
tau_cmd_1 = 0.0
tau_cmd_2 = 0.0
[record]
variables = ["plant.q_1", "plant.tau_f_1"]
"""


def test_fmu_error_keeps_results_and_says_so(fmus, tmp_path):
    """In a subprocess: a pythonfmu FMU that failed can crash its host later."""
    p = _write(tmp_path, DIVERGE.format(plant=fmus / "MRMPlant.fmu"))
    r = _cli("run", str(p), "--out", str(tmp_path / "out"), "--no-plots")
    assert r.returncode == 1, r.stdout + r.stderr
    err = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(err) == 1
    # fmi2Error: the FMU's native shim (fmi2Discard from pythonfmu's binary alone)
    m = re.search(r"plant: fmi2DoStep returned fmi2(Error) at t = ([0-9.]+) s .*diverged"
                  r".*results kept up to t = ([0-9.]+) s \((\d+) rows\)", err[0])
    assert m, err[0]
    assert float(m[2]) == float(m[3]) > 0.1  # it diverges after ~0.19 s
    data = read_csv(tmp_path / "out" / "results.csv")
    assert len(data["time"]) == int(m[4]) == round(float(m[3]) / 1e-3) + 1
    assert np.all(np.isfinite(data["plant.q_1"]))


def test_failed_instance_is_freed_and_the_host_lives_on(fmus, tmp_path):
    """In a subprocess: after the plant's fmi2Error the master terminates and frees it (FMI 2.0
    allows both), removes its temporary folder, and the same process runs a second scenario
    and exits normally."""
    p = _write(tmp_path, DIVERGE.format(plant=fmus / "MRMPlant.fmu"))
    code = f"""
import gc, tempfile
from pathlib import Path
from mrm_cosim.cosim import Master, load_scenario
before = set(Path(tempfile.gettempdir()).iterdir())
for k in range(2):
    m = Master(load_scenario({str(p)!r}))
    r = m.run()
    assert r.stopped and "fmi2Error" in r.stopped, r.stopped
    assert m.left_unfreed == (), m.left_unfreed
    gc.collect()
print("left behind:", len(set(Path(tempfile.gettempdir()).iterdir()) - before))
"""
    tmp = tmp_path / "tmp"  # the subprocess's own temporary folder: nothing else writes there
    tmp.mkdir()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, env={**os.environ, "TMPDIR": str(tmp)})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "left behind: 0" in r.stdout


def test_ctrl_c_keeps_results(fmus, tmp_path):
    import signal
    import time

    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "mrm_cosim.cli", "run",
                          str(SCEN / "paper_2dof.toml"), "--fmu-dir", str(fmus), "--out",
                          str(out), "--no-plots", "--stop-time", "60", "--progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "steps of" in p.stdout.readline()  # loaded and checked
    # wait for the first progress report: the FMUs are instantiated and the loop is stepping
    # (a fixed delay interrupted the instantiation instead on a loaded machine, whose numba
    # caches were cold)
    seen = ""
    deadline = time.monotonic() + 300.0
    while "elapsed" not in seen and time.monotonic() < deadline:
        ch = p.stderr.read(1)
        if not ch:
            break
        seen += ch
    assert "elapsed" in seen, seen
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    err = seen + err
    assert p.returncode == 130, err
    assert "interrupted (Ctrl-C); results kept up to t =" in err and "Traceback" not in err
    data = read_csv(out / "results.csv")
    assert 1 < len(data["time"]) < 60001


def test_compiled_and_python_engines_identical(fmus, tmp_path):
    """The compiled stepping loop does what the Python loop does, bit for bit: both orders,
    and with instances stepping every 10th communication point."""
    smoke = load_scenario(SCEN / "smoke.toml", fmu_dir=fmus)
    multirate = load_scenario(_write_toml(tmp_path, multirate_smoke()), fmu_dir=fmus)
    assert multirate.step == 1e-4 and multirate.components["estimator_2"].every == 10
    for sc, stop in ((smoke, 0.3), (multirate, 0.05)):
        for alg in ("jacobi", "gauss-seidel"):
            a = Master(sc, algorithm=alg, stop_time=stop, engine="python").run()
            b = Master(sc, algorithm=alg, stop_time=stop, engine="compiled").run()
            assert a.stopped is None and b.stopped is None
            assert np.array_equal(a.time, b.time)
            assert a.columns.keys() == b.columns.keys()
            for name, col in a.columns.items():
                assert np.array_equal(col, b.columns[name]), (alg, name)


def test_unknown_engine_refused(smoke):
    with pytest.raises(ScenarioError, match="engine 'fast' is not one of"):
        Master(smoke, engine="fast")


def test_plant_takes_a_model_file(fmus, tmp_path):
    """``model = FILE`` gives the plant a model file's values (what ``improve --save-model``
    writes); the component's own parameters win; a bad file is a scenario problem."""
    from mrm_cosim.diagnosis.improve import save_model
    from mrm_cosim.params import ArmParams, Effects

    save_model(tmp_path / "arm.toml", ArmParams(m_p=0.25, f_c=0.02), Effects(hyst_tau_1=0.3))
    data = tomllib.loads((SCEN / "smoke.toml").read_text())
    data["components"]["plant"]["model"] = "arm.toml"
    data["components"]["plant"]["parameters"]["f_c"] = 0.03
    sc = load_scenario(_write_toml(tmp_path, data), fmu_dir=fmus)
    got = sc.components["plant"].parameters
    assert got["m_p"] == 0.25 and got["hyst_tau_1"] == 0.3 and got["f_c"] == 0.03
    assert got["h_s"] == 1e-3 and "k_f0" not in got  # only what differs from the reference
    (tmp_path / "bad.toml").write_text("[arm]\nm_p = -1.0\n")
    data["components"]["plant"]["model"] = "bad.toml"
    with pytest.raises(ScenarioError, match=r"components.plant.model: .*bad.toml.*m_p"):
        load_scenario(_write_toml(tmp_path, data, "b.toml"), fmu_dir=fmus)
