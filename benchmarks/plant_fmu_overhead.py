"""What the plant FMU costs over its own core: per 1 ms step from compiled code, in thread CPU
time, for the 2-DOF FMU and the bench 6-joint arm (``arm_plant_speed.py``'s).

Run: ``.venv/bin/python benchmarks/plant_fmu_overhead.py [--seconds 3] [--chunk 100]``.
The FMU's hot path (set N commands, ``fmi2DoStep``, get 2N outputs, the same calls the master's
compiled engine makes) and the core's compiled step (``step_io`` from a compiled loop, on the
same commands) alternate in chunks of ``--chunk`` steps in one process, so that the machine's
speed, which drifts by tens of percent on a shared machine, drifts alike for both; the
difference is what the FMU adds (the shim, the native step's copies, or the Python step):
docs/native_hosts.md, "The value buffer". Thread CPU time does not count the waits for a core.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import fmpy
import numba as nb
import numpy as np
from arm_plant_speed import SIX_JOINTS, _compiled, torque  # noqa: E402 - a script's folder
from fmpy.fmi2 import FMU2Slave

from mrm_cosim.arm import default_arm_path, load_arm
from mrm_cosim.cosim.compiled import SIG_DO, SIG_IO, CFunction
from mrm_cosim.fmi.build import build_fmu, build_plant_for_arm
from mrm_cosim.plant import arm_stepper, stepper


@nb.njit
def _arm_core(a, tau, c, n):
    for k in range(tau.shape[0]):
        a[c:c + n] = tau[k]
        if arm_stepper.step_io(a, n, 1e-3) != 0:
            return k
    return tau.shape[0]


@nb.njit
def _two_core(w, p, noise, tau):
    for k in range(tau.shape[0]):
        if stepper.step_io(w, p, noise, tau[k, 0], tau[k, 1], 1e-3) != 0:
            return k
    return tau.shape[0]


def _core(kind: str, arm):
    """A function running the core's step over rows of commands (noise rows preset: no refill
    within ``NOISE_BLOCK`` samples)."""
    if kind == "2dof":
        st = stepper.PlantStepper.from_values({})
        noise = np.zeros((arm_stepper.NOISE_BLOCK, 2))
        return lambda rows: _two_core(st.w, st.p, noise, rows)
    st = arm_stepper.ArmStepper(arm)
    lay = arm_stepper.layout(arm.n)
    st.a[lay["rows"]] = arm_stepper.NOISE_BLOCK
    return lambda rows: _arm_core(st.a, rows, lay["cmd"], arm.n)


def measure(fmu: str, kind: str, arm, seconds: float, chunk: int) -> dict[str, float]:
    n = min(int(round(seconds * 1000)), arm_stepper.NOISE_BLOCK - 1)
    tau = torque(arm, n)
    nj = arm.n
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(fmu),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="overhead")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    f = s._functions  # noqa: SLF001 - the raw ctypes functions, as the master takes them
    args = (CFunction(f["fmi2SetReal"], SIG_IO), CFunction(f["fmi2DoStep"], SIG_DO),
            CFunction(f["fmi2GetReal"], SIG_IO), np.uintp(s.component),
            np.array([vr[f"tau_cmd_{i}"] for i in range(1, nj + 1)], np.uint32),
            np.array([vr[f"{x}_{i}"] for x in ("q", "tau_f") for i in range(1, nj + 1)],
                     np.uint32))
    out = np.zeros(2 * nj)
    core = _core(kind, arm)
    first = np.ascontiguousarray(tau[:2])
    if _compiled(*args, first, out, nj, 2 * nj, 0) != 2 or core(first) != 2:
        raise RuntimeError("a warm-up step failed")
    total = {"core": 0.0, "fmu": 0.0}
    k0 = 2
    while k0 + chunk <= n:
        rows = np.ascontiguousarray(tau[k0:k0 + chunk])
        c = time.thread_time()
        done = core(rows)
        total["core"] += time.thread_time() - c
        c = time.thread_time()
        done_fmu = _compiled(*args, rows, out, nj, 2 * nj, k0)
        total["fmu"] += time.thread_time() - c
        if done != chunk or done_fmu != chunk:
            raise RuntimeError(f"a step failed near sample {k0}")
        k0 += chunk
    s.terminate()
    s.freeInstance()
    return {k: v / (k0 - 2) * 1e6 for k, v in total.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated time (at most 4 s)")
    ap.add_argument("--chunk", type=int, default=100, help="steps per alternation")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        six = d / "six.toml"
        six.write_text(SIX_JOINTS)
        cases = {"2-DOF plant FMU": (str(build_fmu("mrm_plant.py", d / "two")), "2dof",
                                     load_arm(default_arm_path())),
                 "bench 6-joint arm FMU": (str(build_plant_for_arm(six, d / "six")), "arm",
                                           load_arm(six))}
        print(f"us per 1 ms step, thread CPU time, {a.seconds:g} s in chunks of {a.chunk}")
        print(f"{'what':24s} {'core':>8s} {'FMU':>8s} {'FMU-core':>9s} {'FMU x real time':>16s}")
        for label, (fmu, kind, arm) in cases.items():
            r = measure(fmu, kind, arm, a.seconds, a.chunk)
            print(f"{label:24s} {r['core']:8.1f} {r['fmu']:8.1f} {r['fmu'] - r['core']:9.1f} "
                  f"{1e3 / r['fmu']:16.1f}")


if __name__ == "__main__":
    main()
