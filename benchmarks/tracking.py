"""Tracking benchmark of the decentralized controller (docs/model.md section 7), in process.

Closed loop of :func:`mrm_cosim.monolithic.run_closed_loop` on the paper's experiment (0.5 rad,
0.5 Hz sinusoids on both joints, 1 s smooth start), RARKF torque estimate (method 4) unless
said. Prints the RMS and max of the true link error ``q_i - q_d_i`` after 2 s for: the robust
law vs the PD baseline; the three fed-back angles; nominal vs model error (controller and
estimator nominal stiffness -20 %, friction +30 %); loop delay 0..3 samples for the default
set and for ``ControllerParams.delay_robust()``; and the median time of one controller call.

Usage: ``python benchmarks/tracking.py [duration_s]`` (default 80 s, the paper's run).
"""

from __future__ import annotations

import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from mrm_cosim.controller import ControllerParams, JointController
from mrm_cosim.monolithic import run_closed_loop, tracking_errors

ME = {"stiffness": -0.2, "friction": 0.3}
CASES = [
    ("robust, corrected (default)", {}),
    ("PD on theta/gamma", {"controller_kind": "pd"}),
    ("robust, feedback motor/gamma", {"feedback": "motor"}),
    ("robust, feedback link encoder", {"feedback": "link"}),
    ("robust, estimator method 5", {"estimator_method": 5}),
    ("robust, model error k-20% f+30%", {"model_error": ME}),
    ("PD, model error k-20% f+30%", {"controller_kind": "pd", "model_error": ME}),
    ("robust, delay 1", {"delay_samples": 1}),
    ("robust, delay 2", {"delay_samples": 2}),
    ("robust, delay 3", {"delay_samples": 3}),
    ("robust, model error, delay 1", {"model_error": ME, "delay_samples": 1}),
] + [(f"delay_robust set, delay {d}", {"delay_samples": d, "robust_set": True}) for d in range(4)]


def _run(args):
    label, kw, duration = args
    kw = dict(kw)
    if kw.pop("robust_set", False):
        kw["controller_params"] = ControllerParams.delay_robust()
    kw.setdefault("estimator_method", 4)
    t0 = time.perf_counter()
    res = run_closed_loop(duration, **kw)
    return label, tracking_errors(res, 2.0), bool(res["diverged"]), time.perf_counter() - t0


def controller_step_time(n: int = 20000) -> float:
    c = JointController(ControllerParams(joint=2, k_p=0.002, rho_p2=0.001))
    times = []
    for k in range(n):
        t = k * 1e-3
        t0 = time.perf_counter()
        c.step(30.0 * t, 0.3 * t, 0.5, 0.3 * t, 0.3, 0.0)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 80.0
    print(f"closed loop, {duration:g} s run, errors of the true link angle after 2 s (rad)")
    print(f"{'case':36s} {'rms_1':>9s} {'max_1':>9s} {'rms_2':>9s} {'max_2':>9s}  wall")
    with ProcessPoolExecutor(2) as ex:
        for label, e, div, wall in ex.map(_run, [(lab, kw, duration) for lab, kw in CASES]):
            flag = " DIVERGED" if div else ""
            print(
                f"{label:36s} {e['rms_1']:9.2e} {e['max_1']:9.2e} {e['rms_2']:9.2e} "
                f"{e['max_2']:9.2e}  {wall:4.0f}s{flag}",
                flush=True,
            )
    print(f"median controller step: {controller_step_time() * 1e6:.1f} us")


if __name__ == "__main__":
    main()
