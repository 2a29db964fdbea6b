"""The N-joint plant FMU against an independent implementation: 50 ms windows from true states.

Run (from a checkout, with its package on ``PYTHONPATH``)::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/arm_independent.py [--arm FILE|bench6 ...]
        [--lead 1.0] [--windows 6] [--effects off,on] [--core] [--check-ref]
        [--cache DIR]

Target (issue 13): from the true state of an independent implementation at some instant, the
plant FMU built with ``mrm-cosim build --arm ARM.toml`` and fed that implementation's
``tau_cmd`` for 50 ms stays within **2e-6 rad** (``|q_i|``) and **5e-3 Nm** (``|tau_f_i|``) of
it. The reference is ``tests/independent_chain.py`` (written from docs/model.md and
docs/arm_file.md, not from the plant's code: Jacobian mass matrix, Newton-Euler bias, rotors as
explicit bodies, brentq compliance inverse, DOP853 at ``rtol`` 1e-11 with the command held per
sample).

Per arm (default: ``example_3joint.toml``, ``example_6joint.toml`` and the 6-joint bench arm of
``benchmarks/arm_plant_speed.py``, each from modules of two or three sizes):

1. **Lead-in.** The reference runs ``--lead`` seconds from rest (hanging) under a joint-level
   closed loop on its true state (a PD on each motor angle plus a model feedforward,
   :func:`controller`), on
   desired sinusoids of different frequencies per joint, ramped in, so the joints start, speed
   up and reverse; the commands are recorded. The lead-in runs at
   ``rtol`` 1e-6 (it only has to be *a* trajectory of the reference).
2. **Instants.** ``t = 0`` (at rest) and, spread over the run, instants where a motor speed
   crosses zero (a joint reversing, friction in its steep ``tanh`` region), the fastest and the
   most loaded instant, up to ``--windows`` in all.
3. **Windows.** From the reference state there the reference is rerun at ``rtol`` 1e-11 with the
   recorded commands for 50 samples, and **the built FMU** (fmpy ``FMU2Slave``, a new instance
   per window, the state set through ``q0_i, q_dot0_i, theta0_i, theta_dot0_i``, the command
   through ``tau_cmd_i``, ``doStep`` of ``h_s``) is run on the same commands; ``--core`` runs
   :class:`mrm_cosim.plant.arm_stepper.ArmStepper` in process instead (the same kernels; the
   FMU equals it to 1e-12, ``tests/test_arm_fmu.py``).

Variants (``--effects``): ``off`` is the arm file as it is (the nominal model, friction on);
``on`` switches on, on every joint, the effects the reference implements: ``coulomb_viscous``,
``stribeck``, ``position_friction``, ``kinematic_error``, ``cogging``, ``stiffness``,
``inertia``, ``torque_constant`` and ``payload``, and sets the module's kinematic-error phase
``phi_ke = 0.7`` (0 in the files). Not ``hysteresis`` (its state is not an FMU input); the
variants ``drift`` (``friction_drift``) and ``backlash`` are separate.

Prints per arm and variant the worst errors over all windows (``q``, ``tau_f``, also ``theta``
and ``q_dot``) and the window where each was reached, against the targets. ``--check-ref``
reruns the window of the worst ``|q|`` at ``rtol`` 1e-12 and prints the reference's own change
(its error bar). Prints, never fails. On 2 shared cores a default run takes a few minutes.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.independent_chain
from arm_plant_speed import SIX_JOINTS  # noqa: E402 - this folder is on sys.path as a script

import mrm_cosim  # noqa: E402
from mrm_cosim.arm import default_arm_path, load_arm  # noqa: E402
from tests.independent_chain import IndependentChain  # noqa: E402

ARMS = Path(default_arm_path()).parent
WINDOW = 50  # samples: 50 ms at h_s = 1 ms
Q_TARGET, TAU_TARGET = 2e-6, 5e-3

#: the "on" variant: per-joint effect values (each a modest, clearly visible level)
EFFECTS_ON = {
    "fc_delta": 0.3, "b_delta": 0.2,       # fractions of the joint's f_c and b
    "strib_f": 0.5, "strib_v": 0.05,       # fraction of f_s; rad/s of w
    "pf_A": 0.2, "pf_k": 2.0, "pf_phi": 0.4,
    "ke_A": 0.5, "ke_n": 1.0, "ke_phi": 0.3,   # fraction of A_ke (or 4e-5 rad)
    "cog_A": 0.02, "cog_n": 6.0, "cog_phi": 0.1,  # fraction of tau_max
    "stiff_scale": 1.15, "stiff_c3": 2e-7,
    "link_inertia_scale": 1.1, "motor_inertia_scale": 0.9, "kt_scale": 0.95,
}
PAYLOAD_ON = 0.1  # kg added at the tool point
EXTRA = {"drift": {"drift_a": 0.3, "drift_tau": 0.5},
         "backlash": {"backlash": 2e-5, "backlash_eps": 2e-6}}


def with_effects(arm, variant: str):
    """The arm with the variant's effects on every joint (relative levels scaled per joint)."""
    if variant == "off":
        return arm
    joints = []
    for j in arm.joints:
        if variant == "on":
            e = dict(EFFECTS_ON)
            e["fc_delta"] *= j.f_c
            e["b_delta"] *= j.b
            e["strib_f"] *= j.f_s
            e["pf_A"] *= j.f_c
            e["ke_A"] *= j.A_ke if j.A_ke > 0 else 8e-5
            e["cog_A"] *= j.tau_max
            e["phi_ke"] = 0.7  # a module field, 0 in the arm files: checks the phase's sign
        else:
            e = EXTRA[variant]
        joints.append(j.replace(**e))
    arm = arm.replace(joints=tuple(joints))
    return arm.replace(m_p=arm.m_p + PAYLOAD_ON) if variant == "on" else arm


