"""Parameters of the per-joint torque estimator (MODEL.md sections 2 and 6).

:class:`EstimatorParams` is flat so that every field is also the name of an FMU parameter of
``fmus/rarkf_estimator.py``. The compliance fields default to the reference joint of
``reference_mrm2.toml`` (through :class:`mrm_cosim.params.ArmParams`); the filter fields default
to values tuned on the reference experiment (see *Tuning* below).

Tuning (``benchmarks/estimator_accuracy.py --tune`` repeats it), reference experiment
``shared/data/reference_nominal.csv.gz``, both joints with ONE set of values (the joints are the
same module type), objective: the worse of the two joints' RMS error vs true ``tau_f``:

* ``V = 0.02 Nm^2`` is the variance of the unfiltered eq. (13) error (RMS 0.150 / 0.106 Nm on
  joints 1 / 2: kinematic-error ripple plus link-encoder quantization); ``W = 1e-6 Nm^2`` per
  sample was the best random-walk level for the RARKF on a grid 1e-7..1e-4. The standard
  Kalman filter with the same ``W, V`` is worse (0.164 / 0.075 Nm): the ripple is not white
  noise, and a fixed gain either passes it or lags.
* ``rho = 100`` (Sbar averages about 100 samples) and ``sigma = 2 /A`` (``beta_k > 1`` above
  0.5 A, about 1.75 Nm of link torque: under large load the robust branch is held back) came
  from grids rho 0.5..1000, sigma 0.5..20. The optimum is flat: the best grid point
  (``V = 0.03, rho = 10``) is 0.6 % better on the worse joint than these defaults.
  Result: 0.117 / 0.071 Nm, 0.97 / 0.94 of each joint's own best-tuned low-pass.
* low-pass: on this data the best second-order filter is strongly over-damped: the error is
  smallest near its first-order limit (``zeta >> 1``, corner ``omega / (2 zeta)``), 0.121 /
  0.0755 Nm. The defaults ``omega = 2 pi 50 rad/s, zeta = 12`` are the one grid point (f
  1..200 Hz x zeta 0.5..50) that minimises the worse joint's ratio to its own best.
* method 5: once the kinematic-error model is removed, what is left of the measurement error
  is link-encoder quantization (RMS about 0.035 Nm = ``d_l k_f0 / sqrt(12)``). The best grid
  point (W5 3e-5..3e-4, V5 5e-4..2e-3, rho5 3..30, sigma5 1..5) is ``W5 = 3e-5,
  V5 = 5e-4, rho5 = 30, sigma5 = 5``: 0.022 / 0.016 Nm, 0.18 / 0.21 of the best low-pass.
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

from mrm_cosim.params import ArmParams, ParameterError, _p, _validate_fields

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
    return _p(default, "1", desc)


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
    # --- harmonic drive compliance (MODEL.md section 2), defaults = reference joint
    gamma: float = _p(_ARM.gamma, "1", "harmonic-drive reduction ratio", lo=1.0, lo_open=False)
    k_f0: float = _p(_ARM.k_f0, "N.m/rad", "flexspline stiffness at zero torque", **POS)
    c_f: float = _p(_ARM.c_f, "1/(N.m)", "flexspline stiffening", **POS)
    k_w0: float = _p(_ARM.k_w0, "N.m/rad", "wave-generator stiffness at zero torque", **POS)
    c_w: float = _p(_ARM.c_w, "1/(N.m)", "wave-generator stiffening", **POS)
    # --- kinematic-error model e_ke = A_ke sin(2 theta + phi_ke) (method 5 only)
    A_ke: float = _p(_ARM.A_ke, "rad", "kinematic error amplitude, link side", **NONNEG)
    phi_ke: float = _p(_ARM.phi_ke, "rad", "kinematic error phase")
    h_s: float = _p(_ARM.h_s, "s", "sample period", **POS)
    # --- Kalman / AREKF / RARKF (methods 2, 3, 4), MODEL.md section 6
    W: float = _p(
        1e-6, "N.m2", "process-noise variance of the torque random walk, per sample", **POS
    )
    V: float = _p(0.02, "N.m2", "measurement-noise variance of tau_meas", **POS)
    rho: float = _p(
        100.0, "1", "forgetting factor of the observed innovation variance Sbar", **NONNEG
    )
    sigma: float = _p(2.0, "1/A", "redundancy scale: beta = (sigma i)^2 if > 1 else 1", **NONNEG)
    # --- second-order low-pass w^2 / (s^2 + 2 zeta w s + w^2), ZOH (method 1)
    omega: float = _p(2.0 * math.pi * 50.0, "rad/s", "low-pass natural frequency", **POS)
    zeta: float = _p(12.0, "1", "low-pass damping ratio", **POS)
    # --- method 5: RARKF on the compensated torsion, plus RLS refinement of the ripple
    W5: float = _p(3e-5, "N.m2", "method 5: process-noise variance per sample", **POS)
    V5: float = _p(5e-4, "N.m2", "method 5: measurement-noise variance", **POS)
    rho5: float = _p(30.0, "1", "method 5: forgetting factor of Sbar", **NONNEG)
    sigma5: float = _p(5.0, "1/A", "method 5: redundancy scale", **NONNEG)
    ke_adapt: int = _i(
        1,
        "method 5: 1 = refine the ripple coefficients by recursive least "
        "squares, 0 = use the A_ke, phi_ke model only",
    )
    ke_lambda: float = _p(
        0.9999, "1", "method 5: RLS forgetting factor", lo=0.0, hi=1.0, lo_open=True, hi_open=False
    )
    ke_p0: float = _p(1.0, "1", "method 5: initial RLS covariance (normalised)", **POS)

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
        _validate_fields(self)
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
