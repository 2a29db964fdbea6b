"""Parameters of the per-joint torque estimator (docs/model.md sections 2, 6 and 6.1).

:class:`EstimatorParams` is flat so that every field is also the name of an FMU parameter of
``fmus/rarkf_estimator.py``. A user sets the joint's data sheet, under the plant's own names
and definitions (:data:`ARM_FIELDS`, taken from :class:`mrm_cosim.params.ArmParams` with their
units and ranges, so ``EstimatorParams.from_arm(arm)`` and a model file set them): compliance
``gamma, k_f0, c_f, k_w0, c_w``, kinematic error ``A_ke, phi_ke``, encoders ``N_m, N_l``,
current noise ``sigma_i`` and ADC step ``lsb_i``, ``K_t`` and the sample period ``h_s``. The
filters' noise variances are not parameters: the measurement variance follows from the data
sheet and the torque's process noise is adapted on line (docs/model.md section 6.1).

The constants that remain are times and pure numbers, the same for every arm. They were chosen
on a TRAINING set of synthetic runs only (``benchmarks/estimator_crossval.py --set train
--tune``: arms C and D of that file, gamma 80 / 160, 500 Hz / 2 kHz, six excitation kinds),
never on the reference data or ``tests/data``:

* bandwidth adaptation (docs/model.md 6.1) ``T_adapt = 0.05 s``; methods 2-4 descend their
  mean-square error (judged against the measurement with the data-sheet ripple added back),
  method 5 matches the innovation variance, ``nis_target5 = 1.0``; bandwidth
  ``f_min..f_max = 0.2..100 Hz`` from ``f_init = 10 Hz``;
* robust branch ``rho = 0.3``, ``beta_min = 3`` (the branch fires for innovations about
  ``sqrt(3)`` times larger than expected: a torque step or a payload), ``sigma_tau = 1 /N.m``
  (``beta`` rises above ``beta_min`` beyond about 1.7 N.m of link-side motor torque).

Training figures (arms C, D x 6 excitations x seeds 101..103, 72 joint cases), RMS error vs the
true ``tau_f`` over 10 s runs as a ratio to the best 2nd-order Butterworth of each case and
joint (cutoff 2..50 Hz chosen with the truth), ``estimator_crossval.py --set train`` (session
est7, the plant of that day):
RARKF median 0.826, worst 1.019 (arm D, sines_slow, joint 2, whose best Butterworth is at the
grid's 2 Hz edge), 3 cases above 1 (all arm D joint 2, <= 1.019), joint 1 worst 0.969. The rule
it replaced (the innovation averaged over ``T_lag = 0.04 s`` driven to ``nis_target = 1.25``)
gave median 0.820, worst 1.056 (arm C, sines_fast, joint 1), 7 above 1 on the same runs; the
Kalman filter (method 2) with the new rule 0.950 / 1.265. Neighbours of the defaults (median /
worst): ``T_adapt`` 0.03 / 0.1 s 0.848 / 1.012, 0.844 / 1.027; ``beta_min`` 2 / 4 0.864 /
1.605, 0.845 / 1.042; the gradient's clip at 1.5 / 6 sigma 0.839 / 1.019, 0.820 / 1.025 (3
kept for the worst case). ``T_adapt = 0.05 s`` was first chosen on the paper scenario's
tracking (80 s, joint 2 max 1.56e-4 rad against 1.79e-4 at 0.1 s, with the former rule). The
test set (other arms, other seeds) is in ``docs/estimator_crossval.md``.

On data not used for any choice (``benchmarks/estimator_accuracy.py``; ratios to the project's
wider over-damped low-pass grid, f 1..200 Hz x zeta 0.5..50, whose best reaches its
first-order limit here), RMS error in N.m and ratio:

==========================  ===============  ===============
data set                    joint 1          joint 2
==========================  ===============  ===============
reference, RARKF            0.1026 (0.847)   0.0730 (0.967)
reference, Kalman           0.1105 (0.912)   0.0749 (0.992)
reference, method 5         0.0185 (0.153)   0.0167 (0.221)
closed loop 20 s, RARKF     0.0830 (0.838)   0.0362 (0.772)
closed loop 20 s, Kalman    0.0811 (0.819)   0.0470 (1.001)
closed loop 20 s, method 5  0.0294 (0.296)   0.0130 (0.276)
==========================  ===============  ===============

(closed loop with the controller's feed-forward pole ``f_tau_ff = 15 Hz`` of session 8; before
it RARKF 0.0786 (0.803) / 0.0357 (0.768), Kalman 0.0784 / 0.0464, method 5 0.0296 / 0.0126)

(the rule before session est7, the averaged-innovation lag statistic: reference RARKF 0.837 /
0.939, closed loop 0.913 / 0.736; the closed loop's ratios are to tests/test_estimator.py's
low-pass grid, 0.0990 / 0.0470 N.m; 0.0979 / 0.0465 before session 8)
(reference: ``tests/data/reference_nominal.csv.gz``; closed loop:
``mrm_cosim.monolithic.run_closed_loop(20.0)``, RARKF with these defaults in the loop.) The
former hand-tuned values (``W = 1e-7, V = 0.032, rho = 0.3, sigma = 2.5 /A`` and method 5's
``W5, V5, rho5, sigma5``, tuned on the reference experiment itself) gave 0.888 / 0.957 there but
lost to a tuned low-pass on other runs and arms (issue 12).

* low-pass (method 1): ``omega = 2 pi 50 rad/s, zeta = 12`` (the over-damped first-order limit
  that was best on the reference data; the cross-validation tunes its own low-pass per case).
* method 5: with the data-sheet ripple model ``A_ke, phi_ke`` the remaining error is encoder
  quantization. The recursive-least-squares refinement of the ripple coefficients
  (``ke_adapt = 1``, ``ke_lambda``, ``ke_p0``) finds a ripple the data sheet does not give (with
  ``A_ke = 0`` it learns it, tests/test_estimator.py), but it is OFF by default: at high motor
  speed part of the ripple is real torque (the link cannot follow the transmission error above
  the joint's resonance), the differenced-torsion regression then learns to cancel it, and on
  the training set it costs up to 8x (arm D, payload change, joint 1: 0.034 Nm without, 0.26
  with).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from mrm_cosim.params import ArmParams, ParameterError, load_reference, param, validate_fields

#: method id -> short name
METHODS: dict[int, str] = {
    0: "unfiltered",
    1: "lowpass",
    2: "kalman",
    3: "arekf",
    4: "rarkf",
    5: "rarkf_ke",
}

#: integer-valued fields (FMU Integer parameters) and their allowed values
INT_FIELDS: dict[str, tuple[int, ...]] = {
    "method": tuple(METHODS),
    "robust": (0, 1),
    "ke_adapt": (0, 1),
}

POS = dict(lo=0.0, lo_open=True)
NONNEG = dict(lo=0.0, lo_open=False)


def _i(default: int, desc: str) -> Any:
    return param(default, "1", desc)


def _arm(name: str) -> Any:
    """A field defined by :class:`~mrm_cosim.params.ArmParams`: same default (the reference
    joint), unit, description and range, not a copy of them."""
    f = {f.name: f for f in fields(ArmParams)}[name]
    return field(default=f.default, metadata=dict(f.metadata))


@dataclass(frozen=True)
class EstimatorParams:
    """Scalar per-joint torque estimator: compliance (eq. 13), filter and ripple model.

    Units are given in the comments (and in each field's metadata, read by the FMU adapter).
    """

    # --- method selection (0..5, see METHODS) and switches
    method: int = _i(
        4,
        "estimator: 0 unfiltered, 1 low-pass, 2 Kalman, 3 AREKF, 4 RARKF, "
        "5 RARKF on kinematic-error-compensated torsion",
    )
    robust: int = _i(1, "1: robust branch of the AREKF/RARKF enabled; 0: never taken (= Kalman)")
    # --- the joint's data sheet: the plant's own fields (one definition, ArmParams), so that
    # ``from_arm`` and a model file set them; defaults = the reference joint
    gamma: float = _arm("gamma")
    k_f0: float = _arm("k_f0")
    c_f: float = _arm("c_f")
    k_w0: float = _arm("k_w0")
    c_w: float = _arm("c_w")
    A_ke: float = _arm("A_ke")
    phi_ke: float = _arm("phi_ke")
    K_t: float = _arm("K_t")
    h_s: float = _arm("h_s")
    N_m: float = _arm("N_m")
    N_l: float = _arm("N_l")
    sigma_i: float = _arm("sigma_i")
    lsb_i: float = _arm("lsb_i")
    # --- adaptation of the torque's process noise (methods 2-5), docs/model.md section 6.1
    T_adapt: float = param(
        0.05, "s", "time constant of the rule that adapts the bandwidth", **POS
    )
    nis_target5: float = param(
        1.0, "1", "innovation matching, method 5: target mean of e^2/S", **POS
    )
    f_init: float = param(10.0, "Hz", "bandwidth of the torque random walk at the start", **POS)
    f_min: float = param(0.2, "Hz", "lowest bandwidth the adaptation may reach", **POS)
    f_max: float = param(
        100.0, "Hz", "highest bandwidth the adaptation may reach (capped at 1/(4 h_s))", **POS
    )
    # --- robust branch of the AREKF/RARKF (methods 3, 4, 5), eqs. (30)-(33)
    rho: float = param(
        0.3, "1", "forgetting factor of the observed innovation variance Sbar", **NONNEG
    )
    sigma_tau: float = param(
        1.0, "1/(N.m)", "redundancy scale per N.m of motor torque on the link side: "
        "sigma = sigma_tau gamma K_t in beta = (sigma i)^2 of eq. (31)", **NONNEG
    )
    beta_min: float = param(
        3.0, "1", "floor of the redundancy factor beta (the paper's 1): robust branch only for"
        " innovations beta_min times larger than expected", lo=1.0, lo_open=False
    )
    # --- second-order low-pass w^2 / (s^2 + 2 zeta w s + w^2), ZOH (method 1)
    omega: float = param(2.0 * math.pi * 50.0, "rad/s", "low-pass natural frequency", **POS)
    zeta: float = param(12.0, "1", "low-pass damping ratio", **POS)
    # --- method 5: recursive least squares refinement of the ripple coefficients
    ke_adapt: int = _i(
        0,
        "method 5: 1 = refine the ripple coefficients by recursive least "
        "squares, 0 = use the A_ke, phi_ke model only",
    )
    ke_lambda: float = param(
        0.9999, "1", "method 5: RLS forgetting factor", lo=0.0, hi=1.0, lo_open=True, hi_open=False
    )
    ke_p0: float = param(1.0, "1", "method 5: initial RLS covariance (normalised)", **POS)

    def validate(self) -> EstimatorParams:
        """Raise :class:`~mrm_cosim.params.ParameterError` naming the first bad field.

        Every field must be finite and inside its range (field metadata); ``method``,
        ``robust``, ``ke_adapt`` must be one of their integer values; the low-pass natural
        frequency must stay below the Nyquist frequency ``pi / h_s``.
        """
        for name, allowed in INT_FIELDS.items():
            v = getattr(self, name)
            try:
                ok = math.isfinite(float(v)) and float(v) == int(v) and int(v) in allowed
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ParameterError(
                    f"parameter {name} = {v!r} is outside its allowed values "
                    f"{{{', '.join(str(a) for a in allowed)}}}"
                )
        validate_fields(self)
        if self.f_min >= self.f_max:
            raise ParameterError(
                f"parameters f_min = {self.f_min!r} and f_max = {self.f_max!r}: f_min must be"
                " below f_max"
            )
        if self.omega * self.h_s >= math.pi:
            raise ParameterError(
                f"parameter omega = {self.omega!r} is outside its allowed range"
                f" (0, pi/h_s = {math.pi / self.h_s:g}) rad/s"
            )
        return self

    def replace(self, **changes: Any) -> EstimatorParams:
        return replace(self, **changes)

    @classmethod
    def from_arm(cls, arm: ArmParams, **changes: Any) -> EstimatorParams:
        """The joint's data-sheet fields (:data:`ARM_FIELDS`) taken from a plant's values."""
        base = {n: getattr(arm, n) for n in ARM_FIELDS}
        base.update(changes)
        return cls(**base)

    @classmethod
    def from_file(cls, path: str | Path, **changes: Any) -> EstimatorParams:
        """The data-sheet fields from a model file laid out as ``reference_mrm2.toml`` (its
        ``[joint]`` and ``[sensors]`` tables, :func:`mrm_cosim.params.load_reference`), which
        refuses a bad value by name; ``changes`` override any field."""
        return cls.from_arm(load_reference(path), **changes).validate()


ESTIMATOR_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(EstimatorParams))
_ARM_NAMES = {f.name for f in fields(ArmParams)}
#: the fields that are the plant's (:class:`~mrm_cosim.params.ArmParams`): the data sheet
ARM_FIELDS: tuple[str, ...] = tuple(n for n in ESTIMATOR_FIELDS if n in _ARM_NAMES)


def estimator_field_info(name: str) -> dict[str, Any]:
    """Unit, description and default of a field of :class:`EstimatorParams`."""
    for f in fields(EstimatorParams):
        if f.name == name:
            return {
                "unit": f.metadata["unit"],
                "description": f.metadata["description"],
                "default": f.default,
            }
    raise KeyError(name)
