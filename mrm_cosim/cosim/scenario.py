"""Scenario files (TOML) and the checks made before anything runs.

A scenario names its components (an FMU each, instantiated once per component, with parameter
values), the connections between them, the communication step, the start and stop time, the
algorithm and what to record. Example (``scenarios/smoke.toml`` is a complete one)::

    name = "smoke"
    description = "plant and two estimators, 1 s"
    connections = [             # "source.output -> target.input" (TOML: before any [table])
        "plant.theta_meas_1 -> estimator_1.theta_meas",
    ]

    [experiment]
    start_time = 0.0
    stop_time = 1.0
    step = 1e-3                 # communication step (s)
    algorithm = "jacobi"        # or "gauss-seidel"
    # order = ["plant", "estimator_1"]   # Gauss-Seidel order (default: derived from the wiring)

    [components.plant]
    fmu = "../build/fmus/MRMPlant.fmu"   # relative to this file
    every = 1                   # steps every n-th communication point (step n * step)
    model = "my_arm.toml"       # optional: a model file's values (relative to this file)
    parameters = { seed = 1, h_s = 1e-3 }   # these win over the model file's

    [components.estimator_1]
    fmu = "../build/fmus/RarkfEstimator.fmu"
    parameters = { method = 4 }

    [record]
    variables = ["plant.q_1", "estimator_1.tau_hat"]
    every = 1                   # a row every n-th communication point

Connections may also be written as ``[[connection]]`` tables with ``from`` and ``to`` keys.
An input may instead be held at a constant
by giving it a value under ``parameters``. :func:`load_scenario` checks the file's structure;
:func:`check_wiring` checks it against the FMUs' model descriptions. Both collect every problem
and raise one :class:`ScenarioError` listing them all.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

ALGORITHMS = ("jacobi", "gauss-seidel")
#: most communication steps a run may have: 10^8 (28 hours at 1 ms). The recorded table is
#: allocated before the run; a stop time of 1e20 s would otherwise fail deep inside numpy
MAX_STEPS = 100_000_000


class ScenarioError(ValueError):
    """Everything wrong with a scenario, found before it runs; ``problems`` lists them."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = list(problems)
        n = len(problems)
        body = "; ".join(f"({i}) {p}" for i, p in enumerate(problems, 1))
        super().__init__(f"{source}: {n} problem{'s' if n != 1 else ''}: {body}")


@dataclass
class Component:
    name: str
    fmu: Path
    parameters: dict[str, float | int | bool] = field(default_factory=dict)
    every: int = 1


@dataclass(frozen=True)
class Connection:
    src: str
    out: str
    dst: str
    inp: str

    def __str__(self) -> str:
        return f"{self.src}.{self.out} -> {self.dst}.{self.inp}"


@dataclass
class Scenario:
    name: str
    source: str
    components: dict[str, Component]
    connections: list[Connection]
    step: float
    stop_time: float
    start_time: float = 0.0
    algorithm: str = "jacobi"
    order: list[str] | None = None
    record: list[tuple[str, str]] = field(default_factory=list)
    record_every: int = 1
    description: str = ""
    #: inputs without a connection or value keep their FMU start value (SSP import) instead of
    #: being an error
    allow_unconnected: bool = False
    #: the temporary folder an SSP archive was unpacked into (removed at exit), else None
    extracted: Path | None = None

    @property
    def n_steps(self) -> int:
        return int(round((self.stop_time - self.start_time) / self.step))


# ------------------------------------------------------------------ model descriptions


@dataclass(frozen=True)
class Variable:
    name: str
    vr: int
    causality: str
    type: str  # Real | Integer | Boolean | String | Enumeration
    start: Any


@dataclass(frozen=True)
class FmuInfo:
    path: Path
    guid: str
    model_identifier: str
    variables: dict[str, Variable]


@lru_cache(maxsize=64)
def _read_fmu(path: str, mtime: float) -> FmuInfo:
    import fmpy

    md = fmpy.read_model_description(path)
    if md.coSimulation is None:
        raise ValueError("not a co-simulation FMU")
    vs = {v.name: Variable(v.name, v.valueReference, v.causality, v.type, v.start)
          for v in md.modelVariables}
    return FmuInfo(Path(path), md.guid, md.coSimulation.modelIdentifier, vs)


