#!/usr/bin/env python3
"""Issue 29: does the shipped model lose to Building² because it cannot fit, or because what it
fits does not carry to towns it never saw? The model and Building² on the road databases of
training towns (scans the model trained on, against the tiles it drew its positives from), of
the validation towns and of the test towns, as `opal-train eval` measures them. Where the model
beats Building² on its training towns by far more than elsewhere, more (and more varied) data is
what it lacks; where it trails there too, the network (its capacity, its grid) is.

Stages (each skipped when its output is complete, so a rerun resumes where it stopped):
  eval     OPAL and Building² on every town named
  report   docs/results/towns-fit.md

Usage: scripts/experiment-fit.py [--dataset DIR] [--out DIR] [--train NAME ...] [--model DIR]
                                [--report FILE] [--stage eval|report]
       (defaults out/dataset, out/fit, four training towns of every kind: a dense centre of
       Liechtenstein and of Monaco, a town of Bayreuth, a village; the shipped model;
       docs/results/towns-fit.md; needs scripts/build-dataset.py's output and a `make build`.
       Another model, such as a run's folder, wants its own --out and --report)
"""
import argparse
import json
from pathlib import Path

import numpy as np

from common import DESCRIPTOR_CACHE, ROOT, TRAIN, Stages, claim_out, load_script, shipped_name, write_atomic

TOWNS = load_script("experiment-towns")
METHODS = ["opal", "building2"]
ROLES = ["train", "val", "test"]
DEFAULT_TRAIN = ["triesen", "monte-carlo", "bayreuth-north-e", "schellenberg"]


def rel(p: Path) -> Path:
    """`p` relative to the checkout where it lies in it."""
    return p.relative_to(ROOT) if p.is_relative_to(ROOT) else p


def towns(a) -> list:
    """(sequence, name, role) of the towns measured: the chosen training towns, then the rest."""
    chosen = [t for t in TOWNS.TOWNS if (t[2] == "train" and t[1] in a.train) or t[2] in ("val", "test")]
    return sorted(chosen, key=lambda t: ROLES.index(t[2]))


def eval_dir(a, name: str, method: str) -> Path:
    return a.out / f"eval/{name}/{method}"


def evaluate(a, st: Stages):
    for seq, name, _ in towns(a):
        for method in METHODS:
            d = eval_dir(a, name, method)
            if (d / "metrics.json").exists():
                continue
            cmd = [TRAIN, "eval", "--method", method, "--shards", a.dataset / "shards", "--set",
                   TOWNS.set_name(seq, name), "--out", d, "-q", "--map", a.dataset / f"tiles/{name}_roads"]
            if method == "opal":
                cmd += ["--model", a.model, "--descriptor-cache", DESCRIPTOR_CACHE]
            st.run(f"eval {method} {name}", cmd, a.out / f"logs/eval-{name}-{method}.txt")


