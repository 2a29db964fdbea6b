"""Host faults of issue 11: an FMU that fails never crashes its host (docs/fmu_errors.md).

Each case runs its exact FMI call sequence in its own process (``fmu_helpers.run_sequence``) and
checks every status, the log line, and that the host exits normally (no signal). Before the
fixes these hosts died of SIGSEGV (C1, C2, C3), or the calls were accepted (S3). The FMUs of
the session have the native shim (``mrm_cosim.fmi.native``), which returns fmi2Error; the last
tests build the plant without it (no C compiler) and check pythonfmu's fmi2Discard path.
"""

import math
import zipfile

import pytest
from fmu_helpers import LEAK_SCRIPT, run_isolated, run_sequence

INIT = [["instantiate"], ["setup"], ["enter"]]
OK, DISCARD, ERROR = 0, 2, 3


def _fmu(fmu_dir, name):
    path = fmu_dir / f"{name}.fmu"
    with zipfile.ZipFile(path) as z:  # these tests are about the shim's statuses
        assert f"binaries/linux64/{name}_pythonfmu.so" in z.namelist(), f"{path}: no shim"
    return str(path)


def _check_host(got, statuses):
    """The host lived, got exactly these statuses, never fmi2Fatal, and one-line messages."""
    assert got["returncode"] == 0, got
    assert [c["status"] for c in got["calls"]] == statuses, got
    assert all("\n" not in m and "\r" not in m for _, m in got["logs"]), got["logs"]  # U7
    assert all(s != 4 for s, _ in got["logs"]), got["logs"]


def _errors(got):
    return [m for s, m in got["logs"] if s == 3]


# (FMU, parameters, the input that fails, inputs that are fine, outputs to read)
NAN_CASES = {
    "plant": ("MRMPlant", {}, {"tau_cmd_1": "nan"}, {"tau_cmd_1": 0.01},
              ["q_1", "tau_f_1", "current_1"], "tau_cmd"),
    "estimator": ("RarkfEstimator", {}, {"q_meas": "nan"}, {"q_meas": 0.0},
                  ["tau_hat", "tau_meas"], "q_meas = nan"),
    "controller": ("DecentralizedController", {}, {"q_d": "nan"}, {"q_d": 0.0},
                   ["tau_cmd", "r"], "not finite"),
}


@pytest.mark.parametrize("case", NAN_CASES)
def test_nan_input_is_an_error_and_every_later_call_works(fmu_dir, case):
    """C1: a NaN input, two failing steps, then getReal, setReal, doStep, terminate, reset
    (and a whole new run after it), free."""
    name, params, bad, good, outs, word = NAN_CASES[case]
    calls = INIT + [["set", params], ["exit"], ["set", good], ["step", 0.0, 1e-3],
                    ["get", outs], ["set", bad], ["step", 1e-3, 1e-3], ["step", 2e-3, 1e-3],
                    ["get", outs], ["terminated"], ["set", good], ["step", 3e-3, 1e-3],
                    ["gc"], ["get", outs], ["terminate"], ["reset"],
                    ["setup"], ["enter"], ["exit"], ["set", good], ["step", 0.0, 1e-3],
                    ["free"]]
    got = run_sequence(_fmu(fmu_dir, name), calls)
    _check_host(got, [OK] * 9 + [ERROR, ERROR, OK, OK, OK, ERROR] + [OK] * 10)
    v = got["calls"]
    before, after = v[7]["value"], v[11]["value"]
    assert after == before and all(math.isfinite(x) for x in after)  # the last finite outputs
    assert v[12]["value"] is True  # fmi2Terminated: the instance cannot go on
    assert v[16]["value"] == before
    errors = _errors(got)
    assert word in errors[0], errors
    # the steps in the error state say since when; after fmi2Reset the instance steps again
    assert len(errors) == 3 and all("in the error state since: " + errors[0] in m
                                    for m in errors[1:]), errors


def test_estimator_bad_method_is_named_and_nothing_crashes(fmu_dir):
    """C1: method = 99 fails at the end of initialization, every step after it too."""
    calls = INIT + [["set", {"method": 99}], ["exit"], ["step", 0.0, 1e-3],
                    ["step", 1e-3, 1e-3], ["get", ["tau_hat"]], ["set", {"q_meas": 0.1}],
                    ["terminated"], ["gc"], ["terminate"], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "RarkfEstimator"), calls)
    _check_host(got, [OK] * 4 + [ERROR, ERROR, ERROR] + [OK] * 6)
    assert got["calls"][9]["value"] is True
    assert "parameter method" in _errors(got)[0], got["logs"]