def fmu_info(path: Path) -> FmuInfo:
    """Variables of an FMU (cached per path and modification time)."""
    p = Path(path).resolve()
    return _read_fmu(str(p), p.stat().st_mtime)


# ------------------------------------------------------------------ loading


def _project_fmu_names() -> set[str]:
    from mrm_cosim.fmi.build import FMU_SCRIPTS

    return {f"{m}.fmu" for m in FMU_SCRIPTS.values()}


def _split_var(ref: Any, what: str, problems: list[str]) -> tuple[str, str] | None:
    if not isinstance(ref, str) or ref.count(".") < 1:
        problems.append(f"{what} {ref!r} is not of the form instance.variable")
        return None
    inst, var = ref.strip().split(".", 1)
    if not inst or not var:
        problems.append(f"{what} {ref!r} is not of the form instance.variable")
        return None
    return inst, var


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _model_parameters(model: Any, base: Path, what: str, problems: list[str]
                      ) -> dict[str, float]:
    """The entries of a model file (``improve --save-model``, README tutorial) that differ
    from the reference arm, as plant parameters; the component's own ``parameters`` win."""
    if not isinstance(model, str) or not model:
        problems.append(f"{what} = {model!r} must be the path of a model file (TOML)")
        return {}
    from dataclasses import fields

    from mrm_cosim.diagnosis.improve import load_model
    from mrm_cosim.params import ArmParams, Effects, ParameterError

    path = Path(model) if Path(model).is_absolute() else base / model
    try:
        arm, eff = load_model(path)
    except ParameterError as exc:
        problems.append(f"{what}: {exc}")
        return {}
    out: dict[str, float] = {}
    for obj, ref in ((arm, ArmParams()), (eff, Effects())):
        for f in fields(obj):
            if getattr(obj, f.name) != getattr(ref, f.name):
                out[f.name] = getattr(obj, f.name)
    return out


