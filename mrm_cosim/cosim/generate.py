"""The paper's closed loop for any arm file, written as a scenario file (issue 13, part 3).

``mrm-cosim scenario --arm ARM.toml -o SCEN.toml`` calls :func:`write_scenario`. The scenario
is :data:`the paper's loop <mrm_cosim.cosim.scenario>` for the N joints of the arm
(docs/arm_file.md): one trajectory generator for all joints, one RARKF estimator and one
decentralized robust controller per joint (docs/model.md sections 6 and 7), and the plant::

    trajectory --q_d_i--> controller_i --tau_cmd_i--> plant --encoders, current--> estimator_i
                             ^   ^                       |                            |
                             |   +--- theta_meas_i, q_meas_i                          |
                             +---------------------------- tau_hat <------------------+

What is derived, and from where (nothing here retypes a port or a parameter):

* **Wiring.** Every input of a per-joint component is fed by the one output of the same name
  for that joint (:func:`wiring`): ``controller_i.q_d`` by ``trajectory.q_d_i``,
  ``controller_i.tau_hat`` by ``estimator_i.tau_hat``, ``plant.tau_cmd_i`` by
  ``controller_i.tau_cmd``, the sensors by ``plant.theta_meas_i`` ... The names are the port
  tables of :mod:`mrm_cosim.ports`; a name with no producer, or two, is an error here.
* **Estimator i.** Its data sheet (:data:`mrm_cosim.estimator.params.ARM_FIELDS`: ``gamma,
  k_f0, c_f, k_w0, c_w, A_ke, phi_ke, K_t, N_m, N_l, sigma_i, lsb_i``) is joint i's module,
  ``h_s`` the arm's; ``method = 4`` (RARKF), the paper's.
* **Controller i.** ``joint = i`` (i - 1 lower joints get coupling compensators), the robust
  law, ``h`` the arm's ``h_s``, and its nominal model (:data:`NOMINAL_FIELDS`: the
  :class:`~mrm_cosim.controller.params.ControllerParams` fields that are module fields, so
  ``gamma, I_m``, friction, stiffness, kinematic error and ``tau_max``) joint i's module; the
  controller's own ``eps_w`` (its smoothing of a noisy speed) is not the plant's and stays.
  Its torque gains scale with the module (:meth:`ControllerParams.for_module
  <mrm_cosim.controller.params.ControllerParams.for_module>`).
* **Plant.** ``h_s`` and ``seed`` of the arm, ``n_sub`` the port table's default; the other
  values are the FMU's own defaults, which ``mrm-cosim build --arm`` took from the same file.
* **Trajectory.** The paper's 0.5 rad, 0.5 Hz sinusoid on every joint after a 1 s smooth start
  (:mod:`mrm_cosim.trajectory`), the same for every joint count.

* **Stepping order.** Gauss-Seidel by default, in the order derived from the wiring
  (estimators, controllers, plant, trajectory): the controller computes the command from the
  sensors of the same sample and the plant holds it over the next, as the paper's loop does.
  Jacobi (``scenarios/paper_2dof.toml``'s) adds a co-simulation delay, one sample on the
  encoders and two on ``tau_hat``: the reference arm's loop tolerates it, the 6-joint example's
  does not (``benchmarks/arm_closed_loop.py``).

For the reference arm file, with ``algorithm="jacobi"``, the result is
``scenarios/paper_2dof.toml`` (the same components, effective parameter values, connections
and experiment; ``tests/test_generate.py``).
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from mrm_cosim.arm import MODULE_FIELDS, Arm, load_arm
from mrm_cosim.controller.params import KIND_ROBUST, NOMINAL_FIELDS, ControllerParams
from mrm_cosim.estimator.params import ARM_FIELDS, EstimatorParams
from mrm_cosim.fmi.build import FMU_SCRIPTS
from mrm_cosim.params import ArmParams, ParameterError
from mrm_cosim.ports import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    ESTIMATOR_INPUTS,
    ESTIMATOR_OUTPUTS,
    PLANT_INT_PARAMS,
    Port,
    plant_inputs,
    plant_outputs,
    trajectory_outputs,
)
from mrm_cosim.trajectory import PAPER_AMPLITUDE, PAPER_FREQUENCY, trajectory_params

#: the estimator's data-sheet fields that a joint module gives (h_s is the arm's)
ESTIMATOR_DATASHEET: tuple[str, ...] = tuple(n for n in ARM_FIELDS if n in MODULE_FIELDS)
#: the estimator method of the paper's loop (RARKF, mrm_cosim.estimator.params.METHODS)
PAPER_METHOD = 4
#: plant signals recorded per joint, then the other components' (as scenarios/paper_2dof.toml)
_RECORD = (("plant", "q"), ("plant", "tau_f"), ("trajectory", "q_d"),
           ("estimator", "tau_hat"), ("estimator", "tau_meas"), ("controller", "tau_cmd"))

_MODEL = {m: s for s, m in FMU_SCRIPTS.items()}


@dataclass
class Part:
    """One component of the generated scenario: instance name, model identifier, parameter
    values (in writing order) and the comment written above it."""

    name: str
    model: str
    parameters: dict[str, float | int] = field(default_factory=dict)
    comment: str = ""


@dataclass
class ClosedLoop:
    """The generated scenario, before it is written (:func:`render`)."""

    name: str
    description: str
    parts: list[Part]
    connections: list[tuple[str, str, str, str]]
    record: list[str]
    stop_time: float
    step: float
    algorithm: str

    @property
    def n(self) -> int:
        """The joint count."""
        return sum(p.model == "DecentralizedController" for p in self.parts)


def _joint_ports(ports: list[Port], i: int) -> dict[str, str]:
    """``{stem: port name}`` of joint ``i``'s ports among ``ports`` (``q_d_2`` -> ``q_d``)."""
    suffix = f"_{i}"
    return {p.name[: -len(suffix)]: p.name for p in ports if p.name.endswith(suffix)}


