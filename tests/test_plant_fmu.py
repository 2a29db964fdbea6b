"""The MRMPlant FMU: validation, equality with the in-process core, errors, other hosts."""


import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from fmu_helpers import assert_bad_parameter_reported, run_isolated

from mrm_cosim.plant.stepper import PlantStepper
from mrm_cosim.ports import PLANT_OUTPUTS


@pytest.fixture(scope="module")
def plant_fmu(fmu_dir):
    return str(fmu_dir / "MRMPlant.fmu")


def test_validates_with_zero_problems(plant_fmu):
    assert validate_fmu(plant_fmu) == []


def test_declares_ports_and_every_parameter(plant_fmu):
    md = fmpy.read_model_description(plant_fmu)
    names = {v.name: v for v in md.modelVariables}
    for p in PlantStepper.ports():
        assert p.name in names, p.name
        assert names[p.name].causality == p.causality
    assert names["q_1"].unit == "rad" and names["tau_f_2"].unit == "N.m"
    from mrm_cosim.plant.dynamics import N_COARSE, N_SUB

    assert int(names["n_sub"].start) == N_SUB and int(names["n_coarse"].start) == N_COARSE


def test_get_real_serves_outputs_and_parameters(plant_fmu):
    """The adapter's fast output path, and pythonfmu's for everything else, in one call."""
    s, vr = _slave(plant_fmu, "mixed", {"q0_1": 0.2})
    try:
        got = s.getReal([vr["q_1"], vr["k_f0"], vr["tau_f_2"], vr["q0_1"], vr["q_1"]])
        assert got[0] == got[4] == 0.2 and got[1] == 2500.0 and got[3] == 0.2
        s.setReal([vr["tau_cmd_1"], vr["tau_cmd_2"]], [0.01, -0.02])
        assert s.getReal([vr["tau_cmd_1"], vr["tau_cmd_2"]]) == [0.01, -0.02]
    finally:
        s.terminate()
        s.freeInstance()


