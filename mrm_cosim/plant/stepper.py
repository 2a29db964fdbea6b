"""The plant behind flat, named inputs, outputs and parameters (what the FMU adapter needs).

:class:`PlantStepper` holds the whole state of one plant instance; ``fmus/mrm_plant.py`` only
copies values between it and pythonfmu. Tests drive it in process to check that the FMU equals
the core. No FMI import here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mrm_cosim.params import (
    ALL_FIELDS,
    ArmParams,
    Effects,
    ParameterError,
    field_info,
    pack,
    split,
)
from mrm_cosim.plant.dynamics import N_SUB, advance, transmission
from mrm_cosim.plant.model import initial_state
from mrm_cosim.plant.sensors import Sensors
from mrm_cosim.ports import (
    PLANT_INPUTS,
    PLANT_INT_PARAMS,
    PLANT_OUTPUTS,
    PLANT_STATE_PARAMS,
    Port,
)

_INT_FIELDS = {"seed"}


class PlantStepper:
    """One plant instance with named I/O; time advances in whole sample periods."""

    def __init__(self, arm: ArmParams, effects: Effects, x0: np.ndarray, n_sub: int = N_SUB,
                 t0: float = 0.0) -> None:
        self.arm, self.effects = arm.validate(), effects.validate()
        if not 1 <= int(n_sub) <= 10000:
            raise ParameterError(f"parameter n_sub = {n_sub} is outside its allowed range "
                                 "[1, 10000]")
        self.p = pack(arm, effects)
        self.n_sub = int(n_sub)
        self.x = np.array(x0, dtype=float)
        self.t = float(t0)
        self.hint = np.zeros(2)
        self.tau_f = np.array([transmission(self.x, self.p, j, 0.0)[0] for j in range(2)])
        self.sensors = Sensors(arm)
        self.current = [0.0, 0.0]
        self._dm = 2.0 * math.pi / arm.N_m
        self._dl = 2.0 * math.pi / arm.N_l

    @staticmethod
    def ports() -> list[Port]:
        """Inputs, outputs and parameters, in FMU declaration order."""
        params = []
        for name in ALL_FIELDS:
            info = field_info(name)
            params.append(Port(name, "parameter", info["unit"], info["description"],
                               "Integer" if name in _INT_FIELDS else "Real", info["default"]))
        return PLANT_INPUTS + PLANT_OUTPUTS + params + PLANT_STATE_PARAMS + PLANT_INT_PARAMS

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> PlantStepper:
        """Build from a flat name -> value mapping (FMU parameters); ParameterError names the
        first bad one."""
        for k, v in values.items():
            if not math.isfinite(float(v)):
                raise ParameterError(f"parameter {k} = {v!r} is not a finite number")
        plant_vals = {k: float(v) for k, v in values.items() if k in ALL_FIELDS}
        arm, eff = split(plant_vals)
        g = arm.gamma
        x0 = initial_state(
            q0=(values.get("q0_1", 0.0), values.get("q0_2", 0.0)),
            q_dot0=(values.get("q_dot0_1", 0.0), values.get("q_dot0_2", 0.0)),
            theta0=(values.get("theta0_1", 0.0), values.get("theta0_2", 0.0)),
            theta_dot0=(values.get("theta_dot0_1", 0.0), values.get("theta_dot0_2", 0.0)),
            gamma=g,
        )
        return cls(arm, eff, x0, int(values.get("n_sub", N_SUB)))

    def advance(self, tau_cmd_1: float, tau_cmd_2: float, t: float, h: float) -> str | None:
        """Advance by ``h`` (a whole number of sample periods). Returns an error message, or
        None. On error the state stays at the last sane sample."""
        n = round(h / self.arm.h_s)
        if n < 1 or abs(n * self.arm.h_s - h) > 1e-9 * max(h, 1e-12):
            return (f"communication step {h!r} s is not a positive multiple of the plant's sample"
                    f" period h_s = {self.arm.h_s!r} s")
        if not (math.isfinite(tau_cmd_1) and math.isfinite(tau_cmd_2)):
            return f"input tau_cmd is not finite at t = {t:.6g} s: ({tau_cmd_1}, {tau_cmd_2})"
        if not advance(self.t, self.x, tau_cmd_1, tau_cmd_2, self.p, n, self.n_sub, self.hint,
                       self.tau_f):
            return f"plant state diverged in the step from t = {t:.6g} s (h = {h:g} s)"
        self.t += n * self.arm.h_s
        self.current = self._current(tau_cmd_1, tau_cmd_2, n)
        return None

    def _current(self, c1: float, c2: float, n: int) -> list[float]:
        # one pair of draws per sample, as the in-process plant and the synthetic data draw
        a = self.arm
        noise = self.sensors.rng.standard_normal((n, 2))[-1] * a.sigma_i
        out = []
        for c, nz in zip((c1, c2), noise, strict=True):
            c = min(max(c, -a.tau_max), a.tau_max)
            out.append(a.lsb_i * round((c / a.K_t + nz) / a.lsb_i))
        return out

    def outputs(self) -> dict[str, float]:
        x = self.x
        o = {}
        for j in range(2):
            i = j + 1
            o[f"theta_meas_{i}"] = self._dm * round(x[2 + j] / self._dm)
            o[f"q_meas_{i}"] = self._dl * round(x[j] / self._dl)
            o[f"current_{i}"] = self.current[j]
            o[f"tau_sensor_{i}"] = float(self.tau_f[j])
            o[f"q_{i}"] = float(x[j])
            o[f"q_dot_{i}"] = float(x[4 + j])
            o[f"theta_{i}"] = float(x[2 + j])
            o[f"tau_f_{i}"] = float(self.tau_f[j])
        return o

    def write_outputs(self, target: Any) -> None:
        for k, v in self.outputs().items():
            setattr(target, k, v)