def test_massless_arm_is_refused_naming_the_parameters(fmu_dir):
    """C2: m1 = I1 = m2 = I2 = m_a2 = 1e-300: the log of exitInitializationMode names them;
    doStep fails, getReal and free work."""
    tiny = {k: 1e-300 for k in ("m1", "I1", "m2", "I2", "m_a2")}
    calls = INIT + [["set", tiny], ["exit"], ["step", 0.0, 1e-3], ["get", ["q_1"]],
                    ["step", 1e-3, 1e-3], ["gc"], ["get", ["q_1"]], ["terminate"], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 4 + [ERROR, ERROR, OK, ERROR] + [OK] * 4)
    first = _errors(got)[0]
    assert "m2" in first and "I2" in first and "inertia" in first, first
    assert got["calls"][6]["value"] == [0.0]


@pytest.mark.parametrize(("fmu", "name", "value", "why"), [
    ("MRMPlant", "m1", 5.0, "m1 is a fixed parameter"),
    ("MRMPlant", "q_1", 1.0, "q_1 is an output"),
    ("RarkfEstimator", "method", 2, "method is a fixed parameter"),  # fmi2SetInteger
    ("RarkfEstimator", "robust_mode", 1, "robust_mode is an output"),
])
def test_set_after_initialization_is_refused(fmu_dir, fmu, name, value, why):
    """S3: fmi2SetReal/fmi2SetInteger of a fixed parameter or an output after initialization:
    fmi2Error, logged, the value unchanged, and the instance in the error state (doStep fails,
    after fmi2Reset it runs again)."""
    calls = INIT + [["exit"], ["get", [name]], ["set", {name: value}], ["get", [name]],
                    ["step", 0.0, 1e-3], ["terminate"], ["reset"], ["setup"], ["enter"],
                    ["exit"], ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence(_fmu(fmu_dir, fmu), calls)
    _check_host(got, [OK] * 5 + [ERROR, OK, ERROR] + [OK] * 7)
    assert got["calls"][6]["value"] == got["calls"][4]["value"] != [value]
    first = _errors(got)[0]
    assert f"refused after initialization: {why}; nothing set" in first, first
    assert len(_errors(got)) == 2, got["logs"]  # the refusal, the step in the error state


def test_a_refused_set_changes_none_of_its_values(fmu_dir):
    """S3: one fmi2SetReal of an input and a parameter is refused as a whole."""
    calls = INIT + [["exit"], ["get", ["tau_cmd_1", "m1"]],
                    ["set_many", {"tau_cmd_1": 0.5, "m1": 5.0}], ["get", ["tau_cmd_1", "m1"]],
                    ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 5 + [ERROR, OK, OK])
    assert got["calls"][6]["value"] == got["calls"][4]["value"], got["calls"]
    assert 0.5 not in got["calls"][6]["value"]
    assert "m1 is a fixed parameter" in _errors(got)[0] and "tau_cmd_1" not in _errors(got)[0]


def test_a_step_after_terminate_is_refused(fmu_dir):
    """FMI 2.0 allows no fmi2DoStep after fmi2Terminate (pythonfmu's slave would step on): the
    shim refuses it with fmi2Error; inputs may still be set, outputs read, reset works."""
    calls = INIT + [["exit"], ["step", 0.0, 1e-3], ["terminate"], ["set", {"tau_cmd_1": 0.1}],
                    ["step", 1e-3, 1e-3], ["get", ["q_1"]], ["reset"], ["setup"], ["enter"],
                    ["exit"], ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 7 + [ERROR] + [OK] * 7)
    assert _errors(got) == ["fmi2DoStep at t = 0.001 s after fmi2Terminate (fmi2Reset first)"]


def test_free_twice_and_calls_after_free_are_refused(fmu_dir):
    """C3: a second fmi2FreeInstance is a no-op, every other call after it gets fmi2Error, one
    line on stderr each; the host lives (before the shim: "double free", SIGABRT)."""
    calls = INIT + [["exit"], ["step", 0.0, 1e-3], ["free_raw"], ["free_raw"],
                    ["step", 1e-3, 1e-3], ["get", ["q_1"]], ["set", {"tau_cmd_1": 0.1}],
                    ["terminate"], ["gc"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 7 + [ERROR] * 4 + [OK])
    told = [x for x in got["stderr"].splitlines() if "not a live instance" in x]
    assert len(told) == 5 and "fmi2FreeInstance" in told[0] and "ignored" in told[0], told
    assert all(f"fmi2{f}" in x and x.endswith("fmi2Error")
               for f, x in zip(["DoStep", "GetReal", "SetReal", "Terminate"], told[1:],
                               strict=True)), told


def test_parameters_stay_settable_before_initialization_ends(fmu_dir):
    """The refusal of S3 starts at exitInitializationMode; inputs stay settable after it."""
    calls = INIT + [["set", {"m1": 1.3, "q0_1": 0.1}], ["exit"], ["get", ["m1", "q_1"]],
                    ["set", {"tau_cmd_1": 0.02}], ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 9)
    assert got["calls"][5]["value"] == [1.3, 0.1] and _errors(got) == []


# --- the hostile pass of issue 13 (D1, D4, D5, the start time) ----------------------------------


@pytest.mark.parametrize("buffer", ["1", "0"])
def test_last_successful_time_after_reset_is_the_start_time(fmu_dir, monkeypatch, buffer):
    """D1: fmi2GetRealStatus(fmi2LastSuccessfulTime) after fmi2Reset answered NaN with the
    shim's buffer and the stale pre-reset time without it. FMI 2.0: after fmi2Reset the FMU is
    as after fmi2Instantiate, no step completed: the answer is the start time (the last
    fmi2SetupExperiment's), with or without the buffer; after a step its end."""
    monkeypatch.setenv("MRM_COSIM_SHIM_BUFFER", buffer)
    calls = [["instantiate"], ["setup_at", 0.5], ["enter"], ["exit"], ["last_time"],
             ["step", 0.5, 1e-3], ["step", 0.501, 1e-3], ["last_time"], ["reset"],
             ["last_time"], ["setup_at", 0.5], ["enter"], ["exit"], ["step", 0.5, 1e-3],
             ["last_time"], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "RarkfEstimator"), calls)
    _check_host(got, [OK] * len(calls))
    times = [c["value"] for c in got["calls"] if c["call"] == "last_time"]
    assert times == [0.5, pytest.approx(0.502, abs=1e-12), 0.5,
                     pytest.approx(0.501, abs=1e-12)], times


@pytest.mark.parametrize(("fmu", "name", "value"), [
    ("MRMPlant", "q_1", 1.0), ("DecentralizedController", "tau_cmd", 2.0),
    ("RarkfEstimator", "robust_mode", 1)])
def test_an_output_set_before_initialization_is_refused(fmu_dir, fmu, name, value):
    """D4: the plant took fmi2SetReal of an output before initialization and dropped the value
    (fmi2OK). An output is the FMU's to compute: the set is refused with fmi2Error and a log
    line, the value unchanged, in every state (here: instantiated and initialization mode)."""
    calls = [["instantiate"], ["get", [name]], ["set", {name: value}], ["get", [name]],
             ["reset"], ["setup"], ["enter"], ["set", {name: value}], ["free"]]
    got = run_sequence(_fmu(fmu_dir, fmu), calls)
    _check_host(got, [OK, OK, ERROR, OK, OK, OK, OK, ERROR, OK])
    assert got["calls"][3]["value"] == got["calls"][1]["value"] != [value]
    errors = _errors(got)
    assert errors[0].endswith(f"refused before fmi2EnterInitializationMode: {name} is an "
                              "output; nothing set"), errors
    assert errors[1].endswith(f"refused in initialization mode: {name} is an output; nothing "
                              "set"), errors


@pytest.mark.parametrize(("t", "when"), [(0.5, "ahead"), (0.0, "repeated")])
def test_a_step_not_at_the_fmus_time_is_refused(fmu_dir, t, when):
    """D5: fmi2DoStep did not check currentCommunicationPoint. A step that does not start at
    the end of the last one (ahead of it, or the same step again) is refused with fmi2Error
    and a log line naming both times; nothing is computed, the error state follows."""
    calls = INIT + [["exit"], ["step", 0.0, 1e-3], ["get", ["q_1"]], ["step", t, 1e-3],
                    ["get", ["q_1"]], ["step", 1e-3, 1e-3], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 6 + [ERROR, OK, ERROR, OK])
    assert got["calls"][7]["value"] == got["calls"][5]["value"], when
    first = _errors(got)[0]
    assert first.startswith(f"fmi2DoStep at t = {t:g} s refused: the FMU is at t = 0.001") \
        and first.endswith("nothing done"), first


@pytest.mark.parametrize("fmu", ["MRMPlant", "RarkfEstimator", "DecentralizedController"])
def test_a_huge_step_is_refused_at_once(fmu_dir, fmu):
    """D5: doStep(0, 1e9) ran 1e12 plant samples (the host hung). A step of more than
    MAX_SAMPLES_PER_STEP sample periods is refused with fmi2Error, naming the bound; one of
    exactly that many is run (docs/fmu_errors.md)."""
    from mrm_cosim.fmi.slave import MAX_SAMPLES_PER_STEP

    calls = INIT + [["exit"], ["step", 0.0, 1e9], ["free"]]
    got = run_sequence(_fmu(fmu_dir, fmu), calls)
    _check_host(got, [OK] * 4 + [ERROR, OK])
    assert (f"communication step 1000000000.0 s is longer than {MAX_SAMPLES_PER_STEP} sample "
            "periods of 0.001 s") in _errors(got)[0], got["logs"]
    if fmu == "RarkfEstimator":  # the bound itself is a step (100 s of estimator samples)
        got = run_sequence(_fmu(fmu_dir, fmu), INIT + [
            ["exit"], ["step", 0.0, MAX_SAMPLES_PER_STEP * 1e-3], ["last_time"], ["free"]])
        _check_host(got, [OK] * 7)
        assert got["calls"][5]["value"] == pytest.approx(MAX_SAMPLES_PER_STEP * 1e-3)


@pytest.mark.parametrize("t0", ["nan", "inf", "-inf"])
def test_a_start_time_that_is_not_finite_is_refused(fmu_dir, t0):
    """fmi2SetupExperiment with a start time that is not finite was taken (fmi2OK; the slave
    fell back to 0 or kept inf): it is refused with fmi2Error and a log line, and the instance
    is in the error state until fmi2Reset."""
    calls = [["instantiate"], ["setup_at", t0], ["enter"], ["exit"], ["step", 0.0, 1e-3],
             ["reset"], ["setup_at", 0.0], ["enter"], ["exit"], ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "DecentralizedController"), calls)
    assert got["returncode"] == 0, got
    st = [c["status"] for c in got["calls"]]
    assert st[1] == ERROR and st[4] == ERROR and st[5:] == [OK] * 6, got
    assert _errors(got)[0] == (f"fmi2SetupExperiment refused: startTime = {t0} is not a "
                               "finite number; nothing set"), got["logs"]


