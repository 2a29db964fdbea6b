"""Plant parameters: the reference arm of docs/model.md and the optional physical effects.

Two frozen dataclasses, both flat so that every field is also the name of an FMU parameter:

* :class:`ArmParams` -- the reference model (docs/model.md sections 1-5), defaults equal to
  ``reference_mrm2.toml``. Both joints are the same harmonic-drive module type, so the joint
  fields are shared by joint 1 and joint 2, as in the TOML file.
* :class:`Effects` -- the effects library, generated from the one definition of each effect
  (``mrm_cosim/plant/effects.py``, which also documents the physics), one field per joint
  (suffix ``_1``/``_2``); every default switches its effect off.

``pack(arm, effects)`` lays both out in one float vector for the compiled right-hand side; the
index of every field is a module constant (``IDX[name]``), so the compiled code reads constants.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, make_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mrm_cosim.plant.effects import EFFECTS as _EFFECTS
from mrm_cosim.plant.effects import JOINT_PARAMS as _JOINT_PARAMS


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
    # an FMI 2.0 Integer is an int32: a larger seed wrapped (2**32 ran as seed 0)
    seed: float = param(0.0, "1", "seed of the sensor-noise generator", lo=0.0, lo_open=False,
                        hi=2.0**31 - 1, hi_open=False)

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


# The effects library: generated from the one definition of each effect
# (mrm_cosim/plant/effects.py, docs/adding_an_effect.md); the FMU exposes every field.
#: effect name -> its parameter stems
EFFECT_PARAMS: dict[str, tuple[str, ...]] = {e.name: e.stems for e in _EFFECTS}
EFFECT_NAMES: tuple[str, ...] = tuple(EFFECT_PARAMS)
#: joints of the reference arm's effect fields (suffix ``_1``, ``_2``)
EFFECT_JOINTS = (1, 2)


def _effects_validate(self: Any) -> Any:
    """Raise :class:`ParameterError` naming the first field outside its range."""
    validate_fields(self)
    return self


def _effects_replace(self: Any, **changes: float) -> Any:
    return replace(self, **changes)


def _effects_active(self: Any) -> list[str]:
    """Names of the effects that differ from their off state (``payload`` excluded)."""
    out = []
    for e in _EFFECTS:
        if any(getattr(self, f"{p.stem}_{j}") != p.default for p in e.params
               if not p.arm_field for j in EFFECT_JOINTS):
            out.append(e.name)
    return out


#: Optional physical effects, per joint (``_1``, ``_2``); the defaults switch all off. Fields:
#: for each effect of ``mrm_cosim.plant.effects.EFFECTS``, each parameter, joint 1 then 2 (the
#: kernels rely on this order: ``plant/_index.py``). ``payload`` is :attr:`ArmParams.m_p`.
Effects = make_dataclass(
    "Effects",
    [(f"{p.stem}_{j}", float, param(p.default, p.unit, p.desc, **p.rng))
     for p in _JOINT_PARAMS for j in EFFECT_JOINTS],
    frozen=True,
    namespace={"validate": _effects_validate, "replace": _effects_replace,
               "active": _effects_active,
               "__doc__": "Optional physical effects, per joint (``_1``, ``_2``); the defaults "
                          "switch all off.\n\nGenerated from "
                          ":data:`mrm_cosim.plant.effects.EFFECTS` (one definition per "
                          "effect); ``payload`` is the reference field "
                          ":attr:`ArmParams.m_p`."},
)
Effects.__module__ = __name__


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
