"""The plant core against docs/model.md sections 2-5 and the reference experiment."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mrm_cosim.params import ArmParams, Effects, ParameterError, pack
from mrm_cosim.plant import Plant, initial_state, simulate_open_loop
from mrm_cosim.plant.compliance import phi, spring_energy
from mrm_cosim.plant.dynamics import link_terms, rhs, rk4_step, transmission

ARM = ArmParams()
NO_FRICTION = ARM.replace(f_c=0.0, f_s=0.0, b=0.0)


def energy(x: np.ndarray, arm: ArmParams) -> float:
    """T + V_gravity + U_1 + U_2 of docs/model.md section 4."""
    p = pack(arm)
    m11, m12, m22, *_ = link_terms(x[1], x[4], x[5], x[0], p)
    qd = x[4:6]
    t_link = 0.5 * (m11 * qd[0] ** 2 + 2 * m12 * qd[0] * qd[1] + m22 * qd[1] ** 2)
    t_mot = 0.5 * arm.I_m * x[6] ** 2 + 0.5 * arm.I_m * (x[7] + x[4]) ** 2
    s2 = arm.m2 * arm.lc2 + arm.m_p * arm.l2
    mu1 = arm.m1 * arm.lc1 + (arm.m_a2 + arm.m2 + arm.m_p) * arm.l1
    v = arm.g * (mu1 * (1 - math.cos(x[0])) + s2 * (1 - math.cos(x[0] + x[1])))
    u = sum(spring_energy(transmission(x, p, j)[0], arm.gamma, arm.k_f0, arm.c_f, arm.k_w0,
                          arm.c_w) for j in range(2))
    return t_link + t_mot + v + u


def moving_state() -> np.ndarray:
    return initial_state(q0=(0.4, -0.6), q_dot0=(0.8, -1.1),
                         theta0=(40.0 + 0.05, -60.0 - 0.04), theta_dot0=(85.0, -100.0))


def test_energy_conserved_without_friction_and_torque():
    p = pack(NO_FRICTION)
    x = moving_state()
    e0 = energy(x, NO_FRICTION)
    hint = np.zeros(2)
    drift = 0.0
    for k in range(2000):  # 2 s at the plant's own step
        rk4_step(k * 1e-3, x, np.zeros(2), p, 1e-3, 10, hint)
        drift = max(drift, abs(energy(x, NO_FRICTION) - e0) / e0)
    assert drift < 1e-8, drift


def _equilibrium(q: np.ndarray, arm: ArmParams):
    """Motor angles and torques that hold the arm still at q (docs/model.md section 4)."""
    p = pack(arm)
    *_, g1, g2 = link_terms(q[1], 0.0, 0.0, q[0], p)
    tau_f = np.array([g1, g2])
    theta = arm.gamma * q
    for _ in range(50):  # e_ke(theta) enters the torsion: fixed point on theta
        e = arm.A_ke * np.sin(2 * theta + arm.phi_ke)
        d = np.array([phi(t, arm.gamma, arm.k_f0, arm.c_f, arm.k_w0, arm.c_w) for t in tau_f])
        theta = arm.gamma * (q + d - e)
    de = 2 * arm.A_ke * np.cos(2 * theta + arm.phi_ke)
    return theta, tau_f * (1 / arm.gamma + de), tau_f


def test_static_equilibrium_under_gravity():
    q = np.array([0.7, -0.4])
    theta, tau_m, tau_f = _equilibrium(q, ARM)
    pl = Plant(x0=initial_state(q0=q, theta0=theta))
    np.testing.assert_allclose(pl.tau_f(), tau_f, rtol=1e-10)
    for _ in range(500):
        pl.step(tau_m)
    np.testing.assert_allclose(pl.x[0:2], q, atol=1e-10)
    np.testing.assert_allclose(pl.x[4:8], 0.0, atol=1e-8)


def test_hanging_at_rest_stays_at_rest():
    out = simulate_open_loop(np.zeros((200, 2)))
    assert np.abs(out["state"]).max() == 0.0


def test_rk4_convergence_order_against_solve_ivp():
    p = pack(ARM)
    x0 = moving_state()
    tm = np.array([0.03, -0.02])

    def f(t, x):
        dx = np.empty(10)
        rhs(t, x, tm, p, dx, np.zeros(2))
        return dx

    h = 0.004
    ref = solve_ivp(f, (0, h), x0, method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    errs = []
    for n in (4, 8, 16, 32):
        x = x0.copy()
        rk4_step(0.0, x, tm, p, h, n, np.zeros(2))
        errs.append(np.abs(x[:8] - ref[:8]).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # the first halving is still pre-asymptotic at 1 ms sub-steps
    assert np.all(orders[1:] > 3.7) and np.all(orders[1:] < 4.5), (errs, orders)


def _swing_torque(t: np.ndarray) -> np.ndarray:
    """The open-loop torque of ``benchmarks/plant_speed.py`` (the convergence study's swing)."""
    return np.column_stack([0.03 * np.sin(np.pi * t) + 0.02 * np.sin(7.1 * t),
                            0.01 * np.sin(1.4 * np.pi * t)])


def test_50ms_windows_of_a_ringing_open_loop_swing():
    """Open-loop sinusoidal torque rings joint 1 up to 14 Nm, on the hardened flexspline beyond
    tau_L; 50 ms windows against RK4 at 40 sub-steps everywhere (converged to 1e-6 Nm) must
    stay inside the acceptance bounds (2e-6 rad, 5e-3 Nm). Before the stiffness floor of
    ``dynamics.stiff_substeps`` the window at 13.774 s missed by 5.6e-3 Nm."""
    from mrm_cosim.plant.dynamics import simulate

    t = np.arange(13830) * 1e-3
    tau = _swing_torque(t)
    p = pack(ARM, Effects())
    x0 = initial_state(gamma=ARM.gamma)
    xs, tf, done = simulate(x0, 0.0, tau, p, 40, 0)
    assert done == len(tau)
    for k in range(13774 - 6 * 97, 13775, 97):
        xw, tw, _ = simulate(xs[k].copy(), t[k], tau[k:k + 50], p, 10, 3)
        assert np.abs(xw[:, :2] - xs[k:k + 51, :2]).max() < 2e-6
        assert np.abs(tw - tf[k:k + 51]).max() < 5e-3


@pytest.mark.parametrize("effect", [dict(fc_delta_1=0.01, fc_delta_2=0.01),
                                    dict(strib_f_1=0.02, strib_f_2=0.02, strib_v_1=0.05,
                                         strib_v_2=0.05)])
def test_50ms_windows_with_a_stiffer_friction_effect(effect):
    """More friction at zero speed is a faster pole: ``dynamics.friction_substeps`` raises the
    sub-steps with it (at the reference's 10 / 3 these windows had 1e-5 rad, 7e-3 Nm errors
    and more). Against RK4 at 80 sub-steps everywhere, within the acceptance bounds."""
    from mrm_cosim.plant.dynamics import simulate

    t = np.arange(3000) * 1e-3
    tau = _swing_torque(t)
    p = pack(ARM, Effects(**effect))
    xs, tf, done = simulate(initial_state(gamma=ARM.gamma), 0.0, tau, p, 80, 0)
    assert done == len(tau)
    for k in range(0, 2950, 97):
        xw, tw, _ = simulate(xs[k].copy(), t[k], tau[k:k + 50], p, 10, 3)
        assert np.abs(xw[:, :2] - xs[k:k + 51, :2]).max() < 2e-6
        assert np.abs(tw - tf[k:k + 51]).max() < 5e-3


@pytest.mark.parametrize("k", [0, 1234, 5000, 9731, 15555, 19900])
def test_50ms_windows_match_reference_experiment(reference, k):
    d = reference
    x0 = initial_state(q0=(d["q_1"][k], d["q_2"][k]), q_dot0=(d["q_dot_1"][k], d["q_dot_2"][k]),
                       theta0=(d["theta_1"][k], d["theta_2"][k]),
                       theta_dot0=(d["theta_dot_1"][k], d["theta_dot_2"][k]))
    tau = np.column_stack([d["tau_cmd_1"], d["tau_cmd_2"]])[k:k + 51]
    o = simulate_open_loop(tau, x0=x0, t0=d["time"][k])
    for j in (1, 2):
        assert np.abs(o[f"q_{j}"] - d[f"q_{j}"][k:k + 51]).max() < 2e-6
        assert np.abs(o[f"tau_f_{j}"] - d[f"tau_f_{j}"][k:k + 51]).max() < 5e-3


def test_first_second_from_rest_matches_reference(reference):
    d = reference
    tau = np.column_stack([d["tau_cmd_1"], d["tau_cmd_2"]])[:300]
    o = simulate_open_loop(tau, n_sub=20, n_coarse=0)  # the reference's own fixed sub-step
    for j in (1, 2):
        assert np.abs(o[f"q_{j}"] - d[f"q_{j}"][:300]).max() < 1e-7
        assert np.abs(o[f"tau_f_{j}"] - d[f"tau_f_{j}"][:300]).max() < 1e-5


def test_sensor_statistics_match_reference(reference):
    d = reference
    dm, dl = 2 * np.pi / ARM.N_m, 2 * np.pi / ARM.N_l
    for j in (1, 2):
        np.testing.assert_allclose(d[f"theta_meas_{j}"] / dm, np.round(d[f"theta_meas_{j}"] / dm),
                                   atol=1e-6)
        np.testing.assert_allclose(d[f"q_meas_{j}"] / dl, np.round(d[f"q_meas_{j}"] / dl),
                                   atol=1e-6)
        tau_c = np.clip(d[f"tau_cmd_{j}"], -ARM.tau_max, ARM.tau_max)
        noise = d[f"current_{j}"] - tau_c / ARM.K_t
        # quantization adds lsb^2/12 to the variance
        sd = math.sqrt(ARM.sigma_i**2 + ARM.lsb_i**2 / 12)
        assert noise.std() == pytest.approx(sd, rel=0.03)
        assert abs(noise.mean()) < 4 * sd / math.sqrt(noise.size)
    tau = np.column_stack([d["tau_cmd_1"], d["tau_cmd_2"]])
    ours = simulate_open_loop(tau[:5000])
    for j in (1, 2):
        tau_c = np.clip(ours[f"tau_cmd_{j}"], -ARM.tau_max, ARM.tau_max)
        assert (ours[f"current_{j}"] - tau_c / ARM.K_t).std() == pytest.approx(
            math.sqrt(ARM.sigma_i**2 + ARM.lsb_i**2 / 12), rel=0.05)


def test_same_seed_same_outputs_other_seed_differs():
    tau = 0.02 * np.sin(np.arange(600)[:, None] * np.array([0.01, 0.017]))
    a = simulate_open_loop(tau)
    b = simulate_open_loop(tau)
    c = simulate_open_loop(tau, seed=7)
    for k in ("current_1", "current_2", "theta_meas_1", "q_meas_2", "q_1"):
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["current_1"], c["current_1"])
    np.testing.assert_array_equal(a["q_1"], c["q_1"])