def start_values(base, arm, x: np.ndarray) -> dict[str, float]:
    """FMU parameter values: the initial state ``x`` and every joint field that differs from
    the arm file's (the effects of a variant), by their FMU names."""
    n = arm.n
    out = {}
    for i in range(n):
        out[f"q0_{i + 1}"] = x[i]
        out[f"theta0_{i + 1}"] = x[n + i]
        out[f"q_dot0_{i + 1}"] = x[2 * n + i]
        out[f"theta_dot0_{i + 1}"] = x[3 * n + i]
        for f in type(arm.joints[i]).__dataclass_fields__:
            v = getattr(arm.joints[i], f)
            if v != getattr(base.joints[i], f):
                out[f"{f}_{i + 1}"] = v
    if arm.m_p != base.m_p:
        out["m_p"] = arm.m_p
    return out


def controller(ref: IndependentChain, seed: int):
    """The lead-in's joint-level loop: a PD on each motor angle plus a model feedforward.

    Per joint, in joint units (``y = theta / gamma``), the motor torque is

        gamma tau = tau_ff + I_m gamma^2 (y_d'' + 2 lam (y_d' - y') + lam^2 (y_d - y))
                    + gamma f(gamma q_d')

    with ``tau_ff`` the link torques of the desired motion (the reference's Newton-Euler at
    ``q_d, q_d', q_d''``), ``y_d = q_d + phi(tau_ff)`` the motor angle that twists the drive by
    that load, and the friction at the desired speed. Only the motor angle is fed back
    (collocated): a PD there with a feedforward is stable with the flexible drives, whereas the
    same PD on the link angle, or a feedback of the drive torque, rang the 6-joint arm up. The
    desired trajectories are ``A_i s(t) sin(2 pi f_i t)``, ``s`` a half-cosine ramp over
    ``t_ramp`` (zero speed and acceleration at the start: no jerk to ring the drives).
    """
    n = ref.n
    rng = np.random.default_rng(seed)
    # about the paper's reference (0.5 rad, 0.5 Hz), which the example arms' modules are
    # sized for (docs/arm_file.md); distinct frequencies, so the joints reverse apart
    amp = 0.25 * 0.85 ** np.arange(n) * rng.uniform(0.8, 1.2, n)
    w = 2 * np.pi * rng.uniform(0.4, 0.9, n)
    lam, t_ramp = 30.0, 0.5
    j_r = ref.I_m * ref.gamma ** 2

    def law(t, x, tau_f):
        if t < t_ramp:
            c = np.pi / t_ramp
            s, sd, sdd = (0.5 * (1 - np.cos(c * t)), 0.5 * c * np.sin(c * t),
                          0.5 * c * c * np.cos(c * t))
        else:
            s, sd, sdd = 1.0, 0.0, 0.0
        sn, cs = np.sin(w * t), np.cos(w * t)
        qd = amp * s * sn
        vd = amp * (sd * sn + s * w * cs)
        ad = amp * (sdd * sn + 2 * sd * w * cs - s * w * w * sn)
        tau_ff = ref.rnea(qd, vd, ad)
        yd = qd + np.array([ref.compliance(j, tau_ff[j]) for j in range(n)])
        e, ed = x[n:2 * n] / ref.gamma - yd, x[3 * n:] / ref.gamma - vd
        fr = np.array([ref.friction(j, ref.gamma[j] * vd[j], qd[j], t) for j in range(n)])
        return (tau_ff + j_r * (ad - 2 * lam * ed - lam * lam * e)) / ref.gamma + fr

    return law


