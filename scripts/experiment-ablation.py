#!/usr/bin/env python3
"""Issue 29: training runs of scripts/experiment-towns.py side by side, at one budget: how each
makes its batches and draws its positives, their validation recall (top-1 @5 m on the validation
towns' road databases) after every epoch, and what they cost. Reads each OUT/run-NAME's
config.json and epochs.csv; writes the report and a picture of the curves.

Usage: scripts/experiment-ablation.py --runs NAME ... [--out DIR] [--dataset DIR] [--report FILE]
       (default out/towns, out/dataset, docs/results/towns-ablation.md; the first run is the one the others
       are compared with)
"""
import argparse
import csv
import json
import shutil
import subprocess
from pathlib import Path

from common import ROOT, TRAIN, write_atomic

# what must be the same for the runs to be compared at one budget
BUDGET = ["epochs", "lr", "schedule", "batch_size", "init_from", "model", "train_sets", "val_road_sets", "seed"]


def batches(cfg: dict) -> str:
    n = cfg.get("neighbours", 1)
    what = "random" if n <= 1 else f"neighbourhoods of {n} scans {cfg['neighbour_range_m'][0]:g}-" \
                                   f"{cfg['neighbour_range_m'][1]:g} m apart"
    if cfg.get("town_batches"):
        what += ", one town per batch"
    if cfg.get("mine_batches"):
        what += ", look-alikes by the network's descriptors"
    return what


def positives(cfg: dict) -> str:
    sets = cfg.get("train_sets", [])
    if sets and all(s.startswith("eval-") for s in sets):
        return f"a road-database tile within {cfg['positive_radius_m']:g} m"
    return "the tile at the pose"


LOG_FILES = ["config.json", "epochs.csv", "metrics.csv"]


def read(out: Path, logs: Path, name: str) -> dict:
    """A run's configuration and epochs, from its folder (refreshing the committed copy) or the copy."""
    run, kept = out / f"run-{name}", logs / name
    if run.is_dir():
        kept.mkdir(parents=True, exist_ok=True)
        for f in LOG_FILES:
            if (run / f).exists():
                shutil.copy(run / f, kept / f)
    run = kept
    if not (run / "config.json").exists():
        raise SystemExit(f"run {name}: neither {out / f'run-{name}'} nor {kept} holds its config.json")
    cfg = json.loads((run / "config.json").read_text())
    with open(run / "epochs.csv") as f:
        epochs = [{k: float(v) for k, v in r.items() if v} for r in csv.DictReader(f)]
    return {"name": name, "dir": run, "cfg": cfg, "epochs": epochs}


def runs_parser(doc: str, report: str) -> argparse.ArgumentParser:
    """The options of a report on runs of experiment-towns: the runs, where they and their kept
    logs lie, the dataset and the report (default docs/results/REPORT)."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--out", type=Path, default=ROOT / "out/towns")
    ap.add_argument("--logs", type=Path, default=ROOT / "docs/results/towns/runs")
    ap.add_argument("--dataset", type=Path, default=ROOT / "out/dataset")
    ap.add_argument("--report", type=Path, default=ROOT / f"docs/results/{report}")
    return ap


def main():
    a = runs_parser(__doc__, "towns-ablation.md").parse_args()
    runs = [read(a.out, a.logs, n) for n in a.runs]
    base = runs[0]
    differ = [k for k in BUDGET if any(r["cfg"].get(k) != base["cfg"].get(k) for r in runs)]
    if differ:
        raise SystemExit(f"the runs differ in {differ}: not one budget")
    cfg = base["cfg"]
    start = Path(cfg["init_from"]).name if cfg.get("init_from") else "a random initialisation"
    val = ", ".join(s.split("-", 2)[2].removesuffix("_roads") for s in cfg["val_road_sets"])
    # the validation queries: the scans of the validation towns' drives
    queries = sum(len((a.dataset / f"sim/sequences/{seq}/kitti_{seq}.csv").read_text().splitlines()) - 1
                  for seq in (s.split("-")[1] for s in cfg["val_road_sets"]))
    md = ["# Issue 29: the training changes at one budget", "",
          f"Produced by `scripts/experiment-ablation.py --runs {' '.join(a.runs)}` from the runs of "
          "`scripts/experiment-towns.py` (their logs in `docs/results/towns/runs/NAME`). One budget: every run starts from "
          f"{start}'s best checkpoint with a fresh AdamW state and trains {cfg['epochs']} epochs of batches of "
          f"{cfg['batch_size']} on the same {len(cfg['train_sets'])} training towns, lr {cfg['lr']:g} on a "
          f"{cfg['schedule'].lower()} schedule, seed {cfg['seed']}; only how the batches are made differs. Validation: "
          f"top-1 recall @5 m on the road databases of {val} ({queries} queries: one query is {100 / queries:.2f} points) after every epoch; "
          "the test towns play no part.", "",
          "| run | batches | positives | best validation recall @5 m (epoch) | − first run | last epoch | steps | CPU h |",
          "|---|---|---|---:|---:|---:|---:|---:|"]
    best = {}
    for r in runs:
        e = max(r["epochs"], key=lambda x: (x["val_recall"], -x["epoch"]))
        best[r["name"]] = e["val_recall"]
        last = r["epochs"][-1]
        md.append(f"| {r['name']} | {batches(r['cfg'])} | {positives(r['cfg'])} | {e['val_recall']:.3f} "
                  f"({int(e['epoch'])}) | {e['val_recall'] - best[base['name']]:+.3f} | {last['val_recall']:.3f} | "
                  f"{int(last['step'])} | {last['cpu_seconds'] / 3600:.2f} |")
    n = max(len(r["epochs"]) for r in runs)
    md += ["", "## Validation recall @5 m after every epoch", "",
           "| epoch | " + " | ".join(r["name"] for r in runs) + " |", "|---:|" + "---:|" * len(runs)]
    for i in range(n):
        md.append(f"| {i + 1} | " + " | ".join(f"{r['epochs'][i]['val_recall']:.3f}" if i < len(r["epochs"]) else ""
                                               for r in runs) + " |")
    md += ["", "## Training loss after every epoch", "",
           "The losses of runs with other batches are not comparable: harder negatives give a higher loss.", "",
           "| epoch | " + " | ".join(r["name"] for r in runs) + " |", "|---:|" + "---:|" * len(runs)]
    for i in range(n):
        md.append(f"| {i + 1} | " + " | ".join(f"{r['epochs'][i]['train_loss']:.3f}" if i < len(r["epochs"]) else ""
                                               for r in runs) + " |")
    pic = ROOT / "docs/results/towns/ablation.png"
    pic.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([TRAIN, "plot", *[f"{r['name']}={r['dir']}" for r in runs], "--out", pic, "-q"], check=True)
    # a run kept by its epochs alone has no training-loss line
    lossless = [r["name"] for r in runs if not (r["dir"] / "metrics.csv").exists()]
    md += ["", f"![the runs' curves](towns/{pic.name})" + (f" ({', '.join(lossless)}: no per-step log kept, so no "
                                                            "training-loss line)" if lossless else ""), ""]
    write_atomic(a.report, "\n".join(md))
    print(f"wrote {a.report}: {len(runs)} runs, best {max(best, key=best.get)} ({max(best.values()):.3f})")


if __name__ == "__main__":
    main()