def parse_scenario(data: dict[str, Any], source: str, base: Path, *,
                   fmu_dir: Path | None = None) -> tuple[Scenario, list[str], list[Path]]:
    """Scenario from parsed TOML; returns it (possibly incomplete), the problems found and the
    missing project FMUs (which ``mrm-cosim build`` can make)."""
    problems: list[str] = []
    missing_project: list[Path] = []
    known_top = {"name", "description", "experiment", "components", "connections", "connection",
                 "record"}
    for k in sorted(set(data) - known_top):
        problems.append(f"unknown top-level key {k!r} (known: {', '.join(sorted(known_top))})")

    exp = data.get("experiment", {})
    if not isinstance(exp, dict):
        problems.append("[experiment] must be a table")
        exp = {}
    known_exp = {"start_time", "stop_time", "step", "algorithm", "order"}
    for k in sorted(set(exp) - known_exp):
        problems.append(f"unknown key experiment.{k} (known: {', '.join(sorted(known_exp))})")
    start = exp.get("start_time", 0.0)
    stop = exp.get("stop_time")
    step = exp.get("step")
    if not _number(start) or not math.isfinite(start):
        problems.append(f"experiment.start_time = {start!r} is not a finite number")
        start = 0.0
    if stop is None:
        problems.append("experiment.stop_time is missing")
    elif not _number(stop) or not math.isfinite(stop):
        problems.append(f"experiment.stop_time = {stop!r} is not a finite number")
        stop = None
    if step is None:
        problems.append("experiment.step (the communication step, s) is missing")
    elif not _number(step) or not math.isfinite(step) or step <= 0:
        problems.append(f"experiment.step = {step!r} must be a number > 0")
        step = None
    algorithm = exp.get("algorithm", "jacobi")
    if algorithm not in ALGORITHMS:
        problems.append(f"experiment.algorithm = {algorithm!r} is not one of {ALGORITHMS}")
        algorithm = "jacobi"
    order = exp.get("order")
    if order is not None and not (isinstance(order, list)
                                  and all(isinstance(o, str) for o in order)):
        problems.append("experiment.order must be a list of instance names")
        order = None

    comps: dict[str, Component] = {}
    raw = data.get("components", {})
    if not isinstance(raw, dict) or not raw:
        problems.append("no [components.NAME] tables")
        raw = {}
    project = _project_fmu_names()
    for name, c in raw.items():
        if not isinstance(c, dict):
            problems.append(f"components.{name} must be a table")
            continue
        if "." in name:
            problems.append(f"instance name {name!r} must not contain '.'")
        for k in sorted(set(c) - {"fmu", "parameters", "every", "model"}):
            problems.append(f"unknown key components.{name}.{k} (known: every, fmu, model, "
                            "parameters)")
        fmu = c.get("fmu")
        if not isinstance(fmu, str) or not fmu:
            problems.append(f"components.{name}.fmu (path of the FMU) is missing")
            continue
        path = Path(fmu)
        if fmu_dir is not None and path.name in project:
            path = Path(fmu_dir) / path.name
        elif not path.is_absolute():
            path = base / path
        path = Path(_normpath(path))
        if not path.is_file():
            if path.name in project:
                missing_project.append(path)
            else:
                problems.append(f"components.{name}.fmu: no FMU at {path}")
        params = c.get("parameters", {})
        if not isinstance(params, dict):
            problems.append(f"components.{name}.parameters must be a table")
            params = {}
        for k, v in params.items():
            if not (_number(v) or isinstance(v, bool)) or (_number(v) and not math.isfinite(v)):
                problems.append(f"components.{name}.parameters.{k} = {v!r} is not a finite "
                                "number or boolean")
        if "model" in c:
            params = {**_model_parameters(c["model"], base, f"components.{name}.model",
                                          problems), **params}
        every = c.get("every", 1)
        if not isinstance(every, int) or isinstance(every, bool) or every < 1:
            problems.append(f"components.{name}.every = {every!r} must be an integer >= 1")
            every = 1
        comps[name] = Component(name, path, dict(params), every)

    conns: list[Connection] = []
    raw_conns = list(data.get("connections", []) or [])
    for t in data.get("connection", []) or []:
        if isinstance(t, dict) and set(t) == {"from", "to"}:
            raw_conns.append(f"{t['from']} -> {t['to']}")
        else:
            problems.append(f"[[connection]] {t!r} needs exactly the keys 'from' and 'to'")
    for c in raw_conns:
        if not isinstance(c, str) or c.count("->") != 1:
            problems.append(f"connection {c!r} is not of the form 'a.output -> b.input'")
            continue
        a, b = (s.strip() for s in c.split("->"))
        sa = _split_var(a, "connection source", problems)
        sb = _split_var(b, "connection target", problems)
        if sa and sb:
            conns.append(Connection(sa[0], sa[1], sb[0], sb[1]))

    rec = data.get("record", {})
    if not isinstance(rec, dict):
        problems.append("[record] must be a table")
        rec = {}
    for k in sorted(set(rec) - {"variables", "every"}):
        problems.append(f"unknown key record.{k} (known: every, variables)")
    record: list[tuple[str, str]] = []
    for r in rec.get("variables", []):
        s = _split_var(r, "recorded variable", problems)
        if s:
            record.append(s)
    rec_every = rec.get("every", 1)
    if not isinstance(rec_every, int) or isinstance(rec_every, bool) or rec_every < 1:
        problems.append(f"record.every = {rec_every!r} must be an integer >= 1")
        rec_every = 1

    if stop is not None and step is not None:
        problems += check_stop_time(start, stop, step, what="experiment.stop_time")
    elif stop is not None and stop <= start:
        problems.append(f"experiment.stop_time = {stop!r} is not after start_time = {start!r}")
    sc = Scenario(name=str(data.get("name", Path(source).stem)), source=source,
                  components=comps, connections=conns,
                  step=float(step) if step is not None else math.nan,
                  stop_time=float(stop if stop is not None else 0.0), start_time=float(start),
                  algorithm=algorithm, order=order, record=record, record_every=rec_every,
                  description=str(data.get("description", "")))
    return sc, problems, missing_project


