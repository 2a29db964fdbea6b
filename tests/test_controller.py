"""Controller (docs/model.md section 7), trajectory and closed loop: fast checks (< 60 s)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmu_helpers import assert_bad_parameter_reported

from mrm_cosim.controller import (
    FEEDBACK_MOTOR,
    KIND_PD,
    ControllerParams,
    JointController,
    phi,
    ultimate_bound,
)
from mrm_cosim.monolithic import run_closed_loop, tracking_errors
from mrm_cosim.params import ArmParams, ParameterError
from mrm_cosim.plant.compliance import phi as phi_plant
from mrm_cosim.trajectory import SinusoidTrajectory, TrajectoryParams

ARM = ArmParams()


@pytest.fixture(scope="module")
def robust_run():
    return run_closed_loop(4.0, estimator_method=4)


@pytest.fixture(scope="module")
def pd_run():
    return run_closed_loop(4.0, estimator_method=4, controller_kind="pd")


def test_closed_loop_tracks(robust_run):
    """Robust law, RARKF torque, reference plant: true link error < 5e-4 rad after 2 s."""
    assert not bool(robust_run["diverged"])
    e = tracking_errors(robust_run, 2.0)
    assert e["max_1"] < 5e-4 and e["max_2"] < 5e-4, e


def test_pd_baseline_is_worse(robust_run, pd_run):
    er, ep = tracking_errors(robust_run), tracking_errors(pd_run)
    for i in (1, 2):
        assert ep[f"rms_{i}"] > 5 * er[f"rms_{i}"], (er, ep)


def test_r_within_ultimate_bound(robust_run):
    """``|r|`` after the transient stays within the bound of paper (51) (see
    :func:`ultimate_bound` for the derivation) with the uncovered uncertainty

        delta0 = 0.3 Nm / gamma + I_m gamma A_ke (2 gamma q_dot_max)^2,

    the paper's torque-estimate error bound (+-0.3 Nm, its Figs. 3-6) seen at the motor, plus
    the acceleration of the kinematic error at the largest motor speed (``q_dot_max = 0.5 rad *
    2 pi * 0.5 Hz``), which the motor-angle feedback does not see as a torque.
    """
    q_dot_max = 0.5 * 2 * math.pi * 0.5
    delta0 = 0.3 / ARM.gamma + ARM.I_m * ARM.gamma * ARM.A_ke * (2 * ARM.gamma * q_dot_max) ** 2
    m = robust_run["time"] >= 2.0
    for i in (1, 2):
        bound = ultimate_bound(ControllerParams(joint=i), delta0)
        assert np.max(np.abs(robust_run[f"r_{i}"][m])) < bound


def test_one_sample_delay_stable():
    res = run_closed_loop(3.0, estimator_method=4, delay_samples=1)
    e = tracking_errors(res, 2.0)
    assert e["max_1"] < 5e-4 and e["max_2"] < 5e-4, e


def test_phi_is_the_plants():
    """The corrected feedback's torsion is the plant's compliance map, one definition (the
    controller kept a copy of it before its law was compiled)."""
    assert phi is phi_plant


def test_pd_law_and_clip():
    p = ControllerParams(kind=KIND_PD, feedback=FEEDBACK_MOTOR, joint=1)
    c = JointController(p)
    u = c.step(100 * 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0)  # first sample: speed 0, e = 1e-3
    j = p.I_m * p.gamma
    assert u == pytest.approx(-(j * p.lam**2 + p.lam * p.k_r) * 1e-3, rel=1e-12)
    assert c.step(1e4, 0.0, 0.0, 0.0, 0.0, 0.0) == -p.tau_max


def test_trajectory_derivatives():
    tr = SinusoidTrajectory(
        TrajectoryParams(amp_1_2=0.1, freq_1_2=1.3, phase_1_2=0.4, phase_2_1=1.0, offset_2=0.2)
    )
    for i in (1, 2):
        assert tr.joint(i, 0.0) == (0.0, 0.0, 0.0)
        for t in (0.3, 0.77, 1.0, 2.5, 7.1):
            d = 1e-6
            qm, vm, _ = tr.joint(i, t - d)
            qp, vp, _ = tr.joint(i, t + d)
            _, v, a = tr.joint(i, t)
            assert (qp - qm) / (2 * d) == pytest.approx(v, abs=1e-7)
            assert (vp - vm) / (2 * d) == pytest.approx(a, rel=1e-6, abs=1e-5)
    assert tr.joint(1, 2.0)[0] == pytest.approx(
        0.5 * math.sin(2 * math.pi) + 0.1 * math.sin(2 * math.pi * 1.3 * 2.0 + 0.4)
    )


@pytest.mark.parametrize(
    "field, value",
    [
        ("lam", -1.0),
        ("k_r", math.nan),
        ("kind", 2),
        ("feedback", 1.5),
        ("f_v", 600.0),
        ("f_tau_ff", 500.0),
        ("f_tau_ff", -1.0),
        ("joint", 0),
    ],
)
def test_bad_controller_params(field, value):
    with pytest.raises(ParameterError, match=field):
        ControllerParams(**{field: value}).validate()


def test_feed_forward_pole_may_be_off():
    assert ControllerParams(f_tau_ff=0.0).validate().f_tau_ff == 0.0


def test_bad_trajectory_params():
    with pytest.raises(ParameterError, match="freq_2_1"):
        TrajectoryParams(freq_2_1=-1.0).validate()
    with pytest.raises(ParameterError, match="t_ramp"):
        TrajectoryParams.from_values({"t_ramp": -0.5})
    with pytest.raises(ParameterError, match="bogus"):
        ControllerParams.from_values({"bogus": 1.0})


def _fmu(fmu_dir, name):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    path = str(fmu_dir / f"{name}.fmu")
    md = read_model_description(path)
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(path),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="x",
    )
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return path, md, fmu, vr


@pytest.mark.parametrize("name", ["DecentralizedController", "TrajectoryGenerator"])
def test_fmu_validates(fmu_dir, name):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []


def test_controller_fmu_equals_core(fmu_dir):
    _, _, fmu, vr = _fmu(fmu_dir, "DecentralizedController")
    core = JointController(ControllerParams(joint=2, k_p=0.003, rho_p2=0.001))
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setInteger([vr["joint"]], [2])
    fmu.setReal([vr["k_p"], vr["rho_p2"]], [0.003, 0.001])
    fmu.exitInitializationMode()
    rng = np.random.default_rng(1)
    h = 1e-3
    names = ["theta_meas", "q_meas", "tau_hat", "q_d", "q_d_dot", "q_d_ddot"]
    worst = 0.0
    for k in range(300):
        t = k * h
        u = [
            100 * 0.3 * math.sin(3 * t) + 1e-3 * rng.standard_normal(),
            0.3 * math.sin(3 * t),
            0.5 * math.cos(2 * t),
            0.3 * math.sin(3 * t + 0.01),
            0.9 * math.cos(3 * t),
            -2.7 * math.sin(3 * t),
        ]
        fmu.setReal([vr[n] for n in names], u)
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        out = fmu.getReal([vr["tau_cmd"]])[0]
        worst = max(worst, abs(out - core.step(*u)))
    fmu.terminate()
    fmu.freeInstance()
    assert worst <= 1e-12


def test_trajectory_fmu_equals_core(fmu_dir):
    _, _, fmu, vr = _fmu(fmu_dir, "TrajectoryGenerator")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["freq_1_1"]], [0.7])
    fmu.exitInitializationMode()
    tr = SinusoidTrajectory(TrajectoryParams(freq_1_1=0.7))
    outs = [f"{s}_{i}" for i in (1, 2) for s in ("q_d", "q_d_dot", "q_d_ddot")]
    for k in range(200):
        fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        got = fmu.getReal([vr[n] for n in outs])
        want = [x for i in (1, 2) for x in tr.joint(i, (k + 1) * 0.01)]
        assert np.max(np.abs(np.array(got) - want)) <= 1e-12
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.parametrize(
    ("fmu", "name", "value"),
    [
        ("DecentralizedController", "lam", "-3"),
        ("DecentralizedController", "f_v", "900"),
        ("TrajectoryGenerator", "freq_1_1", "-1"),
    ],
)
def test_fmu_bad_param_gives_error_naming_it(fmu_dir, fmu, name, value):
    assert_bad_parameter_reported(str(fmu_dir / f"{fmu}.fmu"), name, value)
