"""Support for the thin pythonfmu adapters in ``fmus/``.

Rules the adapters follow (each learned from a host):

* outputs are declared ``initial="exact"`` so that fmpy's validation finds no missing
  ``ModelStructure/InitialUnknowns`` (pythonfmu issue 193);
* all state lives in the instance (pythonfmu issue 228: instances share the module);
* a bad parameter is found in ``exit_initialization_mode`` and logged with fmi2Error there; the
  first ``do_step`` then raises, which pythonfmu turns into an error status for the host.
  Raising in ``exit_initialization_mode`` itself makes libcosim abort its process, and returning
  False from ``do_step`` (fmi2Discard) makes ``fmpy.simulate_fmu`` stop silently.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from mrm_cosim.ports import Port


def declare(slave: Fmi2Slave, ports: Iterable[Port],
            getters: Mapping[str, Callable[[], float]] | None = None) -> None:
    """Create an attribute per port (its start value) and register it with pythonfmu.

    ``getters`` maps output names to zero-argument callables that pythonfmu calls instead of
    reading the attribute (the plant serves its outputs from one list updated per step).
    """
    getters = getters or {}
    slave._mrm_in = {}  # vr -> attribute of a Real input (fast_set_real)
    slave._mrm_out = {}  # vr -> attribute of a Real output kept as an attribute (fast_get_real)
    for p in ports:
        kind = Integer if p.type == "Integer" else Real
        setattr(slave, p.name, int(p.start) if p.type == "Integer" else float(p.start))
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
        if p.type == "Real" and p.causality == "input":
            slave._mrm_in[var.value_reference] = p.name
        elif p.type == "Real" and p.causality == "output" and p.name not in getters:
            slave._mrm_out[var.value_reference] = p.name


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


def report_error(slave: Fmi2Slave, message: str) -> None:
    """Log ``message`` with fmi2Error; the adapter raises it at its next ``do_step``."""
    slave._mrm_error = message  # noqa: SLF001 - instance state, read by the adapter
    slave.log(message, Fmi2Status.error)
