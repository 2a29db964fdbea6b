"""A communication step callable from C: the contract between a numerical core and a C caller.

The FMUs' native shim (``mrm_cosim/fmi/native/shim.c.in``, docs/native_hosts.md "The value
buffer") keeps each instance's Real inputs and outputs in a buffer of doubles. For a core whose
step is a numba kernel on float64 arrays (the controller's ``_law``, the estimator's ``_step``),
the shim can run a communication step without entering Python: it calls a numba ``cfunc`` of
signature :data:`SIGNATURE`::

    int32 step(double *p, double *s, double *ctx, double *io, double t, double h)

on the core's parameter array ``p``, its state array ``s``, a context array ``ctx`` (the
communication step the core has validated and the buffer slots of its ports, layout ``CTX_*``)
and the buffer ``io``. It returns :data:`STEPPED` (the step is done, the outputs are in ``io``)
or :data:`DECLINED` (nothing was changed): the step size is not the one validated last, or an
input is not finite. The caller then runs the core's Python step, which checks, logs and fails
exactly as without the kernel, so that the kernel never needs to produce a message.

No FMI import here: a core offers a :class:`NativeStep`, an FMU adapter hands it to the shim.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from numba import types

_D = types.CPointer(types.float64)
#: ``int32 step(double *p, double *s, double *ctx, double *io, double t, double h)``
SIGNATURE = types.int32(_D, _D, _D, _D, types.float64, types.float64)

#: return values of a native step
STEPPED, DECLINED = 0, 1

#: context array: the communication step the Python step validated last (NaN: none yet, every
#: step is declined), its number of sample periods, then the buffer slot of each input and each
#: output, in the order the kernel documents
CTX_H, CTX_N, CTX_SLOTS = 0, 1, 2

#: the C type for calls from Python: no ``argtypes`` (ctypes converts nothing per call, the
#: arguments are ctypes objects made once: 1.3 us a call against 2.1 us with a prototype)
_C_TYPE = ctypes.CFUNCTYPE(ctypes.c_int32)


@dataclass(eq=False)
class NativeStep:
    """A core's C-callable step: the ``cfunc``'s address and the arrays it works on.

    The arrays are the core's own (``p``, ``s``: the kernel and the core's Python methods see
    the same state) and must stay alive and in place while the address is in use: this object
    holds them, its owner holds it.
    """

    address: int
    p: np.ndarray
    s: np.ndarray
    ctx: np.ndarray
    #: the validated step as a C double, for :meth:`caller`
    _h: ctypes.c_double = field(default_factory=lambda: ctypes.c_double(np.nan))

    @classmethod
    def make(cls, address: int, p: np.ndarray, s: np.ndarray, inputs: list[int],
             outputs: list[int]) -> NativeStep:
        """With the buffer slots of the inputs and outputs; no step validated yet."""
        ctx = np.array([np.nan, 0.0, *inputs, *outputs], dtype=np.float64)
        for a in (p, s):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("a native step needs C-contiguous float64 arrays")
        return cls(int(address), p, s, ctx)

    def validated(self, h: float, n: int) -> None:
        """The Python step accepted the communication step ``h`` of ``n`` sample periods: the
        kernel may run steps of exactly this ``h``."""
        self.ctx[CTX_H] = h
        self.ctx[CTX_N] = n
        self._h.value = h

    def pointers(self) -> tuple[int, int, int]:
        """The addresses of ``p``, ``s`` and ``ctx``."""
        return self.p.ctypes.data, self.s.ctypes.data, self.ctx.ctypes.data

    def caller(self, io: np.ndarray) -> Callable[[], int]:
        """``run()``: one step of the validated size (:meth:`validated`) on the buffer ``io``
        (float64, C-contiguous, kept alive by the caller), called from Python; returns
        :data:`STEPPED` or :data:`DECLINED`. The kernels do not read ``t`` (0 is passed)."""
        if io.dtype != np.float64 or not io.flags.c_contiguous:
            raise ValueError("a native step needs a C-contiguous float64 buffer")
        args = [ctypes.c_void_p(a) for a in (*self.pointers(), io.ctypes.data)]
        # a partial of the ctypes function: no Python frame per call
        return partial(_C_TYPE(self.address), *args, ctypes.c_double(0.0), self._h)
