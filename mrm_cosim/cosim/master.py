"""A fixed-step co-simulation master on fmpy's :class:`~fmpy.fmi2.FMU2Slave`.

Semantics (the same as libcosim's ``fixed_step_algorithm``, so that Jacobi runs can be compared
with libcosim and ecos to round-off):

* Initialization: every instance is instantiated, ``setupExperiment(start)``,
  ``enterInitializationMode``; parameter values (and constant inputs) are set; then, as many
  times as there are instances, every instance's connected inputs are set from the values last
  published and its outputs are read and published; ``exitInitializationMode``; outputs are read
  and published once more. The first row of the results is this state, at ``start_time``.
* A component with ``every = n`` steps at communication points ``k`` with ``k % n == 0`` over
  ``n * step``. Its outputs are **published** (made visible to the inputs of others and to the
  recorder) when its step ends, at point ``k + n``; until then the previous values hold.
* **Jacobi**: at point ``k`` every due instance takes its inputs from the values published at
  ``k`` (all inputs are set before any instance steps), then all step; each FMU on a loop adds
  one communication step of delay.
* **Gauss-Seidel**: the due instances step one after another in :attr:`Master.order`; each one
  takes the values published so far, including those of the instances that stepped before it at
  this point, and publishes its outputs as soon as it has stepped. The default order comes from
  the wiring (:func:`gauss_seidel_order`); a scenario may give ``experiment.order``.

Two stepping engines give byte-identical results: ``"compiled"`` (default) runs the steps in
:mod:`mrm_cosim.cosim.compiled`, numba calling the FMI functions by address; ``"python"`` uses
the FMI functions through ctypes directly, with the value references and the buffers of every
instance prepared once (profiled: fmpy's ``getReal``/``setReal`` wrappers convert lists on every
call).
"""

from __future__ import annotations

import ctypes
import math
import sys
import time as _time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mrm_cosim.cosim.scenario import FmuInfo, Scenario, check_wiring

_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}


class CosimError(RuntimeError):
    """An FMU returned an error status (message: instance, function, time and the FMU's log)."""


