"""Sensors of the arm (docs/model.md section 5), all sampled at ``h_s``.

* motor encoder ``theta_meas = d_m round(theta / d_m)``, ``d_m = 2 pi / N_m``;
* link encoder ``q_meas = d_l round(q / d_l)``, ``d_l = 2 pi / N_l``;
* motor current ``i_meas = lsb_i round((tau_c / K_t + n) / lsb_i)``, ``n ~ N(0, sigma_i^2)``,
  ``tau_c = clip(tau_cmd)`` (the drive converts with the nominal ``K_t``);
* an ideal joint-torque sensor ``tau_sensor = tau_f`` (link side).

All noise comes from one generator seeded once (``numpy.random.default_rng(seed)``), two normal
draws per sample (joint 1, then joint 2): the same seed gives the same data.
"""

from __future__ import annotations

import numpy as np

from mrm_cosim.params import ArmParams


def quantize(x: np.ndarray | float, step: float) -> np.ndarray:
    """Round to the nearest multiple of ``step`` (encoder / ADC quantization)."""
    return step * np.round(np.asarray(x, dtype=float) / step)


class Sensors:
    """Encoder and current models with their own seeded generator (explicit state)."""

    def __init__(self, arm: ArmParams, seed: int | None = None) -> None:
        self.arm = arm
        self.d_m = 2.0 * np.pi / arm.N_m
        self.d_l = 2.0 * np.pi / arm.N_l
        self.rng = np.random.default_rng(int(arm.seed if seed is None else seed))

    def encoders(self, theta: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return quantize(theta, self.d_m), quantize(q, self.d_l)

    def current(self, tau_cmd: np.ndarray) -> np.ndarray:
        """One noisy quantized current sample per joint; consumes two normal draws."""
        a = self.arm
        tau_c = np.clip(np.asarray(tau_cmd, dtype=float), -a.tau_max, a.tau_max)
        n = self.rng.standard_normal(2) * a.sigma_i
        return quantize(tau_c / a.K_t + n, a.lsb_i)

    def current_block(self, tau_cmd: np.ndarray) -> np.ndarray:
        """Current samples for an (N x 2) command array, same draws as N calls of current()."""
        a = self.arm
        tau_c = np.clip(np.asarray(tau_cmd, dtype=float), -a.tau_max, a.tau_max)
        n = self.rng.standard_normal(tau_c.shape) * a.sigma_i
        return quantize(tau_c / a.K_t + n, a.lsb_i)
