"""Each effect of the library changes what it should and nothing else (effects.py)."""

import numpy as np
import pytest

from mrm_cosim.params import EFFECT_NAMES, ArmParams, Effects, pack
from mrm_cosim.plant import simulate_open_loop
from mrm_cosim.plant.dynamics import rhs

ARM = ArmParams()

# effect on joint 1 -> which derivative entries may change at one instant.
# x = q1 q2 th1 th2 | q1d q2d th1d th2d | z1 z2 ; derivatives 0-3 are the speeds (never change).
MOTOR1 = {6}
TRANSMISSION1 = {4, 5, 6, 7}
LINKS = {4, 5, 7}  # theta2_ddot = F4/I_m2 - q1_ddot carries the link acceleration
CASES = {
    "hysteresis": (dict(hyst_tau_1=0.5, hyst_k_1=3000.0), TRANSMISSION1 | {8}),
    "backlash": (dict(backlash_1=2e-4), TRANSMISSION1),
    "kinematic_error": (dict(ke_A_1=5e-5, ke_n_1=1.0), TRANSMISSION1),
    "stiffness": (dict(stiff_scale_1=0.8), TRANSMISSION1),
    "cogging": (dict(cog_A_1=0.003), MOTOR1),
    "stribeck": (dict(strib_f_1=0.003), MOTOR1),
    "coulomb_viscous": (dict(fc_delta_1=0.002, b_delta_1=0.002), MOTOR1),
    "position_friction": (dict(pf_A_1=0.002), MOTOR1),
    "friction_drift": (dict(drift_a_1=-0.4, drift_tau_1=5.0), MOTOR1),
    "inertia": (dict(link_inertia_scale_1=1.3), LINKS),
    "torque_constant": (dict(kt_scale_1=0.8), MOTOR1),
}


def _state():
    x = np.zeros(10)
    x[:4] = [0.3, -0.5, 30.0 + 0.3, -50.0 - 0.2]
    x[4:8] = [0.2, -0.3, 25.0, -28.0]
    return x


def _dx(effects, arm=ARM, t=3.0):
    dx = np.empty(10)
    x = _state()
    tm = np.array([0.02, -0.01]) * np.array([effects.kt_scale_1, effects.kt_scale_2])
    rhs(t, x, tm, pack(arm, effects), dx, np.zeros(2))
    return dx


def test_the_cases_are_vocabulary_effects():
    """The cases name effects of the vocabulary; every effect, these and any added later, is
    also checked generically in tests/test_effect_registry.py (it moves the plant, the chain
    alike)."""
    assert set(CASES) | {"payload"} <= set(EFFECT_NAMES)


def test_effects_off_is_reference_exactly():
    assert Effects().active() == []
    tau = 0.02 * np.sin(np.arange(400)[:, None] * np.array([0.02, 0.03]))
    a = simulate_open_loop(tau)
    b = simulate_open_loop(tau, effects=Effects(hyst_k_1=10.0, ke_n_2=5.0, cog_n_1=3.0))
    np.testing.assert_array_equal(a["state"], b["state"])


@pytest.mark.parametrize("name", sorted(CASES))
def test_effect_changes_only_its_terms(name):
    changes, expected = CASES[name]
    eff = Effects(**changes)
    assert eff.active() == [name]
    base, new = _dx(Effects()), _dx(eff)
    changed = {i for i in range(10) if new[i] != base[i]}
    if name == "hysteresis":  # the Dahl state starts at 0: only its rate moves at first
        assert changed == {8}
        x = simulate_open_loop(0.03 * np.sin(np.arange(3000)[:, None] * [0.01, 0.013]),
                               effects=eff)["state"]
        assert np.abs(x[:, 8]).max() > 0.1 and np.abs(x[:, 9]).max() == 0.0
        return
    assert changed == expected, (name, changed)


def test_payload_changes_link_dynamics_only():
    base = _dx(Effects())
    new = _dx(Effects(), ARM.replace(m_p=0.4))
    assert {i for i in range(10) if new[i] != base[i]} == LINKS


def test_backlash_dead_zone_transmits_nothing_inside():
    from mrm_cosim.plant.dynamics import transmission

    p = pack(ARM, Effects(backlash_1=2e-4, backlash_eps_1=1e-6))
    x = np.zeros(10)
    x[2] = ARM.gamma * 1e-4  # 1e-4 rad of torsion, inside the 2e-4 half-width (e_ke ~ 0)
    x[2] -= ARM.gamma * ARM.A_ke * np.sin(2 * x[2])
    assert abs(transmission(x, p, 0)[0]) < 1e-2
    x[2] = ARM.gamma * 6e-4
    tf_b = transmission(x, p, 0)[0]
    tf_0 = transmission(x, pack(ARM), 0)[0]
    assert 0.1 * tf_0 < tf_b < 0.8 * tf_0


def test_hysteresis_makes_a_loop():
    t = np.arange(4000) * 1e-3
    tau = np.column_stack([0.05 * np.sin(2 * np.pi * 0.5 * t), 0 * t])
    eff = Effects(hyst_tau_1=0.5, hyst_k_1=3000.0)
    o = simulate_open_loop(tau, effects=eff)
    z = o["state"][:, 8]
    assert z.max() > 0.3 and z.min() < -0.3
    # energy dissipated: the torque-torsion loop encloses area
    d = o["theta_1"] / ARM.gamma - o["q_1"]
    area = abs(np.trapezoid(o["tau_f_1"][2000:], d[2000:]))
    assert area > 1e-5


def test_torque_constant_keeps_current_changes_motion():
    tau = np.full((300, 2), 0.03)
    a = simulate_open_loop(tau)
    b = simulate_open_loop(tau, effects=Effects(kt_scale_1=0.7))
    np.testing.assert_array_equal(a["current_1"], b["current_1"])
    assert abs(b["q_1"][-1]) < abs(a["q_1"][-1])


def test_friction_drift_grows_with_time():
    e = Effects(drift_a_1=1.0, drift_tau_1=1.0)
    d0 = _dx(e, t=0.0)
    d1 = _dx(e, t=10.0)
    base = _dx(Effects())
    assert d0[6] == pytest.approx(base[6], rel=1e-12)
    assert d1[6] < base[6]  # friction opposes the positive motor speed, doubled at t >> tau
