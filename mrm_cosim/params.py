"""Plant parameters: the reference arm of docs/model.md and the optional physical effects.

Two frozen dataclasses, both flat so that every field is also the name of an FMU parameter:

* :class:`ArmParams` -- the reference model (docs/model.md sections 1-5), defaults equal to
  ``reference_mrm2.toml``. Both joints are the same harmonic-drive module type, so the joint
  fields are shared by joint 1 and joint 2, as in the TOML file.
* :class:`Effects` -- the effects library (``mrm_cosim/plant/effects.py`` documents the physics),
  one field per joint (suffix ``_1``/``_2``); every default switches its effect off.

``pack(arm, effects)`` lays both out in one float vector for the compiled right-hand side; the
index of every field is a module constant (``IDX[name]``), so the compiled code reads constants.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np


class ParameterError(ValueError):
    """An impossible parameter value: the message names the field, the value and the range."""


#: largest model or arm file read (a valid TOML file of a gigabyte would otherwise be read,
#: parsed and, for an arm file, stored in the plant FMU)
MAX_TOML_BYTES = 1 << 20


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Parse a TOML file of the user's (a model or arm file), strictly.

    Raises
    ------
    ParameterError
        One line naming ``what`` and the file: cannot be read (missing, a folder, no
        permission), larger than :data:`MAX_TOML_BYTES`, not UTF-8 (with the line and byte),
        or not valid TOML.
    """
    p = str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_TOML_BYTES + 1)
    except OSError as exc:
        raise ParameterError(f"{what} {p}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise ParameterError(f"{what} {p}: larger than {MAX_TOML_BYTES >> 20} MB; a {what} is "
                             "a few kilobytes of TOML")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ParameterError(f"{what} {p}: line {line}: not UTF-8 text (byte "
                             f"0x{raw[exc.start]:02x} at offset {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{what} {p}: not valid TOML: {exc}") from None


def _check(name: str, value: float, lo: float, hi: float, lo_open: bool, hi_open: bool,
           integer: bool = False) -> None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"parameter {name} = {value!r} is not a number") from None
    ok = math.isfinite(v) or (math.isinf(hi) and v == hi and not hi_open)
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if integer and ok:
        ok = v == int(v)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        kind = " (an integer)" if integer else ""
        raise ParameterError(f"parameter {name} = {value!r} is outside its allowed range"
                             f"{kind} {lb}{lo:g}, {hi:g}{rb}")


def validate_fields(obj: Any, integers: frozenset[str] | set[str] = frozenset()) -> None:
    """Check every field of a dataclass against the ``range`` in its metadata (see
    :func:`param`)."""
    for f in fields(obj):
        lo, hi, lo_open, hi_open = f.metadata.get("range", (-math.inf, math.inf, True, True))
        _check(f.name, getattr(obj, f.name), lo, hi, lo_open, hi_open, f.name in integers)


def param(default: float, unit: str, desc: str, lo: float = -math.inf, hi: float = math.inf,
          lo_open: bool = True, hi_open: bool = True) -> Any:
    """A dataclass field with its unit, description and allowed range (open or closed ends),
    which :func:`validate_fields` checks; the parameter classes of the estimator, controller
    and trajectory use it too."""
    return field(default=default, metadata={"unit": unit, "description": desc,
                                            "range": (lo, hi, lo_open, hi_open)})


#: smallest link-side inertia a joint may move (kg.m2): a 10 g mass 1 cm from the axis
MIN_LINK_INERTIA = 1e-6

POS = dict(lo=0.0, lo_open=True)  # strictly positive
NONNEG = dict(lo=0.0, lo_open=False)


