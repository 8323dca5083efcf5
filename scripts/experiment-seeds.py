#!/usr/bin/env python3
"""Issue 29: the main run of scripts/experiment-towns.py trained again with other seeds (the
same warm start, data, schedule and batches; the seed draws the positives, the batches and the
dropout), to tell what the training's chance alone moves. Each run's best checkpoint (chosen on
the validation towns) is evaluated on the test towns, alone and re-ranked with the K that the
first run chose on the validation towns; Building² is the shared evaluation of experiment-towns.

Usage: scripts/experiment-seeds.py --runs NAME ... [--out DIR] [--dataset DIR] [--report FILE]
                                   [--stage eval|report]
       (default out/towns, out/dataset, docs/results/towns-seeds.md; the runs must be trained by
       `experiment-towns.py --name NAME --seed N ... --stage train` and differ in the seed alone;
       the first one's `--stage rerank` must be done)
"""
import json
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from common import ROOT, TRAIN, Stages, load_script, write_atomic

TOWNS = load_script("experiment-towns")
ABLATION = load_script("experiment-ablation")
# what the runs must share: the ablation's budget but the seed
SAME = [k for k in ABLATION.BUDGET if k != "seed"] + ["neighbours", "mine_batches", "town_batches"]
TESTS = [t for t in TOWNS.TOWNS if t[2] == "test"]


def as_run(a, name: str):
    """The namespace experiment-towns' helpers take for run `name`."""
    return SimpleNamespace(out=a.out, dataset=a.dataset, name=name)


def evaluate(a, st: Stages, k: int):
    for name in a.runs:
        r = as_run(a, name)
        for t in TESTS:
            TOWNS.evaluate(r, st, "opal", t, [])
            TOWNS.evaluate(r, st, "opal-rerank", t, ["--rerank", str(k)])


def hits(a, name: str, method: str) -> list:
    """Per test town, a [queries, 1] array of top-1 hits @5 m."""
    r = as_run(a, name)
    return [np.array([[v[1]] for _, v in sorted(TOWNS.hits(TOWNS.eval_dir(r, t[1], method)).items())], dtype=float)
            for t in TESTS]


def pooled(x: list) -> float:
    return float(np.concatenate(x).mean())


