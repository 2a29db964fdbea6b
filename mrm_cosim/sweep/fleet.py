"""Fleets: ``diagnose`` over many measurement files on the same Dask engine as the sweeps.

:func:`fleet_files` expands folders and globs into measurement files (``.csv``, ``.csv.gz``);
:func:`diagnose_fleet` runs :func:`mrm_cosim.diagnosis.diagnose.diagnose` on each one, one Dask
task per file, and writes ``out/fleet.csv`` (a row per file: ``file``, ``status``,
``missing_effects`` separated by ``+``, ``explained_fraction`` (the fraction of the residual the
missing effects explain, ``fit.explained_by_missing_effects``), ``report`` (the file's report
folder, with ``index.html``), ``task_time``, ``worker``, ``error``) and per file
``out/reports/<name>/diagnosis.json`` plus its report pictures. A file that cannot be read or
diagnosed is a row with its error; the others go on.
"""

from __future__ import annotations

import csv
import glob
import math
import time
from pathlib import Path
from typing import Any

SUFFIXES = (".csv", ".csv.gz")
COLUMNS = ("file", "status", "missing_effects", "explained_fraction", "report", "task_time",
           "worker", "error")


def fleet_files(patterns: list[str]) -> list[Path]:
    """The measurement files named by folders (their ``*.csv``, ``*.csv.gz``), globs or paths,
    sorted, without duplicates.

    Raises
    ------
    ValueError
        Naming every pattern that matches no measurement file.
    """
    out: list[Path] = []
    empty = []
    for pat in patterns:
        p = Path(pat)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.name.endswith(SUFFIXES))
        else:
            found = sorted(Path(f) for f in glob.glob(pat) if f.endswith(SUFFIXES))
        if not found:
            empty.append(pat)
        out += [f for f in found if f not in out]
    if empty:
        raise ValueError("no measurement files (.csv, .csv.gz) in: " + ", ".join(empty))
    return out


def _report_name(path: Path, taken: set[str]) -> str:
    stem = path.name.removesuffix(".gz").removesuffix(".csv")
    name, k = stem, 2
    while name in taken:
        name, k = f"{stem}_{k}", k + 1
    taken.add(name)
    return name


def diagnose_file(path: str, report_dir: str | None) -> dict[str, Any]:
    """Diagnose one file (on a worker); never raises for a bad file.

    Parameters
    ----------
    path
        Measurement file.
    report_dir
        Folder for ``diagnosis.json`` and the report pictures (None: neither).

    Returns
    -------
    dict
        A row of the fleet table (:data:`COLUMNS`).
    """
    import json

    from mrm_cosim.sweep.engine import _strict, _worker_name

    t0 = time.perf_counter()
    row: dict[str, Any] = {"file": path, "status": "failed", "missing_effects": "",
                           "explained_fraction": math.nan, "report": "", "error": "",
                           "worker": _worker_name()}
    try:
        from mrm_cosim.diagnosis.diagnose import diagnose
        from mrm_cosim.measurements import load_measurements
        from mrm_cosim.params import ArmParams

        data = load_measurements(path)
        h = float(data["time"][1] - data["time"][0])
        arm = ArmParams(h_s=h) if abs(h - ArmParams().h_s) > 1e-12 else ArmParams()
        res = diagnose(data, arm)
        row["missing_effects"] = "+".join(res["missing_effects"])
        row["explained_fraction"] = float(res["fit"]["explained_by_missing_effects"])
        if report_dir:
            d = Path(report_dir)
            d.mkdir(parents=True, exist_ok=True)
            (d / "diagnosis.json").write_text(json.dumps(
                _strict({k: v for k, v in res.items() if not k.startswith("_")}),
                indent=1, allow_nan=False, default=float) + "\n")
            from mrm_cosim.diagnosis.compare import analyse
            from mrm_cosim.diagnosis.report import write_report
            from mrm_cosim.diagnosis.verdict import Findings, fingerprint
            from mrm_cosim.params import Effects

            # the same report `mrm-cosim diagnose --report` writes, from results computed once
            findings = Findings(source=path, fingerprint=fingerprint(path, arm, Effects()),
                                analysis=analyse(data, arm, Effects()), diagnosis=res)
            row["report"] = str(write_report(findings, d, data))
        row["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a bad file is its row's error
        row["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        row["task_time"] = time.perf_counter() - t0
    return row


def diagnose_fleet(patterns: list[str], out: str | Path, *, client=None,
                   scheduler: str | None = None, workers: int | None = None,
                   reports: bool = True, progress=None) -> list[dict[str, Any]]:
    """Diagnose every file of ``patterns`` on Dask; write ``out/fleet.csv``.

    Parameters
    ----------
    patterns
        Folders, globs or files (:func:`fleet_files`).
    out
        Output folder.
    client, scheduler, workers
        As :meth:`mrm_cosim.sweep.engine.Sweep.run`.
    reports
        Write each file's ``diagnosis.json`` and report under ``out/reports/``. The folders
        must be reachable from the workers (a local cluster, or a shared file system).
    progress
        Called as ``progress(done, failed)``.

    Returns
    -------
    list of dict
        The rows, in file order.
    """
    from distributed import as_completed

    from mrm_cosim.sweep.engine import open_client

    files = fleet_files(patterns)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    taken: set[str] = set()
    jobs = [(str(f.resolve()), str((out / "reports" / _report_name(f, taken)).resolve())
             if reports else None) for f in files]
    own = client is None
    cluster = None
    if own:
        client, cluster = open_client(scheduler, workers)
    rows: dict[str, dict[str, Any]] = {}
    failed = 0
    try:
        futs = {client.submit(diagnose_file, p, r, pure=False): p for p, r in jobs}
        for fut in as_completed(list(futs)):
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - the engine gave up on this task
                row = {"file": futs[fut], "status": "lost", "error": f"{type(exc).__name__}: "
                       f"{exc}", "worker": "", "task_time": math.nan}
            rows[futs[fut]] = row
            failed += row["status"] != "ok"
            if progress:
                progress(len(rows), failed)
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    ordered = [rows[p] for p, _ in jobs]
    path = out / "fleet.csv"
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in ordered:
            w.writerow([_cell(r.get(c)) for c in COLUMNS])
    tmp.replace(path)
    return ordered


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)