def check_stop_time(start: float, stop: float, step: float, *,
                    what: str = "stop time") -> list[str]:
    """Problems with running from ``start`` to ``stop`` in steps of ``step`` (all seconds).

    The stop time must be a finite number after the start, a whole number of steps after it,
    and at most :data:`MAX_STEPS` steps after it. Returns the problems (empty when fine), each
    naming ``what``.
    """
    if isinstance(stop, bool) or not isinstance(stop, int | float) or not math.isfinite(stop):
        return [f"{what} = {stop!r} is not a finite number"]
    if not stop > start:
        return [f"{what} = {stop!r} is not after the start time {start!r}"]
    if not (math.isfinite(step) and step > 0):
        return []  # the step's own problem is reported
    n = (stop - start) / step
    if not n <= MAX_STEPS:
        return [f"{what} = {stop!r} is {n:.3g} communication steps of {step!r} s after the "
                f"start; at most {MAX_STEPS:.0e} steps are allowed"]
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        return [f"{what} = {stop!r}: stop - start = {stop - start!r} s is not a whole number "
                f"of communication steps of {step!r} s"]
    return []


def _normpath(p: Path) -> str:
    import os

    return os.path.normpath(str(p))


def load_scenario(path: str | Path, *, fmu_dir: str | Path | None = None,
                  build_missing: bool = False, check: bool = True,
                  log=print) -> Scenario:
    """Read and check a scenario file (``.toml``, or an ``.ssp`` archive, see
    :func:`mrm_cosim.cosim.ssp.load_ssp`).

    ``fmu_dir`` replaces the folder of the project's own FMUs (``MRMPlant.fmu``, ...).
    A missing project FMU is built with :func:`mrm_cosim.fmi.build.build_all` when
    ``build_missing`` (saying so through ``log``), else it is a problem naming
    ``mrm-cosim build``. With ``check`` the wiring is checked against the FMUs
    (:func:`check_wiring`). Raises :class:`ScenarioError` listing every problem.
    """
    path = Path(path)
    if path.suffix.lower() == ".ssp":
        from mrm_cosim.cosim.ssp import _drop, load_ssp

        sc = load_ssp(path)
        if check:
            try:
                check_wiring(sc)
            except ScenarioError:
                if sc.extracted is not None:  # the refused archive's unpacked copy goes now
                    _drop(sc.extracted)
                raise
        return sc
    if not path.is_file():
        raise ScenarioError(str(path), [f"no scenario file at {path}"])
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(str(path), [f"cannot read: {exc.strerror or exc}"]) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(str(path), [f"not UTF-8 text (byte at offset {exc.start})"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), [f"not valid TOML: {exc}"]) from None
    sc, problems, missing = parse_scenario(data, str(path), path.parent,
                                           fmu_dir=Path(fmu_dir) if fmu_dir else None)
    if missing and not build_missing:
        for m in missing:
            problems.append(f"project FMU {m} not built yet: run `mrm-cosim build --out "
                            f"{m.parent}` (or `mrm-cosim run --build`)")
    if problems:
        # also the wiring problems among the components that can be read: all at once
        try:
            check_wiring(sc, missing_ok=True)
        except ScenarioError as exc:
            problems += [p for p in exc.problems if p not in problems]
        raise ScenarioError(str(path), problems)
    if missing:
        from mrm_cosim.fmi.build import FMU_SCRIPTS, build_fmu

        by_name = {f"{m}.fmu": s for s, m in FMU_SCRIPTS.items()}
        for m in missing:
            log(f"building missing project FMU {m}")
            build_fmu(by_name[m.name], m.parent)
    if check:
        check_wiring(sc)
    return sc


# ------------------------------------------------------------------ wiring checks


def _a(word: str) -> str:
    """``word`` with its indefinite article ("an input", "a parameter")."""
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def _sample_counts(values: dict[str, Any]) -> None:
    """``n_sub`` and ``n_coarse``: integers the plants accept, up to ``ports.N_SUB_MAX``."""
    from mrm_cosim.params import ParameterError
    from mrm_cosim.ports import N_SUB_MAX

    for k, lo in (("n_sub", 1), ("n_coarse", 0)):
        v = values.get(k)
        if v is not None and not (float(v) == int(v) and lo <= int(v) <= N_SUB_MAX):
            raise ParameterError(f"parameter {k} = {v!r} is outside its allowed range (an "
                                 f"integer) [{lo}, {N_SUB_MAX}]")