def report(a, runs: list, k: int):
    b2 = hits(a, a.runs[0], "building2")
    h = {(r["name"], m): hits(a, r["name"], m) for r in runs for m in ("opal", "opal-rerank")}
    cfg = runs[0]["cfg"]
    md = [f"# Issue 29: the main run with {len(runs)} seeds", "",
          f"Produced by `scripts/experiment-seeds.py --runs {' '.join(a.runs)}` from runs of `scripts/experiment-towns.py` "
          f"(their logs in `docs/results/towns/runs/NAME`). Every run starts from {Path(cfg['init_from']).name}'s best "
          f"checkpoint and trains {cfg['epochs']} epochs, lr {cfg['lr']:g} on a {cfg['schedule'].lower()} schedule, "
          f"batches: {ABLATION.batches(cfg)}; only the seed differs ("
          + ", ".join(f"{r['name']}: {r['cfg']['seed']}" for r in runs) + "). Each run's checkpoint is its best on the "
          f"validation towns; re-ranking uses K = {k}, chosen on the validation towns for {a.runs[0]}. Test: top-1 @5 m "
          f"on the road databases of the five test towns, 95 % block-bootstrap intervals (blocks of {TOWNS.BLOCK} scans "
          "within each town; the differences paired with Building² on the same draws).", "",
          "| run | seed | best validation @5 m (epoch) | test OPAL [95 %] | OPAL − Building² [95 %] | test OPAL + re-ranking [95 %] | re-ranked − Building² [95 %] |",
          "|---|---:|---:|---:|---:|---:|---:|"]
    val, test, rer = [], [], []
    for r in runs:
        e = max(r["epochs"], key=lambda x: (x["val_recall"], -x["epoch"]))
        o, rr = h[(r["name"], "opal")], h[(r["name"], "opal-rerank")]
        cells = []
        for x in (o, rr):
            lo, hi = TOWNS.interval(x, TOWNS.BOOT_SEED)
            dlo, dhi = TOWNS.interval([p - q for p, q in zip(x, b2)], TOWNS.BOOT_SEED)
            cells += [f"{pooled(x):.3f} [{lo[0]:.3f}, {hi[0]:.3f}]",
                      f"{pooled(x) - pooled(b2):+.3f} [{dlo[0]:+.3f}, {dhi[0]:+.3f}]"]
        val.append(e["val_recall"])
        test.append(pooled(o))
        rer.append(pooled(rr))
        md.append(f"| {r['name']} | {r['cfg']['seed']} | {e['val_recall']:.3f} ({int(e['epoch'])}) | " + " | ".join(cells) + " |")
    sd = lambda v: float(np.std(v, ddof=1)) if len(v) > 1 else float("nan")
    md += [f"| mean ± sd over seeds | | {np.mean(val):.3f} ± {sd(val):.3f} | {np.mean(test):.3f} ± {sd(test):.3f} | "
           f"{np.mean(test) - pooled(b2):+.3f} | {np.mean(rer):.3f} ± {sd(rer):.3f} | {np.mean(rer) - pooled(b2):+.3f} |",
           f"| Building² | | | {pooled(b2):.3f} | | | |", "",
           "## Test top-1 @5 m per town", "",
           "| run | " + " | ".join(t[1] for t in TESTS) + " |", "|---|" + "---:|" * len(TESTS)]
    for r in runs:
        for method, what in (("opal", ""), ("opal-rerank", " + re-ranking")):
            md.append(f"| {r['name']}{what} | " + " | ".join(f"{x.mean():.3f}" for x in h[(r["name"], method)]) + " |")
    md.append("| Building² | " + " | ".join(f"{x.mean():.3f}" for x in b2) + " |")
    md += ["", "## Validation recall @5 m after every epoch", "",
           "| epoch | " + " | ".join(r["name"] for r in runs) + " |", "|---:|" + "---:|" * len(runs)]
    for i in range(max(len(r["epochs"]) for r in runs)):
        md.append(f"| {i + 1} | " + " | ".join(f"{r['epochs'][i]['val_recall']:.3f}" if i < len(r["epochs"]) else ""
                                               for r in runs) + " |")
    pic = ROOT / "docs/results/towns/seeds.png"
    subprocess.run([TRAIN, "plot", *[f"{r['name']}={r['dir']}" for r in runs], "--out", pic, "-q"], check=True)
    md += ["", f"![the seeds' curves](towns/{pic.name})", ""]
    st = json.loads((a.out / "stages.json").read_text())
    md += ["## Time and peak memory per stage", "", "| stage | wall time | peak RSS |", "|---|---:|---:|"]
    # the runs' training and the test evaluations this report reads
    ours = lambda w: any(r in w for r in a.runs) and (w[0] == "train" or w[1] in ("opal", "opal-rerank")
                                                      and w[-1] in {t[1] for t in TESTS})
    md += [f"| {n} | {v['seconds']} s | {v['peak_rss_mib']} MiB |" for n, v in st.items() if ours(n.split())]
    write_atomic(a.report, "\n".join(md))
    print(f"wrote {a.report}: {len(runs)} seeds, test OPAL {np.mean(test):.3f} ± {sd(test):.3f}")


def main():
    ap = ABLATION.runs_parser(__doc__, "towns-seeds.md")
    ap.add_argument("--stage", choices=["eval", "report"])
    a = ap.parse_args()
    runs = [ABLATION.read(a.out, a.logs, n) for n in a.runs]
    differ = [key for key in SAME if any(r["cfg"].get(key) != runs[0]["cfg"].get(key) for r in runs)]
    if differ:
        raise SystemExit(f"the runs differ in {differ}, not in their seed alone")
    if len({r["cfg"]["seed"] for r in runs}) != len(runs):
        raise SystemExit("two runs share a seed")
    k = TOWNS.chosen_k(as_run(a, a.runs[0]))
    st = Stages(a.out)
    if a.stage in (None, "eval"):
        evaluate(a, st, k)
    if a.stage in (None, "report"):
        report(a, runs, k)


if __name__ == "__main__":
    main()
