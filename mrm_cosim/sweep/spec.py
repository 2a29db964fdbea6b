"""``--vary`` specifications, their checks against the parameter ranges, and the sample plan.

A specification is ``TARGETS=DIST`` or ``TARGETS=*DIST``:

* ``TARGETS`` is one ``instance.parameter`` or several separated by commas; all of them get the
  same value in a sample (``controller_1.kind,controller_2.kind=list(0,1)``).
* ``*DIST`` multiplies each target's base value (its value in the scenario, else the FMU's
  start value) by the drawn factor: ``plant.k_f0=*uniform(0.7,1.3)`` is stiffness +-30 %.
* ``DIST`` is one of

  =====================  ==================================================================
  ``uniform(a,b)``       uniform on ``[a, b)``, drawn per sample (random)
  ``normal(mu,sigma)``   normal, drawn per sample (random); a draw outside the parameter's
                         range becomes a failed row, the sweep goes on
  ``randint(a,b)``       integers ``a..b`` inclusive, drawn per sample (random; seeds)
  ``lhs(a,b)``           Latin hypercube over ``[a, b)`` (``scipy.stats.qmc``), all ``lhs``
                         specifications of a sweep forming one design of ``N`` points
  ``list(v1,v2,...)``    each value in turn (factor)
  ``grid(a,b,n)``        ``n`` equally spaced values from ``a`` to ``b`` (factor)
  =====================  ==================================================================

The plan: the factors (``list``, ``grid``) form a full factorial design of ``M`` combinations;
the random specifications are drawn ``N`` times (``--samples N``); every combination runs with
every draw, ``M x N`` samples. Sample ``i = d M + c`` (draw ``d``, combination ``c``) draws its
random values from ``numpy.random.default_rng([seed, d])``, in the order the specifications are
given: a sample's values depend on its index and the seed only, not on the number of workers,
the order of completion or ``N`` (``lhs`` excepted: its design depends on ``N``). Every
combination sees the same draws (common random numbers): ``list(0,1)`` on the controller kind
compares the robust law and the PD baseline under the same sampled model errors.

:func:`parse_specs` collects every problem of every specification (syntax, unknown instance or
parameter, empty range, a value outside the parameter's allowed range of the dataclasses in
:mod:`mrm_cosim.params`, :mod:`mrm_cosim.estimator.params`, :mod:`mrm_cosim.controller.params`,
:mod:`mrm_cosim.trajectory`) and raises one :class:`SpecError` listing them all.
"""

from __future__ import annotations

import difflib
import itertools
import math
import re
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

RANDOM = ("uniform", "normal", "randint", "lhs")
FACTORS = ("list", "grid")
KINDS = RANDOM + FACTORS
_NARGS = {"uniform": 2, "normal": 2, "randint": 2, "lhs": 2, "grid": 3}