def test_stepping_plant_equals_batch_run():
    tau = 0.03 * np.sin(np.arange(300)[:, None] * np.array([0.02, 0.031]))
    batch = simulate_open_loop(tau)
    pl = Plant()
    cur = []
    for k in range(300):
        if k:  # fastmath contraction may round the two compiled paths 1 ulp apart
            np.testing.assert_allclose(pl.x, batch["state"][k], rtol=1e-13, atol=1e-15)
        pl.step(tau[k])
        cur.append(pl.current)
    np.testing.assert_array_equal(np.array(cur)[:, 0], batch["current_1"])


def test_torque_saturates():
    a = simulate_open_loop(np.full((50, 2), 5.0))
    b = simulate_open_loop(np.full((50, 2), ARM.tau_max))
    np.testing.assert_array_equal(a["state"], b["state"])


@pytest.mark.parametrize(("field", "value", "match"), [
    ("k_f0", -1.0, "k_f0 = -1.0"), ("gamma", 0.0, "gamma = 0.0"), ("I_m", float("nan"), "I_m"),
    ("h_s", 0.0, "h_s"), ("c_w", float("inf"), "c_w"),
])
def test_bad_parameters_are_named(field, value, match):
    with pytest.raises(ParameterError, match=match):
        Plant(ARM.replace(**{field: value}))


