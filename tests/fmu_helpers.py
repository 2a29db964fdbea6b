"""Helpers shared by the FMU tests: run an FMU host in a fresh interpreter.

Each host that meets an FMU failure runs in its own process, so that a crash is seen as the
signal of that process (a failed test) and not as the death of pytest: before issue 11's fixes a
pythonfmu FMU that had failed crashed its host later, often while garbage-collecting. libcosim
also gets its own process (it aborts its host on some FMU errors).
"""

from __future__ import annotations

import json
import subprocess
import sys


def run_isolated(script: str, *args: str) -> dict:
    """Run ``script`` in a fresh interpreter and return the JSON it prints last."""
    r = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                       timeout=120)
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    assert lines, r.stdout + r.stderr
    return json.loads(lines[-1])


# Runs a list of FMI calls on one instance of an FMU with fmpy's low-level API and prints, as
# JSON, each call's fmi2Status and return value and every log line, the raw message text (so
# that a test sees a line break). Calls: ["instantiate"], ["setup"], ["enter"], ["exit"],
# ["set", {name: value}] (one call per variable), ["set_many", {name: value}] (Reals, one
# fmi2SetReal), ["get", [names]] (one call per variable), ["get_many", [names]] (Reals, one
# fmi2GetReal), ["step", t, h], ["terminated"], ["terminate"],
# ["reset"], ["free"], ["free_raw"] (fmi2FreeInstance without unloading the library),
# ["gc"] (a garbage collection in the host), ["last_time"] (fmi2GetRealStatus of
# fmi2LastSuccessfulTime), ["buffered"] (the instances whose slave serves the shim's value
# buffer: the slave runs in this interpreter), ["native"] (those that handed the shim their
# core's native step), ["setup_at", t0] (fmi2SetupExperiment with startTime t0, a float or
# "nan"/"inf"), ["out_views"] (MRMPlant: its outputs as the slave reads them equal the shim's
# buffer).
SEQUENCE_SCRIPT = """
import gc, json, sys
import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                       fmi2LastSuccessfulTime, fmi2Terminated, free)
path, calls = sys.argv[1], json.loads(sys.argv[2])
md = fmpy.read_model_description(path)
var = {v.name: v for v in md.modelVariables}
logs, done = [], []
def logger(env, instance, status, category, message):
    logs.append([status, message.decode(errors="replace")])
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(logger)
cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
def run(c):
    op = c[0]
    if op == "instantiate":
        return s.instantiate(callbacks=cb, loggingOn=True) and None
    if op == "setup":
        return s.setupExperiment(startTime=0.0)
    if op == "setup_at":
        return s.setupExperiment(startTime=float(c[1]))
    if op == "enter":
        return s.enterInitializationMode()
    if op == "exit":
        return s.exitInitializationMode()
    if op == "set":
        for name, v in c[1].items():
            kind, vr = var[name].type, [var[name].valueReference]
            (s.setInteger(vr, [int(v)]) if kind == "Integer" else s.setReal(vr, [float(v)]))
        return 0
    if op == "set_many":
        s.setReal([var[n].valueReference for n in c[1]], [float(v) for v in c[1].values()])
        return 0
    if op == "get":
        return [s.getInteger([var[n].valueReference])[0] if var[n].type == "Integer"
                else s.getReal([var[n].valueReference])[0] for n in c[1]]
    if op == "step":
        return s.doStep(currentCommunicationPoint=c[1], communicationStepSize=c[2])
    if op == "terminated":
        return bool(s.getBooleanStatus(fmi2Terminated))
    if op == "terminate":
        return s.terminate()
    if op == "reset":
        return s.reset()
    if op == "free":
        return s.freeInstance()
    if op == "free_raw":
        return s.fmi2FreeInstance(s.component)
    if op == "gc":
        return gc.collect() and None
    if op == "get_many":
        return list(s.getReal([var[n].valueReference for n in c[1]]))
    if op == "last_time":
        return s.getRealStatus(fmi2LastSuccessfulTime)
    if op == "buffered":
        gc.collect()  # a slave replaced by fmi2Reset may be in a reference cycle
        return [sum(getattr(o, "_mrm_buf", None) is not None for o in gc.get_objects()
                    if type(o).__name__ == md.coSimulation.modelIdentifier)]
    if op == "native":
        gc.collect()
        return [sum(getattr(o, "_mrm_native", None) is not None for o in gc.get_objects()
                    if type(o).__name__ == md.coSimulation.modelIdentifier)]
    if op == "count_py":
        gc.collect()
        # count the steps each live slave runs in Python (a native step does not enter it)
        for o in gc.get_objects():
            if (type(o).__name__ == md.coSimulation.modelIdentifier
                    and getattr(o, "_core", None) is not None):
                o._py_steps, inner = [0], o.step

                def counted(t, h, inner=inner, c=o._py_steps):
                    c[0] += 1
                    return inner(t, h)

                o.step = counted
        return 0
    if op == "py_steps":
        gc.collect()
        return [o._py_steps[0] for o in gc.get_objects()
                if type(o).__name__ == md.coSimulation.modelIdentifier
                and hasattr(o, "_py_steps")]
    if op == "out_views":
        gc.collect()
        # the plant's outputs as Python reads them (read_real) equal the shim's buffer
        return all(list(o._out) == [o._mrm_buf.array[i] for i in o._buf_out]
                   for o in gc.get_objects()
                   if type(o).__name__ == "MRMPlant" and getattr(o, "_mrm_buf", None) is not None
                   and getattr(o, "_core", None) is not None)
    raise ValueError(op)
for c in calls:
    print("call", c, file=sys.stderr, flush=True)
    try:
        value = run(c)
        status = value if isinstance(value, int) and not isinstance(value, bool) else 0
        done.append({"call": c[0], "status": status, "value": value})
    except FMICallException as e:
        done.append({"call": c[0], "status": e.status, "value": None})
    except Exception as e:  # fmpy's instantiate: "Failed to instantiate model"
        done.append({"call": c[0], "status": -1, "value": str(e)})
    print(json.dumps({"calls": done, "logs": logs}), flush=True)
gc.collect()
print(json.dumps({"calls": done, "logs": logs, "end": True}), flush=True)
"""


