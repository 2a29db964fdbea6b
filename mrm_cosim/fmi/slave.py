"""Support for the thin pythonfmu adapters in ``fmus/``: :class:`MrmSlave` and :func:`declare`.

Rules the adapters follow (each learned from a host; ``docs/fmu_errors.md`` has the evidence):

* outputs are declared ``initial="exact"`` so that fmpy's validation finds no missing
  ``ModelStructure/InitialUnknowns`` (pythonfmu issue 193);
* all state lives in the instance (pythonfmu issue 228: instances share the module);
* **no exception ever leaves a slave method.** pythonfmu 0.7's binary answers a Python exception
  with fmi2Fatal and, in ``handle_py_exception``, drops one reference to the instance, its class
  and its log queue without forgetting the pointers: the next failure, ``fmi2FreeInstance`` or
  a garbage collection then frees live objects twice (the SIGSEGVs and "corrupted double-linked
  list" of issue 11). The binary has no other way to return fmi2Error, so a failure is reported
  as pythonfmu allows without an exception: a log line with status fmi2Error naming the problem,
  and ``fmi2Discard`` (with ``fmi2Terminated`` true) from every later ``fmi2DoStep`` until
  ``fmi2Reset`` (the *error state*). Outputs keep their last finite values.

The FMU's native shim (``mrm_cosim.fmi.native``, when the build had a C compiler) turns that log
line into fmi2Error for the call that logged it and keeps its own error state; it also refuses
forbidden ``fmi2Set*`` calls before they reach Python. The checks here stay for FMUs without it.
The shim also offers each slave a buffer of its Real input and output values
(:func:`attach_buffer`, docs/native_hosts.md "The value buffer"), from which it answers
``fmi2GetReal``/``fmi2SetReal`` without entering Python: a slave that accepts it reads its inputs
from the buffer when it needs them and writes its outputs there (:class:`ValueBuffer`).
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
from abc import ABCMeta, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from operator import attrgetter
from pathlib import Path
from types import FunctionType
from typing import Any

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from mrm_cosim.ports import MAX_SAMPLES_PER_STEP, Port


def declare(slave: Fmi2Slave, ports: Iterable[Port],
            getters: Mapping[str, Callable[[], float]] | None = None) -> None:
    """Create an attribute per port (its start value) and register it with pythonfmu.

    ``getters`` maps output names to zero-argument callables that pythonfmu calls instead of
    reading the attribute (the plant serves its outputs from one list updated per step).
    """
    getters = getters or {}
    starts = instance_start_values(getattr(slave, "resources", None))
    slave._mrm_in = {}  # vr -> attribute of a Real input (fast_set_real)
    slave._mrm_out = {}  # vr -> attribute of a Real output kept as an attribute (fast_get_real)
    slave._mrm_fixed = {}  # vr -> name, for what a host may not set after initialization
    slave._mrm_outputs = {}  # vr -> name, for what a host may never set (the outputs)
    io: dict[int, tuple[bool, Callable[[Any], float], str]] = {}  # Real ports, for the buffer
    for p in ports:
        kind = Integer if p.type == "Integer" else Real
        start = starts.get(p.name, p.start) if p.causality != "output" else p.start
        setattr(slave, p.name, int(start) if p.type == "Integer" else float(start))
        extra = {"getter": getters[p.name]} if p.name in getters else {}
        desc = f"{p.description} [{p.unit}]"
        if p.causality == "input":
            var = kind(p.name, causality=Fmi2Causality.input,
                       variability=Fmi2Variability.continuous, description=desc)
        elif p.causality == "output":
            var = kind(p.name, causality=Fmi2Causality.output,
                       variability=Fmi2Variability.continuous if p.type == "Real"
                       else Fmi2Variability.discrete,
                       initial=Fmi2Initial.exact, description=desc, **extra)
        else:
            var = kind(p.name, causality=Fmi2Causality.parameter,
                       variability=Fmi2Variability.fixed, description=desc)
        slave.register_variable(var)
        if p.causality != "input":
            slave._mrm_fixed[var.value_reference] = f"{p.name} is {_ARTICLE[p.causality]}"
        if p.causality == "output":
            slave._mrm_outputs[var.value_reference] = f"{p.name} is {_ARTICLE[p.causality]}"
        if p.type == "Real" and p.causality == "input":
            slave._mrm_in[var.value_reference] = p.name
            io[var.value_reference] = (True, attrgetter(p.name), p.name)
        elif p.type == "Real" and p.causality == "output":
            if p.name not in getters:
                slave._mrm_out[var.value_reference] = p.name
            read = (attrgetter(p.name) if p.name not in getters
                    else (lambda _slave, g=getters[p.name]: g()))
            io[var.value_reference] = (False, read, p.name)
    slave._mrm_buf = attach_buffer(slave, io)


class _Offer(ctypes.Structure):
    """The shim's ``mrm_offer`` (``shim.c.in``): the value buffer of the instance being made."""

    _fields_ = [("version", ctypes.c_uint32), ("n", ctypes.c_uint32),
                ("vrs", ctypes.POINTER(ctypes.c_uint32)),
                ("is_input", ctypes.POINTER(ctypes.c_ubyte)),
                ("values", ctypes.POINTER(ctypes.c_double)), ("served", ctypes.c_int32),
                ("step_func", ctypes.c_void_p), ("step_self", ctypes.c_void_p),
                ("kernel", ctypes.c_void_p), ("k_p", ctypes.c_void_p),
                ("k_s", ctypes.c_void_p), ("k_ctx", ctypes.c_void_p)]


