"""The master's stepping loop compiled with numba: the FMI functions called by address.

:class:`~mrm_cosim.cosim.master.Master` loads the FMUs with fmpy and initializes them; the
communication steps then run here, in chunks, as the Python loop of ``master.py`` does them
(same order, same values: the two engines give byte-identical results, a test checks it). The
FMI functions (``fmi2SetReal``, ``fmi2DoStep``, ...) are passed to the compiled loop as numba
first-class functions built from the addresses of fmpy's ctypes functions.

Why: a ctypes call costs about 1 us of Python per FMI call whatever the FMU does, and the paper
scenario makes 17 such calls per 1 ms step. Measured with a pythonfmu slave that does nothing:
``doStep`` + ``getReal`` of 4 values took 4.2 us from a Python loop with preallocated ctypes
buffers and 2.2 us from a compiled one (``benchmarks/cosim_speed.py`` has the whole figures).

The wiring is flattened to arrays, per instance ``i`` (CSR-style, ``ptr[i]:ptr[i + 1]``): the
value references and driving slots of its Real and Integer inputs, the value references and
slots of its published outputs. ``vals`` holds every published value as a float (Integers are
exact in a float up to 2**53).
"""

from __future__ import annotations

import ctypes
import warnings

import numba as nb
import numpy as np
from numba import types
from numba.core.errors import NumbaExperimentalFeatureWarning

with warnings.catch_warnings():
    warnings.simplefilter("ignore", NumbaExperimentalFeatureWarning)
    import numba.experimental.function_type  # noqa: F401 - registers first-class function types

_P = types.uintp
#: ``fmi2DoStep(component, t, h, noSetFMUStatePriorToCurrentPoint)``
SIG_DO = types.intc(_P, types.double, types.double, types.intc)
#: ``fmi2Set/GetReal/Integer(component, vr[], nvr, values[])`` with the pointers as addresses
SIG_IO = types.intc(_P, _P, _P, _P)

#: what failed, for the error message (index into :data:`CALLS`)
CALLS = ("fmi2SetReal", "fmi2SetInteger", "fmi2DoStep", "fmi2GetReal", "fmi2GetInteger")


class CFunction(types.WrapperAddressProtocol):
    """A C function by address and numba signature (numba's wrapper-address protocol)."""

    def __init__(self, fn: ctypes._CFuncPtr, sig: types.Type) -> None:
        self._addr = ctypes.cast(fn, ctypes.c_void_p).value
        self._sig = sig
        self._keep = fn  # the library stays loaded while this object lives

    def __wrapper_address__(self) -> int:
        return self._addr

    def signature(self) -> types.Type:
        return self._sig


@nb.njit(cache=True)
def _set(fn, comp, vr, ptr, buf, i):
    a, b = ptr[i], ptr[i + 1]
    if b == a:
        return 0
    # explicit uintp arithmetic: uint64 + int64 would be a float64 in numba
    return fn(comp, vr.ctypes.data + np.uintp(a * 4), np.uintp(b - a),
              buf.ctypes.data + np.uintp(a * buf.itemsize))


@nb.njit(cache=True)
def _inputs(i, comps, set_r, set_i, vals, ir_ptr, ir_vr, ir_src, ir_buf, ii_ptr, ii_vr, ii_src,
            ii_buf, status):
    for m in range(ir_ptr[i], ir_ptr[i + 1]):
        ir_buf[m] = vals[ir_src[m]]
    st = _set(set_r[i], comps[i], ir_vr, ir_ptr, ir_buf, i)
    if st > 1:
        status[0], status[1], status[2] = st, i, 0
        return False
    for m in range(ii_ptr[i], ii_ptr[i + 1]):
        ii_buf[m] = np.int32(vals[ii_src[m]])
    st = _set(set_i[i], comps[i], ii_vr, ii_ptr, ii_buf, i)
    if st > 1:
        status[0], status[1], status[2] = st, i, 1
        return False
    return True


@nb.njit(cache=True)
def _outputs(i, comps, get_r, get_i, vals, or_ptr, or_vr, or_slot, or_buf, oi_ptr, oi_vr,
             oi_slot, oi_buf, status):
    st = _set(get_r[i], comps[i], or_vr, or_ptr, or_buf, i)
    if st > 1:
        status[0], status[1], status[2] = st, i, 3
        return False
    for m in range(or_ptr[i], or_ptr[i + 1]):
        vals[or_slot[m]] = or_buf[m]
    st = _set(get_i[i], comps[i], oi_vr, oi_ptr, oi_buf, i)
    if st > 1:
        status[0], status[1], status[2] = st, i, 4
        return False
    for m in range(oi_ptr[i], oi_ptr[i + 1]):
        vals[oi_slot[m]] = oi_buf[m]
    return True


