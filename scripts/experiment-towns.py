#!/usr/bin/env python3
"""Issue 29: a model trained on the towns of scripts/build-dataset.py, validated and chosen on the
validation towns only, and compared with the hand-crafted baselines on the test towns fixed
before any training (Vaduz, the Karlsruhe centre, Kotka's three districts).

Training draws each scan's positive from its town's road database (a tile within 5 m, anew every
epoch) as the test draws its tiles, batches neighbourhoods of four scans 10-50 m apart (each
other's hard negatives), and keeps the checkpoint of the best top-1 recall @5 m on the
validation towns' road databases.

Stages (each skipped when its output is complete, so a rerun resumes where it stopped; the
training resumes from its last epoch checkpoint):
  train    OUT/run-sSEED: `opal-train train` (small configuration)
  rerank   the candidates re-ranked (--rerank K) chosen on the validation towns
  eval     every method on every test town: OPAL, OPAL + re-ranking, OPAL-Rot, Building¹,
           Building², Scan Context (published forms)
  report   docs/results/towns.md: per-town and pooled tables with 95 % block-bootstrap
           intervals, the ceilings, the learning curves, time and peak memory per stage
  ship     (only when named) the run's best checkpoint with its record as samples/models/
           opal-small-towns/, the model `make demo` and the tests use

Usage: scripts/experiment-towns.py [--dataset DIR] [--out DIR] [--seed N] [--epochs N]
                                [--stage train|rerank|eval|report|ship]
       (defaults out/dataset, out/towns, seed 1, 6 epochs; needs scripts/build-dataset.py's
       output and a `make build`)
"""
import argparse
import csv
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from common import DESCRIPTOR_CACHE, ROOT, SHIPPED_MODEL as MODEL, TRAIN, Stages, shipped_at, shipped_file, write_atomic

# the model shipped before issue 29 (scripts/experiment-sim.py's), compared on the validation towns
SIM_MODEL = ROOT / "out/models/opal-small-sim-liechtenstein"
# the towns of scripts/build-dataset.py: (sequence, name, role)
TOWNS = [("01", "schaan", "train"), ("02", "triesen", "train"), ("03", "bayreuth-north-d", "train"),
         ("04", "bayreuth-north-e", "train"), ("05", "balzers", "val"), ("06", "moscow-c", "train"),
         ("07", "kotka-c", "test"), ("08", "schellenberg", "train"), ("09", "planken", "train"),
         ("10", "vaduz", "test"), ("11", "karlsruhe-centre", "test"), ("12", "bayreuth-north-a", "train"),
         ("13", "bayreuth-north-b", "train"), ("14", "bayreuth-north-c", "train"),
         ("15", "nuremberg-laufamholz", "train"), ("16", "monaco-condamine", "train"), ("17", "monte-carlo", "train"),
         ("18", "moscow-a", "train"), ("19", "moscow-b", "train"), ("20", "aberdeen", "val"),
         ("21", "campo-grande", "train"), ("22", "kotka-a", "test"), ("23", "kotka-b", "test")]
# re-ranking candidates tried on the validation towns
RERANK_K = [5, 10, 25, 100, 200, 400]
# (run name, what, eval flags): OPAL's rows; `RERANK` stands for the chosen K
OPAL_RUNS = [("opal", "OPAL", []), ("opal-rerank", "OPAL + re-ranking (Building² shift, rank sum)", ["--rerank", "RERANK"]),
             ("opal-rot", "OPAL-Rot (queries turned at random)", ["--rotate-queries", "7"])]
BASELINES = [("building1", "Building¹"), ("building2", "Building²"), ("scan-context", "Scan Context")]
# the block bootstrap: blocks of 25 scans (100 m of drive, a tile's width: neighbouring scans
# see the same buildings), resampled within each town
BLOCK, RESAMPLES, BOOT_SEED = 25, 2000, 29


def set_name(seq: str, name: str) -> str:
    return f"eval-{seq}-{name}_roads"


