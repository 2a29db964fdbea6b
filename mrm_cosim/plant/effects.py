"""The effects library: optional physical effects beyond the reference model, off by default.

Each effect is one word of the vocabulary of docs/measurements.md; its parameters are fields of
:class:`mrm_cosim.params.Effects` (per joint, suffix ``_1``/``_2``) and FMU parameters of
``MRMPlant`` with the same names. Every default is the effect's off state, where the plant is
exactly docs/model.md. Notation: ``theta`` motor angle (rad, motor shaft), ``q`` joint angle,
``w = theta_dot / gamma``, ``dtheta`` the link-side torsion of docs/model.md section 2.

hysteresis -- torque-torsion hysteresis of the flexspline (Dahl model)
    A state ``z`` (Nm) adds to the transmitted torque, ``tau_f = phi^-1(dtheta) + z``, with
    ``dz/dt = hyst_k (v - |v| z / hyst_tau)``, ``v = d(dtheta)/dt``. Each reversal of the torsion
    rate starts a branch of initial slope ``hyst_k`` that saturates at ``+-hyst_tau``: a loop of
    height ``2 hyst_tau`` in torque vs torsion, rate-independent, dissipative.
    Parameters: ``hyst_tau`` (Nm, 0 = off), ``hyst_k`` (Nm/rad).
backlash -- lost motion around zero torsion (smooth dead zone)
    The spring sees ``dz(dtheta) = dtheta - (sqrt((dtheta + B)^2 + e^2) - sqrt((dtheta - B)^2 +
    e^2)) / 2``: zero over ``|dtheta| < B``, shifted by ``B`` beyond, corners rounded over ``e``.
    The torque is ``phi^-1(dz) dz'(dtheta)`` so that the spring energy stays a potential.
    Parameters: ``backlash`` = B (rad, link side, half-width; 0 = off), ``backlash_eps`` = e (rad).
kinematic_error -- transmission error beyond the modelled two-per-revolution harmonic
    ``e_ke(theta) = A_ke sin(2 theta + phi_ke) + ke_A sin(ke_n theta + ke_phi)`` (rad, link side);
    it enters the torsion and, through ``e_ke'``, the motor's reaction (docs/model.md section 4).
    Parameters: ``ke_A`` (rad, 0 = off), ``ke_n`` (cycles per motor revolution), ``ke_phi`` (rad).
stiffness -- torque-torsion curve of another level or shape
    ``phi_eff(tau) = phi(tau) / stiff_scale + stiff_c3 tau^3``: ``stiff_scale`` multiplies the
    stiffness at every torque, ``stiff_c3`` adds a softening cubic compliance.
    Parameters: ``stiff_scale`` (1, 1 = off), ``stiff_c3`` (rad/Nm^3, 0 = off).
cogging -- motor torque ripple periodic in the motor angle
    ``tau_cog = cog_A sin(cog_n theta + cog_phi)`` adds to the motor torque (Nm, motor shaft).
    Parameters: ``cog_A`` (Nm, 0 = off), ``cog_n`` (cycles per motor revolution), ``cog_phi``.
stribeck -- extra low-speed friction excess
    ``strib_f exp(-(w / strib_v)^2) sgn_eps(w)`` adds to the friction (Nm, motor shaft).
    Parameters: ``strib_f`` (Nm, 0 = off), ``strib_v`` (rad/s of w).
coulomb_viscous -- Coulomb or viscous friction level unlike the model's
    ``f_c -> f_c + fc_delta``, ``b -> b + b_delta``.
    Parameters: ``fc_delta`` (Nm), ``b_delta`` (Nm s/rad); both 0 = off.
position_friction -- friction varying with the joint position (the paper's ``f_q``)
    ``pf_A (1 + sin(pf_k q + pf_phi)) sgn_eps(w)`` adds to the friction: a Coulomb-like level that
    is always >= 0 (so still dissipative) and varies with the joint angle ``q`` of the joint.
    Parameters: ``pf_A`` (Nm, 0 = off), ``pf_k`` (rad of phase per rad of q), ``pf_phi`` (rad).
friction_drift -- friction changing over the run (warm-up, temperature)
    All friction of the joint is multiplied by ``1 + drift_a (1 - exp(-t / drift_tau))``.
    Parameters: ``drift_a`` (1, > -1, 0 = off; negative for warm-up), ``drift_tau`` (s).
payload -- an unmodelled mass at the tool point
    The reference field ``m_p`` (kg) of :class:`~mrm_cosim.params.ArmParams`; enters ``M(q)``
    and gravity as docs/model.md section 4 writes.
inertia -- link or motor inertia unlike the model's
    ``I_i -> link_inertia_scale_i I_i`` (link i about its centre of mass) and
    ``I_m,i -> motor_inertia_scale_i I_m``. Parameters: both factors (1, 1 = off).
torque_constant -- motor torque constant unlike the model's
    The drive turns the command into current with the nominal ``K_t`` (the current sensor reads
    ``clip(tau_cmd)/K_t`` plus noise) but the motor delivers ``kt_scale clip(tau_cmd)``.
    Parameter: ``kt_scale`` = true/nominal (1, 1 = off).
"""