def wiring(n: int) -> list[tuple[str, str, str, str]]:
    """The connections ``(source, output, target, input)`` of the closed loop of ``n`` joints.

    Each input of joint i's consumers (its controller and estimator, and the plant's joint-i
    inputs) is fed by the unique producer of an output of that name for joint i: the
    trajectory's and the plant's ``X_i`` ports, the estimator's and the controller's own
    ports. Order: per joint, the reference, the command, the estimator's sensors, the
    controller's sensors and torque estimate (as ``scenarios/paper_2dof.toml``).
    """
    out: list[tuple[str, str, str, str]] = []
    plant_in, plant_out = plant_inputs(n), plant_outputs(n)
    traj_out = trajectory_outputs(n)
    for i in range(1, n + 1):
        est, ctl = f"estimator_{i}", f"controller_{i}"
        # outputs for joint i, by signal name: (instance, port)
        producers: dict[str, list[tuple[str, str]]] = {}
        for inst, ports in (("trajectory", _joint_ports(traj_out, i)),
                            ("plant", _joint_ports(plant_out, i)),
                            (est, {p.name: p.name for p in ESTIMATOR_OUTPUTS}),
                            (ctl, {p.name: p.name for p in CONTROLLER_OUTPUTS})):
            for stem, port in ports.items():
                producers.setdefault(stem, []).append((inst, port))
        consumers = ([(ctl, p.name, p.name) for p in CONTROLLER_INPUTS
                      if p.name in _joint_ports(traj_out, 1)]
                     + [("plant", stem, port) for stem, port in _joint_ports(plant_in, i).items()]
                     + [(est, p.name, p.name) for p in ESTIMATOR_INPUTS]
                     + [(ctl, p.name, p.name) for p in CONTROLLER_INPUTS
                        if p.name not in _joint_ports(traj_out, 1)])
        for dst, stem, port in consumers:
            src = [s for s in producers.get(stem, []) if s[0] != dst]
            if len(src) != 1:
                raise RuntimeError(f"{dst}.{port}: {len(src)} producers of {stem!r} for joint "
                                   f"{i} (the port tables of mrm_cosim.ports changed?)")
            out.append((src[0][0], src[0][1], dst, port))
    return out


def _plain(x: Any) -> float | int:
    """A parameter value as written: integers (``joint``, ``kind``, ``seed``) stay integers."""
    return x if isinstance(x, int) and not isinstance(x, bool) else float(x)


