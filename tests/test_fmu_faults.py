"""Host faults of issue 11: an FMU that fails never crashes its host (docs/fmu_errors.md).

Each case runs its exact FMI call sequence in its own process (``fmu_helpers.run_sequence``) and
checks every status, the log line, and that the host exits normally (no signal). Before the
fixes these hosts died of SIGSEGV (C1, C2), or the calls were accepted (S3).
"""

import math

import pytest
from fmu_helpers import LEAK_SCRIPT, run_isolated, run_sequence

INIT = [["instantiate"], ["setup"], ["enter"]]
OK, DISCARD = 0, 2


def _fmu(fmu_dir, name):
    return str(fmu_dir / f"{name}.fmu")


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
    _check_host(got, [OK] * 9 + [DISCARD, DISCARD, OK, OK, OK, DISCARD] + [OK] * 10)
    v = got["calls"]
    before, after = v[7]["value"], v[11]["value"]
    assert after == before and all(math.isfinite(x) for x in after)  # the last finite outputs
    assert v[12]["value"] is True  # fmi2Terminated: the FMU asks the host to stop
    assert v[16]["value"] == before
    errors = _errors(got)
    assert word in errors[0], errors
    assert len(errors) == 3 and all(errors[0] in m for m in errors[1:]), errors


def test_estimator_bad_method_is_named_and_nothing_crashes(fmu_dir):
    """C1: method = 99 fails at the end of initialization, every step after it too."""
    calls = INIT + [["set", {"method": 99}], ["exit"], ["step", 0.0, 1e-3],
                    ["step", 1e-3, 1e-3], ["get", ["tau_hat"]], ["set", {"q_meas": 0.1}],
                    ["terminated"], ["gc"], ["terminate"], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "RarkfEstimator"), calls)
    _check_host(got, [OK] * 5 + [DISCARD, DISCARD] + [OK] * 6)
    assert got["calls"][9]["value"] is True
    assert "parameter method" in _errors(got)[0], got["logs"]


def test_massless_arm_is_refused_naming_the_parameters(fmu_dir):
    """C2: m1 = I1 = m2 = I2 = m_a2 = 1e-300: the log of exitInitializationMode names them;
    doStep fails, getReal and free work."""
    tiny = {k: 1e-300 for k in ("m1", "I1", "m2", "I2", "m_a2")}
    calls = INIT + [["set", tiny], ["exit"], ["step", 0.0, 1e-3], ["get", ["q_1"]],
                    ["step", 1e-3, 1e-3], ["gc"], ["get", ["q_1"]], ["terminate"], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 5 + [DISCARD, OK, DISCARD] + [OK] * 4)
    first = _errors(got)[0]
    assert "m2" in first and "I2" in first and "inertia" in first, first
    assert got["calls"][6]["value"] == [0.0]


@pytest.mark.parametrize(("name", "value", "why"), [("m1", 5.0, "m1 is a fixed parameter"),
                                                    ("q_1", 1.0, "q_1 is an output")])
def test_set_after_initialization_is_refused(fmu_dir, name, value, why):
    """S3: setReal of a fixed parameter or an output after initialization: refused, logged at
    fmi2Error, the value unchanged, and the instance in the error state (doStep fails)."""
    calls = INIT + [["exit"], ["get", [name]], ["set", {name: value}], ["get", [name]],
                    ["step", 0.0, 1e-3], ["terminate"], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 7 + [DISCARD, OK, OK])
    assert got["calls"][6]["value"] == got["calls"][4]["value"] != [value]
    first = _errors(got)[0]
    assert "refused" in first and why in first, first


def test_parameters_stay_settable_before_initialization_ends(fmu_dir):
    """The refusal of S3 starts at exitInitializationMode; inputs stay settable after it."""
    calls = INIT + [["set", {"m1": 1.3, "q0_1": 0.1}], ["exit"], ["get", ["m1", "q_1"]],
                    ["set", {"tau_cmd_1": 0.02}], ["step", 0.0, 1e-3], ["free"]]
    got = run_sequence(_fmu(fmu_dir, "MRMPlant"), calls)
    _check_host(got, [OK] * 9)
    assert got["calls"][5]["value"] == [1.3, 0.1] and _errors(got) == []


C4_SCRIPT = """
import gc, json, sys, fmpy
logs = []
def logger(env, instance, status, category, message):
    logs.append([status, message.decode()])
for _ in range(int(sys.argv[2])):
    r = fmpy.simulate_fmu(sys.argv[1], stop_time=0.01, step_size=1e-3, start_values={"m1": -1.0},
                          logger=logger, debug_logging=True)
    gc.collect()
print(json.dumps({"rows": len(r), "logs": logs}), flush=True)
"""


def test_simulate_fmu_with_a_bad_parameter_repeatedly(fmu_dir):
    """C4: ``fmpy.simulate_fmu(plant, start_values={'m1': -1})``, ten times in one host: each
    run stops at t = 0 with the parameter named; the host exits normally."""
    got = run_isolated(C4_SCRIPT, _fmu(fmu_dir, "MRMPlant"), "10")
    errors = [m for s, m in got["logs"] if s == 3]
    assert got["rows"] <= 2 and len(errors) == 20, got  # at initialization, at the first step
    assert all("parameter m1 = -1.0" in m and "\n" not in m for m in errors), errors


def test_instantiate_free_cycles_leak_little(fmu_dir):
    """Leak: 200 instantiate/step/free cycles grow the host's Python heap by 13.8 KB per cycle
    before the fix, about 2.4 KB after (left: what pythonfmu's binary leaks itself)."""
    got = run_isolated(LEAK_SCRIPT, _fmu(fmu_dir, "MRMPlant"), "200")
    assert got["bytes_per_cycle"] < 4000, got
    assert got["sys_path_growth"] == 0, got