@nb.njit(cache=True)
def run_steps(k0, k1, jacobi, acc, t0, t, h, every, comps, dos, set_r, set_i, get_r, get_i,
              ir_ptr, ir_vr, ir_src, ir_buf, ii_ptr, ii_vr, ii_src, ii_buf,
              or_ptr, or_vr, or_slot, or_buf, oi_ptr, oi_vr, oi_slot, oi_buf,
              vals, rec, data, rows, re, status):
    """Communication steps ``k0 .. k1 - 1``; returns ``(k, t, rows)`` after the last completed
    step. On a failed call, ``status`` gets ``(fmi2Status, instance, call, k)`` and the
    function returns at once (``status[0] = 0`` otherwise)."""
    n_inst = every.size
    status[0] = 0
    for k in range(k0, k1):
        if not acc:
            t = t0 + k * h
        status[3] = k
        for i in range(n_inst):
            if k % every[i] != 0:
                continue
            if not _inputs(i, comps, set_r, set_i, vals, ir_ptr, ir_vr, ir_src, ir_buf, ii_ptr,
                           ii_vr, ii_src, ii_buf, status):
                return k, t, rows
            st = dos[i](comps[i], t, every[i] * h, np.intc(1))
            if st > 1:
                status[0], status[1], status[2] = st, i, 2
                return k, t, rows
            if not jacobi and not _outputs(i, comps, get_r, get_i, vals, or_ptr, or_vr,
                                           or_slot, or_buf, oi_ptr, oi_vr, oi_slot, oi_buf,
                                           status):
                return k, t, rows
        if jacobi:
            for i in range(n_inst):
                if (k + 1) % every[i] == 0 and not _outputs(
                        i, comps, get_r, get_i, vals, or_ptr, or_vr, or_slot, or_buf, oi_ptr,
                        oi_vr, oi_slot, oi_buf, status):
                    return k, t, rows
        if acc:
            t += h
        if (k + 1) % re == 0:
            for c in range(rec.size):
                data[rows, c] = vals[rec[c]]
            rows += 1
    return k1, t, rows


class CompiledLoop:
    """The flattened wiring of a list of initialized master instances, and its stepping."""

    def __init__(self, insts: list, vals: list, rec_slots: list[int], jacobi: bool,
                 acc: bool) -> None:
        def csr(pairs_of, dtype):
            ptr = np.zeros(len(insts) + 1, dtype=np.int64)
            vr, other = [], []
            for i, inst in enumerate(insts):
                pairs = pairs_of(inst)
                ptr[i + 1] = ptr[i] + len(pairs)
                vr += [p[0] for p in pairs]
                other += [p[1] for p in pairs]
            n = max(len(vr), 1)  # never a zero-length buffer (its address is passed)
            return (ptr, np.array(vr + [0] * (n - len(vr)), dtype=np.uint32),
                    np.array(other + [0] * (n - len(other)), dtype=np.int64),
                    np.zeros(n, dtype=dtype))

        self.ir = csr(lambda x: x.in_r, np.float64)
        self.ii = csr(lambda x: x.in_i, np.int32)
        self.or_ = csr(lambda x: x.out_r, np.float64)
        self.oi = csr(lambda x: x.out_i, np.int32)
        self.every = np.array([x.every for x in insts], dtype=np.int64)
        self.comps = np.array([ctypes.cast(x.c, ctypes.c_void_p).value for x in insts],
                              dtype=np.uintp)
        self.dos = tuple(CFunction(x._do, SIG_DO) for x in insts)  # noqa: SLF001
        self.set_r = tuple(CFunction(x._set_r, SIG_IO) for x in insts)  # noqa: SLF001
        self.set_i = tuple(CFunction(x._set_i, SIG_IO) for x in insts)  # noqa: SLF001
        self.get_r = tuple(CFunction(x._get_r, SIG_IO) for x in insts)  # noqa: SLF001
        self.get_i = tuple(CFunction(x._get_i, SIG_IO) for x in insts)  # noqa: SLF001
        self.vals = np.array([float(v) for v in vals], dtype=np.float64)
        self.rec = np.array(rec_slots, dtype=np.int64)
        self.jacobi, self.acc = bool(jacobi), bool(acc)
        self.status = np.zeros(4, dtype=np.int64)

    def run(self, k0: int, k1: int, t0: float, t: float, h: float, data: np.ndarray,
            rows: int, re: int) -> tuple[int, float, int]:
        """Steps ``k0 .. k1 - 1``; see :func:`run_steps`. ``self.status[0] > 1`` on failure."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumbaExperimentalFeatureWarning)
            return run_steps(k0, k1, self.jacobi, self.acc, t0, t, h, self.every, self.comps,
                             self.dos, self.set_r, self.set_i, self.get_r, self.get_i,
                             *self.ir, *self.ii, *self.or_, *self.oi,
                             self.vals, self.rec, data, rows, re, self.status)
