"""Fleets: ``diagnose`` or ``improve`` over many measurement files, on the sweeps' Dask engine.

:func:`fleet_files` expands folders and globs into measurement files (``.csv``, ``.csv.gz``);
:func:`run_fleet` runs one task per file (:func:`diagnose_file` or :func:`improve_file`) and
writes, in the output folder:

* ``fleet.csv``: a row per file, in file order (columns :data:`DIAGNOSE_COLUMNS` or
  :data:`IMPROVE_COLUMNS`), and the same rows as strict JSON in ``fleet.json``;
* ``index.html``: that table, each file linked to its report;
* per file, ``reports/<name>/`` with the report (``index.html``) and the command's JSON
  (``diagnosis.json`` or ``improve.json``), and for ``improve`` the fitted model file
  ``models/<name>.toml`` (``--model`` of the other commands takes it).

A file that cannot be read, diagnosed or fitted is a row with its error (``status`` ``failed``;
``lost`` if the engine gave up on the task); the others go on. The model is the 2-DOF model
file (``model``) or an N-joint arm file (``arm``, docs/arm_file.md: every file must have its
joints, and ``improve`` writes each file's fitted model as an arm file); it is checked once,
before any task starts.
"""

from __future__ import annotations

import csv
import glob
import html
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SUFFIXES = (".csv", ".csv.gz")
_COMMON = ("report", "task_time", "worker", "error")
#: columns of ``fleet.csv`` for ``diagnose``
DIAGNOSE_COLUMNS = ("file", "status", "missing_effects", "explained_fraction") + _COMMON
#: columns of ``fleet.csv`` for ``improve``
IMPROVE_COLUMNS = ("file", "status", "effects", "error_before", "error_after", "reduction",
                   "parameters", "model") + _COMMON
COLUMNS = DIAGNOSE_COLUMNS  # the former name


def fleet_files(patterns: Sequence[str]) -> list[Path]:
    """The measurement files named by folders (their ``*.csv``, ``*.csv.gz``), globs or paths,
    sorted, each once (also when named twice in different ways).

    Raises
    ------
    ValueError
        Naming every pattern that matches no measurement file.
    """
    out: list[Path] = []
    seen: set[Path] = set()
    empty = []
    for pat in patterns:
        p = Path(pat)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.name.endswith(SUFFIXES) and f.is_file())
        elif p.is_file():
            found = [p] if p.name.endswith(SUFFIXES) else []
        else:
            found = sorted(Path(f) for f in glob.glob(pat) if f.endswith(SUFFIXES)
                           and Path(f).is_file())
        if not found:
            empty.append(pat)
        for f in found:  # one task per file, however it is named
            if f.resolve() not in seen:
                seen.add(f.resolve())
                out.append(f)
    if empty:
        raise ValueError("no measurement files (.csv, .csv.gz) in: " + ", ".join(empty))
    return out


def is_pattern(arg: str) -> bool:
    """True if ``arg`` names several files: a folder, or a glob that is not an existing file."""
    p = Path(arg)
    return p.is_dir() or (not p.exists() and glob.has_magic(arg))


def _report_names(files: Sequence[Path]) -> list[str]:
    """The name of each file's report folder and model file (unique within the fleet)."""
    taken: set[str] = set()
    return [_report_name(f, taken) for f in files]


def fleet_outputs(files: Sequence[Path], out: str | Path, command: str) -> list[Path]:
    """The files :func:`run_fleet` writes in ``out`` besides the report folders: the table,
    its JSON and page, and for ``improve`` each file's model (to check them before the run)."""
    out = Path(out)
    paths = [out / "fleet.csv", out / "fleet.json", out / "index.html"]
    if command == "improve":
        paths += [out / "models" / f"{n}.toml" for n in _report_names(files)]
    return paths


def _report_name(path: Path, taken: set[str]) -> str:
    stem = path.name.removesuffix(".gz").removesuffix(".csv")
    name, k = stem, 2
    while name in taken:
        name, k = f"{stem}_{k}", k + 1
    taken.add(name)
    return name


