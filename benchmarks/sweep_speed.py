"""Speed of ``mrm-cosim sweep`` on a LocalCluster: 2 workers against 1, and the overhead per
sample against a direct run.

One LocalCluster of 2 worker processes (one thread each); both are warmed up first (a 10 ms run
of the scenario loads the numba caches). Then, paired, on the same cluster:

1. the sweep of ``--samples`` samples (16) of the paper scenario cut to ``--seconds`` (10 s),
   ``plant.k_f0=*uniform(0.9,1.1)``, ``plant.seed=randint(0,10**6)``, on ONE worker
   (``Sweep.run(on_workers=[...])``) and on both;
2. ``--direct`` (3) direct runs in this process of the same samples: load the scenario, set
   the values, run it with :class:`~mrm_cosim.cosim.Master` and compute the metrics, which is
   what a worker does minus the scheduling.

Prints the speed-up (target >= 1.7 x) and the overhead per sample, (1-worker sweep time / samples
- direct time per sample) / direct time per sample (target <= 10 %); and the same against the
mean ``task_time`` the worker measured around each sample in that sweep (load, run, metrics),
which is timed under the same load as the sweep. The machine's load average
is printed too: the figures mean little on a machine whose cores are busy with other work.

Usage: ``python benchmarks/sweep_speed.py [--seconds 10] [--samples 16] [--direct 3]``
"""

from __future__ import annotations

import argparse
import copy
import os
import shutil
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VARY = ["plant.k_f0=*uniform(0.9,1.1)", "plant.seed=randint(0,1000000)"]


def _warm(scenario) -> float:
    from mrm_cosim.cosim import Master

    t0 = time.perf_counter()
    Master(scenario, stop_time=0.01).run()
    return time.perf_counter() - t0


def _direct(scenario, values: dict, settle: float, stop_time: float) -> float:
    from mrm_cosim.cosim import Master
    from mrm_cosim.cosim.scenario import check_wiring
    from mrm_cosim.sweep import metrics

    t0 = time.perf_counter()
    sc = copy.deepcopy(scenario)
    for col, v in values.items():
        inst, par = col.split(".", 1)
        sc.components[inst].parameters[par] = v
    loops = metrics.find_loop(sc, check_wiring(sc))
    metrics.add_records(sc, loops)
    res = Master(sc, stop_time=stop_time).run()
    metrics.compute(res, sc, loops, settle)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated s per sample")
    ap.add_argument("--samples", type=int, default=16, help="samples per sweep")
    ap.add_argument("--direct", type=int, default=3, help="direct runs for the overhead")
    ap.add_argument("--fmu-dir", default=None, help="the project's FMUs (default: built)")
    args = ap.parse_args()

    from mrm_cosim.fmi.build import build_all
    from mrm_cosim.sweep import open_client, prepare_sweep

    tmp = Path(tempfile.mkdtemp(prefix="sweep-speed-"))
    fmu_dir = args.fmu_dir or str(tmp / "fmus")
    if not args.fmu_dir:
        build_all(fmu_dir)
    scen = REPO / "scenarios" / "paper_2dof.toml"

    def sweep(name: str):
        return prepare_sweep(scen, VARY, out=tmp / name, samples=args.samples, seed=1,
                             stop_time=args.seconds, fmu_dir=fmu_dir)

    sw1 = sweep("one")
    print(f"{args.samples} samples of {scen.name} cut to {args.seconds:g} s, vary {VARY}")
    print(f"load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} cores")
    client, cluster = open_client(workers=2)
    try:
        t0 = time.perf_counter()
        warm = client.run(_warm, sw1.scenario)
        print(f"warm-up of the 2 workers: {time.perf_counter() - t0:.1f} s "
              f"({', '.join(f'{v:.1f} s' for v in warm.values())} each)")
        one = next(iter(client.scheduler_info()["workers"]))
        t0 = time.perf_counter()
        r1 = sw1.run(client=client, on_workers=[one], plots=False)
        t_one = time.perf_counter() - t0
        t0 = time.perf_counter()
        r2 = sweep("two").run(client=client, plots=False)
        t_two = time.perf_counter() - t0
    finally:
        client.close()
        cluster.close()
    assert r1.failed == r2.failed == 0, "a sample failed"
    _warm(sw1.scenario)
    direct = [_direct(sw1.scenario, sw1.values[i], sw1.settle, args.seconds)
              for i in range(min(args.direct, len(sw1.values)))]
    t_direct = sum(direct) / len(direct)
    per = t_one / args.samples
    print(f"1 worker : {t_one:7.2f} s  ({per:.3f} s per sample)")
    print(f"2 workers: {t_two:7.2f} s  speed-up {t_one / t_two:.2f} x (target >= 1.7 x)")
    for name, r in (("1 worker", r1), ("2 workers", r2)):
        task = sorted(float(x["task_time"]) for x in r.rows)
        print(f"  task time per sample on the worker, {name}: median {task[len(task) // 2]:.3f} s"
              f" (if it grows with 2 workers, the 2 cores are not free for them)")
    print(f"direct run in process: {t_direct:.3f} s per sample (mean of {len(direct)}: "
          f"{', '.join(f'{d:.3f}' for d in direct)})")
    print(f"overhead per sample on 1 worker: {per - t_direct:+.3f} s = "
          f"{100 * (per - t_direct) / t_direct:+.1f} % of a direct run (target <= 10 %)")
    task = sum(float(r["task_time"]) for r in r1.rows) / len(r1.rows)
    print(f"same, against the samples' own task time on the worker ({task:.3f} s, measured in "
          f"the same sweep): {per - task:+.3f} s = {100 * (per - task) / task:+.1f} %")
    print(f"load average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