@dataclass(frozen=True)
class ArmParams:
    """Reference 2-DOF arm with harmonic-drive joints (docs/model.md, ``reference_mrm2.toml``)."""

    # [arm]
    g: float = param(9.81, "m/s2", "gravity, vertical plane, q = 0 hanging down", **NONNEG)
    # [link1]
    m1: float = param(1.2, "kg", "link 1 mass", **POS)
    l1: float = param(0.30, "m", "link 1 length, joint 1 to joint 2", **POS)
    lc1: float = param(0.15, "m", "joint 1 to link 1 centre of mass", **NONNEG)
    I1: float = param(0.009, "kg.m2", "link 1 inertia about its centre of mass", **NONNEG)
    # [link2]
    m2: float = param(0.5, "kg", "link 2 mass", **POS)
    l2: float = param(0.25, "m", "link 2 length, joint 2 to tool point", **POS)
    lc2: float = param(0.125, "m", "joint 2 to link 2 centre of mass", **NONNEG)
    I2: float = param(0.0026, "kg.m2", "link 2 inertia about its centre of mass", **NONNEG)
    # [actuator2], [payload]
    m_a2: float = param(0.6, "kg", "actuator 2 carried at the elbow (point mass)", **NONNEG)
    m_p: float = param(0.0, "kg", "payload point mass at the tool point", **NONNEG)
    # [joint]: both joints
    gamma: float = param(100.0, "1", "harmonic-drive reduction ratio", lo=1.0, lo_open=False)
    I_m: float = param(4.0e-6, "kg.m2", "motor rotor + wave generator inertia, motor side", **POS)
    k_f0: float = param(2500.0, "N.m/rad", "flexspline stiffness at zero torque, link side", **POS)
    c_f: float = param(0.25, "1/(N.m)", "flexspline stiffening", **POS)
    k_w0: float = param(
        0.5, "N.m/rad", "wave-generator stiffness at zero torque, motor side", **POS
    )
    c_w: float = param(100.0, "1/(N.m)", "wave-generator stiffening", **POS)
    A_ke: float = param(8.0e-5, "rad", "kinematic error amplitude, link side, 2 cycles/motor rev",
                        **NONNEG)
    phi_ke: float = param(0.0, "rad", "kinematic error phase")
    f_c: float = param(0.004, "N.m", "Coulomb friction, motor shaft", **NONNEG)
    f_s: float = param(0.002, "N.m", "Stribeck excess friction, motor shaft", **NONNEG)
    f_tau: float = param(100.0, "s2/rad2", "Stribeck shape on w = theta_dot/gamma", **NONNEG)
    b: float = param(0.004, "N.m.s/rad", "viscous friction per rad/s of w, motor shaft", **NONNEG)
    eps_w: float = param(0.002, "rad/s", "smoothing of sgn(w)", **POS)
    K_t: float = param(0.035, "N.m/A", "motor torque constant", **POS)
    tau_max: float = param(0.12, "N.m", "motor torque limit, motor shaft", **POS)
    # [sensors]
    h_s: float = param(0.001, "s", "sample period of every sensor and of the torque command", **POS)
    N_m: float = param(16384.0, "1", "motor encoder counts per motor revolution", lo=1.0,
                       lo_open=False)
    N_l: float = param(131072.0, "1", "link encoder counts per link revolution", lo=1.0,
                       lo_open=False)
    sigma_i: float = param(0.02, "A", "current noise standard deviation", **NONNEG)
    lsb_i: float = param(0.00244, "A", "current ADC step", **POS)
    seed: float = param(0.0, "1", "seed of the sensor-noise generator", lo=0.0, lo_open=False,
                        hi=2.0**53)

    def validate(self) -> ArmParams:
        """Raise :class:`ParameterError` naming the first field outside its range."""
        validate_fields(self)
        if self.lc1 > self.l1 * 10 or self.lc2 > self.l2 * 10:
            raise ParameterError("parameter lc1/lc2 is more than ten link lengths: check units")
        # Each range above allows a zero or tiny mass; together they can leave a link without
        # inertia, and the link dynamics divide by it (m1 = I1 = m2 = I2 = m_a2 = 1e-300 gave
        # "division by zero"). Floor: the inertia each joint moves, at the worst elbow angle.
        d = self.I2 + self.m2 * self.lc2**2 + self.m_p * self.l2**2
        b = self.l1 * (self.m2 * self.lc2 + self.m_p * self.l2)
        a = (self.I1 + self.m1 * self.lc1**2 + (self.m_a2 + self.m2 + self.m_p) * self.l1**2
             + d)
        j1 = (a * d - d * d - b * b) / d if d > 0 else 0.0
        for joint, j, names in ((2, d, "m2, lc2, I2, m_p"),
                                (1, j1, "m1, lc1, I1, m_a2, m2, lc2, I2, m_p")):
            if not j >= MIN_LINK_INERTIA:
                raise ParameterError(
                    f"parameters {names} give joint {joint} a link inertia of {j:.3g} kg.m2,"
                    f" below {MIN_LINK_INERTIA:g} kg.m2: a link needs mass")
        return self

    def replace(self, **changes: float) -> ArmParams:
        return replace(self, **changes)

    @property
    def tau_L(self) -> float:
        """Flexspline torque where the arctan law hands over to its linear continuation."""
        return 3.0 / self.c_f


