"""DecentralizedController: one joint's robust controller (MODEL.md section 7) as an FMU.

A thin adapter over :class:`mrm_cosim.controller.JointController`: inputs and outputs are the
``CONTROLLER_*`` ports of ``mrm_cosim.ports``, the parameters every field of
``ControllerParams`` (``kind``, ``feedback`` and ``joint`` are Integer). One instance per joint.
A ``do_step`` of ``h`` runs the law ``round(h / params.h)`` times on the inputs set for the
communication point (the sensors at its start) and leaves the last command on ``tau_cmd``: a
master that steps this FMU before the plant (or Gauss-Seidel) gets no delay, a Jacobi master one
step. Errors: ``mrm_cosim.fmi.slave`` and ``docs/fmu_errors.md``.
"""

# Modules, not classes, are imported: pythonfmu's binary leaks a list per class in this
# file's namespace at every fmi2Instantiate (docs/fmu_errors.md, "Leak").
from mrm_cosim.controller import adapter
from mrm_cosim.fmi import slave


class DecentralizedController(slave.MrmSlave):
    author = "mrm-cosim"
    description = "Decentralized robust joint controller with torque feedback (MODEL.md 7)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        slave.declare(self, adapter.ControllerCore.ports())

    def start(self):
        self._core = adapter.ControllerCore.from_values(
            {p.name: getattr(self, p.name)
             for p in adapter.ControllerCore.ports() if p.causality == "parameter"})

    def step(self, current_time, step_size):
        return self._core.advance(self, current_time, step_size)
