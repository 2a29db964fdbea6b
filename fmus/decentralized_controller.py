"""DecentralizedController: one joint's robust controller (docs/model.md section 7) as an FMU.

A thin adapter over :class:`mrm_cosim.controller.JointController`: inputs and outputs are the
``CONTROLLER_*`` ports of ``mrm_cosim.ports``, the parameters every field of
``ControllerParams`` (``kind``, ``feedback`` and ``joint`` are Integer). One instance per joint.
A ``do_step`` of ``h`` runs the law ``round(h / params.h)`` times on the inputs set for the
communication point (the sensors at its start) and leaves the last command on ``tau_cmd``: a
master that steps this FMU before the plant (or Gauss-Seidel) gets no delay, a Jacobi master one
step. Errors: ``mrm_cosim.fmi.slave`` and ``docs/fmu_errors.md``.
"""

from mrm_cosim.controller.adapter import ControllerCore
from mrm_cosim.fmi.slave import MrmSlave, declare


class DecentralizedController(MrmSlave):
    author = "mrm-cosim"
    description = "Decentralized robust joint controller, torque feedback (docs/model.md section 7)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare(self, ControllerCore.ports())

    def start(self):
        self._core = ControllerCore.from_values(
            {p.name: getattr(self, p.name)
             for p in ControllerCore.ports() if p.causality == "parameter"})
        self._core.warm_up()
        self.limit_step(self._core.ctrl.p.h)

    def step(self, current_time, step_size):
        return self._core.advance(self, current_time, step_size)

    def native_step(self, buf):
        # the shim then steps the law on its buffer without entering Python
        return self._core.native_step(buf.slot)