def _e(default: float, unit: str, desc: str, **rng: Any) -> Any:
    return param(default, unit, desc, **rng)


# Upper bounds of the effects, generous (10 to 100 times what ``improve`` fits) but finite: a
# friction excess of 1e300 N.m is no arm's, and it would turn every result into NaN.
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


# The effects library: effect name -> its parameter stems. The physics and equations live in
# mrm_cosim/plant/effects.py (one docstring per effect); the FMU exposes every field.
EFFECT_PARAMS: dict[str, tuple[str, ...]] = {
    "hysteresis": ("hyst_tau", "hyst_k"),
    "backlash": ("backlash", "backlash_eps"),
    "kinematic_error": ("ke_A", "ke_n", "ke_phi"),
    "stiffness": ("stiff_scale", "stiff_c3"),
    "cogging": ("cog_A", "cog_n", "cog_phi"),
    "stribeck": ("strib_f", "strib_v"),
    "coulomb_viscous": ("fc_delta", "b_delta"),
    "position_friction": ("pf_A", "pf_k", "pf_phi"),
    "friction_drift": ("drift_a", "drift_tau"),
    "payload": ("m_p",),
    "inertia": ("link_inertia_scale", "motor_inertia_scale"),
    "torque_constant": ("kt_scale",),
}
EFFECT_NAMES: tuple[str, ...] = tuple(EFFECT_PARAMS)


