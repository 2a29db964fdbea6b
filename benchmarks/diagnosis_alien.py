"""Diagnosis on effects in forms the tools do not implement (``mrm_cosim.diagnosis.alien``).

For every alternative form (Bouc-Wen and Maxwell-slip hysteresis, hard and soft dead zones,
other kinematic-error and cogging harmonics, Stribeck excesses of other shapes, friction bumps
and steps in position, linear and sigmoid drifts, payloads off the tool point, single
inertias, a saturating torque constant, a current sensor with another scale) at the medium
level and a few seeds: how often ``diagnose`` ranks the right *class* first, and how often it
says ``none`` on the alien integrator's nominal data. ``--improve`` adds the held-out error
reduction of ``improve`` with the right class.

Run: ``.venv/bin/python benchmarks/diagnosis_alien.py [--seeds 3] [--duration 60] [--forms a,b]
[--cache DIR] [--improve] [--workers 1]``
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from mrm_cosim.diagnosis.alien import FORMS, form, synthesize_alien
from mrm_cosim.diagnosis.diagnose import diagnose


def _data(name: str, seed: int, duration: float, cache: str | None) -> dict[str, np.ndarray]:
    if cache:
        path = Path(cache) / f"{name}_s{seed}_{duration:g}.npz"
        if path.exists():
            with np.load(path) as z:
                return {k: z[k] for k in z.files}
    data = synthesize_alien(name, seed=seed, duration=duration)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **data)
    return data


def one(job):
    name, seed, duration, cache, do_improve = job
    data = _data(name, seed, duration, cache)
    t0 = time.perf_counter()
    r = diagnose(data)
    out = {"form": name, "effect": form(name).effect, "seed": seed,
           "found": r["missing_effects"], "seconds": time.perf_counter() - t0}
    if do_improve and out["effect"] != "none":
        from mrm_cosim.diagnosis.improve import improve

        out["reduction"] = improve(data, [out["effect"]])["reduction"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--forms", default=",".join(f.name for f in FORMS))
    ap.add_argument("--cache", default=None, help="directory to keep the synthetic files in")
    ap.add_argument("--improve", action="store_true")
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    names = a.forms.split(",")
    jobs = [(n, s, a.duration, a.cache, a.improve) for n in names for s in range(a.seeds)]
    if a.workers > 1:
        with ProcessPoolExecutor(a.workers) as ex:
            res = list(ex.map(one, jobs))
    else:
        res = [one(j) for j in jobs]
    print(f"{'form':22s} {'class':18s} first   " + ("reduction   " if a.improve else "")
          + "answers that missed")
    hit = total = 0
    for n in names:
        rr = [r for r in res if r["form"] == n]
        e = form(n).effect
        if e == "none":
            k = sum(r["found"] == ["none"] for r in rr)
        else:
            k = sum(r["found"][0] == e for r in rr)
            hit += k
            total += len(rr)
        line = f"{n:22s} {e:18s} {k}/{len(rr):<5d} "
        if a.improve:
            line += " ".join(f"{r['reduction']:.2f}" for r in rr if "reduction" in r).ljust(12)
        misses = [r["found"] for r in rr if (r["found"] != ["none"] if e == "none"
                                             else r["found"][0] != e)]
        print(line + (str(misses) if misses else ""))
    print(f"right class first: {hit}/{total} = {hit / max(total, 1):.0%}")
    print(f"diagnose time per file: max {max(r['seconds'] for r in res):.1f} s")


if __name__ == "__main__":
    main()
