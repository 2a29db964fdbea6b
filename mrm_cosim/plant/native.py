"""The plant's communication step as a native step (:mod:`mrm_cosim.native_step`).

The MRMPlant FMU's native shim calls a numba ``cfunc`` on its value buffer instead of entering
Python for ``fmi2DoStep`` (docs/native_hosts.md, "Native steps"). For the plant that function
copies the held command from the buffer into the stepper's array, runs the stepper's own
compiled step (``arm_stepper.step_io`` for the N-joint plant, ``stepper.step_io`` for the 2-DOF
reference plant: the checks, the samples, the sensors) and copies the outputs into the buffer.

It steps only what the Python step would step without a word. Anything else is *declined with
nothing changed*, and the slave's Python step then decides, logs and fails exactly as before:

* a step size other than the one the Python step completed last (``ctx[CTX_H]``: the FMU's own
  checks of a step, e.g. its longest step, ran in Python for that size);
* whatever ``step_io`` does not report as done: a step size that is not a whole number of
  sample periods, a non-finite command, the noise block used up (the Python step draws the next
  one from the stepper's generator), a state that diverged, an exception inside the kernel.
  The function saves the part of the stepper's array a step writes (everything before the
  parameters: state, warm start, outputs, clock, noise counter, command; ``layout()``'s
  ``0 .. p``) before it calls the kernel and puts it back when the kernel did not return OK, so
  that a failure inside the samples (divergence) leaves the state as it was at the start of the
  step. Measured: the copy is 65 ns at 6 joints (119 doubles), against 70-80 us of kernel.

The FMU's Python step runs the same function (:meth:`ArmNative.step`, through ctypes, on a
context of its own whose "buffer" is the stepper's array), so that every step the FMU makes, by
the shim or by Python, executes the same machine code (except a step that fails before or in
the kernel, a NaN size or an exception, which runs the stepper's own step to report it): the
plant's kernels are compiled with ``fastmath`` contraction and reassociation, and the same
kernel compiled into another call context (numba's dispatcher) may round differently in the
last bit. After a failed step the stepper's state is therefore the step's start (the stepper
called directly leaves it at the last sane sample); the FMU is then in the error state and no
host can see the difference (the outputs are those of the last good step either way).

No FMI import here.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cache
from typing import Any

import numba as nb
import numpy as np

from mrm_cosim.native_step import CTX_H, CTX_SLOTS, DECLINED, SIGNATURE, STEPPED, NativeStep
from mrm_cosim.plant import arm_stepper as _arm
from mrm_cosim.plant import stepper as _two
from mrm_cosim.plant.arm_stepper import step_io as arm_step_io
from mrm_cosim.plant.stepper import _NOISE_BLOCK as BLOCK  # the 2-DOF stepper's noise rows
from mrm_cosim.plant.stepper import NEED_NOISE, OK, W_OUT, W_SIZE, W_T, step_problem
from mrm_cosim.plant.stepper import step_io as two_step_io

# The kernels are module globals, not closure variables of the cfuncs: numba keys a cached
# closure on its variables' pickle, which for a dispatcher differs in every process (a cache
# miss, a recompilation of seconds, at every start).

#: ``step_io``'s code when the kernel raised (caught in the native step: a ``cfunc`` that
#: raises would print the exception and return 0, "stepped")
RAISED = -1
#: the code of a step declined before the kernel ran (its size is not the validated one; for
#: the Python step's own context only a NaN size, which equals nothing)
NOT_RUN = -2

# The N-joint native step's parameter array ``p``: the last step's ``step_io`` code, the joints,
# layout() offsets of the command and the outputs, the number of outputs, the length of the
# saved head (layout()'s ``p``) and of the whole array, then room for the saved head.
A_RC, A_N, A_CMD, A_OUT, A_N_OUT, A_KEEP, A_SIZE, A_SAVED = range(8)


@cache
def _native_arm():
    """The N-joint plant's native step, a numba ``cfunc`` (compiled, or loaded from numba's
    cache, at the first call; the cache keeps it, and its machine code, alive)."""

    @nb.cfunc(SIGNATURE, cache=True)
    def native_arm(pp, sp, cp, io, t, h):  # noqa: ARG001 - t: the stepper keeps its clock
        """``ArmStepper.step`` on the buffer ``io``: ``cp`` holds the step the Python step
        completed last and the slots of tau_cmd_1..N then of the outputs (``output_names``
        order), ``sp`` is the stepper's array, ``pp`` the layout above."""
        pp[A_RC] = NOT_RUN
        if h != cp[CTX_H]:
            return DECLINED
        n = int(pp[A_N])
        cmd = int(pp[A_CMD])
        keep = int(pp[A_KEEP])
        a = nb.carray(sp, int(pp[A_SIZE]))
        for i in range(keep):
            pp[A_SAVED + i] = a[i]
        for j in range(n):
            a[cmd + j] = io[int(cp[CTX_SLOTS + j])]
        try:
            rc = arm_step_io(a, n, h)
        except Exception:  # noqa: BLE001 - see RAISED
            rc = RAISED
        pp[A_RC] = rc
        if rc != OK:
            for i in range(keep):
                a[i] = pp[A_SAVED + i]
            return DECLINED
        out = int(pp[A_OUT])
        for k in range(int(pp[A_N_OUT])):
            io[int(cp[CTX_SLOTS + n + k])] = a[out + k]
        return STEPPED

    return native_arm


