"""The N-joint plant of an arm file behind flat, named inputs, outputs and parameters.

:class:`ArmStepper` is :class:`mrm_cosim.plant.stepper.PlantStepper` for the chain of
:mod:`mrm_cosim.plant.chain`: the MRMPlant FMU built with ``mrm-cosim build --arm`` copies
values between it and pythonfmu. Its ports are those of :mod:`mrm_cosim.ports` generated for
N joints; its parameters are the arm's (``g``, ``h_s``, ``m_p``, ``seed``) and, per joint i,
every joint-module, effect and link field with the suffix ``_i`` (``gamma_1``, ``hyst_tau_2``,
``lc_3``, ...), defaulting to the arm file's values. :func:`simulate_arm` is the batch path
(a whole torque record at compiled speed, the measurement columns of docs/measurements.md for
N joints). No FMI import here.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import numba as nb
import numpy as np

from mrm_cosim.arm import JOINT_FIELDS, LINK_FIELDS, Arm, Joint, Link
from mrm_cosim.params import ParameterError
from mrm_cosim.plant import chain
from mrm_cosim.plant.chain import (
    HEAD,
    P_H_S,
    STRIDE,
    C_K_t,
    C_lsb_i,
    C_N_l,
    C_N_m,
    C_sigma_i,
    C_tau_max,
    advance,
)
from mrm_cosim.plant.dynamics import N_COARSE, N_SUB
from mrm_cosim.plant.model import DivergenceError
from mrm_cosim.plant.stepper import BAD_INPUT, BAD_STEP, DIVERGED, NEED_NOISE, OK, step_problem
from mrm_cosim.ports import (
    N_SUB_MAX,
    PLANT_INT_PARAMS,
    Port,
    plant_inputs,
    plant_outputs,
    plant_state_params,
)

_ARM_LEVEL = ("g", "h_s", "m_p", "seed")
#: noise rows drawn at a time (the current sensor's stream, as :func:`simulate_arm` draws it)
NOISE_BLOCK = 4096
# step_io returns the status codes of plant.stepper (OK, BAD_STEP, BAD_INPUT, DIVERGED, NEED_NOISE)


def parameter_names(n: int) -> list[str]:
    """The plant parameters of an ``n``-joint arm, in FMU declaration order."""
    per_joint = JOINT_FIELDS + LINK_FIELDS
    return list(_ARM_LEVEL) + [f"{f}_{i}" for i in range(1, n + 1) for f in per_joint]


def arm_values(arm: Arm) -> dict[str, float]:
    """The parameters of :func:`parameter_names` of ``arm``, by name."""
    out = {k: float(getattr(arm, k)) for k in _ARM_LEVEL}
    for i, (jt, lk) in enumerate(zip(arm.joints, arm.links, strict=True), 1):
        out.update({f"{f}_{i}": float(getattr(jt, f)) for f in JOINT_FIELDS})
        out.update({f"{f}_{i}": float(getattr(lk, f)) for f in LINK_FIELDS})
    return out


def arm_with_values(arm: Arm, values: dict[str, Any]) -> Arm:
    """``arm`` with the parameters of :func:`parameter_names` in ``values`` applied (others
    ignored), validated: ParameterError lists every problem."""
    n = arm.n
    top = {k: float(values[k]) for k in _ARM_LEVEL if k in values}
    joints, links = [], []
    for i in range(1, n + 1):
        jt, lk = arm.joints[i - 1], arm.links[i - 1]
        jc = {f: float(values[f"{f}_{i}"]) for f in JOINT_FIELDS if f"{f}_{i}" in values}
        lc = {f: float(values[f"{f}_{i}"]) for f in LINK_FIELDS if f"{f}_{i}" in values}
        joints.append(jt.replace(**jc) if jc else jt)
        links.append(lk.replace(**lc) if lc else lk)
    return arm.replace(joints=tuple(joints), links=tuple(links), **top).validate("plant parameters")


def _info(name: str, arm: Arm) -> tuple[str, str]:
    """Unit and description of a parameter of :func:`parameter_names`."""
    if name in _ARM_LEVEL:
        f = next(f for f in fields(Arm) if f.name == name)
        return f.metadata["unit"], f.metadata["description"]
    stem, i = name.rsplit("_", 1)
    cls = Joint if stem in JOINT_FIELDS else Link
    f = next(f for f in fields(cls) if f.name == stem)
    return f.metadata["unit"], f"{f.metadata['description']}, joint {i}" if cls is Joint else \
        f"{f.metadata['description']}, link {i}"


def layout(n: int) -> dict[str, int]:
    """Offsets in the stepper's one float64 array, which holds everything a step touches, so
    that the step is one compiled call with one array argument: numba's dispatcher checks
    each array argument's type on every call, and with the six arrays of one step (state,
    parameters, noise, command, work space) that was most of the call's cost (measured in
    docs/integrator.md, "The plant FMU's speed"). ``x`` the state (5 N), ``hint`` the
    compliance warm start (4 N), ``tau_f`` (N), ``out`` the outputs (8 N), ``t`` time, ``k``
    the noise rows used, ``n_sub``, ``n_coarse``, ``rows`` the noise rows drawn, ``cmd`` the
    held command (N), ``p`` :func:`mrm_cosim.plant.chain.pack` (``chain.n_params(n)``),
    ``ws`` :func:`mrm_cosim.plant.chain.work_space` (row major), ``noise`` one block of N
    standard normals per sample (``NOISE_BLOCK`` rows)."""
    cmd, p, ws, noise, size = offsets(n)
    return {"x": 0, "hint": 5 * n, "tau_f": 9 * n, "out": 10 * n, "t": 18 * n,
            "k": 18 * n + 1, "n_sub": 18 * n + 2, "n_coarse": 18 * n + 3, "rows": 18 * n + 4,
            "cmd": cmd, "p": p, "ws": ws, "noise": noise, "size": size}


@nb.njit(cache=True)
def offsets(n: int) -> tuple[int, int, int, int, int]:
    """Where :func:`layout`'s ``cmd``, ``p``, ``ws`` and ``noise`` start, and its size (for
    compiled code, which cannot read a dict)."""
    cmd = 18 * n + 5
    p = cmd + n
    ws = p + chain.n_params(n)
    noise = ws + chain.WS_ROWS * chain.ws_cols(n)
    return cmd, p, ws, noise, noise + NOISE_BLOCK * n


def ws_cols(n: int) -> int:
    """Columns of :func:`mrm_cosim.plant.chain.work_space`."""
    return chain.ws_cols(n)


@nb.njit(cache=True)
def _sensors_into(out: np.ndarray, x: np.ndarray, tau_f: np.ndarray, tau_cmd: np.ndarray,
                  noise: np.ndarray, p: np.ndarray) -> None:
    """Outputs in the order of :func:`mrm_cosim.ports.plant_outputs` (docs/model.md section 5).
    Compiled without fastmath: the quantization rounds exactly as :func:`simulate_arm`."""
    n = int(p[0])
    for j in range(n):
        o = HEAD + j * STRIDE
        dm = 2.0 * np.pi / p[o + C_N_m]
        dl = 2.0 * np.pi / p[o + C_N_l]
        tmax = p[o + C_tau_max]
        c = min(max(tau_cmd[j], -tmax), tmax)
        lsb = p[o + C_lsb_i]
        out[j] = dm * np.rint(x[n + j] / dm)
        out[n + j] = dl * np.rint(x[j] / dl)
        out[2 * n + j] = lsb * np.rint((c / p[o + C_K_t] + noise[j] * p[o + C_sigma_i]) / lsb)
        out[3 * n + j] = tau_f[j]
        out[4 * n + j] = x[j]
        out[5 * n + j] = x[2 * n + j]
        out[6 * n + j] = x[n + j]
        out[7 * n + j] = tau_f[j]


@nb.njit(cache=True)
def step_io(a: np.ndarray, n: int, h: float) -> int:
    """One communication step of ``h`` seconds in one compiled call (``stepper.step_io`` for
    N joints): checks, :func:`mrm_cosim.plant.chain.advance` with the command held, the
    sensors. ``a`` is the stepper's array (:func:`layout` of ``n`` joints); a step's current
    uses the noise of its last sample."""
    c, po, wo, no, _ = offsets(n)
    p = a[po:wo]
    tau_cmd = a[c:c + n]
    hs = p[P_H_S]
    r = h / hs
    if not 0.5 <= r < 1e9:  # also NaN
        return BAD_STEP
    m = int(np.rint(r))
    if abs(m * hs - h) > 1e-9 * h:
        return BAD_STEP
    for j in range(n):
        if not np.isfinite(tau_cmd[j]):
            return BAD_INPUT
    k_at = 18 * n + 1
    k = int(a[k_at]) + m
    if k > int(a[18 * n + 4]):
        return NEED_NOISE
    ws = a[wo:no].reshape((chain.WS_ROWS, chain.ws_cols(n)))
    x = a[0:5 * n]
    hint = a[5 * n:9 * n]
    tau_f = a[9 * n:10 * n]
    if not advance(a[18 * n], x, tau_cmd, p, m, int(a[18 * n + 2]), int(a[18 * n + 3]),
                   hint, tau_f, ws):
        return DIVERGED
    a[k_at] = k
    a[18 * n] += m * hs
    noise = a[no + (k - 1) * n:no + k * n]
    _sensors_into(a[10 * n:18 * n], x, tau_f, tau_cmd, noise, p)
    return OK


class ArmStepper:
    """One N-joint plant instance with named I/O; time advances in whole sample periods.

    The outputs are kept in :attr:`out` in the order of :meth:`output_names`; the current
    noise is drawn in blocks of N normals per sample (the stream of :func:`simulate_arm`).
    """

    def __init__(self, arm: Arm, x0: np.ndarray | None = None, n_sub: int = N_SUB,
                 t0: float = 0.0, n_coarse: int = N_COARSE) -> None:
        self.arm = arm.validate()
        n = self.n = arm.n
        if not 1 <= int(n_sub) <= N_SUB_MAX:
            raise ParameterError(f"parameter n_sub = {n_sub} is outside its allowed range "
                                 f"[1, {N_SUB_MAX}]")
        if not 0 <= int(n_coarse) <= N_SUB_MAX:
            raise ParameterError(f"parameter n_coarse = {n_coarse} is outside its allowed range "
                                 f"[0, {N_SUB_MAX}]")
        lay = self._lay = layout(n)
        self.a = np.zeros(lay["size"])
        self.p = self.a[lay["p"]:lay["ws"]]
        self.p[:] = chain.pack(arm)
        self.w = self.a[0:lay["cmd"]]
        self.x = self.a[0:5 * n]
        self.hint = self.a[lay["hint"]:lay["tau_f"]]
        self.tau_f = self.a[lay["tau_f"]:lay["out"]]
        #: outputs in the order of :meth:`output_names`, rewritten in place by each step
        self.out = self.a[lay["out"]:lay["t"]]
        #: the command (N floats) that :meth:`step` holds: write it, then step
        self.cmd = self.a[lay["cmd"]:lay["p"]]
        self._noise = self.a[lay["noise"]:lay["size"]].reshape((NOISE_BLOCK, n))
        self.x[:] = chain.initial_state(n, gamma=chain.gammas(arm)) if x0 is None else x0
        self.a[lay["t"]] = float(t0)
        self.a[lay["n_sub"]] = int(n_sub)
        self.a[lay["n_coarse"]] = int(n_coarse)
        self._hs = arm.h_s
        self.tau_f[:] = [chain.transmission(self.x, self.p, j, 0.0)[0] for j in range(n)]
        self.rng = np.random.default_rng(int(arm.seed))
        _sensors_into(self.out, self.x, self.tau_f, np.zeros(n), np.zeros(n), self.p)

    @property
    def t(self) -> float:
        return float(self.a[self._lay["t"]])

    @staticmethod
    def output_names(n: int) -> list[str]:
        return [p.name for p in plant_outputs(n)]

    @staticmethod
    def ports(arm: Arm) -> list[Port]:
        """Inputs, outputs and parameters, in FMU declaration order; parameter defaults are
        the arm's."""
        n = arm.n
        vals = arm_values(arm)
        params = []
        for name in parameter_names(n):
            unit, desc = _info(name, arm)
            params.append(Port(name, "parameter", unit, desc,
                               "Integer" if name == "seed" else "Real", vals[name]))
        return (plant_inputs(n) + plant_outputs(n) + params + plant_state_params(n)
                + PLANT_INT_PARAMS)

    @classmethod
    def from_values(cls, values: dict[str, Any], arm: Arm, t0: float = 0.0) -> ArmStepper:
        """Build from FMU parameter values over ``arm`` (the defaults), the clock at ``t0``;
        ParameterError lists the bad ones."""
        bad = [f"parameter {k} = {v!r} is not a finite number" for k, v in values.items()
               if not math.isfinite(float(v))]
        if bad:
            raise ParameterError("; ".join(bad))
        a = arm_with_values(arm, values)
        n = a.n
        g = chain.gammas(a)

        def vec(stem: str):
            return [float(values.get(f"{stem}_{i}", 0.0)) for i in range(1, n + 1)]

        q0 = np.array(vec("q0"))
        qd0 = np.array(vec("q_dot0"))
        th0 = np.array([float(values.get(f"theta0_{i}", 0.0)) for i in range(1, n + 1)])
        thd0 = np.array([float(values.get(f"theta_dot0_{i}", 0.0)) for i in range(1, n + 1)])
        x0 = chain.initial_state(n, q0, qd0, th0, thd0, g)
        return cls(a, x0, int(values.get("n_sub", N_SUB)), t0=t0,
                   n_coarse=int(values.get("n_coarse", N_COARSE)))

    def advance(self, tau_cmd, t: float, h: float) -> str | None:
        """Advance by ``h`` (a whole number of sample periods) with ``tau_cmd`` (N floats)
        held. Returns an error message, or None; on error the state stays at the last sane
        sample."""
        self.cmd[:] = tau_cmd
        return self.step(t, h)

    def step(self, t: float, h: float) -> str | None:
        """:meth:`advance` with the command already in :attr:`cmd` (the FMU's hot path)."""
        rc = step_io(self.a, self.n, h)
        if rc == OK:
            return None
        if rc == NEED_NOISE:
            self.draw_noise(h)
            return self.step(t, h)
        return step_problem(rc, t, h, self._hs, tuple(self.cmd.tolist()))

    def draw_noise(self, h: float) -> None:
        """Draw the noise blocks a step of ``h`` needs (``step_io`` returned NEED_NOISE; also
        the FMU's native step, ``mrm_cosim.plant.native``)."""
        k_at, rows_at = self._lay["k"], self._lay["rows"]
        m = round(h / self._hs)
        while self.a[k_at] + m > self.a[rows_at]:
            self.a[k_at] -= self.a[rows_at]
            self._noise[:] = self.rng.standard_normal((NOISE_BLOCK, self.n))
            self.a[rows_at] = NOISE_BLOCK

    def warm_up(self) -> None:
        """Compile the step kernel now (or load it from numba's cache) on a copy of the state."""
        a = self.a.copy()
        a[self._lay["cmd"]:self._lay["p"]] = 0.0
        a[self._lay["rows"]] = 1.0
        a[self._lay["k"]] = 0.0
        step_io(a, self.n, self._hs)

    def outputs(self) -> dict[str, float]:
        return dict(zip(self.output_names(self.n), self.out.tolist(), strict=True))