def closed_loop(arm: Arm, *, name: str = "closed_loop", stop_time: float = 80.0,
                step: float | None = None, algorithm: str = "gauss-seidel",
                amplitude: float = PAPER_AMPLITUDE, frequency: float = PAPER_FREQUENCY,
                modules: list[str] | None = None, source: str = "") -> ClosedLoop:
    """The paper's closed loop for ``arm`` (see the module doc).

    Parameters
    ----------
    arm
        The arm (:func:`mrm_cosim.arm.load_arm`).
    name, source
        The scenario's name; the arm file it came from (for the description).
    stop_time, step, algorithm
        Experiment: stop time (s), communication step (default the arm's ``h_s``, the control
        sample), ``"gauss-seidel"`` (default) or ``"jacobi"`` (the module doc, "Stepping order").
    amplitude, frequency
        The sinusoid of every joint's reference (rad, Hz); default the paper's.
    modules
        Each joint's module name (for the comments), or None.

    Raises
    ------
    ParameterError
        A value that the components would refuse (each is validated by its own parameter
        class, as the FMU will).
    """
    n = arm.n
    h = arm.h_s if step is None else float(step)
    traj_cls = trajectory_params(n)
    traj = {"t_ramp": traj_cls().t_ramp}
    for i in range(1, n + 1):
        traj[f"amp_{i}_1"] = float(amplitude)
        traj[f"freq_{i}_1"] = float(frequency)
    traj_cls(**traj).validate()  # the generator's own check, before anything is written
    parts = [Part("trajectory", "TrajectoryGenerator",
                  {k: traj[k] for k in [f"{s}_{i}_1" for i in range(1, n + 1)
                                        for s in ("amp", "freq")] + ["t_ramp"]},
                  f"component 1 of every joint: {amplitude:g} rad at {frequency:g} Hz, after a "
                  f"{traj['t_ramp']:g} s smooth start")]
    ref = ControllerParams()
    controllers, estimators = [], []
    for i, jt in enumerate(arm.joints, 1):
        mod = f"module {modules[i - 1]!r}" if modules and modules[i - 1] else "its own module"
        ctl = ControllerParams.for_module(jt, joint=i, kind=KIND_ROBUST, h=arm.h_s).validate()
        values: dict[str, float | int] = {"joint": i, "kind": KIND_ROBUST, "h": arm.h_s}
        values.update({k: getattr(ctl, k) for k in NOMINAL_FIELDS})
        # the gains the module scales (written only where they differ from the reference's)
        values.update({k: getattr(ctl, k) for k in ControllerParams.MODULE_SCALED
                       if getattr(ctl, k) != getattr(ref, k)})
        controllers.append(Part(f"controller_{i}", "DecentralizedController",
                                {k: _plain(v) for k, v in values.items()},
                                f"joint {i}, {mod}: robust law (41), nominal model = the "
                                "module's data"))
        est_values: dict[str, float | int] = {"method": PAPER_METHOD, "h_s": arm.h_s}
        est_values.update({k: getattr(jt, k) for k in ESTIMATOR_DATASHEET})
        EstimatorParams(**est_values).validate()
        estimators.append(Part(f"estimator_{i}", "RarkfEstimator",
                               {k: _plain(v) for k, v in est_values.items()},
                               f"joint {i}, {mod}: RARKF on the module's data sheet"))
    int_defaults = {p.name: p.start for p in PLANT_INT_PARAMS}
    plant = Part("plant", "MRMPlant",
                 {"h_s": arm.h_s, "n_sub": int(int_defaults["n_sub"]), "seed": int(arm.seed)},
                 f"the {n}-joint arm; every other parameter defaults to the arm file's values")
    record = [f"plant.{s}_{i}" for comp, s in _RECORD[:2] for i in range(1, n + 1)]
    record += [f"trajectory.q_d_{i}" for i in range(1, n + 1)]
    record += [f"{comp}_{i}.{s}" for comp, s in _RECORD[3:] for i in range(1, n + 1)]
    desc = (f"{n}-joint MRM{f' ({source})' if source else ''}, robust decentralized control "
            f"with RARKF torque estimation, {stop_time:g} s")
    return ClosedLoop(name=name, description=desc,
                      parts=[parts[0], *controllers, plant, *estimators],
                      connections=wiring(n), record=record, stop_time=float(stop_time),
                      step=h, algorithm=algorithm)


