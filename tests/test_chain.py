"""The N-joint planar chain (mrm_cosim/plant/chain.py): equal to today's 2-DOF plant, exact
Lagrangian terms, energy conservation, the pendulum, per-joint sub-step floors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import twodof_run

from mrm_cosim.arm import Arm, Joint, Link
from mrm_cosim.params import ArmParams
from mrm_cosim.params import pack as pack_2dof
from mrm_cosim.plant import chain
from mrm_cosim.plant import dynamics as d2
from mrm_cosim.plant.compliance import phi_inv

# modules of three sizes: the reference drive, a smaller elbow drive, a wrist drive
BIG = dict()
MID = dict(gamma=80.0, I_m=2.0e-6, k_f0=1200.0, c_f=0.4, k_w0=0.3, tau_max=0.08, K_t=0.025)
WRIST = dict(gamma=50.0, I_m=0.8e-6, k_f0=400.0, c_f=0.8, k_w0=0.2, c_w=150.0, tau_max=0.04,
             K_t=0.015)
LINKS = [Link(m=1.2, l=0.30, lc=0.15, I=0.009, m_a=0.6),
         Link(m=0.9, l=0.28, lc=0.13, I=0.006, m_a=0.45),
         Link(m=0.7, l=0.22, lc=0.10, I=0.003, m_a=0.35),
         Link(m=0.5, l=0.18, lc=0.08, I=0.0015, m_a=0.25),
         Link(m=0.35, l=0.12, lc=0.06, I=0.0006, m_a=0.2),
         Link(m=0.2, l=0.08, lc=0.04, I=0.0002, m_a=0.0)]


def _arm(sizes: list[dict], payload: float = 0.1, **joint_changes) -> Arm:
    n = len(sizes)
    links = list(LINKS[:n])
    links[-1] = links[-1].replace(m_a=0.0)
    joints = tuple(Joint(**{**s, **joint_changes}) for s in sizes)
    return Arm(joints=joints, links=tuple(links), m_p=payload).validate()


THREE = [BIG, MID, WRIST]
SIX = [BIG, BIG, MID, MID, WRIST, WRIST]


# --- today's plant --------------------------------------------------------------------------
def _chain_run(arm_p, eff, samples: int) -> np.ndarray:
    """A closed loop of ``tests/twodof_run.py`` through the chain on the 2-DOF arm."""
    arm = Arm.from_params(arm_p, eff)
    p = chain.pack(arm)
    hint, ws, tm = np.zeros(8), chain.work_space(2), np.empty(2)

    def step(t, x, tau):
        chain.motor_torque_into(tau, p, tm)
        chain.step_ws(t, x, tm, p, arm.h_s, d2.N_SUB, d2.N_COARSE, hint, ws)

    return twodof_run.closed_loop(step, np.zeros(10), 2, samples)


def _converged_run(arm_p, eff, samples: int) -> np.ndarray:
    """The same closed loop through the chain at 320 RK4 sub-steps in every sample (160 is
    within 1e-10 rad and 1e-6 rad/s of it on these runs)."""
    arm = Arm.from_params(arm_p, eff)
    p = chain.pack(arm)
    hint, ws, tm = np.zeros(8), chain.work_space(2), np.empty(2)

    def step(t, x, tau):
        chain.motor_torque_into(tau, p, tm)
        chain.step_ws(t, x, tm, p, arm.h_s, 320, 0, hint, ws)

    return twodof_run.closed_loop(step, np.zeros(10), 2, samples)


@pytest.mark.parametrize("case", ["nominal", "effects", "backlash"])
def test_reference_arm_equals_the_stored_run_of_todays_2dof_plant(case):
    """Closed-loop runs of the 2-DOF kernels, stored (tests/data/README.md) before the
    integrators gained the after-the-fact reversal check and its fast-reversal floor
    (``chain.step_ws``, ``dynamics.crossing_substeps``). Those redo samples in all three runs,
    so the runs move by the integrator's error, not by rounding: each state component is held
    to twice the stored run's own distance from the converged run (:func:`_converged_run`),
    per component, plus 1e-12 of its range. Measured (session 8, relative to the range where
    that exceeds 1; |x| peaks 0.4 rad, 40 rad, 2.6 rad/s, 260 rad/s, 0.1 N.m): the runs moved
    by up to 9.6e-7 (q), 2.4e-6 (theta), 9.9e-5 (q_dot, theta_dot) in ``nominal``, 2.4e-6,
    4.2e-6, 8.2e-4 in ``backlash``, 1.0e-7, 2.8e-7, 7.4e-6 in ``effects``; before that floor
    they were within 2e-6 (4.1e-8 measured in ``nominal``). And the moved runs are the nearer
    to the converged run on link 1, the farther on link 2 (q_1: ``nominal`` 1.95e-6 ->
    1.02e-6 rad, ``backlash`` 1.14e-6 -> 4.7e-7, ``effects`` 1.2e-7 -> 2.7e-8; q_2 5.9e-7 ->
    7.8e-7, 2.07e-6 -> 2.53e-6, 9.7e-8 -> 1.02e-7), so both are held to 1.5 times the stored
    run's distance. The chain's equality with the 2-DOF kernels as they are now is
    :func:`test_reference_arm_equals_todays_2dof_kernels` (1e-12).

    ``effects`` differs per joint in its friction, so its friction floors differ: the chain
    takes only the floors of the joints near zero speed (``chain.step_ws``), the 2-DOF plant the
    larger of both, and the two runs also differ by that; its plant terms are compared exactly
    by :func:`test_right_hand_side_with_effects_equals_todays_2dof_plant`."""
    stored = twodof_run.load()[case]
    arm_p, eff, samples = twodof_run.cases()[case]
    got = _chain_run(arm_p, eff, samples)
    fine = _converged_run(arm_p, eff, samples)
    assert got.shape == stored.shape and np.all(np.isfinite(stored))
    scale = np.maximum(np.abs(stored).max(axis=0), 1.0)
    own = np.abs(stored - fine).max(axis=0)  # the stored run's integrator error
    moved = np.abs(got - stored).max(axis=0)
    assert np.all(moved <= 2.0 * own + 1e-12 * scale), (moved, own)
    assert np.all(np.abs(got - fine).max(axis=0)[:2] <= 1.5 * own[:2]), (got - fine, own)
    if case == "effects":  # the Dahl state of joint 1 is on
        assert np.abs(stored[:, 8]).max() > 0.05


@pytest.mark.parametrize("case", ["nominal", "backlash"])
def test_reference_arm_equals_todays_2dof_kernels(case):
    """The same closed loops through the chain and through ``dynamics`` as they are now:
    equal to 1e-12 (scaled as above), sample for sample, the redone samples included. (The
    ``effects`` case differs by design, see above.)"""
    arm_p, eff, samples = twodof_run.cases()[case]
    live = twodof_run.today(arm_p, eff, samples)
    got = _chain_run(arm_p, eff, samples)
    scale = np.maximum(np.abs(live).max(axis=0), 1.0)
    assert np.all(np.abs(got - live).max(axis=0) / scale <= 1e-12)
    if case == "nominal":  # the run has redone samples: it is not the stored one
        stored = twodof_run.load()[case]
        assert np.abs(live - stored).max() > 1e-9


def test_right_hand_side_with_effects_equals_todays_2dof_plant():
    """Along the stored ``effects`` run (nine effects, different per joint), the chain's
    ``dx/dt`` equals the 2-DOF plant's to 1e-12 relative to each component's range (at least
    1): every effect's plant term is today's, whatever the sub-steps."""
    stored = twodof_run.load()["effects"]
    arm_p, eff, _ = twodof_run.cases()["effects"]
    arm = Arm.from_params(arm_p, eff)
    p, p2 = chain.pack(arm), pack_2dof(arm_p, eff)
    ws, tm = chain.work_space(2), np.empty(2)
    got, want = [], []
    for k in range(0, len(stored), 7):
        x = stored[k].copy()
        chain.motor_torque_into(twodof_run.command(k * arm.h_s, x, 2), p, tm)
        dx, dx2 = np.empty(10), np.empty(10)
        chain.rhs(k * arm.h_s, x, tm, p, dx, np.zeros(8), ws[5])
        d2.rhs(k * arm.h_s, x, tm.copy(), p2, dx2, np.zeros(8))
        got.append(dx)
        want.append(dx2)
    got, want = np.array(got), np.array(want)
    assert np.all(np.isfinite(want)) and np.abs(want[:, 8]).max() > 0.0  # the Dahl rate is on
    scale = np.maximum(np.abs(want).max(axis=0), 1.0)
    err = np.abs(got - want).max(axis=0) / scale
    assert np.all(err <= 1e-12), err


def test_open_loop_simulate_equals_todays_simulate_over_a_short_record(reference):
    """Same commands, open loop, 0.25 s (before the Stribeck friction's negative damping
    amplifies rounding differences beyond 1e-12; see tests/twodof_run.py); tau_f too."""
    tau = np.column_stack([reference["tau_cmd_1"][:250], reference["tau_cmd_2"][:250]])
    xs0, tf0, k0 = d2.simulate(np.zeros(10), 0.0, tau, pack_2dof(ArmParams()), 10, 3)
    xs1, tf1, k1 = chain.simulate(np.zeros(10), 0.0, tau, chain.pack(Arm.from_params()), 10, 3)
    assert k0 == k1 == 250
    scale = np.maximum(np.abs(xs0).max(axis=0), 1.0)
    assert np.all(np.abs(xs1 - xs0).max(axis=0) / scale <= 1e-12)
    assert np.abs(tf1 - tf0).max() <= 1e-12 * max(np.abs(tf0).max(), 1.0)


def test_link_terms_of_two_joints_equal_dynamics_link_terms():
    rng = np.random.default_rng(3)
    a = ArmParams(m_p=0.3)
    p2, p = pack_2dof(a), chain.pack(Arm.from_params(a))
    for _ in range(20):
        x = np.zeros(10)
        x[[0, 1, 4, 5]] = rng.uniform(-3, 3, 4)
        m11, m12, m22, c1, c2, g1, g2 = d2.link_terms(x[1], x[4], x[5], x[0], p2)
        m, bias = chain.mass_and_bias(x, p)
        np.testing.assert_allclose(m, [[m11, m12], [m12, m22]], rtol=1e-14, atol=1e-16)
        np.testing.assert_allclose(bias, [c1 + g1, c2 + g2], rtol=1e-13, atol=1e-14)


# --- exact Lagrangian terms -----------------------------------------------------------------
def _independent_mass_matrix(arm: Arm, q: np.ndarray) -> np.ndarray:
    """M = sum over bodies of m J_v' J_v + I J_w' J_w, from the positions of docs/arm_file.md
    (every link's centre and tip mass), written without the W/G sums of chain.py."""
    n = arm.n
    phi = np.cumsum(q)
    m = np.zeros((n, n))
    joint = np.zeros(2)
    jac_joint = np.zeros((2, n))  # d(joint position)/dq
    for i, lk in enumerate(arm.links):
        u = np.array([math.sin(phi[i]), -math.cos(phi[i])])
        du = np.array([math.cos(phi[i]), math.sin(phi[i])])  # d u / d phi_i
        dphi = np.array([1.0 if k <= i else 0.0 for k in range(n)])
        tip_mass = lk.m_a + (arm.m_p if i == n - 1 else 0.0)
        for mass, r in ((lk.m, lk.lc), (tip_mass, lk.l)):
            jv = jac_joint + r * np.outer(du, dphi)
            m += mass * jv.T @ jv
        m += lk.I * arm.joints[i].link_inertia_scale * np.outer(dphi, dphi)
        jac_joint = jac_joint + lk.l * np.outer(du, dphi)
        joint = joint + lk.l * u
    return m


@pytest.mark.parametrize("sizes", [THREE, SIX], ids=["3 joints", "6 joints"])
def test_mass_matrix_is_exact_symmetric_positive_definite(sizes):
    arm = _arm(sizes, link_inertia_scale=1.3)
    p = chain.pack(arm)
    n = arm.n
    rng = np.random.default_rng(11)
    for _ in range(30):
        x = np.zeros(5 * n)
        x[:n] = rng.uniform(-math.pi, math.pi, n)
        m, _ = chain.mass_and_bias(x, p)
        np.testing.assert_allclose(m, m.T, rtol=0, atol=1e-15)
        np.testing.assert_allclose(m, _independent_mass_matrix(arm, x[:n]), rtol=1e-12,
                                   atol=1e-14)
        assert np.linalg.eigvalsh(m).min() > 0.0
        # the stiffness floor's bound: no configuration has a smaller M_jj
        mmin = chain.link_constants(arm)[2]
        assert np.all(np.diag(m) >= mmin * (1 - 1e-12))


@pytest.mark.parametrize("sizes", [THREE, SIX], ids=["3 joints", "6 joints"])
def test_coriolis_terms_are_the_christoffel_terms_of_the_mass_matrix(sizes):
    """c_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) qd_j qd_k, and M_dot - 2C skew-symmetric,
    with dM/dq from central differences (step 1e-6: truncation ~1e-12 of |M|; tolerance
    1e-8 relative to the terms' size)."""
    arm = _arm(sizes)
    p = chain.pack(arm)
    n = arm.n
    rng = np.random.default_rng(5)
    step = 1e-6
    for _ in range(10):
        x = np.zeros(5 * n)
        x[:n] = rng.uniform(-math.pi, math.pi, n)
        x[2 * n:3 * n] = rng.uniform(-3, 3, n)
        qd = x[2 * n:3 * n]
        dm = np.empty((n, n, n))  # dm[k] = dM/dq_k
        for k in range(n):
            xp, xm = x.copy(), x.copy()
            xp[k] += step
            xm[k] -= step
            dm[k] = (chain.mass_and_bias(xp, p)[0] - chain.mass_and_bias(xm, p)[0]) / (2 * step)
        # Christoffel symbols of the first kind: C_ij = sum_k G_ijk qd_k
        cmat = np.zeros((n, n))
        for i in range(n):
            for j in range(n):
                cmat[i, j] = 0.5 * sum((dm[k][i, j] + dm[j][i, k] - dm[i][j, k]) * qd[k]
                                       for k in range(n))
        xs = x.copy()
        xs[2 * n:3 * n] = 0.0
        grav = chain.mass_and_bias(xs, p)[1]
        coriolis = chain.mass_and_bias(x, p)[1] - grav
        size = np.abs(cmat).max() * np.abs(qd).max()
        np.testing.assert_allclose(coriolis, cmat @ qd, rtol=0, atol=1e-8 * size)
        mdot = np.einsum("kij,k->ij", dm, qd)
        skew = mdot - 2 * cmat
        np.testing.assert_allclose(skew, -skew.T, rtol=0, atol=1e-8 * np.abs(mdot).max())


# --- energy ---------------------------------------------------------------------------------
@pytest.mark.parametrize("sizes", [THREE, SIX], ids=["3 joints", "6 joints"])
def test_energy_is_conserved_without_friction_and_torque(sizes):
    """2 s from a swung-out start, friction (f_c, f_s, b) and motor torque off, 10 RK4
    sub-steps per sample everywhere (n_coarse = 0, as test_plant.py's 2-DOF energy test; the
    coarse 3 of the default loses 1e-7 on 3 joints): |E(t) - E(0)| < 1e-8 (E(0) - E_rest),
    E_rest the energy hanging at rest (the energy of the swing)."""
    arm = _arm(sizes, f_c=0.0, f_s=0.0, b=0.0)
    p = chain.pack(arm)
    n = arm.n
    rng = np.random.default_rng(2)
    q0 = rng.uniform(-0.6, 0.6, n)
    x0 = chain.initial_state(n, q0=q0, q_dot0=rng.uniform(-1, 1, n), gamma=chain.gammas(arm))
    samples = round(2.0 / arm.h_s)
    xs, _, done = chain.simulate(x0, 0.0, np.zeros((samples, n)), p, d2.N_SUB, 0)
    assert done == samples
    e = np.array([chain.energy(x, arm, p) for x in xs[::20]])
    e_rest = chain.energy(np.zeros(5 * n), arm, p)
    drift = np.abs(e - e[0]).max() / (e[0] - e_rest)
    assert e[0] - e_rest > 0.5  # a swing, J
    assert drift < 1e-8, drift
    assert np.abs(xs[:, :n]).max() > 0.5  # it moved


# --- the pendulum ---------------------------------------------------------------------------
def test_one_joint_is_the_pendulum_written_by_hand():
    link = Link(m=0.8, l=0.4, lc=0.18, I=0.004, m_a=0.0)
    jt = Joint(**MID, cog_A=0.001, hyst_tau=0.02)
    arm = Arm(joints=(jt,), links=(link,), m_p=0.3).validate()
    p = chain.pack(arm)
    rng = np.random.default_rng(9)
    for _ in range(50):
        q, th, qd, thd, z = rng.uniform(-1, 1, 5) * [2.0, 150.0, 3.0, 200.0, 0.01]
        tau_m = rng.uniform(-0.05, 0.05)
        # by hand: J q'' = tau_f - g (m lc + m_p l) sin q; I_m th'' = tau_m + cog - f - tau_f n
        j = link.I + link.m * link.lc**2 + arm.m_p * link.l**2
        e = jt.A_ke * math.sin(2 * th + jt.phi_ke)
        de = 2 * jt.A_ke * math.cos(2 * th + jt.phi_ke)
        tau_f = phi_inv(th / jt.gamma + e - q, jt.gamma, jt.k_f0, jt.c_f, jt.k_w0, jt.c_w) + z
        w = thd / jt.gamma
        fric = ((jt.f_c + jt.f_s * math.exp(-jt.f_tau * w * w)) * math.tanh(w / jt.eps_w)
                + jt.b * w)
        cog = jt.cog_A * math.sin(jt.cog_n * th + jt.cog_phi)
        qdd = (tau_f - arm.g * (link.m * link.lc + arm.m_p * link.l) * math.sin(q)) / j
        thdd = (tau_m + cog - fric - tau_f * (1 / jt.gamma + de)) / jt.I_m
        v = thd * (1 / jt.gamma + de) - qd
        zd = jt.hyst_k * (v - abs(v) * z / jt.hyst_tau)
        x = np.array([q, th, qd, thd, z])
        dx = np.empty(5)
        chain.rhs(0.0, x, np.array([tau_m]), p, dx, np.zeros(4), np.empty(7))
        np.testing.assert_allclose(dx, [qd, thd, qdd, thdd, zd], rtol=1e-11, atol=1e-12)


# --- per-joint sub-step floors --------------------------------------------------------------
def test_friction_floor_follows_the_joint_with_the_fastest_friction_pole():
    """The wrist's small rotor and a friction excess on joint 3 alone raise the count."""
    h = 1e-3
    same = chain.pack(_arm([BIG, BIG, BIG]))
    ref = d2.friction_substeps(pack_2dof(ArmParams()), h, d2.LAMBDA_DT_CROSS)
    assert chain.friction_substeps(same, h, d2.LAMBDA_DT_CROSS) == ref == 10
    arm = _arm([BIG, BIG, BIG]).with_joint(2, fc_delta=0.01)
    got = chain.friction_substeps(chain.pack(arm), h, d2.LAMBDA_DT_CROSS)
    jt = arm.joints[2]
    lam = ((jt.f_c + 0.01 + jt.f_s) / jt.eps_w + jt.b / jt.gamma) / (jt.gamma * jt.I_m)
    assert got == math.ceil(h * lam / d2.LAMBDA_DT_CROSS - 1e-3) > 10


def test_stiffness_floor_holds_per_joint():
    """A stiff module on the light last link alone raises the sub-steps: the floor takes each
    joint's own stiffness, rotor and link inertia."""
    h = 1e-3
    soft = _arm([BIG, BIG, BIG])
    stiff = soft.with_joint(2, k_f0=20000.0)
    counts = []
    for arm in (soft, stiff):
        p = chain.pack(arm)
        x = chain.initial_state(3)
        hint, ws = np.zeros(12), chain.work_space(3)
        chain.rhs(0.0, x, np.zeros(3), p, ws[0], hint, ws[5])  # fills the warm start
        counts.append(chain.stiff_substeps(p, hint, h))
        jt, mjj = arm.joints[2], chain.link_constants(arm)[2][2]
        k = 1.0 / hint[6 + 2]
        w = math.sqrt(k * (1 / (jt.I_m * jt.gamma**2) + 1 / mjj))
        assert counts[-1] >= math.ceil(h * w / d2.OMEGA_DT)
    assert counts[1] > counts[0]


def test_friction_floor_is_taken_only_from_the_joints_near_zero_speed():
    """A friction excess on joint 2 raises the sub-steps of a sample in which joint 2 reverses,
    not of one in which only joint 1 does (its pole is fast only near its own zero speed)."""
    h = 1e-3
    arm = _arm([BIG, BIG], fc_delta=0.0).with_joint(1, fc_delta=0.01)
    p = chain.pack(arm)
    floors = [chain.joint_friction_substeps(p, j, h, d2.LAMBDA_DT_CROSS) for j in (0, 1)]
    assert floors[0] == d2.N_SUB < floors[1]
    counts = []
    for still in (0, 1):  # the joint whose motor is at rest (reverses); the other spins
        x = chain.initial_state(2)
        x[6 + (1 - still)] = 500.0  # rad/s, far from zero speed
        hint, ws = np.zeros(8), chain.work_space(2)
        counts.append(chain.step_ws(0.0, x, np.zeros(2), p, h, d2.N_SUB, d2.N_COARSE, hint,
                                    ws))
    assert counts == floors


def test_stick_floor_follows_the_friction_slope_at_the_joints_speed():
    """A sticking joint's floor is its friction pole at its present speed: the zero-speed floor
    at zero speed, less as the speed leaves the steep part of ``tanh`` (the slope falls as
    ``sech^2``), and never below what the Stribeck level's own slope needs."""
    h = 1e-3
    arm = _arm([BIG, WRIST])
    p = chain.pack(arm)
    at_zero = chain.joint_friction_substeps(p, 1, h, d2.LAMBDA_DT_STICK)
    assert chain.joint_stick_substeps(p, 1, h, 0.0) == at_zero > d2.N_SUB // 2
    counts = [chain.joint_stick_substeps(p, 1, h, a) for a in (0.0, 0.5, 1.0, 2.0, 4.0, 8.0)]
    assert counts == sorted(counts, reverse=True) and counts[-1] < at_zero / 10
    jt = arm.joints[1]
    lam = ((jt.f_c + jt.f_s) / jt.eps_w / math.cosh(1.0) ** 2 + jt.b / jt.gamma) / (
        jt.gamma * jt.I_m)
    assert counts[2] == math.ceil(h * lam / d2.LAMBDA_DT_STICK - 1e-3)
    # a sharp Stribeck excess (strib_v of 5 eps_w) keeps the floor up away from zero speed
    sharp = chain.pack(arm.with_joint(1, strib_f=0.002, strib_v=5 * jt.eps_w))
    assert chain.joint_stick_substeps(sharp, 1, h, 8.0) > 2 * counts[-1]


def test_a_sample_takes_the_stick_floor_of_the_joints_speed():
    """In ``step_ws`` a wrist motor at 0.5 ``eps_w``, driven away from zero speed (so that it
    does not reverse), raises the count to its stick floor; one at 9 ``eps_w`` (still within
    the stick band of 10 ``eps_w``) does not."""
    h = 1e-3
    arm = _arm([BIG, WRIST])
    p = chain.pack(arm)
    jt = arm.joints[1]
    counts = []
    for a in (0.5, 9.0):
        x = chain.initial_state(2)
        x[6] = 500.0  # joint 1's motor far from zero speed
        x[7] = a * jt.eps_w * jt.gamma
        hint, ws = np.zeros(8), chain.work_space(2)
        tm = np.array([0.0, 0.5 * jt.tau_max])  # far above the friction level
        counts.append(chain.step_ws(0.0, x, tm, p, h, d2.N_SUB, d2.N_COARSE, hint, ws))
    floor = chain.joint_stick_substeps(p, 1, h, max(0.5 - chain.STICK_MARGIN, 0.0))
    assert counts[0] == floor > d2.N_SUB // 2
    assert counts[1] < floor


def test_sincos_near_matches_libm_over_its_range():
    """The series of the RK4 stages' angle addition: within 2 ulp of libm up to NEAR_MAX."""
    for d in np.linspace(-chain.NEAR_MAX, chain.NEAR_MAX, 2001):
        s, c = chain.sincos_near(d)
        assert abs(s - math.sin(d)) <= 2.3e-16 and abs(c - math.cos(d)) <= 2.3e-16, d


def test_rhs_near_mode_equals_exact_mode():
    """rhs in NEAR mode (sines and cosines from the FRESH stage's cache) gives dx/dt of EXACT
    mode to rounding, at stage states a sub-step away, and falls back to libm beyond
    NEAR_MAX (a motor angle jumped by 2 rad)."""
    rng = np.random.default_rng(7)
    arm = _arm(THREE, phi_ke=0.3)
    p = chain.pack(arm)
    n = arm.n
    ws = chain.work_space(n)
    tm = np.array([0.05, -0.02, 0.01])
    for _ in range(20):
        x = chain.initial_state(n, rng.uniform(-1, 1, n), rng.uniform(-2, 2, n),
                                gamma=chain.gammas(arm))
        x[n:2 * n] += rng.uniform(-1e-3, 1e-3, n)
        x[3 * n:4 * n] = rng.uniform(-300, 300, n)
        hint = np.zeros(4 * n)
        chain.rhs(0.0, x, tm, p, ws[0], hint, ws[5], chain.FRESH)
        for step in (1e-4, 3e-4, 2.0):
            xt = x.copy()
            xt[:n] += step * rng.uniform(-1, 1, n)
            xt[n:2 * n] += step * rng.uniform(-300, 300, n) * (1.0 if step < 1 else 1e-2)
            near, exact = np.empty(5 * n), np.empty(5 * n)
            chain.rhs(0.0, xt, tm, p, near, hint.copy(), ws[5], chain.NEAR)
            chain.rhs(0.0, xt, tm, p, exact, hint.copy(), ws[4].copy(), chain.EXACT)
            for b in range(4):  # per block of the state, against the block's size
                blk = slice(b * n, (b + 1) * n)
                err = np.abs(near[blk] - exact[blk]).max()
                assert err <= 1e-12 * np.abs(exact[blk]).max(), (b, step, err)
