"""FMI 3.0 twin of :mod:`mrm_cosim.fmi.slave`: :class:`MrmSlave3` and :func:`declare`.

The adapter scripts of ``fmus/`` are written once, against :class:`mrm_cosim.fmi.slave.MrmSlave`;
``mrm-cosim build --fmi 3`` (:func:`mrm_cosim.fmi.build3.fmi3_script`) derives each FMI 3.0
script from its FMI 2 one by changing its import and its class line only, so that the class
derives from :class:`MrmSlave3` (pythonfmu3). Both declare the same ports
(:mod:`mrm_cosim.ports`) with the same names, value references, causalities, variabilities,
start values, descriptions and units; FMI 2 ``Real`` becomes FMI 3 ``Float64`` and ``Integer``
``Int32``. ``docs/fmi_versions.md`` lists what differs.

Fault semantics are those of ``MrmSlave`` (``docs/fmu_errors.md``): **no exception ever leaves a
slave method**. pythonfmu3 0.3.4's binary (``PySlaveInstance.cpp``) has the same
``handle_py_exception`` as pythonfmu 0.7: it releases the instance, its class and its log queue
without forgetting the pointers, then returns fmi3Fatal, so an exception would crash the host
later. What pythonfmu3 lets Python choose:

* ``do_step`` may return an object with a ``status`` (an :class:`~pythonfmu3.Fmi3StepResult`):
  the binary returns that status from ``fmi3DoStep`` and copies ``terminateSimulation``. A failed
  step (NaN input, diverged plant, bad step size, any step in the error state or before
  initialization) therefore returns **fmi3Error**, the status FMI 3.0 (section 2.2.3) asks for
  illegal arguments, with ``terminateSimulation`` true and ``lastSuccessfulTime`` the start of
  the step;
* every other entry point (``fmi3ExitInitializationMode``, ``fmi3Set*``, ``fmi3Get*``) returns
  nothing to the binary, which answers fmi3OK: a bad parameter or a refused set is a log line
  with status fmi3Error and the *error state*, so the next ``fmi3DoStep`` returns fmi3Error;
* ``fmi3DoStep`` after ``fmi3Terminate`` is fmi3Error with a log line and the error state
  (pythonfmu3's binary would step on), as the FMI 2 shim does;
* ``fmi3Reset`` makes a new Python instance (the error state ends).
"""

from __future__ import annotations

import sys
from abc import abstractmethod
from collections.abc import Callable, Iterable, Mapping

from pythonfmu3 import (
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3Slave,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    Int32,
)
from pythonfmu3.unit import Unit

from mrm_cosim.fmi.slave import (
    _ARTICLE,
    FaultHandling,
    _describe,
    instance_start_values,
    one_line,
)
from mrm_cosim.fmi.slave import guard_exit as _guard_exit
from mrm_cosim.ports import Port

__all__ = ["Fmi3Slave", "MrmSlave3", "declare"]

_OK = Fmi3StepResult()
_FAILED = Fmi3StepResult(status=Fmi3Status.error, terminateSimulation=True)


class _NamedUnit(Unit):
    """A ``UnitDefinitions/Unit`` with its name only, as the FMI 2 build writes it (pythonfmu3's
    :class:`~pythonfmu3.unit.Unit` always adds a ``BaseUnit``, which would claim the unit is
    dimensionless)."""

    def to_xml(self):
        el = super().to_xml()
        for child in list(el):
            el.remove(child)
        return el


class _Float64(Float64):
    """pythonfmu3's Float64 with start values written as ``repr`` (the shortest text that reads
    back as the same double; pythonfmu3 writes 16 significant digits, which do not round-trip
    every double, e.g. 0.1 + 0.2)."""

    def get_start_str(self, value, formatter):
        return repr(float(value)) if not self.dimensions else super().get_start_str(value,
                                                                                    formatter)


