"""The effects library: optional physical effects beyond the reference model, off by default.

This module is the one definition of every effect (docs/adding_an_effect.md): :data:`EFFECTS`
holds one :class:`Effect` per word of the vocabulary of docs/measurements.md, with its
parameters (names, off-state defaults, units, ranges, descriptions), the names of its plant
terms and integrator floor (the jitted functions below), its synthetic level, its fit bounds and
start values; its candidate builder (``diagnosis/candidates.py``) and alternative forms
(``diagnosis/alien.py``) are looked up by its name, and ``tests/test_effect_registry.py`` checks
that every table agrees with it. Generated from it: :class:`mrm_cosim.params.Effects` (fields
per joint, suffix ``_1``/``_2``, also the FMU parameters of ``MRMPlant``), ``EFFECT_PARAMS``,
the effect fields of :class:`mrm_cosim.arm.Joint`, the effect part of the kernel index
(``plant/_index.py``), ``improve``'s bounds and start values and ``synth``'s levels. Every
default is the effect's off state, where the plant is exactly docs/model.md.

Notation: ``theta`` motor angle (rad, motor shaft), ``q`` joint angle,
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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numba as nb

from mrm_cosim.plant._jit import HOT

# --- the declarative part ------------------------------------------------------------------
# Ranges, generous (10 to 100 times what ``improve`` fits) but finite: a friction excess of
# 1e300 N.m is no arm's, and it would turn every result into NaN.
_TORQUE_M = dict(lo=0.0, lo_open=False, hi=10.0, hi_open=False)  # N.m at the motor shaft
_DELTA_M = dict(lo=-10.0, lo_open=False, hi=10.0, hi_open=False)
_PHASE = dict(lo=-1e3, lo_open=False, hi=1e3, hi_open=False)  # rad
_ANGLE = dict(lo=0.0, lo_open=False, hi=1.0, hi_open=False)  # rad, link side
_ANGLE_POS = dict(lo=0.0, hi=1.0, hi_open=False)
_CYCLES = dict(lo=0.0, hi=1e3, hi_open=False)  # cycles per revolution or per rad
_CYCLES0 = dict(lo=0.0, lo_open=False, hi=1e3, hi_open=False)
_SCALE = dict(lo=0.0, hi=1e3, hi_open=False)  # factors on a reference value
_TORQUE_L = dict(lo=0.0, lo_open=False, hi=1e3, hi_open=False)  # N.m, link side
_SLOPE = dict(lo=0.0, hi=1e12, hi_open=False)  # N.m/rad
_SPEED = dict(lo=0.0, hi=1e4, hi_open=False)  # rad/s
_DRIFT = dict(lo=-1.0, hi=100.0, hi_open=False)
_TIME = dict(lo=0.0, hi=1e9, hi_open=False)  # s
_KT = dict(lo=0.0, hi=100.0, hi_open=False)


@dataclass(frozen=True)
class Fit:
    """Bounds of a parameter in ``improve``'s fit (``log``: fitted as its logarithm)."""

    lo: float
    hi: float
    log: bool = False


@dataclass(frozen=True)
class Level:
    """A parameter's value in synthetic data (``synth``) at amplitude 1, on the reference module.

    ``scales``: multiplied by the amplitude (else fixed); ``relative``: a change of a factor
    whose off state is 1 (the value is ``1 + level``); ``lo``: the scaled value's floor;
    ``per``: module fields (``arm.MODULE_FIELDS``) whose product, over the reference module's,
    multiplies the value on another module, so that an effect is hidden at the same size
    *relative to its module* on a small wrist as on the reference joint (a hysteresis of
    ``0.25 N.m`` is 2 % of the reference module's link-side capacity ``gamma tau_max = 12 N.m``
    but 10 % of a 2.5 N.m wrist's). Empty: the same value on every module (angles, which the
    same encoders resolve on every module, speeds and factors). On the reference module the
    ratio is exactly 1, so the reference arm's levels are those of :attr:`value`.
    """

    value: float
    scales: bool = True
    relative: bool = False
    lo: float = -math.inf
    per: tuple[str, ...] = ()

    def at(self, amplitude: float, module: Any = None, reference: Any = None) -> float:
        """The parameter's value at ``amplitude`` on ``module`` (an object with the module
        fields, e.g. an :class:`mrm_cosim.arm.Joint` or ``ArmParams``), scaled by
        :attr:`per` against ``reference`` (the reference module, ``ArmParams()``); without a
        module, the reference module's value."""
        val = self.value * amplitude if self.scales else self.value
        if self.per and module is not None:
            val *= module_ratio(self.per, module, reference)
        if self.relative:
            val = 1.0 + val
        return max(val, self.lo)


