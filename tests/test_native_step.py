"""The cores' native steps (``mrm_cosim.native_step``): what the FMUs' shim calls instead of
Python. Each computes what the core's documented step computes, declines (changing nothing)
what it has not validated, and is the code the core's Python step runs too."""

from __future__ import annotations

import ctypes
from pathlib import Path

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


# ----------------------------------------------------------------------------- the plant

def _arm(name: str):
    from mrm_cosim.arm import default_arm_path, load_arm

    return load_arm(Path(default_arm_path()).with_name(name))


#: a plant whose first motor is anti-damped (tests/test_cosim.py's DIVERGE): it runs away
#: after about 0.2 s
DIVERGING = {"b_delta_1": -0.064, "theta_dot0_1": 100.0, "n_sub": 1}


def _plants(kind: str, values: dict):
    """(stepper stepped by its own Python step, stepper with the native step, that native
    step's Python side, tau_cmd input names, output names) for ``kind``."""
    from mrm_cosim.plant.arm_stepper import ArmStepper
    from mrm_cosim.plant.native import ArmNative, TwoDofNative
    from mrm_cosim.plant.stepper import OUTPUT_NAMES, PlantStepper

    if kind == "2dof":
        ref, st = PlantStepper.from_values(values), PlantStepper.from_values(values)
        return ref, st, TwoDofNative(st), 2, list(OUTPUT_NAMES)
    arm = _arm(kind)
    ref, st = ArmStepper.from_values(values, arm), ArmStepper.from_values(values, arm)
    return ref, st, ArmNative(st), arm.n, ArmStepper.output_names(arm.n)


def _ref_step(ref, cmd, t, h):
    return ref.advance(*cmd, t, h) if len(cmd) == 2 and not hasattr(ref, "cmd") else \
        ref.advance(np.array(cmd), t, h)


def _py_step(st, nat, cmd, t, h):
    if hasattr(st, "cmd"):
        st.cmd[:] = cmd
        return nat.step(t, h)
    return nat.advance(*cmd, t, h)


def _state(st) -> np.ndarray:
    """Everything of the stepper a step may change but its scratch (the work space)."""
    if not hasattr(st, "a"):
        return st.w.copy()
    from mrm_cosim.plant.arm_stepper import layout

    lay = layout(st.n)
    return np.concatenate([st.a[:lay["ws"]], st.a[lay["noise"]:]])


@pytest.mark.parametrize("kind", ["2dof", "reference_2dof.toml", "example_6joint.toml"])
def test_plant_native_step_is_the_steppers_step_and_declines_changing_nothing(kind):
    """The plant's native step (``mrm_cosim.plant.native``) on a buffer in another order than
    the stepper's: it declines, changing nothing, every step until the Python step has made
    one of that size; then its outputs are the stepper's own step's (``REL``: the stepper's
    kernel called through numba's dispatcher, the native step's through C), across a new noise
    block (4096 samples) and a step of another size, which it declines again; a non-finite
    command and a step that is not a whole number of samples are declined with nothing changed,
    and the Python step reports them as the stepper does."""
    ref, st, nat, n, outs = _plants(kind, {"q0_1": 0.3, "theta_dot0_2": 20.0})
    rng = np.random.default_rng(11)
    size = n + len(outs) + 3
    perm = rng.permutation(size)  # buffer slots: the inputs, the outputs, three unused
    ins_slot, outs_slot = [int(i) for i in perm[:n]], [int(i) for i in perm[n:n + len(outs)]]
    native = nat.native_step(dict(zip([f"tau_cmd_{i}" for i in range(1, n + 1)] + outs,
                                      ins_slot + outs_slot, strict=True)))
    io = np.zeros(size)
    before = _state(st)
    io[ins_slot] = 0.01
    assert _call(native, io, 0.0, 1e-3) == DECLINED  # nothing validated yet
    np.testing.assert_array_equal(_state(st), before)
    assert not io.any() or set(np.flatnonzero(io)) <= set(ins_slot)
    t, worst, refills = 0.0, 0.0, 0
    for k in range(4200):
        h = 1e-3 if not 3000 <= k < 3010 else 2e-3
        cmd = [0.02 * np.sin(3.0 * t + j) - 0.01 * ref.out[j] for j in range(n)]
        assert _ref_step(ref, cmd, t, h) is None
        io[ins_slot] = cmd
        if k in (0, 3000, 3010):  # a size the native step has not been given: Python's step
            assert _call(native, io, t, h) == DECLINED
            assert _py_step(st, nat, cmd, t, h) is None
        else:
            if _call(native, io, t, h) == STEPPED:
                got = io[outs_slot]
            else:  # declined: the noise block ran out, the Python step draws one
                assert st.t < ref.t and _py_step(st, nat, cmd, t, h) is None
                got = st.out
                refills += 1
            worst = max(worst, float(np.max(np.abs(got - ref.out) / (1.0 + np.abs(ref.out)))))
        np.testing.assert_allclose(st.out, ref.out, rtol=REL, atol=1e-12)
        t += h
    assert worst <= REL, worst
    assert refills == 1 and abs(ref.out[0]) > 1e-3  # a new block was drawn; it moved
    for bad_cmd, bad_h in (([np.nan] + [0.0] * (n - 1), 1e-3), ([0.0] * n, 1.5e-3),
                           ([0.0] * n, float("nan")), ([0.0] * n, -1e-3)):
        before, io_before = _state(st), io.copy()
        io[ins_slot] = bad_cmd
        assert _call(native, io, t, bad_h) == DECLINED
        np.testing.assert_array_equal(_state(st), before)
        np.testing.assert_array_equal(io[outs_slot], io_before[outs_slot])
        want = _ref_step(ref, bad_cmd, t, bad_h)
        assert want is not None and _py_step(st, nat, bad_cmd, t, bad_h) == want


@pytest.mark.parametrize("kind", ["2dof", "reference_2dof.toml"])
def test_plant_native_step_declines_a_diverging_step_with_the_state_as_it_was(kind):
    """A step in which the state runs away: the native step puts the state back as it was and
    declines; the Python step then fails with the stepper's message."""
    ref, st, nat, n, outs = _plants(kind, DIVERGING)
    names = [f"tau_cmd_{i}" for i in range(1, n + 1)] + outs
    native = nat.native_step({x: i for i, x in enumerate(names)})
    io = np.zeros(n + len(st.out))
    t = 0.0
    assert _py_step(st, nat, [0.0] * n, t, 1e-3) is None  # validates 1 ms
    assert _ref_step(ref, [0.0] * n, t, 1e-3) is None
    t += 1e-3
    for _ in range(2000):
        before = _state(st)
        rc = _call(native, io, t, 1e-3)
        if rc == DECLINED and st.t == ref.t:
            want = _ref_step(ref, [0.0] * n, t, 1e-3)
            if want is None:  # the noise block ran out
                assert _py_step(st, nat, [0.0] * n, t, 1e-3) is None
                t += 1e-3
                continue
            np.testing.assert_array_equal(_state(st), before)
            assert "diverged" in want
            assert _py_step(st, nat, [0.0] * n, t, 1e-3) == want
            break
        assert rc == STEPPED
        assert _ref_step(ref, [0.0] * n, t, 1e-3) is None
        t += 1e-3
    else:
        pytest.fail("the plant did not diverge")
    assert t > 0.1
