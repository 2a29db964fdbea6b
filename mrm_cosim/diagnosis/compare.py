"""How well a model fits a measurement file, per signal, and where it fails (``mrm-cosim compare``).

Three views, all on the file's own input (the recorded ``tau_cmd``):

1. **Output error, re-anchored windows.** An open-loop replay of a whole file diverges within
   1-2 s on this arm (the Stribeck friction's negative damping), so the plant is restarted every
   :data:`WINDOW` seconds from the smoothed state estimate of ``residuals.estimate_signals`` at
   that sample (hysteresis states integrated along the measured torsion, zero without
   hysteresis) and driven by the recorded command for one window. The **unquantized** predicted
   ``theta``, ``q`` and torsion ``theta/gamma - q`` are compared with the measured (quantized)
   encoders; per signal ``fit % = 100 (1 - ||y - y_hat|| / ||y - y_hold||)`` against the naive
   predictor that holds the window's first measured value, and ``NRMSE = rms(y - y_hat) /
   std(y)``. The current is compared with ``clip(tau_cmd) / K_t`` (fit against its mean). With a
   ``tau_sensor_i`` column the predicted flexspline torque is compared too.
2. **Equation-error residuals** (``residuals.residuals``), each channel in units of its sensor
   noise level ``sqrt(kappa) * noise_scale`` (so that pure sensor noise has unit RMS; ``kappa``
   is derived per channel from the joints' sensor specifications, :func:`noise_kappa`):
   RMS and mean, whiteness (autocorrelation at lags 1..20 of the residual decimated by
   :data:`WHITE_DECIMATE` samples, the span of the two smoothing filters, so that filtered white
   noise is white again) and cross-correlation with the joint's ``tau_cmd`` (lags -20..20, positive
   lag = input leads) against the 95 % band ``+-1.96 / sqrt(N_eff)``.
3. **Where it fails.** Time windows where some channel leaves ``+-`` :data:`FAIL_THRESHOLD` noise
   levels (merged over gaps shorter than :data:`MERGE_GAP`, kept when at least
   :data:`MIN_FAIL_DURATION` long), and operating regimes per joint: the residual RMS inside
   vs outside velocity reversals, high vs low torque, high speed, each tercile of the joint
   position, plus the residual's power at harmonics 1..40 of the motor angle and its drift over
   time. A regime is flagged when the ratio exceeds :data:`RATIO_FLAG` (periodicity and drift
   have their own criteria, see :func:`_periodicity` and :func:`_drift`).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np
from scipy import stats

from mrm_cosim.arm import Arm
from mrm_cosim.diagnosis.diagnose import DECIMATE, noise_scale
from mrm_cosim.diagnosis.residuals import (
    SG_WINDOW,
    SMOOTH_WINDOW,
    Signals,
    _model_state,
    channels,
    estimate_signals,
    modules,
    noise_residual,
    residuals,
)
from mrm_cosim.params import EFFECT_PARAMS, ArmParams, Effects
from mrm_cosim.plant import chain, dynamics
from mrm_cosim.plant.dynamics import N_COARSE, N_SUB

#: realizations of the sensor noise behind :func:`noise_kappa`: the quantization error of a
#: slow signal is set by the random offset, so one realization's kappa scatters (nominal
#: 20 s files: motor 2 from 2.4 to 4.6); the mean of several is steadier
KAPPA_REALIZATIONS = 4


def noise_kappa(data: dict[str, np.ndarray], arm: ArmParams | Arm, effects: Effects | None,
                idx: np.ndarray, seed: int = 0) -> np.ndarray:
    """Per channel, the variance of pure sensor noise in the residual over what
    :func:`~mrm_cosim.diagnosis.diagnose.noise_scale` sees of it (first differences of the
    decimated residual miss the noise's slow part).

    Derived from each joint's sensor specification: the noise residual of
    :func:`~mrm_cosim.diagnosis.residuals.noise_residual` (encoder steps ``2 pi / N``, current
    noise ``sigma_i`` and ADC step ``lsb_i``) through the same decimation, averaged over
    :data:`KAPPA_REALIZATIONS`. On nominal 2-DOF files it gives about 1.2, 2.0, 3.0, 2.8, 2.0,
    2.0 (link 1, link 2, motor 1, motor 2, current 1, current 2), the ratios once measured on
    the synthetic and the independent reference experiments.
    """
    drs = noise_residual(data, arm, effects, idx, seed=seed, realizations=KAPPA_REALIZATIONS)
    k = [dr.var(axis=0) / noise_scale(dr - dr.mean(axis=0)) ** 2 for dr in drs]
    return np.mean(k, axis=0)


def _names(u: np.ndarray) -> tuple[str, ...]:
    """The channel names of a residual array (3 channels per joint)."""
    return channels(u.shape[1] // 3)

#: length of one re-anchored prediction window (s)
WINDOW = 0.1
#: decimation of the residual for the whiteness and input-correlation tests (samples): the span
#: of the derivative and residual smoothing filters
WHITE_DECIMATE = SG_WINDOW + SMOOTH_WINDOW - 1
N_LAGS = 20
#: order of the AR filter that whitens the input before the cross-correlation (Box-Jenkins
#: prewhitening: a smooth closed-loop command would otherwise widen the band many times)
PREWHITEN_ORDER = 5
#: a failure window: some channel beyond this many noise levels ...
FAIL_THRESHOLD = 3.0
#: ... for at least this long (s), after merging exceedances closer than MERGE_GAP (s)
MIN_FAIL_DURATION = 0.05
MERGE_GAP = 0.02
#: at most this many failure windows are listed (the largest peaks)
MAX_WINDOWS = 200
#: a regime is flagged when its residual RMS is this many times the RMS outside it
RATIO_FLAG = 1.5
#: ... or when its residual mean differs from the mean outside by this many noise levels (a bias
#: confined to the regime, e.g. a gravity error over a range of positions)
MEAN_SHIFT_FLAG = 1.0
#: ... and by this fraction of the channel's whole residual RMS (a large residual everywhere
#: shifts every regime's mean a little)
MEAN_SHIFT_RELATIVE = 0.5
#: joint speed (rad/s of w = theta_dot / gamma) below which a sample counts as a reversal
REVERSAL_SPEED = 0.2
#: samples this close (s) to a sign change of w are left out of the regime statistics: friction
#: switches within eps_w of zero speed, faster than the smoothed speed estimate can follow, and
#: the residual there is an estimation artefact (2-3 noise levels on nominal data; as
#: diagnose.REVERSAL_GUARD)
REVERSAL_GUARD = 0.02
N_HARMONICS = 40
#: periodicity is flagged when the top harmonic's power exceeds PERIODIC_FLAG times the average
#: harmonic power (white noise: the top of 40 exponential powers is ~4.3 times their mean, and
#: exceeds 10.6 times with probability ~1e-3), PERIODIC_CONTRAST times the power at the
#: half-integer orders beside it, and its amplitude is at least PERIODIC_MIN_AMP noise levels.
#: Measured at 20 s: nominal ratios 4.7-15.7 with contrasts 0.2-5.5 and amplitudes < 0.11;
#: cogging (harmonic 6) ratio 25-31, contrast 11-87, amplitude 0.9-1.5.
PERIODIC_FLAG = 10.0
PERIODIC_CONTRAST = 4.0
PERIODIC_MIN_AMP = 0.3
N_BLOCKS = 10
#: drift is flagged when a trend is significant at this (Bonferroni-corrected) level and moves
#: the residual by at least DRIFT_MIN_CHANGE noise levels over the file
DRIFT_ALPHA = 1e-3
DRIFT_MIN_CHANGE = 0.5


def _f(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _fl(a) -> list:
    return [_f(v) for v in np.asarray(a, dtype=float).ravel()]


# --------------------------------------------------------------------------------------------
# 1 output error on re-anchored windows


def window_predictions(data: dict[str, np.ndarray], arm: ArmParams | Arm,
                       effects: Effects | None, sig: Signals | None = None,
                       window: float = WINDOW) -> dict:
    """Plant predictions restarted every ``window`` s from the smoothed state estimate.

    Returns arrays over the file's N samples: ``theta_i``, ``q_i``, ``tau_f_i`` (predicted,
    unquantized), ``hold_k0`` (the first sample of each sample's window), ``starts`` (window
    first samples) and ``valid`` (False at sample 0 and where a window diverged).
    """
    sig = sig or estimate_signals(data)
    nj = sig.n
    p, x_est = _model_state(sig, arm, effects)
    plant = chain if isinstance(arm, Arm) else dynamics  # the N-joint chain or the 2-DOF plant
    n = len(sig.t)
    w = max(1, int(round(window / sig.h)))
    tau = np.ascontiguousarray(sig.tau_cmd_raw)
    pred = np.full((n, 5 * nj), np.nan)
    tf = np.full((n, nj), np.nan)
    hold = np.zeros(n, dtype=int)
    valid = np.zeros(n, dtype=bool)
    pred[0] = x_est[0]
    starts = np.arange(0, n - 1, w)
    diverged = 0
    for k0 in starts:
        m = min(w, n - 1 - k0)
        xs, tfs, done = plant.simulate(x_est[k0].copy(), float(sig.t[k0]), tau[k0:k0 + m], p,
                                       N_SUB, N_COARSE)
        pred[k0 + 1:k0 + 1 + done] = xs[1:done + 1]
        tf[k0 + 1:k0 + 1 + done] = tfs[1:done + 1]
        valid[k0 + 1:k0 + 1 + done] = True
        hold[k0 + 1:k0 + 1 + m] = k0
        if done < m:
            diverged += 1
    for j in range(nj):
        tf[0, j] = plant.transmission(x_est[0], p, j, 0.0)[0]
    out = {"starts": starts, "hold_k0": hold, "valid": valid, "window_samples": w,
           "n_diverged": diverged}
    for j, mod in enumerate(modules(arm)):
        i = j + 1
        out[f"q_{i}"] = pred[:, j]
        out[f"theta_{i}"] = pred[:, nj + j]
        out[f"torsion_{i}"] = pred[:, nj + j] / mod.gamma - pred[:, j]
        out[f"tau_f_{i}"] = tf[:, j]
    return out


def measured_signals(data: dict[str, np.ndarray], arm: ArmParams | Arm
                     ) -> dict[str, np.ndarray]:
    """Measured counterparts of the predicted signals (torsion as the dual encoders see it)."""
    out = {}
    for i, mod in enumerate(modules(arm), start=1):
        th = np.asarray(data[f"theta_meas_{i}"], dtype=float)
        q = np.asarray(data[f"q_meas_{i}"], dtype=float)
        out[f"theta_meas_{i}"] = th
        out[f"q_meas_{i}"] = q
        out[f"torsion_{i}"] = th / mod.gamma - q
    return out


#: (signal name, measured key, predicted key, unit)
def _signal_table(data) -> list[tuple[str, str, str, str]]:
    from mrm_cosim.diagnosis.residuals import joint_count

    rows = []
    for i in range(1, joint_count(data) + 1):
        rows += [(f"theta_meas_{i}", f"theta_meas_{i}", f"theta_{i}", "rad (motor)"),
                 (f"q_meas_{i}", f"q_meas_{i}", f"q_{i}", "rad"),
                 (f"torsion_{i}", f"torsion_{i}", f"torsion_{i}", "rad (link)")]
        if f"tau_sensor_{i}" in data:
            rows.append((f"tau_sensor_{i}", f"tau_sensor_{i}", f"tau_f_{i}", "Nm (link)"))
    return rows


def _fit_stats(y: np.ndarray, yhat: np.ndarray, yref: np.ndarray) -> dict:
    if len(y) == 0:  # no valid sample (a model that cannot predict any window): no figures
        return dict.fromkeys(("fit_percent", "nrmse", "rms_error", "rms_reference_error",
                              "max_abs_error"))
    e = y - yhat
    d = y - yref
    ne, nd = float(np.linalg.norm(e)), float(np.linalg.norm(d))
    sd = float(np.std(y))
    return {"fit_percent": _f(100.0 * (1.0 - ne / nd)) if nd > 0 else None,
            "nrmse": _f(np.sqrt(np.mean(e * e)) / sd) if sd > 0 else None,
            "rms_error": _f(np.sqrt(np.mean(e * e))),
            "rms_reference_error": _f(np.sqrt(np.mean(d * d))),
            "max_abs_error": _f(np.max(np.abs(e))) if len(e) else None}


def _window_fit(data, arm, pr: dict, meas: dict) -> dict:
    valid = pr["valid"]
    hold = pr["hold_k0"]
    sig_out = {}
    for name, mk, pk, unit in _signal_table(data):
        y = np.asarray(meas.get(mk, data.get(mk)), dtype=float)
        yhat = pr[pk]
        st = _fit_stats(y[valid], yhat[valid], y[hold][valid])
        st["unit"] = unit
        st["reference"] = "hold the window's first measured value"
        sig_out[name] = st
    for i, mod in enumerate(modules(arm), start=1):
        y = np.asarray(data[f"current_{i}"], dtype=float)
        yhat = np.clip(np.asarray(data[f"tau_cmd_{i}"], float), -mod.tau_max,
                       mod.tau_max) / mod.K_t
        st = _fit_stats(y, yhat, np.full_like(y, y.mean()))
        st["unit"] = "A"
        st["reference"] = "the measured mean"
        sig_out[f"current_{i}"] = st
    return sig_out


# --------------------------------------------------------------------------------------------
# 2 equation-error residual statistics


def _acf(u: np.ndarray, lags: int) -> np.ndarray:
    u = u - u.mean()
    v = float(u @ u)
    if v == 0:
        return np.zeros(lags)
    return np.array([float(u[:-k] @ u[k:]) / v for k in range(1, lags + 1)])


def _ccf(r: np.ndarray, x: np.ndarray, lags: int) -> np.ndarray:
    """Correlation of r[t] with x[t - k], k = -lags..lags (k > 0: the input leads)."""
    r = (r - r.mean()) / (r.std() or 1.0)
    x = (x - x.mean()) / (x.std() or 1.0)
    n = len(r)
    out = np.empty(2 * lags + 1)
    for i, k in enumerate(range(-lags, lags + 1)):
        if abs(k) >= n:
            out[i] = 0.0  # a short file (few decimated samples): no overlap at this lag
        elif k >= 0:
            out[i] = float(r[k:] @ x[:n - k]) / n
        else:
            out[i] = float(r[:n + k] @ x[-k:]) / n
    return out


def _prewhiten(x: np.ndarray, r: np.ndarray, order: int = PREWHITEN_ORDER
               ) -> tuple[np.ndarray, np.ndarray]:
    """Filter the input and the residual by the input's AR(order) whitening filter."""
    x = x - x.mean()
    n = len(x)
    if n <= 4 * order:
        return x, r
    a = np.column_stack([x[order - k - 1:n - k - 1] for k in range(order)])
    coef, *_ = np.linalg.lstsq(a, x[order:], rcond=None)

    def filt(y: np.ndarray) -> np.ndarray:
        ya = np.column_stack([y[order - k - 1:n - k - 1] for k in range(order)])
        return y[order:] - ya @ coef

    return filt(x), filt(r - r.mean())