def module_ratio(names: tuple[str, ...], module: Any, reference: Any) -> float:
    """``prod(module.f) / prod(reference.f)`` over the module fields ``names`` (exactly 1.0 for
    the reference module itself)."""
    num = math.prod(float(getattr(module, f)) for f in names)
    den = math.prod(float(getattr(reference, f)) for f in names)
    return num / den


@dataclass(frozen=True)
class Param:
    """One parameter of an effect: per joint (fields ``<stem>_<i>``), or, for the ``payload``
    effect only, the arm's own field ``m_p`` (``arm_field``; its range lives in
    :class:`mrm_cosim.params.ArmParams`).

    ``default`` is the off state; ``rng`` the allowed range (keywords of
    :func:`mrm_cosim.params.param`); ``desc`` the description for any joint.
    """

    stem: str
    default: float
    unit: str
    desc: str
    rng: Mapping[str, Any] = field(default_factory=dict)
    fit: Fit | None = None
    level: Level | None = None
    arm_field: bool = False


#: start values: ``start(coef, shape, current)`` -> {stem: value} for one joint, where
#: ``coef(name)`` is the joint's coefficient ``name`` of the best candidate variant
#: (``diagnosis/candidates.py``'s column names without the joint suffix), ``shape`` that
#: variant's shape parameters and ``current(stem)`` the model's present value
Start = Callable[[Callable[[str], float], Mapping[str, float], Callable[[str], float]],
                 dict[str, float]]


@dataclass(frozen=True)
class Effect:
    """The one definition of an effect (docs/adding_an_effect.md).

    Attributes
    ----------
    name
        The vocabulary word (docs/measurements.md section 4); also the key of its candidate
        builder in ``diagnosis.candidates.CANDIDATES`` and the ``effect`` of its alternative
        forms in ``diagnosis.alien.FORMS``.
    kind
        ``"transmission"``, ``"motor"``, ``"friction"`` (a motor effect in the friction law
        :func:`friction_total`) or ``"link"``: which rows of ``A(q) x_ddot = F`` it changes.
    params
        Its parameters (:class:`Param`), in field order.
    terms
        The jitted functions of this module that put it into the plant (its hook); the
        structural ones name the kernels of ``plant/dynamics.py`` and ``plant/chain.py``.
    floors
        The jitted functions of its integrator floor (empty: the effect makes no pole faster).
    start
        Start values of the fit (:data:`Start`), or None when ``grid`` gives them.
    grid
        Several starts for shapes without a good local start, tried in turn (per joint).
    refits_friction
        The fit frees the Coulomb and viscous levels (``coulomb_viscous``) with it: a
        friction that varies with position or time also moves its mean level.
    """

    name: str
    kind: str
    params: tuple[Param, ...]
    terms: tuple[str, ...]
    floors: tuple[str, ...] = ()
    start: Start | None = None
    grid: tuple[Mapping[str, float], ...] = ()
    refits_friction: bool = False

    @property
    def stems(self) -> tuple[str, ...]:
        return tuple(p.stem for p in self.params)


def _atan_start(prefix: str) -> Start:
    """Amplitude and phase of a harmonic from its sine and cosine coefficients."""
    def start(coef, shape, current):
        a, b = coef(f"{prefix}_sin"), coef(f"{prefix}_cos")
        return {f"{prefix}_n": shape["n"], f"{prefix}_A": math.hypot(a, b),
                f"{prefix}_phi": math.atan2(b, a)}
    return start


