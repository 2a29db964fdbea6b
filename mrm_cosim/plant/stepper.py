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
from mrm_cosim.plant.dynamics import N_COARSE, N_HINT, N_STATE, N_SUB, advance, transmission
from mrm_cosim.plant.model import initial_state
from mrm_cosim.plant.sensors import Sensors
from mrm_cosim.ports import (
    N_SUB_MAX,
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
    """Write the outputs in the order of :data:`OUTPUT_NAMES` (docs/model.md section 5 encoders).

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


# Layout of the stepper's work array ``w`` (one float64 array, so that a step passes few
# arguments from Python: each argument costs the numba dispatcher about 0.1 us).
W_X = 0  # state (N_STATE)
W_HINT = W_X + N_STATE  # compliance warm start (N_HINT)
W_TAU_F = W_HINT + N_HINT  # flexspline torques at the last sample (2)
W_OUT = W_TAU_F + 2  # outputs in the order of OUTPUT_NAMES
W_T = W_OUT + len(OUTPUT_NAMES)  # time of the state (s)
W_K = W_T + 1  # noise pairs used in the current block
W_N_SUB, W_N_COARSE, W_DM, W_DL = W_K + 1, W_K + 2, W_K + 3, W_K + 4
W_SIZE = W_K + 5

#: status codes of :func:`step_io`
OK, BAD_STEP, BAD_INPUT, DIVERGED, NEED_NOISE = 0, 1, 2, 3, 4


def step_problem(rc: int, t: float, h: float, h_s: float, tau_cmd: tuple[float, ...]) -> str:
    """The FMU log's line for a step that returned ``rc`` (:data:`BAD_STEP`,
    :data:`BAD_INPUT` or :data:`DIVERGED`), for the 2-DOF and the N-joint stepper alike."""
    if rc == BAD_STEP:
        return (f"communication step {h!r} s is not a positive multiple of the plant's sample"
                f" period h_s = {h_s!r} s")
    if rc == BAD_INPUT:
        return f"input tau_cmd is not finite at t = {t:.6g} s: {tuple(float(x) for x in tau_cmd)}"
    return f"plant state diverged in the step from t = {t:.6g} s (h = {h:g} s)"


@nb.njit(cache=True)
def step_io(w: np.ndarray, p: np.ndarray, noise: np.ndarray, tau_cmd1: float, tau_cmd2: float,
            h: float) -> int:
    """One communication step of ``h`` seconds, in one compiled call: the checks,
    :func:`advance` and the sensors of the new state into the outputs of ``w`` (layout
    ``W_*``). ``noise`` is the block of standard normal pairs, one per sample (the current
    reading of a step uses the pair of its last sample).

    Returns :data:`OK`, or :data:`BAD_STEP` (``h`` not a whole number of sample periods),
    :data:`BAD_INPUT` (a non-finite command), :data:`DIVERGED` (the state is left at the last
    sane sample) or :data:`NEED_NOISE` (the block is used up: nothing was done). Compiled
    without fastmath: the quantization rounds exactly as the batch path (``Sensors``).
    """
    hs = p[K.P_h_s]
    r = h / hs
    if not 0.5 <= r < 1e9:  # also NaN
        return BAD_STEP
    n = int(np.rint(r))
    if abs(n * hs - h) > 1e-9 * h:
        return BAD_STEP
    if not (np.isfinite(tau_cmd1) and np.isfinite(tau_cmd2)):
        return BAD_INPUT
    k = int(w[W_K]) + n
    if k > noise.shape[0]:
        return NEED_NOISE
    x = w[W_X:W_X + N_STATE]
    hint = w[W_HINT:W_HINT + N_HINT]
    tau_f = w[W_TAU_F:W_TAU_F + 2]
    if not advance(w[W_T], x, tau_cmd1, tau_cmd2, p, n, int(w[W_N_SUB]), int(w[W_N_COARSE]),
                   hint, tau_f):
        return DIVERGED
    w[W_K] = k
    w[W_T] += n * hs
    _sensors_into(w[W_OUT:W_OUT + len(OUTPUT_NAMES)], x, tau_f,
                  _amps(tau_cmd1, noise[k - 1, 0], p), _amps(tau_cmd2, noise[k - 1, 1], p),
                  w[W_DM], w[W_DL])
    return OK


class PlantStepper:
    """One plant instance with named I/O; time advances in whole sample periods.

    The hot path (one FMU step) is one compiled call, :func:`step_io`, on the work array
    :attr:`w`: the outputs are kept in its view :attr:`out` in the order of
    :data:`OUTPUT_NAMES`, and the current noise is drawn in blocks (the same stream as two
    draws per sample, see ``Sensors``).
    """

    def __init__(self, arm: ArmParams, effects: Effects, x0: np.ndarray, n_sub: int = N_SUB,
                 t0: float = 0.0, n_coarse: int = N_COARSE) -> None:
        self.arm, self.effects = arm.validate(), effects.validate()
        if not 1 <= int(n_sub) <= N_SUB_MAX:
            raise ParameterError(f"parameter n_sub = {n_sub} is outside its allowed range "
                                 f"[1, {N_SUB_MAX}]")
        if not 0 <= int(n_coarse) <= N_SUB_MAX:
            raise ParameterError(f"parameter n_coarse = {n_coarse} is outside its allowed range "
                                 f"[0, {N_SUB_MAX}]")
        self.p = pack(arm, effects)
        self.n_sub = int(n_sub)
        self.n_coarse = int(n_coarse)
        self._hs = arm.h_s
        #: the whole mutable state of the instance in one array (layout ``W_*``); ``x``,
        #: ``hint``, ``tau_f`` and ``out`` are views of it
        self.w = np.zeros(W_SIZE)
        self.x = self.w[W_X:W_X + N_STATE]
        self.hint = self.w[W_HINT:W_HINT + N_HINT]
        self.tau_f = self.w[W_TAU_F:W_TAU_F + 2]
        #: outputs in the order of :data:`OUTPUT_NAMES`, rewritten in place by each step
        self.out = self.w[W_OUT:W_OUT + len(OUTPUT_NAMES)]
        self.x[:] = np.asarray(x0, dtype=float)
        self.w[W_T] = float(t0)
        self.w[W_N_SUB] = self.n_sub
        self.w[W_N_COARSE] = self.n_coarse
        self.w[W_DM] = 2.0 * math.pi / arm.N_m
        self.w[W_DL] = 2.0 * math.pi / arm.N_l
        self.tau_f[:] = [transmission(self.x, self.p, j, 0.0)[0] for j in range(2)]
        self.sensors = Sensors(arm)
        # one pair of normal draws per sample, drawn in blocks (the stream of ``Sensors``)
        self._noise = np.zeros((0, 2))
        _sensors_into(self.out, self.x, self.tau_f, 0.0, 0.0, self.w[W_DM], self.w[W_DL])

    @property
    def t(self) -> float:
        """Time of the state (s)."""
        return float(self.w[W_T])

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
    def from_values(cls, values: dict[str, Any], t0: float = 0.0) -> PlantStepper:
        """Build from a flat name -> value mapping (FMU parameters), the clock at ``t0``;
        ParameterError names the first bad one."""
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
        return cls(arm, eff, x0, int(values.get("n_sub", N_SUB)), t0=t0,
                   n_coarse=int(values.get("n_coarse", N_COARSE)))

    def advance(self, tau_cmd_1: float, tau_cmd_2: float, t: float, h: float) -> str | None:
        """Advance by ``h`` (a whole number of sample periods). Returns an error message, or
        None. On error the state stays at the last sane sample."""
        rc = step_io(self.w, self.p, self._noise, tau_cmd_1, tau_cmd_2, h)
        if rc == OK:
            return None
        if rc == NEED_NOISE:
            self.draw_noise(h)
            return self.advance(tau_cmd_1, tau_cmd_2, t, h)
        return step_problem(rc, t, h, self._hs, (tau_cmd_1, tau_cmd_2))

    def draw_noise(self, h: float) -> None:
        """Draw the noise blocks a step of ``h`` needs (``step_io`` returned NEED_NOISE; also
        the FMU's native step, ``mrm_cosim.plant.native``)."""
        n = round(h / self._hs)
        while self.w[W_K] + n > len(self._noise):
            self.w[W_K] -= len(self._noise)
            self._noise = self.sensors.rng.standard_normal((_NOISE_BLOCK, 2))

    def warm_up(self) -> None:
        """Compile the step kernel now (or load it from numba's cache), with one step on a copy
        of the state: the FMU calls this at the end of its initialization so that a host's
        first communication step, and its timing, do not include the compilation."""
        step_io(self.w.copy(), self.p, np.zeros((1, 2)), 0.0, 0.0, self._hs)

    @property
    def current(self) -> list[float]:
        """The current readings of the last sample (A)."""
        return self.out[4:6].tolist()

    def outputs(self) -> dict[str, float]:
        """Outputs by name (floats)."""
        return dict(zip(OUTPUT_NAMES, self.out.tolist(), strict=True))
