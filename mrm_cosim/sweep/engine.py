"""Running a sweep on dask.distributed: one task per sample, rows as they finish, resumable.

:func:`prepare_sweep` loads the scenario and checks every ``--vary`` specification before
anything starts (raising :class:`~mrm_cosim.sweep.spec.SpecError` or
:class:`~mrm_cosim.cosim.ScenarioError` listing every problem); :meth:`Sweep.run` then runs the
samples that are not finished yet:

* Engine: a ``dask.distributed.LocalCluster`` of worker **processes** (``processes=True``,
  ``threads_per_worker=1``: pythonfmu keeps per-process state, so no two FMU instances of two
  samples share a process at the same time), or an existing cluster (``scheduler="tcp://..."``)
  started with ``dask scheduler`` and ``dask worker``. The FMU files are sent to the workers by
  the client (``Client.scatter``, broadcast) and cached per worker process; the workers need a
  Python with ``mrm_cosim`` importable (``pip install`` of this project, or ``PYTHONPATH`` of a
  checkout), nothing else.
* Faults: a sample whose run fails (an FMU error, divergence, a drawn value outside its range)
  is a row with ``status = failed`` and its ``error``; the sweep goes on. A worker process that
  dies has its tasks rescheduled by Dask (the nanny restarts the process). A task that Dask
  gives up on (``KilledWorker``, lost data) is a row with ``status = lost``.
* Storage in ``out``: ``sweep.json`` (what the sweep is), ``samples/NNNNNN.json`` (one strict
  JSON file per finished sample, written when it finishes), ``summary.csv`` (every sample of
  the plan that has a row, by index), ``runs/NNNNNN.csv`` (the recorded run of a sample, with
  ``keep_runs``). Running again with the same ``out`` skips the samples that have an ``ok`` or
  ``failed`` row with the same values; ``lost`` ones run again. A folder holding another sweep
  (other scenario file, specifications, seed, start-up, stop time or algorithm) is refused.
* Determinism: a sample's values come from its index and the seed (:func:`plan`), the runs are
  deterministic, so every column but ``wall_time``, ``task_time`` and ``worker`` is the same
  whatever the number of workers or the order of completion.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrm_cosim.sweep import metrics as _metrics
from mrm_cosim.sweep.spec import SpecError, VarySpec, check_value, n_combinations, parse_specs, plan

#: summary columns that are timings or placement, not results (the determinism test skips them)
TIMING_COLUMNS = ("wall_time", "task_time", "worker")
FORMAT = 1


class SweepError(ValueError):
    """A sweep that cannot start (one line, the command line's exit status 2)."""


class PlanError(SpecError):
    """Planned samples that their FMUs or the scenario check would refuse
    (:func:`check_plan`); ``problems`` lists the first of them."""

    def __init__(self, n_bad: int, n_samples: int, problems: list[str]) -> None:
        super().__init__(problems)
        body = "; ".join(f"({i}) {p}" for i, p in enumerate(problems, 1))
        self.args = (f"{n_bad} of the {n_samples} planned samples would be refused by their "
                     f"FMUs: {body}",)


# ------------------------------------------------------------------ on the worker

_FMU_CACHE: dict[str, Path] = {}


def _cached_fmus(blobs: dict[str, tuple[str, bytes]]) -> dict[str, Path]:
    """The FMU files of ``blobs`` (sha256 -> (file name, bytes)) in a folder of this process."""
    out = {}
    for sha, (name, data) in blobs.items():
        p = _FMU_CACHE.get(sha)
        if p is None or not p.is_file():
            d = Path(tempfile.gettempdir()) / f"mrm-cosim-sweep-{os.getpid()}" / sha[:16]
            d.mkdir(parents=True, exist_ok=True)
            p = d / name
            tmp = p.with_name(p.name + ".part")
            tmp.write_bytes(data)
            tmp.replace(p)
            _FMU_CACHE[sha] = p
        out[sha] = p
    return out


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


@dataclass
class SampleTask:
    """What a worker needs to run one sample."""

    index: int
    values: dict[str, float]
    scenario: Any
    fmus: dict[str, str]  # instance -> sha256 of its FMU file
    settle: float
    stop_time: float | None = None
    algorithm: str | None = None
    keep_run: bool = False


def run_sample(task: SampleTask, blobs: dict[str, tuple[str, bytes]]) -> dict[str, Any]:
    """Run one sample (on a worker); never raises for a failing run.

    Parameters
    ----------
    task
        The sample: scenario, values, where its FMUs are in ``blobs``.
    blobs
        The FMU files, sha256 -> (file name, bytes).

    Returns
    -------
    dict
        ``index``, ``status`` (``ok`` or ``failed``), ``error``, ``metrics``, ``wall_time``
        (the stepping loop), ``task_time`` (the whole task), ``worker``; with ``keep_run`` also
        ``run``: ``time`` and the recorded columns as lists.
    """
    from mrm_cosim.cosim import Master
    from mrm_cosim.cosim.scenario import check_wiring

    t0 = time.perf_counter()
    row: dict[str, Any] = {"index": task.index, "status": "failed", "error": "", "metrics": {},
                           "wall_time": math.nan, "worker": _worker_name()}
    try:
        paths = _cached_fmus(blobs)
        sc = copy.deepcopy(task.scenario)
        for name, comp in sc.components.items():
            comp.fmu = paths[task.fmus[name]]
        infos = check_wiring(sc)
        bad = []
        for col, v in task.values.items():
            inst, par = col.split(".", 1)
            msg = check_value(infos[inst].model_identifier, par, v)
            if msg:
                bad.append(f"{inst}: {msg}")
            sc.components[inst].parameters[par] = v
        if not bad:
            # a drawn normal value can break a check between fields (docs/sweeps.md)
            bad = sample_problems(sc, infos, task.values)
        if bad:
            row["error"] = "; ".join(bad)
            return row
        loops = _metrics.find_loop(sc, infos)
        _metrics.add_records(sc, loops)
        res = Master(sc, algorithm=task.algorithm, stop_time=task.stop_time).run()
        row["wall_time"] = res.wall_time
        if res.stopped:
            row["error"] = res.stopped
        else:
            m = _metrics.compute(res, sc, loops, task.settle)
            bad_m = [k for k, v in m.items() if not math.isfinite(v)]
            row["metrics"] = m
            if bad_m:
                row["error"] = f"non-finite metrics: {', '.join(bad_m)}"
            else:
                row["status"] = "ok"
        if task.keep_run:
            row["run"] = {"time": res.time.tolist(),
                          **{k: v.tolist() for k, v in res.columns.items()}}
    except Exception as exc:  # noqa: BLE001 - any failure of a sample is its row's error
        row["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        row["task_time"] = time.perf_counter() - t0
    return row


# ------------------------------------------------------------------ on the client


def sample_problems(sc, infos: dict, values: dict[str, float]) -> list[str]:
    """What the FMUs of the instances ``values`` touches would refuse when they leave
    initialization mode, and what the scenario check would: every parameter check, between
    fields too (a filter's cutoff against the Nyquist frequency of its sample period,
    ``f_min < f_max``), and each sample period against the steps the component takes, on the
    scenario's parameters with ``values`` (``instance.parameter -> value``) set."""
    from mrm_cosim.cosim.scenario import check_component_values

    bad = [f"{col} = {v!r} is not a finite number" for col, v in values.items()
           if not math.isfinite(v)]
    if bad:
        return bad
    per: dict[str, dict[str, float]] = {}
    for col, v in values.items():
        inst, par = col.split(".", 1)
        per.setdefault(inst, {})[par] = v
    out: list[str] = []
    for inst, vals in per.items():
        c = sc.components[inst]
        out += check_component_values(inst, infos[inst], {**c.parameters, **vals}, c.every,
                                      sc.step)
    return out


def check_plan(sc, infos: dict, specs: list[VarySpec], values: list[dict[str, float]],
               limit: int = 5) -> None:
    """:func:`sample_problems` of every planned sample, so that a sweep the FMUs would refuse
    is refused before anything runs. A ``normal`` specification's draws are unbounded and are
    checked at their mean here (a draw beyond a check fails its own row when it runs). At most
    ``limit`` samples are named, then how many more fail.

    Raises
    ------
    PlanError
        If any sample fails.
    """
    means = {}
    for s in specs:
        if s.kind == "normal":
            means.update(s.target_values(s.args[0]))
    checked: dict[tuple, list[str]] = {}
    out: list[str] = []
    n_bad = 0
    for i, sample in enumerate(values):
        vals = {**sample, **means}
        key = tuple(sorted(vals.items()))
        if key not in checked:
            checked[key] = sample_problems(sc, infos, vals)
        if checked[key]:
            n_bad += 1
            if n_bad <= limit:
                at = " (normal draws at their mean)" if means else ""
                out += [f"sample {i}{at}: {m}" for m in checked[key]]
    if n_bad > limit:
        out.append(f"... and {n_bad - limit} more samples fail")
    if n_bad:
        raise PlanError(n_bad, len(values), out)


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _strict(x: Any) -> Any:
    """NaN and inf as None, for strict JSON."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_strict(v) for v in x]
    return x


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(_strict(obj), indent=1, allow_nan=False) + "\n")
    tmp.replace(path)


def default_workers() -> int:
    """The local cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def open_client(scheduler: str | None = None, workers: int | None = None):
    """A Dask client: of an existing cluster at ``scheduler``, else of a new ``LocalCluster``
    of ``workers`` worker processes (one thread each, HTTP server on a free port).

    Returns
    -------
    (Client, LocalCluster or None)
        Close both when done (the cluster is None for an existing scheduler).

    Raises
    ------
    SweepError
        No scheduler answers at ``scheduler`` within 20 s.
    """
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:  # distributed raises OSError on a timeout
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: "
                             f"{' '.join(str(exc).split())}") from None
    import signal
    import threading

    # the worker processes inherit SIGINT ignored (Python keeps an ignored SIGINT ignored): a
    # Ctrl-C at the terminal reaches the whole process group, and only this process, which
    # cancels the tasks and writes what is done, should answer it (not every worker and nanny
    # with a KeyboardInterrupt traceback)
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        cluster = LocalCluster(n_workers=workers or default_workers(), processes=True,
                               threads_per_worker=1, dashboard_address=":0",
                               silence_logs=logging.ERROR)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    return Client(cluster), cluster


@dataclass
class SweepResult:
    """What :meth:`Sweep.run` did."""

    out: Path
    rows: list[dict[str, Any]]
    ran: int
    reused: int
    interrupted: bool = False
    summary: Path | None = None
    plots: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> int:
        return sum(1 for r in self.rows if r["status"] != "ok")


class TextProgress:
    """Progress over samples on a stream: a bar redrawn in place on a terminal, else a line
    every twentieth of the sweep; elapsed time and ETA from this session's rate (the samples
    already done when it is first called, reused ones, do not count for the rate)."""

    def __init__(self, total: int, stream=None, unit: str = "samples") -> None:
        self.stream = stream or sys.stderr
        self.total = total
        self.unit = unit
        self.t0 = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = -1
        self._base: int | None = None

    def __call__(self, done: int, failed: int) -> None:
        if self._base is None:
            self._base = done
        el = time.perf_counter() - self.t0
        frac = done / self.total if self.total else 1.0
        new = done - self._base
        eta = el / new * (self.total - done) if new else (0.0 if done >= self.total
                                                          else math.nan)
        w = 30
        bar = "#" * int(w * frac) + "-" * (w - int(w * frac))
        eta_s = f"{eta:6.1f} s" if math.isfinite(eta) else "     ? s"
        msg = (f"[{bar}] {done}/{self.total} {self.unit}"
               + (f" ({failed} failed)" if failed else "")
               + f"  elapsed {el:6.1f} s  eta {eta_s}")
        if self.tty:
            self.stream.write("\r" + msg + ("\n" if done >= self.total else ""))
        else:
            step = max(1, self.total // 20)
            if done // step == self._last // step and done < self.total:
                return
            self.stream.write(msg + "\n")
        self._last = done
        self.stream.flush()


@dataclass
class Sweep:
    """A checked sweep (:func:`prepare_sweep`); :meth:`run` runs it."""

    scenario: Any
    specs: list[VarySpec]
    values: list[dict[str, float]]
    out: Path
    seed: int
    settle: float
    fingerprint: str
    manifest: dict[str, Any]
    loops: list
    stop_time: float | None = None
    algorithm: str | None = None
    keep_runs: bool = False

    @property
    def columns(self) -> list[str]:
        """Summary columns, in order."""
        cols = ["sample", "status"] + [c for s in self.specs for c in s.columns]
        cols += _metrics.metric_names(self.loops)
        if self.loops:
            cols.append("inside_bound")
        return cols + ["wall_time", "task_time", "worker", "error"]

    def finished(self) -> dict[int, dict[str, Any]]:
        """Rows already in ``out/samples`` with this fingerprint and the planned values, whose
        status is ``ok`` or ``failed``."""
        done = {}
        d = self.out / "samples"
        if not d.is_dir():
            return done
        for p in d.glob("*.json"):
            try:
                rec = json.loads(p.read_text())
                i = int(rec["sample"])
            except (ValueError, KeyError, TypeError):
                continue
            if (rec.get("fingerprint") == self.fingerprint and 0 <= i < len(self.values)
                    and rec.get("values") == self.values[i]
                    and rec.get("status") in ("ok", "failed")):
                done[i] = rec
        return done

    def _record(self, r: dict[str, Any]) -> dict[str, Any]:
        i = r["index"]
        m = r.get("metrics") or {}
        rec: dict[str, Any] = {"sample": i, "status": r["status"], "values": self.values[i],
                               "metrics": m, "wall_time": r.get("wall_time"),
                               "task_time": r.get("task_time"), "worker": r.get("worker", ""),
                               "error": r.get("error", ""), "fingerprint": self.fingerprint}
        if self.loops and m:
            ratios = [m.get(f"r_ratio_{lp.j}") for lp in self.loops]
            rec["inside_bound"] = all(x is not None and x <= 1.0 for x in ratios)
        return rec

    def _flat(self, rec: dict[str, Any]) -> dict[str, Any]:
        row = {"sample": rec["sample"], "status": rec["status"], **rec["values"]}
        for k in _metrics.metric_names(self.loops):
            row[k] = (rec.get("metrics") or {}).get(k)
        if self.loops:
            row["inside_bound"] = rec.get("inside_bound")
        for k in ("wall_time", "task_time", "worker", "error"):
            row[k] = rec.get(k)
        return row

    def write_summary(self, recs: dict[int, dict[str, Any]]) -> Path:
        """``out/summary.csv``: one row per sample that has one, by index; floats as ``repr``,
        missing values empty."""
        path = self.out / "summary.csv"
        tmp = path.with_name(path.name + ".part")
        cols = self.columns
        with tmp.open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(cols)
            for i in sorted(recs):
                row = self._flat(recs[i])
                w.writerow([_cell(row.get(c)) for c in cols])
        tmp.replace(path)
        return path

    def run(self, *, client=None, scheduler: str | None = None, workers: int | None = None,
            progress: Callable[[int, int], None] | None = None,
            on_result: Callable[[int, dict], None] | None = None,
            plots: bool = True, on_workers: list[str] | None = None) -> SweepResult:
        """Run the samples that are not finished; write the rows, the summary and the plots.

        Parameters
        ----------
        client
            A ``distributed.Client`` to use (left open); else one is opened with
            :func:`open_client` from ``scheduler`` and ``workers`` and closed at the end.
        scheduler, workers
            See :func:`open_client`.
        progress
            Called as ``progress(done, failed)`` after each sample (including reused ones,
            once, at the start), e.g. a :class:`TextProgress`.
        on_result
            Called as ``on_result(n_finished_this_session, row)`` after each sample finishes.
        plots
            Write the plots of :func:`mrm_cosim.sweep.plots.plot_sweep`.
        on_workers
            Run the samples only on these workers (addresses) of the cluster.

        Returns
        -------
        SweepResult
            On Ctrl-C the rows so far are kept (and the summary written) with
            ``interrupted = True``.
        """
        self.out.mkdir(parents=True, exist_ok=True)
        _write_json(self.out / "sweep.json", self.manifest)
        recs = self.finished()
        reused = len(recs)
        todo = [i for i in range(len(self.values)) if i not in recs]
        n_failed = sum(1 for r in recs.values() if r["status"] != "ok")
        if progress:
            progress(len(recs), n_failed)
        interrupted = False
        ran = 0
        if todo:
            own = client is None
            cluster = None
            if own:
                client, cluster = open_client(scheduler, workers)
            try:
                ran, n_failed, interrupted = self._submit(client, todo, recs, n_failed,
                                                          progress, on_result, on_workers)
            finally:
                if own:
                    client.close()
                    if cluster is not None:
                        cluster.close()
        summary = self.write_summary(recs)
        pngs: list[Path] = []
        if plots and not interrupted:
            from mrm_cosim.sweep.plots import plot_sweep

            pngs = plot_sweep([self._flat(recs[i]) for i in sorted(recs)], self.specs,
                              self.loops, self.out)
        return SweepResult(self.out, [self._flat(recs[i]) for i in sorted(recs)], ran, reused,
                           interrupted, summary, pngs)

    def _submit(self, client, todo, recs, n_failed, progress, on_result, on_workers):
        from distributed import as_completed

        sc = self.scenario
        by_sha: dict[str, tuple[str, bytes]] = {}
        fmus: dict[str, str] = {}
        for name, comp in sc.components.items():
            sha = _sha256(comp.fmu)
            fmus[name] = sha
            by_sha.setdefault(sha, (Path(comp.fmu).name, Path(comp.fmu).read_bytes()))
        blobs = client.scatter(by_sha, broadcast=True, hash=False)
        tag = self.fingerprint[:10]
        futs = {}
        for i in todo:
            task = SampleTask(i, self.values[i], sc, fmus, self.settle, self.stop_time,
                              self.algorithm, self.keep_runs)
            f = client.submit(run_sample, task, blobs, key=f"mrm-sweep-{tag}-{i}-{os.getpid()}",
                              pure=False, workers=on_workers,
                              allow_other_workers=False)
            futs[f] = i
        ran = 0
        interrupted = False
        try:
            for fut in as_completed(list(futs)):
                i = futs[fut]
                try:
                    r = fut.result()
                except Exception as exc:  # noqa: BLE001 - the engine gave up on this task
                    r = {"index": i, "status": "lost", "error": f"{type(exc).__name__}: {exc}",
                         "metrics": {}, "wall_time": math.nan, "task_time": math.nan,
                         "worker": ""}
                run = r.pop("run", None)
                rec = self._record(r)
                if run is not None:
                    self._write_run(i, run)
                _write_json(self.out / "samples" / f"{i:06d}.json", rec)
                recs[i] = rec
                ran += 1
                n_failed += rec["status"] != "ok"
                if on_result:
                    on_result(ran, rec)
                if progress:
                    progress(len(recs), n_failed)
        except KeyboardInterrupt:
            interrupted = True
            client.cancel(list(futs))
        return ran, n_failed, interrupted

    def _write_run(self, i: int, run: dict[str, list]) -> None:
        path = self.out / "runs" / f"{i:06d}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        names = list(run)
        with tmp.open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(names)
            for row in zip(*(run[n] for n in names), strict=True):
                w.writerow([repr(v) for v in row])
        tmp.replace(path)


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def prepare_sweep(scenario: str | Path, vary: list[str], *, out: str | Path,
                  samples: int | None = None, seed: int = 0, settle: float | None = None,
                  stop_time: float | None = None, algorithm: str | None = None,
                  fmu_dir: str | Path | None = None, keep_runs: bool = False) -> Sweep:
    """Load the scenario and check everything before any worker starts.

    Parameters
    ----------
    scenario
        Scenario file (``.toml``).
    vary
        ``--vary`` specifications (:mod:`mrm_cosim.sweep.spec`).
    out
        Output folder; may hold an earlier run of the same sweep (resumed).
    samples
        Number of random draws ``N``; default 16 with random specifications, 1 without (then
        only 1 is accepted: the factors alone fix the samples).
    seed
        Seed of the draws.
    settle
        Start-up excluded from the metrics (s); default
        :func:`~mrm_cosim.sweep.metrics.default_settle` of the run's duration.
    stop_time, algorithm
        Override the scenario's.
    fmu_dir
        Folder of the project's FMUs (instead of the scenario's paths).
    keep_runs
        Keep every sample's recorded run as ``out/runs/NNNNNN.csv``.

    Returns
    -------
    Sweep

    Raises
    ------
    SweepError, SpecError, ScenarioError
        Every problem found, before anything runs.
    """
    from mrm_cosim.cosim import Master, load_scenario

    problems: list[str] = []
    if samples is not None and samples < 1:
        problems.append(f"--samples {samples} must be >= 1")
    if settle is not None and not (math.isfinite(settle) and settle >= 0):
        problems.append(f"--settle {settle} must be a finite number >= 0")
    sc = load_scenario(scenario, fmu_dir=fmu_dir, log=lambda m: None)
    master = Master(sc, algorithm=algorithm, stop_time=stop_time)  # checks both
    try:
        specs = parse_specs(list(vary), sc)
    except SpecError as exc:
        raise SpecError(problems + exc.problems) from None
    n_random = sum(s.random for s in specs)
    if samples is None:
        samples = 16 if n_random else 1
    elif not n_random and samples > 1:
        problems.append(f"--samples {samples}: no random specification (uniform, normal, "
                        "randint, lhs) to draw; the factors alone give "
                        f"{n_combinations(specs)} samples")
    duration = master.stop_time - sc.start_time
    if settle is None:
        settle = _metrics.default_settle(duration)
    elif settle >= duration:
        problems.append(f"--settle {settle} s leaves nothing of the {duration:g} s run")
    if problems:
        raise SpecError(problems)
    from mrm_cosim.cosim.scenario import check_wiring

    infos = check_wiring(sc)
    loops = _metrics.find_loop(sc, infos)
    values = plan(specs, samples, seed)
    ident = {"format": FORMAT, "scenario": str(Path(scenario).resolve()),
             "scenario_sha256": _sha256(Path(scenario)),
             "vary": [s.text for s in specs], "seed": seed, "settle": settle,
             "stop_time": master.stop_time, "algorithm": master.algorithm}
    fp = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()
    out = Path(out)
    man_path = out / "sweep.json"
    if man_path.exists():
        try:
            old = json.loads(man_path.read_text())
        except ValueError:
            raise SweepError(f"{man_path}: not a sweep manifest (not JSON); choose another "
                             "--out") from None
        if old.get("fingerprint") != fp:
            diff = [k for k in ident if old.get(k) != ident[k]]
            raise SweepError(f"{out} holds another sweep (differs in: "
                             f"{', '.join(diff) or 'format'}); choose another --out or delete "
                             "it")
    elif out.exists() and any(out.iterdir()):
        raise SweepError(f"{out} exists and is not a sweep folder (no sweep.json); choose "
                         "another --out")
    check_plan(sc, infos, specs, values)  # after the cheap --out checks: ~1 ms per sample
    manifest = {**ident, "fingerprint": fp, "samples": samples,
                "n_samples": len(values), "combinations": n_combinations(specs)}
    return Sweep(sc, specs, values, out, seed, settle, fp, manifest, loops,
                 stop_time=stop_time, algorithm=algorithm, keep_runs=keep_runs)


SWEEP_FILE_KEYS = {"vary": list, "samples": int, "seed": int, "settle": float,
                   "stop_time": float, "algorithm": str, "description": str}


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """Read a sweep file: a TOML ``[sweep]`` table with ``vary`` (list of specifications) and
    optionally ``samples``, ``seed``, ``settle``, ``stop_time``, ``algorithm``,
    ``description`` (the keyword arguments of :func:`prepare_sweep`).

    Raises
    ------
    SweepError
        Naming every problem of the file at once.
    """
    import tomllib

    p = Path(path)
    if not p.is_file():
        raise SweepError(f"{p}: no such sweep file")
    try:
        doc = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SweepError(f"{p}: not valid TOML: {exc}") from None
    problems = [f"unknown top-level key {k!r} (a sweep file has one [sweep] table)"
                for k in doc if k != "sweep"]
    sw = doc.get("sweep")
    if not isinstance(sw, dict):
        problems.append("no [sweep] table")
        sw = {}
    for k, v in sw.items():
        typ = SWEEP_FILE_KEYS.get(k)
        if typ is None:
            problems.append(f"unknown key sweep.{k} (known: {', '.join(SWEEP_FILE_KEYS)})")
        elif typ is float and isinstance(v, int) and not isinstance(v, bool):
            sw[k] = float(v)
        elif not isinstance(v, typ) or isinstance(v, bool):
            problems.append(f"sweep.{k} = {v!r} must be a {typ.__name__}")
        elif k == "vary" and not all(isinstance(s, str) for s in v):
            problems.append("sweep.vary must be a list of strings")
    if problems:
        raise SweepError(f"{p}: " + "; ".join(problems))
    sw.pop("description", None)
    return sw