@dataclass
class Results:
    """Recorded rows: ``time`` and one column per ``instance.variable``."""

    time: np.ndarray
    columns: dict[str, np.ndarray]
    #: None if the run reached the stop time, else one line saying why it stopped
    stopped: str | None = None
    interrupted: bool = False
    wall_time: float = 0.0
    algorithm: str = "jacobi"
    order: list[str] = field(default_factory=list)
    #: thread CPU time of the stepping loop (s): on a machine shared with other work the wall
    #: time also counts the time the process waited for a core
    cpu_time: float = 0.0

    @property
    def sim_time(self) -> float:
        return float(self.time[-1] - self.time[0]) if len(self.time) else 0.0

    @property
    def rtf(self) -> float:
        """Real-time factor of the stepping loop (simulated seconds per wall second)."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def rtf_cpu(self) -> float:
        """Real-time factor in thread CPU time (:attr:`cpu_time`): what the loop would reach
        with a core of its own."""
        return self.sim_time / self.cpu_time if self.cpu_time > 0 else math.inf

    def __getitem__(self, name: str) -> np.ndarray:
        return self.time if name == "time" else self.columns[name]


# ------------------------------------------------------------------ Gauss-Seidel order


def _sccs(nodes: list[str], succ: dict[str, list[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (each in ``nodes`` order)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in succ.get(v, []):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp, key=nodes.index))

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def gauss_seidel_order(nodes: list[str], edges: Counter) -> list[str]:
    """Order in which a Gauss-Seidel step runs the instances.

    ``edges[(a, b)]`` is the number of connections from ``a`` to ``b``. Rules:

    1. instances that have connected inputs come first, in dependency order; a loop (strongly
       connected component) is opened at the member that drives the most connections (ties: the
       one listed first), which then steps last in the loop, so that its consumers read its
       values of the current communication point; the rest of the loop is ordered by the same
       rules, recursively;
    2. instances without connected inputs (signal sources) step last: after a step their
       outputs are the values at the end of the step, and their consumers should see the values
       at the start, as the loop members do.

    In this project: ``estimator_i, controller_i`` (sampled algorithms whose output after a
    step is the result for its start), then the plant, then the trajectory. Every signal the
    controllers see is then that of the same instant ``t_k`` and the command computed from it
    drives the plant over ``[t_k, t_k+1]``: no delay, the monolithic loop exactly.
    """
    fed = {b for (a, b) in edges if a != b}
    looped = [n for n in nodes if n in fed]
    sources = [n for n in nodes if n not in fed]
    return _dependency_order(looped, Counter({e: m for e, m in edges.items()
                                              if e[0] in fed and e[1] in fed})) + sources


def _dependency_order(nodes: list[str], edges: Counter) -> list[str]:
    succ: dict[str, list[str]] = {n: [] for n in nodes}
    for (a, b) in edges:
        if a != b and b not in succ[a]:
            succ[a].append(b)
    comps = _sccs(nodes, succ)
    where = {n: i for i, c in enumerate(comps) for n in c}
    preds: dict[int, set[int]] = {i: set() for i in range(len(comps))}
    for (a, b) in edges:
        if where[a] != where[b]:
            preds[where[b]].add(where[a])
    done: list[int] = []
    left = set(range(len(comps)))
    while left:
        ready = [i for i in left if preds[i] <= set(done)]
        i = min(ready, key=lambda i: nodes.index(comps[i][0]))
        done.append(i)
        left.discard(i)
    order: list[str] = []
    for i in done:
        c = comps[i]
        if len(c) == 1:
            order += c
            continue
        cs = set(c)
        fan: Counter = Counter()
        for (a, b), m in edges.items():
            if a in cs and b in cs and b != a:
                fan[a] += m
        opener = max(c, key=lambda n: (fan[n], -nodes.index(n)))
        sub = Counter({(a, b): m for (a, b), m in edges.items()
                       if a in cs and b in cs and a != opener})
        order += _dependency_order(c, sub)
    return order


# ------------------------------------------------------------------ the instances


class _Instance:
    """One FMU instance with its wiring as value-reference arrays and buffers."""

    def __init__(self, name: str, info: FmuInfo, unzip_dir: str, every: int,
                 logs: list[str]) -> None:
        from fmpy.fmi2 import (
            FMU2Slave,
            calloc,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
            free,
        )

        self.name = name
        self.info = info
        self.every = every
        self.logs = logs

        def logger(env, instance, status, category, message):  # noqa: ARG001
            try:
                text = message.decode(errors="replace")
            except Exception:  # noqa: BLE001
                text = repr(message)
            if status >= 2:
                logs.append(f"{name}: {' '.join(text.split())}")

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = cb  # keep alive
        self.slave = FMU2Slave(guid=info.guid, unzipDirectory=unzip_dir,
                               modelIdentifier=info.model_identifier, instanceName=name)
        self.instantiated = False
        self.failed = False
        self.fatal = False  # fmi2Fatal: the FMU may not be called again, not even freed
        self.in_r: list[tuple[int, int]] = []  # (vr, global slot of the driver)
        self.in_i: list[tuple[int, int]] = []
        self.out_r: list[tuple[int, int]] = []  # (vr, global slot)
        self.out_i: list[tuple[int, int]] = []

    def instantiate(self) -> None:
        s = self.slave
        s.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.instantiated = True
        f = s._functions  # noqa: SLF001 - the raw ctypes functions, checked here
        self._set_r, self._get_r = f["fmi2SetReal"], f["fmi2GetReal"]
        self._set_i, self._get_i = f["fmi2SetInteger"], f["fmi2GetInteger"]
        self._do = f["fmi2DoStep"]
        self.c = s.component

    def freeze(self) -> None:
        """Turn the wiring lists into ctypes arrays."""
        def arrays(pairs, ctype):
            n = len(pairs)
            vr = (ctypes.c_uint * max(n, 1))(*[p[0] for p in pairs])
            buf = (ctype * max(n, 1))()  # at least one element (ctypes); n are used
            return n, vr, buf, [p[1] for p in pairs]

        self.n_in_r, self.vr_in_r, self.buf_in_r, self.src_in_r = arrays(self.in_r,
                                                                         ctypes.c_double)
        self.n_in_i, self.vr_in_i, self.buf_in_i, self.src_in_i = arrays(self.in_i, ctypes.c_int)
        self.n_out_r, self.vr_out_r, self.buf_out_r, self.slot_out_r = arrays(self.out_r,
                                                                              ctypes.c_double)
        self.n_out_i, self.vr_out_i, self.buf_out_i, self.slot_out_i = arrays(self.out_i,
                                                                              ctypes.c_int)
        self.pub_r = list(enumerate(self.slot_out_r))
        self.pub_i = list(enumerate(self.slot_out_i))

    # --- the per-step calls
    def _check(self, status: int, what: str, t: float | None = None) -> None:
        if status > 1:
            self.failed = True
            self.fatal = self.fatal or status >= 4
            at = f" at t = {t:.9g} s" if t is not None else ""
            log = "; ".join(m for m in self.logs if m.startswith(self.name + ":"))
            raise CosimError(f"{self.name}: {what} returned fmi2{_STATUS.get(status, status)}"
                             f"{at}" + (f" ({log})" if log else ""))

    def set_inputs(self, vals: list) -> None:
        self._pre(vals)

    def get_outputs(self) -> None:
        self._get()

    def publish(self, vals: list) -> None:
        self._pub(vals)

    def do_step(self, t: float, h: float) -> None:
        st = self._do(self.c, t, h, 1)
        if st > 1:
            self._check(st, "fmi2DoStep", t)

    def compile(self, h: float) -> None:
        """Build the closures of the stepping loop (``pre``: set the inputs from the published
        values; ``step(t)``: doStep over ``every * h``; ``get``/``pub``: read the outputs,
        publish them; ``fused``: all four, for Gauss-Seidel)."""
        from operator import itemgetter

        c, check = self.c, self._check
        hh = self.every * h

        def gatherer(src):
            if not src:
                return None
            if len(src) == 1:
                s0 = src[0]
                return lambda vals: (vals[s0],)
            return itemgetter(*src)

        g_r, g_i = gatherer(self.src_in_r), gatherer(self.src_in_i)
        set_r, set_i, get_r, get_i, do = (self._set_r, self._set_i, self._get_r, self._get_i,
                                          self._do)
        vr_in_r, buf_in_r, n_in_r = self.vr_in_r, self.buf_in_r, self.n_in_r
        vr_in_i, buf_in_i, n_in_i = self.vr_in_i, self.buf_in_i, self.n_in_i
        vr_out_r, buf_out_r, n_out_r = self.vr_out_r, self.buf_out_r, self.n_out_r
        vr_out_i, buf_out_i, n_out_i = self.vr_out_i, self.buf_out_i, self.n_out_i
        a_r = self.slot_out_r[0] if n_out_r else 0
        a_i = self.slot_out_i[0] if n_out_i else 0
        b_r, b_i = a_r + n_out_r, a_i + n_out_i
        assert self.slot_out_r == list(range(a_r, b_r))
        assert self.slot_out_i == list(range(a_i, b_i))

        def pre(vals):
            if g_r is not None:
                buf_in_r[:n_in_r] = g_r(vals)
                st = set_r(c, vr_in_r, n_in_r, buf_in_r)
                if st > 1:
                    check(st, "fmi2SetReal")
            if g_i is not None:
                buf_in_i[:n_in_i] = g_i(vals)
                st = set_i(c, vr_in_i, n_in_i, buf_in_i)
                if st > 1:
                    check(st, "fmi2SetInteger")

        def step(t):
            st = do(c, t, hh, 1)
            if st > 1:
                check(st, "fmi2DoStep", t)

        def get():
            if n_out_r:
                st = get_r(c, vr_out_r, n_out_r, buf_out_r)
                if st > 1:
                    check(st, "fmi2GetReal")
            if n_out_i:
                st = get_i(c, vr_out_i, n_out_i, buf_out_i)
                if st > 1:
                    check(st, "fmi2GetInteger")

        def pub(vals):
            if n_out_r:
                vals[a_r:b_r] = buf_out_r[:n_out_r]
            if n_out_i:
                vals[a_i:b_i] = buf_out_i[:n_out_i]

        # specialised fast paths for the common shapes (Real only)
        if g_i is None and n_out_i == 0 and n_out_r:
            def get_pub(vals):
                st = get_r(c, vr_out_r, n_out_r, buf_out_r)
                if st > 1:
                    check(st, "fmi2GetReal")
                vals[a_r:b_r] = buf_out_r[:n_out_r]
        else:
            def get_pub(vals):
                get()
                pub(vals)

        # set the inputs and step in one call (Jacobi: the published values only change after
        # every due instance has stepped); Gauss-Seidel then reads and publishes at once
        if g_r is not None and g_i is None:
            def pre_step(vals, t):
                buf_in_r[:n_in_r] = g_r(vals)
                st = set_r(c, vr_in_r, n_in_r, buf_in_r)
                if st > 1:
                    check(st, "fmi2SetReal")
                st = do(c, t, hh, 1)
                if st > 1:
                    check(st, "fmi2DoStep", t)
        else:
            def pre_step(vals, t):
                pre(vals)
                step(t)

        def step_get(vals, t):
            pre_step(vals, t)
            get_pub(vals)

        self._pre, self._get, self._pub = pre, get, pub
        self.pre, self.step, self.get_pub, self.fused = pre, step, get_pub, step_get
        self.pre_step = pre_step


# ------------------------------------------------------------------ the master


ProgressFn = Callable[[float, float], None]
#: stepping engines of :class:`Master`
ENGINES = ("compiled", "python")
_CHUNK = 256  # communication steps per call of the compiled loop


class Master:
    """Runs a checked :class:`Scenario`. ``algorithm`` and ``stop_time`` override the file's.

    ``Master(sc).run()`` returns :class:`Results`. The wiring is checked in the constructor
    (:func:`~mrm_cosim.cosim.scenario.check_wiring`, every problem at once) before any FMU is
    loaded.
    """

    def __init__(self, scenario: Scenario, *, algorithm: str | None = None,
                 stop_time: float | None = None, accumulate_time: bool = False,
                 engine: str = "compiled") -> None:
        from mrm_cosim.cosim.scenario import ALGORITHMS, ScenarioError, check_stop_time

        sc = scenario
        problems = []
        if algorithm is not None and algorithm not in ALGORITHMS:
            problems.append(f"algorithm {algorithm!r} is not one of {ALGORITHMS}")
        if engine not in ENGINES:
            problems.append(f"engine {engine!r} is not one of {ENGINES}")
        if stop_time is not None:
            problems += check_stop_time(sc.start_time, stop_time, sc.step)
        if problems:
            raise ScenarioError(sc.source, problems)
        self.scenario = sc
        #: communication time ``t_k = t_0 + k h`` (as libcosim, exact in ns), or with
        #: ``accumulate_time`` ``t_k = t_(k-1) + h`` (as ecos; differs by round-off)
        self.accumulate_time = accumulate_time
        #: ``"compiled"``: the steps run in :mod:`mrm_cosim.cosim.compiled` (FMI functions
        #: called by address from numba); ``"python"``: the ctypes loop of this module. Both
        #: give byte-identical results.
        self.engine = engine
        self.algorithm = algorithm or sc.algorithm
        self.stop_time = float(stop_time) if stop_time is not None else sc.stop_time
        self.infos = check_wiring(sc)
        names = list(sc.components)
        edges = Counter((c.src, c.dst) for c in sc.connections)
        self.order = list(sc.order) if sc.order else gauss_seidel_order(names, edges)
        if self.algorithm == "jacobi":
            self.order_used = names
        else:
            self.order_used = self.order
        self.logs: list[str] = []

    @property
    def n_steps(self) -> int:
        return int(round((self.stop_time - self.scenario.start_time) / self.scenario.step))

    # --- setup
    def _build(self, tmpdirs: list) -> tuple[list[_Instance], list, list[int], list[str]]:
        import tempfile
        import zipfile

        sc = self.scenario
        unzip: dict[Path, str] = {}
        insts: dict[str, _Instance] = {}
        for name in self.order_used:
            c = sc.components[name]
            p = Path(c.fmu).resolve()
            if p not in unzip:
                if p.is_dir():  # an already extracted FMU
                    unzip[p] = str(p)
                else:
                    d = tempfile.TemporaryDirectory(prefix="mrm-cosim-")
                    tmpdirs.append(d)
                    with zipfile.ZipFile(p) as z:
                        z.extractall(d.name)
                    unzip[p] = d.name
            insts[name] = _Instance(name, self.infos[name], unzip[p], c.every, self.logs)
        # global value slots: every published output (connected or recorded), contiguous per
        # instance (Real block, then Integer block) so that publishing is one slice assignment
        needed: dict[str, list[str]] = {name: [] for name in insts}
        for c in sc.connections:
            if c.out not in needed[c.src]:
                needed[c.src].append(c.out)
        for i, v in sc.record:
            if v not in needed[i]:
                needed[i].append(v)
        slot: dict[tuple[str, str], int] = {}
        vals: list = []
        for name, inst in insts.items():
            for typ, dest in (("Real", inst.out_r), ("Integer", inst.out_i)):
                for var in needed[name]:
                    v = self.infos[name].variables[var]
                    if (v.type == "Integer") != (typ == "Integer"):
                        continue
                    slot[(name, var)] = len(vals)
                    start = v.start if v.start is not None else 0
                    vals.append(int(float(start)) if typ == "Integer" else float(start))
                    dest.append((v.vr, slot[(name, var)]))
        for c in sc.connections:
            s = slot[(c.src, c.out)]
            v = self.infos[c.dst].variables[c.inp]
            (insts[c.dst].in_i if v.type == "Integer" else insts[c.dst].in_r).append((v.vr, s))
        rec_slots = [slot[(i, v)] for i, v in sc.record]
        rec_names = [f"{i}.{v}" for i, v in sc.record]
        for inst in insts.values():
            inst.freeze()
        return list(insts.values()), vals, rec_slots, rec_names

    def _initialize(self, insts: list[_Instance], vals: list) -> None:
        sc = self.scenario
        for inst in insts:
            inst.instantiate()
            s = inst.slave
            st = s._functions["fmi2SetupExperiment"](inst.c, 0, 0.0, sc.start_time, 0, 0.0)  # noqa: SLF001
            inst._check(st, "fmi2SetupExperiment")  # noqa: SLF001
            inst._check(s._functions["fmi2EnterInitializationMode"](inst.c),  # noqa: SLF001
                        "fmi2EnterInitializationMode")
            for pname, val in sc.components[inst.name].parameters.items():
                v = inst.info.variables[pname]
                try:
                    if v.type == "Integer":
                        s.setInteger([v.vr], [int(val)])
                    elif v.type == "Boolean":
                        s.setBoolean([v.vr], [bool(val)])
                    else:
                        s.setReal([v.vr], [float(val)])
                except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException
                    inst.failed = True
                    raise CosimError(f"{inst.name}: setting parameter {pname} = {val!r} failed:"
                                     f" {exc}") from None
        for inst in insts:
            inst.compile(sc.step)
        for _ in range(len(insts)):
            for inst in insts:
                inst.set_inputs(vals)
                inst.get_outputs()
            for inst in insts:
                inst.publish(vals)
        for inst in insts:
            inst.set_inputs(vals)
            inst._check(inst.slave._functions["fmi2ExitInitializationMode"](inst.c),  # noqa: SLF001
                        "fmi2ExitInitializationMode")
        for inst in insts:
            inst.get_outputs()
        for inst in insts:
            inst.publish(vals)

    # --- run
    def run(self, progress: ProgressFn | None = None) -> Results:
        """Initialize, step to the stop time, terminate. An FMU error or Ctrl-C stops the run;
        the rows recorded so far are returned with :attr:`Results.stopped` saying why."""
        sc = self.scenario
        tmpdirs: list = []
        insts, vals, rec_slots, rec_names = self._build(tmpdirs)
        n = self.n_steps
        re = sc.record_every
        n_rows = n // re + 1
        data = np.empty((n_rows, len(rec_slots)))
        h = sc.step
        t0 = sc.start_time
        stopped: str | None = None
        interrupted = False
        row = 0
        wall0, cpu0 = _time.perf_counter(), _time.thread_time()
        # Ctrl-C sets a flag that the loop checks between steps: a KeyboardInterrupt raised
        # inside a pythonfmu FMU (it runs in this interpreter) would turn into an FMU error
        import signal
        import threading

        self._interrupt = [False]
        old_handler = None
        if threading.current_thread() is threading.main_thread():
            def on_sigint(signum, frame):  # noqa: ARG001
                self._interrupt[0] = True

            old_handler = signal.signal(signal.SIGINT, on_sigint)
        try:
            self._initialize(insts, vals)
            data[0] = [vals[s] for s in rec_slots]
            row = 1
            self._prepare(insts, vals, rec_slots, data, h, t0, re)
            wall0, cpu0 = _time.perf_counter(), _time.thread_time()
            row = self._loop(insts, vals, rec_slots, data, n, h, t0, re, progress)
        except CosimError as exc:
            stopped = str(exc)
        except KeyboardInterrupt:
            interrupted = True
            stopped = "interrupted (Ctrl-C)"
        finally:
            if old_handler is not None:
                signal.signal(signal.SIGINT, old_handler)
            wall = _time.perf_counter() - wall0
            cpu = _time.thread_time() - cpu0
            if stopped is not None:
                row = self._rows_done
            self._teardown(insts)
        t = t0 + h * re * np.arange(row)
        cols = {name: data[:row, j].copy() for j, name in enumerate(rec_names)}
        if stopped is not None and row:
            stopped += f"; results kept up to t = {t[-1]:.9g} s ({row} rows)"
        for d in tmpdirs:
            if not self.left_unfreed:
                d.cleanup()
        return Results(t, cols, stopped, interrupted, wall, self.algorithm, list(self.order_used),
                       cpu)

    _rows_done = 0

    def _loop(self, insts, vals, rec_slots, data, n, h, t0, re, progress) -> int:
        if self.engine == "compiled":
            return self._loop_compiled(insts, vals, rec_slots, data, n, h, t0, re, progress)
        return self._loop_python(insts, vals, rec_slots, data, n, h, t0, re, progress)

    _compiled_loop = None

    def _prepare(self, insts, vals, rec_slots, data, h, t0, re) -> None:
        """Build the compiled engine's loop and compile it with zero steps, before the run's
        wall clock starts: a first run on a new machine otherwise timed numba's compilation
        (the demo's 80 s run showed 4x real time instead of 12-20x)."""
        if self.engine != "compiled":
            return
        from mrm_cosim.cosim.compiled import CompiledLoop

        loop = CompiledLoop(insts, vals, rec_slots, self.algorithm == "jacobi",
                            self.accumulate_time)
        loop.run(0, 0, t0, t0, h, data, 1, re)
        self._compiled_loop = loop

    def _loop_compiled(self, insts, vals, rec_slots, data, n, h, t0, re, progress) -> int:
        from mrm_cosim.cosim.compiled import CALLS

        loop = self._compiled_loop
        if loop is None:
            self._prepare(insts, vals, rec_slots, data, h, t0, re)
            loop = self._compiled_loop
        self._rows_done = rows = 1
        k, t = 0, t0
        stop = self._interrupt
        next_report = _time.perf_counter() + 0.5
        while k < n:
            if stop[0]:
                raise KeyboardInterrupt
            # chunks short enough that Ctrl-C and the progress bar answer within milliseconds
            k, t, rows = loop.run(k, min(n, k + _CHUNK), t0, t, h, data, rows, re)
            self._rows_done = rows
            st = loop.status
            if st[0] > 1:
                call = CALLS[int(st[2])]
                at = t0 + int(st[3]) * h if call == "fmi2DoStep" else None
                insts[int(st[1])]._check(int(st[0]), call, at)  # noqa: SLF001
            if progress is not None:
                now = _time.perf_counter()
                if now >= next_report:
                    next_report = now + 0.5
                    progress(t0 + k * h, self.stop_time)
        if progress is not None:
            progress(self.stop_time, self.stop_time)
        return rows

    def _loop_python(self, insts, vals, rec_slots, data, n, h, t0, re, progress) -> int:
        import functools
        from math import lcm

        period = functools.reduce(lcm, (i.every for i in insts), 1)
        due = [[i for i in insts if k % i.every == 0] for k in range(period)]
        presteps = [[i.pre_step for i in d] for d in due]
        # Jacobi: outputs are read and published where the step ends
        ends = [[i.get_pub for i in insts if k % i.every == 0] for k in range(period)]
        fused = [[i.fused for i in d] for d in due]
        jacobi = self.algorithm == "jacobi"
        self._rows_done = 1
        rows = 1
        next_report = _time.perf_counter() + 0.5
        rec = rec_slots
        acc = self.accumulate_time
        t = t0
        stop = self._interrupt
        for k in range(n):
            if stop[0]:
                raise KeyboardInterrupt
            if not acc:
                t = t0 + k * h
            ph = k % period
            if jacobi:
                for f in presteps[ph]:
                    f(vals, t)
                for f in ends[(k + 1) % period]:
                    f(vals)
            else:
                for f in fused[ph]:
                    f(vals, t)
            if acc:
                t += h
            if (k + 1) % re == 0:
                data[rows] = [vals[s] for s in rec]
                rows += 1
                self._rows_done = rows
            if progress is not None and (k & 255) == 0:
                now = _time.perf_counter()
                if now >= next_report:
                    next_report = now + 0.5
                    progress(t0 + (k + 1) * h, self.stop_time)
        if progress is not None:
            progress(self.stop_time, self.stop_time)
        return rows

    #: names of instances left unfreed by the last run (they returned fmi2Fatal)
    left_unfreed: tuple[str, ...] = ()

    def _teardown(self, insts: list[_Instance]) -> None:
        """Terminate and free every instance, also one that returned fmi2Error or fmi2Discard
        (FMI 2.0 allows terminate and free then, and the project's FMUs answer them;
        docs/fmu_errors.md). One that returned fmi2Fatal is left alone: the standard forbids
        any further call, and pythonfmu's binary can crash the host on a free after a Python
        exception (issue 11)."""
        for inst in insts:
            if not inst.instantiated or inst.fatal:
                continue
            try:
                inst.slave.terminate()
            except Exception:  # noqa: BLE001 - teardown must not hide the run's outcome
                pass
            try:
                inst.slave.freeInstance()
                inst.instantiated = False
            except Exception:  # noqa: BLE001
                pass
        self.left_unfreed = tuple(i.name for i in insts if i.instantiated)


def run_scenario(scenario: Scenario | str | Path, *, algorithm: str | None = None,
                 stop_time: float | None = None, progress: ProgressFn | None = None,
                 **load_kw) -> Results:
    """Load (if a path), check and run a scenario."""
    from mrm_cosim.cosim.scenario import load_scenario

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, **load_kw)
    return Master(scenario, algorithm=algorithm, stop_time=stop_time).run(progress)


def text_progress(stream=sys.stderr) -> ProgressFn:
    """A one-line progress bar on ``stream`` (redrawn in place)."""
    start = _time.perf_counter()

    def show(t: float, stop: float) -> None:
        frac = min(max(t / stop if stop else 1.0, 0.0), 1.0)
        w = 30
        el = _time.perf_counter() - start
        eta = el / frac - el if frac > 0 else 0.0
        bar = "#" * int(w * frac) + "-" * (w - int(w * frac))
        end = "\n" if frac >= 1.0 else ""
        stream.write(f"\r[{bar}] {100 * frac:5.1f}%  t = {t:8.3f} s  elapsed {el:6.1f} s  "
                     f"eta {eta:6.1f} s{end}")
        stream.flush()

    return show
