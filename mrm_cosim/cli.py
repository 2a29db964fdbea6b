"""mrm-cosim: co-simulate a harmonic-drive robot arm, and compare the model with measurements.

Commands: ``build`` the FMUs, write a closed-loop ``scenario`` for an arm file, ``run`` a
scenario, ``export-ssp`` it for other FMI tools (or
``export-container`` it as one FMU),
``figures`` of the paper's experiment, ``synth`` a measurement file, ``replay`` one, and
``compare``, ``diagnose``, ``improve`` the model against one. ``mrm-cosim COMMAND --help`` shows
a command's options. The README is the guide; docs/measurements.md gives the file format.

Every command refuses bad input with one line on stderr and exit status 2; nothing is written
before the input has been checked.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path
from typing import NoReturn

import numpy as np

#: largest --seed: the plant's noise seed is an FMI 2.0 Integer, an int32
SEED_MAX = 2**31 - 1
#: most samples `synth` writes: the longest --duration (3600 s) at the reference 1 ms
SYNTH_MAX_SAMPLES = 3_600_001


#: help of the diagnosis tools' --arm option
_ARM_HELP = ("arm file (docs/arm_file.md): an N-joint arm, measured in columns _1.._N (default: "
             "the 2-DOF reference arm of docs/model.md)")


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


def _out(path: str | Path, kind: str, what: str, *inputs: str | Path | None) -> Path:
    """Check an output path before the work starts (:func:`mrm_cosim.paths.check_output`);
    it must not name one of the ``inputs`` (writing there would destroy the input)."""
    from mrm_cosim.paths import OutputPathError, check_output, same_file

    try:
        p = check_output(path, kind=kind, what=what)
    except OutputPathError as exc:
        raise UserError(str(exc)) from None
    for i in inputs:
        if i and same_file(p, i):
            raise UserError(f"{what} {p}: is the input file {i}; refusing to overwrite it")
    return p


def _model_name(args: argparse.Namespace) -> str:
    """The model a command simulates, for a message: the ``--arm`` file or the reference arm."""
    arm = getattr(args, "arm", None)
    return f"the model of arm file {arm}" if arm else "the 2-DOF reference model"


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    tmp = path.with_suffix(path.suffix + ".part")
    names = list(cols)
    try:
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            for row in zip(*(cols[n] for n in names), strict=True):
                w.writerow([repr(float(v)) for v in row])
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def cmd_build(args: argparse.Namespace) -> int:
    from mrm_cosim.fmi.build import FMU_SCRIPTS, build_all
    from mrm_cosim.params import ParameterError

    _out(args.out, "folder", "--out", args.arm)
    for m in FMU_SCRIPTS.values():  # an FMU to write must not be the --arm file it is built from
        _out(Path(args.out) / f"{m}.fmu", "file", "--out", args.arm)
    if args.arm is not None:
        from mrm_cosim.arm import load_arm

        try:
            load_arm(args.arm)
        except ParameterError as exc:
            raise UserError(str(exc)) from None
    for p in build_all(args.out, arm_file=args.arm, fmi_version=args.fmi):
        print(p)
    return 0


def cmd_scenario(args: argparse.Namespace) -> int:
    """Write the paper's closed loop for an arm file as a scenario (mrm_cosim.cosim.generate)."""
    from mrm_cosim.arm import load_arm
    from mrm_cosim.cosim.generate import check_fmus, sizing_notes, write_scenario
    from mrm_cosim.params import ParameterError

    try:
        arm = load_arm(args.arm)
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    from mrm_cosim.fmi.build import FMU_SCRIPTS

    if str(args.output).lower().endswith(".ssp"):
        raise UserError(f"-o {args.output}: `scenario` writes a TOML scenario, which `run` "
                        "would read as an SSP archive; name it .toml (SSP: mrm-cosim export-ssp)")
    # the FMUs of --fmu-dir are inputs too: the check below reads them, the scenario names them
    _out(args.output, "file", "-o", args.arm,
         *(Path(args.fmu_dir) / f"{m}.fmu" for m in FMU_SCRIPTS.values()))
    if Path(args.fmu_dir).exists() and not Path(args.fmu_dir).is_dir():
        raise UserError(f"--fmu-dir {args.fmu_dir}: is a file, expected the folder of the FMUs")
    problems = check_fmus(arm, Path(args.fmu_dir), args.arm)
    if problems:
        raise UserError("; ".join(problems))
    options = {k: v for k, v in (("stop_time", args.stop_time), ("step", args.step),
                                 ("algorithm", args.algorithm), ("amplitude", args.amplitude),
                                 ("frequency", args.frequency), ("name", args.name))
               if v is not None}
    try:
        p = write_scenario(args.arm, args.output, fmu_dir=args.fmu_dir, **options)
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    print(f"{p}: the closed loop of the {arm.n}-joint arm {args.arm}")
    for note in sizing_notes(arm):
        print(f"note: {note}", file=sys.stderr)
    if not (Path(args.fmu_dir) / "MRMPlant.fmu").is_file():
        print(f"note: build its FMUs first: mrm-cosim build --arm {args.arm} --out "
              f"{args.fmu_dir}", file=sys.stderr)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Drive the plant from rest with a file's tau_cmd columns and compare with its encoders."""
    import math

    from mrm_cosim.plant import simulate_open_loop
    from mrm_cosim.plant.model import DivergenceError

    if args.stop_time is not None and not (math.isfinite(args.stop_time)
                                           and args.stop_time > 0):
        raise UserError(f"--stop-time {args.stop_time}: must be a finite number of seconds > 0")
    from mrm_cosim.params import ArmParams, ParameterError

    chain_arm = _arm_option(args)
    data = _load_file(args.data, arm=ArmParams() if chain_arm is None else chain_arm)
    _out(args.out, "folder", "--out", args.data, args.arm)
    _out(Path(args.out) / "results.csv", "file", "--out", args.data, args.arm)
    h = float(data["time"][1] - data["time"][0])
    n = len(data["time"]) if args.stop_time is None else int(round(args.stop_time / h)) + 1
    if n < 2:
        raise UserError(f"--stop-time {args.stop_time} is shorter than one sample ({h} s)")
    n = min(n, len(data["time"]))
    joints = range(1, (2 if chain_arm is None else chain_arm.n) + 1)
    tau = np.column_stack([data[f"tau_cmd_{j}"] for j in joints])[:n]
    try:
        if chain_arm is None:
            sim = simulate_open_loop(tau, arm=ArmParams(h_s=h).validate())
        else:
            from mrm_cosim.plant.arm_stepper import simulate_arm

            sim = simulate_arm(tau, chain_arm.replace(h_s=h).validate())
    except ParameterError as exc:
        raise UserError(f"{args.data}: sample period {h:g} s: {exc}") from None
    except DivergenceError as exc:
        raise UserError(f"{_model_name(args)}, driven by the tau_cmd of {args.data}: {exc}: "
                        "nothing written") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = {"time": data["time"][:n]}
    for j in joints:
        for k in ("q", "theta", "tau_f", "theta_meas", "q_meas"):
            cols[f"model.{k}_{j}"] = sim[f"{k}_{j}"]
        cols[f"data.theta_meas_{j}"] = data[f"theta_meas_{j}"][:n]
        cols[f"data.q_meas_{j}"] = data[f"q_meas_{j}"][:n]
    _write_csv(out / "results.csv", cols)
    print(f"replayed {n} samples ({(n - 1) * h:g} s) open loop from rest -> {out / 'results.csv'}")
    for j in joints:
        e = sim[f"q_{j}"] - data[f"q_meas_{j}"][:n]
        print(f"joint {j}: link angle model - encoder: RMS {np.sqrt(np.mean(e**2)):.3g} rad, "
              f"max {np.abs(e).max():.3g} rad")
    print("note: open-loop replays drift within 1-2 s on this arm (Stribeck negative damping)")
    return 0


