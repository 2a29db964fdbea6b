"""Parameters of the decentralized joint controller (docs/model.md section 7, paper eqs. (36)-(48)).

:class:`ControllerParams` is flat (every field is also an FMU parameter of
``fmus/decentralized_controller.py``), frozen, and carries unit, description and allowed range
in its field metadata. The defaults are the tuned set measured by ``benchmarks/tracking.py``
(``mrm_cosim.controller.law`` gives the reasoning).

Integer-valued fields (``kind``, ``feedback``, ``joint``) are stored as ``int``; their named
values are the module constants ``KIND_*`` and ``FEEDBACK_*``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

from mrm_cosim.params import ArmParams, ParameterError, param, validate_fields

#: control law: the paper's decentralized robust law (41) / a PD baseline on the fed-back angle
KIND_ROBUST, KIND_PD = 0, 1
#: fed-back position: link encoder / motor encoder over gamma / motor angle corrected by the
#: estimated torsion phi(tau_hat_lp) and the nominal kinematic error e_ke(theta_meas)
FEEDBACK_LINK, FEEDBACK_MOTOR, FEEDBACK_CORRECTED = 0, 1, 2
KIND_NAMES = {"robust": KIND_ROBUST, "pd": KIND_PD}
FEEDBACK_NAMES = {"link": FEEDBACK_LINK, "motor": FEEDBACK_MOTOR, "corrected": FEEDBACK_CORRECTED}

_POS = dict(lo=0.0, lo_open=True)
_NONNEG = dict(lo=0.0, lo_open=False)
_INT_FIELDS = ("kind", "feedback", "joint")


def _i(default: int, desc: str, lo: int, hi: int) -> Any:
    return param(default, "1", desc, lo=lo, hi=hi, lo_open=False, hi_open=False)


_ARM = ArmParams()


@dataclass(frozen=True)
class ControllerParams:
    """Gains, filters and nominal model of one joint's controller (docs/model.md section 7).

    Units: angles in rad of the joint (link side) unless "motor shaft" is said; torques in Nm
    at the motor shaft (the controller's output ``tau_cmd`` is a motor torque); ``r`` in rad/s.
    """

    # --- structure (integers) ---
    kind: int = _i(KIND_ROBUST, "control law: 0 robust law (41), 1 PD baseline", 0, 1)
    feedback: int = _i(
        FEEDBACK_CORRECTED,
        "fed-back position: 0 link encoder, 1 motor encoder"
        "/gamma, 2 motor/gamma + e_ke - phi(tau_hat_lp)",
        0,
        2,
    )
    joint: int = _i(1, "joint number i; i - 1 lower joints get coupling compensators", 1, 64)
    # --- sampling ---
    h: float = param(_ARM.h_s, "s", "sample period of the control law", **_POS)
    # --- nominal joint model (the controller's own values; may differ from the plant) ---
    gamma: float = param(_ARM.gamma, "1", "reduction ratio", lo=1.0, lo_open=False)
    I_m: float = param(_ARM.I_m, "kg.m2", "motor rotor + wave generator inertia", **_POS)
    f_c: float = param(_ARM.f_c, "N.m", "nominal Coulomb friction (motor shaft)", **_NONNEG)
    f_s: float = param(_ARM.f_s, "N.m", "nominal Stribeck excess (motor shaft)", **_NONNEG)
    f_tau: float = param(_ARM.f_tau, "s2/rad2", "nominal Stribeck shape on w", **_NONNEG)
    b: float = param(_ARM.b, "N.m.s/rad", "nominal viscous friction per rad/s of w", **_NONNEG)
    eps_w: float = param(0.01, "rad/s", "controller's smoothing of sgn(w) (noise of w)", **_POS)
    k_f0: float = param(_ARM.k_f0, "N.m/rad", "nominal flexspline stiffness at zero torque", **_POS)
    c_f: float = param(_ARM.c_f, "1/(N.m)", "nominal flexspline stiffening", **_POS)
    k_w0: float = param(_ARM.k_w0, "N.m/rad", "nominal wave-generator stiffness", **_POS)
    c_w: float = param(_ARM.c_w, "1/(N.m)", "nominal wave-generator stiffening", **_POS)
    A_ke: float = param(
        _ARM.A_ke, "rad", "nominal kinematic error amplitude (link side)", **_NONNEG
    )
    phi_ke: float = param(_ARM.phi_ke, "rad", "nominal kinematic error phase")
    # --- error dynamics (38) and linear feedback ---
    lam: float = param(30.0, "1/s", "lambda of r = e_dot + lambda e (38)", **_POS)
    k_r: float = param(
        0.08, "N.m.s/rad", "direct gain on r (added to (41); 0 = paper's law)", **_NONNEG
    )
    k_i: float = param(
        5.0, "N.m/rad", "integral gain on int r dt, every joint (added to (41))", **_NONNEG
    )
    m_v: float = param(
        2e-4,
        "kg.m2",
        "virtual rotor inertia on the measured motor acceleration "
        "(damps the link modes under loop delay; added to (41))",
        **_NONNEG,
    )
    f_a: float = param(300.0, "Hz", "first-order low-pass of the motor acceleration", **_POS)
    # --- friction-parameter uncertainty Y(w)'(u_pc + u_pv), (43)-(44) ---
    k_p: float = param(
        0.002, "1", "adaptive PI gain k of u_pc (43), SI units of each element", **_NONNEG
    )
    rho_p1: float = param(
        0.0, "N.m.s/rad", "robust bound on the viscous-parameter error", **_NONNEG
    )
    rho_p2: float = param(0.0, "N.m", "robust bound on the Coulomb-parameter error", **_NONNEG)
    rho_p3: float = param(0.0, "N.m", "robust bound on the Stribeck-level error", **_NONNEG)
    rho_p4: float = param(0.0, "s2/rad2", "robust bound on the Stribeck-shape error", **_NONNEG)
    eps_p1: float = param(0.05, "rad2/s2", "boundary layer of u_pv1 (on Y_1 r)", **_POS)
    eps_p2: float = param(0.05, "rad/s", "boundary layer of u_pv2 (on Y_2 r)", **_POS)
    eps_p3: float = param(0.05, "rad/s", "boundary layer of u_pv3 (on Y_3 r)", **_POS)
    eps_p4: float = param(0.05, "N.m.rad3/s3", "boundary layer of u_pv4 (on Y_4 r)", **_POS)
    # --- non-parametric uncertainty u_u (42) ---
    rho_f: float = param(0.002, "N.m", "robust bound rho of u_u (42)", **_NONNEG)
    eps_f: float = param(0.05, "rad/s", "boundary layer of u_u (on r)", **_POS)
    # --- coupling of lower joints u_jc + u_jv (45)-(46), one pair per lower joint ---
    k2: float = param(0.02, "N.m.s/rad", "proportional gain k2 of u_jc (45), on r", **_NONNEG)
    k2i: float = param(
        0.4, "N.m/rad", "integral gain of u_jc (45), on int r dt (paper: k2^2)", **_NONNEG
    )
    rho_D1: float = param(0.001, "N.m", "robust bound of u_jv1 (46)", **_NONNEG)
    rho_D2: float = param(0.0, "N.m", "robust bound of u_jv2 (46)", **_NONNEG)
    eps_D1: float = param(0.002, "N.m", "boundary layer of u_jv1 (on k2 r)", **_POS)
    eps_D2: float = param(0.002, "N.m", "boundary layer of u_jv2 (on k2 r)", **_POS)
    adapt_max: float = param(0.02, "N.m", "clamp of every adaptive (integral) torque", **_NONNEG)
    # --- signal conditioning ---
    # f_tau_lp: the fed-back torque's lag at the trajectory's frequency costs tracking (it enters
    # tau_lp / gamma and the torsion correction phi(tau_lp)); its noise and the loop's margin
    # limit it. Paper run (benchmarks/paper_experiment.py, 80 s), link RMS / max after 2 s
    # (rad), joints 1 and 2, data-sheet RARKF of issue 12: 3 Hz 1.29e-4 / 2.77e-4, 7.73e-5 /
    # 1.47e-4; 3.5 Hz 1.17e-4 / 2.56e-4, 7.69e-5 / 1.52e-4; 4 Hz 1.10e-4 / 2.59e-4, 7.68e-5 /
    # 1.56e-4; 5 Hz max 3.46e-4 (joint 1); 6 Hz a limit cycle. The margin matters more than the
    # last 6 %: at 4 Hz the 3-joint arm of benchmarks/arm_closed_loop.py (shoulder load ratio
    # 4.8, docs/arm_file.md) oscillates (5.9e-3 rad), at 3.5 Hz it tracks within 2.5e-4 rad
    f_tau_lp: float = param(
        3.5, "Hz", "first-order low-pass of the fed-back torque tau_hat", **_POS
    )
    f_v: float = param(300.0, "Hz", "first-order low-pass of the differentiated angles", **_POS)
    tau_max: float = param(_ARM.tau_max, "N.m", "output clip (motor torque limit)", **_POS)
    # f_tau_ff (last, so that the value references of the fields before it stay those of
    # FMUs built before it; tests/test_fmu_interface.py): the torque feed-forward
    # tau_lp / gamma of (41) cancels the load on the rotor below f_tau_lp; above it the load
    # reappears, and with an estimator that adapts its own
    # bandwidth (issue 12: up to 100 Hz) what the feed-forward passes of the loop's fast
    # modes depends on the estimator. A second pole on this term only (the torsion correction
    # phi(tau_lp) keeps one) fixes it on the controller's side. Measured (session 8, RARKF
    # with the adaptive bandwidth): 3-joint arm of benchmarks/arm_closed_loop.py, max link
    # error after 2 s (rad), joints 1-3: none 9.31e-4, 6.12e-4, 6.33e-4 (an 8.7 Hz mode rings
    # out over 4 s while the estimator opens to 46-77 Hz); 15 Hz 1.85e-4, 1.83e-4, 4.37e-4.
    # The same pole on both paths: 3.19e-4, 2.59e-4, 3.90e-4, but the paper run's joint-1
    # RMS +14 %; on the correction only: a limit cycle (6.1e-3). Paper run (80 s), RMS / max
    # (rad), joints 1 and 2: none 1.127e-4 / 2.15e-4, 7.52e-5 / 1.51e-4; 15 Hz 1.097e-4 /
    # 2.14e-4, 7.37e-5 / 1.41e-4; 10 Hz 1.103e-4 / 2.16e-4, 7.27e-5 / 1.34e-4
    f_tau_ff: float = param(
        15.0, "Hz",
        "second first-order low-pass of the torque feed-forward tau_lp / gamma (0: none)",
        **_NONNEG,
    )

    #: the torque gains (and torque bounds) that :meth:`for_module` scales with the module
    MODULE_SCALED: ClassVar[tuple[str, ...]] = (
        "k_r", "k_i", "m_v", "k_p", "rho_f", "k2", "k2i", "rho_D1", "rho_D2", "eps_D1",
        "eps_D2", "adapt_max")

    def validate(self) -> ControllerParams:
        """Check every field against its range; raise :class:`ParameterError` naming it.

        Returns ``self`` so that ``ControllerParams(...).validate()`` chains.
        """
        validate_fields(self, _INT_FIELDS)
        for bad in ("f_tau_lp", "f_v", "f_a", "f_tau_ff"):
            if getattr(self, bad) < 0.5 / self.h:
                continue
            lo = "[0" if bad == "f_tau_ff" else "(0"  # f_tau_ff = 0: no second stage
            raise ParameterError(
                f"parameter {bad} = {getattr(self, bad)!r} Hz is outside its "
                f"allowed range {lo}, {0.5 / self.h:g}) Hz (Nyquist of h)"
            )
        return self

    def replace(self, **changes: Any) -> ControllerParams:
        return replace(self, **changes)

    @classmethod
    def pd_baseline(cls, **changes: Any) -> ControllerParams:
        """The PD baseline on ``theta_meas / gamma`` with the robust law's bandwidth."""
        return cls(kind=KIND_PD, feedback=FEEDBACK_MOTOR, **changes)

    @classmethod
    def delay_robust(cls, **changes: Any) -> ControllerParams:
        """A set stable with up to 3 samples of loop delay (Jacobi co-simulation), at the price
        of tracking (no integral, lower gain on r); see ``benchmarks/tracking.py``."""
        vals: dict[str, Any] = dict(k_r=0.02, k_i=0.0, m_v=2e-4)
        vals.update(changes)
        return cls(**vals)

    @classmethod
    def for_module(cls, module: Any, **changes: Any) -> ControllerParams:
        """The controller of a joint module (an :class:`mrm_cosim.arm.Joint`, or anything with
        its fields); ``changes`` override any field.

        The nominal model (:data:`NOMINAL_FIELDS`) is the module's. The gains and torque bounds
        of :data:`MODULE_SCALED`, tuned for the reference module, are multiplied by the
        module's rotor inertia in joint units over the reference's, ``I_m gamma / (I_m gamma)
        _ref``: seen from the link they act as ``gamma K`` on a rotor of ``I_m gamma^2``, so a
        module whose load, stiffness and friction scale with its rotor has the reference's
        loop (docs/arm_file.md, "Sizing the modules for the closed loop"). The reference module
        keeps the defaults exactly.
        """
        vals: dict[str, Any] = {n: float(getattr(module, n)) for n in NOMINAL_FIELDS}
        ref = cls()
        s = vals["I_m"] * vals["gamma"] / (ref.I_m * ref.gamma)
        vals.update({n: getattr(ref, n) * s for n in cls.MODULE_SCALED})
        vals.update(changes)
        return cls(**vals)

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> ControllerParams:
        """Build from a flat name -> value mapping (FMU parameters); validated; unknown names
        are refused."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ParameterError(f"unknown controller parameter(s): {', '.join(unknown)}")
        vals: dict[str, Any] = {}
        for k, v in values.items():
            if k in _INT_FIELDS:
                fv = float(v)
                if not math.isfinite(fv) or fv != int(fv):
                    raise ParameterError(f"parameter {k} = {v!r} is not an integer")
                vals[k] = int(fv)
            else:
                vals[k] = float(v)
        return cls(**vals).validate()

    @staticmethod
    def field_info() -> list[tuple[str, str, str, Any, bool]]:
        """(name, unit, description, default, is_integer) of every field, declaration order."""
        return [
            (
                f.name,
                f.metadata["unit"],
                f.metadata["description"],
                f.default,
                f.name in _INT_FIELDS,
            )
            for f in fields(ControllerParams)
        ]


#: the fields of the controller's nominal joint model that a joint module gives (the
#: :class:`~mrm_cosim.params.ArmParams` module fields it shares; its own ``eps_w``, the
#: smoothing of its differentiated, noisy motor speed, is not the plant's ``eps_w``)
NOMINAL_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(ControllerParams)
    if f.name != "eps_w" and f.name in {g.name for g in fields(ArmParams)})