def instants(xs: np.ndarray, tfs: np.ndarray, n: int, count: int) -> list[int]:
    """Sample indices of the windows: 0 (rest), motor-speed reversals spread over the run, the
    fastest and the most loaded sample."""
    k_max = xs.shape[0] - 1 - WINDOW
    thd = xs[:k_max, 3 * n:]
    rev = [k for k in range(1, k_max) if np.any(np.sign(thd[k]) != np.sign(thd[k - 1]))
           and k > 20]
    fast = int(np.argmax(np.abs(xs[:k_max, 2 * n:3 * n]).max(axis=1)))
    load = int(np.argmax(np.abs(tfs[:k_max]).max(axis=1)))
    picks = [0, fast, load]
    if rev:
        m = max(count - len(picks), 0)
        picks += [rev[int(i)] for i in np.linspace(0, len(rev) - 1, m)] if m else []
    out = []
    for k in picks:
        if k not in out:
            out.append(k)
    return sorted(out[:count])


class FmuRunner:
    """Runs 50-sample windows on the built plant FMU, a fresh instance per window."""

    def __init__(self, path: str) -> None:
        import fmpy

        self.md = fmpy.read_model_description(path)
        self.dir = fmpy.extract(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}

    def window(self, n: int, start: dict[str, float], cmds: np.ndarray, h: float,
               t0: float = 0.0) -> np.ndarray:
        from fmpy.fmi2 import FMU2Slave

        s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="p")
        vr = self.vr
        names = [f"{s_}_{i}" for s_ in ("q", "theta", "q_dot", "tau_f") for i in range(1, n + 1)]
        out_vr = [vr[k] for k in names]
        in_vr = [vr[f"tau_cmd_{i}"] for i in range(1, n + 1)]
        rows = []
        s.instantiate()
        try:
            s.setupExperiment(startTime=t0)
            s.enterInitializationMode()
            for k, v in start.items():
                s.setReal([vr[k]], [float(v)])
            s.exitInitializationMode()
            t = t0
            for c in cmds:
                s.setReal(in_vr, [float(v) for v in c])
                s.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                t += h
                rows.append(s.getReal(out_vr))
            s.terminate()
        finally:
            s.freeInstance()
        return np.array(rows)


def core_window(arm, start: dict[str, float], cmds: np.ndarray, h: float,
                t0: float = 0.0) -> np.ndarray:
    from mrm_cosim.plant.arm_stepper import ArmStepper

    n = arm.n
    st = ArmStepper.from_values(start, arm)
    rows = []
    t = t0
    for c in cmds:
        msg = st.advance(np.asarray(c, float), t, h)
        if msg:
            raise RuntimeError(msg)
        t += h
        o = st.outputs()
        rows.append([o[f"{s}_{i}"] for s in ("q", "theta", "q_dot", "tau_f")
                     for i in range(1, n + 1)])
    return np.array(rows)


def lead_in(ref: IndependentChain, label: str, variant: str, k_lead: int, a):
    """The reference's closed-loop lead-in (states, torques, commands), from ``--cache`` when
    it holds this arm's, variant's, length's and seed's (it depends on the reference only)."""
    f = None
    if a.cache:
        f = Path(a.cache) / f"{label}_{variant}_{k_lead}_{a.seed}.npz"
        if f.is_file():
            z = np.load(f)
            return z["xs"], z["tfs"], z["cmds"]
    xs, tfs, cmds = ref.run(np.zeros(4 * ref.n), np.zeros((k_lead, ref.n)), rtol=1e-6,
                            controller=controller(ref, a.seed))
    if f is not None:
        f.parent.mkdir(parents=True, exist_ok=True)
        np.savez(f, xs=xs, tfs=tfs, cmds=cmds)
    return xs, tfs, cmds


