"""Joint friction on the motor shaft (docs/model.md section 3, paper eq. (35)).

With ``w = theta_dot / gamma`` (motor speed in joint units)::

    f(w) = (f_c + f_s exp(-f_tau w^2)) sgn_eps(w) + b w,    sgn_eps(w) = tanh(w / eps_w)

The friction effects of the library (``stribeck``, ``coulomb_viscous``, ``position_friction``,
``friction_drift``) extend this in :func:`mrm_cosim.plant.effects.friction_total`.
"""

from __future__ import annotations

import math

import numba as nb

from mrm_cosim.plant._jit import FAST


@nb.njit(cache=True, fastmath=FAST)
def sgn_eps(w: float, eps_w: float) -> float:
    """Smoothed sign ``tanh(w / eps_w)``."""
    return math.tanh(w / eps_w)


@nb.njit(cache=True, fastmath=FAST)
def friction(w: float, f_c: float, f_s: float, f_tau: float, b: float, eps_w: float) -> float:
    """Reference friction torque (Nm, motor shaft) at joint-unit motor speed ``w`` (rad/s)."""
    return (f_c + f_s * math.exp(-f_tau * w * w)) * math.tanh(w / eps_w) + b * w
