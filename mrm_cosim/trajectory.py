"""Desired joint trajectories: sums of sinusoids with a smooth start (docs/model.md section 7).

Per joint ``i``::

    g_i(t)   = offset_i + sum_k A_ik sin(2 pi f_ik t + phi_ik)
    q_d_i(t) = s(t) g_i(t),   s(t) = 10 u^3 - 15 u^4 + 6 u^5,  u = clip(t / t_ramp, 0, 1)

``s`` is the quintic smooth step (``s, s', s''`` are 0 at ``t = 0`` and ``s = 1, s' = s'' = 0``
at ``t_ramp``), so ``q_d, q_d_dot, q_d_ddot`` all start at 0 whatever the phases: the arm starts
hanging at rest (docs/model.md section 5) without a jump. Derivatives are exact (product rule).

The default is the paper's experiment (its Figs. 7-8): a 0.5 rad sinusoid on each joint; the
paper does not give the frequency, 0.5 Hz is used, with a 1 s ramp.

:class:`TrajectoryParams` is flat (``amp_i_k``, ``freq_i_k``, ``phase_i_k`` for ``k = 1..3``,
``offset_i``, ``t_ramp``) so that every field is an FMU parameter of
``fmus/trajectory_generator.py``. It is the 2-joint class of :func:`trajectory_params`, which
derives the same fields for any joint count from one declaration per joint (the
TrajectoryGenerator built with ``mrm-cosim build --arm`` has the arm's joint count).
"""

from __future__ import annotations

import math
import re
from dataclasses import fields, make_dataclass, replace
from functools import cache
from typing import Any, ClassVar

import numpy as np

from mrm_cosim.params import ParameterError, param

#: joints of the default reference (the 2-DOF arm); :func:`trajectory_params` makes any count
N_JOINTS = 2
#: sinusoid components per joint
N_COMP = 3
#: most joints a reference may have (an arm has 1..7, ``mrm_cosim.arm.MAX_JOINTS``)
MAX_JOINTS = 7

_NONNEG = dict(lo=0.0, lo_open=False)
#: the paper's reference on every joint: component 1 of 0.5 rad at 0.5 Hz
PAPER_AMPLITUDE, PAPER_FREQUENCY = 0.5, 0.5


def _joint_fields(i: int) -> list[tuple[str, type, Any]]:
    """The fields of joint ``i``'s reference: ``amp_i_k, freq_i_k, phase_i_k`` for k = 1..3,
    declared once here for every joint (component 1 defaults to the paper's sinusoid)."""
    out: list[tuple[str, type, Any]] = []
    for k in range(1, N_COMP + 1):
        first = k == 1
        what = f"joint {i}, component {k}"
        out += [
            (f"amp_{i}_{k}", float, param(PAPER_AMPLITUDE if first else 0.0, "rad",
                                          f"{what}: amplitude", lo=-10.0, hi=10.0)),
            (f"freq_{i}_{k}", float, param(PAPER_FREQUENCY if first else 0.0, "Hz",
                                           f"{what}: frequency", lo=0.0, hi=50.0,
                                           lo_open=False)),
            (f"phase_{i}_{k}", float, param(0.0, "rad", f"{what}: phase")),
        ]
    return out