def _hyst_start(coef, shape, current):
    tau_h = max(abs(coef("hyst_tau")), 1e-3)
    return {"hyst_tau": tau_h, "hyst_k": tau_h / shape["width"]}


#: what the synthetic levels scale with on another module (:attr:`Level.per`): a link-side
#: torque with the module's link-side torque capacity, a friction torque with its Coulomb
#: level (or viscous, for ``b_delta``), a motor torque ripple with its motor torque capacity,
#: the Dahl slope with the flexspline's stiffness
_CAPACITY_L = ("gamma", "tau_max")
_FRICTION = ("f_c",)
_FRICTION_TERMS = ("friction_total", "friction_peak")
_FRICTION_FLOORS = ("friction_peak", "friction_level_slope")

EFFECTS: tuple[Effect, ...] = (
    Effect(
        "hysteresis", "transmission",
        (Param("hyst_tau", 0.0, "N.m", "hysteresis: half-height of the torque loop", _TORQUE_L,
               Fit(0.0, 5.0), Level(0.25, per=_CAPACITY_L)),
         Param("hyst_k", 2000.0, "N.m/rad", "hysteresis: initial slope of a Dahl branch", _SLOPE,
               Fit(10.0, 1e7, log=True),
               Level(3000.0, scales=False, per=("k_f0",)))),
        terms=("dahl_rate",), floors=("dahl_substeps", "stiff_substeps"), start=_hyst_start),
    Effect(
        "backlash", "transmission",
        (Param("backlash", 0.0, "rad", "backlash: half-width of the dead zone, link side",
               _ANGLE, Fit(0.0, 5e-3), Level(1.0e-4)),
         Param("backlash_eps", 2e-5, "rad", "backlash: smoothing of the dead-zone corners",
               _ANGLE_POS)),
        terms=("dead_zone",),
        start=lambda coef, shape, current: {
            "backlash": max(coef("backlash"), 0.0) * shape["width"]}),
    Effect(
        "kinematic_error", "transmission",
        (Param("ke_A", 0.0, "rad", "kinematic error: extra harmonic amplitude, link side",
               _ANGLE, Fit(0.0, 1e-3), Level(8.0e-5)),
         Param("ke_n", 1.0, "1", "kinematic error: cycles per motor revolution", _CYCLES,
               level=Level(1.0, scales=False)),
         Param("ke_phi", 0.0, "rad", "kinematic error: phase of the extra harmonic", _PHASE,
               Fit(-10.0, 10.0))),
        terms=("kinematic_error",), start=_atan_start("ke")),
    Effect(
        "stiffness", "transmission",
        (Param("stiff_scale", 1.0, "1", "stiffness: factor on the whole stiffness curve",
               _SCALE, Fit(0.1, 10.0, log=True), Level(-0.15, relative=True)),
         Param("stiff_c3", 0.0, "rad/(N.m)3", "stiffness: extra cubic compliance", _ANGLE,
               Fit(0.0, 1e-4))),
        terms=("phi_inv_d",), floors=("stiff_substeps",),
        start=lambda coef, shape, current: {
            "stiff_scale": 1.0 + (shape["level"] - 1.0) * coef("stiff_level")}),
    Effect(
        "cogging", "motor",
        (Param("cog_A", 0.0, "N.m", "cogging: ripple amplitude, motor shaft", _TORQUE_M,
               Fit(0.0, 0.05), Level(0.002, per=("tau_max",))),
         Param("cog_n", 6.0, "1", "cogging: cycles per motor revolution", _CYCLES,
               level=Level(6.0, scales=False)),
         Param("cog_phi", 0.0, "rad", "cogging: phase", _PHASE, Fit(-10.0, 10.0))),
        terms=("cogging_torque",), start=_atan_start("cog")),
    Effect(
        "stribeck", "friction",
        (Param("strib_f", 0.0, "N.m", "stribeck: extra static excess, motor shaft", _TORQUE_M,
               Fit(0.0, 0.05), Level(0.003, per=_FRICTION)),
         Param("strib_v", 0.05, "rad/s", "stribeck: Stribeck speed of the extra term, on w",
               _SPEED, Fit(1e-4, 1.0, log=True), Level(0.03, scales=False))),
        terms=_FRICTION_TERMS, floors=_FRICTION_FLOORS, refits_friction=True,
        start=lambda coef, shape, current: {"strib_v": shape["v"],
                                            "strib_f": max(coef("strib_f"), 0.0)}),
    Effect(
        "coulomb_viscous", "friction",
        (Param("fc_delta", 0.0, "N.m", "coulomb_viscous: change of Coulomb friction", _DELTA_M,
               Fit(-0.05, 0.05),
               Level(0.002, per=_FRICTION)),
         Param("b_delta", 0.0, "N.m.s/rad", "coulomb_viscous: change of viscous friction",
               _DELTA_M, Fit(-0.05, 0.05), Level(0.002, per=("b",)))),
        terms=_FRICTION_TERMS, floors=_FRICTION_FLOORS,
        start=lambda coef, shape, current: {"fc_delta": coef("fc_delta"),
                                            "b_delta": coef("b_delta")}),
    Effect(
        "position_friction", "friction",
        (Param("pf_A", 0.0, "N.m", "position_friction: amplitude, motor shaft", _TORQUE_M,
               Fit(0.0, 0.05), Level(0.002, per=_FRICTION)),
         Param("pf_k", 2.0, "1/rad", "position_friction: cycles per rad of joint angle",
               _CYCLES0, Fit(0.0, 20.0), Level(2.0, scales=False)),
         Param("pf_phi", 0.0, "rad", "position_friction: phase", _PHASE, Fit(-10.0, 10.0))),
        terms=_FRICTION_TERMS, floors=_FRICTION_FLOORS, refits_friction=True,
        grid=tuple({"pf_k": k, "pf_phi": ph, "pf_A": 0.001} for k in (1.0, 2.0, 4.0)
                   for ph in (0.0, math.pi / 2, math.pi, -math.pi / 2))),
    Effect(
        "friction_drift", "friction",
        (Param("drift_a", 0.0, "1", "friction_drift: final relative change of friction",
               _DRIFT, Fit(-0.95, 5.0), Level(-0.35, lo=-0.9)),
         Param("drift_tau", 20.0, "s", "friction_drift: time constant", _TIME,
               Fit(0.1, 1e4, log=True), Level(15.0, scales=False))),
        terms=_FRICTION_TERMS, floors=_FRICTION_FLOORS, refits_friction=True,
        grid=tuple({"drift_tau": tau, "drift_a": a} for tau in (5.0, 30.0, 200.0)
                   for a in (-0.3, 0.3))),
    Effect(
        "payload", "link",
        (Param("m_p", 0.0, "kg", "payload point mass at the tool point", fit=Fit(0.0, 20.0),
               level=Level(0.25), arm_field=True),),
        terms=("link_terms", "link_constants"),
        start=lambda coef, shape, current: {"m_p": current("m_p") + coef("m_p")}),
    Effect(
        "inertia", "link",
        (Param("link_inertia_scale", 1.0, "1", "inertia: factor on this link's own inertia I",
               _SCALE, Fit(0.1, 10.0, log=True), Level(0.35, relative=True)),
         Param("motor_inertia_scale", 1.0, "1", "inertia: factor on this joint's I_m", _SCALE,
               Fit(0.1, 10.0, log=True), Level(0.3, relative=True))),
        terms=("link_terms", "link_constants", "rhs"), floors=("stiff_substeps",),
        start=lambda coef, shape, current: {
            "link_inertia_scale": 1.0 + coef("link_inertia_scale"),
            "motor_inertia_scale": 1.0 + coef("motor_inertia_scale")}),
    Effect(
        "torque_constant", "motor",
        (Param("kt_scale", 1.0, "1", "torque_constant: true K_t / nominal K_t", _KT,
               Fit(0.2, 5.0, log=True), Level(-0.12, relative=True)),),
        terms=("motor_torque",),
        start=lambda coef, shape, current: {"kt_scale": 1.0 + coef("kt_torque")}),
)

