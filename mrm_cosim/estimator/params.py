"""Parameters of the per-joint torque estimator (docs/model.md sections 2 and 6).

:class:`EstimatorParams` is flat so that every field is also the name of an FMU parameter of
``fmus/rarkf_estimator.py``. The compliance fields default to the reference joint of
``reference_mrm2.toml`` (through :class:`mrm_cosim.params.ArmParams`); the filter fields default
to values tuned on the reference experiment and the paper's closed loop (see *Tuning* below).

Tuning (``benchmarks/estimator_accuracy.py --closed-loop 80 --tune`` repeats it): ONE set of
values for both joints (the joints are the same module type, and the FMU is one per joint with
the same defaults) and both data sets, the reference experiment
``tests/data/reference_nominal.csv.gz`` (20 s, PD-controlled arm) and the paper's closed loop
``mrm_cosim.monolithic.run_closed_loop(80.0)`` (RARKF with these defaults in the loop); objective:
the worst (data set, joint) ratio of the RMS error vs true ``tau_f`` to that data set's and
joint's own best-tuned low-pass (grid f 1..200 Hz x zeta 0.5..50; it reaches the first-order limit
``zeta >> 1`` everywhere, and a wider grid up to 490 Hz x zeta 200 gains < 0.5 %).

* RARKF (method 4): ``W = 1e-7 Nm^2``, ``V = 0.032 Nm^2``, ``rho = 0.3``, ``sigma = 2.5 /A``
  (grid W 1e-9..1e-4, V 1e-3..1, rho 0..1000, sigma 0..10, then refined). RMS error, Nm, and
  ratio to the best low-pass (reference: 0.1211 / 0.0755 Nm; closed loop 80 s: 0.0981 / 0.0472):

  ========================  ===============  ===============
  data set                  joint 1          joint 2
  ========================  ===============  ===============
  reference, RARKF          0.1075 (0.888)   0.0722 (0.957)
  reference, Kalman same W  0.4132 (3.41)    0.0927 (1.23)
  closed loop, RARKF        0.0870 (0.887)   0.0377 (0.799)
  closed loop, Kalman       1.1831 (12.1)    0.2212 (4.69)
  ========================  ===============  ===============

  The binding case is the reference joint 2 (its torque carries a 50-100 Hz vibration of
  0.055 Nm RMS that no causal filter of this measurement follows); over the whole grid no
  setting does better than 0.948 there. Neighbours of the defaults (V 0.030..0.034, rho 0..0.5,
  sigma 2.2..2.8, W 1e-8..3e-7) stay within 0.965 on every (data set, joint).
  Why these values: the eq. (13) error is mostly the kinematic-error ripple (2 cycles per motor
  revolution, RMS 0.10..0.15 Nm): a deterministic error whose frequency follows the motor speed,
  not white noise. A random-walk Kalman filter is a first-order low-pass whatever ``W``: tuned per
  data set it gets 0.98 / 0.99 (reference) and 1.13 / 0.98 (closed loop) of the best low-pass, and
  the best ``W`` ranges over 2e-6..3e-4 between the data sets (the closed loop's torque moves 5-50
  times faster). The former defaults (``W = 1e-6, V = 0.02, rho = 100, sigma = 2``) were such a
  slow filter (corner about 1 Hz) with a rarely-taken robust branch (``Sbar`` averaged 100 samples
  of mostly ripple, below ``V``): 0.966 / 0.940 on the reference but 0.972 / 1.466 in their own
  closed loop, where joint 2 lagged its 0.5 Hz torque. Now the random walk is almost frozen (``W``
  tiny) and the gain comes from the robust branch: with ``rho = 0.3`` ``Sbar`` is about the last
  squared innovation, so the branch fires when the innovation is larger than
  ``sqrt(beta (P + V))`` (0.18 Nm at ``beta = 1``, about the ripple's amplitude: a real torque
  change), and inflates ``P`` by ``Sbar / (beta S)`` for as long as it lasts; innovations of
  ripple size leave the estimate nearly still. ``sigma = 2.5`` (``beta > 1`` above 0.4 A) holds
  the branch back under large load, where the ripple is large too (reference joint 1: 0.888
  against 0.981 for the AREKF, ``sigma = 0``). Robust-mode fraction: 0.08 / 0.08 (reference), 0.25
  / 0.10 (closed loop). The Kalman filter with the same ``W, V`` is then far worse (above); with
  its own best ``W`` per data set (0.1184 / 0.0750 and 0.1106 / 0.0460 Nm) it is still worse than
  the RARKF everywhere.
  Checked on experiments not used for tuning (the project's PD baseline in
  ``run_closed_loop(20, controller_kind="pd")``, sums of sinusoids): slow ones like the
  reference (0.05..1 Hz, 0.04..0.35 rad, motor speed RMS 20..35 rad/s; 4 runs) give 0.77..0.92
  on both joints (former defaults 1.00..1.10); fast ones (0.3..0.6 rad at 0.25..0.7 Hz plus
  smaller components, motor speed RMS 80..130 rad/s; 4 runs) give 0.83..1.08 on joint 2 and
  1.08..1.27 on joint 1, whose torque there has a large 20-50 Hz component (former defaults
  0.92..1.40 and 1.21..1.69): there T1 is not met, by either set of values.
* low-pass: on this data the best second-order filter is strongly over-damped: the error is
  smallest near its first-order limit (``zeta >> 1``, corner ``omega / (2 zeta)``), 0.121 /
  0.0755 Nm. The defaults ``omega = 2 pi 50 rad/s, zeta = 12`` are the one grid point (f
  1..200 Hz x zeta 0.5..50) that minimises the worse joint's ratio to its own best.
* method 5: once the kinematic-error model is removed, what is left of the measurement error
  is link-encoder quantization (RMS about 0.035 Nm = ``d_l k_f0 / sqrt(12)``). The best grid
  point (W5 3e-5..3e-4, V5 5e-4..2e-3, rho5 3..30, sigma5 1..5) is ``W5 = 3e-5,
  V5 = 5e-4, rho5 = 30, sigma5 = 5``: 0.022 / 0.016 Nm, 0.18 / 0.21 of the best low-pass
  (closed loop 80 s: 0.0334 / 0.0165 Nm, 0.34 / 0.35).
  The recursive-least-squares refinement of the ripple coefficients uses ``ke_lambda =
  0.9999`` (10 s memory) and ``ke_p0 = 1`` (a prior standard deviation of about one
  quantization-noise level, 2e-5 rad, 25 % of ``A_ke``). It costs a little on the
  reference data, where the model is exact (0.0191 / 0.0153 Nm with ``ke_adapt = 0``), and
  makes the method hold up when ``A_ke, phi_ke`` are wrong: with ``A_ke = 0`` it finds the
  ripple by itself (0.033 / 0.027 Nm instead of 0.143 / 0.104), with ``phi_ke`` off by 0.5 rad
  0.025 / 0.019 Nm instead of 0.073 / 0.052.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from mrm_cosim.params import ArmParams, ParameterError, param, validate_fields

_ARM = ArmParams()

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
    # --- harmonic drive compliance (docs/model.md section 2), defaults = reference joint
    gamma: float = param(_ARM.gamma, "1", "harmonic-drive reduction ratio", lo=1.0, lo_open=False)
    k_f0: float = param(_ARM.k_f0, "N.m/rad", "flexspline stiffness at zero torque", **POS)
    c_f: float = param(_ARM.c_f, "1/(N.m)", "flexspline stiffening", **POS)
    k_w0: float = param(_ARM.k_w0, "N.m/rad", "wave-generator stiffness at zero torque", **POS)
    c_w: float = param(_ARM.c_w, "1/(N.m)", "wave-generator stiffening", **POS)
    # --- kinematic-error model e_ke = A_ke sin(2 theta + phi_ke) (method 5 only)
    A_ke: float = param(_ARM.A_ke, "rad", "kinematic error amplitude, link side", **NONNEG)
    phi_ke: float = param(_ARM.phi_ke, "rad", "kinematic error phase")
    h_s: float = param(_ARM.h_s, "s", "sample period", **POS)
    # --- Kalman / AREKF / RARKF (methods 2, 3, 4), docs/model.md section 6
    W: float = param(
        1e-7, "N.m2", "process-noise variance of the torque random walk, per sample", **POS
    )
    V: float = param(0.032, "N.m2", "measurement-noise variance of tau_meas", **POS)
    rho: float = param(
        0.3, "1", "forgetting factor of the observed innovation variance Sbar", **NONNEG
    )
    sigma: float = param(2.5, "1/A", "redundancy scale: beta = (sigma i)^2 if > 1 else 1", **NONNEG)
    # --- second-order low-pass w^2 / (s^2 + 2 zeta w s + w^2), ZOH (method 1)
    omega: float = param(2.0 * math.pi * 50.0, "rad/s", "low-pass natural frequency", **POS)
    zeta: float = param(12.0, "1", "low-pass damping ratio", **POS)
    # --- method 5: RARKF on the compensated torsion, plus RLS refinement of the ripple
    W5: float = param(3e-5, "N.m2", "method 5: process-noise variance per sample", **POS)
    V5: float = param(5e-4, "N.m2", "method 5: measurement-noise variance", **POS)
    rho5: float = param(30.0, "1", "method 5: forgetting factor of Sbar", **NONNEG)
    sigma5: float = param(5.0, "1/A", "method 5: redundancy scale", **NONNEG)
    ke_adapt: int = _i(
        1,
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
        """Compliance, kinematic-error and sample-period fields taken from a plant's values."""
        base = {
            n: getattr(arm, n)
            for n in ("gamma", "k_f0", "c_f", "k_w0", "c_w", "A_ke", "phi_ke", "h_s")
        }
        base.update(changes)
        return cls(**base)


ESTIMATOR_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(EstimatorParams))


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
