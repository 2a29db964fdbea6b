"""The arm file: one description of a planar arm of N = 1..7 joint modules (docs/arm_file.md).

An arm is a serial chain, base first: joint i (a harmonic-drive module) drives link i. Three
frozen dataclasses hold it:

* :class:`Joint` -- one joint module: the fields of the reference ``[joint]`` and ``[sensors]``
  tables that belong to a module (``gamma`` ... ``lsb_i``) plus every effect parameter of
  :class:`mrm_cosim.params.Effects` for this joint (its stems, ``hyst_tau`` ... ``kt_scale``);
* :class:`Link` -- link i: ``m, l, lc, I`` and ``m_a``, the point mass of joint i+1's actuator
  at its tip;
* :class:`Arm` -- the joints, the links, the payload ``m_p`` at the last tip, ``g``, ``h_s``
  and ``seed``.

Their fields, units, descriptions and ranges are derived from :class:`~mrm_cosim.params.ArmParams`
and :class:`~mrm_cosim.params.Effects` (declared once there), so the reference 2-DOF arm and
an arm file cannot disagree on a range. :func:`load_arm` reads a TOML arm file and refuses a bad
one with every problem listed at once, and :func:`save_arm` writes one (``improve --arm``'s
improved model); :meth:`Arm.from_params` and :meth:`Arm.to_params` convert between the
reference parameter classes and a 2-joint arm.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import Field, dataclass, field, fields, make_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from mrm_cosim.params import (
    MIN_LINK_INERTIA,
    ArmParams,
    Effects,
    ParameterError,
    _check,
    read_toml,
)
from mrm_cosim.plant.effects import EFFECT_STEMS as _EFFECT_STEMS

#: joints an arm may have
MAX_JOINTS = 7

#: fields of a joint module, as named in ArmParams (the reference module's [joint] + [sensors])
MODULE_FIELDS: tuple[str, ...] = (
    "gamma", "I_m", "k_f0", "c_f", "k_w0", "c_w", "A_ke", "phi_ke", "f_c", "f_s", "f_tau", "b",
    "eps_w", "K_t", "tau_max", "N_m", "N_l", "sigma_i", "lsb_i",
)
#: effect parameters of one joint: the per-joint stems of the effect definitions
#: (``plant/effects.py``; ``payload`` is the arm's m_p)
EFFECT_STEMS: tuple[str, ...] = _EFFECT_STEMS
#: every field of a Joint, in order (module fields, then effect stems)
JOINT_FIELDS: tuple[str, ...] = MODULE_FIELDS + EFFECT_STEMS
#: link fields -> the ArmParams field of link 1 (or of the elbow actuator) they take ranges from
_LINK_SOURCE: dict[str, str] = {"m": "m1", "l": "l1", "lc": "lc1", "I": "I1", "m_a": "m_a2"}
LINK_FIELDS: tuple[str, ...] = tuple(_LINK_SOURCE)
#: fields of the arm itself -> their ArmParams field
_ARM_SOURCE: dict[str, str] = {"g": "g", "h_s": "h_s", "seed": "seed", "m_p": "m_p"}

_ARM_PARAM_FIELDS: dict[str, Field] = {f.name: f for f in fields(ArmParams)}
_EFFECT_FIELDS: dict[str, Field] = {f.name: f for f in fields(Effects)}


def _derived(source: Field, default: float | None = None, desc: str | None = None) -> Any:
    """A field with ``source``'s unit and range (and description unless ``desc``)."""
    meta = dict(source.metadata)
    if desc is not None:
        meta["description"] = desc
    return field(default=source.default if default is None else default, metadata=meta)


def _frozen(name: str, specs: list[tuple[str, type, Any]], doc: str) -> type:
    cls = make_dataclass(name, specs, frozen=True, namespace={
        "__doc__": doc, "replace": lambda self, **changes: replace(self, **changes)})
    cls.__module__ = __name__
    return cls


