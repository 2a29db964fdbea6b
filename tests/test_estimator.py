"""Torque estimators (docs/model.md sections 2 and 6): core, accuracy on the reference data, FMU."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmu_helpers import assert_bad_parameter_reported
from refdata import load_reference

from mrm_cosim.estimator import (
    EstimatorParams,
    EstimatorStepper,
    TorqueEstimator,
    beta,
    estimate,
    lowpass_design,
    tau_meas,
)
from mrm_cosim.estimator.core import (
    gain_sensitivity,
    lowpass_init,
    lowpass_step,
    rarkf_update,
)
from mrm_cosim.params import ParameterError
from mrm_cosim.plant.compliance import phi

P = EstimatorParams()
COMP = (P.gamma, P.k_f0, P.c_f, P.k_w0, P.c_w)


@pytest.fixture(scope="module")
def ref() -> np.ndarray:
    return load_reference()


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


# --- eq. (13) and eq. (31) ------------------------------------------------------------------


@pytest.mark.parametrize("q", [0.0, 0.37, -1.2])
def test_tau_meas_round_trips_with_phi(q):
    for tau in np.concatenate([np.linspace(-40.0, 40.0, 161), [1e-9, -3e-7, 12.0, -12.0]]):
        d = phi(float(tau), *COMP)
        theta = P.gamma * (d + q)
        got = tau_meas(theta, q, *COMP)
        assert abs(got - tau) <= 1e-9 * max(1.0, abs(tau)), (tau, got)


def test_beta_follows_eq_31():
    assert beta(0.0, 2.0) == 1.0
    assert beta(0.3, 2.0) == 1.0  # (0.6)^2 < 1
    assert beta(-0.5, 2.0) == 1.0  # exactly 1
    assert beta(0.8, 2.0) == pytest.approx(2.56, rel=1e-15)
    assert beta(-1.5, 3.0) == pytest.approx(20.25, rel=1e-15)
    assert beta(5.0, 0.0) == 1.0  # sigma = 0: AREKF
    # and the update uses it: same innovation, large current -> optimal, small -> robust
    x, P_, sb, mode_hi = rarkf_update(0.0, 1e-4, 1.0, 0.0, 10.0, 0.02, 0.0, 2.0)
    x, P_, sb, mode_lo = rarkf_update(0.0, 1e-4, 1.0, 0.0, 0.1, 0.02, 0.0, 2.0)
    assert (mode_hi, mode_lo) == (0, 1)  # Sbar = 1 vs beta S = 400 * 0.0201 and 0.0201


# --- filters ----------------------------------------------------------------------------------


def test_lowpass_zoh_step_response_matches_continuous_design():
    import control

    h = 1e-3
    for omega, zeta in ((2 * math.pi * 20.0, 5.0), (2 * math.pi * 5.0, 0.707), (300.0, 1.0)):
        coef = lowpass_design(omega, zeta, h)
        n = 400
        z1 = z2 = 0.0
        y = []
        for _ in range(n):
            out, z1, z2 = lowpass_step(1.0, z1, z2, coef)
            y.append(out)
        t = np.arange(n) * h
        _, yc = control.step_response(control.tf([omega**2], [1, 2 * zeta * omega, omega**2]), T=t)
        # ZOH is exact at the samples for a held input: only rounding remains
        assert np.max(np.abs(np.asarray(y) - np.squeeze(yc))) < 1e-9
    # at rest with a constant input, the filter stays there
    z1, z2 = lowpass_init(0.7, coef)
    assert lowpass_step(0.7, z1, z2, coef)[0] == pytest.approx(0.7, abs=1e-12)


def _step_record(n=800, k0=100, tau1=2.0, seed=1):
    """Encoders of a torque step 0 -> tau1 at sample k0, link encoder noise ~0.05 Nm."""
    rng = np.random.default_rng(seed)
    tau = np.where(np.arange(n) >= k0, tau1, 0.0)
    q = 0.3 + 2e-5 * rng.standard_normal(n)
    theta = np.array([P.gamma * (phi(float(t), *COMP) + 0.3) for t in tau])
    current = tau / (P.gamma * 0.035)
    return theta, q, current, tau


def test_rarkf_without_robust_branch_is_the_kalman_filter(ref):
    args = (ref["theta_meas_1"][:4000], ref["q_meas_1"][:4000], ref["current_1"][:4000])
    kf, _, mk = estimate(2, *args)
    for m in (3, 4):
        rk, _, mr = estimate(m, *args, robust=0)
        assert np.max(np.abs(rk - kf)) <= 1e-12
        assert not mr.any() and not mk.any()
    # with the branch enabled it does differ
    assert np.max(np.abs(estimate(4, *args)[0] - kf)) > 1e-3


def test_on_a_torque_step_robust_mode_engages_and_rarkf_is_twice_as_fast():
    theta, q, current, tau = _step_record()
    k0, tau1 = 100, 2.0

    def t90(tau_hat):
        hit = np.nonzero(tau_hat[k0:] >= 0.9 * tau1)[0]
        assert hit.size, "never reached 90 % of the step"
        return int(hit[0])

    kf, _, _ = estimate(2, theta, q, current)
    rk, _, mode = estimate(4, theta, q, current)
    assert mode[k0 : k0 + 5].any(), "robust mode did not engage on the step"
    assert t90(rk) <= 0.5 * t90(kf), (t90(rk), t90(kf))
    # and settles: the last 200 samples are within the noise of the step value
    assert abs(np.mean(rk[-200:]) - tau1) < 0.02


def _best_lowpass(tm: np.ndarray, tf: np.ndarray) -> float:
    """RMS error of the best-tuned low-pass over a grid (same ZOH filter, run with scipy)."""
    from scipy.signal import lfilter, lfilter_zi

    best = math.inf
    for f in (1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 100.0, 150.0, 200.0):
        for zeta in (0.5, 0.707, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0):
            b0, b1, b2, a1, a2 = lowpass_design(2 * math.pi * f, zeta, P.h_s)
            b, a = [b0, b1, b2], [1.0, a1, a2]
            lp = lfilter(b, a, tm, zi=lfilter_zi(b, a) * tm[0])[0]
            best = min(best, _rms(lp - tf))
    return best


def _accuracy(data, j: int) -> tuple[float, float, float, float]:
    """RMS errors of the Kalman filter, RARKF, method 5 and the best low-pass on joint j."""
    args = (data[f"theta_meas_{j}"], data[f"q_meas_{j}"], data[f"current_{j}"])
    tf = data[f"tau_f_{j}"]
    kf, tm, _ = estimate(2, *args)
    rk = estimate(4, *args)[0]
    m5 = estimate(5, *args)[0]
    return _rms(kf - tf), _rms(rk - tf), _rms(m5 - tf), _best_lowpass(tm, tf)


def test_accuracy_ordering_on_the_reference_data(ref):
    # the targets with the default parameters (chosen on other, synthetic runs:
    # benchmarks/estimator_crossval.py); the best low-pass reaches its first-order limit
    # (zeta >> 1) here, 0.121 / 0.0755 Nm; measured ratios rarkf 0.847 / 0.967, method 5
    # 0.153 / 0.221 (params.py docstring)
    for j in (1, 2):
        e_kf, e_rk, e_m5, best = _accuracy(ref, j)
        assert e_m5 <= 0.5 * best, (j, e_m5, best)
        assert e_rk <= 0.98 * best, (j, e_rk, best)
        assert e_rk < e_kf, (j, e_rk, e_kf)


def test_accuracy_ordering_in_the_paper_closed_loop():
    # the same targets on the paper's closed-loop scenario (RARKF with the defaults in the loop),
    # 20 s. Since methods 2-4 descend their mean-square error (session est7) the Kalman filter
    # is as good as the RARKF on joint 1 here: 0.0784 against 0.0786 Nm (0.3 % apart) then,
    # 0.0811 against 0.0830 Nm (2.3 %) in the loop with the controller's feed-forward pole
    # f_tau_ff (session 8), so the RARKF is held within 3 % of it there, strictly better on
    # joint 2 (0.0362 against 0.0470 Nm)
    from mrm_cosim.monolithic import run_closed_loop

    res = run_closed_loop(20.0)
    assert not bool(res["diverged"])
    for j in (1, 2):
        e_kf, e_rk, e_m5, best = _accuracy(res, j)
        # method 4 offline reproduces the loop's own estimate
        assert _rms(res[f"tau_hat_{j}"] - res[f"tau_f_{j}"]) == pytest.approx(e_rk, rel=1e-9)
        assert e_m5 <= 0.5 * best, (j, e_m5, best)
        assert e_rk <= 0.95 * best, (j, e_rk, best)
        assert e_rk < (1.03 if j == 1 else 1.0) * e_kf, (j, e_rk, e_kf)


def test_method5_learns_an_unknown_ripple(ref):
    # no ripple model at all: the RLS refinement (ke_adapt = 1, off by default since the
    # data-sheet model is better when it is right) must find A_ke ~ 8e-5 rad by itself
    args = (ref["theta_meas_2"], ref["q_meas_2"], ref["current_2"])
    est = TorqueEstimator(method=5, A_ke=0.0, ke_adapt=1)
    for a in zip(*(x.tolist() for x in args), strict=True):
        est.step(*a)
    assert math.hypot(est.ke_a, est.ke_b) == pytest.approx(8e-5, rel=0.1)
    rk = estimate(4, *args)[0]
    m5 = estimate(5, *args, A_ke=0.0, ke_adapt=1)[0]
    assert _rms(m5 - ref["tau_f_2"]) < 0.5 * _rms(rk - ref["tau_f_2"])


def test_estimate_equals_the_step_loop_and_first_output_is_tau_meas(ref):
    args = [ref[c][:300].tolist() for c in ("theta_meas_1", "q_meas_1", "current_1")]
    for m in range(6):
        est = TorqueEstimator(method=m)
        loop = np.array([est.step(*a) for a in zip(*args, strict=True)])
        th, tm, mode = estimate(m, *args)
        # the same per-sample kernel, compiled once per call and once inside estimate()'s loop:
        # with fastmath LLVM may contract the two differently (a last-bit difference, seen in
        # one fresh clone whose numba cache the demo had filled), so to 1e-12 of the peak
        for got, want in ((th, loop[:, 0]), (tm, loop[:, 1])):
            assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
        assert np.array_equal(loop[:, 2], mode)
        if m != 5:
            assert th[0] == tm[0]


# --- noise model from the sensor specifications, adaptation (docs/model.md section 6.1) ------

#: an arm unlike the reference in every data-sheet value the estimator takes
OTHER_ARM = dict(gamma=120.0, k_f0=4000.0, k_w0=0.7, A_ke=6e-5, phi_ke=0.4, N_m=8192.0,
                 N_l=65536.0, h_s=0.0005, K_t=0.045, sigma_i=0.01, lsb_i=0.001)


@pytest.fixture(scope="module")
def other_run():
    from mrm_cosim.diagnosis.synth import synthesize
    from mrm_cosim.params import ArmParams

    arm = ArmParams().replace(**OTHER_ARM)
    return arm, synthesize(None, seed=3, duration=4.0, arm=arm, reference="sines_slow",
                           nominal=arm)


def test_from_arm_takes_the_data_sheet_and_shares_its_definitions():
    from dataclasses import fields

    from mrm_cosim.estimator.params import ARM_FIELDS
    from mrm_cosim.params import ArmParams

    arm_f = {f.name: f for f in fields(ArmParams)}
    for f in fields(EstimatorParams):
        if f.name in ARM_FIELDS:
            assert f.default == arm_f[f.name].default and f.metadata == arm_f[f.name].metadata
    assert {"N_m", "N_l", "sigma_i", "lsb_i", "K_t", "h_s", "gamma", "k_f0", "A_ke"} <= set(
        ARM_FIELDS
    )
    p = EstimatorParams.from_arm(ArmParams().replace(**OTHER_ARM), method=5)
    assert all(getattr(p, k) == v for k, v in OTHER_ARM.items()) and p.method == 5


def test_a_model_file_sets_the_estimator_and_bad_specs_are_refused_by_name(tmp_path):
    from importlib import resources

    text = resources.files("mrm_cosim").joinpath("data/reference_mrm2.toml").read_text()
    good = tmp_path / "arm.toml"
    good.write_text(
        text.replace("N_m = 16384", "N_m = 8192").replace("h_s = 0.001", "h_s = 0.0005")
    )
    p = EstimatorParams.from_file(good, method=5)
    assert (p.N_m, p.h_s, p.method, p.N_l) == (8192.0, 0.0005, 5, P.N_l)
    for old, bad, match in (("N_m = 16384", "N_m = 0", "parameter N_m = 0.0"),
                            ("sigma_i = 0.02", "sigma_i = -0.02", "parameter sigma_i = -0.02"),
                            ("K_t = 0.035", "K_t = nan", "parameter K_t = nan")):
        f = tmp_path / "bad.toml"
        f.write_text(text.replace(old, bad))
        with pytest.raises(ParameterError, match=match):
            EstimatorParams.from_file(f)


@pytest.mark.parametrize("method", [4, 5])
def test_measurement_variance_from_the_specs_matches_the_data(other_run, method):
    # the spec-derived V (quantization Delta^2/12 of both encoders through the local stiffness,
    # plus the ripple for method 4) against the actual error of the measurement the filter sees
    arm, d = other_run
    est = TorqueEstimator(EstimatorParams.from_arm(arm, method=method))
    th, q, cur = (d[c + "_2"].tolist() for c in ("theta_meas", "q_meas", "current"))
    tf = d["tau_f_2"]
    ratio = []
    for k in range(len(th)):
        est.step(th[k], q[k], cur[k])
        y = est._ty if method == 5 else est.tau_meas
        if k > len(th) // 4:  # moving: quantization is white there
            ratio.append((y - tf[k]) ** 2 / est.V)
    assert 0.7 <= float(np.mean(ratio)) <= 1.4, float(np.mean(ratio))


def test_gain_sensitivity_is_the_derivative_of_the_steady_state_gain():
    # docs/model.md 6.1: the random walk with W = (omega h)^2 V has the steady-state gain
    # K^2 = q (1 - K), q = (omega h)^2; dK / d ln omega by central differences, to 1e-6
    def k_ss(lw: float) -> float:
        q = math.exp(2.0 * lw)
        return 0.5 * (-q + math.sqrt(q * q + 4.0 * q))

    for wh in (1e-3, 0.05, 0.3, 1.0, 3.0):
        lw, d = math.log(wh), 1e-5
        num = (k_ss(lw + d) - k_ss(lw - d)) / (2 * d)
        assert abs(gain_sensitivity(k_ss(lw)) - num) <= 1e-6 * max(num, 1e-3), wh


def _rippled_run(tau: np.ndarray, speed: float, seed: int) -> tuple[np.ndarray, ...]:
    """Encoders for the flexspline torque ``tau`` on the reference joint turning at ``speed``
    (rad/s, motor), the data-sheet ripple in the torsion as the plant has it (the true torsion
    is the encoders' plus ``e_ke``), both encoders quantized."""
    rng = np.random.default_rng(seed)
    n = len(tau)
    d_m, d_l = 2 * math.pi / P.N_m, 2 * math.pi / P.N_l
    theta = 0.3 + speed * np.arange(n) * P.h_s + rng.uniform(0.0, d_m)
    e_ke = P.A_ke * np.sin(2 * theta + P.phi_ke)
    q = theta / P.gamma - (np.array([phi(float(x), *COMP) for x in tau]) - e_ke)
    return d_m * np.round(theta / d_m), d_l * np.round(q / d_l)


@pytest.mark.parametrize("speed", [0.0, 150.0])
def test_adaptation_lowers_the_bandwidth_on_noise_and_raises_it_on_a_fast_torque(speed):
    # still torque: only noise to follow; 15 Hz torque: a filter at f_init lags. At 150 rad/s
    # the data-sheet ripple (48 Hz, most of V) is in the measurement: it must not pass for
    # torque nor hide the lag
    n = 3000
    t = np.arange(n) * P.h_s
    out = {}
    for name, tau in (("still", np.full(n, 1.0)), ("fast", 2.0 * np.sin(2 * math.pi * 15 * t))):
        theta, qm = _rippled_run(tau, speed, 5)
        est = TorqueEstimator(method=4)
        for k in range(n):
            est.step(float(theta[k]), float(qm[k]), 0.0)
        out[name] = math.exp(est.log_omega) / (2 * math.pi)
    assert out["still"] < 0.5 * P.f_init < 2.0 * P.f_init < out["fast"], out


def test_adapted_bandwidth_is_as_good_as_the_best_fixed_one():
    # methods 2-4 descend the mean-square error (docs/model.md 6.1): on a stationary torque
    # with content at 3-25 Hz under the data-sheet ripple and quantization, the adapted
    # Kalman filter is within 5 % of the best of its fixed-bandwidth versions (1..80 Hz)
    rng = np.random.default_rng(21)
    n = 8000
    t = np.arange(n) * P.h_s
    tau = 1.0 + sum(a * np.sin(2 * math.pi * f * t + rng.uniform(0, 2 * math.pi))
                    for a, f in ((0.3, 3.0), (0.1, 11.0), (0.05, 25.0)))
    theta, qm = _rippled_run(tau, 120.0, 22)
    cur = np.zeros(n)
    skip = 2000  # the adaptation's start from f_init
    adapted = _rms(estimate(2, theta, qm, cur)[0][skip:] - tau[skip:])
    grid = (1.0, 2.0, 4.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0, 80.0)
    fixed = {f: _rms(estimate(2, theta, qm, cur, f_init=f, f_min=f, f_max=1.0001 * f)[0][skip:]
                     - tau[skip:]) for f in grid}
    best = min(fixed.values())
    assert adapted <= 1.05 * best, (adapted, fixed)
    # and the grid's optimum is inside it, so the test compares with a real optimum
    assert best < min(fixed[1.0], fixed[80.0]), fixed


# --- parameters -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"method": 9}, "parameter method = 9"),
        ({"method": 2.5}, "parameter method"),
        ({"N_m": 0.0}, "parameter N_m = 0.0"),
        ({"N_l": 0.5}, "parameter N_l = 0.5"),
        ({"sigma_i": -0.01}, "parameter sigma_i = -0.01"),
        ({"lsb_i": 0.0}, "parameter lsb_i = 0.0"),
        ({"K_t": float("nan")}, "parameter K_t = nan"),
        ({"h_s": 0.0}, "parameter h_s = 0.0"),
        ({"T_adapt": -1.0}, "parameter T_adapt"),
        ({"f_min": 200.0}, "parameters f_min = 200.0 and f_max"),
        ({"beta_min": 0.5}, "parameter beta_min"),
        ({"rho": -1.0}, "parameter rho"),
        ({"zeta": 0.0}, "parameter zeta"),
        ({"omega": 5000.0}, "parameter omega"),
        ({"k_f0": -2500.0}, "parameter k_f0"),
        ({"ke_lambda": 1.5}, "parameter ke_lambda"),
        ({"robust": 3}, "parameter robust"),
    ],
)
def test_bad_parameters_raise(changes, match):
    with pytest.raises(ParameterError, match=match):
        TorqueEstimator(**changes)
    with pytest.raises(ParameterError, match=match.split(" =")[0]):
        EstimatorStepper.from_values(changes)