@dataclass(frozen=True)
class Effects:
    """Optional physical effects, per joint (``_1``, ``_2``); the defaults switch all off.

    ``payload`` is the reference field :attr:`ArmParams.m_p`. See ``mrm_cosim.plant.effects``.
    """

    # hysteresis: Dahl-type state in the transmitted torque
    hyst_tau_1: float = _e(0.0, "N.m", "hysteresis: half-height of the torque loop", **_TORQUE_L)
    hyst_tau_2: float = _e(0.0, "N.m", "hysteresis: half-height of the torque loop", **_TORQUE_L)
    hyst_k_1: float = _e(2000.0, "N.m/rad", "hysteresis: initial slope of a Dahl branch", **_SLOPE)
    hyst_k_2: float = _e(2000.0, "N.m/rad", "hysteresis: initial slope of a Dahl branch", **_SLOPE)
    # backlash: smooth dead zone of the torsion
    backlash_1: float = _e(0.0, "rad", "backlash: half-width of the dead zone, link side", **_ANGLE)
    backlash_2: float = _e(0.0, "rad", "backlash: half-width of the dead zone, link side", **_ANGLE)
    backlash_eps_1: float = _e(2e-5, "rad", "backlash: smoothing of the dead-zone corners",
                               **_ANGLE_POS)
    backlash_eps_2: float = _e(2e-5, "rad", "backlash: smoothing of the dead-zone corners",
                               **_ANGLE_POS)
    # kinematic_error: one extra harmonic of the transmission error in the motor angle
    ke_A_1: float = _e(0.0, "rad", "kinematic error: extra harmonic amplitude, link side", **_ANGLE)
    ke_A_2: float = _e(0.0, "rad", "kinematic error: extra harmonic amplitude, link side", **_ANGLE)
    ke_n_1: float = _e(1.0, "1", "kinematic error: cycles per motor revolution", **_CYCLES)
    ke_n_2: float = _e(1.0, "1", "kinematic error: cycles per motor revolution", **_CYCLES)
    ke_phi_1: float = _e(0.0, "rad", "kinematic error: phase of the extra harmonic", **_PHASE)
    ke_phi_2: float = _e(0.0, "rad", "kinematic error: phase of the extra harmonic", **_PHASE)
    # stiffness: level and shape of the compliance
    stiff_scale_1: float = _e(1.0, "1", "stiffness: factor on the whole stiffness curve", **_SCALE)
    stiff_scale_2: float = _e(1.0, "1", "stiffness: factor on the whole stiffness curve", **_SCALE)
    stiff_c3_1: float = _e(0.0, "rad/(N.m)3", "stiffness: extra cubic compliance", **_ANGLE)
    stiff_c3_2: float = _e(0.0, "rad/(N.m)3", "stiffness: extra cubic compliance", **_ANGLE)
    # cogging: motor torque ripple
    cog_A_1: float = _e(0.0, "N.m", "cogging: ripple amplitude, motor shaft", **_TORQUE_M)
    cog_A_2: float = _e(0.0, "N.m", "cogging: ripple amplitude, motor shaft", **_TORQUE_M)
    cog_n_1: float = _e(6.0, "1", "cogging: cycles per motor revolution", **_CYCLES)
    cog_n_2: float = _e(6.0, "1", "cogging: cycles per motor revolution", **_CYCLES)
    cog_phi_1: float = _e(0.0, "rad", "cogging: phase", **_PHASE)
    cog_phi_2: float = _e(0.0, "rad", "cogging: phase", **_PHASE)
    # stribeck: extra low-speed friction excess (Gaussian shape of its own)
    strib_f_1: float = _e(0.0, "N.m", "stribeck: extra static excess, motor shaft", **_TORQUE_M)
    strib_f_2: float = _e(0.0, "N.m", "stribeck: extra static excess, motor shaft", **_TORQUE_M)
    strib_v_1: float = _e(0.05, "rad/s", "stribeck: Stribeck speed of the extra term, on w",
                          **_SPEED)
    strib_v_2: float = _e(0.05, "rad/s", "stribeck: Stribeck speed of the extra term, on w",
                          **_SPEED)
    # coulomb_viscous: changed friction levels (added to f_c and b)
    fc_delta_1: float = _e(0.0, "N.m", "coulomb_viscous: change of Coulomb friction", **_DELTA_M)
    fc_delta_2: float = _e(0.0, "N.m", "coulomb_viscous: change of Coulomb friction", **_DELTA_M)
    b_delta_1: float = _e(0.0, "N.m.s/rad", "coulomb_viscous: change of viscous friction",
                          **_DELTA_M)
    b_delta_2: float = _e(0.0, "N.m.s/rad", "coulomb_viscous: change of viscous friction",
                          **_DELTA_M)
    # position_friction: friction varying with the joint position (the paper's f_q)
    pf_A_1: float = _e(0.0, "N.m", "position_friction: amplitude, motor shaft", **_TORQUE_M)
    pf_A_2: float = _e(0.0, "N.m", "position_friction: amplitude, motor shaft", **_TORQUE_M)
    pf_k_1: float = _e(2.0, "1/rad", "position_friction: cycles per rad of joint angle", **_CYCLES0)
    pf_k_2: float = _e(2.0, "1/rad", "position_friction: cycles per rad of joint angle", **_CYCLES0)
    pf_phi_1: float = _e(0.0, "rad", "position_friction: phase", **_PHASE)
    pf_phi_2: float = _e(0.0, "rad", "position_friction: phase", **_PHASE)
    # friction_drift: friction level changing during the run
    drift_a_1: float = _e(0.0, "1", "friction_drift: final relative change of friction", **_DRIFT)
    drift_a_2: float = _e(0.0, "1", "friction_drift: final relative change of friction", **_DRIFT)
    drift_tau_1: float = _e(20.0, "s", "friction_drift: time constant", **_TIME)
    drift_tau_2: float = _e(20.0, "s", "friction_drift: time constant", **_TIME)
    # inertia: scale factors (link i's own inertia I_i; motor i's rotor I_m)
    link_inertia_scale_1: float = _e(1.0, "1", "inertia: factor on I1", **_SCALE)
    link_inertia_scale_2: float = _e(1.0, "1", "inertia: factor on I2", **_SCALE)
    motor_inertia_scale_1: float = _e(1.0, "1", "inertia: factor on motor 1's I_m", **_SCALE)
    motor_inertia_scale_2: float = _e(1.0, "1", "inertia: factor on motor 2's I_m", **_SCALE)
    # torque_constant: true torque per commanded torque (the drive converts with the nominal K_t)
    kt_scale_1: float = _e(1.0, "1", "torque_constant: true K_t / nominal K_t, joint 1", **_KT)
    kt_scale_2: float = _e(1.0, "1", "torque_constant: true K_t / nominal K_t, joint 2", **_KT)

    def validate(self) -> Effects:
        """Raise :class:`ParameterError` naming the first field outside its range."""
        validate_fields(self)
        return self

    def replace(self, **changes: float) -> Effects:
        return replace(self, **changes)

    def active(self) -> list[str]:
        """Names of the effects that differ from their off state (``payload`` excluded)."""
        off = Effects()
        out = []
        for name, stems in EFFECT_PARAMS.items():
            for stem in stems:
                if any(getattr(self, f"{stem}_{j}", None) != getattr(off, f"{stem}_{j}", None)
                       for j in (1, 2)):
                    out.append(name)
                    break
        return out