Joint = _frozen(
    "Joint",
    [(n, float, _derived(_ARM_PARAM_FIELDS[n])) for n in MODULE_FIELDS]
    + [(s, float, _derived(_EFFECT_FIELDS[f"{s}_1"])) for s in EFFECT_STEMS],
    "One joint module (a harmonic-drive joint with its motor and sensors) and its effects.\n\n"
    "Fields: :data:`MODULE_FIELDS` (meanings, units, ranges and defaults of the reference\n"
    "module, :class:`mrm_cosim.params.ArmParams`) and :data:`EFFECT_STEMS` (this joint's\n"
    "effect parameters, :class:`mrm_cosim.params.Effects` without the joint suffix; the\n"
    "defaults switch every effect off).",
)
#: descriptions of the link fields (their units and ranges are link 1's in ArmParams)
_LINK_DESC: dict[str, str] = {
    "m": "link mass",
    "l": "link length, from its joint to the next joint (or the tool point)",
    "lc": "from the link's joint to its centre of mass",
    "I": "link inertia about its centre of mass",
    "m_a": "point mass of the next joint's actuator at this link's tip",
}
Link = _frozen(
    "Link",
    [(n, float, _derived(_ARM_PARAM_FIELDS[src], default=0.0 if n == "m_a" else None,
                         desc=_LINK_DESC[n]))
     for n, src in _LINK_SOURCE.items()],
    "Link i of the chain, after joint i (docs/model.md section 1). ``m_a`` is the point mass\n"
    "of joint i+1's actuator at this link's tip (0 for the last link). Defaults: link 1 of\n"
    "the reference arm, ``m_a = 0``.",
)


@dataclass(frozen=True)
class Arm:
    """A planar serial arm of ``N = len(joints)`` joint modules (docs/arm_file.md).

    Joint i drives link i; the absolute angle of link i is ``q_1 + ... + q_i``, ``q = 0``
    hanging down (``mrm_cosim.plant.chain``).
    """

    joints: tuple
    links: tuple
    g: float = _derived(_ARM_PARAM_FIELDS["g"])
    h_s: float = _derived(_ARM_PARAM_FIELDS["h_s"])
    m_p: float = _derived(_ARM_PARAM_FIELDS["m_p"],
                          desc="payload point mass at the last link's tip")
    seed: float = _derived(_ARM_PARAM_FIELDS["seed"])

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joints)

    def validate(self, source: str = "arm") -> Arm:
        """Raise :class:`ParameterError` listing every problem (see :func:`arm_problems`)."""
        problems = arm_problems(self)
        if problems:
            raise ParameterError(_joined(source, problems))
        return self

    def replace(self, **changes: Any) -> Arm:
        return replace(self, **changes)

    def with_joint(self, i: int, **changes: float) -> Arm:
        """The arm with joint ``i`` (0-based) changed."""
        js = list(self.joints)
        js[i] = js[i].replace(**changes)
        return replace(self, joints=tuple(js))

    # --- the reference parameter classes -------------------------------------------------
    @classmethod
    def from_params(cls, arm: ArmParams | None = None, effects: Effects | None = None) -> Arm:
        """The 2-joint arm of ``arm`` (both joints its module) and ``effects`` (per joint)."""
        arm = ArmParams() if arm is None else arm
        effects = Effects() if effects is None else effects
        module = {n: float(getattr(arm, n)) for n in MODULE_FIELDS}
        joints = tuple(Joint(**module, **{s: float(getattr(effects, f"{s}_{j}"))
                                          for s in EFFECT_STEMS}) for j in (1, 2))
        links = (Link(m=arm.m1, l=arm.l1, lc=arm.lc1, I=arm.I1, m_a=arm.m_a2),
                 Link(m=arm.m2, l=arm.l2, lc=arm.lc2, I=arm.I2, m_a=0.0))
        return cls(joints=joints, links=links, g=arm.g, h_s=arm.h_s, m_p=arm.m_p, seed=arm.seed)

    def to_params(self) -> tuple[ArmParams, Effects]:
        """``(ArmParams, Effects)`` of a 2-joint arm whose joints share one module and whose
        last link carries no actuator; ParameterError says why another arm cannot be."""
        why = []
        if self.n != 2:
            why.append(f"it has {self.n} joints, not 2")
        else:
            differ = [n for n in MODULE_FIELDS
                      if getattr(self.joints[0], n) != getattr(self.joints[1], n)]
            if differ:
                why.append(f"its joints are different modules ({', '.join(differ)})")
            if self.links[1].m_a != 0.0:
                why.append(f"link 2 carries an actuator (m_a = {self.links[1].m_a!r})")
        if why:
            raise ParameterError("the arm is not the reference layout of ArmParams: "
                                 + "; ".join(why))
        j1, (l1, l2) = self.joints[0], self.links
        arm = ArmParams(g=self.g, m1=l1.m, l1=l1.l, lc1=l1.lc, I1=l1.I, m2=l2.m, l2=l2.l,
                        lc2=l2.lc, I2=l2.I, m_a2=l1.m_a, m_p=self.m_p, h_s=self.h_s,
                        seed=self.seed, **{n: getattr(j1, n) for n in MODULE_FIELDS})
        eff = Effects(**{f"{s}_{j + 1}": getattr(jt, s) for j, jt in enumerate(self.joints)
                         for s in EFFECT_STEMS})
        return arm.validate(), eff.validate()