# The 2-DOF native step's parameter array ``p``: the last code, the parameter vector's length,
# the noise rows drawn (0 before the first block), then the saved work array (``W_SIZE``), a
# copy of the stepper's parameter vector and of its noise block (``_NOISE_BLOCK`` x 2).
B_RC, B_N_P, B_ROWS, B_SAVED = range(4)


@cache
def _native_two():
    """The 2-DOF reference plant's native step (see :func:`_native_arm`)."""

    @nb.cfunc(SIGNATURE, cache=True)
    def native_two(pp, sp, cp, io, t, h):  # noqa: ARG001 - t: the stepper keeps its clock
        """``PlantStepper.advance`` on the buffer ``io``: ``cp`` holds the step the Python step
        completed last and the slots of tau_cmd_1, tau_cmd_2, then of the outputs
        (``OUTPUT_NAMES`` order), ``sp`` is the stepper's work array, ``pp`` the layout above."""
        pp[B_RC] = NOT_RUN
        if h != cp[CTX_H]:
            return DECLINED
        n_p = int(pp[B_N_P])
        base = B_SAVED + W_SIZE
        v = nb.carray(pp, base + n_p + 2 * BLOCK)
        w = nb.carray(sp, W_SIZE)
        for i in range(W_SIZE):
            v[B_SAVED + i] = w[i]
        noise = v[base + n_p:base + n_p + 2 * int(pp[B_ROWS])].reshape((int(pp[B_ROWS]), 2))
        try:
            rc = two_step_io(w, v[base:base + n_p], noise, io[int(cp[CTX_SLOTS])],
                         io[int(cp[CTX_SLOTS + 1])], h)
        except Exception:  # noqa: BLE001 - see RAISED
            rc = RAISED
        pp[B_RC] = rc
        if rc != OK:
            for i in range(W_SIZE):
                w[i] = v[B_SAVED + i]
            return DECLINED
        for k in range(W_T - W_OUT):
            io[int(cp[CTX_SLOTS + 2 + k])] = w[W_OUT + k]
        return STEPPED

    return native_two


class _PlantNative(ABC):
    """What the N-joint and the 2-DOF plant share: the Python step through the native step on
    a context of its own, and the native step handed to the shim. A subclass sets the arrays
    and calls :meth:`_setup`, and says how to draw noise and what the command is."""

    _stepper: Any
    _pp: np.ndarray  # the native step's p
    _state: np.ndarray  # its s: the stepper's array
    _rc: int  # the index of the step_io code in _pp

    def _setup(self, address: int, inputs: list[int], outputs: list[int],
               io: np.ndarray) -> None:
        self._address = address
        #: the Python step's native step: the inputs and outputs are read from and written to
        #: ``io`` (the stepper's array for the N-joint plant, a small array for the 2-DOF one)
        self._own = NativeStep.make(address, self._pp, self._state, inputs, outputs)
        self._run = self._own.caller(io)
        self._h: float | None = None  # the size the own context was last set to
        self._native: NativeStep | None = None  # the one handed to the shim
        self._native_h: float | None = None  # the size it may step
        self._hs = float(self._stepper._hs)  # noqa: SLF001 - the sample period

    @abstractmethod
    def _refill(self, h: float) -> None:
        """Draw the noise a step of ``h`` needs (``step_io`` returned NEED_NOISE)."""

    @abstractmethod
    def _command(self) -> tuple[float, ...]:
        """The command of the step, for the message of a non-finite one."""

    @abstractmethod
    def _python_step(self, t: float, h: float) -> str | None:
        """The stepper's own step (it raises what the kernel raised)."""

    def _run_step(self, t: float, h: float) -> str | None:
        """One step of ``h`` through the native step, the command in place: an error message
        or None."""
        if h != self._h:
            # any size: the kernel checks it (and derives its samples: the count is not read)
            self._own.validated(h, 0)
            self._h = h
        if self._run() == STEPPED:
            if self._native is not None and h != self._native_h:
                # completed in Python, after the FMU's checks: the shim may step this size now
                self._native.validated(h, round(h / self._hs))
                self._native_h = h
            return None
        rc = int(self._pp[self._rc])
        if rc == NEED_NOISE:
            self._refill(h)
            return self._run_step(t, h)
        if rc in (RAISED, NOT_RUN):
            # the state is as it was: the stepper's own step raises the kernel's exception, or
            # refuses the size (NaN), and the FMU logs that as before there was a native step
            return self._python_step(t, h)
        return step_problem(rc, t, h, self._hs, self._command())

    def native_step(self, slot: dict[str, int]) -> NativeStep:
        """The native step on the shim's buffer (``slot``: port name -> index in the buffer);
        it steps the size the Python step completed last (none yet: it declines every step
        until Python has made one)."""
        if self._native is None:
            self._native = NativeStep.make(self._address, self._pp, self._state,
                                           [slot[x] for x in self._in_names],
                                           [slot[x] for x in self._out_names])
        return self._native