class _TrajectoryFields:
    """Methods of every :func:`trajectory_params` class."""

    #: joints of this class (set by :func:`trajectory_params`)
    n: ClassVar[int] = N_JOINTS

    def validate(self):
        """Raise :class:`ParameterError` naming the first field outside its range."""
        for f in fields(self):
            lo, hi, lo_open, hi_open = f.metadata["range"]
            v = getattr(self, f.name)
            x = float(v)
            ok = (
                math.isfinite(x)
                and (x > lo if lo_open else x >= lo)
                and (x < hi if hi_open else x <= hi)
            )
            if not ok:
                lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
                raise ParameterError(
                    f"parameter {f.name} = {v!r} is outside its allowed range "
                    f"{lb}{lo:g}, {hi:g}{rb}"
                )
        return self

    def replace(self, **changes: float):
        return replace(self, **changes)

    @classmethod
    def from_values(cls, values: dict[str, Any]):
        """Build from a flat name -> value mapping (FMU parameters), validated."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ParameterError(f"unknown trajectory parameter(s): {', '.join(unknown)}")
        return cls(**{k: float(v) for k, v in values.items()}).validate()

    @classmethod
    def field_info(cls) -> list[tuple[str, str, str, float]]:
        """(name, unit, description, default) of every field, declaration order."""
        return [
            (f.name, f.metadata["unit"], f.metadata["description"], f.default)
            for f in fields(cls)
        ]


@cache
def trajectory_params(n: int) -> type:
    """The frozen parameter class of an ``n``-joint reference (``n`` = 1..:data:`MAX_JOINTS`).

    Its fields, in FMU declaration order: joint 1's ``amp_1_k, freq_1_k, phase_1_k``
    (k = 1..3), ..., joint n's, then ``offset_1 .. offset_n`` and ``t_ramp``; every joint
    defaults to the paper's 0.5 rad, 0.5 Hz sinusoid. ``trajectory_params(2)`` is
    :class:`TrajectoryParams`, the 2-DOF TrajectoryGenerator's interface.
    """
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_JOINTS:
        raise ParameterError(f"a reference has 1 to {MAX_JOINTS} joints, not {n!r}")
    specs = [f for i in range(1, n + 1) for f in _joint_fields(i)]
    specs += [(f"offset_{i}", float, param(0.0, "rad", f"joint {i}: constant offset (reached "
                                           "after the ramp)", lo=-10.0, hi=10.0))
              for i in range(1, n + 1)]
    specs.append(("t_ramp", float, param(1.0, "s", "duration of the smooth start (0: none)",
                                         **_NONNEG)))
    name = "TrajectoryParams" if n == N_JOINTS else f"TrajectoryParams{n}"
    cls = make_dataclass(name, specs, bases=(_TrajectoryFields,), frozen=True, namespace={
        "n": n, "__doc__": f"Sum-of-sinusoid reference of {n} joints, {N_COMP} components per "
        "joint (unused ones: amplitude 0); see :func:`trajectory_params`."})
    cls.__module__ = __name__
    return cls


#: the 2-DOF reference's parameters (the default TrajectoryGenerator FMU's)
TrajectoryParams = trajectory_params(N_JOINTS)


def joint_count(values: dict[str, Any]) -> int:
    """The joints that the parameter names in ``values`` need (``amp_3_1`` needs 3), at least
    :data:`N_JOINTS`; a name beyond :data:`MAX_JOINTS` is left for ``from_values`` to refuse."""
    n = N_JOINTS
    for k in values:
        m = _JOINT_OF.match(k)
        if m and int(m.group(1)) <= MAX_JOINTS:
            n = max(n, int(m.group(1)))
    return n


_JOINT_OF = re.compile(r"^(?:amp|freq|phase|offset)_(\d+)(?:_\d+)?$")


class SinusoidTrajectory:
    """Evaluates the reference of :class:`TrajectoryParams` (plain floats, no state)."""

    def __init__(self, params: Any = None) -> None:
        self.p = (params or TrajectoryParams()).validate()
        p = self.p
        #: joints of the reference
        self.n = p.n
        self._comp = []
        for i in range(1, p.n + 1):
            c = []
            for k in range(1, N_COMP + 1):
                a = getattr(p, f"amp_{i}_{k}")
                if a != 0.0:
                    c.append(
                        (
                            a,
                            2.0 * math.pi * getattr(p, f"freq_{i}_{k}"),
                            getattr(p, f"phase_{i}_{k}"),
                        )
                    )
            self._comp.append((getattr(p, f"offset_{i}"), c))

    def _ramp(self, t: float) -> tuple[float, float, float]:
        tr = self.p.t_ramp
        if tr <= 0.0 or t >= tr:
            return 1.0, 0.0, 0.0
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        u = t / tr
        u2 = u * u
        s = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
        ds = 30.0 * u2 * (1.0 - u) ** 2 / tr
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (tr * tr)
        return s, ds, dds

    def joint(self, i: int, t: float) -> tuple[float, float, float]:
        """``(q_d, q_d_dot, q_d_ddot)`` of joint ``i`` (1-based) at time ``t``."""
        off, comp = self._comp[i - 1]
        g, dg, ddg = off, 0.0, 0.0
        for a, w, ph in comp:
            sn = math.sin(w * t + ph)
            cs = math.cos(w * t + ph)
            g += a * sn
            dg += a * w * cs
            ddg -= a * w * w * sn
        s, ds, dds = self._ramp(t)
        return s * g, ds * g + s * dg, dds * g + 2.0 * ds * dg + s * ddg

    def __call__(self, t: float) -> list[tuple[float, float, float]]:
        """Every joint's ``(q_d, q_d_dot, q_d_ddot)`` at ``t``."""
        return [self.joint(i, t) for i in range(1, self.n + 1)]

    def sample(self, time: np.ndarray) -> dict[str, np.ndarray]:
        """Arrays ``q_d_i, q_d_dot_i, q_d_ddot_i`` on a time grid."""
        out: dict[str, np.ndarray] = {}
        for i in range(1, self.n + 1):
            v = np.array([self.joint(i, float(t)) for t in time]).reshape(-1, 3)
            out[f"q_d_{i}"], out[f"q_d_dot_{i}"], out[f"q_d_ddot_{i}"] = v.T
        return out