def _finite(values: dict[str, Any]) -> None:
    from mrm_cosim.params import ParameterError

    for k, v in values.items():
        if not math.isfinite(float(v)):
            raise ParameterError(f"parameter {k} = {v!r} is not a finite number")


def _plant_values(values: dict[str, float]) -> None:
    """The checks :meth:`PlantStepper.from_values` makes, without building a plant (which
    loads the compiled right-hand side: seconds, and not needed to export an SSP)."""
    from mrm_cosim.params import ALL_FIELDS, split

    _finite(values)
    split({k: v for k, v in values.items() if k in ALL_FIELDS})
    _sample_counts(values)


@lru_cache(maxsize=16)
def _fmu_arm(path: str, mtime: float, size: int) -> tuple[Any, str | None]:
    """``(arm, None)`` for an arm-file plant FMU (its ``resources/arm.toml``), ``(None, None)``
    for the 2-DOF reference plant, ``(None, problem)`` when the arm file in it cannot be read
    (the FMU would fail to instantiate). Read from the archive: the check unpacks nothing;
    cached per path, modification time and size."""
    import tomllib
    import zipfile

    from mrm_cosim.arm import arm_from_dict
    from mrm_cosim.plant.arm_stepper import ARM_RESOURCE

    name = f"resources/{ARM_RESOURCE}"
    try:
        with zipfile.ZipFile(path) as z:
            if name not in z.namelist():
                return None, None
            doc = tomllib.loads(z.read(name).decode("utf-8"))
        return arm_from_dict(doc, f"{Path(path).name}:{name}"), None
    except Exception as exc:  # noqa: BLE001 - any damage to the archive: one line, no traceback
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return None, (f"{Path(path).name}: its {name} cannot be read ({why}): rebuild it "
                      "(mrm-cosim build --arm ARM.toml)")


def _arm_plant_checker(arm: Any):
    """The checks :meth:`ArmStepper.from_values` makes over ``arm``, without building it."""
    from mrm_cosim.plant.arm_stepper import arm_with_values

    def check(values: dict[str, Any]) -> None:
        _finite(values)
        arm_with_values(arm, values)
        _sample_counts(values)

    return check


def _parameter_checker(info: FmuInfo):
    """The function that validates a project FMU's parameter values (as the FMU does when it
    leaves initialization mode), or None for other FMUs."""
    from mrm_cosim.params import ParameterError

    model_identifier = info.model_identifier
    if model_identifier == "MRMPlant":
        try:
            st = info.path.stat()
        except OSError:
            return _plant_values  # gone since it was read: reported where it is opened
        arm, problem = _fmu_arm(str(info.path), st.st_mtime, st.st_size)
        if problem is not None:

            def unreadable(values: dict[str, Any]) -> None:
                raise ParameterError(problem)

            return unreadable
        return _plant_values if arm is None else _arm_plant_checker(arm)
    if model_identifier == "RarkfEstimator":
        from mrm_cosim.estimator.adapter import EstimatorStepper

        return EstimatorStepper.from_values
    if model_identifier == "DecentralizedController":
        from mrm_cosim.controller.adapter import ControllerCore

        return ControllerCore.from_values
    if model_identifier == "TrajectoryGenerator":
        from mrm_cosim.controller.adapter import TrajectoryCore

        return TrajectoryCore.from_values
    return None


#: id(variables) -> (variables, start values): the entry holds the dict, so its id is not reused
_START_VALUES: dict[int, tuple[dict, dict[str, Any]]] = {}


