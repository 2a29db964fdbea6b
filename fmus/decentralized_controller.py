"""DecentralizedController: one joint's robust controller (docs/model.md section 7) as an FMU.

A thin adapter over :class:`mrm_cosim.controller.JointController`: inputs and outputs are the
``CONTROLLER_*`` ports of ``mrm_cosim.ports``, the parameters every field of
``ControllerParams`` (``kind``, ``feedback`` and ``joint`` are Integer). One instance per joint.
A ``do_step`` of ``h`` runs the law ``round(h / params.h)`` times on the inputs set for the
communication point (the sensors at its start) and leaves the last command on ``tau_cmd``: a
master that steps this FMU before the plant (or Gauss-Seidel) gets no delay, a Jacobi master one
step.
"""

from pythonfmu import Fmi2Slave

from mrm_cosim.controller.adapter import ControllerCore
from mrm_cosim.fmi.slave import declare, fast_get_real, fast_set_real, report_error


class DecentralizedController(Fmi2Slave):
    author = "mrm-cosim"
    description = "Decentralized robust joint controller, torque feedback (docs/model.md section 7)"

    get_real = fast_get_real
    set_real = fast_set_real

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._mrm_error = None
        self._core = None
        declare(self, ControllerCore.ports())

    def exit_initialization_mode(self):
        try:
            self._core = ControllerCore.from_values(self._values())
        except ValueError as exc:
            report_error(self, str(exc))

    def _values(self):
        return {
            p.name: getattr(self, p.name)
            for p in ControllerCore.ports()
            if p.causality == "parameter"
        }

    def do_step(self, current_time, step_size):
        if self._mrm_error is not None:
            raise ValueError(self._mrm_error)
        msg = self._core.advance(self, current_time, step_size)
        if msg is not None:
            raise RuntimeError(msg)
        return True
