"""Diagnosis benchmark: synthetic data with each hidden effect at three amplitudes and several
seeds; prints how often ``diagnose`` ranks the right effect first, says ``none`` on nominal data,
and what ``improve`` gains with the right and a wrong effect.

Run: ``.venv/bin/python benchmarks/diagnosis_table.py [--seeds 3] [--duration 60] [--improve]``

``--arm ARM.toml`` runs it on an N-joint arm of an arm file (docs/arm_file.md), e.g.
``--arm mrm_cosim/data/arms/example_3joint.toml``: the hidden effect is on every joint
(``synth --arm``), the model is the arm file's; issue 13's targets are right effect first
>= 90 % (medium and large) and ``none`` >= 95 % on nominal data. With ``--improve`` the right
and the wrong effect are fitted on every joint of the arm (``improve --arm``).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

from mrm_cosim.diagnosis.diagnose import diagnose
from mrm_cosim.diagnosis.synth import synthesize
from mrm_cosim.params import EFFECT_NAMES
from mrm_cosim.plant.effects import BY_NAME, EFFECTS

AMPLITUDES = {"small": 0.5, "medium": 1.0, "large": 2.0}
WRONG = {  # a physically different effect to try with improve (see wrong_effect)
    "hysteresis": "cogging", "backlash": "cogging", "kinematic_error": "payload",
    "stiffness": "cogging", "cogging": "payload", "stribeck": "payload",
    "coulomb_viscous": "payload", "position_friction": "payload", "friction_drift": "payload",
    "payload": "cogging", "inertia": "cogging", "torque_constant": "backlash",
}


def wrong_effect(effect: str) -> str:
    """The effect of :data:`WRONG`, or for an effect added since, the first of another kind
    (``plant/effects.py``)."""
    return WRONG.get(effect) or next(e.name for e in EFFECTS
                                     if e.kind != BY_NAME[effect].kind)


def one(job):
    effect, amp_name, seed, duration, do_improve, arm_file = job
    amp = AMPLITUDES.get(amp_name, 1.0)
    arm = None
    if arm_file is not None:
        from mrm_cosim.arm import load_arm

        arm = load_arm(arm_file)
    data = synthesize(None if effect == "none" else [effect], amplitude=amp, seed=seed,
                      duration=duration, arm=arm)
    t0 = time.perf_counter()
    r = diagnose(data, arm)
    dt = time.perf_counter() - t0
    out = {"effect": effect, "amp": amp_name, "seed": seed, "found": r["missing_effects"],
           "seconds": dt}
    if do_improve and effect != "none":
        from mrm_cosim.diagnosis.improve import improve

        out["right"] = improve(data, [effect], arm)["reduction"]
        out["wrong"] = improve(data, [wrong_effect(effect)], arm)["reduction"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--improve", action="store_true")
    ap.add_argument("--effects", default=",".join(EFFECT_NAMES))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--arm", default=None, metavar="ARM.toml",
                    help="an N-joint arm file (default: the 2-DOF reference arm)")
    ap.add_argument("--amplitudes", default=",".join(AMPLITUDES),
                    help="amplitude levels to run (default small,medium,large)")
    ap.add_argument("--nominal", type=int, default=None,
                    help="nominal files (seeds 0..NOMINAL-1; default 3 x --seeds)")
    a = ap.parse_args()
    effects = a.effects.split(",")
    amps = a.amplitudes.split(",")
    n_nominal = a.seeds * 3 if a.nominal is None else a.nominal
    jobs = [("none", "-", s, a.duration, False, a.arm) for s in range(n_nominal)]
    jobs += [(e, amp, s, a.duration, a.improve and amp == "medium", a.arm) for e in effects
             for amp in amps for s in range(a.seeds)]
    res = []
    with ProcessPoolExecutor(a.workers) as ex:
        for r in ex.map(one, jobs):  # one line per file as it ends: a long run shows progress
            print(f"  {r['effect']} {r['amp']} seed {r['seed']}: {r['found']} "
                  f"({r['seconds']:.0f} s)", flush=True)
            res.append(r)
    none = [r for r in res if r["effect"] == "none"]
    ok_none = sum(r["found"] == ["none"] for r in none)
    print(f"nominal data: 'none' in {ok_none}/{len(none)} seeds = "
          f"{ok_none / max(len(none), 1):.0%} "
          f"({[r['found'] for r in none if r['found'] != ['none']]})")
    print(f"{'effect':18s} " + " ".join(f"{k:>8s}" for k in amps)
          + ("   improve right / wrong (medium)" if a.improve else ""))
    total = hit = 0
    for e in effects:
        cells = []
        for amp in amps:
            rr = [r for r in res if r["effect"] == e and r["amp"] == amp]
            k = sum(r["found"][0] == e for r in rr)
            cells.append(f"{k}/{len(rr)}")
            if amp != "small":
                total += len(rr)
                hit += k
        line = f"{e:18s} " + " ".join(f"{c:>8s}" for c in cells)
        if a.improve:
            rr = [r for r in res if r["effect"] == e and "right" in r]
            line += "   " + " ".join(f"{r['right']:.2f}/{r['wrong']:.2f}" for r in rr)
        misses = [r["found"] for r in res if r["effect"] == e and r["found"][0] != e]
        if misses:
            line += f"   misses: {misses[:3]}"
        print(line)
    print(f"right effect first, medium and large: {hit}/{total} = {hit / max(total, 1):.0%}")
    print(f"arm: {a.arm or 'reference 2-DOF'}, {a.duration:g} s files, seeds 0..{a.seeds - 1}")
    print(f"diagnose time per {a.duration:g} s file: max {max(r['seconds'] for r in res):.1f} s")


if __name__ == "__main__":
    main()
