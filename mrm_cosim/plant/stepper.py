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
from mrm_cosim.plant.dynamics import N_COARSE, N_SUB, advance, transmission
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


#: output order of :attr:`PlantStepper.out` (the FMU's getters index it)
OUTPUT_NAMES: tuple[str, ...] = tuple(p.name for p in PLANT_OUTPUTS)
_NOISE_BLOCK = 4096


class PlantStepper:
    """One plant instance with named I/O; time advances in whole sample periods.

    The hot path (one FMU step) is one compiled call plus a few float operations: the outputs
    are kept as a list of floats in the order of :data:`OUTPUT_NAMES`, and the current noise is
    drawn in blocks (the same stream as two draws per sample, see ``Sensors``).
    """

    def __init__(self, arm: ArmParams, effects: Effects, x0: np.ndarray, n_sub: int = N_SUB,
                 t0: float = 0.0, n_coarse: int = N_COARSE) -> None:
        self.arm, self.effects = arm.validate(), effects.validate()
        if not 1 <= int(n_sub) <= 10000:
            raise ParameterError(f"parameter n_sub = {n_sub} is outside its allowed range "
                                 "[1, 10000]")
        if not 0 <= int(n_coarse) <= 10000:
            raise ParameterError(f"parameter n_coarse = {n_coarse} is outside its allowed range "
                                 "[0, 10000]")
        self.p = pack(arm, effects)
        self.n_sub = int(n_sub)
        self.n_coarse = int(n_coarse)
        self.x = np.array(x0, dtype=float)
        self.t = float(t0)
        self.hint = np.zeros(2)
        self.tau_f = np.array([transmission(self.x, self.p, j, 0.0)[0] for j in range(2)])
        self.sensors = Sensors(arm)
        self._noise: list[list[float]] = []
        self._k = 0
        self.current = [0.0, 0.0]
        self._dm = 2.0 * math.pi / arm.N_m
        self._dl = 2.0 * math.pi / arm.N_l
        self._tmax, self._kt, self._lsb = arm.tau_max, arm.K_t, arm.lsb_i
        self._sig = arm.sigma_i
        self.out: list[float] = [0.0] * len(OUTPUT_NAMES)
        self._refresh()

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
        x0 = initial_state(
            q0=(values.get("q0_1", 0.0), values.get("q0_2", 0.0)),
            q_dot0=(values.get("q_dot0_1", 0.0), values.get("q_dot0_2", 0.0)),
            theta0=(values.get("theta0_1", 0.0), values.get("theta0_2", 0.0)),
            theta_dot0=(values.get("theta_dot0_1", 0.0), values.get("theta_dot0_2", 0.0)),
            gamma=arm.gamma,
        )
        return cls(arm, eff, x0, int(values.get("n_sub", N_SUB)),
                   n_coarse=int(values.get("n_coarse", N_COARSE)))

    def advance(self, tau_cmd_1: float, tau_cmd_2: float, t: float, h: float) -> str | None:
        """Advance by ``h`` (a whole number of sample periods). Returns an error message, or
        None. On error the state stays at the last sane sample."""
        n = round(h / self.arm.h_s)
        if n < 1 or abs(n * self.arm.h_s - h) > 1e-9 * max(h, 1e-12):
            return (f"communication step {h!r} s is not a positive multiple of the plant's sample"
                    f" period h_s = {self.arm.h_s!r} s")
        if not (math.isfinite(tau_cmd_1) and math.isfinite(tau_cmd_2)):
            return f"input tau_cmd is not finite at t = {t:.6g} s: ({tau_cmd_1}, {tau_cmd_2})"
        if not advance(self.t, self.x, tau_cmd_1, tau_cmd_2, self.p, n, self.n_sub,
                       self.n_coarse, self.hint, self.tau_f):
            return f"plant state diverged in the step from t = {t:.6g} s (h = {h:g} s)"
        self.t += n * self.arm.h_s
        self._draw(n)
        self.current = [self._amps(tau_cmd_1, 0), self._amps(tau_cmd_2, 1)]
        self._refresh()
        return None

    def _draw(self, n: int) -> None:
        # one pair of normal draws per sample; the current of the last sample is kept
        self._k += n
        while self._k > len(self._noise):
            self._k -= len(self._noise)
            # plain floats: numpy scalars made the per-step arithmetic several us slower
            self._noise = self.sensors.rng.standard_normal((_NOISE_BLOCK, 2)).tolist()

    def _amps(self, c: float, j: int) -> float:
        c = min(max(c, -self._tmax), self._tmax)
        lsb = self._lsb
        return lsb * round((c / self._kt + self._noise[self._k - 1][j] * self._sig) / lsb)

    def _refresh(self) -> None:
        x0, x1, x2, x3, x4, x5, *_ = self.x.tolist()
        f0, f1 = self.tau_f.tolist()
        dm, dl = self._dm, self._dl
        c = self.current
        self.out[:] = [dm * round(x2 / dm), dm * round(x3 / dm), dl * round(x0 / dl),
                       dl * round(x1 / dl), c[0], c[1], f0, f1, x0, x1, x4, x5, x2, x3, f0, f1]

    def outputs(self) -> dict[str, float]:
        return dict(zip(OUTPUT_NAMES, self.out, strict=True))
