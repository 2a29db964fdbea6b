"""Rank the candidate missing effects by evidence (``mrm-cosim diagnose``).

Method (see ``candidates.py`` for the regressors, ``residuals.py`` for the residuals):

1. Residuals of the model and every candidate's columns are smoothed by the same zero-phase
   filter, trimmed at the ends and decimated; each channel is divided by the level that sensor
   noise alone gives it (:func:`~mrm_cosim.diagnosis.residuals.noise_level`, simulated through
   the same pipeline), so the link, motor and current rows are measured in units of what their
   sensors explain.
2. Forward selection: in each round every candidate not yet chosen is fitted (by linear least
   squares, best variant of its grid) together with the base (one constant per channel) and the
   effects chosen so far; the one with the largest test statistic enters if it passes; after each
   entry every earlier pick is tested again and dropped if it no longer passes.
3. The test is an F statistic corrected for autocorrelation (HAC-like): the residuals'
   integrated autocorrelation time ``tau_int`` (per channel) turns the N decimated samples into
   ``N_eff = N / tau_int`` independent ones; the p-value is Bonferroni-corrected over every
   variant of every candidate. An effect must also explain at least :data:`MIN_FRACTION` of what
   is left, so that a statistically sure but physically negligible term is not reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from mrm_cosim.diagnosis.candidates import CANDIDATES, Variant, make_context
from mrm_cosim.diagnosis.residuals import (
    SMOOTH_WINDOW,
    channels,
    estimate_signals,
    modules,
    noise_level,
    smooth,
)
from mrm_cosim.params import ArmParams, Effects

DECIMATE = 10
#: family-wise false-alarm level of the whole diagnosis
ALPHA = 1e-3
#: an accepted effect explains at least this fraction of the remaining weighted residual
MIN_FRACTION = 0.05


@dataclass
class Prepared:
    y: np.ndarray  # stacked weighted residual (C*n)
    base: np.ndarray  # stacked base columns
    variants: dict[str, list[tuple[Variant, np.ndarray]]]  # stacked columns per variant
    n_eff: float
    n: int
    scale: np.ndarray
    tau_int: np.ndarray
    h: float
    joints: int = 2


#: samples within this many seconds of a motor-speed reversal are left out (see
#: :func:`_away_from_reversals`)
REVERSAL_GUARD = 0.015


def _away_from_reversals(sig, arm, idx: np.ndarray) -> np.ndarray:
    """Mask of decimated samples away from motor reversals.

    Friction switches sign within ``eps_w`` of zero speed, far faster than any speed estimate
    from quantized encoders can follow; the residual there is an estimation artefact (on
    nominal data it held most of the structure the hysteresis candidate could fit).
    """
    n = sig.n
    w = sig.x[:, 3 * n:4 * n] / np.array([m.gamma for m in modules(arm)])
    near = np.zeros(len(w), dtype=bool)
    g = int(round(REVERSAL_GUARD / sig.h))
    for j in range(n):
        flips = np.flatnonzero(np.diff(np.sign(w[:, j])) != 0)
        for k in flips:
            near[max(0, k - g):k + g + 1] = True
    return ~near[idx]


def noise_scale(rd: np.ndarray) -> np.ndarray:
    """Per-channel noise level of the decimated residual, robust to the effects themselves.

    Missing effects vary slowly compared with the 10 ms between decimated samples, the
    encoders' and current sensor's noise does not: the median absolute first difference
    (scaled to a standard deviation) sees mostly the noise. Weighting by it, rather than by each
    channel's total spread, lets a channel that carries an effect count for what it shows.
    """
    d = np.diff(rd, axis=0)
    s = 1.4826 * np.median(np.abs(d - np.median(d, axis=0)), axis=0) / np.sqrt(2.0)
    tot = rd.std(axis=0)
    s = np.where(s > 0, s, tot)
    s[s == 0] = 1.0
    return s


def _tau_int(r: np.ndarray, max_lag: int = 200) -> float:
    """Integrated autocorrelation time (in samples), summed until the correlation first
    drops below 0.05."""
    r = r - r.mean()
    v = float(np.dot(r, r))
    if v == 0:
        return 1.0
    tau = 1.0
    for k in range(1, min(max_lag, len(r) // 4)):
        rho = float(np.dot(r[:-k], r[k:])) / v
        if rho < 0.05:
            break
        tau += 2 * rho
    return tau


def _stack_cols(g: np.ndarray, smoother, scale: np.ndarray) -> np.ndarray:
    """N x C x m unsmoothed columns -> (C n) x m stacked, smoothed, decimated, weighted.

    ``smoother`` is the sparse matrix of the residual smoothing evaluated at the decimated
    samples only (they stay a window away from the ends, where it equals :func:`smooth`): a
    full-length filter of every column took 13 of 49 s of a profiled diagnosis.
    """
    n_all, c, m = g.shape
    gs = (smoother @ g.reshape(n_all, c * m)).reshape(-1, c, m) / scale[None, :, None]
    return gs.transpose(1, 0, 2).reshape(-1, m)


def _smoother(n_all: int, idx: np.ndarray):
    from scipy.signal import savgol_coeffs
    from scipy.sparse import csr_matrix

    coef = savgol_coeffs(SMOOTH_WINDOW, 2)  # symmetric, so correlation = convolution
    half = SMOOTH_WINDOW // 2
    rows = np.repeat(np.arange(len(idx)), SMOOTH_WINDOW)
    cols = (idx[:, None] + np.arange(-half, half + 1)[None, :]).ravel()
    vals = np.tile(coef, len(idx))
    return csr_matrix((vals, (rows, cols)), shape=(len(idx), n_all))


def prepare(data: dict[str, np.ndarray], arm=None, effects: Effects | None = None,
            candidates: list[str] | None = None) -> Prepared:
    """The weighted residual, the base and every candidate's stacked columns (method step 1).

    ``arm``: the 2-DOF :class:`~mrm_cosim.params.ArmParams` (default: the reference arm) with
    ``effects``, or an N-joint :class:`~mrm_cosim.arm.Arm` carrying its effects per joint.
    """
    from mrm_cosim.arm import Arm

    arm = arm or ArmParams()
    effects = None if isinstance(arm, Arm) else (effects or Effects())
    sig = estimate_signals(data)
    ctx = make_context(sig, arm, effects)
    r = smooth(ctx.base_residual)
    n_all = len(sig.t)
    edge = SMOOTH_WINDOW
    idx = np.arange(edge, n_all - edge, DECIMATE)
    if REVERSAL_GUARD > 0:
        idx = idx[_away_from_reversals(sig, arm, idx)]
    rd = r[idx]
    rd = rd - rd.mean(axis=0)
    scale = noise_level(data, arm, effects, idx)
    yw = rd / scale
    n = len(idx)
    nc = yw.shape[1]  # 3 channels per joint
    y = yw.T.ravel()
    base = np.zeros((nc * n, nc))
    for c in range(nc):
        base[c * n:(c + 1) * n, c] = 1.0
    tau = np.array([_tau_int(yw[:, c]) for c in range(nc)])
    n_eff = float(np.sum(n / tau))
    variants = {}
    sm = _smoother(n_all, idx)
    for name in candidates or list(CANDIDATES):
        variants[name] = [(v, _stack_cols(v.columns, sm, scale)) for v in CANDIDATES[name](ctx)]
    return Prepared(y=y, base=base, variants=variants, n_eff=n_eff, n=nc * n, scale=scale,
                    tau_int=tau, h=sig.h, joints=sig.n)


def _rss(y: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
    """Least squares through the normal equations of unit-norm columns (a tall SVD per test
    took 18 of 49 s of a profiled diagnosis)."""
    norm = np.sqrt(np.einsum("ij,ij->j", x, x))
    norm[norm == 0] = 1.0
    xn = x / norm
    a = xn.T @ xn
    b = xn.T @ y
    try:
        beta = np.linalg.solve(a + 1e-12 * np.eye(len(a)), b)
    except np.linalg.LinAlgError:
        beta = np.linalg.lstsq(a, b, rcond=None)[0]
    e = y - xn @ beta
    return float(e @ e), beta / norm


def _test(pr: Prepared, x0: np.ndarray, cols: np.ndarray, n_tests: int):
    rss0, _ = _rss(pr.y, x0)
    x1 = np.hstack([x0, cols])
    rss1, beta = _rss(pr.y, x1)
    m = cols.shape[1]
    df2 = max(pr.n_eff - x1.shape[1], 1.0)
    f = ((rss0 - rss1) / m) / max(rss1 / df2, 1e-300)
    p = float(stats.f.sf(f, m, df2))
    p_adj = min(1.0, p * n_tests)
    frac = (rss0 - rss1) / rss0 if rss0 > 0 else 0.0
    return f, p_adj, frac, beta[x0.shape[1]:], rss1


def _best_variant(pr: Prepared, name: str, x0: np.ndarray, n_tests: int):
    best = None
    for v, cols in pr.variants[name]:
        if not np.any(cols):
            continue
        res = _test(pr, x0, cols, n_tests)
        if best is None or res[0] > best[1][0]:
            best = (v, res, cols)
    return best


def _params(v: Variant, beta: np.ndarray) -> dict[str, float]:
    out = {k: float(b) for k, b in zip(v.names, beta, strict=True)}
    out.update({f"shape_{k}": float(val) for k, val in v.shape.items()})
    return out


def diagnose(data: dict[str, np.ndarray], arm=None, effects: Effects | None = None,
             alpha: float = ALPHA, min_fraction: float = MIN_FRACTION) -> dict:
    """Rank the vocabulary's effects by evidence; returns the JSON-ready result.

    ``arm``: the 2-DOF :class:`~mrm_cosim.params.ArmParams` (default: the reference arm) with
    ``effects``, or an N-joint :class:`~mrm_cosim.arm.Arm` (its effects per joint) for a file
    with columns ``_1.._N``; the channels are then :func:`~mrm_cosim.diagnosis.residuals.channels`
    of N.
    """
    pr = prepare(data, arm, effects)
    n_tests = sum(len(v) for v in pr.variants.values())
    chosen: list[tuple[str, Variant, np.ndarray]] = []
    marginal: dict[str, dict] = {}
    unident: dict[str, str] = {}
    for name in pr.variants:
        best = _best_variant(pr, name, pr.base, n_tests)
        if best is None:
            unident[name] = "not identifiable with this data: its regressors vanish"
            continue
        v, (f, p, frac, beta, _), _ = best
        marginal[name] = {"effect": name, "score": float(f), "p_value": p,
                          "explained_fraction": float(frac), "variant": v.label,
                          "parameters": _params(v, beta)}

    def design(exclude: str | None = None) -> np.ndarray:
        return np.hstack([pr.base] + [c for nm, _, c in chosen if nm != exclude])

    rounds = []
    for _ in range(len(pr.variants)):
        x0 = design()
        trial = []
        for name in pr.variants:
            if name in unident or any(name == c[0] for c in chosen):
                continue
            best = _best_variant(pr, name, x0, n_tests)
            if best is not None:
                trial.append((best[1][0], name, best))
        if not trial:
            break
        trial.sort(key=lambda t: -t[0])
        f, name, (v, (f, p, frac, beta, _), cols) = trial[0]
        rounds.append({"effect": name, "score": float(f), "p_value": p,
                       "explained_fraction": float(frac)})
        if p >= alpha or frac < min_fraction:
            break
        chosen.append((name, v, cols))
        # re-test the earlier picks given the new one
        for old in [c[0] for c in chosen[:-1]]:
            x_wo = design(exclude=old)
            cols_old = next(c for nm, _, c in chosen if nm == old)
            _, p_o, frac_o, _, _ = _test(pr, x_wo, cols_old, n_tests)
            if p_o >= alpha or frac_o < min_fraction:
                chosen = [c for c in chosen if c[0] != old]
    # final conditional figures for the chosen effects
    final = {}
    for name, v, cols in chosen:
        f, p, frac, beta, _ = _test(pr, design(exclude=name), cols, n_tests)
        final[name] = {"score": float(f), "p_value": p, "explained_fraction": float(frac),
                       "variant": v.label, "parameters": _params(v, beta)}
    # every other candidate given the chosen ones: why it was not chosen (the verdict's
    # runners-up; with nothing chosen this repeats the marginal test)
    given: dict[str, dict] = {}
    x_all = design()
    for name in pr.variants:
        if name in unident or name in final:
            continue
        best = _best_variant(pr, name, x_all, n_tests)
        if best is None:
            continue
        v, (f, p, frac, beta, _), _ = best
        reason = ("p_value" if p >= alpha else "fraction" if frac < min_fraction
                  else "outranked")
        given[name] = {"given": [nm for nm, _, _ in chosen], "score": float(f), "p_value": p,
                       "explained_fraction": float(frac), "variant": v.label,
                       "rejected_by": reason}
    # ranked by entry: the first pick has the most evidence on its own. (Ranking by the final
    # conditional score put a small term first when an effect of another form than the
    # candidates' is explained in part by several of them: each takes some of the main one's
    # conditional score, none its own.)
    order = [name for name, _, _ in chosen]
    cands = []
    for name in pr.variants:
        if name in unident:
            cands.append({"effect": name, "score": 0.0, "explained_fraction": 0.0,
                          "parameters": {}, "identifiable": False, "note": unident[name]})
            continue
        c = dict(marginal[name])
        c["identifiable"] = True
        c["missing"] = name in final
        if name in final:
            c["conditional"] = final[name]
        elif name in given:
            c["given_missing"] = given[name]
        cands.append(c)
    rank = {name: i for i, name in enumerate(order)}
    cands.sort(key=lambda c: (not c.get("missing", False), rank.get(c["effect"], 0),
                              -c["score"]))
    rss_base, _ = _rss(pr.y, pr.base)
    rss_all, _ = _rss(pr.y, design()) if chosen else (rss_base, None)
    return {
        "missing_effects": order or ["none"],
        "candidates": cands,
        "selection_rounds": rounds,
        "fit": {
            "channels": list(channels(pr.joints)),
            "residual_scale": pr.scale.tolist(),
            "tau_int_samples": (pr.tau_int * DECIMATE).tolist(),
            "n_effective": pr.n_eff,
            "explained_by_missing_effects": float(1 - rss_all / rss_base) if rss_base else 0.0,
        },
        "method": {"alpha": alpha, "min_fraction": min_fraction, "tests": n_tests,
                   "rejected_by": {"p_value": "not significant at alpha given the chosen "
                                              "effects (Bonferroni over all tests)",
                                   "fraction": "explains less than min_fraction of what the "
                                               "chosen effects leave",
                                   "outranked": "passes, but a stronger candidate failed "
                                                "first and ended the selection"},
                   "decimate": DECIMATE, "smooth_window": SMOOTH_WINDOW},
    }