def _start_values(info: FmuInfo) -> dict[str, Any]:
    """The numeric start values of an FMU's parameters (cached per variables table: a sweep
    checks every sample)."""
    hit = _START_VALUES.get(id(info.variables))
    if hit is not None and hit[0] is info.variables:
        return hit[1]
    full: dict[str, Any] = {}
    for v in info.variables.values():
        if v.causality == "parameter" and v.start is not None:
            try:
                x = float(v.start)
            except (TypeError, ValueError):
                continue
            full[v.name] = int(x) if v.type == "Integer" and x.is_integer() else x
    if len(_START_VALUES) > 256:
        _START_VALUES.clear()
    _START_VALUES[id(info.variables)] = (info.variables, full)
    return full


def check_parameter_ranges(name: str, info: FmuInfo, values: dict[str, Any]) -> list[str]:
    """Problems (at most one) with the parameter values of component ``name``.

    For the project's FMUs every parameter, given or left at its start value, is checked
    against its range exactly as the FMU checks it when it leaves initialization mode, so that
    an impossible value (``m1 = -1``, ``n_sub = 0``, ``method = 99``) is refused while the
    scenario loads instead of stopping a run that has already started writing results.
    Other FMUs are not checked here (they check their own parameters).
    """
    from mrm_cosim.params import ParameterError

    check = _parameter_checker(info)
    if check is None:
        return []
    given = {k: val for k, val in values.items()
             if k in info.variables and info.variables[k].causality == "parameter"}
    if any(isinstance(val, bool) or not _number(val) or not math.isfinite(val)
           for val in given.values()):
        return []  # a string, a boolean or a NaN: reported by the loader, by name
    full = {**_start_values(info), **given}
    try:
        check(full)
    except (ParameterError, ValueError, TypeError, OverflowError) as exc:
        msg = str(exc)
        if "unknown" in msg and "parameter(s): " in msg:
            names = msg.split("parameter(s): ", 1)[1].split(", ")
            if not any(n in given for n in names):
                # parameters the FMU itself declares: it was built by another version
                return [f"components.{name}: {Path(info.path).name} declares parameters this "
                        f"version of mrm-cosim does not know ({', '.join(names)}): it was "
                        "built by another version; rebuild it (mrm-cosim build)"]
        return [f"components.{name}.parameters: {msg}"]
    return []


#: the sample-period parameters of the project's FMUs: each must divide the component's step
SAMPLE_PERIODS = ("h_s", "h")


def check_component_values(name: str, info: FmuInfo, values: dict[str, Any], every: int,
                           step: float) -> list[str]:
    """The checks of a component's parameter values: its sample period against the steps it
    takes (``every`` communication steps of ``step``) and :func:`check_parameter_ranges`. The
    scenario check and a sweep's check of every planned sample (``mrm_cosim.sweep``) share it."""
    from mrm_cosim.fmi.build import FMU_SCRIPTS
    from mrm_cosim.ports import MAX_SAMPLES_PER_STEP

    problems: list[str] = []
    # the sample period of the project's FMUs (another FMU's h may be a height)
    project = info.model_identifier in FMU_SCRIPTS.values()
    for pn in SAMPLE_PERIODS if project else ():
        if not step > 0:
            break
        hs = info.variables.get(pn)
        if hs is None or hs.causality != "parameter" or hs.type != "Real":
            continue
        try:
            h_s = float(values.get(pn, hs.start))
        except (TypeError, ValueError):
            continue
        h = every * step
        n = h / h_s if h_s > 0 else 0.0
        if h_s > 0 and (round(n) < 1 or abs(n - round(n)) > 1e-9 * max(1.0, n)):
            problems.append(f"component {name} steps {h!r} s ({every} x {step!r} s), "
                            f"not a whole multiple of its sample period {pn} = {h_s!r} s: "
                            f"set its {pn} or its 'every'")
        elif h_s > 0 and n > MAX_SAMPLES_PER_STEP:
            problems.append(f"component {name} steps {h!r} s ({every} x {step!r} s), "
                            f"{n:.6g} periods of its {pn} = {h_s!r} s; at most "
                            f"{MAX_SAMPLES_PER_STEP} are allowed in one step")
    return problems + check_parameter_ranges(name, info, values)


def _suggest(name: str, options) -> str:
    m = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


