"""TrajectoryGenerator: sums of sinusoids with a smooth start (mrm_cosim.trajectory) as an FMU.

Outputs ``q_d_i, q_d_dot_i, q_d_ddot_i`` (``mrm_cosim.ports.trajectory_outputs``) at each
communication point (the values at ``current_time + step_size`` after a ``do_step``, at 0 after
initialization); the parameters are the fields of ``mrm_cosim.trajectory.trajectory_params(n)``.
Built as today (``mrm-cosim build``) it has the 2 joints of the reference arm; built from an arm
file (``mrm-cosim build --arm ARM.toml``) the file travels in its resources as ``arm.toml``, as
in the plant, and the FMU has that arm's joint count (docs/arm_file.md). Errors:
``mrm_cosim.fmi.slave``.
"""

from mrm_cosim.controller.adapter import TrajectoryCore
from mrm_cosim.fmi.slave import MrmSlave, declare
from mrm_cosim.plant.arm_stepper import arm_in_resources
from mrm_cosim.trajectory import N_JOINTS


class TrajectoryGenerator(MrmSlave):
    author = "mrm-cosim"
    description = "Desired joint trajectories: sums of sinusoids, smooth start"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        arm = arm_in_resources(kwargs.get("resources"))
        self._n = N_JOINTS if arm is None else arm.n
        self._ports = TrajectoryCore.ports(self._n)
        declare(self, self._ports)

    def start(self):
        self._core = TrajectoryCore.from_values(
            {p.name: getattr(self, p.name) for p in self._ports if p.causality == "parameter"},
            self._n)
        self._core.write_outputs(self, 0.0)

    def step(self, current_time, step_size):
        self._core.write_outputs(self, current_time + step_size)
        return None

    def native_step(self, buf):
        # the shim then writes the reference into its buffer without entering Python
        return self._core.native_step(buf.slot)
