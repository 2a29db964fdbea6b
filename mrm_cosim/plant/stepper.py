"""The plant behind flat, named inputs, outputs and parameters (what the FMU adapter needs).

:class:`PlantStepper` holds the whole state of one plant instance; ``fmus/mrm_plant.py`` only
copies values between it and pythonfmu. Tests drive it in process to check that the FMU equals
the core. No FMI import here.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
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
from mrm_cosim.plant import _index as K
from mrm_cosim.plant.dynamics import N_COARSE, N_HINT, N_SUB, advance, transmission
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


@nb.njit(cache=True)
def _sensors_into(out: np.ndarray, x: np.ndarray, tau_f: np.ndarray, cur1: float, cur2: float,
                  dm: float, dl: float) -> None:
    """Write the outputs in the order of :data:`OUTPUT_NAMES` (MODEL.md section 5 encoders).

    Compiled without fastmath: the quantization must round exactly as the batch path
    (``Sensors``) does, so that the FMU and ``simulate_open_loop`` give identical data.
    """
    out[0] = dm * np.rint(x[2] / dm)
    out[1] = dm * np.rint(x[3] / dm)
    out[2] = dl * np.rint(x[0] / dl)
    out[3] = dl * np.rint(x[1] / dl)
    out[4] = cur1
    out[5] = cur2
    out[6] = tau_f[0]
    out[7] = tau_f[1]
    out[8] = x[0]
    out[9] = x[1]
    out[10] = x[4]
    out[11] = x[5]
    out[12] = x[2]
    out[13] = x[3]
    out[14] = tau_f[0]
    out[15] = tau_f[1]


@nb.njit(cache=True)
def _amps(c: float, noise: float, p: np.ndarray) -> float:
    """Measured current (A) for a command: ``lsb round((clip(c)/K_t + sigma n) / lsb)``."""
    tmax = p[K.P_tau_max]
    c = min(max(c, -tmax), tmax)
    lsb = p[K.P_lsb_i]
    return lsb * np.rint((c / p[K.P_K_t] + noise * p[K.P_sigma_i]) / lsb)


@nb.njit(cache=True)
def step_io(t: float, x: np.ndarray, tau_cmd1: float, tau_cmd2: float, p: np.ndarray,
            n_samples: int, n_sub: int, n_coarse: int, hint: np.ndarray, tau_f: np.ndarray,
            noise1: float, noise2: float, out: np.ndarray, dm: float, dl: float) -> bool:
    """One communication step of the plant, in one compiled call: :func:`advance` and the
    sensors of the new state into ``out``. ``noise1``/``noise2`` are the standard normal draws
    of the last sample (its current reading). Returns False, touching nothing but ``x``'s
    rollback, when the state runs away.

    One call instead of Python around :func:`advance` took the stepper from 18.7 to (see
    ``benchmarks/plant_speed.py``) microseconds per step: the Python float work was 7.7 us.
    """
    if not advance(t, x, tau_cmd1, tau_cmd2, p, n_samples, n_sub, n_coarse, hint, tau_f):
        return False
    _sensors_into(out, x, tau_f, _amps(tau_cmd1, noise1, p), _amps(tau_cmd2, noise2, p), dm, dl)
    return True


class PlantStepper:
    """One plant instance with named I/O; time advances in whole sample periods.

    The hot path (one FMU step) is one compiled call, :func:`step_io`: the outputs are kept in
    the array :attr:`out` in the order of :data:`OUTPUT_NAMES`, and the current noise is drawn
    in blocks (the same stream as two draws per sample, see ``Sensors``).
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
        self.hint = np.zeros(N_HINT)
        self.tau_f = np.array([transmission(self.x, self.p, j, 0.0)[0] for j in range(2)])
        self.sensors = Sensors(arm)
        self._noise: list[list[float]] = []
        self._k = 0
        self._hs = arm.h_s
        self._dm = 2.0 * math.pi / arm.N_m
        self._dl = 2.0 * math.pi / arm.N_l
        #: outputs in the order of :data:`OUTPUT_NAMES`, rewritten in place by each step
        self.out = np.zeros(len(OUTPUT_NAMES))
        _sensors_into(self.out, self.x, self.tau_f, 0.0, 0.0, self._dm, self._dl)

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
        n = round(h / self._hs)
        if n < 1 or abs(n * self._hs - h) > 1e-9 * max(h, 1e-12):
            return (f"communication step {h!r} s is not a positive multiple of the plant's sample"
                    f" period h_s = {self._hs!r} s")
        if not (math.isfinite(tau_cmd_1) and math.isfinite(tau_cmd_2)):
            return f"input tau_cmd is not finite at t = {t:.6g} s: ({tau_cmd_1}, {tau_cmd_2})"
        # one pair of normal draws per sample; the current of the last sample is kept
        k = self._k + n
        while k > len(self._noise):
            k -= len(self._noise)
            # plain floats: numpy scalars made the per-step arithmetic several us slower
            self._noise = self.sensors.rng.standard_normal((_NOISE_BLOCK, 2)).tolist()
        n1, n2 = self._noise[k - 1]
        self._k = k
        if not step_io(self.t, self.x, tau_cmd_1, tau_cmd_2, self.p, n, self.n_sub,
                       self.n_coarse, self.hint, self.tau_f, n1, n2, self.out, self._dm,
                       self._dl):
            return f"plant state diverged in the step from t = {t:.6g} s (h = {h:g} s)"
        self.t += n * self._hs
        return None

    @property
    def current(self) -> list[float]:
        """The current readings of the last sample (A)."""
        return self.out[4:6].tolist()

    def outputs(self) -> dict[str, float]:
        """Outputs by name (floats)."""
        return dict(zip(OUTPUT_NAMES, self.out.tolist(), strict=True))