def declare(slave: Fmi3Slave, ports: Iterable[Port],
            getters: Mapping[str, Callable[[], float]] | None = None) -> None:
    """Create an attribute per port (its start value) and register it with pythonfmu3.

    The same contract as :func:`mrm_cosim.fmi.slave.declare`: outputs ``initial="exact"``,
    Real inputs continuous, Real outputs continuous and Integer outputs discrete, parameters
    fixed, the description ``"<description> [<unit>]"``; a unit other than ``"1"`` is also the
    variable's ``unit`` and an entry of ``UnitDefinitions``. The independent variable
    ``time`` that FMI 3.0 requires comes last (the ports keep the FMI 2 value references).
    """
    getters = getters or {}
    starts = instance_start_values(getattr(slave, "resources", None))
    slave._mrm_in = {}
    slave._mrm_out = {}
    slave._mrm_fixed = {}
    units: list[str] = []
    for p in ports:
        real = p.type != "Integer"
        start = starts.get(p.name, p.start) if p.causality != "output" else p.start
        setattr(slave, p.name, float(start) if real else int(start))
        kw: dict = {"description": f"{p.description} [{p.unit}]"}
        if p.name in getters:
            kw["getter"] = getters[p.name]
        if real and p.unit not in ("1", ""):
            kw["unit"] = p.unit
            if p.unit not in units:
                units.append(p.unit)
        if p.causality == "input":
            kw.update(causality=Fmi3Causality.input, variability=Fmi3Variability.continuous)
        elif p.causality == "output":
            kw.update(causality=Fmi3Causality.output, initial=Fmi3Initial.exact,
                      variability=Fmi3Variability.continuous if real
                      else Fmi3Variability.discrete)
        else:
            kw.update(causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed)
        var = (_Float64 if real else Int32)(p.name, **kw)
        slave.register_variable(var)
        vr = var.value_reference
        if p.causality != "input":
            slave._mrm_fixed[vr] = f"{p.name} is {_ARTICLE[p.causality]}"
        if real and p.causality == "input":
            slave._mrm_in[vr] = p.name
        elif real and p.causality == "output" and p.name not in getters:
            slave._mrm_out[vr] = p.name
    # FMI 3.0 requires exactly one independent variable; declared after the ports so that their
    # value references are those of the FMI 2 FMU. Its value: the end of the last step.
    slave.time = 0.0
    slave.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                    variability=Fmi3Variability.continuous,
                                    description="simulation time [s]", unit="s"))
    if "s" not in units:
        units.append("s")
    slave.register_units([_NamedUnit(u) for u in units if u not in slave.units])


# the inputs and outputs by attribute name, the rest (parameters) through pythonfmu3
def _fast_get(self: Fmi3Slave, vrs: list[int]) -> list[float]:
    names = self._mrm_out  # noqa: SLF001
    try:
        return [float(getattr(self, names[vr])) for vr in vrs]
    except KeyError:
        return Fmi3Slave.get_float64(self, vrs)


def _fast_set(self: Fmi3Slave, vrs: list[int], values: list[float]) -> None:
    names = self._mrm_in  # noqa: SLF001
    for vr, v in zip(vrs, values, strict=True):
        name = names.get(vr)
        if name is None:
            Fmi3Slave.set_float64(self, [vr], [v])
        else:
            setattr(self, name, v)


def guard_exit(resources: str | None, model_identifier: str) -> bool:
    """:func:`mrm_cosim.fmi.slave.guard_exit` for pythonfmu3's binary of this FMU.

    pythonfmu3 0.3.4's binary (``PySlaveInstance.cpp``) has pythonfmu's double release of its
    interpreter state at exit, and its ``PyState`` starts a thread, which keeps the library
    loaded after ``dlclose``: so every host that loaded the FMU exits through that path (with
    numba's imports of scipy's libgfortran, "corrupted double-linked list", SIGABRT at exit, in
    5 of 16 runs of instantiate/initialize/free of RarkfEstimator in an fmpy host, 0 of 24 with
    the guard). A native host that has no interpreter of its own is not covered (pythonfmu3's
    binary needs libpython preloaded there; ``docs/fmi_versions.md``).
    """
    if not resources:
        return False
    from pathlib import Path

    so = Path(resources).parent / "binaries" / "x86_64-linux" / f"{model_identifier}.so"
    return _guard_exit(so)