# ------------------------------------------------------------------ sizing


def load_ratios(arm: Arm) -> list[float]:
    """Per joint, the link inertia it moves with the arm stretched (the largest ``M_ii(q)``,
    at ``q = 0``, :func:`mrm_cosim.plant.chain.mass_and_bias`) over its rotor's inertia on the
    link side, ``I_m gamma^2``."""
    import numpy as np

    from mrm_cosim.plant import chain

    m, _ = chain.mass_and_bias(np.zeros(4 * arm.n), chain.pack(arm))
    return [float(m[i, i]) / (j.I_m * j.motor_inertia_scale * j.gamma**2)
            for i, j in enumerate(arm.joints)]


#: how far beyond the reference shoulder's load ratio a joint may go before a warning
LOAD_RATIO_MARGIN = 1.1


def sizing_notes(arm: Arm) -> list[str]:
    """Warnings for the joints whose module is small for its load: a load ratio
    (:func:`load_ratios`) beyond the reference arm's largest (its shoulder's, 4.6) times
    :data:`LOAD_RATIO_MARGIN`. The controller's gains scale with the rotor
    (:meth:`ControllerParams.for_module`), which keeps the reference design's stability margin
    only up to that ratio (docs/arm_file.md, "Sizing the modules for the closed loop")."""
    ref = max(load_ratios(Arm.from_params()))
    return [f"joint {i}: moves {r:.1f} times its rotor's inertia (the reference shoulder: "
            f"{ref:.1f}); its loop may be unstable: give it a larger module (I_m gamma^2)"
            for i, r in enumerate(load_ratios(arm), 1) if r > LOAD_RATIO_MARGIN * ref]


# ------------------------------------------------------------------ writing


def _escape(text: str) -> str:
    """``text`` with ``\\``, ``"`` and every control character escaped as TOML (and JSON) do."""
    return "".join("\\" + c if c in '\\"' else
                   f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c for c in text)


def _comment(text: str) -> str:
    """``text`` as one comment line: control characters escaped, a byte that is not UTF-8
    (a lone surrogate from the command line) written as ``\\udcXX``."""
    return "".join(f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F
                   or 0xD800 <= ord(c) <= 0xDFFF else c for c in text)


def _value(v: Any) -> str:
    """A TOML literal of a finite number or a string (one line, whatever it holds). Raises
    :class:`ParameterError` for a string that is not valid Unicode text (a file name's bytes
    that are not UTF-8), which TOML cannot hold."""
    if isinstance(v, str):
        if any(0xD800 <= ord(c) <= 0xDFFF for c in v):
            raise ParameterError(f"{_comment(v)!r} is not valid UTF-8: a scenario file (TOML) "
                                 "cannot hold it")
        return '"' + _escape(v) + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if not math.isfinite(v):
        raise ValueError(f"{v!r} cannot be written")
    return repr(float(v))


def _field_info(model: str, n: int) -> dict[str, tuple[str, str]]:
    """``{parameter: (unit, description)}`` of a project FMU, from its parameter class."""
    if model == "DecentralizedController":
        src = fields(ControllerParams)
    elif model == "RarkfEstimator":
        src = fields(EstimatorParams)
    elif model == "TrajectoryGenerator":
        src = fields(trajectory_params(n))
    else:
        src = fields(ArmParams)
        extra = {p.name: (p.unit, p.description) for p in PLANT_INT_PARAMS}
        return {**{f.name: (f.metadata["unit"], f.metadata["description"]) for f in src},
                **extra}
    return {f.name: (f.metadata["unit"], f.metadata["description"]) for f in src}


