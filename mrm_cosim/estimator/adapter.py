"""The torque estimator behind flat, named inputs, outputs and parameters (for the FMU).

:class:`EstimatorStepper` holds the whole state of one estimator instance (one joint);
``fmus/rarkf_estimator.py`` only copies values between it and pythonfmu. No FMI import here.

Timing: ``advance(theta_meas, q_meas, current, t, h)`` processes the inputs sampled at ``t``
(as a co-simulation master sets them before ``do_step(t, h)``) and leaves the estimate for
that sample on the outputs; ``h`` must be a whole number ``n >= 1`` of sample periods
``h_s`` and the held inputs are then processed ``n`` times (the estimator is a sampled system
at ``h_s`` behind a zero-order hold). Before the first step the outputs show what the first step
will return for the initial inputs (every filter starts at its first measurement).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numba as nb
import numpy as np

from mrm_cosim.estimator.estimator import (
    _N_P,
    _N_S,
    S_MODE,
    S_TAU_HAT,
    S_TAU_MEAS,
    TorqueEstimator,
    _step,
)
from mrm_cosim.estimator.params import (
    ESTIMATOR_FIELDS,
    INT_FIELDS,
    EstimatorParams,
    estimator_field_info,
)
from mrm_cosim.native_step import CTX_H, CTX_N, CTX_SLOTS, DECLINED, SIGNATURE, STEPPED, NativeStep
from mrm_cosim.params import ParameterError
from mrm_cosim.ports import ESTIMATOR_INPUTS, ESTIMATOR_OUTPUTS, Port


class EstimatorStepper:
    """One per-joint estimator with named I/O.

    A step runs through the estimator's native step (:meth:`native_step`, a numba ``cfunc`` on
    the estimator's arrays), called here on a buffer of this object's own and by the FMU's
    native shim on its value buffer: the same machine code either way (see
    :class:`mrm_cosim.controller.adapter.ControllerCore`). ``robust_mode`` (an Integer, not in
    the shim's buffer) is the state's ``S_MODE``.
    """

    #: the order of the buffer slots a native step takes (:meth:`native_step`)
    NATIVE_INPUTS = ("theta_meas", "q_meas", "current")
    NATIVE_OUTPUTS = ("tau_hat", "tau_meas")

    def __init__(self, params: EstimatorParams) -> None:
        self.est = TorqueEstimator(params)
        self.h_s = float(params.h_s)
        self._h = self._n = None  # the last communication step and its sample count
        #: the last step's (tau_hat, tau_meas, robust_mode)
        self._last = (0.0, 0.0, 0)
        #: this object's own buffer: the inputs, then the outputs
        self._io = np.zeros(len(self.NATIVE_INPUTS) + len(self.NATIVE_OUTPUTS))
        self._own = NativeStep.make(_native_estimator().address, self.est._p,  # noqa: SLF001
                                    self.est._s, [0, 1, 2], [3, 4])  # noqa: SLF001
        self._run = self._own.caller(self._io)
        # the buffer and the state as memoryviews: element access from Python 3x cheaper
        self._iov = memoryview(self._io)
        self._sv = memoryview(self.est._s)  # noqa: SLF001
        self._native: NativeStep | None = None  # the one handed out (:meth:`native_step`)

    @staticmethod
    def ports() -> list[Port]:
        """Inputs, outputs and parameters, in FMU declaration order."""
        params = []
        for name in ESTIMATOR_FIELDS:
            info = estimator_field_info(name)
            params.append(
                Port(
                    name,
                    "parameter",
                    info["unit"],
                    info["description"],
                    "Integer" if name in INT_FIELDS else "Real",
                    info["default"],
                )
            )
        return ESTIMATOR_INPUTS + ESTIMATOR_OUTPUTS + params

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> EstimatorStepper:
        """Build from a flat name -> value mapping; ParameterError names the first bad one."""
        unknown = sorted(set(values) - set(ESTIMATOR_FIELDS))
        if unknown:
            raise ParameterError(f"unknown estimator parameter(s): {', '.join(unknown)}")
        for k, v in values.items():
            if not math.isfinite(float(v)):
                raise ParameterError(f"parameter {k} = {v!r} is not a finite number")
        kw = {
            k: (int(v) if k in INT_FIELDS and float(v) == int(v) else float(v))
            for k, v in values.items()
        }
        return cls(EstimatorParams(**kw))

    def warm_up(self) -> None:
        """Compile the estimator before the first step: done in ``__init__`` (the native step
        is compiled, or loaded from numba's cache, when the first stepper is made)."""

    @property
    def robust_mode(self) -> int:
        """1 if the last sample took the robust branch (the state's, also after native steps)."""
        return int(self._sv[S_MODE])

    def advance(
        self, theta_meas: float, q_meas: float, current: float, t: float, h: float
    ) -> str | None:
        """Process the inputs of time ``t`` over a step ``h``; returns an error message or None."""
        if h != self._h:
            n = round(h / self.h_s)
            if n < 1 or abs(n * self.h_s - h) > 1e-9 * max(h, 1e-12):
                return (
                    f"communication step {h!r} s is not a positive multiple of the estimator's"
                    f" sample period h_s = {self.h_s!r} s"
                )
            self._h, self._n = h, n
            self._own.validated(h, n)
            if self._native is not None:
                self._native.validated(h, n)
        b = self._iov
        b[0] = theta_meas
        b[1] = q_meas
        b[2] = current
        # the native step checks the inputs itself: with the step validated above, it declines
        # only an input that is not finite
        if self._run() == STEPPED:
            self._last = (b[3], b[4], int(self._sv[S_MODE]))
            return None
        return (
            f"estimator input not finite at t = {t:.6g} s: theta_meas = {theta_meas}, "
            f"q_meas = {q_meas}, current = {current}"
        )

    def native_step(self, slot: dict[str, int]) -> NativeStep:
        """:meth:`advance` callable from C on a buffer of the ports' values (``slot``: port name
        -> index in the buffer), :mod:`mrm_cosim.native_step`: the same kernel on the same
        arrays; it declines a step :meth:`advance` has not validated (another ``h``) and
        non-finite inputs, which :meth:`advance` then reports."""
        if self._native is None:
            self._native = NativeStep.make(
                self._own.address, self.est._p, self.est._s,  # noqa: SLF001
                [slot[n] for n in self.NATIVE_INPUTS], [slot[n] for n in self.NATIVE_OUTPUTS])
            if self._h is not None:
                self._native.validated(self._h, self._n)
        return self._native

    def initial_outputs(self, theta_meas: float, q_meas: float, current: float) -> dict[str, float]:
        """Outputs before the first step: what the first step will return for these inputs
        (the state is not changed)."""
        if not (math.isfinite(theta_meas) and math.isfinite(q_meas) and math.isfinite(current)):
            return {"tau_hat": 0.0, "tau_meas": 0.0, "robust_mode": 0}
        # one sample of the native step on copies of the arrays (the same machine code as
        # the steps), a step of h_s validated there
        probe = NativeStep.make(self._own.address, self.est._p, self.est._s.copy(),  # noqa: SLF001
                                [0, 1, 2], [3, 4])
        probe.validated(self.h_s, 1)
        io = np.array([theta_meas, q_meas, current, 0.0, 0.0])
        probe.caller(io)()
        return {"tau_hat": float(io[3]), "tau_meas": float(io[4]),
                "robust_mode": int(probe.s[S_MODE])}

    def outputs(self) -> dict[str, float]:
        e = self.est
        return {"tau_hat": e.tau_hat, "tau_meas": e.tau_meas, "robust_mode": int(e.mode)}

    def write_outputs(self, target: Any, values: dict[str, float] | None = None) -> None:
        """Set the outputs as attributes of ``target`` (the FMU adapter)."""
        if values is None:
            target.tau_hat, target.tau_meas, target.robust_mode = self._last
            return
        for k, v in values.items():
            setattr(target, k, v)


@cache
def _native_estimator():
    """The estimator's native step, a numba ``cfunc`` (compiled, or loaded from numba's cache,
    at the first call; the cache keeps it, and its machine code, alive)."""

    @nb.cfunc(SIGNATURE, cache=True)
    def native_estimator(pp, sp, cp, io, t, h):  # noqa: ARG001 - t: the C signature's
        """:meth:`EstimatorStepper.advance` on the buffer ``io``: ``cp`` holds the validated
        step, its sample count and the slots of ``NATIVE_INPUTS`` then ``NATIVE_OUTPUTS``."""
        if h != cp[CTX_H]:
            return DECLINED
        th = io[int(cp[CTX_SLOTS])]
        qm = io[int(cp[CTX_SLOTS + 1])]
        cur = io[int(cp[CTX_SLOTS + 2])]
        if not (math.isfinite(th) and math.isfinite(qm) and math.isfinite(cur)):
            return DECLINED
        p = nb.carray(pp, _N_P)
        s = nb.carray(sp, _N_S)
        _step(p, s, int(cp[CTX_N]), th, qm, cur)
        io[int(cp[CTX_SLOTS + 3])] = s[S_TAU_HAT]
        io[int(cp[CTX_SLOTS + 4])] = s[S_TAU_MEAS]
        return STEPPED

    return native_estimator