class ArmNative(_PlantNative):
    """The N-joint plant's step for the FMU: :meth:`step` is :meth:`ArmStepper.step` run
    through the native step, :meth:`native_step` the same function on the shim's buffer."""

    def __init__(self, stepper: _arm.ArmStepper) -> None:
        n = stepper.n
        lay = _arm.layout(n)
        keep = lay["p"]  # everything a step writes: state .. command
        n_out = len(stepper.output_names(n))
        if lay["cmd"] + n > keep or lay["out"] + n_out > keep:
            raise ValueError("the stepper's layout puts the command or the outputs after its "
                             "parameters: the native step would not restore them")
        self._stepper = stepper
        self._in_names = [f"tau_cmd_{i}" for i in range(1, n + 1)]
        self._out_names = stepper.output_names(n)
        self._state = stepper.a
        self._pp = np.zeros(A_SAVED + keep)
        self._pp[[A_N, A_CMD, A_OUT, A_N_OUT, A_KEEP, A_SIZE]] = (
            n, lay["cmd"], lay["out"], n_out, keep, lay["size"])
        self._rc = A_RC
        # the Python step's context: its "buffer" is the stepper's own array (the command and
        # the outputs are copied onto themselves)
        self._setup(_native_arm().address, [lay["cmd"] + j for j in range(n)],
                    [lay["out"] + k for k in range(n_out)], stepper.a)

    def step(self, t: float, h: float) -> str | None:
        """:meth:`ArmStepper.step` (the command in ``stepper.cmd``): an error message or
        None; after an error the state is the step's start (module doc)."""
        return self._run_step(t, h)

    def _refill(self, h: float) -> None:
        self._stepper.draw_noise(h)

    def _command(self) -> tuple[float, ...]:
        return tuple(self._stepper.cmd.tolist())

    def _python_step(self, t: float, h: float) -> str | None:
        return self._stepper.step(t, h)


class TwoDofNative(_PlantNative):
    """The 2-DOF reference plant's step for the FMU (:class:`ArmNative` for
    :class:`mrm_cosim.plant.stepper.PlantStepper`): :meth:`advance` is
    :meth:`PlantStepper.advance` run through the native step."""

    def __init__(self, stepper: _two.PlantStepper) -> None:
        self._stepper = stepper
        self._in_names = ["tau_cmd_1", "tau_cmd_2"]
        self._out_names = list(_two.OUTPUT_NAMES)
        self._state = stepper.w
        n_p = stepper.p.size
        self._base = B_SAVED + W_SIZE
        self._pp = np.zeros(self._base + n_p + 2 * BLOCK)
        self._pp[B_N_P] = n_p
        self._pp[self._base:self._base + n_p] = stepper.p  # fixed once the stepper is made
        self._rc = B_RC
        n_out = W_T - W_OUT
        self._io = np.zeros(2 + n_out)  # the Python step's buffer: the commands, the outputs
        self._iov = memoryview(self._io)
        self._copy_noise()
        self._setup(_native_two().address, [0, 1], list(range(2, 2 + n_out)), self._io)

    def _copy_noise(self) -> None:
        noise = self._stepper._noise  # noqa: SLF001 - its current block, copied for C
        o = self._base + int(self._pp[B_N_P])
        self._pp[o:o + noise.size] = noise.ravel()
        self._pp[B_ROWS] = noise.shape[0]

    def advance(self, tau_cmd_1: float, tau_cmd_2: float, t: float, h: float) -> str | None:
        """:meth:`PlantStepper.advance`: an error message or None; after an error the state is
        the step's start (module doc)."""
        v = self._iov
        v[0] = tau_cmd_1
        v[1] = tau_cmd_2
        return self._run_step(t, h)

    def _refill(self, h: float) -> None:
        self._stepper.draw_noise(h)
        self._copy_noise()

    def _command(self) -> tuple[float, ...]:
        return (self._iov[0], self._iov[1])

    def _python_step(self, t: float, h: float) -> str | None:
        return self._stepper.advance(self._iov[0], self._iov[1], t, h)


def plant_native(stepper: _arm.ArmStepper | _two.PlantStepper) -> ArmNative | TwoDofNative:
    """The FMU's step of ``stepper`` through the native step (either plant)."""
    return TwoDofNative(stepper) if isinstance(stepper, _two.PlantStepper) else ArmNative(stepper)
