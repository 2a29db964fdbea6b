"""Other masters on an exported SSP: libcosim (libcosimpy) and ecos (ecospy), for comparison
with :class:`~mrm_cosim.cosim.master.Master` and for the speed benchmark.

Run each in its own process (``python -m mrm_cosim.cosim.hosts libcosim FILE.ssp OUT.csv``):
libcosim aborts its host on some FMU errors and a failed pythonfmu FMU can crash it later.
Both hosts step Jacobi-style (every instance steps from the values of the previous
communication point), like our master with ``algorithm = "jacobi"``. The rows written are
those at the communication points ``1..n`` (after each step); row 0 is not observable the same
way in both.
"""

from __future__ import annotations

import gc
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mrm_cosim.cosim.ssp import _EXTRACTED, _cleanup, drop_system_connections, extract_ssp, load_ssp


def _component_only_copy(ssp: str | Path) -> Path:
    """An extracted copy of ``ssp`` without the connections to the system's own connectors:
    libcosim ("No such node (<xmlattr>.endElement)") and ecos ("No element named: plant")
    refuse them (libcosimpy 0.0.x, ecospy 0.7)."""
    src = Path(ssp)
    if src.is_dir():
        folder = Path(tempfile.mkdtemp(prefix="mrm-ssp-"))
        _EXTRACTED.append(str(folder))
        shutil.copytree(src, folder, dirs_exist_ok=True)
    else:
        folder = extract_ssp(src)
    drop_system_connections(folder / "SystemStructure.ssd")
    return folder


def run_libcosim(ssp: str | Path, stop_time: float | None = None, *,
                 record: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """Run an SSP with libcosim; returns time (points 1..n), recorded columns and the wall
    time of the stepping (with ``record=False`` one ``simulate_until``, nothing recorded)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    sc = load_ssp(ssp)
    ex = CosimExecution.from_ssp_file(str(_component_only_copy(ssp)))
    stop = sc.stop_time if stop_time is None else stop_time
    n = int(round((stop - sc.start_time) / sc.step))
    idx = {name: ex.slave_index_from_instance_name(name) for name in sc.components}
    vrs = {name: {v.name.decode(): (v.reference, v.type) for v in ex.slave_variables(i)}
           for name, i in idx.items()}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    cols = [f"{i}.{v}" for i, v in sc.record]
    data = np.zeros((n if record else 0, len(cols)))
    # group the recorded variables per slave and type for batched reads
    groups = []
    for j, (inst, var) in enumerate(sc.record):
        vr, typ = vrs[inst][var]
        groups.append((idx[inst], vr, int(typ), j))
    t0 = time.perf_counter()
    if record:
        from libcosimpy.CosimEnums import CosimVariableType

        real_t = int(CosimVariableType.REAL.value)
        for k in range(n):
            if not ex.step(1):
                raise RuntimeError(f"libcosim step {k} failed: {ex.status()}")
            for si, vr, typ, j in groups:
                if typ == real_t:
                    data[k, j] = obs.last_real_values(si, [vr])[0]
                else:
                    data[k, j] = obs.last_integer_values(si, [vr])[0]
    else:
        ns = int(round(sc.step * 1e9))
        if not ex.simulate_until(target_time=int(round(sc.start_time * 1e9)) + n * ns):
            raise RuntimeError(f"libcosim failed: {ex.status()}")
    wall = time.perf_counter() - t0
    del obs, ex
    gc.collect()
    t = sc.start_time + sc.step * np.arange(1, n + 1)
    return t, {c: data[:, j] for j, c in enumerate(cols)}, wall


def run_ecos(ssp: str | Path, stop_time: float | None = None, *,
             record: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """Run an SSP with ecos (ecospy); as :func:`run_libcosim`."""
    from ecospy import EcosSimulation

    sc = load_ssp(ssp)
    stop = sc.stop_time if stop_time is None else stop_time
    n = int(round((stop - sc.start_time) / sc.step))
    cols = [f"{i}.{v}" for i, v in sc.record]
    ids = [f"{i}::{v}" for i, v in sc.record]
    data = np.zeros((n if record else 0, len(cols)))
    sim = EcosSimulation(step_size=sc.step, ssp_path=str(_component_only_copy(ssp)))
    sim.init(parameter_set="initial")
    t0 = time.perf_counter()
    if record:
        get = sim.get_real
        for k in range(n):
            sim.step(1)
            data[k] = [get(i) for i in ids]
    else:
        sim.step(n)
    wall = time.perf_counter() - t0
    sim.terminate()
    sim.free()
    t = sc.start_time + sc.step * np.arange(1, n + 1)
    return t, {c: data[:, j] for j, c in enumerate(cols)}, wall


def main(argv: list[str] | None = None) -> int:
    """``python -m mrm_cosim.cosim.hosts {libcosim|ecos} FILE.ssp [OUT.csv] [--stop-time T]
    [--no-record]``: prints one JSON line with the wall time (and writes OUT.csv)."""
    import argparse

    from mrm_cosim.cosim.master import Results
    from mrm_cosim.cosim.record import write_csv

    ap = argparse.ArgumentParser(prog="python -m mrm_cosim.cosim.hosts")
    ap.add_argument("host", choices=["libcosim", "ecos"])
    ap.add_argument("ssp")
    ap.add_argument("out", nargs="?")
    ap.add_argument("--stop-time", type=float)
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args(argv)
    fn = run_libcosim if a.host == "libcosim" else run_ecos
    t, cols, wall = fn(a.ssp, a.stop_time, record=not a.no_record)
    if a.out:
        write_csv(Results(t, cols), a.out)
    sim = (t[-1] - t[0] + (t[1] - t[0] if len(t) > 1 else 0.0)) if len(t) else (
        (a.stop_time or load_ssp(a.ssp).stop_time) - load_ssp(a.ssp).start_time)
    print(json.dumps({"host": a.host, "wall": wall, "sim_time": float(sim),
                      "rows": int(len(t))}), flush=True)
    # measured: the ecos process sometimes aborts while the native libraries and the
    # pythonfmu interpreters are torn down at exit ("corrupted double-linked list"), after the
    # results are complete; leave without that teardown
    import os

    _cleanup()  # os._exit skips the atexit handler that removes the extracted archives
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
