"""The robustness study (issue 14): the robust law and the PD baseline over sampled model errors.

Runs ``studies/robustness.sweep.toml`` (plant stiffness +-30 %, friction +-50 %, payload
0-1 kg, sensor seeds; the controllers and estimators keep the nominal model) on
``scenarios/robustness.toml`` (robust law (41)) and ``scenarios/robustness_pd.toml`` (PD
baseline) with the same seed, so sample ``i`` is the same plant under both laws; both sweeps on
one LocalCluster. Prints, per law, the fraction of runs whose max ``|q - q_d|`` after the
start-up stays within 5e-4 rad on both joints and the fraction whose peak ``|r|`` stays inside
the bound of eq. (51) on both joints, and draws ``docs/figures/robustness.png``.

Usage: ``python benchmarks/robustness_study.py [--samples N] [--workers K] [--out DIR]
[--figure FILE]`` (default: the sweep file's 200 samples, all local cores, out/robustness;
rerunning with the same ``--out`` resumes).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
LAWS = {"robust": "robustness.toml", "pd": "robustness_pd.toml"}
LIMIT = 5e-4


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=None, help="draws (default: the file's)")
    ap.add_argument("--workers", type=int, default=None, help="local worker processes")
    ap.add_argument("--out", type=Path, default=REPO / "out" / "robustness")
    ap.add_argument("--figure", type=Path, default=REPO / "docs" / "figures" / "robustness.png")
    ap.add_argument("--fmu-dir", default=None, help="the project's FMUs (default: built)")
    args = ap.parse_args()

    from mrm_cosim.fmi.build import build_all
    from mrm_cosim.sweep import TextProgress, open_client, prepare_sweep
    from mrm_cosim.sweep.engine import load_sweep_file

    fmu_dir = args.fmu_dir or str(args.out / "fmus")
    if not args.fmu_dir:
        build_all(fmu_dir)
    kw = load_sweep_file(REPO / "studies" / "robustness.sweep.toml")
    if args.samples:
        kw["samples"] = args.samples
    sweeps = {law: prepare_sweep(REPO / "scenarios" / f, out=args.out / law, fmu_dir=fmu_dir,
                                 **kw) for law, f in LAWS.items()}
    client, cluster = open_client(workers=args.workers)
    rows = {}
    try:
        for law, sw in sweeps.items():
            print(f"{law}: {len(sw.values)} samples -> {sw.out}", flush=True)
            res = sw.run(client=client, progress=TextProgress(len(sw.values)))
            rows[law] = res.rows
    finally:
        client.close()
        cluster.close()

    def arr(law: str, key: str) -> np.ndarray:
        return np.array([max(float(r[f"{key}_1"]), float(r[f"{key}_2"])) for r in rows[law]
                         if r["status"] == "ok"])

    print(f"\n{'law':8s} {'runs':>5s} {'failed':>6s} {'max|e| <= 5e-4':>15s} "
          f"{'|r| in bound (51)':>18s} {'median max|e|':>14s} {'worst max|e|':>13s}")
    for law in LAWS:
        e = arr(law, "e_max")
        rr = arr(law, "r_ratio")
        n_bad = sum(r["status"] != "ok" for r in rows[law])
        print(f"{law:8s} {len(e):5d} {n_bad:6d} {np.mean(e <= LIMIT):15.3f} "
              f"{np.mean(rr <= 1.0):18.3f} {np.median(e):14.3e} {e.max():13.3e}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
    bins = {}
    for key in ("e_max", "r_ratio"):
        x = np.log10(np.concatenate([arr(law, key) for law in LAWS]))
        bins[key] = np.linspace(min(x.min(), np.log10(LIMIT) if key == "e_max" else 0.0) - 0.1,
                                x.max() + 0.1, 40)
    for law, color in zip(LAWS, ("C0", "C3"), strict=True):
        e, rr = arr(law, "e_max"), arr(law, "r_ratio")
        lab = f"{'robust law (41)' if law == 'robust' else 'PD baseline'} ({len(e)} runs)"
        axs[0].hist(np.log10(e), bins=bins["e_max"], alpha=0.6, color=color, label=lab)
        axs[1].hist(np.log10(rr), bins=bins["r_ratio"], alpha=0.6, color=color, label=lab)
    axs[0].axvline(np.log10(LIMIT), color="k", ls=":", lw=1)
    axs[0].set_xlabel("log10 max |q - q_d| after 2 s, worse joint (rad)")
    axs[1].axvline(0.0, color="k", ls="--", lw=1)
    axs[1].set_xlabel("log10 peak |r| / bound (51), worse joint")
    for ax in axs:
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("stiffness +-30 %, friction +-50 %, payload 0-1 kg, sensor seeds; "
                 "10 s of the paper loop", fontsize=9)
    fig.tight_layout()
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=100)
    print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