def _joined(source: str, problems: list[str]) -> str:
    return (f"{source}: {len(problems)} problem{'s' if len(problems) > 1 else ''}: "
            + "; ".join(problems))


def _range_problem(where: str, name: str, value: Any, f: Field,
                   integer: bool = False) -> str | None:
    """Why ``value`` cannot be field ``f`` (None if it can)."""
    if isinstance(value, bool):
        return f"{where} {name} = {value!r} is a boolean, not a number"
    if not isinstance(value, int | float):
        return f"{where} {name} = {value!r} is not a number"
    lo, hi, lo_open, hi_open = f.metadata["range"]
    try:
        _check(name, value, lo, hi, lo_open, hi_open, integer)
    except ParameterError as exc:
        return f"{where} {str(exc).removeprefix('parameter ')}"
    return None


def arm_problems(arm: Arm) -> list[str]:
    """Every problem of ``arm``: fields outside their ranges, a joint count outside 1..7 or
    unlike the link count, implausible geometry, a link without inertia."""
    out: list[str] = []
    n = arm.n
    if not 1 <= n <= MAX_JOINTS:
        out.append(f"{n} joints: an arm has 1 to {MAX_JOINTS}")
    if len(arm.links) != n:
        out.append(f"{n} [[joint]] tables but {len(arm.links)} [[link]] tables: one link per "
                   "joint")
    for f in fields(Arm):
        if f.name not in ("joints", "links"):
            p = _range_problem("arm", f.name, getattr(arm, f.name), f, f.name == "seed")
            if p:
                out.append(p)
    for kind, items in (("joint", arm.joints), ("link", arm.links)):
        for i, item in enumerate(items, 1):
            for f in fields(item):
                p = _range_problem(f"[[{kind}]] {i}:", f.name, getattr(item, f.name), f)
                if p:
                    out.append(p)
    for i, lk in enumerate(arm.links, 1):
        if isinstance(lk.lc, int | float) and isinstance(lk.l, int | float) and lk.lc > 10 * lk.l:
            out.append(f"[[link]] {i}: lc = {lk.lc!r} is more than ten link lengths: check units")
    if not out and len(arm.links) == n:
        for i, j in enumerate(min_link_inertias(arm), 1):
            if not j >= MIN_LINK_INERTIA:
                out.append(f"joint {i} moves a link inertia of {j:.3g} kg.m2 at least, below "
                           f"{MIN_LINK_INERTIA:g} kg.m2: a link needs mass")
    return out


def min_link_inertias(arm: Arm) -> list[float]:
    """For each joint, a lower bound of the inertia it moves, over all configurations (kg.m2):
    the inertia of the links beyond it about their own centres, plus the masses of its own
    link, which stay at fixed distances from its axis."""
    out = []
    n = arm.n
    for j in range(n):
        lk = arm.links[j]
        tip = lk.m_a + (arm.m_p if j == n - 1 else 0.0)
        own = (lk.I * arm.joints[j].link_inertia_scale + lk.m * lk.lc**2 + tip * lk.l**2)
        own += sum(arm.links[i].I * arm.joints[i].link_inertia_scale for i in range(j + 1, n))
        out.append(own)
    return out


# --- the TOML file -----------------------------------------------------------------------
#: top-level keys of an arm file besides the tables
_TOP_KEYS = {"g", "h_s", "seed", "name", "description"}
_TABLES = {"joint", "link", "payload", "module"}


def default_arm_path() -> Path:
    """The shipped reference 2-DOF arm file."""
    return Path(str(resources.files("mrm_cosim").joinpath("data/arms/reference_2dof.toml")))