def run_dir(a) -> Path:
    return a.out / f"run-{a.name}"


def batch_flags(a) -> list:
    """opal-train's options of how batches are made that the run passes on."""
    return (["--town-batches"] if a.town_batches else []) + (["--mine-batches"] if a.mine_batches else [])


def train(a, st: Stages):
    run = run_dir(a)
    state = run / "best/state.json"
    epochs = run / "epochs.csv"
    if epochs.exists() and len(epochs.read_text().splitlines()) - 1 >= a.epochs:
        return
    cmd = [TRAIN, "train", "--shards", a.dataset / "shards", "--out", run, "--small", "--epochs", a.epochs,
           "--seed", a.seed, "--neighbours", a.neighbours, "--select-best-by", "recall"]
    cmd += [x for s, n, r in TOWNS if r == "train" for x in ("--train-set", set_name(s, n))]
    cmd += [x for s, n, r in TOWNS if r == "val" for x in ("--val-road-set", set_name(s, n))]
    if a.init_from:
        cmd += ["--init-from", a.out / f"run-{a.init_from}"]
    cmd += ["--lr", a.lr, "--schedule", a.schedule] + batch_flags(a)
    if (run / "checkpoints").exists():
        cmd.append("--resume")
    st.run(f"train {a.name}" + (" (resumed)" if "--resume" in cmd else ""), cmd, a.out / f"logs/train-{a.name}.txt")
    assert state.exists()


# evaluations that no run changes (the baselines, the model shipped before): shared by all runs
SHARED_EVALS = {"building1", "building2", "scan-context", "shipped"}


def eval_dir(a, town_name: str, name: str) -> Path:
    """Where an evaluation of `name` on a town lies: the run's folder, or the shared one."""
    return a.out / ("eval-shared" if name in SHARED_EVALS else f"eval-{a.name}") / town_name / name


def evaluate(a, st: Stages, name: str, town: tuple, flags: list, method: str = "opal", model: Path = None):
    """`opal-train eval` of `method` (OPAL: this run's, or `model`) on a town's road database."""
    seq, town_name, _ = town
    d = eval_dir(a, town_name, name)
    if (d / "metrics.json").exists():
        return d
    cmd = [TRAIN, "eval", "--method", method, "--shards", a.dataset / "shards", "--set", set_name(seq, town_name),
           "--out", d, "-q", "--map", a.dataset / f"tiles/{town_name}_roads"]
    if method == "opal":
        cmd += ["--model", model or run_dir(a), "--descriptor-cache", DESCRIPTOR_CACHE]
    tag = "shared" if name in SHARED_EVALS else a.name
    st.run(f"eval {name} {tag} {town_name}", cmd + flags, a.out / f"logs/eval-{tag}-{town_name}-{name}.txt")
    return d


def chosen_k(a) -> int:
    return json.loads((a.out / f"eval-{a.name}/rerank.json").read_text())["k"]


def rerank(a, st: Stages):
    path = a.out / f"eval-{a.name}/rerank.json"
    if path.exists():
        return
    val = [t for t in TOWNS if t[2] == "val"]
    scores = {}
    for k in [0] + RERANK_K:
        hits = total = 0
        for t in val:
            d = evaluate(a, st, "opal" if k == 0 else f"opal-rerank-{k}", t, [] if k == 0 else ["--rerank", k])
            m = json.loads((d / "metrics.json").read_text())
            hits += m["recall"]["top1"]["5m"] * m["queries"]
            total += m["queries"]
        scores[k] = hits / total
    best = max(RERANK_K, key=lambda k: (scores[k], -k))
    # the model shipped before issue 29 on the same validation towns, for reference
    if not (SIM_MODEL / "model.bpk").exists():
        raise SystemExit(f"{SIM_MODEL} is missing: scripts/experiment-sim.py makes it")
    shipped = [json.loads((evaluate(a, st, "shipped", t, [], model=SIM_MODEL) / "metrics.json").read_text()) for t in val]
    shipped_recall = sum(m["recall"]["top1"]["5m"] * m["queries"] for m in shipped) / sum(m["queries"] for m in shipped)
    b2 = [json.loads((evaluate(a, st, "building2", t, [], "building2") / "metrics.json").read_text()) for t in val]
    b2_recall = sum(m["recall"]["top1"]["5m"] * m["queries"] for m in b2) / sum(m["queries"] for m in b2)
    path.write_text(json.dumps({"k": best, "validation_top1_5m": scores, "shipped_validation_top1_5m": shipped_recall,
                                "building2_validation_top1_5m": b2_recall}, indent=2) + "\n")


