"""The controller and the trajectory behind flat, named ports (what the FMU adapters need).

:class:`ControllerCore` and :class:`TrajectoryCore` hold all the state of one FMU instance;
``fmus/decentralized_controller.py`` and ``fmus/trajectory_generator.py`` only copy values
between them and pythonfmu. No FMI import here.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numba as nb
import numpy as np

from mrm_cosim.controller.law import _N_P, _N_S, S_Q_FB, S_R, JointController, _law
from mrm_cosim.controller.params import ControllerParams
from mrm_cosim.native_step import CTX_H, CTX_N, CTX_SLOTS, DECLINED, SIGNATURE, STEPPED, NativeStep
from mrm_cosim.params import ParameterError
from mrm_cosim.ports import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    TRAJECTORY_OUTPUTS,
    Port,
    trajectory_outputs,
)
from mrm_cosim.trajectory import N_JOINTS, SinusoidTrajectory, joint_count, trajectory_params


def _finite(values: dict[str, Any]) -> None:
    for k, v in values.items():
        if not math.isfinite(float(v)):
            raise ParameterError(f"parameter {k} = {v!r} is not a finite number")


class ControllerCore:
    """One joint controller with named I/O; the law runs once per ``params.h``.

    A step runs the law through the controller's native step (:meth:`native_step`, a numba
    ``cfunc`` on the controller's arrays), called here on a buffer of this object's own and by
    the FMU's native shim on its value buffer: the same machine code either way, so that a host
    gets the same values, to the last bit, whether the shim steps the FMU or Python does (the
    law compiled into two call contexts may round differently under ``fastmath``).
    """

    #: the order of the buffer slots a native step takes (:meth:`native_step`)
    NATIVE_INPUTS = ("theta_meas", "q_meas", "tau_hat", "q_d", "q_d_dot", "q_d_ddot")
    NATIVE_OUTPUTS = ("tau_cmd", "r", "q_fb")

    def __init__(self, params: ControllerParams) -> None:
        self.ctrl = JointController(params)
        self._h = self._n = None  # the last communication step and its sample count
        n_in = len(self.NATIVE_INPUTS)
        #: this object's own buffer: the inputs, then the outputs
        self._io = np.zeros(n_in + len(self.NATIVE_OUTPUTS))
        self._own = NativeStep.make(_native_law().address, self.ctrl._p, self.ctrl._s,  # noqa: SLF001
                                    list(range(n_in)), list(range(n_in, self._io.size)))
        self._run = self._own.caller(self._io)
        self._iov = memoryview(self._io)  # element access from Python 3x cheaper than numpy
        self._native: NativeStep | None = None  # the one handed out (:meth:`native_step`)

    @staticmethod
    def ports() -> list[Port]:
        """Inputs, outputs and parameters, in FMU declaration order."""
        params = [
            Port(name, "parameter", unit, desc, "Integer" if is_int else "Real", default)
            for name, unit, desc, default, is_int in ControllerParams.field_info()
        ]
        return CONTROLLER_INPUTS + CONTROLLER_OUTPUTS + params

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> ControllerCore:
        _finite(values)
        return cls(ControllerParams.from_values(values))

    def warm_up(self) -> None:
        """Compile the law before the first step: done in ``__init__`` (the native step is
        compiled, or loaded from numba's cache, when the first core is made)."""

    def advance(self, io: Any, t: float, h: float) -> str | None:
        """Run the law on the inputs of ``io`` (attributes named as the ports) for a
        communication step ``h``; write the outputs to ``io``. Returns an error message or
        None."""
        if h != self._h:
            hc = self.ctrl.p.h
            n = round(h / hc)
            if n < 1 or abs(n * hc - h) > 1e-9 * max(h, 1e-12):
                return (
                    f"communication step {h!r} s is not a positive multiple of the controller's"
                    f" sample period h = {hc!r} s"
                )
            self._h, self._n = h, n
            self._own.validated(h, n)
            if self._native is not None:
                self._native.validated(h, n)
        u = (io.theta_meas, io.q_meas, io.tau_hat, io.q_d, io.q_d_dot, io.q_d_ddot)
        f = math.isfinite
        if not (f(u[0]) and f(u[1]) and f(u[2]) and f(u[3]) and f(u[4]) and f(u[5])):
            return f"an input of the controller is not finite at t = {t:.6g} s: {u}"
        b = self._iov
        b[0], b[1], b[2], b[3], b[4], b[5] = u
        self._run()  # STEPPED: the step and the inputs were checked above
        io.tau_cmd = b[6]
        io.r = b[7]
        io.q_fb = b[8]
        return None

    def native_step(self, slot: dict[str, int]) -> NativeStep:
        """:meth:`advance` callable from C on a buffer of the ports' values (``slot``: port name
        -> index in the buffer), :mod:`mrm_cosim.native_step`. It runs the same kernel on the
        same arrays; it declines a step :meth:`advance` has not validated (another ``h``) and
        non-finite inputs, which :meth:`advance` then reports."""
        if self._native is None:
            self._native = NativeStep.make(
                self._own.address, self.ctrl._p, self.ctrl._s,  # noqa: SLF001
                [slot[n] for n in self.NATIVE_INPUTS], [slot[n] for n in self.NATIVE_OUTPUTS])
            if self._h is not None:
                self._native.validated(self._h, self._n)
        return self._native


@cache
def _native_law():
    """The controller's native step, a numba ``cfunc`` (compiled, or loaded from numba's cache,
    at the first call; the cache keeps it, and its machine code, alive)."""

    @nb.cfunc(SIGNATURE, cache=True)
    def native_law(pp, sp, cp, io, t, h):  # noqa: ARG001 - t: the C signature's
        """:meth:`ControllerCore.advance` on the buffer ``io``: ``cp`` holds the validated
        step, its sample count and the slots of ``NATIVE_INPUTS`` then ``NATIVE_OUTPUTS``."""
        if h != cp[CTX_H]:
            return DECLINED
        th = io[int(cp[CTX_SLOTS])]
        qm = io[int(cp[CTX_SLOTS + 1])]
        tau_hat = io[int(cp[CTX_SLOTS + 2])]
        q_d = io[int(cp[CTX_SLOTS + 3])]
        q_d_dot = io[int(cp[CTX_SLOTS + 4])]
        q_d_ddot = io[int(cp[CTX_SLOTS + 5])]
        f = math.isfinite
        if not (f(th) and f(qm) and f(tau_hat) and f(q_d) and f(q_d_dot) and f(q_d_ddot)):
            return DECLINED
        p = nb.carray(pp, _N_P)
        s = nb.carray(sp, _N_S)
        io[int(cp[CTX_SLOTS + 6])] = _law(p, s, int(cp[CTX_N]), th, qm, tau_hat, q_d, q_d_dot,
                                          q_d_ddot)
        io[int(cp[CTX_SLOTS + 7])] = s[S_R]
        io[int(cp[CTX_SLOTS + 8])] = s[S_Q_FB]
        return STEPPED

    return native_law


class TrajectoryCore:
    """The reference generator of ``params.n`` joints with named outputs."""

    def __init__(self, params: Any) -> None:
        self.traj = SinusoidTrajectory(params)
        n = self.traj.n
        #: output names per joint, (q_d_i, q_d_dot_i, q_d_ddot_i)
        self._names = [(f"q_d_{i}", f"q_d_dot_{i}", f"q_d_ddot_{i}") for i in range(1, n + 1)]

    @staticmethod
    def ports(n: int = N_JOINTS) -> list[Port]:
        """Outputs and parameters of an ``n``-joint reference, in FMU declaration order."""
        params = [
            Port(name, "parameter", unit, desc, "Real", default)
            for name, unit, desc, default in trajectory_params(n).field_info()
        ]
        return (TRAJECTORY_OUTPUTS if n == N_JOINTS else trajectory_outputs(n)) + params

    @classmethod
    def from_values(cls, values: dict[str, Any], n: int | None = None) -> TrajectoryCore:
        """From FMU parameter values; ``n`` joints (default: as many as the names need, at
        least 2, :func:`mrm_cosim.trajectory.joint_count`)."""
        _finite(values)
        n = joint_count(values) if n is None else n
        return cls(trajectory_params(n).from_values(values))

    def write_outputs(self, io: Any, t: float) -> None:
        j = self.traj.joint
        for i, (q, v, a) in enumerate(self._names, 1):
            x = j(i, t)
            setattr(io, q, x[0])
            setattr(io, v, x[1])
            setattr(io, a, x[2])