def _task(path: str, model: str | None, columns: Sequence[str],
          work: Callable[..., None], arm: str | None = None) -> dict[str, Any]:
    """A fleet row: load the file and the model (the model file ``model``, or the arm file
    ``arm``), run ``work(row, data, arm, effects)``; any failure becomes the row's error (a bad
    file must not stop the fleet)."""
    from mrm_cosim.diagnosis.inputs import load_case
    from mrm_cosim.sweep.engine import _worker_name

    t0 = time.perf_counter()
    row: dict[str, Any] = {c: "" for c in columns}
    row.update(file=path, status="failed", worker=_worker_name())
    try:
        if arm is not None:
            from mrm_cosim.arm import load_arm

            work(row, *load_case(path, arm=load_arm(arm)))
        else:
            work(row, *load_case(path, model))
        row["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a bad file is its row's error
        row["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        row["task_time"] = time.perf_counter() - t0
    return row


def _report(row: dict[str, Any], folder: str, name: str, result: dict, path: str, data, arm,
            eff, **findings: Any) -> None:
    """The command's JSON and the report of one file, as the single-file command writes them."""
    from mrm_cosim.diagnosis.compare import analyse
    from mrm_cosim.diagnosis.report import write_report
    from mrm_cosim.diagnosis.verdict import Findings, fingerprint

    d = Path(folder)
    _write_json(d / name, result)
    f = Findings(source=path, fingerprint=fingerprint(path, arm, eff),
                 analysis=analyse(data, arm, eff), **findings)
    row["report"] = str(write_report(f, d, data))


def _write_json(path: Path, obj: dict) -> None:
    from mrm_cosim.paths import atomic_write, dumps_strict

    atomic_write(path, dumps_strict({k: v for k, v in obj.items() if not k.startswith("_")}))


def diagnose_file(path: str, report_dir: str | None, model: str | None = None,
                  arm: str | None = None) -> dict[str, Any]:
    """``mrm-cosim diagnose`` of one file (on a worker); never raises for a bad file.

    Parameters
    ----------
    path
        Measurement file.
    report_dir
        Folder for ``diagnosis.json`` and the report (None: neither).
    model
        Model file, or None for the reference arm.
    arm
        Arm file (docs/arm_file.md), the model instead of ``model``.

    Returns
    -------
    dict
        A row of the fleet table (:data:`DIAGNOSE_COLUMNS`).
    """
    def work(row: dict[str, Any], data, arm, eff) -> None:
        from mrm_cosim.diagnosis.diagnose import diagnose

        res = diagnose(data, arm, eff)
        row["missing_effects"] = "+".join(res["missing_effects"])
        row["explained_fraction"] = float(res["fit"]["explained_by_missing_effects"])
        if report_dir:
            # the report `mrm-cosim diagnose --report` writes, from the results computed once
            _report(row, report_dir, "diagnosis.json", res, path, data, arm, eff,
                    diagnosis=res)

    return _task(path, model, DIAGNOSE_COLUMNS, work, arm)


def improve_file(path: str, report_dir: str | None, model_out: str, add: Sequence[str],
                 model: str | None = None, arm: str | None = None) -> dict[str, Any]:
    """``mrm-cosim improve --add ... --save-model`` of one file (on a worker); never raises
    for a bad file.

    Parameters
    ----------
    path
        Measurement file.
    report_dir
        Folder for ``improve.json`` and the report (None: neither).
    model_out
        Where the fitted model file is written (an arm file with ``arm``).
    add
        Effects to add and fit (names of :data:`mrm_cosim.params.EFFECT_NAMES`).
    model
        Model file to start from, or None for the reference arm.
    arm
        Arm file to start from (docs/arm_file.md), instead of ``model``.

    Returns
    -------
    dict
        A row of the fleet table (:data:`IMPROVE_COLUMNS`); ``parameters`` as ``name=value``
        joined by ``;``.
    """
    def work(row: dict[str, Any], data, model_arm, eff) -> None:
        from mrm_cosim.diagnosis.improve import fit_model, save_improved

        imp = fit_model(data, list(add), model_arm, eff)
        row.update(effects="+".join(imp.effects), error_before=imp.error_before,
                   error_after=imp.error_after, reduction=imp.reduction,
                   parameters=";".join(f"{k}={v:.6g}" for k, v in imp.parameters.items()))
        row["model"] = str(save_improved(model_out, imp, path, arm))
        if report_dir:
            _report(row, report_dir, "improve.json", imp.to_dict(), path, data, model_arm, eff,
                    improvement=imp)

    return _task(path, model, IMPROVE_COLUMNS, work, arm)


@dataclass
class FleetResult:
    """What :func:`run_fleet` wrote."""

    command: str
    rows: list[dict[str, Any]]
    table: Path  # fleet.csv
    json: Path  # fleet.json
    index: Path  # index.html
    interrupted: bool = False  # Ctrl-C: the files not done are rows with status "interrupted"

    @property
    def failed(self) -> int:
        return sum(r["status"] not in ("ok", "interrupted") for r in self.rows)

    def summary_lines(self) -> list[str]:
        """A few lines for a terminal: files, failures, and what was found."""
        ok = [r for r in self.rows if r["status"] == "ok"]
        lines = [f"{len(self.rows)} files, {len(ok)} done, {self.failed} failed"
                 + (f", {len(self.rows) - len(ok) - self.failed} not run (interrupted)"
                    if self.interrupted else "")]
        if self.command == "diagnose":
            counts: dict[str, int] = {}
            for r in ok:
                for e in (r["missing_effects"].split("+") if r["missing_effects"] else
                          ["none"]):
                    counts[e] = counts.get(e, 0) + 1
            if counts:
                lines.append("missing effects: " + ", ".join(
                    f"{e} in {n}" for e, n in sorted(counts.items(), key=lambda kv: -kv[1])))
        elif ok:
            red = sorted(float(r["reduction"]) for r in ok)
            lines.append(f"held-out error reduced by {red[len(red) // 2]:.1%} (median), "
                         f"{red[0]:.1%} to {red[-1]:.1%}")
        for r in self.rows:
            if r["status"] not in ("ok", "interrupted"):
                lines.append(f"failed: {r['file']}: {r['error']}")
        return lines


def run_fleet(patterns: Sequence[str], out: str | Path, *, command: str = "diagnose",
              add: Sequence[str] = (), model: str | Path | None = None,
              arm: str | Path | None = None, client=None,
              scheduler: str | None = None, workers: int | None = None, reports: bool = True,
              progress: Callable[[int, int], None] | None = None) -> FleetResult:
    """Run ``diagnose`` or ``improve`` on every file of ``patterns`` on Dask.

    Parameters
    ----------
    patterns
        Folders, globs or files (:func:`fleet_files`).
    out
        Output folder (see the module's docstring for what goes in it).
    command
        ``"diagnose"`` or ``"improve"``.
    add
        ``improve``: the effects to add and fit.
    model
        Model file every file is compared with (None: the reference arm).
    arm
        Arm file every file is compared with instead (docs/arm_file.md; not with ``model``).
    client, scheduler, workers
        As :meth:`mrm_cosim.sweep.engine.Sweep.run`.
    reports
        Write each file's JSON and report under ``out/reports/``. The folders must be
        reachable from the workers (a local cluster, or a shared file system).
    progress
        Called as ``progress(done, failed)``.

    Raises
    ------
    ValueError
        Unknown command, no effect to add for ``improve``, an unknown effect, both ``model``
        and ``arm``, or a pattern with no measurement file.
    mrm_cosim.params.ParameterError
        The model or arm file is bad (checked before any task starts).
    """
    from distributed import as_completed

    from mrm_cosim.diagnosis.inputs import load_model_or_reference
    from mrm_cosim.params import EFFECT_NAMES
    from mrm_cosim.sweep.engine import open_client

    if command not in ("diagnose", "improve"):
        raise ValueError(f"unknown fleet command {command!r}; known: diagnose, improve")
    if command == "improve":
        bad = [e for e in add if e not in EFFECT_NAMES]
        if bad or not add:
            raise ValueError(f"improve: unknown effect(s) {', '.join(bad)}" if bad else
                             "improve: name at least one effect to add")
    if model is not None and arm is not None:
        raise ValueError("a model file and an arm file both give the model; give one")
    files = fleet_files(patterns)
    model = str(Path(model).resolve()) if model is not None else None
    load_model_or_reference(model)
    if arm is not None:
        from mrm_cosim.arm import load_arm

        arm = str(Path(arm).resolve())
        load_arm(arm)
    out = Path(out)
    jobs = []
    for f, name in zip(files, _report_names(files), strict=True):
        rep = str((out / "reports" / name).resolve()) if reports else None
        if command == "diagnose":
            jobs.append((str(f.resolve()), (diagnose_file, rep, model, arm)))
        else:
            mod = str((out / "models" / f"{name}.toml").resolve())
            jobs.append((str(f.resolve()), (improve_file, rep, mod, tuple(add), model, arm)))
    own = client is None
    cluster = None
    if own:
        client, cluster = open_client(scheduler, workers)
    out.mkdir(parents=True, exist_ok=True)  # after the engine answered: nothing left if not
    rows: dict[str, dict[str, Any]] = {}
    failed = 0
    if progress:
        progress(0, 0)  # the clock of the ETA starts here
    interrupted = False
    futs: dict = {}
    try:
        futs = {client.submit(task[0], p, *task[1:], pure=False): p for p, task in jobs}
        for fut in as_completed(list(futs)):
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - the engine gave up on this task
                row = {"file": futs[fut], "status": "lost",
                       "error": f"{type(exc).__name__}: {exc}", "worker": "",
                       "task_time": math.nan}
            rows[futs[fut]] = row
            failed += row["status"] != "ok"
            if progress:
                progress(len(rows), failed)
    except KeyboardInterrupt:  # the table of the files done so far is still written
        interrupted = True
        client.cancel(list(futs))
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    columns = DIAGNOSE_COLUMNS if command == "diagnose" else IMPROVE_COLUMNS
    not_run = {"status": "interrupted", "error": "not run: the fleet was interrupted"}
    ordered = [{c: rows.get(p, {"file": p, **not_run}).get(c, "") for c in columns}
               for p, _ in jobs]
    table = _write_table(out / "fleet.csv", ordered, columns)
    js = out / "fleet.json"
    _write_json(js, {"command": command, "model": model, "arm": arm, "effects": list(add),
                     "rows": ordered})
    index = _write_index(out / "index.html", command, ordered, columns, out)
    return FleetResult(command, ordered, table, js, index, interrupted)


def diagnose_fleet(patterns: Sequence[str], out: str | Path, **kw: Any) -> list[dict[str, Any]]:
    """:func:`run_fleet` of ``diagnose``; returns its rows."""
    return run_fleet(patterns, out, command="diagnose", **kw).rows


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def _write_table(path: Path, rows: list[dict[str, Any]], columns: Sequence[str]) -> Path:
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in columns])
    tmp.replace(path)
    return path


