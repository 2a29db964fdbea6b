"""The ``hysteresis`` effect's integrator floor (docs/integrator.md, "Sub-step floors").

The Dahl state ``z`` has the pole ``hyst_k |v| / hyst_tau`` (``v`` the torsion rate). Without a
floor of its own, RK4 at the coarse sub-steps was unstable for it: ``hyst_tau = 0.05 N.m`` with
the default ``hyst_k`` diverged in the sixth sample of the 2-DOF closed-loop swing below, and the
3-joint example arm with ``hyst_tau = 0.05`` at the default ``hyst_k`` on its shoulder left the
Dahl state at 0.55 N.m, eleven times the loop's half-height (which the exact state never leaves).
"""

from __future__ import annotations

import numpy as np
import twodof_run

from mrm_cosim.arm import load_arm
from mrm_cosim.params import ArmParams, Effects, pack
from mrm_cosim.plant import chain
from mrm_cosim.plant import dynamics as d

#: samples of the closed-loop swings (0.4 s; the unfloored runs diverged within 0.17 s)
SAMPLES = 400
#: sub-steps of the reference runs, every sample (the Dahl pole is then well inside RK4's range)
FINE = 60


def _run_2dof(effects: Effects, n_sub: int, n_coarse: int) -> np.ndarray:
    arm = ArmParams()
    p = pack(arm, effects)
    hint, ws = np.zeros(d.N_HINT), d.work_space()

    def step(t, x, tau):
        d.step_ws(t, x, d.motor_torque(tau, p), p, arm.h_s, n_sub, n_coarse, hint, ws)

    return twodof_run.closed_loop(step, np.zeros(d.N_STATE), 2, SAMPLES)


def _run_chain(arm, n_sub: int, n_coarse: int) -> np.ndarray:
    p = chain.pack(arm)
    n = arm.n
    hint, ws, tm = np.zeros(4 * n), chain.work_space(n), np.empty(n)

    def step(t, x, tau):
        chain.motor_torque_into(tau, p, tm)
        chain.step_ws(t, x, tm, p, arm.h_s, n_sub, n_coarse, hint, ws)

    return twodof_run.closed_loop(step, chain.initial_state(n), n, SAMPLES)


def test_2dof_hysteresis_with_a_narrow_loop_holds_and_converges():
    eff = Effects(hyst_tau_1=0.05)  # default hyst_k = 2000 N.m/rad
    got = _run_2dof(eff, d.N_SUB, d.N_COARSE)
    assert np.all(np.isfinite(got)) and np.abs(got).max() < 1e6
    assert np.abs(got[:, 8]).max() <= 0.05 * (1 + 1e-3)  # the loop's half-height
    ref = _run_2dof(eff, FINE, 0)
    assert np.abs(ref[:, 8]).max() > 0.02  # the Dahl state is at work
    # stated tolerances: 1e-4 (rad, and rad of motor angle) and 1e-3 N.m on the Dahl state
    np.testing.assert_allclose(got[:, :4], ref[:, :4], rtol=0, atol=1e-4)
    np.testing.assert_allclose(got[:, 8:], ref[:, 8:], rtol=0, atol=1e-3)


def test_chain_hysteresis_with_a_narrow_loop_holds_and_converges():
    arm = load_arm(chain_example()).with_joint(0, hyst_tau=0.05)  # default hyst_k
    got = _run_chain(arm, d.N_SUB, d.N_COARSE)
    n = arm.n
    assert np.all(np.isfinite(got)) and np.abs(got).max() < 1e6
    assert np.abs(got[:, 4 * n]).max() <= 0.05 * (1 + 1e-3)  # the loop's half-height
    ref = _run_chain(arm, FINE, 0)
    assert np.abs(ref[:, 4 * n]).max() > 0.02
    np.testing.assert_allclose(got[:, :n], ref[:, :n], rtol=0, atol=1e-4)
    np.testing.assert_allclose(got[:, 4 * n:], ref[:, 4 * n:], rtol=0, atol=1e-3)


def chain_example():
    from importlib import resources

    return str(resources.files("mrm_cosim").joinpath("data/arms/example_3joint.toml"))