class SpecError(ValueError):
    """Every problem of a set of ``--vary`` specifications; ``problems`` lists them."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        n = len(problems)
        body = "; ".join(f"({i}) {p}" for i, p in enumerate(problems, 1))
        super().__init__(f"{n} bad --vary specification{'s' if n != 1 else ''}: {body}")


@dataclass(frozen=True)
class VarySpec:
    """One parsed ``--vary`` specification.

    Attributes
    ----------
    text
        The specification as given.
    targets
        ``(instance, parameter)`` pairs that take the value.
    kind
        One of :data:`KINDS`.
    args
        The distribution's numbers (``list``: its values).
    relative
        ``*DIST``: the value is a factor on each target's base value.
    base
        Base value per target (scenario value or FMU start value), for ``relative``.
    integer
        The targets are Integer FMU variables: the values are integers.
    """

    text: str
    targets: tuple[tuple[str, str], ...]
    kind: str
    args: tuple[float, ...]
    relative: bool = False
    base: tuple[float, ...] = ()
    integer: bool = False

    @property
    def random(self) -> bool:
        return self.kind in RANDOM

    @property
    def columns(self) -> list[str]:
        """Summary column names of the targets, ``instance.parameter``."""
        return [f"{i}.{p}" for i, p in self.targets]

    def factor_values(self) -> list[float]:
        """The values of a factor (``list``, ``grid``)."""
        if self.kind == "list":
            return list(self.args)
        a, b, n = self.args
        return [float(v) for v in np.linspace(a, b, int(n))]

    def target_values(self, v: float) -> dict[str, float]:
        """The value of each target for the drawn value ``v``."""
        out = {}
        for k, col in enumerate(self.columns):
            x = v * self.base[k] if self.relative else v
            out[col] = int(round(x)) if self.integer else float(x)
        return out


_SPEC_RE = re.compile(r"^\s*([^=]+?)\s*=\s*(\*?)\s*([a-z_]+)\s*\((.*)\)\s*$")


def _num(s: str) -> float:
    v = float(s)
    if not math.isfinite(v):
        raise ValueError(s)
    return v


def _param_fields(model: str) -> dict[str, Any]:
    """Field objects (with ``range`` metadata) of the parameters of a project FMU."""
    if model == "MRMPlant":
        from mrm_cosim.params import ArmParams, Effects

        return {f.name: f for cls in (ArmParams, Effects) for f in fields(cls)}
    if model == "RarkfEstimator":
        from mrm_cosim.estimator.params import EstimatorParams

        return {f.name: f for f in fields(EstimatorParams)}
    if model == "DecentralizedController":
        from mrm_cosim.controller.params import ControllerParams

        return {f.name: f for f in fields(ControllerParams)}
    if model == "TrajectoryGenerator":
        from mrm_cosim.trajectory import MAX_JOINTS, trajectory_params

        # the fields of the largest reference: those of every joint count (same ranges)
        return {f.name: f for f in fields(trajectory_params(MAX_JOINTS))}
    return {}


def _allowed(model: str, name: str) -> tuple[float, float, bool, bool, tuple | None] | None:
    """``(lo, hi, lo_open, hi_open, allowed integer values or None)`` of a parameter of a project
    FMU, or None if the project declares no range for it."""
    if model == "RarkfEstimator":
        from mrm_cosim.estimator.params import INT_FIELDS

        if name in INT_FIELDS:
            vals = INT_FIELDS[name]
            return (min(vals), max(vals), False, False, tuple(vals))
    if model == "MRMPlant" and name in ("n_sub", "n_coarse"):
        from mrm_cosim.ports import N_SUB_MAX

        return (1.0 if name == "n_sub" else 0.0, float(N_SUB_MAX), False, False, None)
    f = _param_fields(model).get(name)
    if f is None or "range" not in f.metadata:
        return None
    lo, hi, lo_open, hi_open = f.metadata["range"]
    return (lo, hi, lo_open, hi_open, None)


def _range_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _inside(v: float, rng) -> bool:
    lo, hi, lo_open, hi_open, allowed = rng
    if allowed is not None:
        return float(v).is_integer() and int(v) in allowed
    return (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)


def is_sample_period(info, name: str) -> bool:
    from mrm_cosim.cosim.scenario import SAMPLE_PERIODS
    from mrm_cosim.fmi.build import FMU_SCRIPTS

    return name in SAMPLE_PERIODS and info.model_identifier in FMU_SCRIPTS.values()


def parse_spec(text: str, scenario, infos: dict, problems: list[str]) -> VarySpec | None:
    """Parse and check one specification against a loaded scenario; problems are appended to
    ``problems`` (all of them, not just the first). ``infos``: FMU info per instance
    (:func:`mrm_cosim.cosim.scenario.check_wiring`). Returns None if it is unusable."""
    m = _SPEC_RE.match(text)
    if not m:
        problems.append(f"{text!r} is not of the form instance.param=DIST(...) with DIST one "
                        f"of {', '.join(KINDS)} (e.g. plant.k_f0=uniform(2000,3000))")
        return None
    tgt_text, star, kind, arg_text = m.groups()
    n0 = len(problems)
    if kind not in KINDS:
        problems.append(f"{text!r}: unknown distribution {kind!r}{_suggest(kind, KINDS)}; "
                        f"known: {', '.join(KINDS)}")
        return None
    try:
        args = tuple(_num(a) for a in arg_text.split(",")) if arg_text.strip() else ()
    except ValueError:
        problems.append(f"{text!r}: the arguments {arg_text!r} are not finite numbers")
        return None
    if kind == "list":
        if not args:
            problems.append(f"{text!r}: empty list")
    elif len(args) != _NARGS[kind]:
        problems.append(f"{text!r}: {kind} takes {_NARGS[kind]} numbers, got {len(args)}")
        return None
    elif kind in ("uniform", "lhs", "randint", "grid") and not args[0] < args[1]:
        problems.append(f"{text!r}: empty range, {args[0]:g} is not below {args[1]:g}")
    elif kind in ("uniform", "lhs", "randint", "grid") and not math.isfinite(args[1] - args[0]):
        problems.append(f"{text!r}: the range from {args[0]:g} to {args[1]:g} is wider than "
                        "the largest float")
    elif kind == "normal" and not args[1] > 0:
        problems.append(f"{text!r}: sigma = {args[1]:g} must be > 0")
    if kind == "grid" and (not float(args[2]).is_integer() or args[2] < 2):
        problems.append(f"{text!r}: the number of grid points {args[2]:g} must be an integer "
                        ">= 2")
    if kind == "randint" and not all(float(a).is_integer() for a in args):
        problems.append(f"{text!r}: randint takes integer bounds")

    targets: list[tuple[str, str]] = []
    bases: list[float] = []
    types: list[str] = []
    for t in (s.strip() for s in tgt_text.split(",")):
        if t.count(".") != 1 or not all(t.split(".")):
            problems.append(f"{text!r}: target {t!r} is not of the form instance.parameter")
            continue
        inst, par = t.split(".")
        if inst not in scenario.components:
            problems.append(f"{text!r}: unknown instance {inst!r}"
                            f"{_suggest(inst, scenario.components)}; instances: "
                            f"{', '.join(scenario.components)}")
            continue
        info = infos[inst]
        var = info.variables.get(par)
        if var is None:
            problems.append(f"{text!r}: {inst} ({info.model_identifier}) has no parameter "
                            f"{par!r}{_suggest(par, _params_of(info))}")
            continue
        if var.causality != "parameter":
            problems.append(f"{text!r}: {inst}.{par} is an {var.causality}, not a parameter")
            continue
        if var.type not in ("Real", "Integer"):
            problems.append(f"{text!r}: {inst}.{par} is a {var.type}; only Real and Integer "
                            "parameters can be varied")
            continue
        if (inst, par) in targets:
            problems.append(f"{text!r}: target {t} given twice")
            continue
        if kind == "normal" and is_sample_period(info, par):
            # a drawn period divides the communication step with probability 0
            problems.append(f"{text!r}: {inst}.{par} is a sample period, which must divide the "
                            "communication step; vary it with list or grid")
            continue
        targets.append((inst, par))
        types.append(var.type)
        base = scenario.components[inst].parameters.get(par, var.start)
        try:
            bases.append(float(base))
        except (TypeError, ValueError):
            bases.append(math.nan)
    integer = bool(types) and all(ty == "Integer" for ty in types)
    if types and not integer and "Integer" in types:
        problems.append(f"{text!r}: mixes Integer and Real parameters")
    if integer and kind in ("uniform", "normal", "lhs"):
        problems.append(f"{text!r}: {', '.join(f'{i}.{p}' for i, p in targets)} "
                        f"{'is an Integer' if len(targets) == 1 else 'are Integers'}; use "
                        "list, grid with integer points, or randint")
    if integer and star:
        problems.append(f"{text!r}: a relative (*) value cannot be used on Integer parameters")
    if integer and kind in ("list", "grid"):
        probe = args if kind == "list" else (
            tuple(np.linspace(*args[:2], int(args[2]))) if len(args) == 3 and args[2] >= 2
            else ())
        if not all(float(v).is_integer() for v in probe):
            problems.append(f"{text!r}: the values of an Integer parameter must be integers")
    if len(problems) > n0 or not targets:
        return None

    # the values a sample can take at the extremes, against each target's allowed range
    if kind == "list":
        probe = list(args)
    elif kind == "normal":
        probe = [args[0]]
    else:
        probe = [args[0], args[1]]
    for k, (inst, par) in enumerate(targets):
        rng = _allowed(infos[inst].model_identifier, par)
        if star and not math.isfinite(bases[k]):
            problems.append(f"{text!r}: {inst}.{par} has no numeric base value for '*'")
            continue
        if rng is None:
            continue
        vals = [v * bases[k] if star else v for v in probe]
        bad = [v for v in vals if not _inside(v, rng)]
        if bad:
            allowed = (f"one of {{{', '.join(str(a) for a in rng[4])}}}" if rng[4] is not None
                       else _range_text(*rng[:4]))
            what = "mean" if kind == "normal" else "value"
            problems.append(f"{text!r}: {inst}.{par} {what} {bad[0]:g} is outside its allowed "
                            f"range {allowed}")
    if len(problems) > n0:
        return None
    return VarySpec(text=text, targets=tuple(targets), kind=kind, args=args,
                    relative=bool(star), base=tuple(bases), integer=integer)


def _params_of(info) -> list[str]:
    return [n for n, v in info.variables.items() if v.causality == "parameter"]


def _suggest(name: str, options) -> str:
    m = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


def parse_specs(texts: list[str], scenario) -> list[VarySpec]:
    """Parse and check every specification against a loaded scenario.

    Parameters
    ----------
    texts
        The ``--vary`` strings.
    scenario
        A :class:`~mrm_cosim.cosim.scenario.Scenario` (its FMUs must exist).

    Returns
    -------
    list of VarySpec

    Raises
    ------
    SpecError
        Listing every problem of every specification, including a parameter varied by two
        specifications.
    """
    from mrm_cosim.cosim.scenario import check_wiring

    infos = check_wiring(scenario)
    problems: list[str] = []
    if not texts:
        problems.append("nothing to vary: give at least one --vary instance.param=DIST(...)")
    specs = [s for s in (parse_spec(t, scenario, infos, problems) for t in texts) if s]
    seen: dict[str, str] = {}
    for s in specs:
        for col in s.columns:
            if col in seen:
                problems.append(f"{col} is varied by both {seen[col]!r} and {s.text!r}")
            seen.setdefault(col, s.text)
    if problems:
        raise SpecError(problems)
    return specs


# ------------------------------------------------------------------ the plan


def n_combinations(specs: list[VarySpec]) -> int:
    """Number of combinations of the factors (1 without factors)."""
    return math.prod(len(s.factor_values()) for s in specs if not s.random)


def plan(specs: list[VarySpec], n_draws: int, seed: int) -> list[dict[str, float]]:
    """The parameter values of every sample, ``instance.parameter -> value``.

    Parameters
    ----------
    specs
        Checked specifications (:func:`parse_specs`).
    n_draws
        Number of random draws ``N``; the plan has ``n_combinations(specs) * N`` samples.
    seed
        Seed of the random draws.

    Returns
    -------
    list of dict
        Sample ``i = d * M + c`` (draw ``d``, factor combination ``c``), see the module doc.
    """
    if n_draws < 1:
        raise ValueError(f"the number of samples must be >= 1, got {n_draws}")
    factors = [s for s in specs if not s.random]
    combos = list(itertools.product(*(s.factor_values() for s in factors)))
    lhs_specs = [s for s in specs if s.kind == "lhs"]
    lhs = None
    if lhs_specs:
        from scipy.stats import qmc

        lhs = qmc.LatinHypercube(d=len(lhs_specs), rng=np.random.default_rng([seed, 2**32]))
        lhs = lhs.random(n_draws)
    out: list[dict[str, float]] = []
    for d in range(n_draws):
        rng = np.random.default_rng([seed, d])
        drawn: dict[str, float] = {}
        k_lhs = 0
        for s in specs:
            if s.kind == "uniform":
                v = float(rng.uniform(s.args[0], s.args[1]))
            elif s.kind == "normal":
                v = float(rng.normal(s.args[0], s.args[1]))
            elif s.kind == "randint":
                v = float(rng.integers(int(s.args[0]), int(s.args[1]) + 1))
            elif s.kind == "lhs":
                u = float(lhs[d, k_lhs])
                k_lhs += 1
                v = s.args[0] + u * (s.args[1] - s.args[0])
            else:
                continue
            drawn.update(s.target_values(v))
        for combo in combos:
            vals: dict[str, float] = {}
            for s, v in zip(factors, combo, strict=True):
                vals.update(s.target_values(v))
            vals.update(drawn)
            out.append({c: vals[c] for s in specs for c in s.columns})
    return out


def check_value(model: str, name: str, value: float) -> str | None:
    """None if ``value`` is inside the allowed range of parameter ``name`` of a project FMU
    ``model``, else one line saying why not (a drawn ``normal`` value can leave the range)."""
    rng = _allowed(model, name)
    if rng is None or _inside(value, rng):
        return None
    allowed = (f"one of {{{', '.join(str(a) for a in rng[4])}}}" if rng[4] is not None
               else _range_text(*rng[:4]))
    return f"parameter {name} = {value!r} is outside its allowed range {allowed}"
