"""An independent implementation of the N-joint plant, written from the documents only.

Written from docs/model.md sections 1-5, docs/arm_file.md ("The arm it describes") and the
effect definitions of docs/measurements.md section 4 / the docstring of
``mrm_cosim/plant/effects.py``, without reading or importing the plant's kernels
(``mrm_cosim.plant``). It exists to check the plant against (issue 13: "50 ms windows from the
true state against an independent implementation, within 2e-6 rad and 5e-3 Nm";
``benchmarks/arm_independent.py``, ``tests/test_chain_independent.py``). Only
:mod:`mrm_cosim.arm` is used, to read the arm file.

The formulation differs on purpose from the plant's closed-form Lagrangian:

* **Kinematics** by vectors: link i points along ``u_i = (sin a_i, -cos a_i)`` with the absolute
  angle ``a_i = q_1 + ... + q_i`` (``q = 0`` hangs down, docs/model.md section 1); its joint
  sits at ``O_i = sum_{k<i} l_k u_k``.
* **Bodies**: link i's mass ``m_i`` at ``O_i + lc_i u_i`` with inertia ``I_i`` (times
  ``link_inertia_scale``); the actuator mass ``m_a,i`` at link i's tip; the payload ``m_p`` at
  the last tip; rotor i an explicit body on link i-1, a pure inertia ``I_m,i`` (times
  ``motor_inertia_scale``) about joint i's axis turning at ``omega_{i-1} + theta_dot_i`` (its
  mass is in ``m_a,i-1``, docs/model.md section 1).
* **Mass matrix** from the bodies' Jacobians: ``M = sum m J_v' J_v + I J_w' J_w`` over the link
  bodies, and over the generalized coordinates ``(q, theta)`` the rotor terms
  ``I_m J_r' J_r``.
* **Bias** (Coriolis, centrifugal and gravity) by the recursive Newton-Euler algorithm with zero
  joint accelerations and the base accelerated upwards by ``g``. The rotors add no bias: their
  axes are parallel, so their angular-velocity Jacobians are constant.
* **Transmission** (docs/model.md section 2): the torque is the root of the forward compliance
  map, found by :func:`scipy.optimize.brentq`; the generalized forces of the spring come from
  its energy: ``+tau_f`` on ``q_i``, ``-tau_f d(dtheta)/d(theta_i)`` on ``theta_i``.
* **Friction** (35) and the effects from their formulas.
* **Integration** by :func:`scipy.integrate.solve_ivp` (DOP853, ``rtol`` 1e-11 by default),
  restarted at every sample with the motor torque held (docs/model.md section 5).

State layout: ``(q, theta, q_dot, theta_dot)``, 4N floats, as the plant FMU's initial-state
parameters ``q0_i, theta0_i, q_dot0_i, theta_dot0_i``. The hysteresis effect (an internal state
the FMU does not expose) is not implemented: :class:`IndependentChain` refuses an arm with it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from mrm_cosim.arm import Arm

# brentq's smallest allowed relative tolerance
_RTOL_ROOT = 4.0 * np.finfo(float).eps


class IndependentChain:
    """The plant of an arm file, from the documents (see the module docstring).

    Parameters
    ----------
    arm : mrm_cosim.arm.Arm
        The arm. Effects supported: ``kinematic_error``, ``stiffness``, ``backlash``,
        ``cogging``, ``stribeck``, ``coulomb_viscous``, ``position_friction``,
        ``friction_drift``, ``payload``, ``inertia``, ``torque_constant``.
    """

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        n = self.n = arm.n
        J, L = arm.joints, arm.links
        if any(j.hyst_tau != 0.0 for j in J):
            raise ValueError("IndependentChain: the hysteresis effect is not implemented")

        def col(seq, name):
            return np.array([float(getattr(x, name)) for x in seq])

        self.m, self.l, self.lc = col(L, "m"), col(L, "l"), col(L, "lc")
        self.I = col(L, "I") * col(J, "link_inertia_scale")
        # point mass at each link's tip: the next actuator, and the payload on the last link
        self.m_tip = col(L, "m_a")
        self.m_tip[-1] += arm.m_p
        self.I_m = col(J, "I_m") * col(J, "motor_inertia_scale")
        for name in ("gamma", "k_f0", "c_f", "k_w0", "c_w", "A_ke", "phi_ke", "f_c", "f_s",
                     "f_tau", "b", "eps_w", "tau_max", "ke_A", "ke_n", "ke_phi", "stiff_scale",
                     "stiff_c3", "backlash", "backlash_eps", "cog_A", "cog_n", "cog_phi",
                     "strib_f", "strib_v", "fc_delta", "b_delta", "pf_A", "pf_k", "pf_phi",
                     "drift_a", "drift_tau", "kt_scale"):
            setattr(self, name, col(J, name))
        self.g = float(arm.g)
        # rotor i's angular-velocity Jacobian over (q, theta): its housing turns with link
        # i-1 (the q_k, k < i), the rotor relative to it (theta_i)
        self._j_rotor = np.hstack([np.tri(n, n, -1), np.eye(n)])
        # last root per joint: the start of the next bracket
        self._guess = [0.0] * n
        self.h_s = float(arm.h_s)

    # --- kinematics and link dynamics (docs/model.md sections 1 and 4) ---------------------
    def _angles(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Absolute angles, link directions ``u`` and their normals ``du/da``."""
        a = np.cumsum(q)
        u = np.stack([np.sin(a), -np.cos(a)], axis=1)
        nrm = np.stack([np.cos(a), np.sin(a)], axis=1)
        return a, u, nrm

    def _bodies(self, q: np.ndarray) -> list[tuple[float, float, np.ndarray, int]]:
        """The link bodies: (mass, inertia about its centre, position, link index)."""
        _, u, _ = self._angles(q)
        out, origin = [], np.zeros(2)
        for i in range(self.n):
            out.append((self.m[i], self.I[i], origin + self.lc[i] * u[i], i))
            tip = origin + self.l[i] * u[i]
            if self.m_tip[i] != 0.0:
                out.append((self.m_tip[i], 0.0, tip, i))
            origin = tip
        return out

    def link_mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """``M(q)`` of the links and point masses, ``sum m J_v' J_v + I J_w' J_w`` (N x N).

        A point on link i moves with joint k <= i as a rotation about joint k's axis: the
        column k of its position Jacobian is ``z x (p - O_k)``; its angular-velocity Jacobian
        is 1 for k <= i.
        """
        n = self.n
        _, u, _ = self._angles(q)
        origins = np.vstack([np.zeros(2), np.cumsum(self.l[:, None] * u, axis=0)])
        # the bodies: link centres (mass m, inertia I), then the tip point masses
        pos = np.vstack([origins[:n] + self.lc[:, None] * u, origins[1:]])
        mass = np.concatenate([self.m, self.m_tip])
        inertia = np.concatenate([self.I, np.zeros(n)])
        link = np.concatenate([np.arange(n), np.arange(n)])
        on = (np.arange(n)[None, :] <= link[:, None]).astype(float)   # body b moves with k
        r = pos[:, None, :] - origins[None, :n, :]                     # (bodies, k, 2)
        jx, jy = -r[..., 1] * on, r[..., 0] * on                       # z x r, per column k
        return (mass * jx.T) @ jx + (mass * jy.T) @ jy + (inertia * on.T) @ on

    def rnea(self, q: np.ndarray, q_dot: np.ndarray, q_ddot: np.ndarray,
             g: float | None = None) -> np.ndarray:
        """Link-side joint torques of the links and point masses, Newton-Euler (N).

        Forward pass: angular rates and accelerations, the acceleration of each joint, with
        the base accelerated upwards by ``g`` (gravity as a fictitious acceleration). Backward
        pass: the force and moment each link receives at its joint; the joint torque is that
        moment. ``rnea(q, q_dot, 0)`` is the bias ``c(q, q_dot) + g(q)``. Scalar arithmetic:
        for a few links it is faster than small arrays.
        """
        n = self.n
        g = self.g if g is None else g
        m, mt, ll, lc, inertia = (self.m.tolist(), self.m_tip.tolist(), self.l.tolist(),
                                  self.lc.tolist(), self.I.tolist())
        a = w = al = 0.0
        ux, uy, nx, ny, wa, aox, aoy = [], [], [], [], [], [0.0], [g]
        for i in range(n):
            a += float(q[i])
            w += float(q_dot[i])
            al += float(q_ddot[i])
            s, c = math.sin(a), math.cos(a)
            # u = (sin a, -cos a) along the link, du/da = (cos a, sin a)
            ux.append(s)
            uy.append(-c)
            nx.append(c)
            ny.append(s)
            wa.append((w, al))
            aox.append(aox[i] + ll[i] * (al * c - w * w * s))
            aoy.append(aoy[i] + ll[i] * (al * s + w * w * c))
        tau = [0.0] * n
        fx = fy = mom = 0.0  # force and moment link i+1 takes from link i
        for i in range(n - 1, -1, -1):
            w, al = wa[i]
            acx = aox[i] + lc[i] * (al * nx[i] - w * w * ux[i])
            acy = aoy[i] + lc[i] * (al * ny[i] - w * w * uy[i])
            atx, aty = aox[i + 1], aoy[i + 1]
            rcx, rcy = lc[i] * ux[i], lc[i] * uy[i]
            rtx, rty = ll[i] * ux[i], ll[i] * uy[i]
            mom = (inertia[i] * al + m[i] * (rcx * acy - rcy * acx)
                   + mt[i] * (rtx * aty - rty * atx) + mom + (rtx * fy - rty * fx))
            fx = m[i] * acx + mt[i] * atx + fx
            fy = m[i] * acy + mt[i] * aty + fy
            tau[i] = mom
        return np.array(tau)

    def bias(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """Coriolis, centrifugal and gravity torques ``c + g`` of the links (N)."""
        return self.rnea(q, q_dot, np.zeros(self.n))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """The inertia over ``(q, theta)`` (2N x 2N): the links' ``M(q)`` and each rotor as
        a body turning at ``omega_{i-1} + theta_dot_i``, ``I_m J_r' J_r``."""
        n = self.n
        A = np.zeros((2 * n, 2 * n))
        A[:n, :n] = self.link_mass_matrix(q)
        return A + (self.I_m * self._j_rotor.T) @ self._j_rotor

    # --- harmonic drive (docs/model.md section 2, effects) ---------------------------------
    def kinematic_error(self, j: int, theta: float) -> tuple[float, float]:
        """``e_ke(theta)`` and its derivative, link side (section 2.5 plus the effect)."""
        e = self.A_ke[j] * math.sin(2.0 * theta + self.phi_ke[j])
        de = 2.0 * self.A_ke[j] * math.cos(2.0 * theta + self.phi_ke[j])
        if self.ke_A[j] != 0.0:
            e += self.ke_A[j] * math.sin(self.ke_n[j] * theta + self.ke_phi[j])
            de += self.ke_A[j] * self.ke_n[j] * math.cos(self.ke_n[j] * theta + self.ke_phi[j])
        return e, de

    def compliance(self, j: int, tau: float) -> float:
        """``phi(tau)``: link-side torsion under the transmitted torque ``tau`` (section 2.3,
        with the ``stiffness`` effect)."""
        kf, cf, kw, cw, gm = self.k_f0[j], self.c_f[j], self.k_w0[j], self.c_w[j], self.gamma[j]
        tau_l = 3.0 / cf
        if abs(tau) <= tau_l:
            pf = math.atan(cf * tau) / (cf * kf)
        else:
            pf = math.copysign(math.atan(3.0) / (cf * kf) + (abs(tau) - tau_l) / (10.0 * kf),
                               tau)
        tw = tau / gm
        pw = math.copysign((1.0 - math.exp(-cw * abs(tw))) / (cw * kw), tw)
        return (pf + pw / gm) / self.stiff_scale[j] + self.stiff_c3[j] * tau ** 3

    def torque_of_torsion(self, j: int, d: float) -> float:
        """The torque whose torsion is ``d``: the root of ``phi(tau) = d`` by brentq.

        ``phi' >= 1 / (10 k_f0 stiff_scale)`` everywhere (section 2.3: the flexspline is
        stiffest, ``10 k_f0``, at and beyond ``tau_L``; the wave generator and the cubic only
        add compliance), so the root lies within ``10 k_f0 stiff_scale |phi(t0) - d|`` of any
        guess ``t0``: a guaranteed bracket around the joint's last root.
        """
        if d == 0.0:
            return 0.0
        t0 = self._guess[j]
        r0 = self.compliance(j, t0) - d
        if r0 == 0.0:
            return t0
        def f(t: float) -> float:
            return self.compliance(j, t) - d

        # the bound, widened by rounding: phi(t0) - d itself carries a rounding error
        half = (10.0 * self.k_f0[j] * self.stiff_scale[j] * abs(r0) * (1.0 + 1e-9)
                + 1e-15 * abs(t0) + 1e-300)
        step = -half if r0 > 0.0 else half
        end = t0 + step
        f_end = f(end)
        while f_end * r0 > 0.0:  # only a rounding case: widen
            step *= 2.0
            end = t0 + step
            f_end = f(end)
        if f_end == 0.0:
            tau = end
        else:
            tau = brentq(f, min(t0, end), max(t0, end), xtol=1e-300, rtol=_RTOL_ROOT,
                         maxiter=500)
        self._guess[j] = tau
        return tau

    def torsion(self, x: np.ndarray, j: int) -> tuple[float, float]:
        """True torsion ``dtheta_j`` (section 2.2) and ``d(dtheta_j)/d(theta_j)``."""
        n = self.n
        e, de = self.kinematic_error(j, x[n + j])
        return x[n + j] / self.gamma[j] + e - x[j], 1.0 / self.gamma[j] + de

    def spring(self, x: np.ndarray, j: int) -> tuple[float, float, float]:
        """``(tau_f, dU/dq_j, dU/dtheta_j)``: the transmitted torque and the gradient of the
        spring energy of joint j (with the ``backlash`` dead zone in the torsion)."""
        d, dd_dth = self.torsion(x, j)
        B = self.backlash[j]
        if B != 0.0:
            e = self.backlash_eps[j]
            z = d - 0.5 * (math.hypot(d + B, e) - math.hypot(d - B, e))
            dz = 1.0 - 0.5 * ((d + B) / math.hypot(d + B, e) - (d - B) / math.hypot(d - B, e))
            tau = self.torque_of_torsion(j, z) * dz
        else:
            tau = self.torque_of_torsion(j, d)
        # U depends on q_j through -dtheta and on theta_j through dtheta
        return tau, -tau, tau * dd_dth

    # --- friction and motor (sections 3 and 5, effects) ------------------------------------
    def friction(self, j: int, theta_dot: float, q: float, t: float) -> float:
        """Friction torque (35) at the motor shaft, with the friction effects."""
        w = theta_dot / self.gamma[j]
        sg = math.tanh(w / self.eps_w[j])
        f = ((self.f_c[j] + self.fc_delta[j] + self.f_s[j] * math.exp(-self.f_tau[j] * w * w))
             * sg + (self.b[j] + self.b_delta[j]) * w)
        if self.strib_f[j] != 0.0:
            f += self.strib_f[j] * math.exp(-(w / self.strib_v[j]) ** 2) * sg
        if self.pf_A[j] != 0.0:
            f += self.pf_A[j] * (1.0 + math.sin(self.pf_k[j] * q + self.pf_phi[j])) * sg
        if self.drift_a[j] != 0.0:
            f *= 1.0 + self.drift_a[j] * (1.0 - math.exp(-t / self.drift_tau[j]))
        return f

    def motor_torque(self, tau_cmd: np.ndarray) -> np.ndarray:
        """The torque the motors deliver over a sample: the clipped command (section 5),
        times ``kt_scale``."""
        return self.kt_scale * np.clip(tau_cmd, -self.tau_max, self.tau_max)

    # --- the equations of motion -----------------------------------------------------------
    def accelerations(self, t: float, x: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
        """``(q_ddot, theta_ddot)`` from ``A x_ddot = F`` (generalized forces of section 4)."""
        n = self.n
        q, th, qd, thd = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        F = np.zeros(2 * n)
        F[:n] = -self.bias(q, qd)
        for j in range(n):
            _, dU_dq, dU_dth = self.spring(x, j)
            F[j] -= dU_dq
            cog = (self.cog_A[j] * math.sin(self.cog_n[j] * th[j] + self.cog_phi[j])
                   if self.cog_A[j] != 0.0 else 0.0)
            # the motor and its friction act between the rotor and its housing: on theta only
            F[n + j] = tau_m[j] + cog - self.friction(j, thd[j], q[j], t) - dU_dth
        return np.linalg.solve(self.mass_matrix(q), F)

    def rhs(self, t: float, x: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
        n = self.n
        return np.concatenate([x[2 * n:], self.accelerations(t, x, tau_m)])

    def tau_f(self, x: np.ndarray) -> np.ndarray:
        """The transmitted (flexspline) torques at state ``x``."""
        return np.array([self.spring(x, j)[0] for j in range(self.n)])

    def step(self, x: np.ndarray, tau_cmd: np.ndarray, t: float = 0.0,
             rtol: float = 1e-11) -> np.ndarray:
        """Advance one sample period ``h_s`` with the command held."""
        n = self.n
        tau_m = self.motor_torque(np.asarray(tau_cmd, dtype=float))
        # absolute tolerances: 1e-3 of rtol on the angle scale, motor side gamma times it
        scale = np.concatenate([np.ones(n), self.gamma, np.ones(n), self.gamma])
        sol = solve_ivp(self.rhs, (t, t + self.h_s), np.asarray(x, dtype=float),
                        method="DOP853", rtol=rtol, atol=1e-3 * rtol * scale, args=(tau_m,))
        if not sol.success:
            raise RuntimeError(f"IndependentChain: solve_ivp failed at t = {t}: {sol.message}")
        return sol.y[:, -1]

    def run(self, x0: np.ndarray, tau_cmd: np.ndarray, t0: float = 0.0,
            rtol: float = 1e-11, controller=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``K`` samples from ``x0``.

        Parameters
        ----------
        x0 : array (4N)
            State at ``t0``.
        tau_cmd : array (K x N)
            Command of each sample, or, with ``controller``, only its shape is used.
        controller : callable, optional
            ``controller(t, x, tau_f) -> tau_cmd (N)`` called at each sample instant on the
            true state (a closed loop); the commands it gave are returned.

        Returns
        -------
        xs : array (K+1 x 4N)
            The state at ``t0 + k h_s``, k = 0..K.
        tfs : array (K+1 x N)
            The transmitted torques there.
        cmds : array (K x N)
            The commands applied.
        """
        tau_cmd = np.asarray(tau_cmd, dtype=float).reshape(-1, self.n)
        k = tau_cmd.shape[0]
        xs = np.zeros((k + 1, 4 * self.n))
        tfs = np.zeros((k + 1, self.n))
        cmds = tau_cmd.copy()
        xs[0] = x0
        tfs[0] = self.tau_f(xs[0])
        for s in range(k):
            t = t0 + s * self.h_s
            if controller is not None:
                cmds[s] = controller(t, xs[s], tfs[s])
            xs[s + 1] = self.step(xs[s], cmds[s], t, rtol)
            tfs[s + 1] = self.tau_f(xs[s + 1])
        return xs, tfs, cmds

    def energy(self, x: np.ndarray) -> float:
        """Kinetic + gravity + spring energy (J), without backlash: conserved with the motor
        torque and friction off (docs/model.md section 4). The spring energy of a joint is
        ``U = tau phi(tau) - integral_0^tau phi`` (``dU/d(dtheta) = tau``), by quad."""
        from scipy.integrate import quad

        n = self.n
        q, qd, thd = x[:n], x[2 * n:3 * n], x[3 * n:]
        v = np.concatenate([qd, thd])
        e = 0.5 * v @ self.mass_matrix(q) @ v
        for mass, _, pos, _ in self._bodies(q):
            e += mass * self.g * pos[1]
        for j in range(n):
            d, _ = self.torsion(x, j)
            tau = self.torque_of_torsion(j, d)
            tl = 3.0 / self.c_f[j]
            kinks = [s for s in (-tl, tl) if min(0.0, tau) < s < max(0.0, tau)]
            area = quad(lambda s, j=j: self.compliance(j, s), 0.0, tau, points=kinks or None,
                        epsabs=0.0, epsrel=1e-13, limit=200)[0]
            e += tau * d - area
        return float(e)