#: a per-joint port of the plant or the trajectory generator (``tau_cmd_3``, ``q_d_dot_1``)
_JOINT_PORT = re.compile(r"^[A-Za-z_]+?_(\d+)$")
#: a name with a joint index (``tau_cmd_3``, ``amp_3_1``)
_JOINT_INDEXED = re.compile(r"_(\d+)(?:_\d+)?$")
#: the per-joint input or output that tells an N-joint project FMU's joint count
_JOINT_COUNTER = {"MRMPlant": "tau_cmd", "TrajectoryGenerator": "q_d"}


def _joint_count_problems(sc: Scenario, infos: dict[str, FmuInfo]
                          ) -> dict[str, tuple[str, int, int]]:
    """``{instance: (problem, joints built, joints wired)}`` for each plant or trajectory
    generator whose FMU was built for another joint count than its connections and parameter
    values use (one clear line instead of one per port)."""
    out: dict[str, tuple[str, int, int]] = {}
    for name, info in infos.items():
        stem = _JOINT_COUNTER.get(info.model_identifier)
        if stem is None:
            continue
        vs = info.variables
        n = 0
        while f"{stem}_{n + 1}" in vs:
            n += 1
        used: set[int] = set()
        refs = [(c.src, c.out) for c in sc.connections] + [(c.dst, c.inp)
                                                            for c in sc.connections]
        refs += [(name, p) for p in sc.components[name].parameters]
        for inst, v in refs:
            m = _JOINT_PORT.match(v) if inst == name else None
            if m and (v in vs or re.sub(r"_\d+$", "_1", v) in vs):
                used.add(int(m.group(1)))
        if not used or max(used) == n:
            continue
        if max(used) < n:
            # fewer joints used than built: only a problem where an input is left open (a
            # scenario may record only joint 1 of a wired 2-joint plant)
            fed = {c.inp for c in sc.connections if c.dst == name}
            fed |= set(sc.components[name].parameters)
            if all(v.name in fed for v in vs.values() if v.causality == "input"):
                continue
        out[name] = (f"components.{name}: {Path(info.path).name} is built for {n} joint"
                     f"{'s' if n != 1 else ''}, the wiring uses {max(used)}: build it for the "
                     "scenario's arm, `mrm-cosim build --arm ARM.toml` (docs/arm_file.md)",
                     n, max(used))
    return out