class MrmSlave3(FaultHandling, Fmi3Slave):
    """Base of the project's FMI 3.0 FMUs, the same interface as
    :class:`mrm_cosim.fmi.slave.MrmSlave`: a subclass declares its ports in ``__init__``
    (:func:`declare`), implements :meth:`start` and :meth:`step` (which may raise or return an
    error message) and may override :meth:`read_real` to serve its Float64 outputs.

    No metaclass is needed here: pythonfmu3's binary imports the script once
    (``PyImport_ImportModule``) instead of executing it per instance as pythonfmu 0.7 does.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # Fmi3SlaveBase.__init__ sets author, description, ... to None on the instance, which
        # would hide the adapter's class attributes from the model description
        for k in ("author", "description", "version", "license", "copyright"):
            v = getattr(type(self), k, None)
            if v is not None:
                setattr(self, k, v)
        # the binary puts the resources folder in front of sys.path at every fmi3Instantiate
        res = kwargs.get("resources")
        while res and sys.path.count(res) > 1:
            sys.path.remove(res)
        guard_exit(res, type(self).__name__)
        self._mrm_error: str | None = None
        self._mrm_initialized = False
        self._mrm_terminated = False
        self._core = None

    @abstractmethod
    def start(self) -> None:
        """Build the numerical core from the parameter attributes."""

    @abstractmethod
    def step(self, current_time: float, step_size: float) -> str | None:
        """Advance the core by one communication step; an error message or None."""

    FMI = "fmi3"
    ERROR = Fmi3Status.error

    def terminate(self):
        # pythonfmu3's binary steps on after fmi3Terminate; FMI 3.0's co-simulation state
        # machine allows no fmi3DoStep in Terminated (getters, fmi3Reset, fmi3FreeInstance), as
        # the FMI 2 shim enforces
        self._mrm_terminated = True

    def do_step(self, current_time, step_size):
        if self._mrm_terminated and self._mrm_error is None:
            self.fail(f"fmi3DoStep at t = {current_time:.9g} s after fmi3Terminate "
                      "(fmi3Reset first)")
            return _FAILED
        if not FaultHandling.do_step(self, current_time, step_size):
            return _FAILED
        self.time = current_time + step_size
        return _OK

    def set_float64(self, vrs, values):
        # the hot path (several calls per step): _set's checks inlined, one frame fewer
        try:
            if self._mrm_initialized and not self._mrm_fixed.keys().isdisjoint(vrs):
                self._set(_fast_set, "Float64", vrs, values)  # refuses and logs
                return
            _fast_set(self, vrs, values)
        except Exception as exc:  # noqa: BLE001 - an unknown reference, a wrong type
            self.fail(f"fmi3SetFloat64 failed: {_describe(exc)}")

    def set_int32(self, vrs, values):
        self._set(Fmi3Slave.set_int32, "Int32", vrs, values)

    def set_int64(self, vrs, values):
        self._set(Fmi3Slave.set_int64, "Int64", vrs, values)

    def set_uint64(self, vrs, values):
        self._set(Fmi3Slave.set_uint64, "UInt64", vrs, values)

    def set_boolean(self, vrs, values):
        self._set(Fmi3Slave.set_boolean, "Boolean", vrs, values)

    def set_string(self, vrs, values):
        self._set(Fmi3Slave.set_string, "String", vrs, values)

    def read_real(self, vrs: list[int]) -> list[float]:
        """Float64 values by reference (the outputs by attribute); a subclass may serve its
        outputs faster."""
        return _fast_get(self, vrs)

    def get_float64(self, vrs):
        try:
            return self.read_real(vrs)
        except Exception as exc:  # noqa: BLE001
            self.log(one_line(f"fmi3GetFloat64 failed: {_describe(exc)}"), Fmi3Status.error)
            return [float("nan")] * len(vrs)

    def get_int32(self, vrs):
        return self._get(Fmi3Slave.get_int32, "Int32", vrs, 0)

    def get_int64(self, vrs):
        return self._get(Fmi3Slave.get_int64, "Int64", vrs, 0)

    def get_uint64(self, vrs):
        import ctypes

        return self._get(Fmi3Slave.get_uint64, "UInt64", vrs, ctypes.c_uint64(0))

    def get_boolean(self, vrs):
        return self._get(Fmi3Slave.get_boolean, "Boolean", vrs, False)

    def get_string(self, vrs):
        return self._get(Fmi3Slave.get_string, "String", vrs, "")

    # --- calls a co-simulation FMU without event mode does not support. pythonfmu3's binary
    # forwards them to Python anyway, where Fmi3Slave has no such method: the AttributeError
    # would be fmi3Fatal and the stale pointers of the module doc. Logged, answered empty.
    def _unsupported(self, call: str) -> None:
        self.log(f"{call} is not supported: a co-simulation FMU without event mode",
                 Fmi3Status.error)

    def update_discrete_states(self):
        from pythonfmu3 import Fmi3UpdateDiscreteStatesResult

        self._unsupported("fmi3UpdateDiscreteStates")
        return Fmi3UpdateDiscreteStatesResult()

    def get_event_indicators(self):
        self._unsupported("fmi3GetEventIndicators")
        return []

    def get_continuous_state_derivatives(self):
        self._unsupported("fmi3GetContinuousStateDerivatives")
        return []

    def get_nominals_of_continuous_states(self, size=0):
        self._unsupported("fmi3GetNominalsOfContinuousStates")
        return [1.0] * int(size)
