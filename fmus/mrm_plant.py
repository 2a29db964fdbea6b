"""MRMPlant: the harmonic-drive arm of docs/model.md as an FMI 2.0 co-simulation slave.

A thin adapter. Built as today (``mrm-cosim build``) it is the 2-DOF reference arm over
:class:`mrm_cosim.plant.PlantStepper`: the ports of ``mrm_cosim.ports``, the parameters every
field of ``ArmParams`` and ``Effects`` plus the initial state. Built from an arm file
(``mrm-cosim build --arm ARM.toml``), the file travels in its resources as ``arm.toml`` and the
FMU is that N-joint arm over :class:`mrm_cosim.plant.arm_stepper.ArmStepper` (ports generated
for N joints, parameter defaults the file's; docs/arm_file.md). One ``do_step`` of ``h``
advances ``round(h / h_s)`` sample periods with ``tau_cmd`` held. Outputs at a communication
point are the encoders of the state there, the current measured during the last sample, and
the true signals. Steps: ``mrm_cosim.plant.native``. Errors: ``docs/fmu_errors.md``.
"""

from operator import attrgetter

import numpy as np

from mrm_cosim.fmi.slave import MrmSlave, declare
from mrm_cosim.plant.arm_stepper import ArmStepper, arm_in_resources
from mrm_cosim.plant.native import plant_native
from mrm_cosim.plant.stepper import OUTPUT_NAMES, PlantStepper


class MRMPlant(MrmSlave):
    author = "mrm-cosim"
    description = ("modular robot manipulator with harmonic-drive joints: the 2-DOF reference arm "
                   "of docs/model.md, or the arm of the arm.toml in its resources")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._arm = arm_in_resources(kwargs.get("resources"))
        if self._arm is None:
            ports, names = PlantStepper.ports(), OUTPUT_NAMES
        else:
            ports, names = ArmStepper.ports(self._arm), ArmStepper.output_names(self._arm.n)
            # one C call reads every input (a tuple; one value for one joint, which the
            # command array broadcasts)
            self._inputs = attrgetter(*[p.name for p in ports if p.causality == "input"])
            self.step = self._step_arm
        self._out = [0.0] * len(names)
        getters = {name: (lambda i=i: float(self._out[i])) for i, name in enumerate(names)}
        self._params = [p.name for p in ports if p.causality == "parameter"]
        declare(self, ports, getters)
        slot = {name: i for i, name in enumerate(names)}
        self._out_index = {vr: slot[v.name] for vr, v in self.vars.items() if v.name in slot}
        buf = self._mrm_buf
        # the shim's buffer slots of the outputs, in the order of self._out (write_buffer)
        self._buf_out = None if buf is None else np.array([buf.slot[n] for n in names])

    def start(self):
        values = {n: getattr(self, n) for n in self._params}
        t0 = getattr(self, "_mrm_start_time", 0.0)  # fmi2SetupExperiment's start time
        if self._arm is None:
            self._core = PlantStepper.from_values(values, t0)
        else:
            self._core = ArmStepper.from_values(values, self._arm, t0)
        self._out = self._core.out
        self._plant = plant_native(self._core)  # compiles, or loads, the kernel
        self.limit_step(self._core._hs)  # noqa: SLF001 - its sample period

    def read_real(self, vrs):
        # the outputs come from the core's array in one conversion; parameters via pythonfmu
        idx = self._out_index
        try:
            o = self._out.tolist() if self._core is not None else self._out
            return [o[idx[vr]] for vr in vrs]
        except KeyError:
            return MrmSlave.read_real(self, vrs)

    def write_buffer(self, buf):
        # every output in one numpy copy instead of one getter call each (30 at 6 joints)
        buf.array[self._buf_out] = self._out

    def step(self, current_time, step_size):
        return self._plant.advance(self.tau_cmd_1, self.tau_cmd_2, current_time, step_size)

    def _step_arm(self, current_time, step_size):
        self._core.cmd[:] = self._inputs(self)
        return self._plant.step(current_time, step_size)

    def native_step(self, buf):
        return self._plant.native_step(buf.slot)
