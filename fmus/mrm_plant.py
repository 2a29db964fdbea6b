"""MRMPlant: the 2-DOF harmonic-drive arm of docs/model.md as an FMI 2.0 co-simulation slave.

A thin adapter over :class:`mrm_cosim.plant.PlantStepper`: the ports are those of
``mrm_cosim.ports``, the parameters every field of ``ArmParams`` and ``Effects`` plus the initial
state. One ``do_step`` of ``h`` advances ``round(h / h_s)`` sample periods with ``tau_cmd`` held.
Outputs at a communication point are the encoders of the state there, the current measured during
the last sample, and the true signals. Errors: ``mrm_cosim.fmi.slave`` and ``docs/fmu_errors.md``.
"""

from mrm_cosim.fmi.slave import MrmSlave, declare
from mrm_cosim.plant.stepper import OUTPUT_NAMES, PlantStepper


class MRMPlant(MrmSlave):
    author = "mrm-cosim"
    description = "2-DOF modular robot manipulator with harmonic-drive joints (docs/model.md)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        names = OUTPUT_NAMES
        self._out = [0.0] * len(names)
        getters = {name: (lambda i=i: float(self._out[i])) for i, name in enumerate(names)}
        self._params = [p.name for p in PlantStepper.ports() if p.causality == "parameter"]
        declare(self, PlantStepper.ports(), getters)
        slot = {name: i for i, name in enumerate(names)}
        self._out_index = {vr: slot[v.name] for vr, v in self.vars.items() if v.name in slot}

    def start(self):
        self._core = PlantStepper.from_values({n: getattr(self, n) for n in self._params})
        self._out = self._core.out
        self._core.warm_up()

    def read_real(self, vrs):
        # the outputs come from the core's array in one conversion; parameters via pythonfmu
        idx = self._out_index
        try:
            o = self._out.tolist() if self._core is not None else self._out
            return [o[idx[vr]] for vr in vrs]
        except KeyError:
            return MrmSlave.read_real(self, vrs)

    def step(self, current_time, step_size):
        return self._core.advance(self.tau_cmd_1, self.tau_cmd_2, current_time, step_size)
