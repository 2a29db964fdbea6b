"""The controller and the trajectory behind flat, named ports (what the FMU adapters need).

:class:`ControllerCore` and :class:`TrajectoryCore` hold all the state of one FMU instance;
``fmus/decentralized_controller.py`` and ``fmus/trajectory_generator.py`` only copy values
between them and pythonfmu. No FMI import here.
"""

from __future__ import annotations

import ctypes
import math
from functools import cache
from typing import Any

import numba as nb
import numpy as np

from mrm_cosim.controller.law import _N_P, _N_S, S_Q_FB, S_R, JointController, _law
from mrm_cosim.controller.params import ControllerParams
from mrm_cosim.native_step import (
    _C_TYPE,
    CTX_H,
    CTX_N,
    CTX_SLOTS,
    DECLINED,
    SIGNATURE,
    STEPPED,
    NativeStep,
)
from mrm_cosim.params import ParameterError
from mrm_cosim.ports import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    TRAJECTORY_OUTPUTS,
    Port,
    trajectory_outputs,
)
from mrm_cosim.trajectory import (
    N_COMP,
    N_JOINTS,
    SinusoidTrajectory,
    joint_count,
    trajectory_params,
)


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
        b = self._iov
        b[0], b[1], b[2], b[3], b[4], b[5] = u
        # the native step checks the inputs itself: with the step validated above, it declines
        # only an input that is not finite
        if self._run() == STEPPED:
            io.tau_cmd = b[6]
            io.r = b[7]
            io.q_fb = b[8]
            return None
        return f"an input of the controller is not finite at t = {t:.6g} s: {u}"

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
    """The reference generator of ``params.n`` joints with named outputs.

    The outputs are evaluated by a native step (:meth:`native_step`, a numba ``cfunc`` of the
    sums of :class:`~mrm_cosim.trajectory.SinusoidTrajectory`), called here on a buffer of this
    object's own and by the FMU's native shim on its value buffer: the same machine code on
    every path (:class:`ControllerCore`). It evaluates at ``t + h`` and never declines (the
    reference has no sample period and no inputs).
    """

    def __init__(self, params: Any) -> None:
        self.traj = SinusoidTrajectory(params)
        n = self.traj.n
        #: output names per joint, (q_d_i, q_d_dot_i, q_d_ddot_i)
        self._names = [(f"q_d_{i}", f"q_d_dot_{i}", f"q_d_ddot_{i}") for i in range(1, n + 1)]
        # the parameter array of the native step: t_ramp, n, then per joint its offset, its
        # number of components and their (amplitude, angular frequency, phase), as the
        # Python evaluation keeps them (components of amplitude 0 left out)
        p = np.zeros(_TRAJ_HEAD + n * _TRAJ_STRIDE)
        p[0], p[1], p[2] = self.traj.p.t_ramp, n, 2.0
        for i, (off, comp) in enumerate(self.traj._comp):  # noqa: SLF001
            b = _TRAJ_HEAD + i * _TRAJ_STRIDE
            p[b], p[b + 1] = off, len(comp)
            for k, c in enumerate(comp):
                p[b + 2 + 3 * k:b + 5 + 3 * k] = c
        self._p = p
        self._io = np.zeros(3 * n)
        self._iov = memoryview(self._io)
        self._own = NativeStep.make(_native_trajectory().address, p, p, [],
                                    list(range(3 * n)))
        self._fn = _C_TYPE(self._own.address)
        self._args = [ctypes.c_void_p(a) for a in (*self._own.pointers(), self._io.ctypes.data)]
        self._zero = ctypes.c_double(0.0)
        self._native: NativeStep | None = None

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
        """The reference at ``t`` onto the attributes of ``io`` (the native step at ``t + 0``)."""
        self._fn(*self._args, ctypes.c_double(t), self._zero)
        v = self._iov
        for k, (q, d, a) in enumerate(self._names):
            setattr(io, q, v[3 * k])
            setattr(io, d, v[3 * k + 1])
            setattr(io, a, v[3 * k + 2])

    def native_step(self, slot: dict[str, int]) -> NativeStep:
        """The outputs at ``t + h`` written by C into a buffer of the ports' values (``slot``:
        port name -> index), :mod:`mrm_cosim.native_step`."""
        if self._native is None:
            self._native = NativeStep.make(self._own.address, self._p, self._p, [],
                                           [slot[x] for names in self._names for x in names])
        return self._native


#: the native trajectory's parameter array: t_ramp, n, the exponent 2 of the ramp's
#: ``(1 - u) ** 2`` (read at run time, so that the compiler calls ``pow`` as Python does instead
#: of folding it into ``x * x``: the two differ in the last bit for some ``u``), then per joint
#: offset, count and N_COMP (amplitude, angular frequency, phase)
_TRAJ_HEAD = 3
_TRAJ_STRIDE = 2 + 3 * N_COMP


@cache
def _native_trajectory():
    """The trajectory's native step, a numba ``cfunc`` (see :func:`_native_law`)."""

    @nb.cfunc(SIGNATURE, cache=True)
    def native_trajectory(pp, sp, cp, io, t, h):  # noqa: ARG001 - sp: the C signature's
        """:meth:`SinusoidTrajectory.joint` of every joint at ``t + h`` into ``io`` (the slots
        of q_d_i, q_d_dot_i, q_d_ddot_i after the two context values), the same operations
        in the same order as the Python evaluation."""
        tt = t + h
        tr = pp[0]
        if tr <= 0.0 or tt >= tr:
            s, ds, dds = 1.0, 0.0, 0.0
        elif tt <= 0.0:
            s, ds, dds = 0.0, 0.0, 0.0
        else:
            u = tt / tr
            u2 = u * u
            s = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
            ds = 30.0 * u2 * math.pow(1.0 - u, pp[2]) / tr
            dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (tr * tr)
        for i in range(int(pp[1])):
            b = _TRAJ_HEAD + i * _TRAJ_STRIDE
            g = pp[b]
            dg = 0.0
            ddg = 0.0
            for k in range(int(pp[b + 1])):
                a = pp[b + 2 + 3 * k]
                w = pp[b + 3 + 3 * k]
                ph = pp[b + 4 + 3 * k]
                sn = math.sin(w * tt + ph)
                cs = math.cos(w * tt + ph)
                g += a * sn
                dg += a * w * cs
                ddg -= a * w * w * sn
            o = CTX_SLOTS + 3 * i
            io[int(cp[o])] = s * g
            io[int(cp[o + 1])] = ds * g + s * dg
            io[int(cp[o + 2])] = dds * g + 2.0 * ds * dg + s * ddg
        return STEPPED

    return native_trajectory