def evaluate_all(a, st: Stages):
    tests = [t for t in TOWNS if t[2] == "test"]
    for t in tests:
        for method, _ in BASELINES:
            evaluate(a, st, method, t, [], method)
    k = chosen_k(a)
    for t in tests:
        for name, _, flags in OPAL_RUNS:
            evaluate(a, st, name, t, [str(k) if f == "RERANK" else f for f in flags])


def hits(d: Path) -> dict:
    """Per-query top-1 hits (1 m, 5 m, 10 m) of an evaluation, by frame."""
    lines = (d / "queries.csv").read_text().splitlines()
    head = lines[0].split(",")
    cols = [head.index(c) for c in ("hit_1m", "hit_5m", "hit_10m")]
    return {int(r.split(",")[0]): [int(r.split(",")[c]) for c in cols] for r in lines[1:]}


def block_means(per_town: list, rng, resamples: int) -> np.ndarray:
    """Bootstrap replicates of the pooled mean of per-query values: blocks of BLOCK consecutive
    scans drawn with replacement within each town (as many as the town has). `per_town`: one
    array [queries, columns] per town; the same draws for every column, so columns that are
    differences of methods give paired intervals."""
    sums, counts = np.zeros((resamples, per_town[0].shape[1])), np.zeros(resamples)
    for x in per_town:
        starts = range(0, len(x), BLOCK)
        block_sums = np.stack([x[i:i + BLOCK].sum(axis=0) for i in starts])
        sizes = np.array([len(x[i:i + BLOCK]) for i in starts])
        draw = rng.integers(0, len(sizes), size=(resamples, len(sizes)))
        sums += block_sums[draw].sum(axis=1)
        counts += sizes[draw].sum(axis=1)
    return sums / counts[:, None]


def interval(per_town: list, seed: int) -> tuple:
    reps = block_means(per_town, np.random.default_rng(seed), RESAMPLES)
    return np.percentile(reps, 2.5, axis=0), np.percentile(reps, 97.5, axis=0)


# a run's files that `--stage ship` puts into MODEL (by their names alone) and `restore` takes back
SHIPPED_FILES = ("best/model.bpk", "best/state.json", "epochs.csv", "metrics.csv", "training.png")


def restore(a):
    """A fresh checkout has no out/: where OUT/run-INIT is missing, it is rebuilt (the best
    checkpoint and the run's record) from the last commit at which samples/models/opal-small-towns
    was run INIT's, with `restored.json` naming that commit."""
    run = a.out / f"run-{a.init_from}"
    if (run / "best/model.bpk").exists():
        return
    commit = shipped_at(a.init_from)
    if commit is None:
        raise SystemExit(f"{run} is missing and {MODEL.relative_to(ROOT)} was never run {a.init_from}'s checkpoint: "
                         f"rebuild it with --name {a.init_from}")
    tmp = run.with_name(run.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "best").mkdir(parents=True)
    for f in SHIPPED_FILES + ("best/config.json", "config.json"):
        (tmp / f).write_bytes(shipped_file(commit, Path(f).name))
    (tmp / "restored.json").write_text(json.dumps({"from": str(MODEL.relative_to(ROOT)), "commit": commit}) + "\n")
    tmp.replace(run)
    print(f"restored {run} from {MODEL.relative_to(ROOT)} at commit {commit}")