def simulate_arm(tau_cmd: np.ndarray, arm: Arm, x0: np.ndarray | None = None,
                 n_sub: int = N_SUB, t0: float = 0.0, seed: int | None = None,
                 n_coarse: int = N_COARSE) -> dict[str, np.ndarray]:
    """Drive the N-joint plant with a torque record (K x N), row k held over sample k.

    Returns the measurement-file columns for the K rows (``_1 .. _N``; sensors of row k at
    ``t_k``, the current of row k from ``tau_cmd[k]``), the true signals and the ``state``
    (K x 5N), as :func:`mrm_cosim.plant.model.simulate_open_loop` does for two joints.
    """
    arm = arm.validate()
    n = arm.n
    tau_cmd = np.ascontiguousarray(np.asarray(tau_cmd, dtype=float).reshape(-1, n))
    if not np.all(np.isfinite(tau_cmd)):
        raise ValueError("tau_cmd holds a non-finite value")
    p = chain.pack(arm)
    x0 = chain.initial_state(n, gamma=chain.gammas(arm)) if x0 is None else np.asarray(x0, float)
    xs, tf, done = chain.simulate(x0, t0, tau_cmd, p, int(n_sub), int(n_coarse))
    k = tau_cmd.shape[0]
    if done < k:
        raise DivergenceError(f"plant state diverged at sample {done} "
                              f"(t = {t0 + done * arm.h_s:.6g} s)")
    xs, tf = xs[:k], tf[:k]
    rng = np.random.default_rng(int(arm.seed if seed is None else seed))
    noise = rng.standard_normal((k, n))
    out = {"time": t0 + arm.h_s * np.arange(k), "state": xs}
    for j, jt in enumerate(arm.joints):
        i = j + 1
        dm, dl = 2.0 * np.pi / jt.N_m, 2.0 * np.pi / jt.N_l
        c = np.clip(tau_cmd[:, j], -jt.tau_max, jt.tau_max)
        out[f"tau_cmd_{i}"] = tau_cmd[:, j]
        out[f"current_{i}"] = jt.lsb_i * np.rint((c / jt.K_t + noise[:, j] * jt.sigma_i)
                                                 / jt.lsb_i)
        out[f"theta_meas_{i}"] = dm * np.rint(xs[:, n + j] / dm)
        out[f"q_meas_{i}"] = dl * np.rint(xs[:, j] / dl)
        out[f"tau_sensor_{i}"] = tf[:, j]
        out[f"q_{i}"] = xs[:, j]
        out[f"theta_{i}"] = xs[:, n + j]
        out[f"q_dot_{i}"] = xs[:, 2 * n + j]
        out[f"theta_dot_{i}"] = xs[:, 3 * n + j]
        out[f"tau_f_{i}"] = tf[:, j]
    return out


#: name of the arm file in the resources of an FMU built with ``mrm-cosim build --arm``
ARM_RESOURCE = "arm.toml"


def arm_in_resources(resources: str | None) -> Arm | None:
    """The arm of an FMU's ``resources/arm.toml``, or None when the FMU carries none (the
    2-DOF reference plant)."""
    if not resources:
        return None
    from pathlib import Path

    from mrm_cosim.arm import load_arm

    f = Path(resources) / ARM_RESOURCE
    return load_arm(f) if f.is_file() else None