#: effect name -> its definition
BY_NAME: dict[str, Effect] = {e.name: e for e in EFFECTS}
#: the per-joint effect parameters, in field order (``payload``'s ``m_p`` is the arm's)
JOINT_PARAMS: tuple[Param, ...] = tuple(p for e in EFFECTS for p in e.params if not p.arm_field)
EFFECT_STEMS: tuple[str, ...] = tuple(p.stem for p in JOINT_PARAMS)
#: offset of each stem in a joint's effect block (``E_<stem>``, compile-time constants below)
STEM_INDEX: dict[str, int] = {s: i for i, s in enumerate(EFFECT_STEMS)}
N_STEMS = len(EFFECT_STEMS)


def _check_registry() -> None:
    """Refuse an incomplete definition at import (no silent "no start values")."""
    seen: set[str] = set()
    for e in EFFECTS:
        if e.kind not in ("transmission", "motor", "friction", "link"):
            raise ValueError(f"effect {e.name}: unknown kind {e.kind!r}")
        if e.start is None and not e.grid:
            raise ValueError(f"effect {e.name}: neither start values nor a grid of starts")
        if not any(p.fit for p in e.params):
            raise ValueError(f"effect {e.name}: no parameter has fit bounds")
        if not any(p.level and p.level.scales for p in e.params):
            raise ValueError(f"effect {e.name}: no synthetic level that scales")
        for p in e.params:
            if p.stem in seen:
                raise ValueError(f"effect {e.name}: parameter {p.stem} is defined twice")
            seen.add(p.stem)