def render(loop: ClosedLoop, fmu_paths: dict[str, str], header: list[str]) -> str:
    """The scenario file's text: ``header`` comment lines, then the scenario, commented.

    ``fmu_paths`` maps each model identifier to the ``fmu`` path written for it (relative to
    the scenario file, as ``load_scenario`` reads it)."""
    lines = [f"# {_comment(h)}" if h else "#" for h in header]
    lines += [f"name = {_value(loop.name)}", f"description = {_value(loop.description)}", "",
              "connections = ["]
    width = max(len(f"{s}.{o}") for s, o, _, _ in loop.connections)
    joint = None
    for s, o, d, i in loop.connections:
        j = d.rsplit("_", 1)[-1] if d != "plant" else i.rsplit("_", 1)[-1]
        if j != joint:
            lines.append(f"    # joint {j}")
            joint = j
        lines.append(f'    "{f"{s}.{o}":<{width}} -> {d}.{i}",')
    lines += ["]", "", "[experiment]", "start_time = 0.0",
              f"stop_time = {_value(loop.stop_time)}",
              f"step = {_value(loop.step)}              # communication step = the control "
              "sample (s)",
              f"algorithm = {_value(loop.algorithm)}"
              + ("     # no loop delay; order derived from the wiring"
                 if loop.algorithm == "gauss-seidel" else "           # a loop delay of one "
                 "sample (encoders), two (tau_hat)"),
              ""]
    for part in loop.parts:
        info = _field_info(part.model, loop.n)
        lines += [f"# {_comment(part.comment)}", f"[components.{part.name}]",
                  f"fmu = {_value(fmu_paths[part.model])}",
                  f"[components.{part.name}.parameters]"]
        width = max(len(f"{k} = {_value(v)}") for k, v in part.parameters.items())
        for k, v in part.parameters.items():
            unit, desc = info.get(k, ("", ""))
            note = f"  # {desc} ({unit})" if desc and unit not in ("", "1") else (
                f"  # {desc}" if desc else "")
            lines.append(f"{f'{k} = {_value(v)}':<{width}}{note}")
        lines.append("")
    lines += ["[record]", "every = 1", "variables = ["]
    lines += [f'    "{r}",' for r in loop.record]
    lines += ["]", ""]
    return "\n".join(lines)


def _fmu_joints(path: Path, model: str) -> int | None:
    """The joints of a built plant or trajectory FMU (None if it is not there)."""
    if not path.is_file():
        return None
    from mrm_cosim.cosim.scenario import fmu_info

    stem = "tau_cmd" if model == "MRMPlant" else "q_d"
    vs = fmu_info(path).variables
    n = 0
    while f"{stem}_{n + 1}" in vs:
        n += 1
    return n


def _built_arm(path: Path) -> Arm | None:
    """The arm a built MRMPlant FMU carries (its ``resources/arm.toml``), or None for the 2-DOF
    reference plant built without an arm file."""
    import zipfile

    from mrm_cosim.arm import arm_from_dict
    from mrm_cosim.plant.arm_stepper import ARM_RESOURCE

    with zipfile.ZipFile(path) as z:
        name = f"resources/{ARM_RESOURCE}"
        if name not in z.namelist():
            return None
        return arm_from_dict(tomllib.loads(z.read(name).decode("utf-8")), f"{path}:{name}")


def check_fmus(arm: Arm, fmu_dir: Path, arm_file: str | Path) -> list[str]:
    """Problems of the built FMUs in ``fmu_dir`` for ``arm``: a plant or trajectory FMU built
    for another joint count, or a plant built for another arm (its defaults would silently
    be another arm's). Missing FMUs are no problem (they may be built later)."""
    out = []
    rebuild = f"build it for the arm with `mrm-cosim build --arm {arm_file} --out {fmu_dir}`"
    for model in ("MRMPlant", "TrajectoryGenerator"):
        p = fmu_dir / f"{model}.fmu"
        try:
            n = _fmu_joints(p, model)
            built = _built_arm(p) if n is not None and model == "MRMPlant" else None
        except Exception as exc:  # noqa: BLE001 - an unreadable FMU is the user's problem
            out.append(f"--fmu-dir {fmu_dir}: cannot read {p.name}: {exc}")
            continue
        if n is None:
            continue
        if n != arm.n:
            out.append(f"--fmu-dir {fmu_dir}: {p.name} has {n} joints, the arm {arm.n}: "
                       f"{rebuild}")
        elif model == "MRMPlant" and (built or Arm.from_params()) != arm:
            what = "another arm file" if built else "the 2-DOF reference arm"
            out.append(f"--fmu-dir {fmu_dir}: {p.name} was built for {what}, not {arm_file}: "
                       f"{rebuild}")
    return out