def test_bad_effect_parameter_is_named():
    with pytest.raises(ParameterError, match="drift_a_2"):
        Plant(effects=Effects(drift_a_2=-2.0))


def test_divergence_is_reported_not_nan():
    from mrm_cosim.plant import DivergenceError

    # a 1e16 Nm/rad spring puts a 1e9 rad/s mode beyond RK4's stability even at the 10000
    # sub-steps that the stiffness floor allows (dynamics.stiff_substeps)
    pl = Plant(ARM.replace(k_f0=1e16, k_w0=1e13), n_sub=1, x0=moving_state())
    with pytest.raises(DivergenceError, match="diverged"):
        for _ in range(2000):
            pl.step(np.array([0.1, -0.1]))
    assert np.all(np.isfinite(pl.x))


def test_stepper_noise_blocks_are_the_per_sample_stream():
    from mrm_cosim.plant.stepper import PlantStepper

    tau = 0.03 * np.sin(np.arange(5000)[:, None] * np.array([0.02, 0.031]))
    batch = simulate_open_loop(tau)
    st = PlantStepper.from_values({})
    cur = []
    for k in range(5000):
        st.advance(tau[k, 0], tau[k, 1], k * 1e-3, 1e-3)
        cur.append(st.outputs()["current_1"])
    np.testing.assert_array_equal(np.array(cur), batch["current_1"])