def run_arm(label: str, path: Path, a, fmu_dir: Path) -> None:
    base = load_arm(path)
    n = base.n
    runner = None
    if not a.core:
        from mrm_cosim.fmi.build import build_plant_for_arm

        t = time.perf_counter()
        runner = FmuRunner(str(build_plant_for_arm(path, fmu_dir / label)))
        print(f"  built MRMPlant.fmu for {label} in {time.perf_counter() - t:.1f} s", flush=True)
    for variant in a.effects.split(","):
        arm = with_effects(base, variant)
        ref = IndependentChain(arm)
        h = arm.h_s
        k_lead = int(round(a.lead / h))
        t = time.perf_counter()
        xs, tfs, cmds = lead_in(ref, label, variant, k_lead, a)
        t_lead = time.perf_counter() - t
        ks = instants(xs, tfs, n, a.windows)
        worst = {"q": (0.0, None), "theta": (0.0, None), "q_dot": (0.0, None),
                 "tau_f": (0.0, None)}
        t = time.perf_counter()
        ref_err, windows = None, {}
        for k0 in ks:
            x0 = xs[k0]
            c = cmds[k0:k0 + WINDOW]
            t0 = k0 * h  # the FMU starts at the window's time (matters for friction_drift only)
            rx, rt, _ = IndependentChain(arm).run(x0, c, t0=k0 * h, rtol=a.rtol)
            windows[k0] = (rx, rt)
            sv = start_values(base, arm, x0)
            got = (core_window(arm, sv, c, h, t0) if a.core else
                   runner.window(n, sv, c, h, t0))
            want = np.hstack([rx[1:, :n], rx[1:, n:2 * n], rx[1:, 2 * n:3 * n], rt[1:]])
            err = np.abs(got - want)
            for i, key in enumerate(("q", "theta", "q_dot", "tau_f")):
                e = float(err[:, i * n:(i + 1) * n].max())
                if e > worst[key][0]:
                    j = int(np.argmax(err[:, i * n:(i + 1) * n].max(axis=0))) + 1
                    worst[key] = (e, f"t0 = {k0 * h:.3f} s, joint {j}", k0)
        t_win = time.perf_counter() - t
        if a.check_ref:  # the window of the worst |q|, again at a tenth of the tolerance
            k0 = worst["q"][2] if worst["q"][1] else ks[-1]
            rx, rt = windows[k0]
            fx, ft, _ = IndependentChain(arm).run(xs[k0], cmds[k0:k0 + WINDOW], t0=k0 * h,
                                                  rtol=a.rtol * 0.1)
            ref_err = (k0 * h, np.abs(fx[:, :n] - rx[:, :n]).max(), np.abs(ft - rt).max())
        span = np.abs(xs[:, 2 * n:3 * n]).max()
        print(f"  {label}, effects {variant}: {len(ks)} windows at t0 = "
              f"{', '.join(f'{k * h:.3f}' for k in ks)} s (lead-in {a.lead} s, max |q_dot| "
              f"{span:.2f} rad/s, max |tau_f| {np.abs(tfs).max():.2f} Nm; reference "
              f"{t_lead:.0f} s + {t_win:.0f} s)")
        for key, unit, target in (("q", "rad", Q_TARGET), ("tau_f", "Nm", TAU_TARGET),
                                  ("theta", "rad", None), ("q_dot", "rad/s", None)):
            e, where = worst[key][:2]
            verdict = "" if target is None else (
                f"  target {target:g}: {'OK' if e <= target else 'MISSED'}")
            print(f"    worst |{key}| error {e:.3g} {unit} ({where}){verdict}")
        if ref_err is not None:
            print(f"    reference self-check on the window at t0 = {ref_err[0]:.3f} s (rtol "
                  f"{a.rtol:g} vs {a.rtol * 0.1:g}): |q| {ref_err[1]:.2g} rad, |tau_f| "
                  f"{ref_err[2]:.2g} Nm")
        sys.stdout.flush()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", action="append",
                    help="arm file, or 'bench6' (default: the two examples and bench6)")
    ap.add_argument("--lead", type=float, default=1.0, help="lead-in seconds")
    ap.add_argument("--windows", type=int, default=6, help="windows per arm and variant")
    ap.add_argument("--effects", default="off,on",
                    help="comma list of variants: off, on, drift, backlash")
    ap.add_argument("--rtol", type=float, default=1e-11, help="reference rtol in the windows")
    ap.add_argument("--seed", type=int, default=0, help="seed of the desired trajectories")
    ap.add_argument("--core", action="store_true",
                    help="run ArmStepper in process instead of the built FMU")
    ap.add_argument("--cache", help="folder to keep the reference lead-ins in (reused when "
                    "present: a rerun, e.g. on another worktree, skips them)")
    ap.add_argument("--check-ref", action="store_true",
                    help="rerun one window at rtol/10: the reference's own error")
    a = ap.parse_args()
    print(f"mrm_cosim from {Path(mrm_cosim.__file__).parent}; plant via "
          f"{'ArmStepper (core)' if a.core else 'the built MRMPlant FMU'}; targets "
          f"|q| <= {Q_TARGET:g} rad, |tau_f| <= {TAU_TARGET:g} Nm over {WINDOW}-sample windows")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        six = d / "bench_6joint.toml"
        six.write_text(SIX_JOINTS)
        arms = a.arm or [str(ARMS / "example_3joint.toml"), str(ARMS / "example_6joint.toml"),
                         "bench6"]
        for spec in arms:
            path = six if spec == "bench6" else Path(spec)
            run_arm(path.stem, path, a, d)


if __name__ == "__main__":
    main()