def run_sequence(fmu: str, calls: list) -> dict:
    """Run ``calls`` (see :data:`SEQUENCE_SCRIPT`) in a fresh interpreter. Returns the last JSON
    it printed with ``returncode`` added (negative: the host died of that signal)."""
    r = subprocess.run([sys.executable, "-c", SEQUENCE_SCRIPT, fmu, json.dumps(calls)],
                       capture_output=True, text=True, timeout=300)
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    got = json.loads(lines[-1]) if lines else {"calls": [], "logs": []}
    got["returncode"] = r.returncode
    got["stderr"] = r.stderr[-2000:]
    return got


def assert_bad_parameter_reported(fmu: str, name: str, value: str) -> None:
    """The FMU refuses ``name = value`` (docs/fmu_errors.md): fmi2Error from
    fmi2ExitInitializationMode with a log line naming it, then fmi2Error from ``fmi2DoStep``
    (fmi2Terminated true); the host lives. Needs the FMU's native shim (a C compiler at build
    time); pythonfmu's binary alone gives fmi2OK and fmi2Discard (tests/test_fmu_faults.py)."""
    got = run_sequence(fmu, [["instantiate"], ["setup"], ["enter"], ["set", {name: value}],
                             ["exit"], ["step", 0.0, 1e-3], ["terminated"], ["terminate"],
                             ["free"]])
    assert got["returncode"] == 0, got
    st = [c["status"] for c in got["calls"]]
    assert st == [0, 0, 0, 0, 3, 3, 0, 0, 0], got
    assert got["calls"][6]["value"] is True
    errors = [m for s, m in got["logs"] if s == 3]
    assert errors and f"parameter {name}" in errors[0], got["logs"]


# Python-heap growth (tracemalloc sees every allocation of the interpreter, also those of
# pythonfmu's binary) per instantiate/initialize/step/terminate/free cycle of one FMU.
LEAK_SCRIPT = """
import gc, json, sys, tracemalloc
import fmpy
from fmpy.fmi2 import FMU2Slave
path, n = sys.argv[1], int(sys.argv[2])
md = fmpy.read_model_description(path)
s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="leak")
def cycle():
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 1e-3)
    s.terminate()
    s.fmi2FreeInstance(s.component)
for _ in range(20):
    cycle()
gc.collect()
tracemalloc.start()
p0, b0 = len(sys.path), tracemalloc.get_traced_memory()[0]
for _ in range(n):
    cycle()
gc.collect()
b1 = tracemalloc.get_traced_memory()[0]
print(json.dumps({"bytes_per_cycle": (b1 - b0) / n, "sys_path_growth": len(sys.path) - p0}))
"""