def _module_names(arm_file: Path) -> list[str]:
    """Each ``[[joint]]``'s ``module`` name in the (already checked) arm file, or ''."""
    doc = tomllib.loads(arm_file.read_text(encoding="utf-8"))
    return [str(t.get("module", "")) for t in doc.get("joint", [])]


def scenario_text(arm_file: str | Path, scenario_path: str | Path, *,
                  fmu_dir: str | Path = "build/fmus", stop_time: float = 80.0,
                  step: float | None = None, algorithm: str = "gauss-seidel",
                  amplitude: float = PAPER_AMPLITUDE, frequency: float = PAPER_FREQUENCY,
                  name: str | None = None) -> str:
    """The text of the closed-loop scenario of ``arm_file``, to be written at
    ``scenario_path`` (its FMU paths are relative to that file's folder). Raises
    :class:`ParameterError` for a bad arm file or a value a component would refuse, with
    every problem of the arm file listed."""
    arm_file = Path(arm_file)
    arm = load_arm(arm_file)
    name = name or Path(scenario_path).stem
    for what, text in (("--name (default: the file's stem)", name), ("--fmu-dir", str(fmu_dir))):
        if any(0xD800 <= ord(c) <= 0xDFFF for c in text):
            raise ParameterError(f"{what} '{_comment(text)}' is not valid UTF-8: a scenario "
                                 "file (TOML) cannot hold it")
    loop = closed_loop(arm, name=name, stop_time=stop_time, step=step, algorithm=algorithm,
                       amplitude=amplitude, frequency=frequency,
                       modules=_module_names(arm_file), source=arm_file.name)
    from mrm_cosim.cosim.scenario import check_stop_time

    problems = []
    if not (math.isfinite(loop.step) and loop.step > 0):
        problems.append(f"--step {loop.step!r}: must be a number of seconds > 0")
    else:
        k = loop.step / arm.h_s
        if round(k) < 1 or abs(k - round(k)) > 1e-9 * k:
            problems.append(f"--step {loop.step!r}: must be a whole multiple of the arm's "
                            f"sample period h_s = {arm.h_s!r} s (the control sample)")
    problems += check_stop_time(0.0, loop.stop_time, loop.step, what="--stop-time")
    if problems:
        raise ParameterError(problems[0])
    base = Path(scenario_path).resolve().parent
    fdir = Path(fmu_dir).resolve()
    paths = {m: Path(os.path.relpath(fdir / f"{m}.fmu", base)).as_posix() for m in _MODEL}
    header = [
        f"The paper's closed loop (CCDC 2022, Figs. 7-8) for the {arm.n}-joint arm of "
        f"{arm_file.name},",
        "generated by `mrm-cosim scenario` (mrm_cosim/cosim/generate.py): one trajectory,",
        "one RARKF estimator and one robust controller per joint, their parameters taken from",
        "that joint's module; the plant's values are the arm file's (built into its FMU).",
        "",
        "  trajectory --q_d_i--> controller_i --tau_cmd_i--> plant --encoders, current--> "
        "estimator_i",
        "                           ^   ^                       |                            |",
        "                           |   +--- theta_meas_i, q_meas_i                          |",
        "                           +---------------------------- tau_hat <------------------+",
        "",
        "The plant and trajectory FMUs must be built for this arm:",
        f"  mrm-cosim build --arm {arm_file} --out {fmu_dir}",
        f"  mrm-cosim run {scenario_path}",
    ]
    notes = sizing_notes(arm)
    if notes:
        header += ["", "Sizing (docs/arm_file.md):"] + [f"  {n}" for n in notes]
    text = render(loop, paths, header)
    tomllib.loads(text)  # what is written must read back (a bug here, not the user's)
    return text


def write_scenario(arm_file: str | Path, out: str | Path, **options: Any) -> Path:
    """Write :func:`scenario_text` to ``out`` atomically; returns ``out``."""
    from mrm_cosim.paths import atomic_write

    text = scenario_text(arm_file, out, **options)
    return atomic_write(out, text)
