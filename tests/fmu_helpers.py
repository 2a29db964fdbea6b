"""Helpers shared by the FMU tests: run an FMU host in a fresh interpreter.

A pythonfmu FMU that failed fatally leaves its host unstable: measured here, the pytest process
hosting such failures died with SIGSEGV while garbage-collecting, later in the session, in 5
runs of 6; with each failure in its own process, 0 of 6. libcosim also gets its own process (it
aborts its host on some FMU errors).
"""

from __future__ import annotations

import json
import subprocess
import sys

BAD_PARAM_SCRIPT = """
import json, sys, fmpy
path, name, value = sys.argv[1], sys.argv[2], sys.argv[3]
md = fmpy.read_model_description(path)
kind = {v.name: v.type for v in md.modelVariables}.get(name)
value = int(value) if kind == "Integer" else float(value)
logs = []
def logger(env, instance, status, category, message):
    logs.append(message.decode())
try:
    fmpy.simulate_fmu(path, stop_time=0.01, step_size=1e-3, start_values={name: value},
                      logger=logger, debug_logging=True)
    print(json.dumps({"raised": None, "logs": logs}), flush=True)
except Exception as e:
    print(json.dumps({"raised": str(e), "status": getattr(e, "status", None), "logs": logs}),
          flush=True)
"""


def run_isolated(script: str, *args: str) -> dict:
    """Run ``script`` in a fresh interpreter and return the JSON it prints last."""
    r = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                       timeout=120)
    lines = [x for x in r.stdout.splitlines() if x.startswith("{")]
    assert lines, r.stdout + r.stderr
    return json.loads(lines[-1])


def assert_bad_parameter_reported(fmu: str, name: str, value: str) -> None:
    """The FMU refuses ``name = value``: an error status at the first step, a log naming it."""
    got = run_isolated(BAD_PARAM_SCRIPT, fmu, name, value)
    assert got["raised"] and "fmi2DoStep failed" in got["raised"], got
    assert got["status"] >= 3, got  # fmi2Error or fmi2Fatal
    assert any(f"parameter {name}" in m for m in got["logs"]), got["logs"]