def _slave(path, name, start=None):
    md = fmpy.read_model_description(path)
    d = fmpy.extract(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    for k, v in (start or {}).items():
        if k in ("seed", "n_sub"):
            s.setInteger([vr[k]], [int(v)])
        else:
            s.setReal([vr[k]], [float(v)])
    s.exitInitializationMode()
    return s, vr


def test_fmu_equals_core_driven_by_the_reference_file(plant_fmu, reference):
    d = reference
    start = {"q0_1": d["q_1"][100], "q0_2": d["q_2"][100], "q_dot0_1": d["q_dot_1"][100],
             "q_dot0_2": d["q_dot_2"][100], "theta0_1": d["theta_1"][100],
             "theta0_2": d["theta_2"][100], "theta_dot0_1": d["theta_dot_1"][100],
             "theta_dot0_2": d["theta_dot_2"][100]}
    s, vr = _slave(plant_fmu, "a", start)
    core = PlantStepper.from_values(start)
    outs = [p.name for p in PLANT_OUTPUTS]
    worst = 0.0
    for k in range(100, 400):
        c1, c2 = d["tau_cmd_1"][k], d["tau_cmd_2"][k]
        s.setReal([vr["tau_cmd_1"], vr["tau_cmd_2"]], [c1, c2])
        s.doStep(currentCommunicationPoint=(k - 100) * 1e-3, communicationStepSize=1e-3)
        assert core.advance(c1, c2, (k - 100) * 1e-3, 1e-3) is None
        got = s.getReal([vr[n] for n in outs])
        want = core.outputs()
        worst = max(worst, max(abs(g - want[n]) for g, n in zip(got, outs, strict=True)))
    assert worst <= 1e-12
    # and the true link angle follows the independent implementation
    assert abs(got[outs.index("q_1")] - d["q_1"][400]) < 2e-5
    s.terminate()
    s.freeInstance()


def test_two_instances_keep_their_own_state(plant_fmu):
    a, vr = _slave(plant_fmu, "a")
    b, _ = _slave(plant_fmu, "b", {"q0_1": 0.2, "theta0_1": 20.0})
    for k in range(50):
        a.setReal([vr["tau_cmd_1"]], [0.05])
        a.doStep(k * 1e-3, 1e-3)
        b.doStep(k * 1e-3, 1e-3)
    qa, qb = a.getReal([vr["q_1"]])[0], b.getReal([vr["q_1"]])[0]
    assert qa > 0 and abs(qb - 0.2) < 0.05 and qa != qb
    for s in (a, b):
        s.terminate()
        s.freeInstance()


def test_simulate_fmu_with_measurement_columns_as_input(plant_fmu, reference):
    d = reference
    n = 200
    inp = np.zeros(n, dtype=[("time", float), ("tau_cmd_1", float), ("tau_cmd_2", float)])
    inp["time"], inp["tau_cmd_1"], inp["tau_cmd_2"] = d["time"][:n], d["tau_cmd_1"][:n], \
        d["tau_cmd_2"][:n]
    r = fmpy.simulate_fmu(plant_fmu, stop_time=0.15, step_size=1e-3, output_interval=1e-3,
                          input=inp, output=["q_1", "tau_f_1"])
    # fmpy holds the input of row k over [t_k, t_k+1) as the file's timing asks
    assert np.abs(r["q_1"] - d["q_1"][: len(r)]).max() < 1e-5


@pytest.mark.parametrize(("name", "value"), [("k_f0", "-5.0"), ("gamma", "0.0"),
                                             ("b", "nan")])
def test_bad_parameter_gives_error_status_naming_it(plant_fmu, name, value):
    assert_bad_parameter_reported(plant_fmu, name, value)


DIVERGE_SCRIPT = """
import json, math, sys, fmpy
from fmpy.fmi2 import FMU2Slave
path = sys.argv[1]
md = fmpy.read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="div")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
for k, v in {"k_f0": 1e16, "k_w0": 1e13, "theta0_1": 0.5, "theta_dot0_1": 100.0}.items():
    s.setReal([vr[k]], [v])
s.setInteger([vr["n_sub"]], [1])
s.exitInitializationMode()
last, err = None, None
try:
    for k in range(500):
        s.doStep(k * 1e-3, 1e-3)
        last = s.getReal([vr["q_1"], vr["tau_f_1"]])
except Exception as e:
    err = str(e)
print(json.dumps({"err": err, "last": last, "finite": all(map(math.isfinite, last or []))}),
      flush=True)
"""


def test_diverging_step_is_an_error_not_nan(plant_fmu):
    got = run_isolated(DIVERGE_SCRIPT, plant_fmu)
    assert got["err"] and "fmi2DoStep failed with status 3 (error)" in got["err"], got
    assert got["finite"]


LIBCOSIM_SCRIPT = """
import gc, sys, json
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave
log_output_level(CosimLogLevel.ERROR)
ex = CosimExecution.from_step_size(step_size=1_000_000)
idx = ex.add_local_slave(CosimLocalSlave(fmu_path=sys.argv[1], instance_name="plant"))
vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
obs = CosimObserver.create_last_value()
ex.add_observer(obs)
ex.real_initial_value(idx, vr["tau_cmd_1"], 0.04)
ok = ex.simulate_until(target_time=100_000_000)
q1 = obs.last_real_values(idx, [vr["q_1"]])[0]
print(json.dumps({"ok": bool(ok), "q_1": q1}), flush=True)
del ex
gc.collect()
"""


def test_loads_and_steps_in_libcosim(plant_fmu):
    """libcosim (a native FMI host) runs the FMU in its own process, as a user would."""
    got = run_isolated(LIBCOSIM_SCRIPT, plant_fmu)
    assert got["ok"]
    core = PlantStepper.from_values({})
    for k in range(100):
        core.advance(0.04, 0.0, k * 1e-3, 1e-3)
    assert got["q_1"] == pytest.approx(core.outputs()["q_1"], abs=1e-12)


def test_clock_starts_at_the_experiment_start_time(plant_fmu):
    """fmi2SetupExperiment's start time is the model's time: a window started at t0 with the
    time-dependent friction_drift effect on is the in-process core started at t0 (a harness
    that restarts the plant from a true state mid-run), not the run from 0."""
    start = {"drift_a_1": 0.8, "drift_tau_1": 0.3, "q0_1": 0.2, "theta0_1": 20.0}
    t0, k = 0.4, 60
    r = fmpy.simulate_fmu(plant_fmu, start_time=t0, stop_time=t0 + k * 1e-3, step_size=1e-3,
                          output_interval=1e-3, start_values=start, output=["q_1"])
    values = {"drift_a_1": 0.8, "drift_tau_1": 0.3, "q0_1": 0.2, "theta0_1": 20.0}

    def run(t_start):
        core = PlantStepper.from_values(values, t_start)
        q = []
        for i in range(k):
            assert core.advance(0.0, 0.0, t_start + i * 1e-3, 1e-3) is None
            q.append(core.outputs()["q_1"])
        return np.array(q)

    at_t0, at_zero = run(t0), run(0.0)
    assert np.abs(r["q_1"][1:k + 1] - at_t0).max() < 1e-12
    # the drift differs between t = 0 and t0, so the two runs must part
    assert np.abs(at_t0 - at_zero).max() > 1e-6