C4_SCRIPT = """
import gc, json, sys, fmpy
logs, raised = [], []
def logger(env, instance, status, category, message):
    logs.append([status, message.decode()])
for _ in range(int(sys.argv[2])):
    try:
        fmpy.simulate_fmu(sys.argv[1], stop_time=0.01, step_size=1e-3, start_values={"m1": -1.0},
                          logger=logger, debug_logging=True)
        raised.append(None)
    except Exception as exc:  # fmpy raises on fmi2Error
        raised.append(f"{type(exc).__name__}: {exc}")
    gc.collect()
print(json.dumps({"raised": raised, "logs": logs}), flush=True)
"""


def test_simulate_fmu_with_a_bad_parameter_repeatedly(fmu_dir):
    """C4: ``fmpy.simulate_fmu(plant, start_values={'m1': -1})``, ten times in one host: each
    run raises fmpy's FMICallException for the fmi2Error of fmi2ExitInitializationMode, with
    the parameter named in the log; the host exits normally (fmpy leaves each failed instance
    and its library loaded)."""
    got = run_isolated(C4_SCRIPT, _fmu(fmu_dir, "MRMPlant"), "10")
    assert got["raised"] == ["FMICallException: fmi2ExitInitializationMode failed with status 3 "
                             "(error)."] * 10, got
    errors = [m for s, m in got["logs"] if s == 3]
    assert len(errors) == 10, got  # one per run: fmpy stops at the failed call
    assert all("parameter m1 = -1.0" in m and "\n" not in m for m in errors), errors