def _write_index(path: Path, command: str, rows: list[dict[str, Any]],
                 columns: Sequence[str], out: Path) -> Path:
    """The fleet table as one HTML page; each file links to its report."""
    from mrm_cosim.paths import atomic_write

    shown = [c for c in columns if c not in ("report", "worker", "task_time")]

    def cell(r: dict[str, Any], c: str) -> str:
        v = r.get(c)
        if c == "file":
            text = html.escape(Path(str(v)).name)
            if r.get("report"):
                rel = os.path.relpath(str(r["report"]), out.resolve())
                return f'<a href="{html.escape(rel)}">{text}</a>'
            return text
        if isinstance(v, float):
            if not math.isfinite(v):
                return ""
            return f"{v:.1%}" if c in ("explained_fraction", "reduction") else f"{v:.4g}"
        return html.escape(str(v or "")).replace("+", "+<wbr>").replace(";", ";<wbr>")

    body = "\n".join(
        "<tr" + (' class="bad"' if r["status"] != "ok" else "") + ">"
        + "".join(f"<td>{cell(r, c)}</td>" for c in shown) + "</tr>" for r in rows)
    head = "".join(f"<th>{html.escape(c.replace('_', ' '))}</th>" for c in shown)
    n_bad = sum(r["status"] != "ok" for r in rows)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>mrm-cosim {command}: fleet</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:left;vertical-align:top}}
tr.bad td{{background:#fde8e8}}</style></head><body>
<h1>mrm-cosim {command}: {len(rows)} files, {n_bad} failed</h1>
<p>The same rows are in <a href="fleet.csv">fleet.csv</a> and <a href="fleet.json">fleet.json</a>.
Each file's name links to its report.</p>
<table><thead><tr>{head}</tr></thead><tbody>
{body}
</tbody></table></body></html>
"""
    atomic_write(path, page)
    return path
