"""The controller law and the torque estimators reproduce their stored outputs
(``tests/data/ctrl_est_ref.npz``, made by ``tests/ctrl_est_run.py`` from the plain-Python code
before the compiled kernels of issue 13) on the stored closed-loop inputs.

Tolerance: every sample within ``TOL`` times the peak of its signal (the kernels may reorder
floating-point operations; the filters and integrals are contracting, so a rounding difference
does not grow), the robust branch's ``mode`` sample by sample exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from ctrl_est_run import CONTROLLERS, ESTIMATORS, FEEDBACKS, FILE, run_controller, run_estimator

TOL = 1e-9


@pytest.fixture(scope="module")
def ref() -> dict[str, np.ndarray]:
    with np.load(FILE) as d:
        return {k: d[k] for k in d.files}


def _close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    err = np.max(np.abs(got - want))
    scale = np.max(np.abs(want))
    assert err <= TOL * scale, f"{what}: max error {err:.3g} > {TOL:g} x peak {scale:.3g}"


@pytest.mark.parametrize("joint", [1, 2])
@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_estimator_reproduces_the_stored_run(ref, name, joint):
    tau_hat, tau_meas, mode = run_estimator(ref, joint, ESTIMATORS[name])
    _close(tau_hat, ref[f"est_{name}_{joint}"], f"{name} joint {joint} tau_hat")
    _close(tau_meas, ref[f"tau_meas_{joint}"], f"{name} joint {joint} tau_meas")
    np.testing.assert_array_equal(mode, ref[f"mode_{name}_{joint}"])


@pytest.mark.parametrize("joint", [1, 2])
@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_controller_reproduces_the_stored_run(ref, name, joint):
    got = run_controller(ref, joint, CONTROLLERS[name])
    want = ref[f"ctrl_{name}_{joint}"]
    assert want.shape[0] == (3 if name in FEEDBACKS else 2)
    for row, what in zip(want, ("tau_cmd", "r", "q_fb"), strict=False):
        _close(got[("tau_cmd", "r", "q_fb").index(what)], row, f"{name} joint {joint} {what}")


@pytest.mark.parametrize("joint", [1, 2])
def test_feed_forward_low_pass_adds_only_its_own_term(ref, joint):
    """With the stored inputs held (open loop), ``f_tau_ff`` changes ``tau_cmd`` by
    ``(tau_ff - tau_lp) / gamma`` only: ``tau_lp`` the first-order low-pass of ``tau_hat`` at
    ``f_tau_lp``, ``tau_ff`` that of ``tau_lp`` at ``f_tau_ff``, both recomputed here with
    scipy's ``lfilter`` from their discrete definitions (law.py's module doc)."""
    from ctrl_est_run import controller_params
    from scipy.signal import lfilter

    f_ff = 15.0
    p = controller_params(joint, {"f_tau_ff": f_ff})
    without = run_controller(ref, joint, {})
    with_ff = run_controller(ref, joint, {"f_tau_ff": f_ff})
    x = ref[f"tau_hat_{joint}"]

    def lowpass(u: np.ndarray, f: float) -> np.ndarray:
        a = -np.expm1(-2.0 * np.pi * f * p.h)
        # y_k = y_k-1 + a (u_k - y_k-1), y_0 = u_0
        y, _ = lfilter([a], [1.0, a - 1.0], u[1:], zi=[(1.0 - a) * u[0]])
        return np.concatenate([u[:1], y])

    lp = lowpass(x, p.f_tau_lp)
    ff = lowpass(lp, f_ff)
    assert not np.any(np.abs(with_ff[0]) >= p.tau_max)  # no clipping, or the sum would not hold
    np.testing.assert_allclose(with_ff[0] - without[0], (ff - lp) / p.gamma, rtol=0,
                               atol=1e-9 * np.max(np.abs(x)) / p.gamma)
    np.testing.assert_array_equal(with_ff[1:], without[1:])  # r, q_fb: the correction keeps lp
    assert np.max(np.abs(ff - lp)) > 1e-3 * np.max(np.abs(x))  # the stage does something


def test_warm_up_compiles_without_touching_the_state():
    from mrm_cosim.controller import ControllerParams, JointController
    from mrm_cosim.estimator import TorqueEstimator

    c = JointController(ControllerParams(joint=2))
    c.step(0.1, 1e-3, 0.5, 0.0, 0.0, 0.0)
    e = TorqueEstimator(method=5, ke_adapt=1)
    e.step(0.1, 1e-3, 0.5)
    for obj in (c, e):
        before = obj._s.copy()
        obj.warm_up()
        np.testing.assert_array_equal(obj._s, before)