_check_registry()

# compile-time offsets of the friction parameters in a joint's effect block (numba freezes
# module integers); the kernels read ``p[e + s * E_<stem>]``, ``e`` the joint's first effect
# field and ``s`` the stride between stems (2 in the 2-DOF vector, 1 in the chain's)
E_strib_f, E_strib_v = STEM_INDEX["strib_f"], STEM_INDEX["strib_v"]
E_fc_delta, E_b_delta = STEM_INDEX["fc_delta"], STEM_INDEX["b_delta"]
E_pf_A, E_pf_k, E_pf_phi = STEM_INDEX["pf_A"], STEM_INDEX["pf_k"], STEM_INDEX["pf_phi"]
E_drift_a, E_drift_tau = STEM_INDEX["drift_a"], STEM_INDEX["drift_tau"]
E_cog_A, E_cog_n, E_cog_phi = STEM_INDEX["cog_A"], STEM_INDEX["cog_n"], STEM_INDEX["cog_phi"]

#: the head of a joint module's fields, in the order both parameter vectors lay them out from
#: ``gamma`` (``ArmParams`` and ``arm.MODULE_FIELDS``; checked by tests/test_effect_registry.py)
MODULE_HEAD: tuple[str, ...] = ("gamma", "I_m", "k_f0", "c_f", "k_w0", "c_w", "A_ke", "phi_ke",
                                "f_c", "f_s", "f_tau", "b", "eps_w")
_M = {name: i for i, name in enumerate(MODULE_HEAD)}
M_I_m, M_f_c, M_f_s, M_f_tau, M_b, M_eps_w = (_M["I_m"], _M["f_c"], _M["f_s"], _M["f_tau"],
                                              _M["b"], _M["eps_w"])


# --- the plant terms -----------------------------------------------------------------------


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
def cogging_torque(theta: float, p, e: int, s: int) -> float:
    """Motor torque ripple ``cog_A sin(cog_n theta + cog_phi)`` (``cogging``, Nm)."""
    ca = p[e + s * E_cog_A]
    if ca == 0.0:
        return 0.0
    return ca * math.sin(p[e + s * E_cog_n] * theta + p[e + s * E_cog_phi])


