"""The plant as a small stateful object: explicit state, parameters and inputs, no FMI.

:class:`Plant` steps the arm one sample at a time (as the FMU and the co-simulation need);
:func:`simulate_open_loop` runs a whole torque record at compiled speed and returns the
measurement-file columns (as docs/measurements.md lays them out) plus the true signals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrm_cosim.params import ArmParams, Effects, pack
from mrm_cosim.plant.dynamics import (
    N_COARSE,
    N_HINT,
    N_STATE,
    N_SUB,
    is_sane,
    motor_torque,
    sample_step,
    simulate,
    transmission,
)
from mrm_cosim.plant.sensors import Sensors


class DivergenceError(RuntimeError):
    """The state left the finite range during a step."""


def initial_state(q0=(0.0, 0.0), q_dot0=(0.0, 0.0), theta0=None, theta_dot0=None,
                  gamma: float = 100.0) -> np.ndarray:
    """State vector; by default the arm hangs at rest, unloaded (docs/model.md section 5)."""
    q0 = np.asarray(q0, dtype=float)
    q_dot0 = np.asarray(q_dot0, dtype=float)
    theta0 = gamma * q0 if theta0 is None else np.asarray(theta0, dtype=float)
    theta_dot0 = gamma * q_dot0 if theta_dot0 is None else np.asarray(theta_dot0, dtype=float)
    x = np.zeros(N_STATE)
    x[0:2], x[2:4], x[4:6], x[6:8] = q0, theta0, q_dot0, theta_dot0
    return x


@dataclass
class PlantOutputs:
    """Signals at one sample: measured (as the file's columns) and true."""

    theta_meas: np.ndarray
    q_meas: np.ndarray
    current: np.ndarray
    tau_sensor: np.ndarray
    q: np.ndarray
    q_dot: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    tau_f: np.ndarray


class Plant:
    """The 2-DOF harmonic-drive arm of docs/model.md, stepped one sample period at a time.

    Parameters
    ----------
    arm, effects
        Reference parameters and optional effects (validated here).
    x0
        Initial state (see :mod:`mrm_cosim.plant.dynamics`); default hanging at rest.
    n_sub, n_coarse
        RK4 sub-steps per sample period, near zero motor speed and elsewhere
        (:func:`mrm_cosim.plant.dynamics.sample_step`; ``n_coarse = 0``: always ``n_sub``).
    """

    def __init__(self, arm: ArmParams | None = None, effects: Effects | None = None,
                 x0: np.ndarray | None = None, n_sub: int = N_SUB, t0: float = 0.0,
                 n_coarse: int = N_COARSE) -> None:
        self.arm = (arm or ArmParams()).validate()
        self.effects = (effects or Effects()).validate()
        self.p = pack(self.arm, self.effects)
        self.n_sub = int(n_sub)
        self.n_coarse = int(n_coarse)
        self.x = initial_state(gamma=self.arm.gamma) if x0 is None else np.array(x0, float)
        if self.x.shape != (N_STATE,):
            raise ValueError(f"x0 must have {N_STATE} entries, got {self.x.shape}")
        self.t = float(t0)
        self.sensors = Sensors(self.arm)
        self.current = np.zeros(2)
        self._hint = np.zeros(N_HINT)

    def step(self, tau_cmd: np.ndarray) -> None:
        """Hold ``tau_cmd`` (Nm, motor shaft) over one sample period ``h_s`` and advance.

        The current sensor samples the current of this command (it flows during the step).
        Raises :class:`DivergenceError` (state untouched) if the step diverges.
        """
        tau_cmd = np.asarray(tau_cmd, dtype=float)
        if not np.all(np.isfinite(tau_cmd)):
            raise ValueError(f"tau_cmd is not finite: {tau_cmd}")
        x = self.x.copy()
        hint = self._hint.copy()
        sample_step(self.t, x, motor_torque(tau_cmd, self.p), self.p, self.arm.h_s, self.n_sub,
                    self.n_coarse, hint)
        if not is_sane(x):
            raise DivergenceError(f"plant state diverged in the step from t = {self.t:.6g} s")
        self.current = self.sensors.current(tau_cmd)
        self.x = x
        self._hint = hint
        self.t += self.arm.h_s

    def tau_f(self) -> np.ndarray:
        return np.array([transmission(self.x, self.p, j)[0] for j in range(2)])

    def outputs(self) -> PlantOutputs:
        """Encoders of the present state, the current of the last step, the true signals."""
        x = self.x
        th_m, q_m = self.sensors.encoders(x[2:4], x[0:2])
        tf = self.tau_f()
        return PlantOutputs(theta_meas=th_m, q_meas=q_m, current=self.current.copy(),
                            tau_sensor=tf.copy(), q=x[0:2].copy(), q_dot=x[4:6].copy(),
                            theta=x[2:4].copy(), theta_dot=x[6:8].copy(), tau_f=tf)


def simulate_open_loop(tau_cmd: np.ndarray, arm: ArmParams | None = None,
                       effects: Effects | None = None, x0: np.ndarray | None = None,
                       n_sub: int = N_SUB, t0: float = 0.0, seed: int | None = None,
                       n_coarse: int = N_COARSE) -> dict[str, np.ndarray]:
    """Drive the plant with a torque record, row k held over sample k.

    Timing as in docs/measurements.md section 2. Returns the columns of a measurement file for the N
    rows (sensors of row k at ``t_k``, the current of row k from ``tau_cmd[k]``) plus the true
    ``q_i``, ``q_dot_i``, ``theta_i``, ``theta_dot_i``, ``tau_f_i`` and the full ``state`` (N x 10).
    """
    arm = (arm or ArmParams()).validate()
    effects = (effects or Effects()).validate()
    tau_cmd = np.ascontiguousarray(np.asarray(tau_cmd, dtype=float).reshape(-1, 2))
    if not np.all(np.isfinite(tau_cmd)):
        raise ValueError("tau_cmd holds a non-finite value")
    p = pack(arm, effects)
    x0 = initial_state(gamma=arm.gamma) if x0 is None else np.asarray(x0, float)
    xs, tf, done = simulate(x0, t0, tau_cmd, p, int(n_sub), int(n_coarse))
    n = tau_cmd.shape[0]
    if done < n:
        t = t0 + done * arm.h_s
        raise DivergenceError(f"plant state diverged at sample {done} (t = {t:.6g} s)")
    xs, tf = xs[:n], tf[:n]
    sens = Sensors(arm, seed)
    th_m, q_m = sens.encoders(xs[:, 2:4], xs[:, 0:2])
    cur = sens.current_block(tau_cmd)
    out = {"time": t0 + arm.h_s * np.arange(n), "state": xs}
    for j in range(2):
        i = j + 1
        out[f"tau_cmd_{i}"] = tau_cmd[:, j]
        out[f"current_{i}"] = cur[:, j]
        out[f"theta_meas_{i}"] = th_m[:, j]
        out[f"q_meas_{i}"] = q_m[:, j]
        out[f"tau_sensor_{i}"] = tf[:, j]
        out[f"q_{i}"] = xs[:, j]
        out[f"theta_{i}"] = xs[:, 2 + j]
        out[f"q_dot_{i}"] = xs[:, 4 + j]
        out[f"theta_dot_{i}"] = xs[:, 6 + j]
        out[f"tau_f_{i}"] = tf[:, j]
    return out
