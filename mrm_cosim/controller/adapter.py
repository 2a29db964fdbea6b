"""The controller and the trajectory behind flat, named ports (what the FMU adapters need).

:class:`ControllerCore` and :class:`TrajectoryCore` hold all the state of one FMU instance;
``fmus/decentralized_controller.py`` and ``fmus/trajectory_generator.py`` only copy values
between them and pythonfmu. No FMI import here.
"""

from __future__ import annotations

import math
from typing import Any

from mrm_cosim.controller.law import S_Q_FB, S_R, JointController
from mrm_cosim.controller.params import ControllerParams
from mrm_cosim.params import ParameterError
from mrm_cosim.ports import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    TRAJECTORY_OUTPUTS,
    Port,
    trajectory_outputs,
)
from mrm_cosim.trajectory import N_JOINTS, SinusoidTrajectory, joint_count, trajectory_params


def _finite(values: dict[str, Any]) -> None:
    for k, v in values.items():
        if not math.isfinite(float(v)):
            raise ParameterError(f"parameter {k} = {v!r} is not a finite number")


class ControllerCore:
    """One joint controller with named I/O; the law runs once per ``params.h``."""

    def __init__(self, params: ControllerParams) -> None:
        self.ctrl = JointController(params)
        self._h = self._n = None  # the last communication step and its sample count

    @staticmethod
    def ports() -> list[Port]:
        """Inputs, outputs and parameters, in FMU declaration order."""
        params = [
            Port(name, "parameter", unit, desc, "Integer" if is_int else "Real", default)
            for name, unit, desc, default, is_int in ControllerParams.field_info()
        ]
        return CONTROLLER_INPUTS + CONTROLLER_OUTPUTS + params

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> ControllerCore:
        _finite(values)
        return cls(ControllerParams.from_values(values))

    def warm_up(self) -> None:
        """Compile the law before the first step (:meth:`JointController.warm_up`)."""
        self.ctrl.warm_up()

    def advance(self, io: Any, t: float, h: float) -> str | None:
        """Run the law on the inputs of ``io`` (attributes named as the ports) for a
        communication step ``h``; write the outputs to ``io``. Returns an error message or
        None."""
        if h != self._h:
            hc = self.ctrl.p.h
            n = round(h / hc)
            if n < 1 or abs(n * hc - h) > 1e-9 * max(h, 1e-12):
                return (
                    f"communication step {h!r} s is not a positive multiple of the controller's"
                    f" sample period h = {hc!r} s"
                )
            self._h, self._n = h, n
        u = (io.theta_meas, io.q_meas, io.tau_hat, io.q_d, io.q_d_dot, io.q_d_ddot)
        f = math.isfinite
        if not (f(u[0]) and f(u[1]) and f(u[2]) and f(u[3]) and f(u[4]) and f(u[5])):
            return f"an input of the controller is not finite at t = {t:.6g} s: {u}"
        c = self.ctrl
        io.tau_cmd = c.step(u[0], u[1], u[2], u[3], u[4], u[5], self._n)
        s = c._s  # the state array directly: through the attributes 0.35 us each
        io.r = s.item(S_R)
        io.q_fb = s.item(S_Q_FB)
        return None


class TrajectoryCore:
    """The reference generator of ``params.n`` joints with named outputs."""

    def __init__(self, params: Any) -> None:
        self.traj = SinusoidTrajectory(params)
        n = self.traj.n
        #: output names per joint, (q_d_i, q_d_dot_i, q_d_ddot_i)
        self._names = [(f"q_d_{i}", f"q_d_dot_{i}", f"q_d_ddot_{i}") for i in range(1, n + 1)]

    @staticmethod
    def ports(n: int = N_JOINTS) -> list[Port]:
        """Outputs and parameters of an ``n``-joint reference, in FMU declaration order."""
        params = [
            Port(name, "parameter", unit, desc, "Real", default)
            for name, unit, desc, default in trajectory_params(n).field_info()
        ]
        return (TRAJECTORY_OUTPUTS if n == N_JOINTS else trajectory_outputs(n)) + params

    @classmethod
    def from_values(cls, values: dict[str, Any], n: int | None = None) -> TrajectoryCore:
        """From FMU parameter values; ``n`` joints (default: as many as the names need, at
        least 2, :func:`mrm_cosim.trajectory.joint_count`)."""
        _finite(values)
        n = joint_count(values) if n is None else n
        return cls(trajectory_params(n).from_values(values))

    def write_outputs(self, io: Any, t: float) -> None:
        j = self.traj.joint
        for i, (q, v, a) in enumerate(self._names, 1):
            x = j(i, t)
            setattr(io, q, x[0])
            setattr(io, v, x[1])
            setattr(io, a, x[2])
