"""TrajectoryGenerator: sums of sinusoids with a smooth start (mrm_cosim.trajectory) as an FMU.

Outputs ``q_d_i, q_d_dot_i, q_d_ddot_i`` (``TRAJECTORY_OUTPUTS``) at each communication point
(the values at ``current_time + step_size`` after a ``do_step``, at 0 after initialization); the
parameters are the fields of ``TrajectoryParams``.
"""

from pythonfmu import Fmi2Slave

from mrm_cosim.controller.adapter import TrajectoryCore
from mrm_cosim.fmi.slave import declare, fast_get_real, fast_set_real, report_error


class TrajectoryGenerator(Fmi2Slave):
    author = "mrm-cosim"
    description = "Desired joint trajectories: sums of sinusoids, smooth start"

    get_real = fast_get_real
    set_real = fast_set_real

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._mrm_error = None
        self._core = None
        declare(self, TrajectoryCore.ports())

    def exit_initialization_mode(self):
        try:
            self._core = TrajectoryCore.from_values(self._values())
        except ValueError as exc:
            report_error(self, str(exc))
            return
        self._core.write_outputs(self, 0.0)

    def _values(self):
        return {
            p.name: getattr(self, p.name)
            for p in TrajectoryCore.ports()
            if p.causality == "parameter"
        }

    def do_step(self, current_time, step_size):
        if self._mrm_error is not None:
            raise ValueError(self._mrm_error)
        self._core.write_outputs(self, current_time + step_size)
        return True
