"""N-joint plant speed: real-time factor of the chain core and of the MRMPlant FMU built from
an arm file, for 2 (the reference arm), 3 and 6 joints, against today's 2-DOF plant.

Run: ``.venv/bin/python benchmarks/arm_plant_speed.py [--seconds 20] [--repeat 3]``.
Prints, per arm, the wall time and real-time factor (simulated seconds per wall second) of the
core in batch (``chain.simulate``) and of the FMU under a lean fmpy ``FMU2Slave`` loop (set N
inputs, doStep, get 2N outputs: q_i and tau_f_i) and with the same FMI calls from a compiled
loop (as the master's compiled engine makes them), each the best of ``--repeat`` rounds; the
rounds interleave today's 2-DOF plant and the chain, so the 2-DOF pair is a paired run. Targets
(issue 13): the 6-joint plant FMU at >= 20x real time; the chain on the reference arm no more
than 10 % slower than today's 2-DOF plant. The torque is a sum of sinusoids per joint (a
fraction of each module's torque limit), so the joints move and reverse. Also printed per arm:
the mean RK4 sub-steps per sample and the samples whose count a friction floor set (a joint
reversing or sticking): counts, unlike times, do not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import fmpy
import numba as nb
import numpy as np

from mrm_cosim.arm import default_arm_path, load_arm
from mrm_cosim.fmi.build import build_fmu, build_plant_for_arm
from mrm_cosim.params import ArmParams, pack
from mrm_cosim.plant import chain
from mrm_cosim.plant import dynamics as d2

EXAMPLE_3 = Path(default_arm_path()).with_name("example_3joint.toml")

SIX_JOINTS = """
name = "bench_6joint"
[module.big]
gamma = 100.0
[module.mid]
gamma = 80.0
I_m = 2.0e-6
k_f0 = 1200.0
c_f = 0.4
k_w0 = 0.3
tau_max = 0.08
K_t = 0.025
[module.wrist]
gamma = 50.0
I_m = 1.0e-6
k_f0 = 600.0
c_f = 0.8
k_w0 = 0.2
f_c = 0.002
f_s = 0.001
b = 0.002
K_t = 0.015
tau_max = 0.05
""" + "".join(f'[[joint]]\nmodule = "{m}"\n' for m in ("big", "big", "mid", "mid", "wrist",
                                                       "wrist")) + "".join(
    f"[[link]]\nm = {m}\nl = {ln}\nlc = {lc}\nI = {i}\nm_a = {ma}\n"
    for m, ln, lc, i, ma in ((1.2, 0.30, 0.15, 0.009, 0.6), (0.9, 0.28, 0.13, 0.006, 0.45),
                             (0.7, 0.22, 0.10, 0.003, 0.35), (0.5, 0.18, 0.08, 0.0015, 0.25),
                             (0.35, 0.12, 0.06, 0.0006, 0.2), (0.2, 0.08, 0.04, 0.0002, 0.0)))


def torque(arm, n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    cols = [j.tau_max * (0.25 * np.sin(2 * np.pi * (0.5 + 0.2 * i) * t)
                         + 0.15 * np.sin(7.1 * t + i))
            for i, j in enumerate(arm.joints)]
    return np.ascontiguousarray(np.column_stack(cols))


def _slave_loop(fmu: str, tau: np.ndarray) -> float:
    from fmpy.fmi2 import FMU2Slave

    n_j = tau.shape[1]
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(fmu),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    ins = [vr[f"tau_cmd_{i}"] for i in range(1, n_j + 1)]
    outs = [vr[f"{x}_{i}"] for x in ("q", "tau_f") for i in range(1, n_j + 1)]
    rows = tau.tolist()
    t0 = time.perf_counter()
    for k, row in enumerate(rows):
        s.setReal(ins, row)
        s.doStep(k * 1e-3, 1e-3)
        s.getReal(outs)
    wall = time.perf_counter() - t0
    s.terminate()
    s.freeInstance()
    return wall


@nb.njit
def _compiled(set_r, do, get_r, comp, vin, vout, tau, buf_out, n_in, n_out, k0):
    # k0: the sample the rows start at (the FMU refuses a step that is not at its time)
    for k in range(tau.shape[0]):
        row = tau[k]
        if set_r(comp, vin.ctypes.data, np.uintp(n_in), row.ctypes.data) > 1:
            return k
        if do(comp, (k0 + k) * 1e-3, 1e-3, np.intc(1)) > 1:
            return k
        if get_r(comp, vout.ctypes.data, np.uintp(n_out), buf_out.ctypes.data) > 1:
            return k
    return tau.shape[0]


def _compiled_loop(fmu: str, tau: np.ndarray) -> float:
    """The same FMI calls from a compiled loop, as the master's compiled engine makes them
    (benchmarks/plant_speed.py): what the FMU costs a host without Python around it."""
    from fmpy.fmi2 import FMU2Slave

    from mrm_cosim.cosim.compiled import SIG_DO, SIG_IO, CFunction

    n_j = tau.shape[1]
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(fmu),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    ins = np.array([vr[f"tau_cmd_{i}"] for i in range(1, n_j + 1)], np.uint32)
    outs = np.array([vr[f"{x}_{i}"] for x in ("q", "tau_f") for i in range(1, n_j + 1)],
                    np.uint32)
    f = s._functions  # noqa: SLF001 - the raw ctypes functions, as the master takes them
    args = (CFunction(f["fmi2SetReal"], SIG_IO), CFunction(f["fmi2DoStep"], SIG_DO),
            CFunction(f["fmi2GetReal"], SIG_IO), np.uintp(s.component), ins, outs)
    _compiled(*args, np.ascontiguousarray(tau[:2]), np.zeros(2 * n_j), n_j, 2 * n_j, 0)
    t0 = time.perf_counter()
    done = _compiled(*args, np.ascontiguousarray(tau[2:]), np.zeros(2 * n_j), n_j, 2 * n_j, 2)
    wall = time.perf_counter() - t0
    if done != tau.shape[0] - 2:
        raise RuntimeError(f"FMI call failed at step {done}")
    s.terminate()
    s.freeInstance()
    return wall * tau.shape[0] / (tau.shape[0] - 2)


def substeps(arm, tau: np.ndarray) -> tuple[float, float]:
    """Mean sub-steps per sample of the plant's scheme under ``tau``, and the fraction of
    samples whose count is above the larger of ``n_coarse`` and the stiffness floor (a
    friction floor, or ``n_sub``, set it)."""
    n = arm.n
    p = chain.pack(arm)
    x = chain.initial_state(n, gamma=chain.gammas(arm))
    hint, ws, tm = np.zeros(4 * n), chain.work_space(n), np.empty(n)
    total = raised = 0
    for k in range(tau.shape[0]):
        chain.motor_torque_into(tau[k], p, tm)
        stiff = chain.stiff_substeps(p, hint, arm.h_s)  # the hint of the sample's start
        m = chain.step_ws(k * arm.h_s, x, tm, p, arm.h_s, d2.N_SUB, d2.N_COARSE, hint, ws)
        total += m
        raised += m > max(stiff, d2.N_COARSE)
    return total / tau.shape[0], raised / tau.shape[0]


def machine_ms() -> float:
    """Best wall time (ms) of a fixed workload, as benchmarks/plant_speed.py."""
    a = np.random.default_rng(0).standard_normal(200_000)
    best = math.inf
    for _ in range(20):
        t0 = time.perf_counter()
        np.sin(a).sum()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    s = a.seconds
    n = int(round(s * 1000))
    speed = machine_ms()
    best: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        six = d / "six.toml"
        six.write_text(SIX_JOINTS)
        arms = {"2 joints (reference arm file)": default_arm_path(), "3 joints": EXAMPLE_3,
                "6 joints": six}
        fmus = {"today's 2-DOF plant": str(build_fmu("mrm_plant.py", d / "today"))}
        for label, f in arms.items():
            fmus[label] = str(build_plant_for_arm(f, d / label.split()[0]))
        loaded = {label: load_arm(f) for label, f in arms.items()}
        loaded["today's 2-DOF plant"] = loaded["2 joints (reference arm file)"]
        p2 = pack(ArmParams())
        for _ in range(a.repeat):
            for label, fmu in fmus.items():
                arm = loaded[label]
                tau = torque(arm, n)
                if label.startswith("today"):
                    d2.simulate(np.zeros(10), 0.0, tau[:10], p2, d2.N_SUB)
                    t0 = time.perf_counter()
                    _, _, done = d2.simulate(np.zeros(10), 0.0, tau, p2, d2.N_SUB)
                else:
                    p = chain.pack(arm)
                    x0 = chain.initial_state(arm.n)
                    chain.simulate(x0, 0.0, tau[:10], p, d2.N_SUB)
                    t0 = time.perf_counter()
                    _, _, done = chain.simulate(x0, 0.0, tau, p, d2.N_SUB)
                wall = time.perf_counter() - t0
                if done != n:
                    raise RuntimeError(f"{label}: diverged at sample {done}")
                key = f"{label}: core batch"
                best[key] = min(wall, best.get(key, math.inf))
                key = f"{label}: FMU, FMU2Slave loop"
                best[key] = min(_slave_loop(fmu, tau), best.get(key, math.inf))
                key = f"{label}: FMU, compiled loop"
                best[key] = min(_compiled_loop(fmu, tau), best.get(key, math.inf))
    print(f"N-joint plant speed, {s:g} s simulated at h_s = 1 ms; best of {a.repeat} rounds")
    print(f"{'what':52s} {'wall s':>8s} {'x real time':>12s} {'us/step':>8s}")
    for label, wall in best.items():
        print(f"{label:52s} {wall:8.3f} {s / wall:12.1f} {wall / n * 1e6:8.1f}")
    for label, arm in loaded.items():
        if not label.startswith("today"):
            mean, raised = substeps(arm, torque(arm, n))
            print(f"{label}: {mean:.2f} RK4 sub-steps per sample; {100 * raised:.1f} % of the"
                  " samples raised above the stiffness floor by a joint reversing or sticking")
    for host in ("FMU2Slave loop", "compiled loop"):
        wall = best[f"6 joints: FMU, {host}"]
        print(f"target: the 6-joint plant FMU at >= 20x real time, {host}: {s / wall:.1f}x, "
              + ("met" if s / wall >= 20.0 else "missed"))
    for host in ("FMU2Slave loop", "compiled loop"):
        t2 = best[f"today's 2-DOF plant: FMU, {host}"]
        c2 = best[f"2 joints (reference arm file): FMU, {host}"]
        print(f"chain FMU on the reference arm vs today's 2-DOF FMU, {host}: "
              f"{100 * (c2 / t2 - 1):+.1f} % wall")
    t2 = best["today's 2-DOF plant: core batch"]
    c2 = best["2 joints (reference arm file): core batch"]
    print(f"chain core vs today's 2-DOF core (batch): {100 * (c2 / t2 - 1):+.1f} % wall")
    print(f"machine speed: reference workload {speed:.2f} ms before, {machine_ms():.2f} ms after"
          " (2.3 ms at the quickest seen on the 2-core workplace machine)")


if __name__ == "__main__":
    main()
