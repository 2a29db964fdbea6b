"""The N-joint plant against an independent implementation written from the documents.

``tests/independent_chain.py`` implements docs/model.md sections 1-5 and the arm of
docs/arm_file.md with another formulation (Jacobian mass matrix, Newton-Euler bias, rotors as
explicit bodies, brentq compliance inverse, DOP853). Here: ``M(q)`` and the bias against
:func:`mrm_cosim.plant.chain.mass_and_bias` at random states to 1e-10 relative, and 50 ms
windows of :class:`mrm_cosim.plant.arm_stepper.ArmStepper` (the MRMPlant FMU's core; the FMU
equals it to 1e-12, ``tests/test_arm_fmu.py``) from a state against the reference, within
issue 13's 2e-6 rad and 5e-3 Nm. ``benchmarks/arm_independent.py`` runs the built FMU over
closed-loop trajectories of three arms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mrm_cosim.arm import load_arm
from mrm_cosim.plant import chain
from mrm_cosim.plant.arm_stepper import ArmStepper
from tests.independent_chain import IndependentChain

ARMS = Path(__file__).resolve().parents[1] / "mrm_cosim/data/arms"
Q_TOL, TAU_TOL = 2e-6, 5e-3   # issue 13's acceptance bounds
WINDOW = 50                   # samples: 50 ms


def _arm(name: str, effects: bool = False):
    arm = load_arm(ARMS / f"{name}.toml")
    if effects:  # the effects that change M(q) and the bias: payload and link inertia
        arm = arm.replace(m_p=arm.m_p + 0.3, joints=tuple(
            j.replace(link_inertia_scale=1.0 + 0.1 * i) for i, j in enumerate(arm.joints)))
    return arm


def _random_state(arm, rng) -> np.ndarray:
    n = arm.n
    x = np.zeros(5 * n)  # the plant's layout: q, theta, q_dot, theta_dot, hysteresis
    x[:n] = rng.uniform(-np.pi, np.pi, n)
    x[2 * n:3 * n] = rng.uniform(-3.0, 3.0, n)
    return x


@pytest.mark.parametrize("name", ["example_3joint", "example_6joint", "reference_2dof"])
@pytest.mark.parametrize("effects", [False, True])
def test_mass_matrix_and_bias_match_the_independent_ones(name, effects):
    arm = _arm(name, effects)
    ref = IndependentChain(arm)
    p = chain.pack(arm)
    coriolis_only = IndependentChain(arm.replace(g=0.0))
    p0 = chain.pack(arm.replace(g=0.0))
    rng = np.random.default_rng(13)
    n = arm.n
    for _ in range(5):
        x = _random_state(arm, rng)
        q, qd = x[:n], x[2 * n:3 * n]
        m, bias = chain.mass_and_bias(x, p)
        m_ref = ref.link_mass_matrix(q)
        assert np.abs(m - m_ref).max() <= 1e-10 * np.abs(m_ref).max()
        b_ref = ref.bias(q, qd)
        assert np.abs(bias - b_ref).max() <= 1e-10 * np.abs(b_ref).max()
        # the velocity terms alone (gravity dominates the bias above)
        c_ref = coriolis_only.bias(q, qd)
        assert np.abs(chain.mass_and_bias(x, p0)[1] - c_ref).max() <= 1e-10 * np.abs(c_ref).max()


def test_the_reference_is_self_consistent():
    """The reference's own checks: Newton-Euler agrees with its Jacobian mass matrix
    (``rnea(q, q_dot, a) = M a + bias``), and with friction and torque off it conserves the
    energy over 15 ms of a swinging, twisted 3-joint arm."""
    arm = _arm("example_3joint")
    ref = IndependentChain(arm)
    rng = np.random.default_rng(5)
    n = arm.n
    for _ in range(3):
        q, qd, a = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
        lhs = ref.rnea(q, qd, a)
        rhs = ref.link_mass_matrix(q) @ a + ref.bias(q, qd)
        assert np.abs(lhs - rhs).max() <= 1e-12 * np.abs(lhs).max()
    free = IndependentChain(arm.replace(joints=tuple(
        j.replace(f_c=0.0, f_s=0.0, b=0.0) for j in arm.joints)))
    # twisted by a few Nm, swinging, rotors spinning both ways
    x0 = np.concatenate([[0.8, -0.5, 0.3], [80.2, -50.1, 15.05], [1.0, -2.0, 0.5],
                         [90.0, -210.0, 30.0]])
    xs, _, _ = free.run(x0, np.zeros((15, n)), rtol=1e-12)
    e = np.array([free.energy(x) for x in xs[::5]])
    assert np.ptp(e) <= 1e-10 * np.abs(e).max(), e
    assert np.abs(xs[-1, :n] - x0[:n]).max() > 1e-2  # it moved


def _window(arm, x0: np.ndarray, cmds: np.ndarray, rtol: float = 1e-11):
    """Worst |q| and |tau_f| differences of ArmStepper from the reference over the window."""
    n = arm.n
    xs, tfs, _ = IndependentChain(arm).run(x0, cmds, rtol=rtol)
    start = {}
    for i in range(n):
        start.update({f"q0_{i + 1}": x0[i], f"theta0_{i + 1}": x0[n + i],
                      f"q_dot0_{i + 1}": x0[2 * n + i], f"theta_dot0_{i + 1}": x0[3 * n + i]})
    st = ArmStepper.from_values(start, arm)
    eq = et = 0.0
    for k, c in enumerate(cmds):
        assert st.advance(c, k * arm.h_s, arm.h_s) is None
        o = st.outputs()
        eq = max(eq, max(abs(o[f"q_{i + 1}"] - xs[k + 1, i]) for i in range(n)))
        et = max(et, max(abs(o[f"tau_f_{i + 1}"] - tfs[k + 1, i]) for i in range(n)))
    moved = np.abs(xs[-1, :n] - x0[:n]).max()
    return eq, et, moved


def _loaded_state(ref: IndependentChain, q, q_dot, theta_dot) -> np.ndarray:
    """A state whose torsions carry the static load (gravity at ``q``) as a closed loop's
    would, the motors at ``theta_dot``."""
    n = ref.n
    q = np.asarray(q, float)
    load = ref.bias(q, np.zeros(n))
    theta = ref.gamma * (q + np.array([ref.compliance(j, load[j]) for j in range(n)]))
    return np.concatenate([q, theta, np.asarray(q_dot, float), np.asarray(theta_dot, float)])


def _commands(ref: IndependentChain, q, freq: float = 7.0, frac: float = 0.3) -> np.ndarray:
    """The static holding torque plus a sinusoid of ``frac`` of each joint's ``tau_max``:
    the motors reverse within the window."""
    n = ref.n
    hold = ref.bias(np.asarray(q, float), np.zeros(n)) / ref.gamma
    t = np.arange(WINDOW) * ref.h_s
    wave = frac * ref.tau_max * np.sin(2 * np.pi * freq * t[:, None] + np.arange(n))
    return hold + wave


@pytest.mark.parametrize("case", ["rest", "reversing", "effects"])
def test_three_joint_windows_match_the_independent_plant(case):
    arm = load_arm(ARMS / "example_3joint.toml")
    if case == "effects":  # with a kinematic-error phase (a module field, 0 in the files)
        arm = arm.replace(m_p=0.15, joints=tuple(j.replace(
            phi_ke=0.7, fc_delta=0.3 * j.f_c, strib_f=0.5 * j.f_s, pf_A=0.2 * j.f_c, ke_A=4e-5,
            cog_A=0.02 * j.tau_max, stiff_scale=1.15, motor_inertia_scale=0.9,
            kt_scale=0.95) for j in arm.joints))
    ref = IndependentChain(arm)
    n = arm.n
    if case == "rest":  # hanging at rest, the command starts it
        x0 = np.zeros(4 * n)
        cmds = _commands(ref, np.zeros(n), frac=0.5)
    else:  # loaded and moving; motor 2 crosses zero speed early in the window
        q, qd = [0.6, -0.4, 0.3], [0.8, 0.05, -1.2]
        x0 = _loaded_state(ref, q, qd, ref.gamma * np.array([0.8, -0.02, -1.2]))
        cmds = _commands(ref, q)
    eq, et, moved = _window(arm, x0, cmds)
    assert moved > 1e-3
    assert eq <= Q_TOL, eq
    assert et <= TAU_TOL, et


def test_six_joint_window_matches_the_independent_plant():
    arm = load_arm(ARMS / "example_6joint.toml")
    ref = IndependentChain(arm)
    q = [0.5, -0.3, 0.4, -0.6, 0.2, 0.7]
    qd = [0.6, -0.8, 0.02, 1.0, -1.5, 2.0]
    x0 = _loaded_state(ref, q, qd, ref.gamma * np.array(qd))
    eq, et, moved = _window(arm, x0, _commands(ref, q), rtol=1e-10)
    assert moved > 1e-3
    assert eq <= Q_TOL, eq
    assert et <= TAU_TOL, et


# --- a window the default plant misses (benchmarks/arm_independent.py, bench_6joint) ---------
BENCH6 = Path(__file__).resolve().parent / "data" / "bench6_window.json"
BENCH6_SAMPLES = 50  # the whole window: its error passed 2e-6 rad at sample 47 before the
# fast-reversal floor (dynamics.crossing_substeps), at sample ~20 before the reversal check


@pytest.fixture(scope="module")
def bench6(tmp_path_factory):
    """The stored state and commands, and the reference's run from there."""
    import json

    doc = json.loads(BENCH6.read_text())
    f = tmp_path_factory.mktemp("bench6") / "bench_6joint.toml"
    f.write_text(doc["arm_toml"])
    arm = load_arm(f)
    x0 = np.array(doc["x0"])
    cmds = np.array(doc["tau_cmd"])[:BENCH6_SAMPLES]
    xs, tfs, _ = IndependentChain(arm).run(x0, cmds, t0=doc["t0"], rtol=1e-10)
    return arm, x0, cmds, xs, tfs


