"""TrajectoryGenerator: sums of sinusoids with a smooth start (mrm_cosim.trajectory) as an FMU.

Outputs ``q_d_i, q_d_dot_i, q_d_ddot_i`` (``TRAJECTORY_OUTPUTS``) at each communication point
(the values at ``current_time + step_size`` after a ``do_step``, at 0 after initialization); the
parameters are the fields of ``TrajectoryParams``. Errors: ``mrm_cosim.fmi.slave``.
"""

# Modules, not classes, are imported: pythonfmu's binary leaks a list per class in this
# file's namespace at every fmi2Instantiate (docs/fmu_errors.md, "Leak").
from mrm_cosim.controller import adapter
from mrm_cosim.fmi import slave


class TrajectoryGenerator(slave.MrmSlave):
    author = "mrm-cosim"
    description = "Desired joint trajectories: sums of sinusoids, smooth start"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        slave.declare(self, adapter.TrajectoryCore.ports())

    def start(self):
        self._core = adapter.TrajectoryCore.from_values(
            {p.name: getattr(self, p.name)
             for p in adapter.TrajectoryCore.ports() if p.causality == "parameter"})
        self._core.write_outputs(self, 0.0)

    def step(self, current_time, step_size):
        self._core.write_outputs(self, current_time + step_size)
        return None