def check_wiring(sc: Scenario, *, missing_ok: bool = False) -> dict[str, FmuInfo]:
    """Check the scenario against the FMUs' model descriptions; returns the FMU info per
    instance. Problems: unknown instance or variable, an unconnected input, two drivers on one
    input, causality or type mismatch, a bad step (also: a component's step that is not a
    multiple of its ``h_s`` parameter), unknown parameters. All are reported at once.
    ``missing_ok``: skip components whose FMU file is missing (already reported)."""
    problems: list[str] = []
    infos: dict[str, FmuInfo] = {}
    for name, c in sc.components.items():
        if not Path(c.fmu).exists():
            if not missing_ok:
                problems.append(f"components.{name}.fmu: no FMU at {c.fmu}")
            continue
        try:
            infos[name] = fmu_info(c.fmu)
        except Exception as exc:  # noqa: BLE001 - any unreadable FMU is a user problem
            problems.append(f"component {name}: cannot read FMU {c.fmu}: {exc}")

    miscounted = _joint_count_problems(sc, infos)
    problems += [m[0] for m in miscounted.values()]

    def beyond(inst: str, v: str, k: int) -> bool:
        """Whether ``v`` is a per-joint name of a miscounted instance beyond its joint
        ``miscounted[inst][k]`` (already said once, by the joint count)."""
        m = _JOINT_INDEXED.search(v) if inst in miscounted else None
        return bool(m) and int(m.group(1)) > miscounted[inst][k]

    def var(inst: str, v: str, what: str) -> Variable | None:
        if inst not in sc.components:
            problems.append(f"{what}: unknown instance {inst!r}{_suggest(inst, sc.components)}")
            return None
        if inst not in infos:
            return None
        vs = infos[inst].variables
        if v not in vs and beyond(inst, v, 1):
            return None
        if v not in vs:
            problems.append(f"{what}: {inst} ({infos[inst].model_identifier}) has no variable "
                            f"{v!r}{_suggest(v, vs)}")
            return None
        return vs[v]

    drivers: dict[tuple[str, str], list[Connection]] = {}
    for c in sc.connections:
        a = var(c.src, c.out, f"connection {c}")
        b = var(c.dst, c.inp, f"connection {c}")
        if a is not None and a.causality != "output":
            problems.append(f"connection {c}: {c.src}.{c.out} is {_a(a.causality)}, not an "
                            "output")
        if b is not None and b.causality != "input":
            problems.append(f"connection {c}: {c.dst}.{c.inp} is {_a(b.causality)}, not an input")
        if a is not None and b is not None and a.type != b.type:
            problems.append(f"connection {c}: type mismatch, {a.type} -> {b.type}")
        if a is not None and a.type not in ("Real", "Integer"):
            problems.append(f"connection {c}: {a.type} variables are not supported")
        drivers.setdefault((c.dst, c.inp), []).append(c)
    for (dst, inp), cs in drivers.items():
        if len(cs) > 1:
            problems.append(f"input {dst}.{inp} has {len(cs)} drivers: "
                            + ", ".join(f"{c.src}.{c.out}" for c in cs))
    for name, c in sc.components.items():
        info = infos.get(name)
        if info is None:
            continue
        for p, val in c.parameters.items():
            v = info.variables.get(p)
            if v is None and beyond(name, p, 1):
                continue
            if v is None:
                problems.append(f"components.{name}.parameters: {info.model_identifier} has no "
                                f"variable {p!r}{_suggest(p, info.variables)}")
                continue
            if v.causality not in ("parameter", "input"):
                problems.append(f"components.{name}.parameters.{p}: is {_a(v.causality)}, only "
                                "parameters and inputs can be given values")
            elif v.causality == "input" and (name, p) in drivers:
                problems.append(f"input {name}.{p} is both connected and given a value")
            if not ((_number(val) and math.isfinite(val)) or isinstance(val, bool)):
                continue  # reported by the loader (a string, a list, a NaN)
            if v.type in ("Real", "Integer") and isinstance(val, bool):
                # TOML ``true`` is no mass: refusing it beats silently taking 1.0
                problems.append(f"components.{name}.parameters.{p} = {str(val).lower()}: {p} "
                                f"is {_a(v.type)}, not a boolean")
            elif v.type == "Boolean" and not isinstance(val, bool):
                problems.append(f"components.{name}.parameters.{p} = {val!r}: {p} is a "
                                "Boolean (give true or false)")
            elif v.type == "Integer" and not (isinstance(val, int) or float(val).is_integer()):
                problems.append(f"components.{name}.parameters.{p} = {val!r}: {p} is an Integer")
            elif v.type not in ("Real", "Integer", "Boolean"):
                problems.append(f"components.{name}.parameters.{p}: {v.type} is not supported")
        if not sc.allow_unconnected:
            for v in info.variables.values():
                if (v.causality == "input" and (name, v.name) not in drivers
                        and v.name not in c.parameters
                        and not beyond(name, v.name, 2)):
                    problems.append(f"input {name}.{v.name} is not connected (connect it or "
                                    f"give it a value under components.{name}.parameters)")
        problems += check_component_values(name, info, c.parameters, c.every, sc.step)
    for inst, v in sc.record:
        x = var(inst, v, f"recorded variable {inst}.{v}")
        if x is not None and x.causality not in ("output", "input"):
            problems.append(f"recorded variable {inst}.{v} is {_a(x.causality)}; record outputs "
                            "or inputs")
        if x is not None and x.type not in ("Real", "Integer"):
            problems.append(f"recorded variable {inst}.{v}: {x.type} is not supported")
    if len(set(sc.record)) != len(sc.record):
        problems.append("a variable is recorded twice")
    if sc.order is not None:
        bad = [o for o in sc.order if o not in sc.components]
        if bad or sorted(sc.order) != sorted(sc.components):
            problems.append(f"experiment.order {sc.order} must name every instance exactly "
                            f"once{'; unknown: ' + ', '.join(bad) if bad else ''}")
    if problems:
        raise ScenarioError(sc.source, problems)
    return infos