ARM_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(ArmParams))
EFFECT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Effects))
ALL_FIELDS: tuple[str, ...] = ARM_FIELDS + EFFECT_FIELDS
IDX: dict[str, int] = {name: i for i, name in enumerate(ALL_FIELDS)}
N_PARAMS = len(ALL_FIELDS)


def field_info(name: str) -> dict[str, Any]:
    """Unit, description and default of a parameter of either dataclass."""
    for cls in (ArmParams, Effects):
        for f in fields(cls):
            if f.name == name:
                return {"unit": f.metadata["unit"], "description": f.metadata["description"],
                        "default": f.default}
    raise KeyError(name)


def pack(arm: ArmParams, effects: Effects | None = None) -> np.ndarray:
    """Flat float64 vector of all parameters, in the order of :data:`ALL_FIELDS`."""
    effects = Effects() if effects is None else effects
    return np.array([float(getattr(arm, n)) for n in ARM_FIELDS]
                    + [float(getattr(effects, n)) for n in EFFECT_FIELDS], dtype=np.float64)


def split(values: dict[str, float]) -> tuple[ArmParams, Effects]:
    """Build validated (arm, effects) from a flat name -> value mapping; unknown names refused."""
    unknown = sorted(set(values) - set(ALL_FIELDS))
    if unknown:
        raise ParameterError(f"unknown plant parameter(s): {', '.join(unknown)}")
    arm = ArmParams(**{k: float(v) for k, v in values.items() if k in ARM_FIELDS}).validate()
    eff = Effects(**{k: float(v) for k, v in values.items() if k in EFFECT_FIELDS}).validate()
    return arm, eff


_TOML_MAP = {
    ("arm", "g"): "g",
    ("link1", "m"): "m1", ("link1", "l"): "l1", ("link1", "lc"): "lc1", ("link1", "I"): "I1",
    ("link2", "m"): "m2", ("link2", "l"): "l2", ("link2", "lc"): "lc2", ("link2", "I"): "I2",
    ("actuator2", "m"): "m_a2", ("payload", "m"): "m_p",
}


def load_reference(path: str | Path | None = None) -> ArmParams:
    """Read a parameter file laid out as ``reference_mrm2.toml`` (default: the shipped copy)."""
    if path is None:
        text = resources.files("mrm_cosim").joinpath("data/reference_mrm2.toml").read_text()
    else:
        text = Path(path).read_text()
    doc = tomllib.loads(text)
    values: dict[str, float] = {}
    for section, table in doc.items():
        for key, val in table.items():
            name = _TOML_MAP.get((section, key), key if section in ("joint", "sensors") else None)
            if name is None or name not in ARM_FIELDS:
                raise ParameterError(f"unknown entry [{section}] {key} in {path or 'reference'}")
            values[name] = float(val)
    return ArmParams(**values).validate()