@nb.njit(inline="always", **HOT)
def friction_total(w: float, q: float, t: float, p, m: int, e: int, s: int) -> float:
    """Friction (35) of docs/model.md section 3 with the friction effects (Nm, motor shaft).

    ``p`` is a packed parameter vector, ``m`` the index of the joint module's ``gamma`` (its
    fields follow in the order of :data:`MODULE_HEAD`), ``e`` that of the joint's first effect
    field and ``s`` the stride between its effect stems (offsets ``E_<stem>``). A friction
    effect passes its parameters to :func:`friction_law` and adds its peak to
    :func:`friction_peak`. (Reading them here, computing on scalars and inlining this
    function in numba's IR keep the plant bit for bit what it was with 17 positional floats,
    and the chain as fast: reading ``p`` inside the law let LLVM's fast-math reassociate
    differently, 1e-15 apart, and without the inlining the 3-joint chain took 5 % longer.)
    """
    return friction_law(w, q, t, p[m + M_f_c], p[m + M_f_s], p[m + M_f_tau], p[m + M_b],
                        p[m + M_eps_w], p[e + s * E_strib_f], p[e + s * E_strib_v],
                        p[e + s * E_fc_delta], p[e + s * E_b_delta], p[e + s * E_pf_A],
                        p[e + s * E_pf_k], p[e + s * E_pf_phi], p[e + s * E_drift_a],
                        p[e + s * E_drift_tau])


@nb.njit(**HOT)
def friction_law(w: float, q: float, t: float, f_c: float, f_s: float, f_tau: float, b: float,
                 eps_w: float, strib_f: float, strib_v: float, fc_delta: float, b_delta: float,
                 pf_a: float, pf_k: float, pf_phi: float, drift_a: float,
                 drift_tau: float) -> float:
    """The friction of :func:`friction_total` on scalars: the model's Coulomb, Stribeck and
    viscous terms; ``coulomb_viscous`` changes the levels, ``stribeck`` and
    ``position_friction`` add to the Coulomb-like level, ``friction_drift`` scales the whole.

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


@nb.njit(**HOT)
def friction_peak(p, m: int, e: int, s: int) -> tuple[float, float]:
    """The largest Coulomb-like level (Nm) the friction of :func:`friction_total` can reach and
    its viscous slope on the motor speed (Nm s/rad): the friction pole at zero speed that the
    integrator floors (``dynamics.friction_substeps``) is ``(level / eps_w + visc) /
    (gamma I_m)``. Each friction effect adds its peak: ``stribeck`` its excess,
    ``position_friction`` twice its amplitude, ``friction_drift`` its largest factor."""
    gamma = p[m]
    level = (p[m + M_f_c] + p[e + s * E_fc_delta] + p[m + M_f_s] + abs(p[e + s * E_strib_f])
             + 2.0 * abs(p[e + s * E_pf_A]))
    level *= 1.0 + max(p[e + s * E_drift_a], 0.0)
    visc = abs(p[m + M_b] + p[e + s * E_b_delta]) / gamma
    return level, visc


@nb.njit(**HOT)
def friction_level_slope(p, m: int, e: int, s: int) -> float:
    """A bound of ``|d level / d w|`` (Nm s/rad) for the Coulomb-like level of
    :func:`friction_law`, times the drift's largest factor: the Stribeck terms
    ``f_s exp(-f_tau w^2)`` and ``strib_f exp(-(w / strib_v)^2)`` have the largest slopes
    ``f_s sqrt(2 f_tau / e)`` and ``|strib_f| sqrt(2 / e) / strib_v``. Away from zero speed,
    where ``tanh``'s slope has died out, this term (with the viscous one) is what is left of
    the friction pole (the speed-aware stick floor of ``chain.joint_stick_substeps``)."""
    c = math.sqrt(2.0 / math.e)
    slope = p[m + M_f_s] * c * math.sqrt(max(p[m + M_f_tau], 0.0))
    sv = p[e + s * E_strib_v]
    if p[e + s * E_strib_f] != 0.0:
        slope += abs(p[e + s * E_strib_f]) * c / sv
    return slope * (1.0 + max(p[e + s * E_drift_a], 0.0))