def _stepper_errors(arm, x0, cmds, xs, tfs, **integrator):
    n = arm.n
    start = {f"{s}_{i + 1}": x0[b * n + i] for b, s in enumerate(("q0", "theta0", "q_dot0",
                                                                  "theta_dot0"))
             for i in range(n)}
    st = ArmStepper.from_values({**start, **integrator}, arm)
    eq = et = 0.0
    for k, c in enumerate(cmds):
        assert st.advance(c, k * arm.h_s, arm.h_s) is None
        eq = max(eq, np.abs(st.x[:n] - xs[k + 1, :n]).max())
        et = max(et, np.abs(st.tau_f - tfs[k + 1]).max())
    return eq, et


def test_bench6_window_the_refined_plant_converges_to_the_reference(bench6):
    """The reference is right on this window: the plant's own RK4 at 100 sub-steps everywhere
    meets the bounds (measured: 1.0e-6 rad at 40 sub-steps, 6e-10 rad at 200 over 50 ms)."""
    eq, et = _stepper_errors(*bench6, n_sub=100, n_coarse=0)
    assert eq <= Q_TOL and et <= TAU_TOL, (eq, et)


def test_bench6_window_the_default_plant_meets_the_bounds(bench6):
    """The stored window (benchmarks/arm_independent.py, t0 = 0.517 s) in which the wrist
    motor reverses within samples that the start-of-sample test did not flag: 1.6e-5 rad on
    joint 6 before the integrator's after-the-fact reversal check (chain.step_ws), then
    2.47e-6 rad and 3.43e-3 Nm over the 50 samples (fast reversals: joint 1 by 64 ``tanh``
    widths in 10 sub-steps, the wrist by up to 163 in 41); with the fast-reversal floor
    (``dynamics.crossing_substeps``) 1.40e-6 rad, 2.9e-4 Nm (session 8)."""
    eq, et = _stepper_errors(*bench6)
    assert eq <= Q_TOL and et <= TAU_TOL, (eq, et)
