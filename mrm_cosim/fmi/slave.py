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


def report_error(slave: Fmi2Slave, message: str) -> None:
    """Log ``message`` with fmi2Error; the adapter raises it at its next ``do_step``."""
    slave._mrm_error = message  # noqa: SLF001 - instance state, read by the adapter
    slave.log(message, Fmi2Status.error)