def restored_from(run: Path):
    """Where a run folder was restored from by [`restore`] (`from`: the folder, `commit`), or None."""
    rec = run / "restored.json"
    return json.loads(rec.read_text()) if rec.exists() else None


def chain_rows(readme: str) -> list:
    """The rows (run, epoch, steps on the path, CPU-hours, validation recall) of the chain table
    that [`lineage`] wrote into a shipped model's README."""
    return [r.groups() for r in re.finditer(r"^\| (run-\S+) \| (\d+) \| (\d+) \| ([\d.]+) \| ([\d.]+) \|$",
                                              readme, re.M)]


def lineage(run: Path) -> list:
    """The report's section on the chain of warm starts that ends in `run` (each run's
    `config.json` names the run it started from): the validation recall after every epoch against
    the steps on the weights' path (a run starts from its parent's best checkpoint) and the
    CPU-hours spent in all (every epoch of every run so far, those after a parent's best too).
    Where the chain starts at a run restored from a shipped model, the runs before it come from
    that model's README."""
    chain = [run]
    while (parent := json.loads((chain[0] / "config.json").read_text()).get("init_from")):
        if restored_from(chain[0]):
            break
        chain.insert(0, ROOT / parent)
    earlier, steps0, cpu0 = [], 0, 0.0
    if (rec := restored_from(chain[0])):
        rows = chain_rows(shipped_file(rec["commit"], "README.md").decode())
        earlier = [r for r in rows if r[0] != chain[0].name]
        own = next(r for r in rows if r[0] == chain[0].name and r[1] == "1")
        first = read_epochs(chain[0])[0]
        steps0, cpu0 = int(own[2]) - int(first["step"]), float(own[3]) - first["cpu_hours"]
    if len(chain) == 1 and not earlier:
        return []
    names = list(dict.fromkeys(r[0] for r in earlier)) + [r.name for r in chain]
    md = ["## The chain of warm starts", "", "Validation top-1 recall @5 m after every epoch of "
          + " → ".join(f"`{n}`" for n in names) + ", against the steps on the weights' path (each run "
          "starts from its parent's best checkpoint) and the CPU-hours spent in all (every epoch of every run "
          "before it counted, those after a parent's best too)."
          + (f" The runs before `{chain[0].name}` as its shipped README records them (`{rec['from']}` at commit "
             f"{rec['commit']}, from which `{chain[0].name}` was restored)." if earlier else ""), "",
          "| run | epoch | steps on the path | CPU-hours spent | validation recall @5 m |", "|---|---:|---:|---:|---:|"]
    md += [f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} |" for r in earlier]
    for r in chain:
        rows = read_epochs(r)
        for e in rows:
            md.append(f"| {r.name} | {e['epoch']} | {steps0 + int(e['step'])} | "
                      f"{cpu0 + e['cpu_hours']:.2f} | {float(e['val_recall']):.3f} |")
        best = json.loads((r / "best/state.json").read_text())["stats"]
        steps0 += int(best["step"])
        cpu0 += rows[-1]["cpu_hours"]
    return md + [""]


# runs resumed by a binary built before `train` carried the CPU clock over a resume: the epoch
# whose row restarted the clock at 0 (ft4's last)
CLOCK_RESTARTED = {"run-ft4": 8}


def read_epochs(run: Path) -> list:
    """`run`'s epochs.csv rows, with `cpu_hours`: the run's CPU time after each epoch. Where an
    older binary restarted the clock at a resume ([`CLOCK_RESTARTED`]), the CPU time of the row
    before is carried on from there."""
    with open(run / "epochs.csv") as f:
        rows = list(csv.DictReader(f))
    carried, last = 0.0, 0.0
    for e in rows:
        c = float(e["cpu_seconds"]) if e.get("cpu_seconds") else None
        if c is not None:
            if int(e["epoch"]) == CLOCK_RESTARTED.get(run.name):
                carried = last
            e["cpu_hours"] = (carried + c) / 3600
            last = carried + c
        else:
            e["cpu_hours"] = None
    return rows