def report(a):
    done = lambda n: all((eval_dir(a, n, m) / "metrics.json").exists() for m in METHODS)
    measured = [t for t in towns(a) if done(t[1])]
    missing = [t[1] for t in towns(a) if not done(t[1])]
    # per town and method: a [queries, 3] array of top-1 hits at 1 / 5 / 10 m
    hits = {(n, m): np.array([v for _, v in sorted(TOWNS.hits(eval_dir(a, n, m)).items())], dtype=float)
            for _, n, _ in measured for m in METHODS}
    shipped = a.model == TOWNS.MODEL
    what = f"The shipped model (`{rel(a.model)}`, run {shipped_name()})" if shipped else f"The model of `{rel(a.model)}`"
    flags = "" if shipped else f" --model {rel(a.model)} --out {rel(a.out)} --report {rel(a.report)}"
    md = [f"# Issue 29: where {'the shipped model' if shipped else a.model.name} fits and where it does not", "",
          f"Produced by `scripts/experiment-fit.py --train {' '.join(a.train)}{flags}` on `scripts/build-dataset.py`'s output. "
          f"{what} and Building² on the road databases of {len(a.train)} of the "
          f"{sum(t[2] == 'train' for t in TOWNS.TOWNS)} training towns (the model trained on these scans, its positives drawn from these databases), of the two "
          "validation towns (which chose its checkpoint) and of the five test towns (never seen). Top-1 @5 m; the "
          f"differences with 95 % block-bootstrap intervals (blocks of {TOWNS.BLOCK} scans within each town, paired)." + (f" Not yet measured (the eval stage resumes): {', '.join(missing)}." if missing else ""),
          "", "| town | role | OPAL | Building² | OPAL − Building² [95 %] | OPAL @1 m | Building² @1 m |",
          "|---|---|---:|---:|---:|---:|---:|"]
    for _, n, role in measured:
        o, b = hits[(n, "opal")], hits[(n, "building2")]
        lo, hi = TOWNS.interval([o[:, 1:2] - b[:, 1:2]], TOWNS.BOOT_SEED)
        md.append(f"| {n} | {role} | {o[:, 1].mean():.3f} | {b[:, 1].mean():.3f} | {o[:, 1].mean() - b[:, 1].mean():+.3f} "
                  f"[{lo[0]:+.3f}, {hi[0]:+.3f}] | {o[:, 0].mean():.3f} | {b[:, 0].mean():.3f} |")
    md += ["", "## Pooled by role", "", "| role | towns | queries | OPAL | Building² | OPAL − Building² [95 %] | OPAL @1 m | Building² @1 m |",
           "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for role in ROLES:
        names = [n for _, n, r in measured if r == role]
        if not names:
            continue
        o = [hits[(n, "opal")][:, 1:2] for n in names]
        b = [hits[(n, "building2")][:, 1:2] for n in names]
        lo, hi = TOWNS.interval([x - y for x, y in zip(o, b)], TOWNS.BOOT_SEED)
        om, bm = np.concatenate(o).mean(), np.concatenate(b).mean()
        o1, b1 = (np.concatenate([hits[(n, m)][:, 0] for n in names]).mean() for m in ("opal", "building2"))
        md.append(f"| {role} | {len(names)} | {sum(len(x) for x in o)} | {om:.3f} | {bm:.3f} | {om - bm:+.3f} "
                  f"[{lo[0]:+.3f}, {hi[0]:+.3f}] | {o1:.3f} | {b1:.3f} |")
    st = json.loads((a.out / "stages.json").read_text()) if (a.out / "stages.json").exists() else {}
    md += ["", "## Time and peak memory per stage", "", "| stage | wall time | peak RSS |", "|---|---:|---:|"]
    md += [f"| {k} | {v['seconds']:.1f} s | {v['peak_rss_mib']:.1f} MiB |" for k, v in st.items()]
    write_atomic(a.report, "\n".join(md) + "\n")
    print(f"wrote {a.report}: {len(measured)} towns")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=ROOT / "out/dataset")
    ap.add_argument("--out", type=Path, default=ROOT / "out/fit")
    ap.add_argument("--train", nargs="+", default=DEFAULT_TRAIN, help="training towns to measure")
    ap.add_argument("--model", type=Path, default=TOWNS.MODEL, help="the model measured (a model or run folder)")
    ap.add_argument("--report", type=Path, default=ROOT / "docs/results/towns-fit.md")
    ap.add_argument("--stage", choices=["eval", "report"])
    a = ap.parse_args()
    a.model, a.out, a.report = a.model.resolve(), a.out.resolve(), a.report.resolve()
    unknown = set(a.train) - {t[1] for t in TOWNS.TOWNS if t[2] == "train"}
    if unknown:
        raise SystemExit(f"not training towns: {sorted(unknown)}")
    a.out.mkdir(parents=True, exist_ok=True)
    claim_out(a.out, a.model)
    st = Stages(a.out)
    for name, stage in [("eval", lambda: evaluate(a, st)), ("report", lambda: report(a))]:
        if a.stage in (None, name):
            stage()


if __name__ == "__main__":
    main()
