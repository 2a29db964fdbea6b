"""FMI 3 vs FMI 2: build time of the four FMUs, and the step speed of MRMPlant under fmpy.

Run: ``.venv/bin/python benchmarks/fmi3_speed.py [--seconds 2] [--repeat 3]``.
Prints the wall time of ``build_all`` in a fresh interpreter (imports included, as for
``mrm-cosim build``) for FMI 2 with and without the native-host shim (compiled when a C compiler
is present) and for FMI 3, then for each plant FMU the best of ``--repeat`` rounds
of ``--seconds`` simulated at 1 kHz in two hosts: a lean loop of fmpy slave calls (two inputs,
one doStep, four outputs per step, as a master makes them) and ``fmpy.simulate_fmu``, and the
same calls made on the adapter's Python methods directly (what the binaries and fmpy add is the
difference).
Instantiation and initialization (numba's kernels load there) are not timed. The torque is a
sum of sinusoids, as in ``benchmarks/plant_speed.py``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import fmpy
import numpy as np

BUILD = ("import sys; from mrm_cosim.fmi.build import build_all; "
         "build_all(sys.argv[1], native_shim=sys.argv[3] == 'True', fmi_version=int(sys.argv[2]))")


def torque(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    return np.column_stack([0.03 * np.sin(2 * np.pi * 0.5 * t) + 0.02 * np.sin(7.1 * t),
                            0.01 * np.sin(2 * np.pi * 0.7 * t)])


def lean_loop(fmu: str, tau: np.ndarray) -> float:
    """Seconds for ``len(tau)`` steps of two sets, one doStep and a get of four outputs."""
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = [vr["tau_cmd_1"], vr["tau_cmd_2"]]
    outs = [vr["q_1"], vr["q_2"], vr["tau_f_1"], vr["tau_f_2"]]
    kw = dict(guid=md.guid, unzipDirectory=fmpy.extract(fmu),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    if md.fmiVersion.startswith("3"):
        from fmpy.fmi3 import FMU3Slave

        s = FMU3Slave(**kw)
        s.instantiate()
        s.enterInitializationMode()
        set_, get = s.setFloat64, s.getFloat64
    else:
        from fmpy.fmi2 import FMU2Slave

        s = FMU2Slave(**kw)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        set_, get = s.setReal, s.getReal
    s.exitInitializationMode()
    step = s.doStep
    t0 = time.perf_counter()
    for k, (a, b) in enumerate(tau.tolist()):
        set_(ins, [a, b])
        step(k * 1e-3, 1e-3)
        get(outs)
    wall = time.perf_counter() - t0
    s.terminate()
    s.freeInstance()
    return wall


DIRECT = """
import importlib, sys, time, fmpy
fmu, n = sys.argv[1], int(sys.argv[2])
md = fmpy.read_model_description(fmu)
res = str(fmpy.extract(fmu)) + "/resources"
sys.path.insert(0, res)
module = open(res + "/slavemodule.txt").read().strip()
s = getattr(importlib.import_module(module), "MRMPlant")(instance_name="x", resources=res)
s.enter_initialization_mode()
s.exit_initialization_mode()
vr = {v.name: k for k, v in s.vars.items()}
ins = [vr["tau_cmd_1"], vr["tau_cmd_2"]]
outs = [vr[k] for k in ("q_1", "q_2", "tau_f_1", "tau_f_2")]
fmi3 = md.fmiVersion.startswith("3")
set_, get = (s.set_float64, s.get_float64) if fmi3 else (s.set_real, s.get_real)
t0 = time.perf_counter()
for k in range(n):
    set_(ins, [0.01, 0.02])
    s.do_step(k * 1e-3, 1e-3)
    get(outs)
print(time.perf_counter() - t0)
"""


def direct(fmu: str, tau: np.ndarray) -> float:
    """The adapter's Python methods called directly (no binary, no fmpy), in a fresh
    interpreter (both versions' scripts define the class MRMPlant)."""
    r = subprocess.run([sys.executable, "-c", DIRECT, fmu, str(len(tau))], check=True,
                       capture_output=True, text=True)
    return float(r.stdout.split()[-1])


def simulate(fmu: str, tau: np.ndarray) -> float:
    n = len(tau)
    inp = np.zeros(n, dtype=[("time", float), ("tau_cmd_1", float), ("tau_cmd_2", float)])
    inp["time"] = np.arange(n) * 1e-3
    inp["tau_cmd_1"], inp["tau_cmd_2"] = tau[:, 0], tau[:, 1]
    t0 = time.perf_counter()
    fmpy.simulate_fmu(fmu, stop_time=(n - 1) * 1e-3, step_size=1e-3, output_interval=1e-3,
                      input=inp, output=["q_1", "q_2", "tau_f_1", "tau_f_2"])
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per round")
    ap.add_argument("--repeat", type=int, default=3, help="rounds per row (best is printed)")
    a = ap.parse_args()
    n = int(round(a.seconds * 1000)) + 1
    tau = torque(n)
    with tempfile.TemporaryDirectory() as d:
        fmus = {}
        for v, shim in ((2, True), (2, False), (3, False)):
            out = Path(d) / f"fmi{v}{'-shim' * shim}"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", BUILD, str(out), str(v), str(shim)],
                           check=True)
            print(f"build_all(fmi_version={v}{', native_shim' * shim}) in a fresh interpreter: "
                  f"{time.perf_counter() - t0:.2f} s (4 FMUs)")
            fmus[v] = str(out / "MRMPlant.fmu")
        lean_loop(fmus[3], tau[:50])  # loads numba's kernels in this process once
        for host, fn in (("lean fmpy loop", lean_loop), ("fmpy.simulate_fmu", simulate),
                         ("adapter methods called directly", direct)):
            for v in (2, 3):
                best = min(fn(fmus[v], tau) for _ in range(a.repeat))
                print(f"MRMPlant FMI {v}, {host}: {best:.3f} s for {a.seconds:g} s simulated, "
                      f"{best / (n - 1) * 1e6:.1f} us/step, real-time factor "
                      f"{a.seconds / best:.1f}")


if __name__ == "__main__":
    main()