from __future__ import annotations

import math

import numba as nb

from mrm_cosim.plant._jit import HOT


@nb.njit(**HOT)
def dead_zone(d: float, width: float, eps: float) -> tuple[float, float]:
    """Smooth dead zone ``dz(d)`` and its slope ``dz'(d)`` (``backlash``)."""
    if width <= 0.0:
        return d, 1.0
    sp = math.sqrt((d + width) ** 2 + eps * eps)
    sm = math.sqrt((d - width) ** 2 + eps * eps)
    val = d - 0.5 * (sp - sm)
    slope = 1.0 - 0.5 * ((d + width) / sp - (d - width) / sm)
    return val, slope


@nb.njit(**HOT)
def dahl_rate(z: float, v: float, tau_h: float, k_h: float) -> float:
    """Rate of the Dahl hysteresis torque (``hysteresis``); zero when switched off."""
    if tau_h <= 0.0:
        return 0.0
    return k_h * (v - abs(v) * z / tau_h)


#: largest ``lambda dt`` of a sub-step for the Dahl state's pole (``hysteresis``, see
#: :func:`dahl_substeps`); RK4 is stable for real poles up to 2.79
LAMBDA_DT_DAHL = 1.0


@nb.njit(**HOT)
def dahl_substeps(v0: float, dv: float, tau_h: float, k_h: float, h: float) -> int:
    """Sub-steps over ``h`` that keep ``lambda dt <= LAMBDA_DT_DAHL`` for the Dahl state's pole
    ``lambda = hyst_k |v| / hyst_tau`` (the slope of :func:`dahl_rate` in ``z``); 0 when the
    ``hysteresis`` effect is off. ``|v|`` is the larger of the torsion rate ``v0`` at the
    sample's start and its extrapolation ``v0 + 1.5 h dv`` (as the friction floor extrapolates
    the motor speed). Without this floor ``hyst_tau = 0.05 N.m`` at the default ``hyst_k``
    diverged at the coarse sub-steps (docs/integrator.md).
    """
    if tau_h <= 0.0:
        return 0
    v = max(abs(v0), abs(v0 + 1.5 * h * dv))
    m = math.ceil(h * abs(k_h) * v / (tau_h * LAMBDA_DT_DAHL))
    if not m < 10000.0:  # also NaN: a state gone bad, caught by is_sane after the step
        return 10000
    return int(m)


@nb.njit(**HOT)
def friction_total(w: float, q: float, t: float, f_c: float, f_s: float, f_tau: float, b: float,
                   eps_w: float, strib_f: float, strib_v: float, fc_delta: float, b_delta: float,
                   pf_a: float, pf_k: float, pf_phi: float, drift_a: float,
                   drift_tau: float) -> float:
    """Friction (35) of docs/model.md section 3 with the four friction effects (Nm, motor shaft).

    Away from zero speed two transcendental calls are skipped (they are a tenth of the plant's
    right-hand side): ``tanh(a)`` is exactly 1.0 in double precision for ``a >= 20``
    (``1 - tanh(20) = 8.5e-18``), and ``f_s exp(-f_tau w^2)`` is below ``f_s 2e-22`` when
    ``f_tau w^2 > 50``.
    """
    a = w / eps_w
    if a >= 20.0:
        s = 1.0
    elif a <= -20.0:
        s = -1.0
    else:
        s = math.tanh(a)
    level = f_c + fc_delta
    e = f_tau * w * w
    if e <= 50.0:
        level += f_s * math.exp(-e)
    if strib_f != 0.0:
        level += strib_f * math.exp(-((w / strib_v) ** 2))
    if pf_a != 0.0:
        level += pf_a * (1.0 + math.sin(pf_k * q + pf_phi))
    f = level * s + (b + b_delta) * w
    if drift_a != 0.0:
        f *= 1.0 + drift_a * (-math.expm1(-t / drift_tau))
    return f