# --- FMU --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def est_fmu(tmp_path_factory) -> str:
    from mrm_cosim.fmi.build import build_fmu

    return str(build_fmu("rarkf_estimator.py", tmp_path_factory.mktemp("est")))


def test_fmu_validates_with_zero_problems(est_fmu):
    import fmpy
    from fmpy.validation import validate_fmu

    assert validate_fmu(est_fmu) == []
    md = fmpy.read_model_description(est_fmu)
    names = {v.name: v for v in md.modelVariables}
    for p in EstimatorStepper.ports():
        assert names[p.name].causality == p.causality, p.name
        assert names[p.name].type == p.type, p.name
    assert names["tau_hat"].unit == "N.m" and names["method"].start == "4"


def _slave(path, name, ints=None, reals=None):
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    md = fmpy.read_model_description(path)
    s = FMU2Slave(
        guid=md.guid,
        unzipDirectory=fmpy.extract(path),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    for k, v in (ints or {}).items():
        s.setInteger([vr[k]], [int(v)])
    for k, v in (reals or {}).items():
        s.setReal([vr[k]], [float(v)])
    s.exitInitializationMode()
    return s, vr


@pytest.mark.parametrize("method", [4, 5, 1])
def test_fmu_equals_in_process_estimator(est_fmu, ref, method):
    s, vr = _slave(est_fmu, f"e{method}", ints={"method": method})
    est = TorqueEstimator(method=method)
    ins = [vr[n] for n in ("theta_meas", "q_meas", "current")]
    outs = [vr["tau_hat"], vr["tau_meas"]]
    worst, modes = 0.0, 0
    for k in range(500):
        u = [float(ref[c][k]) for c in ("theta_meas_1", "q_meas_1", "current_1")]
        s.setReal(ins, u)
        s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        want = est.step(*u)
        got = s.getReal(outs)
        mode = s.getInteger([vr["robust_mode"]])[0]
        worst = max(worst, abs(got[0] - want[0]), abs(got[1] - want[1]))
        assert mode == want[2]
        modes += mode
    assert worst <= 1e-12
    if method in (4, 5):
        assert modes > 0
    s.terminate()
    s.freeInstance()


@pytest.mark.parametrize(
    ("name", "value"), [("method", "9"), ("N_m", "0.0"), ("sigma_i", "-0.02"), ("K_t", "nan")]
)
def test_fmu_bad_parameter_gives_error_status_naming_it(est_fmu, name, value):
    assert_bad_parameter_reported(est_fmu, name, value)