def pooled(metrics: dict, towns: list, name: str, key: str, th: str) -> float:
    """`name`'s recall `key` at `th` over the queries of all `towns` (`metrics` by (town, name))."""
    q = sum(metrics[(t[1], name)]["queries"] for t in towns)
    return sum(metrics[(t[1], name)]["recall"][key][th] * metrics[(t[1], name)]["queries"] for t in towns) / q


def test_metrics(a, names) -> dict:
    """Every test town's metrics.json of the evaluations `names`, by (town, name)."""
    return {(t[1], n): json.loads((eval_dir(a, t[1], n) / "metrics.json").read_text())
            for t in TOWNS if t[2] == "test" for n in names}


def report(a):
    k = chosen_k(a)
    rr = json.loads((a.out / f"eval-{a.name}/rerank.json").read_text())
    tests = [t for t in TOWNS if t[2] == "test"]
    rows = [(n, w) for n, w, _ in OPAL_RUNS] + BASELINES
    per = {(t[1], n): hits(eval_dir(a, t[1], n)) for t in tests for n, _ in rows}
    metrics = test_metrics(a, [n for n, _ in rows])
    run = run_dir(a)
    pics = ROOT / "docs/results/towns"
    pics.mkdir(parents=True, exist_ok=True)
    best = json.loads((run / "best/state.json").read_text())
    epochs = read_epochs(run)
    flags = f"--seed {a.seed} --name {a.name} --epochs {a.epochs}"
    if a.init_from:
        flags += f" --init-from {a.init_from} --lr {a.lr:g} --schedule {a.schedule}"
    flags += "".join(f" {f}" for f in batch_flags(a)) + (f" --neighbours {a.neighbours}" if a.neighbours != 4 else "")
    if a.report != ROOT / "docs/results/towns.md":
        flags += f" --report {a.report.relative_to(ROOT)}"
    start = ""
    if a.init_from:
        src = json.loads((a.out / f"run-{a.init_from}/best/state.json").read_text())["stats"]
        rec = restored_from(a.out / f"run-{a.init_from}")
        where = (f"restored from `{rec['from']}` at commit {rec['commit']}, where it was shipped" if rec else
                 f"`out/towns/run-{a.init_from}`, not committed, 4.7 MB, rebuilt by this script with `--name {a.init_from}`")
        start = (f" A warm start: the weights of run `{a.init_from}`'s best checkpoint (epoch {src['epoch']}, step "
                 f"{src['step']}, validation recall {float(src['val_recall']):.3f}; {where}), then {a.epochs} epochs from "
                 f"lr {a.lr:g} on a {a.schedule} schedule with a fresh AdamW state; steps count from 0 again.")
    md = ["# Issue 29: the learned model against the baselines in towns it never saw", "",
          f"Produced by `scripts/experiment-towns.py {flags}` on `scripts/build-dataset.py`'s output "
          "(regenerate both on a `make build`; resumable). Training: the small configuration on the 16 training towns, "
          "each scan's positive a road-database tile within 5 m drawn anew every epoch, batches of 16 made of "
          + (f"neighbourhoods of {a.neighbours} scans 10-50 m apart" if a.neighbours > 1 else "scans drawn at random")
          + (", every batch one town's" if a.town_batches else "")
          + (", gathered by the network's descriptors as look-alikes" if a.mine_batches else "")
          + "; the checkpoint of the best top-1 recall @5 m on the validation "
          f"towns' road databases (Balzers, Aberdeen): epoch {best['stats']['epoch']}, step {best['stats']['step']}, "
          f"validation recall {float(best['stats']['val_recall']):.3f}. The test towns (Vaduz, the Karlsruhe centre, "
          f"Kotka A/B/C) were fixed before any training; nothing was trained or chosen on them.{start}", "",
          f"Re-ranking: OPAL's first K candidates re-ordered by the sum of their rank and their rank by Building²'s "
          f"shift distance; K = {k} chosen on the validation towns among {RERANK_K} "
          f"(`eval-{a.name}/rerank.json`). The model shipped before (four Liechtenstein towns, tiles at the poses, "
          f"374 steps) has validation recall {rr['shipped_validation_top1_5m']:.3f} on the same towns.", "",
          f"Intervals: 95 % block bootstrap ({RESAMPLES} resamples, blocks of {BLOCK} consecutive scans = 100 m of "
          "drive, drawn within each town); the differences are paired (the same draws for both methods).", "",
          "## Top-1 @5 m per test town", "",
          "| method | " + " | ".join(t[1] for t in tests) + " | pooled [95 % interval] |",
          "|---|" + "---:|" * (len(tests) + 1)]
    for n, what in rows:
        x = [np.array([v[1] for _, v in sorted(per[(t[1], n)].items())], float)[:, None] for t in tests]
        lo, hi = interval(x, BOOT_SEED)
        mean = np.concatenate(x).mean()
        cells = [f"{metrics[(t[1], n)]['recall']['top1']['5m']:.3f}" for t in tests]
        md.append(f"| {what} | " + " | ".join(cells) + f" | {mean:.3f} [{lo[0]:.3f}, {hi[0]:.3f}] |")
    ceil = [metrics[(t[1], "opal")]["upper_bound"]["5m"] for t in tests]
    md.append("| ceiling (a tile within 5 m exists) | " + " | ".join(f"{c:.3f}" for c in ceil) + " | |")
    md += ["", "## Pooled over the test towns, every threshold", "",
           "| method | top-1 @1 m | @5 m | @10 m | top-5 @5 m | top-1 % @5 m |", "|---|---:|---:|---:|---:|---:|"]
    for n, what in rows:
        pool = lambda key, th: pooled(metrics, tests, n, key, th)
        md.append(f"| {what} | {pool('top1', '1m'):.3f} | {pool('top1', '5m'):.3f} | {pool('top1', '10m'):.3f} | "
                  f"{pool('top5', '5m'):.3f} | {pool('top1pct', '5m'):.3f} |")
    q = sum(metrics[(t[1], "opal")]["queries"] for t in tests)
    ub = lambda th: sum(metrics[(t[1], "opal")]["upper_bound"][th] * metrics[(t[1], "opal")]["queries"] for t in tests) / q
    md.append(f"| ceiling | {ub('1m'):.3f} | {ub('5m'):.3f} | {ub('10m'):.3f} | | |")
    md += ["", "## Differences against Building², top-1 @5 m, pooled", "", "| method | difference [95 % interval] |",
           "|---|---:|"]
    for n, what in rows:
        if n == "building2":
            continue
        x = [np.array([per[(t[1], n)][f][1] - per[(t[1], "building2")][f][1] for f in sorted(per[(t[1], n)])], float)[:, None]
             for t in tests]
        lo, hi = interval(x, BOOT_SEED)
        md.append(f"| {what} − Building² | {np.concatenate(x).mean():+.3f} [{lo[0]:+.3f}, {hi[0]:+.3f}] |")
    md += ["", "## Which queries each finds", "", "Per test town, the share of queries whose top-1 @5 m is right for "
           "both OPAL and Building², for one of them only, or for neither: where the two fail on different "
           "queries, a combination of them (the re-ranking) can beat both.", "",
           "| town | both | OPAL only | Building² only | neither |", "|---|---:|---:|---:|---:|"]
    for t in tests + [None]:
        towns = tests if t is None else [t]
        pairs = [(per[(u[1], "opal")][f][1], per[(u[1], "building2")][f][1]) for u in towns for f in per[(u[1], "opal")]]
        share = lambda a, b: sum(1 for p in pairs if p == (a, b)) / len(pairs)
        md.append(f"| {'pooled' if t is None else t[1]} | {share(1, 1):.3f} | {share(1, 0):.3f} | {share(0, 1):.3f} | "
                  f"{share(0, 0):.3f} |")
    md += ["", "## Re-ranking on the validation towns", "", "| K | validation top-1 @5 m |", "|---:|---:|"]
    md += [f"| {'none' if kk == '0' else kk} | {v:.3f} |" for kk, v in rr["validation_top1_5m"].items()]
    md += [f"| Building² alone | {rr['building2_validation_top1_5m']:.3f} |"]
    md += ["", "## Where each method goes wrong", "", "Each query's true position joined to its top-1 tile, coloured by "
           "the error (green at 1 m, red from 100 m), over the town's road database (`opal-train eval`'s "
           "trajectory.png): OPAL left, Building² right.", ""]
    for t in tests:
        shutil.copy(eval_dir(a, t[1], "opal") / "trajectory.png", pics / f"{t[1]}-opal-{a.name}.png")
        shutil.copy(eval_dir(a, t[1], "building2") / "trajectory.png", pics / f"{t[1]}-building2.png")
        md.append(f"![{t[1]}: OPAL](towns/{t[1]}-opal-{a.name}.png) ![{t[1]}: Building²](towns/{t[1]}-building2.png)")
    md += ["", "## Learning curve", "", "Validation top-1 recall @5 m on the validation towns' road databases after "
           f"every epoch (`run-{a.name}/epochs.csv`; CPU time of the training process, both cores).", "",
           "| epoch | step | train loss | validation recall @5 m | wall s | CPU h |", "|---:|---:|---:|---:|---:|---:|"]
    for e in epochs:
        cpu = f"{e['cpu_hours']:.2f}" if e["cpu_hours"] is not None else ""
        md.append(f"| {e['epoch']} | {e['step']} | {float(e['train_loss']):.3f} | {float(e['val_recall']):.3f} | "
                  f"{float(e['seconds']):.0f} | {cpu} |")
    last = epochs[-1]
    how = ("the training stage is not in the table below: the run was planned for 8 epochs and stopped by hand "
           f"after its last row here, for the session's time; the learning rate is constant, so `--epochs {len(epochs)}` "
           "reproduces it") if a.schedule == "constant" else f"the {a.schedule} schedule ran to its end"
    md += ["", f"In all {len(epochs)} epochs, {last['step']} steps, {sum(float(e['seconds']) for e in epochs) / 60:.0f} min "
           f"of wall time, {last['cpu_hours']:.2f} CPU-hours ({how}; the wall time includes other "
           "work on the machine).", "",
           f"![training curves](towns/training-{a.name}.png)", ""]
    subprocess.run([TRAIN, "plot", f"{a.name}={run}", "--out", pics / f"training-{a.name}.png", "-q"], check=True)
    md += lineage(run)
    stages = json.loads((a.out / "stages.json").read_text())
    md += ["## Time and peak memory per stage", "", "| stage | wall time | peak RSS |", "|---|---:|---:|"]
    ours = [(n, v) for n, v in stages.items() if a.name in n.split() or "shared" in n.split()]
    md += [f"| {n} | {v['seconds']} s | {v['peak_rss_mib']} MiB |" for n, v in ours]
    path = a.report
    write_atomic(path, "\n".join(md) + "\n")
    print(f"wrote {path}")


