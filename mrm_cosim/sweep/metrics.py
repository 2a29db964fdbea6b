"""Metrics of one closed-loop run, per joint, as the benchmarks compute them.

The loop is found from the wiring: the ``MRMPlant`` instance, for each joint ``j`` the
``DecentralizedController`` driving ``plant.tau_cmd_j``, the instance driving that controller's
``q_d`` (the trajectory) and the ``RarkfEstimator`` fed by ``plant.current_j``. The variables the
metrics need are added to the scenario's record list (:func:`add_records`).

Per joint ``j``, over ``t >= settle`` (after the start-up) unless said:

=================  ================================================================
``e_max_j``        max ``|q_j - q_d_j|`` of the true link angle (rad)
``e_rms_j``        RMS of ``q_j - q_d_j`` (rad), as ``benchmarks/tracking.py``
``tau_err_rms_j``  RMS of ``tau_hat_j - tau_f_j``, estimate against the true torque (Nm)
``r_peak_j``       max ``|r_j|``, the controller's own ``r = e_dot + lambda e`` (rad/s)
``r_bound_j``      the ultimate bound of eq. (51),
                   :func:`mrm_cosim.controller.ultimate_bound` of the controller's
                   parameters (``delta0 = 0``); the same formula for the PD baseline,
                   whose run is then measured against the robust law's guarantee
``r_ratio_j``      ``r_peak_j / r_bound_j`` (inside the bound: <= 1)
``sat_time_j``     time with ``|tau_cmd_j| >= tau_max`` over the whole run (s)
=================  ================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JointLoop:
    """Where the signals of joint ``j`` come from (instance names)."""

    j: int
    plant: str
    controller: str
    q_d: tuple[str, str]
    estimator: str | None


def find_loop(scenario, infos: dict) -> list[JointLoop]:
    """The joints of the closed loop of a scenario (see the module doc); empty if it has no
    ``MRMPlant`` or no controller driving it."""
    models = {n: i.model_identifier for n, i in infos.items()}
    plants = [n for n, m in models.items() if m == "MRMPlant"]
    if len(plants) != 1:
        return []
    plant = plants[0]
    src = {(c.dst, c.inp): (c.src, c.out) for c in scenario.connections}
    out: list[JointLoop] = []
    for j in (1, 2):
        drv = src.get((plant, f"tau_cmd_{j}"))
        if drv is None or models.get(drv[0]) != "DecentralizedController":
            continue
        ctrl = drv[0]
        q_d = src.get((ctrl, "q_d"))
        if q_d is None:
            continue
        est = next((c.dst for c in scenario.connections
                    if (c.src, c.out) == (plant, f"current_{j}")
                    and models.get(c.dst) == "RarkfEstimator"), None)
        out.append(JointLoop(j, plant, ctrl, q_d, est))
    return out


def needed(loops: list[JointLoop]) -> list[tuple[str, str]]:
    """Variables the metrics read."""
    out: list[tuple[str, str]] = []
    for lp in loops:
        out += [(lp.plant, f"q_{lp.j}"), lp.q_d, (lp.controller, "r"),
                (lp.controller, "tau_cmd")]
        if lp.estimator:
            out += [(lp.plant, f"tau_f_{lp.j}"), (lp.estimator, "tau_hat")]
    return out


def add_records(scenario, loops: list[JointLoop]) -> None:
    """Add the variables of :func:`needed` to ``scenario.record`` (in place, no duplicates)."""
    for v in needed(loops):
        if v not in scenario.record:
            scenario.record.append(v)


def metric_names(loops: list[JointLoop]) -> list[str]:
    """Column names of :func:`compute`, in order."""
    names = []
    for stem in ("e_max", "e_rms", "tau_err_rms", "r_peak", "r_bound", "r_ratio", "sat_time"):
        names += [f"{stem}_{lp.j}" for lp in loops]
    return names


def default_settle(duration: float) -> float:
    """Start-up excluded from the metrics: 2 s (the benchmarks'), at most half the run."""
    return min(2.0, 0.5 * duration)


def compute(res, scenario, loops: list[JointLoop], settle: float) -> dict[str, float]:
    """The metrics of a finished run.

    Parameters
    ----------
    res
        :class:`~mrm_cosim.cosim.Results` with the variables of :func:`needed` recorded.
    scenario
        The scenario as run (its controller parameters give the bound and ``tau_max``).
    loops
        :func:`find_loop` of the scenario.
    settle
        Start of the window of the tracking, estimate and ``r`` metrics (s).

    Returns
    -------
    dict
        ``name -> value`` for every name of :func:`metric_names`; NaN where the window is
        empty.
    """
    from mrm_cosim.controller import ControllerParams, ultimate_bound

    t = np.asarray(res.time)
    win = t >= settle - 1e-12
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    vals: dict[str, float] = {}

    def col(inst: str, var: str) -> np.ndarray:
        return np.asarray(res.columns[f"{inst}.{var}"], dtype=float)

    def stat(x: np.ndarray, how: str) -> float:
        x = x[win]
        if not len(x):
            return math.nan
        return float(np.max(np.abs(x))) if how == "max" else float(np.sqrt(np.mean(x * x)))

    for lp in loops:
        j = lp.j
        e = col(lp.plant, f"q_{j}") - col(*lp.q_d)
        vals[f"e_max_{j}"] = stat(e, "max")
        vals[f"e_rms_{j}"] = stat(e, "rms")
        if lp.estimator:
            vals[f"tau_err_rms_{j}"] = stat(col(lp.estimator, "tau_hat")
                                            - col(lp.plant, f"tau_f_{j}"), "rms")
        else:
            vals[f"tau_err_rms_{j}"] = math.nan
        vals[f"r_peak_{j}"] = stat(col(lp.controller, "r"), "max")
        pars = {k: v for k, v in scenario.components[lp.controller].parameters.items()}
        cp = ControllerParams.from_values(pars)
        bound = ultimate_bound(cp)
        vals[f"r_bound_{j}"] = float(bound)
        vals[f"r_ratio_{j}"] = (vals[f"r_peak_{j}"] / bound if bound > 0 else math.inf)
        tau = np.abs(col(lp.controller, "tau_cmd"))
        vals[f"sat_time_{j}"] = float(np.count_nonzero(tau >= cp.tau_max * (1 - 1e-9)) * dt)
    return {k: vals[k] for k in metric_names(loops)}