def test_instantiate_free_cycles_leak_little(fmu_dir):
    """Leak: 200 instantiate/step/free cycles grow the host's Python heap by 13.8 KB per cycle
    before the fix, about 2.4 KB after (left: what pythonfmu's binary leaks itself)."""
    got = run_isolated(LEAK_SCRIPT, _fmu(fmu_dir, "MRMPlant"), "200")
    assert got["bytes_per_cycle"] < 4000, got
    assert got["sys_path_growth"] == 0, got


# --- without the shim (a build machine without a C compiler): pythonfmu's binary ------------


@pytest.fixture(scope="module")
def bare_plant(tmp_path_factory):
    from mrm_cosim.fmi.build import build_fmu

    path = build_fmu("mrm_plant.py", tmp_path_factory.mktemp("bare"), native_shim=False)
    with zipfile.ZipFile(path) as z:
        assert "binaries/linux64/MRMPlant_pythonfmu.so" not in z.namelist()
    return str(path)


def test_without_the_shim_a_nan_input_is_a_discard_and_every_later_call_works(bare_plant):
    """C1 on pythonfmu's own binary: fmi2Discard with fmi2Terminated (it has no fmi2Error),
    the error state kept by the Python slave, reset leaves it."""
    calls = INIT + [["exit"], ["set", {"tau_cmd_1": 0.01}], ["step", 0.0, 1e-3],
                    ["get", ["q_1"]], ["set", {"tau_cmd_1": "nan"}], ["step", 1e-3, 1e-3],
                    ["step", 2e-3, 1e-3], ["get", ["q_1"]], ["terminated"], ["gc"],
                    ["terminate"], ["reset"], ["setup"], ["enter"], ["exit"],
                    ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence(bare_plant, calls)
    _check_host(got, [OK] * 8 + [DISCARD, DISCARD] + [OK] * 10)
    v = got["calls"]
    assert v[6]["value"] == v[10]["value"] and v[11]["value"] is True
    errors = _errors(got)
    assert "tau_cmd" in errors[0] and "in the error state since: " + errors[0] in errors[1]


def test_without_the_shim_a_bad_parameter_and_a_refused_set_are_discards(bare_plant):
    """pythonfmu's binary: a bad parameter leaves fmi2ExitInitializationMode fmi2OK, a refused
    fmi2SetReal is fmi2OK too (the value unchanged); both put the slave in its error state, and
    the next fmi2DoStep returns fmi2Discard."""
    got = run_sequence(bare_plant, INIT + [["set", {"m1": -1.0}], ["exit"], ["step", 0.0, 1e-3],
                                           ["free"]])
    _check_host(got, [OK] * 5 + [DISCARD, OK])
    assert "parameter m1 = -1.0" in _errors(got)[0]
    got = run_sequence(bare_plant, INIT + [["exit"], ["set", {"m1": 5.0}], ["get", ["m1"]],
                                           ["step", 0.0, 1e-3], ["free"]])
    _check_host(got, [OK] * 6 + [DISCARD, OK])
    assert got["calls"][5]["value"] != [5.0]
    assert "fmi2SetReal refused after initialization: m1 is a fixed parameter" in _errors(got)[0]


GUARD_SCRIPT = """
import json, sys, fmpy
from fmpy.fmi2 import FMU2Slave
import mrm_cosim.fmi.slave as slave
path = sys.argv[1]
md = fmpy.read_model_description(path)
s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
s.instantiate()
print(json.dumps(sorted(slave._EXIT_GUARDED)), flush=True)
s.freeInstance()
"""


def test_exit_guard_only_where_pythonfmus_binary_is_loaded_alone(fmu_dir, bare_plant):
    """pythonfmu's double release of its interpreter state at exit (docs/native_hosts.md): the
    shim guards it in C; without the shim the slave registers the same release with Python's
    atexit (``slave.guard_exit``), for pythonfmu's binary, not for the shim's library."""
    import json
    import subprocess
    import sys

    def guarded(path):
        r = subprocess.run([sys.executable, "-c", GUARD_SCRIPT, str(path)], capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        return json.loads(r.stdout.splitlines()[-1])

    assert guarded(_fmu(fmu_dir, "MRMPlant")) == []
    g = guarded(bare_plant)
    assert len(g) == 1 and g[0].endswith("binaries/linux64/MRMPlant.so"), g


def test_without_the_shim_the_time_the_bound_and_outputs_are_checked_too(bare_plant):
    """The slave's own checks (pythonfmu's binary alone): a step not at the FMU's time, a step
    beyond the bound, an output set before initialization and a start time that is not finite
    are logged as errors (fmi2Discard at the step; pythonfmu has no fmi2Error)."""
    got = run_sequence(bare_plant, INIT + [["exit"], ["step", 0.0, 1e-3], ["step", 0.5, 1e-3],
                                           ["free"]])
    _check_host(got, [OK] * 5 + [DISCARD, OK])
    assert "fmi2DoStep at t = 0.5 s refused: the FMU is at t = 0.001 s" in _errors(got)[0]
    got = run_sequence(bare_plant, INIT + [["exit"], ["step", 0.0, 1e9], ["free"]])
    _check_host(got, [OK] * 4 + [DISCARD, OK])
    assert "is longer than 100000 sample periods" in _errors(got)[0]
    got = run_sequence(bare_plant, [["instantiate"], ["set", {"q_1": 1.0}], ["get", ["q_1"]],
                                    ["setup_at", "nan"], ["free"]])
    assert got["returncode"] == 0 and got["calls"][2]["value"] != [1.0], got
    assert [m for m in _errors(got)] == [
        "fmi2SetReal refused before initialization: q_1 is an output",
        "fmi2SetupExperiment refused: startTime = nan is not a finite number; nothing set"]