def ship(a):
    """The run's best checkpoint, its record and its chain of warm starts as samples/models/
    opal-small-towns/ (through a temporary folder), with a README of where it comes from and what
    it scored; the test towns' evaluations must be done (`--stage eval`)."""
    run = run_dir(a)
    tmp = MODEL.with_name(MODEL.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    cfg = json.loads((run / "best/config.json").read_text())
    if cfg.get("init_from"):
        # the builder's absolute path means nothing elsewhere: the run folder, from the checkout
        cfg["init_from"] = str(Path(cfg["init_from"]).resolve().relative_to(ROOT))
    (tmp / "config.json").write_text(json.dumps(cfg, indent=2) + "\n")
    for f in SHIPPED_FILES:
        shutil.copy(run / f, tmp / Path(f).name)
    stats = json.loads((run / "best/state.json").read_text())["stats"]
    tests = [t for t in TOWNS if t[2] == "test"]
    metrics = test_metrics(a, ["opal", "opal-rerank", "building2"])
    pool = lambda n: pooled(metrics, tests, n, "top1", "5m")
    commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    md = [f"# {MODEL.name}", "",
          "The small OPAL configuration (120 x 90 polar grid, 16384 points per scan, ARF, visibility masks) trained by "
          f"`scripts/experiment-towns.py` (issue 29; `--name {a.name}`, shipped by `--stage ship` at commit {commit}) on "
          "simulated drives through the 16 training towns of `scripts/build-dataset.py`, each scan's positive a "
          "road-database tile within 5 m. The checkpoint of the best top-1 recall @5 m on the validation towns' road "
          f"databases (Balzers, Aberdeen): epoch {stats['epoch']} of run `{a.name}`, step {stats['step']}, validation "
          f"recall {float(stats['val_recall']):.3f}.", "",
          f"On the five test towns (never trained or chosen on), pooled top-1 @5 m: {pool('opal'):.3f} "
          f"({pool('opal-rerank'):.3f} with `--rerank {chosen_k(a)}`), Building² {pool('building2'):.3f}. "
          "Per town, intervals and the other methods: `docs/results/towns.md`.", "",
          "Files: `config.json` (the training configuration, network included; `init_from` names the run it started "
          "from), `model.bpk` (Burn weights), `state.json` (the epoch's statistics), `epochs.csv` and `metrics.csv` "
          f"(run `{a.name}`'s record per epoch and per step), `training.png` (its curves).", "",
          f"Use: `opal-train eval --model {MODEL.relative_to(ROOT)} --shards DIR --set NAME`.", ""]
    md += lineage(run)
    md += ["Licence: trained on data derived from OpenStreetMap (© OpenStreetMap contributors, ODbL 1.0); the "
           "weights are a derived database under the same licence.", ""]
    (tmp / "README.md").write_text("\n".join(md))
    shutil.rmtree(MODEL, ignore_errors=True)
    tmp.replace(MODEL)
    size = sum(f.stat().st_size for f in MODEL.iterdir())
    print(f"shipped run {a.name} (epoch {stats['epoch']}) as {MODEL.relative_to(ROOT)}: {size / 2**20:.1f} MiB")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=ROOT / "out/dataset")
    ap.add_argument("--out", type=Path, default=ROOT / "out/towns")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--stage", choices=["train", "rerank", "eval", "report", "ship"])
    ap.add_argument("--name", help="the run's name: OUT/run-NAME, OUT/eval-NAME (default sSEED)")
    ap.add_argument("--init-from", metavar="NAME", help="start from the best checkpoint of OUT/run-NAME (restored "
                    "from samples/models/opal-small-towns where that is run NAME's and OUT/run-NAME is missing)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--schedule", choices=["constant", "cosine"], default="constant")
    ap.add_argument("--neighbours", type=int, default=4, help="scans per neighbourhood of a batch (1: random "
                    "batches; opal-train's flag)")
    ap.add_argument("--town-batches", action="store_true", help="every batch from one town (opal-train's flag)")
    ap.add_argument("--mine-batches", action="store_true", help="batches of look-alikes (opal-train's flag)")
    ap.add_argument("--report", type=Path, default=ROOT / "docs/results/towns.md")
    a = ap.parse_args()
    a.name = a.name or f"s{a.seed}"
    a.report = a.report.resolve()
    a.out.mkdir(parents=True, exist_ok=True)
    st = Stages(a.out)
    if a.init_from and a.stage in (None, "train"):
        restore(a)
    for name, stage in [("train", lambda: train(a, st)), ("rerank", lambda: rerank(a, st)),
                        ("eval", lambda: evaluate_all(a, st)), ("report", lambda: report(a))]:
        if a.stage in (None, name):
            stage()
    if a.stage == "ship":
        ship(a)


if __name__ == "__main__":
    main()
