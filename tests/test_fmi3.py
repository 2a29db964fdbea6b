"""The FMI 3.0 FMUs of ``mrm-cosim build --fmi 3`` (issue 15 section 5, ``docs/fmi_versions.md``).

Each is validated by fmpy, stepped by fmpy's FMI 3 support (``simulate_fmu``), compared with its
FMI 2 twin under the same inputs (recorded signals of the reference experiment) to 1e-12, and
made to fail (bad parameter, NaN input) in a host of its own process, so that a crash fails the
test instead of killing pytest.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from mrm_cosim.fmi.build import FMU_SCRIPTS, build_all, fmus_dir
from mrm_cosim.fmi.build3 import fmi3_script
from mrm_cosim.params import ParameterError

NAMES = list(FMU_SCRIPTS.values())
TOL = 1e-12  # issue 15 section 5: the FMI 3 FMUs equal the FMI 2 ones to 1e-12
OK, ERROR = 0, 3


@pytest.fixture(scope="module")
def fmu3_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus3")
    build_all(out, fmi_version=3)
    return out


def _paths(fmu_dir, fmu3_dir, name):
    return str(fmu_dir / f"{name}.fmu"), str(fmu3_dir / f"{name}.fmu")


# --- what is built ------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_validates_as_fmi3_with_zero_problems(fmu3_dir, name):
    path = str(fmu3_dir / f"{name}.fmu")
    assert validate_fmu(path) == []
    md = fmpy.read_model_description(path, validate=True)
    assert md.fmiVersion == "3.0" and md.coSimulation is not None
    assert md.coSimulation.modelIdentifier == name and md.modelExchange is None


@pytest.mark.parametrize("name", NAMES)
def test_same_variables_as_the_fmi2_twin(fmu_dir, fmu3_dir, name):
    """Same names, value references, causalities, variabilities, initial, start, units and
    descriptions; Real is Float64, Integer Int32; FMI 3's independent ``time`` comes last."""
    p2, p3 = _paths(fmu_dir, fmu3_dir, name)
    v2 = fmpy.read_model_description(p2).modelVariables
    v3 = fmpy.read_model_description(p3).modelVariables
    assert [v.name for v in v3] == [v.name for v in v2] + ["time"]
    assert v3[-1].causality == "independent" and v3[-1].unit == "s"
    kind = {"Real": "Float64", "Integer": "Int32"}
    for a, b in zip(v2, v3, strict=False):
        assert b.type == kind[a.type], a.name
        for attr in ("valueReference", "causality", "variability", "initial", "description",
                     "unit"):
            assert getattr(b, attr) == getattr(a, attr), (a.name, attr)
        assert float(b.start) == float(a.start), a.name


def test_fmi3_scripts_are_derived_from_the_fmi2_ones():
    """Two lines differ, and a script without the expected lines is refused by name."""
    for script, cls in FMU_SCRIPTS.items():
        src = (fmus_dir() / script).read_text()
        gen = fmi3_script(src, cls)
        changed = set(gen.splitlines()) - set(src.splitlines())
        assert len(changed) == 3, changed  # the import, the class line, the header comment
        assert f"class {cls}(MrmSlave, Fmi3Slave):" in changed
    with pytest.raises(ValueError, match="Foo: an adapter script must contain"):
        fmi3_script("class Foo(Bar):\n    pass\n", "Foo")


def test_unknown_fmi_version_is_refused_before_any_work(tmp_path):
    with pytest.raises(ParameterError, match="fmi_version = 4: must be one of"):
        build_all(tmp_path / "x", fmi_version=4)
    assert not (tmp_path / "x").exists()