def _load(args: argparse.Namespace):
    from mrm_cosim.cosim import ScenarioError, load_scenario

    try:
        return load_scenario(args.scenario, fmu_dir=getattr(args, "fmu_dir", None),
                             build_missing=getattr(args, "build", False),
                             log=lambda m: print(m, file=sys.stderr))
    except ScenarioError as exc:
        raise UserError(str(exc)) from None


def cmd_run(args: argparse.Namespace) -> int:
    """Run a scenario (.toml or .ssp) with the project's master; write results.csv and plots."""
    import os

    from mrm_cosim.cosim import Master, ScenarioError, plot, text_progress, write_csv

    sc = _load(args)
    try:
        master = Master(sc, algorithm=args.algorithm, stop_time=args.stop_time,
                        engine=args.engine)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    out = _out(args.out or Path("out") / sc.name, "folder", "--out")
    _out(out / "results.csv", "file", "--out")
    show = args.progress if args.progress is not None else (
        sys.stderr.isatty() and master.n_steps >= 5000)
    print(f"{sc.name}: {len(sc.components)} instances, {len(sc.connections)} connections, "
          f"{master.n_steps} steps of {sc.step:g} s, {master.algorithm}"
          + (f" (order {', '.join(master.order_used)})" if master.algorithm != "jacobi"
             else ""), flush=True)
    res = master.run(progress=text_progress() if show else None)
    if show and res.stopped:
        print(file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = write_csv(res, out / "results.csv")
    pngs = [] if args.no_plots or len(res.time) < 2 else plot(res, out, sc.name)
    print(f"{len(res.time)} rows -> {csv_path}" + (f", {len(pngs)} plots in {out}" if pngs
                                                    else ""))
    print(f"wall time {res.wall_time:.3f} s, real-time factor {res.rtf:.1f}")
    if res.stopped:
        print(f"mrm-cosim: run stopped: {res.stopped}", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        code = 130 if res.interrupted else 1
        if master.left_unfreed:
            # an FMU that returned fmi2Fatal is left unfreed (Master._teardown) and a pythonfmu
            # one can crash its host later, while Python cleans up; os._exit skips atexit, so
            # the SSP's temporary folder goes first
            from mrm_cosim.cosim.ssp import cleanup_extracted

            cleanup_extracted()
            os._exit(code)
        return code
    return 0


def _component_fmus(sc) -> list[Path]:
    """The FMU files a loaded scenario reads (an output there would destroy an input)."""
    return sorted({Path(c.fmu) for c in sc.components.values()})


def cmd_export_ssp(args: argparse.Namespace) -> int:
    """Write a scenario as an SSP 1.0 archive (FMUs under resources/, parameters, step)."""
    from mrm_cosim.cosim import ScenarioError
    from mrm_cosim.cosim.ssp import export_ssp

    _out(args.output, "file", "-o", args.scenario)
    sc = _load(args)
    _out(args.output, "file", "-o", *_component_fmus(sc))
    try:
        path = export_ssp(sc, args.output, algorithm=args.algorithm, stop_time=args.stop_time,
                          system_outputs=not args.libcosim)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    print(path)
    return 0


def cmd_export_container(args: argparse.Namespace) -> int:
    """Write a whole scenario as one container FMU (fmpy's or fmu-manipulation-toolbox's)."""
    from dataclasses import replace

    from mrm_cosim.cosim import ScenarioError
    from mrm_cosim.cosim.hosts import fmpy_container, fmutool_container
    from mrm_cosim.cosim.scenario import check_stop_time

    _out(args.output, "file", "-o", args.scenario)
    sc = _load(args)
    _out(args.output, "file", "-o", *_component_fmus(sc))
    try:
        if args.stop_time is not None:
            problems = check_stop_time(sc.start_time, args.stop_time, sc.step)
            if problems:
                raise ScenarioError(sc.source, problems)
            sc = replace(sc, stop_time=args.stop_time)
        build = fmpy_container if args.tool == "fmpy" else fmutool_container
        path = build(sc, args.output, algorithm=args.algorithm)
    except (ScenarioError, ImportError) as exc:  # ImportError: the tool is not installed
        raise UserError(str(exc)) from None
    print(path)
    return 0


def _arm_option(args: argparse.Namespace):
    """The arm of ``--arm ARM.toml`` (an N-joint :class:`mrm_cosim.arm.Arm`), or None for the
    reference 2-DOF arm; a bad arm file is a UserError listing its problems."""
    path = getattr(args, "arm", None)
    if path is None:
        return None
    from mrm_cosim.arm import load_arm
    from mrm_cosim.params import ParameterError

    try:
        return load_arm(path)
    except ParameterError as exc:
        raise UserError(str(exc)) from None


def _one_model(args: argparse.Namespace) -> None:
    """Refuse ``--arm`` with ``--model``: both give the model."""
    if getattr(args, "arm", None) is not None and getattr(args, "model", None):
        raise UserError("--arm and --model both give the model; give one (the arm file holds "
                        "each joint's effects)")


def _load_file(path: str, arm=None) -> dict:
    """Strictly load a measurement file; say which of its columns the tools do not use."""
    from mrm_cosim.measurements import MeasurementError, load_measurements

    try:
        data = load_measurements(path, arm=arm)
    except MeasurementError as exc:
        raise UserError(str(exc)) from None
    _note_extra_columns(path)
    return data


def _load_data_and_model(args: argparse.Namespace):
    from mrm_cosim.params import ParameterError

    # every output is checked before the (long) work starts
    inputs = (args.data, getattr(args, "model", None), getattr(args, "arm", None))
    seen: dict[Path, str] = {}
    for opt, kind in (("json", "file"), ("save_model", "file"), ("report", "folder")):
        if getattr(args, opt, None):
            name = f"--{opt.replace('_', '-')}"
            p = _out(getattr(args, opt), kind, name, *inputs).resolve()
            if kind == "folder":  # the files the report writes there (report.write_report)
                for f in ("index.html", "findings.json"):
                    _out(p / f, "file", name, *inputs)
            if p in seen:
                raise UserError(f"{seen[p]} and {name} both name {getattr(args, opt)}")
            seen[p] = name
    save = getattr(args, "save_model", None)
    if save is not None and not save.lower().endswith(".toml"):
        # the model is TOML (a model file, or with --arm an arm file); a measurement suffix
        # would leave a TOML file that the tools read as a CSV (D2)
        raise UserError(f"--save-model {save}: the improved model is a TOML "
                        f"{'arm' if getattr(args, 'arm', None) else 'model'} file; name it .toml")
    from mrm_cosim.diagnosis.inputs import load_case, load_model_or_reference
    from mrm_cosim.measurements import MeasurementError

    _one_model(args)
    chain_arm = _arm_option(args)
    try:
        if chain_arm is not None:
            arm, eff = chain_arm, None
        else:
            arm, eff = load_model_or_reference(getattr(args, "model", None))
        loaded = load_case(args.data, arm=arm, effects=eff)
    except (ParameterError, MeasurementError) as exc:
        raise UserError(str(exc)) from None
    _note_extra_columns(args.data)
    return loaded


def _note_extra_columns(path: str) -> None:
    from mrm_cosim.measurements.io import extra_columns

    extra = extra_columns(path)
    if extra:
        shown = ", ".join(extra[:8]) + (f" and {len(extra) - 8} more" if len(extra) > 8 else "")
        print(f"note: ignoring columns not used by the model: {shown}")


def _write_json(path: str | None, obj: dict) -> None:
    if not path:
        return
    from mrm_cosim.paths import atomic_write, dumps_strict

    out = Path(path)
    # strict JSON: a value that is not finite is written as null, never as a bare NaN
    atomic_write(out, dumps_strict({k: v for k, v in obj.items() if not k.startswith("_")}))
    print(f"wrote {out}")


def _findings(args: argparse.Namespace, data, arm, eff, **kw):
    """Compare once; the verdict, the JSON and the report all read the returned Findings."""
    from mrm_cosim.diagnosis.compare import analyse
    from mrm_cosim.diagnosis.verdict import Findings, fingerprint

    return Findings(source=args.data, fingerprint=fingerprint(args.data, arm, eff),
                    analysis=analyse(data, arm, eff), **kw)


def _render(args: argparse.Namespace, findings, data, result: dict, details: list[str]) -> None:
    """Print the verdict (then the details), write the JSON (the command's result with the
    verdict) and the report, all from ``findings``."""
    from dataclasses import asdict

    from mrm_cosim.diagnosis.verdict import verdict

    v = verdict(findings)
    for line in v.lines():
        print(line)
    if details:
        print("details:")
        for line in details:
            print("  " + line)
    _write_json(args.json, {**result, "verdict": asdict(v)})
    if getattr(args, "report", None):
        from mrm_cosim.diagnosis.report import write_report

        path = write_report(findings, args.report, data)
        print(f"wrote {path}")


def cmd_synth(args: argparse.Namespace) -> int:
    """Synthetic measurements with hidden effects."""
    from mrm_cosim.diagnosis.synth import synthesize, write_measurements
    from mrm_cosim.params import EFFECT_NAMES, ParameterError

    effects = [e for e in args.effect if e != "none"]
    for e in effects:
        if e not in EFFECT_NAMES:
            raise UserError(f"unknown effect {e!r}; known: none, {', '.join(EFFECT_NAMES)}")
    if not (args.amplitude > 0 and args.amplitude < 1e3):
        raise UserError(f"--amplitude must be in (0, 1000), got {args.amplitude}")
    if not (1.0 <= args.duration <= 3600.0):
        raise UserError(f"--duration must be within [1, 3600] s, got {args.duration}")
    if not (args.output.endswith(".csv") or args.output.endswith(".csv.gz")):
        raise UserError(f"-o {args.output}: the file name must end in .csv or .csv.gz")
    if not 0 <= args.seed <= SEED_MAX:
        raise UserError(f"--seed {args.seed}: must be an integer in [0, {SEED_MAX}]")
    arm = _arm_option(args)
    if arm is not None:  # the arm's h_s sets the samples: a file the tools read, in bounded work
        from mrm_cosim.measurements.io import MIN_PERIOD

        n_s = round(args.duration / arm.h_s) + 1
        if arm.h_s < MIN_PERIOD:
            raise UserError(f"arm file {args.arm}: h_s = {arm.h_s:g} s is under {MIN_PERIOD:g} "
                            "s, the shortest sample period of a measurement file")
        if arm.h_s > args.duration:
            raise UserError(f"--duration {args.duration:g} s is shorter than one sample of the "
                            f"arm's h_s = {arm.h_s:g} s")
        if n_s > SYNTH_MAX_SAMPLES:
            raise UserError(f"--duration {args.duration:g} s at the arm's h_s = {arm.h_s:g} s "
                            f"is {n_s:.3g} samples; at most {SYNTH_MAX_SAMPLES:.3g}")
    _out(args.output, "file", "-o", args.arm)
    from mrm_cosim.plant.model import DivergenceError

    try:
        data = synthesize(effects, amplitude=args.amplitude, seed=args.seed,
                          duration=args.duration, arm=arm)
    except (ParameterError, ValueError) as exc:
        raise UserError(str(exc)) from None
    except DivergenceError as exc:
        raise UserError(f"{_model_name(args)}: {exc}: its values cannot be simulated "
                        "(nothing written)") from None
    write_measurements(args.output, data, include_true=args.with_truth)
    print(f"wrote {args.output}: {args.duration:g} s, hidden effects: "
          f"{', '.join(effects) or 'none'} (amplitude {args.amplitude:g}, seed {args.seed})")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """How well the model fits, per signal, and where it fails."""
    from mrm_cosim.diagnosis.compare import summary_lines

    data, arm, eff = _load_data_and_model(args)
    f = _findings(args, data, arm, eff)
    _render(args, f, data, f.analysis.result, summary_lines(f.analysis.result))
    return 0


def _fleet_mode(args: argparse.Namespace) -> bool:
    """Several files (more than one argument, a folder, a glob) or a fleet option: one table
    for all of them (:func:`cmd_fleet`); else ``args.data`` becomes the one file."""
    from mrm_cosim.sweep.fleet import is_pattern

    fleet = (len(args.data) > 1 or any(is_pattern(d) for d in args.data)
             or args.out is not None or args.scheduler is not None
             or args.workers is not None or args.no_reports)
    if not fleet:
        args.data = args.data[0]
    return fleet


def cmd_fleet(args: argparse.Namespace) -> int:
    """``diagnose`` or ``improve`` of many files on the Dask engine: one table, a report each."""
    from mrm_cosim.params import ParameterError
    from mrm_cosim.sweep import TextProgress
    from mrm_cosim.sweep.fleet import fleet_files, fleet_outputs, run_fleet

    problems = []
    for opt, where in (("report", "OUT/reports/NAME/"), ("save_model", "OUT/models/NAME.toml")):
        if getattr(args, opt, None):
            problems.append(f"--{opt.replace('_', '-')} is for one file; with several, each "
                            f"file's goes to {where} (--out OUT)")
    _check_engine(args, problems)
    try:
        files = fleet_files(args.data)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    _one_model(args)
    if args.model:
        from mrm_cosim.diagnosis.inputs import load_model_or_reference

        try:
            load_model_or_reference(args.model)
        except ParameterError as exc:
            raise UserError(str(exc)) from None
    _arm_option(args)  # a bad arm file is refused before any task starts
    inputs = [*files, *([args.model] if args.model else []), args.arm]
    out = _out(args.out or "out/fleet", "folder", "--out", *inputs)
    outputs = fleet_outputs(files, out, args.command)
    for p in outputs:
        _out(p, "file", "--out", *inputs)
    if args.json:
        _out(args.json, "file", "--json", *inputs)
        j = Path(args.json).resolve()
        if any(j == p.resolve() for p in outputs):
            raise UserError(f"--json {args.json}: the fleet writes that file itself; name "
                            "another (the fleet's rows are in OUT/fleet.json too)")
    engine = args.scheduler or f"a local cluster of {args.workers or 'all local'} workers"
    print(f"{args.command}: {len(files)} files on {engine} -> {out}", flush=True)
    try:
        res = run_fleet([str(f) for f in files], out, command=args.command,
                        add=list(dict.fromkeys(getattr(args, "add", None) or [])),
                        model=args.model, arm=args.arm, scheduler=args.scheduler,
                        workers=args.workers,
                        reports=not args.no_reports, progress=TextProgress(len(files),
                                                                           unit="files"))
    except (ValueError, ParameterError) as exc:  # SweepError too: no scheduler answered
        raise UserError(str(exc)) from None
    for line in res.summary_lines():
        print(line)
    print(f"wrote {res.table}, {res.json}, {res.index}")
    if args.json:
        from mrm_cosim.paths import atomic_write

        atomic_write(args.json, res.json.read_text(encoding="utf-8"))
        print(f"wrote {args.json}")
    if res.interrupted:
        print("mrm-cosim: interrupted; the table holds the files done so far", file=sys.stderr)
        return 130
    if res.rows and res.failed == len(res.rows):
        # every file failed: a script must be able to tell that nothing worked
        done = "diagnosed" if args.command == "diagnose" else "fitted"
        print(f"mrm-cosim: no file could be {done}; the errors are in {res.table}",
              file=sys.stderr)
        return 1
    return 0


def cmd_diagnose(args: argparse.Namespace) -> int:
    """Where the model fails and which effect of the vocabulary is missing."""
    from mrm_cosim.diagnosis.diagnose import diagnose

    if _fleet_mode(args):
        return cmd_fleet(args)
    data, arm, eff = _load_data_and_model(args)
    res = diagnose(data, arm, eff)
    f = _findings(args, data, arm, eff, diagnosis=res)
    table = [f"{'effect':18s} {'score':>9s} {'explained':>9s}  note"]
    for c in res["candidates"]:
        note = "missing" if c.get("missing") else (c.get("note") or "")
        table.append(f"{c['effect']:18s} {c['score']:9.1f} {c['explained_fraction']:9.3f}  "
                     f"{note}")
    _render(args, f, data, res, table)
    return 0


def cmd_improve(args: argparse.Namespace) -> int:
    """Add effects, fit them on the first 70 %, report the held-out error."""
    from mrm_cosim.diagnosis.improve import fit_model, save_improved
    from mrm_cosim.params import EFFECT_NAMES, ParameterError

    for e in args.add:
        if e not in EFFECT_NAMES:
            raise UserError(f"--add {e}: unknown effect; known: {', '.join(EFFECT_NAMES)}")
    if _fleet_mode(args):
        return cmd_fleet(args)
    data, arm, eff = _load_data_and_model(args)
    try:
        imp = fit_model(data, list(dict.fromkeys(args.add)), arm, eff)
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    f = _findings(args, data, arm, eff, improvement=imp)
    if getattr(args, "report", None):
        # a diagnose run on the same file and model into the same report: show its diagnosis
        from mrm_cosim.diagnosis.report import earlier_diagnosis

        f.diagnosis = earlier_diagnosis(args.report, f.fingerprint)
        if f.diagnosis is not None:
            f.diagnosis_note = (f"diagnosis from the earlier `mrm-cosim diagnose` of "
                                f"{args.data} with this model ({args.report})")
    details = ["parameters: " + ", ".join(f"{k} = {v:.6g}" for k, v in imp.parameters.items())]
    _render(args, f, data, imp.to_dict(), details)
    if args.save_model:
        save_improved(args.save_model, imp, args.data, args.arm)
        print(f"wrote arm file {args.save_model} (use with --arm, or build --arm)"
              if args.arm is not None else
              f"wrote model {args.save_model} (use with --model, or as FMU parameters)")
    return 0


def cmd_figures(args: argparse.Namespace) -> int:
    """The paper's Figs. 1-8 from a recorded results.csv."""
    from mrm_cosim.results.figures import load_results_csv, paper_figures

    src = Path(args.results)
    if not src.is_file():
        raise UserError(f"{src}: no such results file")
    _out(args.out, "folder", "--out", src)
    try:
        res = load_results_csv(src)
        paths = paper_figures(res, args.out)
    except ValueError as exc:
        raise UserError(f"{src}: {exc}") from None
    print(f"wrote {len(paths)} figures to {args.out}")
    return 0


def _check_engine(args: argparse.Namespace, problems: list[str] | None = None) -> None:
    """Refuse bad ``--workers`` / ``--scheduler`` options (with ``problems`` found before)."""
    import re

    problems = list(problems or [])
    if args.workers is not None and args.workers < 1:
        problems.append(f"--workers {args.workers} must be >= 1")
    if args.workers is not None and args.scheduler:
        problems.append("--workers applies to the local cluster only, not with --scheduler")
    if args.scheduler and not re.match(r"^(tcp|tls|inproc|ucx)://[^/\s]+$|^[\w.-]+:\d+$",
                                       args.scheduler):
        problems.append(f"--scheduler {args.scheduler!r} is not an address like "
                        "tcp://HOST:8786")
    if problems:
        raise UserError("; ".join(problems))


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run a scenario once per sample of the varied parameters, on dask.distributed."""
    from mrm_cosim.cosim import ScenarioError
    from mrm_cosim.sweep import SpecError, SweepError, TextProgress, prepare_sweep
    from mrm_cosim.sweep.engine import load_sweep_file

    _check_engine(args)
    try:
        kw = load_sweep_file(args.sweep_file) if args.sweep_file else {}
        vary = kw.pop("vary", []) + args.vary
        for k in ("samples", "seed", "settle", "stop_time", "algorithm"):
            if getattr(args, k) is not None:
                kw[k] = getattr(args, k)
        sw = prepare_sweep(args.scenario, vary, out=args.out, fmu_dir=args.fmu_dir,
                           keep_runs=args.keep_runs, **kw)
    except (ScenarioError, SpecError, SweepError) as exc:
        raise UserError(str(exc)) from None
    n = len(sw.values)
    engine = args.scheduler or f"local cluster of {args.workers or 'all local'} worker processes"
    print(f"{sw.scenario.name}: {n} samples ({sw.manifest['combinations']} combinations x "
          f"{sw.manifest['samples']} draws, seed {sw.seed}) on {engine} -> {args.out}",
          flush=True)
    show = args.progress if args.progress is not None else True
    try:
        res = sw.run(scheduler=args.scheduler, workers=args.workers,
                     progress=TextProgress(n) if show else None, plots=not args.no_plots)
    except SweepError as exc:  # the engine cannot start (e.g. no scheduler at --scheduler)
        raise UserError(str(exc)) from None
    print(f"{res.ran} samples run, {res.reused} reused from {args.out}, {res.failed} without "
          f"a result -> {res.summary}" + (f", {len(res.plots)} plots" if res.plots else ""))
    ok = [r for r in res.rows if r["status"] == "ok"]
    if ok and sw.loops:
        inside = sum(bool(r.get("inside_bound")) for r in ok)
        track = sum(all((r.get(f"e_max_{lp.j}") or 0.0) <= 5e-4 for lp in sw.loops) for r in ok)
        print(f"of {len(ok)} runs: {inside} with peak |r| inside the bound (51), {track} with "
              "max |q - q_d| <= 5e-4 rad on every joint")
    if res.interrupted:
        print(f"mrm-cosim: interrupted; rerun the same command to resume from {args.out}",
              file=sys.stderr)
        return 130
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse's parser with the project's one-line refusal (README, "Bad input"): a wrong type
    or a missing option is one stderr line and exit 2, not the usage block and then the line."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="mrm-cosim", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build the project's four FMUs")
    b.add_argument("--out", default="build/fmus", help="folder for the FMUs (default build/fmus)")
    b.add_argument("--arm", default=None, metavar="ARM.toml",
                   help="arm file (docs/arm_file.md): the plant FMU is that N-joint arm, its "
                   "defaults the file's, and the trajectory generator has N joints (default: "
                   "the 2-DOF reference arm of docs/model.md)")
    b.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs: 2 (default, pythonfmu) or 3 (pythonfmu3, "
                        "docs/fmi_versions.md)")
    b.set_defaults(func=cmd_build)
    sc = sub.add_parser("scenario", help="write the paper's closed loop for an arm file as a "
                        "scenario (one estimator and controller per joint)")
    sc.add_argument("--arm", required=True, metavar="ARM.toml",
                    help="arm file (docs/arm_file.md)")
    sc.add_argument("-o", "--output", required=True, metavar="SCEN.toml",
                    help="scenario file to write")
    sc.add_argument("--fmu-dir", default="build/fmus",
                    help="folder of the FMUs built with `mrm-cosim build --arm ARM.toml --out "
                         "DIR` (default build/fmus); the scenario names them relative to itself")
    sc.add_argument("--stop-time", type=float, default=None, help="stop time (s, default 80)")
    sc.add_argument("--step", type=float, default=None,
                    help="communication step (s, default the arm's h_s)")
    sc.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default=None,
                    help="stepping order (default gauss-seidel: no co-simulation loop delay; "
                         "jacobi is scenarios/paper_2dof.toml's)")
    sc.add_argument("--amplitude", type=float, default=None,
                    help="every joint's reference sinusoid, rad (default 0.5, the paper's)")
    sc.add_argument("--frequency", type=float, default=None,
                    help="its frequency, Hz (default 0.5)")
    sc.add_argument("--name", default=None, help="scenario name (default: the file's stem)")
    sc.set_defaults(func=cmd_scenario)
    r = sub.add_parser("replay", help="drive the model open loop with a file's tau_cmd")
    r.add_argument("data", help="measurement file (.csv or .csv.gz, docs/measurements.md)")
    r.add_argument("--stop-time", type=float, default=None, help="seconds to replay (default: all)")
    r.add_argument("--out", default="out/replay", help="output folder (default out/replay)")
    r.add_argument("--arm", default=None, metavar="ARM.toml", help=_ARM_HELP)
    r.set_defaults(func=cmd_replay)
    x = sub.add_parser("run", help="run a co-simulation scenario (.toml or .ssp)")
    x.add_argument("scenario", help="scenario file (scenarios/*.toml) or an SSP archive")
    x.add_argument("--out", default=None, help="output folder (default out/<scenario name>)")
    x.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default=None,
                   help="stepping order (default: the scenario's)")
    x.add_argument("--stop-time", type=float, default=None, help="stop time (s)")
    x.add_argument("--engine", choices=["compiled", "python"], default="compiled",
                   help="stepping loop: compiled (numba, default) or python (ctypes); the "
                        "results are identical")
    x.add_argument("--fmu-dir", default=None,
                   help="folder with the project's FMUs (instead of the scenario's paths)")
    x.add_argument("--build", action="store_true",
                   help="build the project's FMUs the scenario needs if they are missing")
    x.add_argument("--no-plots", action="store_true", help="write results.csv only")
    x.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: on a terminal for long runs)")
    x.set_defaults(func=cmd_run)
    e = sub.add_parser("export-ssp", help="write a scenario as an SSP 1.0 archive")
    e.add_argument("scenario", help="scenario file (scenarios/*.toml)")
    e.add_argument("-o", "--output", required=True, help="archive to write (FILE.ssp)")
    e.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default=None,
                   help="recorded in the archive's annotation (default: the scenario's)")
    e.add_argument("--stop-time", type=float, default=None, help="stop time (s)")
    e.add_argument("--libcosim", action="store_true",
                   help="leave out the system's output connectors, which libcosim refuses")
    e.add_argument("--fmu-dir", default=None,
                   help="folder with the project's FMUs (instead of the scenario's paths)")
    e.add_argument("--build", action="store_true",
                   help="build the project's FMUs the scenario needs if they are missing")
    e.set_defaults(func=cmd_export_ssp)
    ec = sub.add_parser("export-container",
                        help="write a scenario as one container FMU (docs/fmi_tools.md)")
    ec.add_argument("scenario", help="scenario file (scenarios/*.toml)")
    ec.add_argument("-o", "--output", required=True, help="FMU to write (FILE.fmu)")
    ec.add_argument("--tool", choices=["fmpy", "fmu-manipulation-toolbox"], default="fmpy",
                    help="container maker: fmpy's container_fmu (Jacobi only) or "
                         "fmu-manipulation-toolbox's fmucontainer (Jacobi or Gauss-Seidel)")
    ec.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default=None,
                    help="stepping order (default: the scenario's)")
    ec.add_argument("--stop-time", type=float, default=None,
                    help="the container's default stop time (s)")
    ec.add_argument("--fmu-dir", default=None,
                    help="folder with the project's FMUs (instead of the scenario's paths)")
    ec.add_argument("--build", action="store_true",
                    help="build the project's FMUs the scenario needs if they are missing")
    ec.set_defaults(func=cmd_export_container)
    sw = sub.add_parser("sweep", help="run a scenario over sampled parameters (Dask)")
    sw.add_argument("scenario", help="scenario file (scenarios/*.toml)")
    sw.add_argument("--vary", action="append", default=[], metavar="INST.PARAM=DIST",
                    help="parameter(s) and distribution: uniform(a,b), normal(mu,sigma), "
                         "randint(a,b), lhs(a,b), list(v,...), grid(a,b,n); '=*DIST' scales the "
                         "scenario's value; 'a.p,b.q=DIST' gives both one value (repeat)")
    sw.add_argument("--samples", type=int, default=None,
                    help="random draws (default 16; each runs with every list/grid "
                         "combination)")
    sw.add_argument("--seed", type=int, default=None, help="seed of the draws (default 0)")
    sw.add_argument("--sweep-file", default=None, metavar="FILE",
                    help="TOML [sweep] table: vary, samples, seed, settle, stop_time, "
                         "algorithm (the options given here override it; --vary adds)")
    sw.add_argument("--out", required=True, help="output folder (rerun the same to resume)")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="existing Dask scheduler, e.g. tcp://HOST:8786 (default: a local "
                         "cluster)")
    sw.add_argument("--workers", type=int, default=None,
                    help="worker processes of the local cluster (default: the local cores)")
    sw.add_argument("--settle", type=float, default=None,
                    help="start-up left out of the metrics, s (default min(2, half the run))")
    sw.add_argument("--stop-time", type=float, default=None, help="stop time (s)")
    sw.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default=None,
                    help="stepping order (default: the scenario's)")
    sw.add_argument("--fmu-dir", default=None,
                    help="folder with the project's FMUs (instead of the scenario's paths)")
    sw.add_argument("--keep-runs", action="store_true",
                    help="also write every sample's recorded run to OUT/runs/NNNNNN.csv")
    sw.add_argument("--no-plots", action="store_true", help="write summary.csv only")
    sw.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                    help="progress bar and ETA on stderr (default on)")
    sw.set_defaults(func=cmd_sweep)
    fg = sub.add_parser("figures", help="the paper's Figs. 1-8 from a results.csv")
    fg.add_argument("results", help="results.csv written by mrm-cosim run (paper scenario)")
    fg.add_argument("--out", default="out/figures", help="output folder (default out/figures)")
    fg.set_defaults(func=cmd_figures)
    sy = sub.add_parser("synth", help="write a synthetic measurement file")
    sy.add_argument("--effect", action="append", default=[],
                    help="hidden effect, a name of docs/measurements.md section 4 (repeat for "
                         "several; default none)")
    sy.add_argument("--amplitude", type=float, default=1.0,
                    help="relative level: 0.5 small, 1 medium (default), 2 large")
    sy.add_argument("--seed", type=int, default=0, help="noise and trajectory seed")
    sy.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    sy.add_argument("--with-truth", action="store_true",
                    help="also write the true q_i, theta_i, tau_f_i columns")
    sy.add_argument("-o", "--output", required=True, help="file to write (.csv or .csv.gz)")
    sy.add_argument("--arm", default=None, metavar="ARM.toml", help=_ARM_HELP)
    sy.set_defaults(func=cmd_synth)
    for name, func, hlp in (("compare", cmd_compare, "how well the model fits a measurement file, "
                             "and where it fails"),
                            ("diagnose", cmd_diagnose, "name the missing effects, or none"),
                            ("improve", cmd_improve, "add effects, fit them, show the held-out "
                             "error")):
        d = sub.add_parser(name, help=hlp)
        if name == "compare":
            d.add_argument("data", help="measurement file (.csv or .csv.gz, "
                           "docs/measurements.md)")
        else:
            d.add_argument("data", nargs="+", metavar="DATA",
                           help="measurement file (.csv or .csv.gz, docs/measurements.md); "
                                "several files, folders or quoted globs: a fleet, one table "
                                "for all (OUT/fleet.csv, OUT/index.html), a report each")
            d.add_argument("--out", default=None, metavar="OUT",
                           help="fleet: output folder (default out/fleet)")
            d.add_argument("--scheduler", default=None, metavar="ADDRESS",
                           help="fleet: an existing Dask scheduler (tcp://HOST:8786)")
            d.add_argument("--workers", type=int, default=None,
                           help="fleet: worker processes of the local cluster (default: cores)")
            d.add_argument("--no-reports", action="store_true",
                           help="fleet: only the table, no report per file")
        d.add_argument("--model", default=None, help="model file of your arm (TOML; default: "
                       "the reference arm)")
        d.add_argument("--arm", default=None, metavar="ARM.toml",
                       help=_ARM_HELP + "; the model is the arm file, with its joints' effects")
        d.add_argument("--json", default=None, help="write the result as JSON to this file")
        d.add_argument("--report", default=None, metavar="DIR",
                       help="write the verdict and its pictures as one HTML file, "
                            "DIR/index.html")
        if name == "improve":
            d.add_argument("--add", action="append", required=True, metavar="EFFECT",
                           help="effect to add (repeat for several)")
            d.add_argument("--save-model", default=None, help="write the improved model "
                           "file (TOML) here; with --arm an arm file: the given arm with the "
                           "fitted fields set in its joints")
        d.set_defaults(func=func)
    return ap


#: the options (argparse dests) of every command that name a file or a folder, read or written
_PATH_OPTIONS = frozenset({"out", "output", "arm", "fmu_dir", "model", "json", "report",
                           "save_model", "sweep_file", "data", "scenario", "results"})


def _refuse_empty_paths(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """An empty path (``--json ""``) is refused by the option's name: the commands test an
    optional output with ``if args.json``, so an empty one was silently skipped (exit 0,
    nothing written), and an empty input is the current folder to ``Path``."""
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    for act in sub.choices[args.command]._actions:
        if act.dest not in _PATH_OPTIONS:
            continue
        v = getattr(args, act.dest, None)
        if any(isinstance(x, str) and x == "" for x in (v if isinstance(v, list) else [v])):
            name = act.option_strings[0] if act.option_strings else (act.metavar or act.dest)
            raise UserError(f"{name}: empty path; give a file or folder name")


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        _refuse_empty_paths(ap, args)
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"mrm-cosim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mrm-cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