def load_arm(path: str | Path | None = None) -> Arm:
    """Read an arm file (docs/arm_file.md); default: the shipped reference 2-DOF arm.

    Fields a joint does not give take its ``module``'s (a ``[module.NAME]`` table), and those
    the module does not give the reference module's (:class:`mrm_cosim.params.ArmParams`).
    Raises :class:`ParameterError` naming the file and listing every problem: unknown keys,
    wrong types, booleans as numbers, NaN, values out of range, a joint count outside 1..7,
    joint and link counts that differ, a missing link field, an unknown module.
    """
    path = default_arm_path() if path is None else Path(path)
    return arm_from_dict(read_toml(path, "arm file"), str(path))


def arm_from_dict(doc: dict[str, Any], source: str = "arm") -> Arm:
    """The :class:`Arm` of a parsed arm file (see :func:`load_arm`)."""
    problems: list[str] = []
    for key, val in doc.items():
        if key in _TABLES:
            continue
        if key not in _TOP_KEYS:
            known = ", ".join(sorted(_TOP_KEYS | _TABLES))
            problems.append(f"unknown key {key!r} (known: {known})")
        elif key in ("name", "description") and not isinstance(val, str):
            problems.append(f"{key} = {val!r} is not a string")
    modules: dict[str, dict[str, Any]] = {}
    raw_modules = doc.get("module", {})
    if not isinstance(raw_modules, dict):
        problems.append("module must be tables [module.NAME]")
        raw_modules = {}
    for name, table in raw_modules.items():
        if not isinstance(table, dict):
            problems.append(f"[module.{name}] must be a table")
            continue
        modules[name] = _numbers(table, JOINT_FIELDS, f"[module.{name}]", problems)
    joints_raw = _array_of_tables(doc, "joint", problems)
    links_raw = _array_of_tables(doc, "link", problems)
    ref = Joint()
    joints = []
    for i, table in enumerate(joints_raw, 1):
        where = f"[[joint]] {i}:"
        values = {n: getattr(ref, n) for n in JOINT_FIELDS}
        mod = table.get("module")
        if mod is not None:
            if not isinstance(mod, str):
                problems.append(f"{where} module = {mod!r} is not a module name")
            elif mod not in raw_modules:
                known = ", ".join(sorted(raw_modules)) or "none declared"
                problems.append(f"{where} module = {mod!r} is not a [module.NAME] table "
                                f"(known: {known})")
            else:
                values.update(modules.get(mod, {}))
        values.update(_numbers({k: v for k, v in table.items() if k != "module"}, JOINT_FIELDS,
                               where, problems))
        joints.append(Joint(**values))
    links = []
    for i, table in enumerate(links_raw, 1):
        where = f"[[link]] {i}:"
        got = _numbers(table, LINK_FIELDS, where, problems)
        missing = [n for n in LINK_FIELDS if n != "m_a" and n not in table]
        if missing:
            problems.append(f"{where} missing {', '.join(missing)} (a link has m, l, lc, I)")
        links.append(Link(**{**{n: 0.0 for n in LINK_FIELDS}, **got}))
    top = _numbers({k: v for k, v in doc.items() if k in ("g", "h_s", "seed")},
                   ("g", "h_s", "seed"), "arm", problems)
    payload = doc.get("payload", {})
    if not isinstance(payload, dict):
        problems.append("payload must be a table [payload] with m")
        payload = {}
    pay = _numbers(payload, ("m",), "[payload]", problems)
    arm = Arm(joints=tuple(joints), links=tuple(links), **top,
              **({"m_p": pay["m"]} if "m" in pay else {}))
    if not joints_raw:
        problems.append("no [[joint]] table: an arm has 1 to 7 joints, base first")
    # range, count and geometry checks on what could be read (a value refused above as a
    # non-number was left at its default, so it is not reported twice)
    problems += [p for p in arm_problems(arm)
                 if not (not joints_raw and p.startswith("0 joints"))]
    if problems:
        raise ParameterError(_joined(f"arm file {source}", problems))
    return arm


def _array_of_tables(doc: dict[str, Any], key: str, problems: list[str]) -> list[dict]:
    val = doc.get(key, [])
    if not isinstance(val, list) or not all(isinstance(t, dict) for t in val):
        problems.append(f"{key} must be an array of tables [[{key}]]")
        return []
    return val


