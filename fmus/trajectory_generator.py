"""TrajectoryGenerator: sums of sinusoids with a smooth start (mrm_cosim.trajectory) as an FMU.

Outputs ``q_d_i, q_d_dot_i, q_d_ddot_i`` (``TRAJECTORY_OUTPUTS``) at each communication point
(the values at ``current_time + step_size`` after a ``do_step``, at 0 after initialization); the
parameters are the fields of ``TrajectoryParams``. Errors: ``mrm_cosim.fmi.slave``.
"""

from mrm_cosim.controller.adapter import TrajectoryCore
from mrm_cosim.fmi.slave import MrmSlave, declare


class TrajectoryGenerator(MrmSlave):
    author = "mrm-cosim"
    description = "Desired joint trajectories: sums of sinusoids, smooth start"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare(self, TrajectoryCore.ports())

    def start(self):
        self._core = TrajectoryCore.from_values(
            {p.name: getattr(self, p.name)
             for p in TrajectoryCore.ports() if p.causality == "parameter"})
        self._core.write_outputs(self, 0.0)

    def step(self, current_time, step_size):
        self._core.write_outputs(self, current_time + step_size)
        return None