# --------------------------------------------------------------------------------------------
# Excitations for offline experiments (estimator cross-validation, synthetic measurements)

#: excitation kinds of :func:`excitation`
EXCITATIONS: tuple[str, ...] = (
    "sines_slow",
    "sines_fast",
    "point_to_point",
    "chirp",
    "low_torque",
    "payload_change",
)


def _smooth_step(u: np.ndarray) -> np.ndarray:
    """Quintic smooth step ``10 u^3 - 15 u^4 + 6 u^5`` on ``clip(u, 0, 1)`` (zero rate and
    acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def excitation(kind: str, t: np.ndarray, seed: int, amplitude: float = 1.0) -> np.ndarray:
    """Desired link angles (N x 2, rad) of one excitation kind, started smoothly from 0.

    Parameters
    ----------
    kind : str
        One of :data:`EXCITATIONS`:

        * ``sines_slow``: three sinusoids per joint at 0.05..0.4 Hz, 0.5 / 0.6 rad in all
          (the reference experiment's kind, slower);
        * ``sines_fast``: three sinusoids at 0.4..1.2 Hz, 0.25 / 0.3 rad (motor speeds of
          100..250 rad/s, torques with fast content);
        * ``point_to_point``: quintic moves of 0.5..1.2 s between random targets within
          +-0.6 rad, each followed by a rest of 0.3..1.2 s (the speed crosses zero and the torque
          is static during the rests);
        * ``chirp``: a linear chirp 0.05 -> 2 Hz over the run, amplitude falling as
          ``1 / (1 + (f / 0.5 Hz)^2)`` from 0.4 rad so that the acceleration stays bounded;
        * ``low_torque``: 0.04..0.08 rad sinusoids at 0.1..0.6 Hz about the hanging position
          (gravity and inertial torques of a few percent of the others);
        * ``payload_change``: as ``sines_slow``; the payload change itself is a property of
          the run (``synthesize(..., payload_change=...)``).
    t : ndarray
        Sample times (s), starting at 0.
    seed : int
        Seed of the random frequencies, phases, amplitudes and targets.
    amplitude : float
        Factor on every angle.

    Returns
    -------
    ndarray
        ``q_d`` (N x 2), ramped in over the first second (quintic smooth step) so that the arm
        starts from hanging rest without a jump.
    """
    if kind not in EXCITATIONS:
        raise ParameterError(f"unknown excitation {kind!r}; known: {', '.join(EXCITATIONS)}")
    t = np.asarray(t, dtype=float)
    rng = np.random.default_rng([int(seed), EXCITATIONS.index(kind)])
    q = np.zeros((len(t), 2))
    dur = float(t[-1]) if len(t) else 0.0

    def sines(amps: tuple[float, float], f_lo: float, f_hi: float) -> None:
        for j, amp in enumerate(amps):
            f = rng.uniform(f_lo, f_hi, 3)
            ph = rng.uniform(0.0, 2.0 * np.pi, 3)
            a = amp * rng.dirichlet(np.ones(3))
            for ak, fk, pk in zip(a, f, ph, strict=True):
                q[:, j] += ak * (np.sin(2.0 * np.pi * fk * t + pk) - np.sin(pk))

    if kind in ("sines_slow", "payload_change"):
        sines((0.5, 0.6), 0.05, 0.4)
    elif kind == "sines_fast":
        sines((0.25, 0.3), 0.4, 1.2)
    elif kind == "low_torque":
        sines((0.04, 0.08), 0.1, 0.6)
    elif kind == "chirp":
        f0, f1 = 0.05, 2.0
        ft = f0 + (f1 - f0) * t / max(dur, 1e-9)  # instantaneous frequency
        phase = 2.0 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / max(dur, 1e-9))
        for j, amp in enumerate((0.4, 0.4)):
            ph = rng.uniform(0.0, 2.0 * np.pi)
            q[:, j] = amp / (1.0 + (ft / 0.5) ** 2) * (np.sin(phase + ph) - np.sin(ph))
    else:  # point_to_point
        for j in range(2):
            tk, prev = 1.0, 0.0
            while tk < dur:
                move = rng.uniform(0.5, 1.2)
                rest = rng.uniform(0.3, 1.2)
                target = rng.uniform(-0.6, 0.6)
                q[:, j] += (target - prev) * _smooth_step((t - tk) / move)
                prev, tk = target, tk + move + rest
    return amplitude * q * _smooth_step(t)[:, None]