def _numbers(table: dict[str, Any], known: tuple[str, ...], where: str,
             problems: list[str]) -> dict[str, float]:
    """The numeric entries of ``table``; unknown keys and non-numbers go into ``problems``
    (ranges are checked on the assembled arm, :func:`arm_problems`)."""
    out: dict[str, float] = {}
    for key, val in table.items():
        if key not in known:
            problems.append(f"{where} unknown key {key!r}")
        elif isinstance(val, bool):
            problems.append(f"{where} {key} = {val!r} is a boolean, not a number")
        elif not isinstance(val, int | float):
            problems.append(f"{where} {key} = {val!r} is not a number")
        else:
            try:
                out[key] = float(val)
            except OverflowError:  # a TOML integer beyond any float
                problems.append(f"{where} {key} = {val} is too large")
                continue
            if math.isnan(out[key]):
                problems.append(f"{where} {key} = nan is not a number")
                del out[key]
    return out



# --- writing an arm file -------------------------------------------------------------------
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def arm_text(arm: Arm, base: dict[str, Any] | None = None, header: Sequence[str] = (),
             mark: str | None = None) -> str:
    """The arm file (TOML, docs/arm_file.md) of ``arm``; :func:`load_arm` reads it back as
    ``arm`` exactly (checked here: the floats are written as ``repr`` writes them).

    Parameters
    ----------
    arm
        The arm to write.
    base
        The parsed arm file ``arm`` was derived from (``improve --arm``'s input): the text keeps
        its name, description, ``[module.NAME]`` tables and each joint's ``module``, and a
        ``[[joint]]`` table gains only the fields whose value differs from what ``base`` gives
        that joint. Without it, each ``[[joint]]`` table lists the fields that differ from the
        reference module. The arm's own values (``g``, ``h_s``, ``seed``), the links and the
        payload are always written in full.
    header
        Comment lines at the top of the file.
    mark
        A comment after every joint field that differs from ``base`` (say, what fitted it).
    """
    from mrm_cosim.cosim.generate import _comment, _value  # the project's TOML literals

    base_arm = arm_from_dict(base, "base arm") if base is not None else None
    if base_arm is not None and base_arm.n != arm.n:
        raise ValueError(f"the arm has {arm.n} joints, its base file {base_arm.n}")

    def key(k: str) -> str:
        return k if _BARE_KEY.match(k) else _value(k)

    def line(k: str, v: Any, note: str | None = None) -> str:
        return f"{key(k)} = {_value(v)}" + (f"  # {_comment(note)}" if note else "")

    out = [f"# {_comment(h)}" if h else "#" for h in header]
    for k in ("name", "description"):
        if base is not None and k in base:
            out.append(line(k, base[k]))
    seed = int(arm.seed) if float(arm.seed).is_integer() else arm.seed  # its range: integers
    out += [line("g", arm.g), line("h_s", arm.h_s), line("seed", seed)]
    for name, table in (base or {}).get("module", {}).items():
        out += ["", f"[module.{key(name)}]"] + [line(k, v) for k, v in table.items()]
    ref = Joint()
    for i, jt in enumerate(arm.joints):
        out += ["", "[[joint]]"]
        if base_arm is None:
            out += [line(f, getattr(jt, f)) for f in JOINT_FIELDS
                    if getattr(jt, f) != getattr(ref, f)]
            continue
        table = dict(base["joint"][i])
        changed = {f for f in JOINT_FIELDS if getattr(jt, f) != getattr(base_arm.joints[i], f)}
        table.update({f: getattr(jt, f) for f in JOINT_FIELDS if f in changed})
        out += [line(k, v, mark if k in changed else None) for k, v in table.items()]
    for lk in arm.links:
        out += ["", "[[link]]"] + [line(f, getattr(lk, f)) for f in LINK_FIELDS]
    moved = base_arm is not None and arm.m_p != base_arm.m_p
    out += ["", "[payload]", line("m", arm.m_p, mark if moved else None)]
    text = "\n".join(out) + "\n"
    if arm_from_dict(tomllib.loads(text), "written arm") != arm:  # a bug here, not the user's
        raise RuntimeError("the written arm file does not read back as the arm")
    return text


def save_arm(path: str | Path, arm: Arm, base: str | Path | None = None,
             header: Sequence[str] = (), mark: str | None = None) -> Path:
    """Write :func:`arm_text` of ``arm`` to ``path`` atomically (missing parent folders are
    created); ``base`` is the arm file ``arm`` was derived from (its path). Returns ``path``."""
    from mrm_cosim.paths import atomic_write

    doc = read_toml(base, "arm file") if base is not None else None
    return atomic_write(path, arm_text(arm, doc, header, mark))