def _tau_int(u: np.ndarray, max_lag: int = 200) -> float:
    u = u - u.mean()
    v = float(u @ u)
    if v == 0:
        return 1.0
    tau = 1.0
    for k in range(1, min(max_lag, len(u) // 4)):
        rho = float(u[:-k] @ u[k:]) / v
        if rho < 0.05:
            break
        tau += 2 * rho
    return tau


# --------------------------------------------------------------------------------------------
# 3 regimes


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def _local_noise(ud: np.ndarray, mask: np.ndarray, c: int, kappa: np.ndarray) -> float:
    """Sensor-noise level (noise units) of channel ``c`` among the samples in ``mask``.

    As :func:`~mrm_cosim.diagnosis.diagnose.noise_scale`, from the first differences of
    consecutive decimated samples that both lie in the regime: the encoders' noise is not the
    same everywhere (the torsion's quantization maps to a torque noise proportional to the local
    stiffness, about three times larger at high torque than near zero torque).
    """
    both = mask[1:] & mask[:-1]
    if both.sum() < 10:
        return float("nan")
    d = np.diff(ud[:, c])[both]
    s = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0)
    return s * math.sqrt(kappa[c])


def _ratio_regime(ud: np.ndarray, inside: np.ndarray, chans: list[int], kappa: np.ndarray,
                  outside: np.ndarray | None = None, min_samples: int = 20) -> dict:
    """Residual RMS inside a regime vs outside, per channel of a joint.

    ``rms_inside``/``rms_outside`` are in units of the channel's global noise level
    (``ratio_global_noise`` is their ratio); ``ratio_local_noise`` compares them each in units
    of the regime's own noise level (see :func:`_local_noise`). ``ratio`` is the smaller of the
    two: the excess must show whether the noise is taken as uniform or as regime-dependent
    (on nominal data the global ratio reached 2.0 on the motor rows at high torque, where the
    noise is larger, and the local one 1.5 on link 1, where the first differences see a
    different share of the noise than elsewhere; their minimum stayed below 1.4). Flagged when
    ``ratio > RATIO_FLAG`` or the residual's mean inside differs from the mean outside by
    :data:`MEAN_SHIFT_FLAG` noise levels and :data:`MEAN_SHIFT_RELATIVE` of the residual's RMS.
    """
    outside = ~inside if outside is None else outside
    per = {}
    worst = None
    for c in chans:
        ri, ro = _rms(ud[inside, c]), _rms(ud[outside, c])
        ni, no = _local_noise(ud, inside, c, kappa), _local_noise(ud, outside, c, kappa)
        ok = (inside.sum() >= min_samples and outside.sum() >= min_samples and ro > 0
              and ni > 0 and no > 0)
        r_loc = (ri / ni) / (ro / no) if ok else float("nan")
        r_glob = ri / ro if ok else float("nan")
        ratio = min(r_loc, r_glob)
        shift = abs(float(ud[inside, c].mean() - ud[outside, c].mean())) if ok else 0.0
        total = _rms(ud[inside | outside, c])
        shift_rel = shift / total if total > 0 else 0.0
        per[_names(ud)[c]] = {"rms_inside": _f(ri), "rms_outside": _f(ro),
                            "mean_inside": _f(ud[inside, c].mean()) if ok else None,
                            "mean_outside": _f(ud[outside, c].mean()) if ok else None,
                            "mean_shift": _f(shift), "mean_shift_relative": _f(shift_rel),
                            "noise_inside": _f(ni), "noise_outside": _f(no),
                            "ratio": _f(ratio), "ratio_local_noise": _f(r_loc),
                            "ratio_global_noise": _f(r_glob)}
        hit = ok and (ratio > RATIO_FLAG or (shift > MEAN_SHIFT_FLAG
                                              and shift_rel > MEAN_SHIFT_RELATIVE))
        key = (hit, ratio if ok else -1.0)
        if ok and (worst is None or key > worst[0]):
            worst = (key, _names(ud)[c])
    res = {"fraction_inside": _f(inside.mean()), "channels": per}
    if worst is not None:
        (hit, _), worst = worst
        res.update({"worst_channel": worst, "ratio": per[worst]["ratio"],
                    "mean_shift": per[worst]["mean_shift"],
                    "rms_inside": per[worst]["rms_inside"],
                    "rms_outside": per[worst]["rms_outside"]})
        res["flagged"] = bool(hit)
    else:
        res.update({"worst_channel": None, "ratio": None, "flagged": False})
    return res


def harmonic_powers(u: np.ndarray, theta: np.ndarray, orders: np.ndarray) -> np.ndarray:
    """Power ``|mean(u exp(-i n theta))|^2`` for each order n (u: samples x channels)."""
    out = np.empty((len(orders), u.shape[1]))
    for k, n in enumerate(orders):
        a = (u * np.exp(-1j * n * theta)[:, None]).mean(axis=0)
        out[k] = np.abs(a) ** 2
    return out


def _periodicity(u_full: np.ndarray, theta: np.ndarray, chans: list[int]) -> dict:
    """Residual power at harmonics 1..40 of the motor angle (full-rate samples).

    ``ratio`` is the top harmonic's power over the average harmonic power; ``contrast`` its power
    over the larger of the two half-integer orders beside it. A residual that is a function of
    time or speed rather than of the angle (or one aliased by the sampling at some motor speed)
    spreads over integer and half-integer orders alike, a periodic one does not. Flagged when
    ``ratio > PERIODIC_FLAG``, ``contrast > PERIODIC_CONTRAST`` and the amplitude ``2 |a_n|`` is
    at least :data:`PERIODIC_MIN_AMP` noise levels.
    """
    orders = np.arange(1, N_HARMONICS + 1, dtype=float)
    pw = harmonic_powers(u_full[:, chans], theta, orders)
    half = harmonic_powers(u_full[:, chans], theta, np.arange(0.5, N_HARMONICS + 1, 1.0))
    per = {}
    best = None
    for k, c in enumerate(chans):
        p = pw[:, k]
        n_top = int(np.argmax(p))
        mean = float(p.mean())
        ratio = float(p[n_top] / mean) if mean > 0 else 0.0
        side = max(half[n_top, k], half[n_top + 1, k])
        contrast = float(p[n_top] / side) if side > 0 else float("inf")
        amp = 2.0 * math.sqrt(p[n_top])
        per[_names(u_full)[c]] = {"top_harmonic": n_top + 1, "ratio": _f(ratio),
                            "contrast": _f(min(contrast, 1e12)),
                            "amplitude_noise_units": _f(amp), "power": _fl(p)}
        hit = ratio > PERIODIC_FLAG and contrast > PERIODIC_CONTRAST and amp >= PERIODIC_MIN_AMP
        key = (hit, ratio if hit else amp)
        if best is None or key > best[0]:
            best = (key, _names(u_full)[c])
    b = per[best[1]]
    return {"worst_channel": best[1], "top_harmonic": b["top_harmonic"], "ratio": b["ratio"],
            "contrast": b["contrast"], "amplitude_noise_units": b["amplitude_noise_units"],
            "flagged": bool(best[0][0]), "channels": per,
            "harmonics": list(range(1, N_HARMONICS + 1))}


def _trend(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """OLS slope of y on t and its two-sided p-value with N_eff = N / tau_int."""
    tc = t - t.mean()
    sxx = float(tc @ tc)
    if sxx == 0 or len(y) < 10:
        return 0.0, 1.0
    slope = float(tc @ (y - y.mean())) / sxx
    e = y - y.mean() - slope * tc
    n_eff = max(len(y) / _tau_int(e), 3.0)
    s2 = float(e @ e) / max(len(y) - 2, 1)
    se = math.sqrt(s2 / sxx * len(y) / n_eff)
    if se == 0:
        return slope, 0.0
    tstat = slope / se
    return slope, float(2 * stats.t.sf(abs(tstat), max(n_eff - 2, 1)))


def _drift(t: np.ndarray, u: np.ndarray, w: np.ndarray, chans: list[int]) -> dict:
    """Residual mean per tenth of the file and two trends: of the residual itself and of the
    residual signed by the direction of motion (a friction level that drifts keeps a zero mean
    but shows here). Flagged when a trend is significant (Bonferroni over the trends of the
    joint's channels) and changes the residual by :data:`DRIFT_MIN_CHANGE` noise levels."""
    blocks = np.array_split(np.arange(len(t)), N_BLOCKS)
    span = float(t[-1] - t[0])
    s = np.sign(w)
    per = {}
    best = None
    n_tests = 2 * len(chans)
    for c in chans:
        y = u[:, c]
        sl, p = _trend(t, y)
        sl_f, p_f = _trend(t, y * s)
        first, last = blocks[0], blocks[-1]
        per[_names(u)[c]] = {
            "block_mean": [_f(y[b].mean()) for b in blocks],
            "block_rms": [_f(_rms(y[b])) for b in blocks],
            "block_mean_along_motion": [_f((y * s)[b].mean()) for b in blocks],
            "slope_per_s": _f(sl), "p_value": _f(min(1.0, p * n_tests)),
            "slope_along_motion_per_s": _f(sl_f),
            "p_value_along_motion": _f(min(1.0, p_f * n_tests)),
            "change_over_file": _f(sl * span), "change_along_motion_over_file": _f(sl_f * span),
            "ratio_last_first": _f(_rms(y[last]) / _rms(y[first])) if _rms(y[first]) > 0
            else None,
        }
        for slope, pv, kind in ((sl, p, "mean"), (sl_f, p_f, "along_motion")):
            pv = min(1.0, pv * n_tests)
            change = abs(slope) * span
            hit = pv < DRIFT_ALPHA and change >= DRIFT_MIN_CHANGE
            key = (hit, change if hit else -pv)
            if best is None or key > best[0]:
                best = (key, _names(u)[c], kind, slope, pv, change)
    (hit, _), ch, kind, slope, pv, change = best
    return {"worst_channel": ch, "trend": kind, "slope_per_s": _f(slope), "p_value": _f(pv),
            "change_over_file": _f(change), "ratio": per[ch]["ratio_last_first"],
            "flagged": bool(hit), "channels": per, "block_fraction": 1.0 / N_BLOCKS}


def _near_reversal(w: np.ndarray, g: int) -> np.ndarray:
    near = np.zeros(len(w), dtype=bool)
    for k in np.flatnonzero(np.diff(np.sign(w)) != 0):
        near[max(0, k - g):k + g + 1] = True
    return near


def _failure_windows(t: np.ndarray, u: np.ndarray, lo: int, hi: int) -> dict:
    """Intervals where some channel exceeds the noise band by FAIL_THRESHOLD."""
    h = float(t[1] - t[0])
    a = np.abs(u[lo:hi])
    score = a.max(axis=1)
    chan = a.argmax(axis=1)
    over = score > FAIL_THRESHOLD
    frac_chan = (a > FAIL_THRESHOLD).mean(axis=0)
    segs = []
    if over.any():
        d = np.diff(np.concatenate([[0], over.astype(int), [0]]))
        st = np.flatnonzero(d == 1)
        en = np.flatnonzero(d == -1)  # exclusive
        gap = int(round(MERGE_GAP / h))
        cur = [st[0], en[0]]
        for s, e in zip(st[1:], en[1:], strict=True):
            if s - cur[1] <= gap:
                cur[1] = e
            else:
                segs.append(cur)
                cur = [s, e]
        segs.append(cur)
    min_len = int(round(MIN_FAIL_DURATION / h))
    wins = []
    for s, e in segs:
        if e - s < min_len:
            continue
        k = s + int(np.argmax(score[s:e]))
        wins.append({"start": _f(t[lo + s]), "end": _f(t[lo + e - 1]),
                     "duration": _f((e - s) * h), "peak": _f(score[k]),
                     "peak_time": _f(t[lo + k]), "channel": _names(u)[chan[k]]})
    n_all = len(wins)
    total = sum(w["duration"] for w in wins)
    if len(wins) > MAX_WINDOWS:
        wins = sorted(sorted(wins, key=lambda w: -w["peak"])[:MAX_WINDOWS],
                      key=lambda w: w["start"])
    per_chan = {}
    for c in range(u.shape[1]):
        per_chan[_names(u)[c]] = sum(1 for w in wins if w["channel"] == _names(u)[c])
    return {"threshold_noise_units": FAIL_THRESHOLD, "min_duration_s": MIN_FAIL_DURATION,
            "merge_gap_s": MERGE_GAP, "n_windows": n_all, "windows_listed": len(wins),
            "fraction_of_time": _f(total / max((hi - lo) * h, h)),
            "fraction_of_time_outside_band_per_channel": dict(zip(_names(u), _fl(frac_chan),
                                                                  strict=True)),
            "windows_by_peak_channel": per_chan, "windows": wins}


# --------------------------------------------------------------------------------------------


@dataclass
class Analysis:
    """What :func:`analyse` computed: the JSON-ready ``result`` and the arrays behind it.

    The report draws the arrays, the verdict reads ``result``; neither computes anything again.
    """

    result: dict  # JSON-ready (what :func:`compare` returns)
    sig: Signals
    pred: dict  # :func:`window_predictions`
    meas: dict  # :func:`measured_signals`
    r: np.ndarray  # N x 3n smoothed residuals (raw units), n joints
    u: np.ndarray  # N x 3n residuals in noise levels, mean removed
    idx: np.ndarray  # decimated samples of the statistics
    lo: int  # first and last (exclusive) sample of the statistics
    hi: int
    noise: np.ndarray  # per-channel noise level (raw units)
    tau_f: np.ndarray  # model flexspline torque at ``idx`` (len(idx) x n)
    w: np.ndarray  # N x n joint speed theta_dot / gamma
    arm: ArmParams | Arm  # the 2-DOF model, or an N-joint arm (its effects per joint)
    effects: Effects | None  # None with an Arm


def analyse(data: dict[str, np.ndarray], arm: ArmParams | Arm | None = None,
            effects: Effects | None = None) -> Analysis:
    """Fit, residual statistics, failure windows and regimes of ``(arm, effects)`` on ``data``.

    ``arm`` is the 2-DOF :class:`~mrm_cosim.params.ArmParams` (default: the reference arm)
    with ``effects``, or an N-joint :class:`~mrm_cosim.arm.Arm` carrying its effects per
    joint, for a file with columns ``_1.._N``: then the windows run the chain and the
    channels and regimes are per joint.

    Returns
    -------
    Analysis
        ``result`` is what :func:`compare` returns; the arrays are kept for the report.
    """
    t_start = _time.perf_counter()
    arm = (arm or ArmParams()).validate()
    effects = None if isinstance(arm, Arm) else (effects or Effects()).validate()
    sig = estimate_signals(data)
    n = len(sig.t)
    nj = sig.n
    t = sig.t

    # 1 windows
    pr = window_predictions(data, arm, effects, sig)
    meas = measured_signals(data, arm)
    wfit = _window_fit(data, arm, pr, meas)

    # 2 residuals in noise units
    r = residuals(sig, arm, effects)
    edge = SMOOTH_WINDOW
    lo, hi = edge, n - edge
    idx = np.arange(lo, hi, DECIMATE)
    mean = r[lo:hi].mean(axis=0)
    rd = r[idx] - mean
    scale = noise_scale(rd)
    kappa = noise_kappa(data, arm, effects, idx)
    noise = scale * np.sqrt(kappa)
    u = (r - mean) / noise  # full rate, noise units
    ud = u[idx]
    iw = np.arange(lo, hi, WHITE_DECIMATE)
    n_eff = len(iw)
    band = 1.96 / math.sqrt(max(n_eff, 1))
    lags = list(range(1, N_LAGS + 1))
    clags = list(range(-N_LAGS, N_LAGS + 1))
    eq = {}
    for c, name in enumerate(channels(nj)):
        j = c % nj
        acf = _acf(u[iw, c], N_LAGS)
        xw, rw = _prewhiten(sig.tau_cmd[iw, j], u[iw, c])
        ccf = _ccf(rw, xw, N_LAGS)
        eq[name] = {
            "rms_noise_units": _f(_rms(u[lo:hi, c])),
            "mean_noise_units": _f(mean[c] / noise[c]),
            "rms_raw": _f(_rms(r[lo:hi, c] - mean[c])),
            "noise_level": _f(noise[c]),
            "unit": "A" if name.startswith("current") else "Nm",
            "whiteness": {"lags": lags, "acf": _fl(acf), "band": _f(band),
                          "fraction_outside": _f(np.mean(np.abs(acf) > band))},
            "input_correlation": {"input": f"tau_cmd_{j + 1}", "prewhitened": True,
                                  "lags": clags, "ccf": _fl(ccf),
                                  "band": _f(band),
                                  "fraction_outside": _f(np.mean(np.abs(ccf) > band))},
        }

    # 3 failures and regimes
    fails = _failure_windows(t, u, lo, hi)
    p, x_est = _model_state(sig, arm, effects)
    trans = chain.transmission if isinstance(arm, Arm) else dynamics.transmission
    tau_f = np.array([[trans(x_est[k], p, j, 0.0)[0] for j in range(nj)] for k in idx])
    gamma = np.array([m.gamma for m in modules(arm)])
    w_all = sig.x[:, 3 * nj:4 * nj] / gamma
    w = w_all[idx]
    q = sig.x[idx, 0:nj]
    guard_j = [_near_reversal(w_all[:, j], int(round(REVERSAL_GUARD / sig.h)))[idx]
               for j in range(nj)]
    guard = np.logical_or.reduce(guard_j)
    regimes = {}
    flagged = []
    for j in range(nj):
        chans = [j, nj + j, 2 * nj + j]
        aw = np.abs(w[:, j])
        at = np.abs(tau_f[:, j])
        ok = ~guard
        reg = {}
        slow = aw < REVERSAL_SPEED
        reg["reversal"] = _ratio_regime(ud, ok & slow, chans, kappa, ok & ~slow)
        reg["reversal"]["definition"] = (f"|w_{j + 1}| < {REVERSAL_SPEED:g} rad/s, beyond "
                                         f"{REVERSAL_GUARD * 1e3:g} ms of a reversal")
        reg["reversal"]["at_reversal_rms"] = {_names(ud)[c]: _f(_rms(ud[guard_j[j], c]))
                                              for c in chans}
        t25, t75 = np.quantile(at[ok], [0.25, 0.75])
        reg["high_torque"] = _ratio_regime(ud, ok & (at >= t75), chans, kappa,
                                           outside=ok & (at <= t25))
        reg["high_torque"]["definition"] = (f"|tau_f_{j + 1}| >= {t75:.3g} Nm (top quartile) vs "
                                            f"<= {t25:.3g} Nm (bottom quartile)")
        s75 = float(np.quantile(aw[ok], 0.75))
        reg["high_speed"] = _ratio_regime(ud, ok & (aw >= s75), chans, kappa, ok & (aw < s75))
        reg["high_speed"]["definition"] = f"|w_{j + 1}| >= {s75:.3g} rad/s (top quartile)"
        qj = q[:, j]
        q33, q67 = np.quantile(qj[ok], [1 / 3, 2 / 3])
        for nm, m, txt in (("position_low", qj < q33, f"q_{j + 1} < {q33:.3g} rad"),
                           ("position_mid", (qj >= q33) & (qj < q67),
                            f"{q33:.3g} <= q_{j + 1} < {q67:.3g} rad"),
                           ("position_high", qj >= q67, f"q_{j + 1} >= {q67:.3g} rad")):
            reg[nm] = _ratio_regime(ud, ok & m, chans, kappa, ok & ~m)
            reg[nm]["definition"] = txt + " (tercile)"
        reg["motor_angle_periodicity"] = _periodicity(u[lo:hi], sig.x[lo:hi, nj + j], chans)
        reg["motor_angle_periodicity"]["definition"] = (
            f"residual power at harmonics 1..{N_HARMONICS} of theta_{j + 1} vs their average")
        reg["drift"] = _drift(t[idx][ok], ud[ok], w[ok, j], chans)
        reg["drift"]["definition"] = (f"residual per {100 // N_BLOCKS} % block; linear trends of "
                                      "the residual and of the residual times sgn(w)")
        for nm, rg in reg.items():
            if rg.get("flagged"):
                item = {"joint": j + 1, "regime": nm, "channel": rg.get("worst_channel"),
                        "ratio": rg.get("ratio")}
                if nm == "motor_angle_periodicity":
                    item["harmonic"] = rg["top_harmonic"]
                if nm == "drift":
                    item["change_over_file"] = rg["change_over_file"]
                flagged.append(item)
        regimes[f"joint_{j + 1}"] = reg
    flagged.sort(key=lambda f: -(f["ratio"] or 0.0))
    result = {
        "samples": n,
        "duration_s": _f(t[-1] - t[0]),
        "sample_period_s": _f(sig.h),
        "model": {"m_p": _f(arm.m_p), "effects": active_effects(arm, effects)},
        "window_fit": {
            "window_s": _f(pr["window_samples"] * sig.h),
            "n_windows": len(pr["starts"]),
            "n_diverged": int(pr["n_diverged"]),
            "prediction": ("plant restarted every window from the smoothed state estimate, "
                           "driven by the recorded tau_cmd; unquantized predictions vs the "
                           "measured (quantized) signals; torsion = theta/gamma - q"),
            "signals": wfit,
        },
        "equation_error": {
            "channels": list(channels(nj)),
            "units": "noise levels: sqrt(kappa) * noise_scale of the decimated residual",
            "noise_level": _fl(noise),
            "noise_kappa": _fl(kappa),
            "white_decimate_samples": WHITE_DECIMATE,
            "n_effective": n_eff,
            "per_channel": eq,
        },
        "failures": fails,
        "regimes": regimes,
        "flagged": flagged,
        "thresholds": {"ratio_flag": RATIO_FLAG, "mean_shift_flag": MEAN_SHIFT_FLAG,
                       "mean_shift_relative": MEAN_SHIFT_RELATIVE, "periodic_flag": PERIODIC_FLAG,
                       "periodic_min_amplitude": PERIODIC_MIN_AMP, "drift_alpha": DRIFT_ALPHA,
                       "drift_min_change": DRIFT_MIN_CHANGE},
    }
    result["elapsed_s"] = _f(_time.perf_counter() - t_start)
    return Analysis(result=result, sig=sig, pred=pr, meas=meas, r=r, u=u, idx=idx, lo=lo, hi=hi,
                    noise=noise, tau_f=tau_f, w=w_all, arm=arm, effects=effects)


def active_effects(arm: ArmParams | Arm, effects: Effects | None) -> list[str]:
    """Names of the model's effects that are on (on any joint; ``payload`` excluded)."""
    if not isinstance(arm, Arm):
        return (effects or Effects()).active()
    from mrm_cosim.arm import Joint

    off = Joint()
    return [name for name, stems in EFFECT_PARAMS.items()
            if any(s != "m_p" and getattr(jt, s) != getattr(off, s)
                   for jt in arm.joints for s in stems)]


def compare(data: dict[str, np.ndarray], arm: ArmParams | Arm | None = None,
            effects: Effects | None = None) -> dict:
    """How well ``(arm, effects)`` fits ``data``, per signal, and where it fails (JSON-ready)."""
    return analyse(data, arm, effects).result


def summary_lines(res: dict) -> list[str]:
    """A few lines for the terminal."""
    out = []
    for name, st in res["window_fit"]["signals"].items():
        fp = st["fit_percent"]
        out.append(f"{name:14s} fit {fp if fp is not None else float('nan'):7.2f} %  "
                   f"NRMSE {st['nrmse'] if st['nrmse'] is not None else float('nan'):.3g}")
    for name, st in res["equation_error"]["per_channel"].items():
        out.append(f"{name:10s} residual RMS {st['rms_noise_units']:.2f} noise levels, "
                   f"whiteness {st['whiteness']['fraction_outside']:.0%} of lags outside, "
                   f"input corr. {st['input_correlation']['fraction_outside']:.0%}")
    f = res["failures"]
    out.append(f"failure windows: {f['n_windows']} ({f['fraction_of_time']:.1%} of the time)")
    if res["flagged"]:
        for g in res["flagged"]:
            extra = f", harmonic {g['harmonic']}" if "harmonic" in g else ""
            out.append(f"flagged: joint {g['joint']} {g['regime']} ({g['channel']}, ratio "
                       f"{g['ratio'] if g['ratio'] is not None else float('nan'):.2f}{extra})")
    else:
        out.append("no operating regime flagged")
    return out