#: the layout of :class:`_Offer` this module reads (``OFFER_VERSION`` in ``shim.c.in``)
OFFER_VERSION = 2
#: set to 0, the slaves decline the shim's value buffer (every call goes through pythonfmu, as
#: before the buffer; for comparing the two paths)
ENV_BUFFER = "MRM_COSIM_SHIM_BUFFER"
#: set to 0, the slaves that accept the buffer do not hand the shim their native step
#: (``mrm_cosim.native_step``): every step enters Python (for comparing the two paths)
ENV_NATIVE = "MRM_COSIM_NATIVE_STEP"


class ValueBuffer:
    """The shim's buffer of one instance's Real inputs and outputs, seen from the slave.

    ``values`` is the C array as a memoryview of doubles (its fastest element access from
    Python), ``array`` the same memory as numpy. The slave's port attributes stay what its code
    reads and writes; :meth:`pull` copies the inputs the host has set into them, :meth:`push`
    the outputs into the buffer. The slave is passed in, not kept here. The memory is the
    shim's: it is freed at ``fmi2FreeInstance``, after pythonfmu has released the slave (a
    slave left in a reference cycle until the next garbage collection never touches it again).
    """

    __slots__ = ("values", "array", "inputs", "outputs", "slot", "offer", "_plain", "_attrs")

    def __init__(self, values: ctypes.Array, layout: list[tuple[int, bool]],
                 io: Mapping[int, tuple[bool, Callable[[Any], float], str]],
                 owner: type, offer: _Offer | None = None) -> None:
        import numpy as np

        #: the shim's offer (its memory is the shim's instance record), for the native step
        self.offer = offer
        self.values = memoryview(values).cast("B").cast("d")
        self.array = np.frombuffer(values, dtype=np.float64)
        #: (attribute, slot) of each input; (slot, reader) of each output
        self.inputs = [(io[vr][2], i) for i, (vr, is_in) in enumerate(layout) if is_in]
        self.outputs = [(i, io[vr][1]) for i, (vr, is_in) in enumerate(layout) if not is_in]
        #: name -> slot
        self.slot = {io[vr][2]: i for i, (vr, _) in enumerate(layout)}
        # the inputs are plain instance attributes (no descriptor of the class in the way of
        # the instance's __dict__, written directly: 0.65 -> 0.43 us for 3 inputs)
        self._plain = not any(hasattr(owner, n) for n, _ in self.inputs)
        # (slot, attribute) of each output, if every output is an attribute
        outs = [(i, io[vr][2], io[vr][1]) for i, (vr, is_in) in enumerate(layout) if not is_in]
        self._attrs = ([(i, n) for i, n, _ in outs]
                       if all(isinstance(read, attrgetter) for _, _, read in outs) else None)

    def pull(self, slave: Any) -> None:
        """The inputs' values in the buffer onto ``slave``'s attributes."""
        v = self.values
        if self._plain:
            d = slave.__dict__
            for name, i in self.inputs:
                d[name] = v[i]
        else:
            for name, i in self.inputs:
                setattr(slave, name, v[i])

    def pull_outputs(self, slave: Any) -> None:
        """The outputs' values in the buffer onto ``slave``'s attributes (after native steps,
        which write the buffer only; outputs served by getters are the slave's to refresh)."""
        if self._attrs is not None:
            v = self.values
            for i, name in self._attrs:
                setattr(slave, name, v[i])

    def arm(self, native: Any) -> bool:
        """Hand the shim a native step (:class:`mrm_cosim.native_step.NativeStep`): from now
        on its ``fmi2DoStep`` calls it on this buffer, and enters Python only when it declines.
        False (nothing handed) without an offer."""
        o = self.offer
        if o is None:
            return False
        o.k_p, o.k_s, o.k_ctx = native.pointers()
        o.kernel = native.address
        return True

    def push(self, slave: Any) -> None:
        """``slave``'s output values into the buffer."""
        v = self.values
        attrs = self._attrs
        if attrs is not None:
            for i, name in attrs:
                v[i] = getattr(slave, name)
        else:
            for i, read in self.outputs:
                v[i] = read(slave)


