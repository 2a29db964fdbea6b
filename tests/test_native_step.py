"""The cores' native steps (``mrm_cosim.native_step``): what the FMUs' shim calls instead of
Python. Each computes what the core's documented step computes, declines (changing nothing)
what it has not validated, and is the code the core's Python step runs too."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from mrm_cosim.controller.adapter import ControllerCore, TrajectoryCore
from mrm_cosim.controller.law import JointController
from mrm_cosim.controller.params import ControllerParams
from mrm_cosim.estimator.adapter import EstimatorStepper
from mrm_cosim.estimator.estimator import TorqueEstimator
from mrm_cosim.estimator.params import EstimatorParams
from mrm_cosim.native_step import DECLINED, STEPPED
from mrm_cosim.trajectory import trajectory_params

#: the native steps against the Python-called kernels: the same operations compiled into
#: another call context may round differently under fastmath (in the last bits)
REL = 1e-12

_C = ctypes.CFUNCTYPE(ctypes.c_int32, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                      ctypes.c_void_p, ctypes.c_double, ctypes.c_double)


class _IO:
    pass


def _call(native, io: np.ndarray, t: float, h: float) -> int:
    return _C(native.address)(*native.pointers(), io.ctypes.data, t, h)


def test_controller_native_step_is_the_law_and_declines_what_it_has_not_validated():
    rng = np.random.default_rng(7)
    core, ref = ControllerCore(ControllerParams(joint=2)), JointController(
        ControllerParams(joint=2))
    # a buffer in another order than the kernel's, with a slot no port uses
    names = ControllerCore.NATIVE_INPUTS + ControllerCore.NATIVE_OUTPUTS
    slot = {n: 9 - i for i, n in enumerate(names)}
    native = core.native_step(slot)
    io, x = np.zeros(10), _IO()
    u = rng.normal(size=6) * 0.1
    for n, v in zip(ControllerCore.NATIVE_INPUTS, u, strict=True):
        io[slot[n]] = v
    state = core.ctrl._s.copy()
    assert _call(native, io, 0.0, 1e-3) == DECLINED  # no step validated yet
    np.testing.assert_array_equal(core.ctrl._s, state)
    for n, v in zip(ControllerCore.NATIVE_INPUTS, u, strict=True):
        setattr(x, n, float(v))
    assert core.advance(x, 0.0, 1e-3) is None  # Python validates 1 ms
    ref.step(*u)
    for k in range(1, 400):
        u = rng.normal(size=6) * 0.1
        for n, v in zip(ControllerCore.NATIVE_INPUTS, u, strict=True):
            io[slot[n]] = v
        assert _call(native, io, k * 1e-3, 1e-3) == STEPPED
        want = ref.step(*u)
        assert io[slot["tau_cmd"]] == pytest.approx(want, rel=REL, abs=1e-15)
        assert io[slot["r"]] == pytest.approx(ref.r, rel=REL, abs=1e-15)
        assert io[slot["q_fb"]] == pytest.approx(ref.q_fb, rel=REL, abs=1e-15)
    assert io[0] == 0.0  # the unused slot
    state = core.ctrl._s.copy()
    assert _call(native, io, 0.4, 2e-3) == DECLINED  # another step size
    io[slot["q_d_dot"]] = np.nan
    assert _call(native, io, 0.4, 1e-3) == DECLINED  # an input not finite
    np.testing.assert_array_equal(core.ctrl._s, state)


@pytest.mark.parametrize("method", [1, 4, 5])
def test_estimator_native_step_is_the_estimator(method):
    p = EstimatorParams(method=method)
    core, ref = EstimatorStepper(p), TorqueEstimator(p)
    slot = {"theta_meas": 4, "q_meas": 0, "current": 2, "tau_hat": 1, "tau_meas": 3}
    native = core.native_step(slot)
    rng = np.random.default_rng(3)
    assert core.advance(0.5, 0.004, 0.2, 0.0, 1e-3) is None
    ref.step(0.5, 0.004, 0.2)
    io = np.zeros(5)
    for k in range(1, 1000):
        th, q, i = 0.5 + 1e-2 * k, 0.004 + 1e-5 * k, float(rng.normal())
        io[[4, 0, 2]] = th, q, i
        assert _call(native, io, k * 1e-3, 1e-3) == STEPPED
        tau_hat, tau_meas, mode = ref.step(th, q, i)
        assert io[1] == pytest.approx(tau_hat, rel=REL, abs=1e-15)
        assert io[3] == pytest.approx(tau_meas, rel=REL, abs=1e-15)
        assert core.robust_mode == mode
    state = core.est._s.copy()
    io[2] = np.inf
    assert _call(native, io, 1.0, 1e-3) == DECLINED
    io[2] = 0.0
    assert _call(native, io, 1.0, 3e-3) == DECLINED
    np.testing.assert_array_equal(core.est._s, state)


@pytest.mark.parametrize("n", [2, 6])
def test_trajectory_native_step_is_the_python_evaluation_to_the_last_bit(n):
    """Plain IEEE arithmetic (no fastmath) in the Python order, ``pow`` included: equal to
    :meth:`SinusoidTrajectory.joint`, also on the smooth start."""
    params = trajectory_params(n)(t_ramp=0.7, phase_2_1=0.3)
    core = TrajectoryCore(params)
    names = [x for trio in core._names for x in trio]
    slot = {name: len(names) - 1 - i for i, name in enumerate(names)}
    native = core.native_step(slot)
    io, x = np.zeros(len(names)), _IO()
    for t in np.linspace(-0.05, 2.0, 2051):
        assert _call(native, io, float(t), 1e-3) == STEPPED
        core.write_outputs(x, float(t) + 1e-3)
        for i, trio in enumerate(core._names, 1):
            want = core.traj.joint(i, float(t) + 1e-3)
            assert tuple(io[slot[name]] for name in trio) == want, (t, i)
            assert tuple(getattr(x, name) for name in trio) == want, (t, i)