def test_cli_build_fmi_option_refuses_other_versions(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mrm_cosim.cli", "build", "--fmi", "4", "--out",
                        str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--fmi" in r.stderr and not (tmp_path / "x").exists()


# --- FMI 3 vs FMI 2 under the same inputs -------------------------------------------------
def _inputs(reference, columns: dict[str, np.ndarray], n: int) -> np.ndarray:
    arr = np.zeros(n, dtype=[("time", float)] + [(k, float) for k in columns])
    arr["time"] = reference["time"][:n]
    for k, v in columns.items():
        arr[k] = v[:n]
    return arr


def _compare(fmu_dir, fmu3_dir, name, outputs, n=300, h=1e-3, **kw):
    p2, p3 = _paths(fmu_dir, fmu3_dir, name)
    runs = [fmpy.simulate_fmu(p, stop_time=(n - 1) * h, step_size=h, output_interval=h,
                              output=outputs, **kw) for p in (p2, p3)]
    r2, r3 = runs
    assert len(r2) == len(r3) == n
    for o in outputs:
        assert np.all(np.isfinite(r3[o])), o
        assert np.max(np.abs(r3[o] - r2[o])) <= TOL, o
    assert any(np.ptp(r3[o]) > 0 for o in outputs)  # the comparison saw a moving signal
    return r3


def test_plant_open_loop_equals_fmi2(fmu_dir, fmu3_dir, reference):
    """The recorded torque commands of the reference experiment, open loop, 0.3 s."""
    d = reference
    inp = _inputs(d, {"tau_cmd_1": d["tau_cmd_1"], "tau_cmd_2": d["tau_cmd_2"]}, 300)
    outs = [f"{s}_{j}" for s in ("q", "q_dot", "theta", "tau_f", "theta_meas", "q_meas",
                                 "current", "tau_sensor") for j in (1, 2)]
    _compare(fmu_dir, fmu3_dir, "MRMPlant", outs, input=inp,
             start_values={"q0_1": 0.01, "m2": 1.3, "n_sub": 8})


@pytest.mark.parametrize(("joint", "method"), [(1, 4), (2, 5)])
def test_estimator_equals_fmi2_on_recorded_encoders(fmu_dir, fmu3_dir, reference, joint,
                                                    method):
    d = reference
    inp = _inputs(d, {k: d[f"{k}_{joint}"] for k in ("theta_meas", "q_meas", "current")}, 400)
    r = _compare(fmu_dir, fmu3_dir, "RarkfEstimator", ["tau_hat", "tau_meas", "robust_mode"],
                 n=400, input=inp, start_values={"method": method})
    assert np.max(np.abs(r["tau_hat"])) > 0.1


def test_controller_equals_fmi2_on_recorded_signals(fmu_dir, fmu3_dir, reference):
    """Encoders and reference of joint 2, the true joint torque as the estimate."""
    d, h = reference, 1e-3
    q_d = np.asarray(d["q_ref_2"])
    q_d_dot = np.gradient(q_d, h)
    cols = {"theta_meas": d["theta_meas_2"], "q_meas": d["q_meas_2"], "tau_hat": d["tau_f_2"],
            "q_d": q_d, "q_d_dot": q_d_dot, "q_d_ddot": np.gradient(q_d_dot, h)}
    _compare(fmu_dir, fmu3_dir, "DecentralizedController", ["tau_cmd", "r", "q_fb"],
             input=_inputs(d, cols, 300), start_values={"joint": 2, "k_p": 0.003})


def test_trajectory_generator_equals_fmi2(fmu_dir, fmu3_dir):
    outs = [f"{s}_{j}" for s in ("q_d", "q_d_dot", "q_d_ddot") for j in (1, 2)]
    _compare(fmu_dir, fmu3_dir, "TrajectoryGenerator", outs, n=200, h=0.01,
             start_values={"freq_1_1": 0.7, "amp_2_1": 0.3})


# --- faults: the status, the log line, and a host that lives --------------------------------
# Runs FMI 3 calls on one instance with fmpy's FMU3Slave and prints each call's status and
# value and every log line as JSON. Calls: ["instantiate"], ["enter"], ["exit"],
# ["set", {name: value}], ["get", [names]], ["step", t, h], ["update_discrete_states"],
# ["terminate"], ["reset"], ["gc"], ["free"].
SEQUENCE3 = """
import gc, json, sys
import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
path, calls = sys.argv[1], json.loads(sys.argv[2])
md = fmpy.read_model_description(path)
var = {v.name: v for v in md.modelVariables}
logs, done = [], []
def logger(env, status, category, message):
    logs.append([status, message.decode(errors="replace")])
s = FMU3Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
def run(c):
    op = c[0]
    if op == "instantiate":
        return s.instantiate(loggingOn=True, logMessage=logger) and None
    if op == "enter":
        return s.enterInitializationMode(startTime=0.0)
    if op == "exit":
        return s.exitInitializationMode()
    if op == "set":
        for name, v in c[1].items():
            vr = [var[name].valueReference]
            (s.setInt32(vr, [int(v)]) if var[name].type == "Int32"
             else s.setFloat64(vr, [float(v)]))
        return 0
    if op == "get":
        return [s.getInt32([var[n].valueReference])[0] if var[n].type == "Int32"
                else s.getFloat64([var[n].valueReference])[0] for n in c[1]]
    if op == "step":
        return list(s.doStep(currentCommunicationPoint=c[1], communicationStepSize=c[2]))
    if op == "update_discrete_states":
        return list(s.updateDiscreteStates())
    if op == "terminate":
        return s.terminate()
    if op == "reset":
        return s.reset()
    if op == "gc":
        return gc.collect() and None
    if op == "free":
        return s.freeInstance()
    raise ValueError(op)
for c in calls:
    try:
        value = run(c)
        status = value if isinstance(value, int) and not isinstance(value, bool) else 0
        done.append({"call": c[0], "status": status, "value": value})
    except FMICallException as e:
        done.append({"call": c[0], "status": e.status, "value": None})
    print(json.dumps({"calls": done, "logs": logs}), flush=True)
gc.collect()
print(json.dumps({"calls": done, "logs": logs, "end": True}), flush=True)
"""


def run_sequence3(fmu: str, calls: list) -> dict:
    r = subprocess.run([sys.executable, "-c", SEQUENCE3, fmu, json.dumps(calls)],
                       capture_output=True, text=True, timeout=300)
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    got = json.loads(lines[-1]) if lines else {"calls": [], "logs": []}
    got["returncode"], got["stderr"] = r.returncode, r.stderr[-2000:]
    return got


def _check_host(got, statuses):
    """The host lived to the end, got exactly these statuses, never fmi3Fatal, one-line logs."""
    assert got["returncode"] == 0 and got.get("end"), got
    assert [c["status"] for c in got["calls"]] == statuses, got
    assert all(s != 4 and "\n" not in m for s, m in got["logs"]), got["logs"]


def _errors(got):
    return [m for s, m in got["logs"] if s == ERROR]


BAD_PARAMETERS = {
    "MRMPlant": ("k_f0", -5.0),
    "RarkfEstimator": ("method", 99),
    "DecentralizedController": ("lam", -3.0),
    "TrajectoryGenerator": ("freq_1_1", float("nan")),
}


@pytest.mark.parametrize("name", NAMES)
def test_bad_parameter_is_fmi3_error_at_the_first_step(fmu3_dir, name):
    """exitInitializationMode logs the parameter (pythonfmu3 returns fmi3OK from it); every
    doStep is fmi3Error; reset leaves the error state and a new run steps."""
    par, value = BAD_PARAMETERS[name]
    calls = [["instantiate"], ["enter"], ["set", {par: value}], ["exit"], ["step", 0.0, 1e-3],
             ["step", 0.0, 1e-3], ["gc"], ["terminate"], ["reset"], ["enter"], ["exit"],
             ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence3(str(fmu3_dir / f"{name}.fmu"), calls)
    _check_host(got, [OK] * 4 + [ERROR, ERROR] + [OK] * 7)
    errors = _errors(got)
    assert f"parameter {par}" in errors[0] and "initialization failed" in errors[0], errors
    assert len(errors) == 3 and "in the error state since" in errors[2], errors
    assert got["calls"][11]["value"][1] is False  # after reset: terminateSimulation false


NAN_INPUTS = {
    "MRMPlant": ({"tau_cmd_1": "nan"}, {"tau_cmd_1": 0.01}, ["q_1", "tau_f_1"], "tau_cmd"),
    "RarkfEstimator": ({"q_meas": "nan"}, {"q_meas": 0.0}, ["tau_hat", "tau_meas"],
                       "q_meas = nan"),
    "DecentralizedController": ({"q_d": "nan"}, {"q_d": 0.01}, ["tau_cmd", "r"], "not finite"),
}


@pytest.mark.parametrize("name", NAN_INPUTS)
def test_nan_input_is_fmi3_error_and_later_calls_work(fmu3_dir, name):
    """A NaN input: fmi3Error from doStep and from every step after it, the outputs keep their
    last finite values, terminate, reset, a new run and free work."""
    bad, good, outs, word = NAN_INPUTS[name]
    calls = [["instantiate"], ["enter"], ["exit"], ["set", good], ["step", 0.0, 1e-3],
             ["get", outs], ["set", bad], ["step", 1e-3, 1e-3], ["get", outs],
             ["set", good], ["step", 2e-3, 1e-3], ["gc"], ["get", outs], ["terminate"],
             ["reset"], ["enter"], ["exit"], ["set", good], ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence3(str(fmu3_dir / f"{name}.fmu"), calls)
    _check_host(got, [OK] * 7 + [ERROR, OK, OK, ERROR] + [OK] * 9)
    v = got["calls"]
    assert v[8]["value"] == v[5]["value"] == v[12]["value"]
    assert all(math.isfinite(x) for x in v[5]["value"])
    errors = _errors(got)
    assert word in errors[0] and len(errors) == 2 and errors[0] in errors[1], errors


def test_set_of_a_parameter_after_initialization_is_refused(fmu3_dir):
    """fmi3SetFloat64 of a fixed parameter after initialization: logged at fmi3Error, the value
    unchanged (pythonfmu3 returns fmi3OK from the set), the next doStep fmi3Error."""
    calls = [["instantiate"], ["enter"], ["exit"], ["get", ["m1"]], ["set", {"m1": 5.0}],
             ["get", ["m1"]], ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence3(str(fmu3_dir / "MRMPlant.fmu"), calls)
    _check_host(got, [OK] * 6 + [ERROR, OK])
    assert got["calls"][5]["value"] == got["calls"][3]["value"] != [5.0]
    assert "fmi3SetFloat64 refused after initialization: m1 is a fixed parameter" in \
        _errors(got)[0]


def test_event_mode_call_is_logged_not_fatal(fmu3_dir):
    """fmi3UpdateDiscreteStates on an FMU that declares no event mode: pythonfmu3 forwards it
    to Python, where it was an AttributeError (fmi3Fatal, stale pointers); now a log line, no
    update, and the instance steps on."""
    calls = [["instantiate"], ["enter"], ["exit"], ["update_discrete_states"],
             ["step", 0.0, 1e-3], ["gc"], ["terminate"], ["free"]]
    got = run_sequence3(str(fmu3_dir / "DecentralizedController.fmu"), calls)
    _check_host(got, [OK] * 8)
    assert got["calls"][3]["value"] == [False, False, False, False, False, 0.0]
    assert _errors(got) == ["fmi3UpdateDiscreteStates is not supported: a co-simulation FMU "
                            "without event mode"]


@pytest.mark.parametrize("name", ["MRMPlant", "TrajectoryGenerator"])
def test_do_step_after_terminate_is_fmi3_error_until_reset(fmu3_dir, name):
    """doStep, terminate, doStep: the second doStep is fmi3Error with a log line (pythonfmu3's
    binary stepped on with fmi3OK); the outputs can still be read; reset and a new run step."""
    calls = [["instantiate"], ["enter"], ["exit"], ["step", 0.0, 1e-3], ["terminate"],
             ["step", 1e-3, 1e-3], ["step", 2e-3, 1e-3], ["reset"], ["enter"], ["exit"],
             ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence3(str(fmu3_dir / f"{name}.fmu"), calls)
    _check_host(got, [OK] * 5 + [ERROR, ERROR] + [OK] * 5)
    assert got["calls"][5]["value"] is None  # fmpy raised on fmi3Error
    assert got["calls"][10]["value"][1] is False  # after reset: terminateSimulation false
    assert _errors(got) == [
        "fmi3DoStep at t = 0.001 s after fmi3Terminate (fmi3Reset first)",
        "in the error state since: fmi3DoStep at t = 0.001 s after fmi3Terminate (fmi3Reset "
        "first)"], got["logs"]


SIMULATE_BAD = """
import gc, json, sys, fmpy
from fmpy.fmi1 import FMICallException
logs, statuses = [], []
def logger(env, status, category, message):
    logs.append([status, message.decode()])
for _ in range(int(sys.argv[2])):
    try:
        fmpy.simulate_fmu(sys.argv[1], stop_time=0.01, step_size=1e-3,
                          start_values={"m1": -1.0}, logger=logger)
    except FMICallException as e:
        statuses.append(e.status)
    gc.collect()
print(json.dumps({"statuses": statuses, "logs": logs}), flush=True)
"""


def test_simulate_fmu_with_a_bad_parameter_raises_and_the_host_lives(fmu3_dir):
    """fmpy's simulate_fmu raises FMICallException (fmi3Error) at the first doStep (it does not
    stop quietly as on fmi2Discard), five times in one host, with the parameter named in the
    log; the host exits normally."""
    r = subprocess.run([sys.executable, "-c", SIMULATE_BAD, str(fmu3_dir / "MRMPlant.fmu"), "5"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.splitlines()[-1])
    assert got["statuses"] == [ERROR] * 5, got
    errors = [m for s, m in got["logs"] if s == ERROR]
    # per run: at the end of initialization, and at the first doStep (the error state)
    assert len(errors) == 10 and all("parameter m1 = -1.0" in m for m in errors), errors


EXIT_SCRIPT = """
import json, sys, fmpy
from fmpy.fmi3 import FMU3Slave
import mrm_cosim.fmi.slave as slave
path = sys.argv[1]
md = fmpy.read_model_description(path)
s = FMU3Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
s.instantiate()
s.enterInitializationMode()
s.exitInitializationMode()
s.doStep(0.0, 1e-3)
s.freeInstance()
print(json.dumps({"guarded": sorted(slave._EXIT_GUARDED)}), flush=True)
"""


@pytest.mark.parametrize("name", ["MRMPlant", "RarkfEstimator"])
def test_host_exits_cleanly_after_the_fmu_ran(fmu3_dir, name):
    """pythonfmu3's double release of its interpreter state at exit (``guard_exit``): before
    the workaround a host that had initialized the estimator aborted at exit ("corrupted
    double-linked list") in 5 of 16 runs. Four runs each must exit with 0, the guard set."""
    path = str(fmu3_dir / f"{name}.fmu")
    for _ in range(4):
        r = subprocess.run([sys.executable, "-c", EXIT_SCRIPT, path], capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        guarded = json.loads(r.stdout.splitlines()[-1])["guarded"]
        assert [g.endswith(f"binaries/x86_64-linux/{name}.so") for g in guarded] == [True]