def attach_buffer(slave: Fmi2Slave, io: Mapping[int, tuple[bool, Callable[[Any], float], str]]
                  ) -> ValueBuffer | None:
    """Accept the value buffer the FMU's native shim offers while it creates this slave.

    The shim (``shim.c.in``) offers, during ``fmi2Instantiate`` and ``fmi2Reset``, a buffer
    with one slot per Real input and output of ``modelDescription.xml``; it is accepted only if
    those are exactly this slave's Real ports ``io`` (value reference -> (is an input, reader of
    the value, attribute name)). The slave's current values (start values) are written into it
    and the shim told that it may answer ``fmi2GetReal`` and ``fmi2SetReal`` of these variables
    from it from now on, and call :meth:`MrmSlave._mrm_direct_step` for ``fmi2DoStep``.

    Returns
    -------
    ValueBuffer or None
        None when there is nothing to accept: no shim (an FMU built without a C compiler, FMI
        3, the slave used from Python directly), another layout, no Real ports, or
        ``MRM_COSIM_SHIM_BUFFER=0`` in the environment; the slave then works through
        pythonfmu's calls only.
    """
    res = getattr(slave, "resources", None)
    if (not res or not io or not sys.platform.startswith("linux")
            or os.environ.get(ENV_BUFFER, "1").strip() == "0"):
        return None
    lib_path = Path(res).parent / "binaries" / "linux64" / f"{type(slave).__name__}.so"
    try:  # the shim the host has loaded (RTLD_NOLOAD: never load a second copy)
        lib = ctypes.CDLL(str(lib_path), mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
    except OSError:  # not loaded from there
        return None
    try:
        offer = lib.mrm_shim_offer
        offer.restype = ctypes.POINTER(_Offer)
        offer.argtypes = []
        p = offer()
    except AttributeError:  # pythonfmu's own binary (an FMU without the shim)
        p = None
    finally:
        # give back the reference RTLD_NOLOAD took: the host alone decides when the library
        # goes (a host that unloads the FMU, as fmpy's simulate_fmu does, still can)
        import _ctypes

        _ctypes.dlclose(lib._handle)  # noqa: SLF001
    if not p:
        return None
    o = p.contents
    if o.version != OFFER_VERSION or o.n == 0:
        return None
    layout = [(int(o.vrs[i]), bool(o.is_input[i])) for i in range(o.n)]
    if layout != sorted((vr, is_in) for vr, (is_in, _, _) in io.items()):
        return None
    values = (ctypes.c_double * o.n).from_address(ctypes.addressof(o.values.contents))
    buf = ValueBuffer(values, layout, io, type(slave), o)
    for name, i in buf.inputs:
        values[i] = getattr(slave, name)
    buf.push(slave)
    step = getattr(type(slave), "_mrm_direct_step", None)
    if step is not None:  # borrowed: the class holds the function, pythonfmu the slave
        o.step_func, o.step_self = id(step), id(slave)
    o.served = 1
    return buf


#: a step must start at the end of the last one to this relative tolerance (of max(1 s, |t|));
#: ``TIME_TOLERANCE`` in ``shim.c.in``
TIME_TOLERANCE = 1e-9

#: per-instance start values in an FMU's resources (``mrm_cosim.cosim.ssp``: an SSP carries one
#: FMU per instance, so that hosts that ignore SSP parameter bindings still run the scenario)
START_VALUES = "start_values.json"


def instance_start_values(resources: str | None) -> dict[str, float]:
    """The start values an FMU copy carries in ``resources/start_values.json`` (none: {})."""
    if not resources:
        return {}
    import json
    from pathlib import Path

    f = Path(resources) / START_VALUES
    if not f.is_file():
        return {}
    try:
        values = json.loads(f.read_text())
    except (OSError, ValueError):
        return {}  # a broken file is the exporter's bug; the declared defaults hold
    return {k: v for k, v in values.items() if isinstance(v, int | float)
            and not isinstance(v, bool)} if isinstance(values, dict) else {}


_ARTICLE = {"output": "an output", "parameter": "a fixed parameter"}

_EXIT_GUARDED: set[str] = set()  # binaries whose exit handler is registered (one per library)


def guard_exit(library: object) -> bool:
    """Work around pythonfmu's double release of its interpreter state at process exit.

    pythonfmu's binaries (0.7 for FMI 2, pythonfmu3 0.3 for FMI 3) keep their interpreter state
    in a global ``std::shared_ptr`` whose C++ destructor runs among the exit handlers, and an ELF
    destructor resets the same, already destroyed, pointer again in ``_dl_fini``: a write into
    freed heap that aborts the host later ("corrupted double-linked list", SIGABRT;
    docs/native_hosts.md, "The crash at exit"). In a Python host, ``atexit`` runs in
    ``Py_Finalize``, before the C exit handlers: calling the binary's exported
    ``finalizePythonInterpreter`` there empties the pointer while it is alive, and both later
    releases find it empty. The ``ctypes`` handle also keeps the library loaded until then.

    Parameters
    ----------
    library
        Path of the pythonfmu binary the host has loaded (it is never loaded here).

    Returns
    -------
    bool
        Whether the handler is registered for this binary (False: not loaded, not Linux, or no
        such export, e.g. the native shim, which does this itself).
    """
    key = str(library)
    if key in _EXIT_GUARDED:
        return True
    if not sys.platform.startswith("linux"):
        return False
    import atexit
    import os

    try:  # the library the host has loaded (RTLD_NOLOAD: never load a second copy)
        lib = ctypes.CDLL(key, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        release = lib.finalizePythonInterpreter
    except (OSError, AttributeError):
        return False
    release.restype = None
    atexit.register(release)
    _EXIT_GUARDED.add(key)
    return True


def one_line(msg: object) -> str:
    """``msg`` as one line of UTF-8 text: hosts print FMU messages line by line, and pythonfmu's
    binary crashes on a message it cannot encode."""
    text = " ".join(str(msg).split())
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _describe(exc: BaseException) -> str:
    """The message of ``exc``; an unexpected exception type is named (a ZeroDivisionError's
    text alone, "division by zero", says nothing about where)."""
    if isinstance(exc, ValueError) and str(exc):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


# pythonfmu's own get_real/set_real look each variable up, type-check it and call a lambda;
# these serve the inputs and outputs by attribute name and fall back to pythonfmu for the rest
# (parameters). Measured on a 2-input, 16-output slave: fmi2GetReal of 16 values 8.7 -> 7.5 us.
def fast_get_real(self: Fmi2Slave, vrs: list[int]) -> list[float]:
    """``Fmi2Slave.get_real`` for slaves whose outputs are attributes (see :func:`declare`)."""
    names = self._mrm_out  # noqa: SLF001
    try:
        return [float(getattr(self, names[vr])) for vr in vrs]
    except KeyError:
        return Fmi2Slave.get_real(self, vrs)


def fast_set_real(self: Fmi2Slave, vrs: list[int], values: list[float]) -> None:
    """``Fmi2Slave.set_real`` with the Real inputs set by attribute name."""
    names = self._mrm_in  # noqa: SLF001
    for vr, v in zip(vrs, values, strict=True):
        name = names.get(vr)
        if name is None:
            Fmi2Slave.set_real(self, [vr], [v])
        else:
            setattr(self, name, v)


class _DefinedOnce(ABCMeta):
    """Metaclass that makes a second execution of a class statement return the first class.

    pythonfmu's binary (``findClass``) executes the FMU's script again for every instance,
    takes the class from the module imported the first time, and leaks a reference to each class
    the new execution defined: one class per ``fmi2Instantiate``, 13 KB, measured over 300
    instantiate/free cycles. When the module already holds a class of this name built from
    the same code, that class is returned and the new namespace is freed.

    The leaked classes had hidden a second bug: ``findClass`` also releases a reference to the
    module's ``__dict__`` it never took (``Py_DECREF`` of ``PyModule_GetDict``'s borrowed
    result), once per instance, which the leaked methods' ``__globals__`` used to outweigh.
    Without them the dict is freed under the module after some twenty instances (SIGSEGV), so
    the reference is given back here, once per re-execution.
    """

    def __new__(mcls, name, bases, ns, **kwargs):
        same_code = tuple((k, v.__code__) for k, v in ns.items() if isinstance(v, FunctionType))
        module = sys.modules.get(ns.get("__module__", ""))
        old = getattr(module, name, None)
        if (isinstance(old, type) and old.__qualname__ == ns.get("__qualname__")
                and old.__dict__.get("_mrm_code") == same_code):
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(module.__dict__))
            cell = ns.get("__classcell__")  # what zero-argument super() in the body refers to
            if cell is not None:
                cell.cell_contents = old
            return old
        ns["_mrm_code"] = same_code
        return super().__new__(mcls, name, bases, ns, **kwargs)


class FaultHandling:
    """The error state of the project's FMUs, for FMI 2 (:class:`MrmSlave`) and FMI 3
    (:class:`mrm_cosim.fmi.slave3.MrmSlave3`): one definition of what a failure does.

    A class using it puts it before pythonfmu's slave class and sets :attr:`FMI` (the prefix of
    the call names in log lines) and :attr:`ERROR` (that API's error status). The hot-path
    setters and getters stay in the classes themselves (inlined, one frame fewer).
    """

    FMI = "fmi2"
    ERROR: Any = Fmi2Status.error
    #: vr -> "<name> is an output": never set by the host (``declare``)
    _mrm_outputs: Mapping[int, str] = {}
    #: the end of the last step, where the next must start (None: not known, no check); kept
    #: here for FMUs without the native shim, which checks it itself
    _mrm_time: float | None = None
    #: the longest communication step (s) the core runs (:meth:`limit_step`)
    _mrm_max_step = float("inf")

    def limit_step(self, sample_period: float) -> None:
        """Refuse communication steps of more than :data:`MAX_SAMPLES_PER_STEP` sample
        periods: one ``fmi2DoStep`` runs that many samples before it returns, so a huge step
        would hang the host (docs/fmu_errors.md)."""
        self._mrm_max_step = MAX_SAMPLES_PER_STEP * float(sample_period)
        self._mrm_period = float(sample_period)
    #: the shim's value buffer, if accepted (:func:`attach_buffer`; FMI 2 only)
    _mrm_buf: ValueBuffer | None = None
    #: the native step handed to the shim (:meth:`native_step`), kept alive here
    _mrm_native: Any = None

    def native_step(self, buf: ValueBuffer) -> Any:
        """The core's native step on the shim's buffer ``buf`` (a
        :class:`mrm_cosim.native_step.NativeStep`), or None (the default: every step enters
        Python). Called once, after a successful initialization (the parameters are fixed)."""
        return None

    def _mrm_arm(self, buf: ValueBuffer) -> None:
        if os.environ.get(ENV_NATIVE, "1").strip() == "0":
            return
        try:
            native = self.native_step(buf)
            if native is not None and buf.arm(native):
                self._mrm_native = native
        except Exception as exc:  # noqa: BLE001 - a core without it steps in Python
            self.log(one_line(f"native step not used: {_describe(exc)}"), Fmi2Status.warning)

    def _mrm_refresh(self, buf: ValueBuffer) -> None:
        """After native steps the buffer holds the outputs: the attributes get them back before
        Python may write the buffer from them."""
        buf.pull_outputs(self)

    def write_buffer(self, buf: ValueBuffer) -> None:
        """Write the outputs into the shim's buffer (a subclass may do it faster)."""
        buf.push(self)

    def _sync_out(self, buf: ValueBuffer) -> None:
        try:
            self.write_buffer(buf)
        except Exception as exc:  # noqa: BLE001 - a broken output getter
            self.fail(f"writing the outputs failed: {_describe(exc)}")

    def fail(self, message: str) -> None:
        """Log ``message`` with the error status and enter the error state (kept until the
        FMI reset, which makes a new instance)."""
        if self._mrm_error is None:
            self._mrm_error = one_line(message)
        self.log(one_line(message), self.ERROR)

    def exit_initialization_mode(self):
        self._mrm_initialized = True
        buf = self._mrm_buf
        try:
            if buf is not None:
                buf.pull(self)  # start() reads the inputs (the estimator's first outputs)
            self.start()
        except Exception as exc:  # noqa: BLE001 - see the module doc
            self._core = None
            self.fail(f"initialization failed: {_describe(exc)}")
        if buf is not None:
            self._sync_out(buf)
            if self._core is not None and self._mrm_error is None:
                self._mrm_arm(buf)

    def do_step(self, current_time, step_size) -> bool:
        """One communication step of :meth:`step`; False in the error state or on failure."""
        if self._mrm_error is not None:
            self.log(f"in the error state since: {self._mrm_error}", self.ERROR)
            return False
        if self._core is None:
            self.fail(f"{self.FMI}DoStep before {self.FMI}ExitInitializationMode")
            return False
        if step_size > self._mrm_max_step:
            self.fail(f"{self.FMI}DoStep from t = {current_time:.6g} s: communication step "
                      f"{step_size!r} s is longer than {MAX_SAMPLES_PER_STEP} sample periods of "
                      f"{self._mrm_period!r} s (the bound of one step; make several); nothing "
                      "done")
            return False
        buf = self._mrm_buf
        t0 = self._mrm_time
        if buf is None and t0 is not None:
            # without the shim's buffer (the shim, when there is one, checked it before)
            if not abs(current_time - t0) <= TIME_TOLERANCE * max(1.0, abs(t0)):
                self.fail(f"{self.FMI}DoStep at t = {current_time!r} s refused: the FMU is at "
                          f"t = {t0!r} s (currentCommunicationPoint must be the end of the last "
                          "step, or the start time); nothing done")
                return False
        try:
            if buf is not None:
                if self._mrm_native is not None:
                    self._mrm_refresh(buf)
                buf.pull(self)
            msg = self.step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001
            msg = f"step from t = {current_time:.6g} s failed: {_describe(exc)}"
        if buf is not None:  # also after a failure: the outputs as the step left them
            self._sync_out(buf)
        if msg is None:
            if t0 is not None:
                self._mrm_time = current_time + step_size
            return True
        self.fail(msg)
        return False

    def _set(self, setter: Callable, kind: str, vrs: list[int], values: list) -> None:
        """``setter(self, vrs, values)``, refused after initialization for parameters and
        outputs (FMI 2.0 4.2.4; FMI 3.0 the same), any failure logged."""
        if self._mrm_native is not None:
            self._mrm_refresh(self._mrm_buf)
        try:
            init = self._mrm_initialized
            fixed = self._mrm_fixed if init else self._mrm_outputs
            refused = [fixed[vr] for vr in vrs if vr in fixed]
            if refused:
                self.fail(f"{self.FMI}Set{kind} refused {'after' if init else 'before'} "
                          f"initialization: {', '.join(refused)}")
                return
            setter(self, vrs, values)
        except Exception as exc:  # noqa: BLE001 - an unknown reference, a wrong type
            self.fail(f"{self.FMI}Set{kind} failed: {_describe(exc)}")
        if self._mrm_buf is not None:  # an output set before initialization (the shim's rules)
            self._sync_out(self._mrm_buf)

    def _get(self, getter: Callable, kind: str, vrs: list[int], missing: object) -> list:
        try:
            return getter(self, vrs)
        except Exception as exc:  # noqa: BLE001
            # the binary reads exactly as many values back as it asked for: answer each
            self.log(one_line(f"{self.FMI}Get{kind} failed: {_describe(exc)}"), self.ERROR)
            return [missing] * len(vrs)


class MrmSlave(FaultHandling, Fmi2Slave, metaclass=_DefinedOnce):
    """Base of the project's FMUs: every FMI entry point catches everything (see module doc).

    A subclass declares its ports in ``__init__`` (:func:`declare`) and implements
    :meth:`start` (build the core from the parameters, at the end of initialization) and
    :meth:`step` (one communication step; returns an error message or None). Both may raise:
    the message of the exception is logged and the instance enters the error state.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu's binary puts the resources folder in front of sys.path at every
        # fmi2Instantiate: keep one entry (a long-running host would grow sys.path without end)
        res = kwargs.get("resources")
        while res and sys.path.count(res) > 1:
            sys.path.remove(res)
        if res:
            # pythonfmu's own binary (an FMU built without the native shim, whose exit handler
            # does the same in C; the shim's library exports no finalizePythonInterpreter)
            from pathlib import Path

            guard_exit(Path(res).parent / "binaries" / "linux64" / f"{type(self).__name__}.so")
        self._mrm_error: str | None = None  # the error state's message
        self._mrm_initialized = False  # parameters are fixed after exitInitializationMode
        self._core = None

    @abstractmethod
    def start(self) -> None:
        """Build the numerical core from the parameter attributes."""

    @abstractmethod
    def step(self, current_time: float, step_size: float) -> str | None:
        """Advance the core by one communication step; an error message or None."""

    def _mrm_direct_step(self, current_time: float, step_size: float) -> int:
        """``fmi2DoStep`` as the native shim calls it when it serves the value buffer
        (``shim.c.in``, ``direct_step``): 0 stepped, 1 stepped with log messages queued (the
        shim has pythonfmu pass them on), 2 failed (:meth:`do_step` returned False)."""
        if self.do_step(current_time, step_size):
            return 1 if self.log_queue else 0
        return 2

    def set_real(self, vrs, values):
        # the hot path (several calls per step): _set's checks inlined, one frame fewer
        if self._mrm_native is not None:
            self._mrm_refresh(self._mrm_buf)
        try:
            if not (self._mrm_fixed if self._mrm_initialized
                    else self._mrm_outputs).keys().isdisjoint(vrs):
                self._set(fast_set_real, "Real", vrs, values)  # refuses and logs
                return
            fast_set_real(self, vrs, values)
        except Exception as exc:  # noqa: BLE001 - an unknown reference, a wrong type
            self.fail(f"fmi2SetReal failed: {_describe(exc)}")
        if self._mrm_buf is not None:  # the shim sends only what is not in the buffer here
            self._sync_out(self._mrm_buf)

    def set_integer(self, vrs, values):
        self._set(Fmi2Slave.set_integer, "Integer", vrs, values)

    def set_boolean(self, vrs, values):
        self._set(Fmi2Slave.set_boolean, "Boolean", vrs, values)

    def set_string(self, vrs, values):
        self._set(Fmi2Slave.set_string, "String", vrs, values)

    def read_real(self, vrs: list[int]) -> list[float]:
        """Real values by reference (the outputs by attribute); a subclass may serve its
        outputs faster."""
        return fast_get_real(self, vrs)

    def get_real(self, vrs):
        try:  # the hot path: _get inlined
            return self.read_real(vrs)
        except Exception as exc:  # noqa: BLE001
            self.log(one_line(f"fmi2GetReal failed: {_describe(exc)}"), Fmi2Status.error)
            return [float("nan")] * len(vrs)

    def get_integer(self, vrs):
        return self._get(Fmi2Slave.get_integer, "Integer", vrs, 0)

    def get_boolean(self, vrs):
        return self._get(Fmi2Slave.get_boolean, "Boolean", vrs, False)

    def get_string(self, vrs):
        return self._get(Fmi2Slave.get_string, "String", vrs, "")

    def setup_experiment(self, start_time, stop_time, tolerance):
        # the model's clock starts at the host's start time (what time-dependent terms, e.g.
        # the friction_drift effect, see); read by start()
        try:
            t0 = float(start_time)
        except (TypeError, ValueError):
            t0 = math.nan
        if not math.isfinite(t0):  # the shim, when there is one, refused it before
            self.fail(f"fmi2SetupExperiment refused: startTime = {start_time!r} is not a finite "
                      "number; nothing set")
            return
        self._mrm_start_time = self._mrm_time = t0

    def enter_initialization_mode(self):
        pass

    def terminate(self):
        pass
