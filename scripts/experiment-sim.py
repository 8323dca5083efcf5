#!/usr/bin/env python3
"""The simulated Liechtenstein experiment (issue 14): train OPAL on simulated drives through
other towns of the country, localise a simulated drive through Vaduz against its road database,
and compare with the baselines and the ablations.

Stages (each skipped when its output is complete, so a rerun resumes where it stopped):
  data     simulated drives (training towns, a held-out validation town, the Vaduz test drive),
           a tile at every scan's pose, the Vaduz road database and their shard set (shards/);
           for the training towns also a tile a random offset from every pose (uniform in a disc
           of OFFSET_M, seeded) and the training shard set (shards-offset/: those tiles and the
           validation town's tiles at the poses)
  train    the small OPAL configuration on the offset tiles, then the ablations (visibility off,
           GAP, AAP, and tiles at the poses instead of off them), each with the same budget
           (--epochs over the training towns; 2 epochs of batch 16 take about 20 minutes here,
           the issue's 30-minute budget per run), the checkpoint of the highest validation top-1
           on the validation town kept as best/
  eval     OPAL, OPAL-Rot (--rotate-queries), Building1, Building2, Scan Context and the ablations
           on the Vaduz test set; the main run's checkpoint of the lowest validation loss too
  report   docs/results/sim-liechtenstein.md and its pictures (training curves, recall curves of
           every method, OPAL's trajectory, the failure analysis), and the main run's best
           checkpoint packaged as out/models/opal-small-sim-liechtenstein/ (shipped in samples/
           until issue 29's towns model replaced it)
  reproduce  the same seed again: the validation town simulated anew (file hashes), the first
           steps of the main run trained anew (losses) and its evaluation anew (recall table),
           each compared with the first run's

Every stage's wall time and peak memory go to OUT/stages.json. Every number of the report comes
from the files this script writes.

Usage: scripts/experiment-sim.py [--out DIR] [--seed N] [--epochs N] [--stage data|train|eval|report|reproduce]
                             [--run opal|no-visibility|gap|aap|poses ...]
       (default out/experiment-sim, seed 1, 2 epochs, every stage in turn; needs ../shared/data and
       a `make build`)
"""
import argparse
import csv
import hashlib
import json
import math
import random
import shutil
import sys

import experiment_sim_report
from common import BUILD, ROOT, TRAIN, Stages
from pathlib import Path

PBF = ROOT.parent / "shared/data/real/osm/other/liechtenstein-2013-08-03.osm.pbf"
SENSOR = ROOT / "samples/sensors/kitti_hdl64e_s2.csv"
BBOX = "-500,-500,500,500"

# (sequence, name, origin, role, drive metres, metres between scans); every training and
# validation square is at least 1 km from the test square (their centres are 3 km or more apart)
REGIONS = [
    ("01", "schaan", "47.1650,9.5100", "train", 1500, 2),
    ("02", "triesen", "47.1060,9.5270", "train", 1500, 2),
    ("03", "eschen", "47.2110,9.5230", "train", 1500, 2),
    ("04", "mauren", "47.2190,9.5430", "train", 1500, 2),
    ("05", "balzers", "47.0660,9.5030", "val", 600, 2),
    ("10", "vaduz", "47.1365,9.5215", "test", 1000, 1),
]
TEST = next(r for r in REGIONS if r[3] == "test")
TRAIN_TOWNS = [r for r in REGIONS if r[3] == "train"]
VAL = next(r for r in REGIONS if r[3] == "val")
# Largest distance of a training tile's centre from its scan's pose, m: a two-lane road's lane
# offset (1.5 m) plus half the road database's 1 m spacing, doubled for wider roads. The road
# database's tiles lie on the centre lines, never at the car's pose: training tiles at the poses
# left the network without that offset (the "poses" ablation measures it)
OFFSET_M = 3.0
# Mean Earth radius of WGS84 (m): metres to degrees for offsets of a few metres (error < 1 cm)
EARTH_RADIUS_M = 6371008.8
# the main run and the ablations: (run name, extra training flags, training shard set); the
# first three ablations are the paper's
RUNS = [("opal", [], "shards-offset"), ("no-visibility", ["--no-visibility"], "shards-offset"),
        ("gap", ["--aggregator", "gap"], "shards-offset"), ("aap", ["--aggregator", "aap"], "shards-offset"),
        ("poses", [], "shards")]
# every run's configuration file: the checkpoint of the highest validation top-1 is best/ (the
# validation loss, the reference's rule, fell while retrieval improved in this experiment)
TRAIN_TOML = 'select_best_by = "Top1"\n'
ABLATION = {"no-visibility": "visibility masks off", "gap": "GAP instead of ARF", "aap": "AAP instead of ARF",
            "poses": "training tiles at the poses"}
BATCH = 16
POINTS = 16384
MODEL = ROOT / "out/models/opal-small-sim-liechtenstein"
# steps of the main run trained again by the reproduce stage
REPRODUCE_STEPS = 20



def data(out: Path, seed: int, st: Stages):
    sim, logs = out / "sim", out / "logs"
    for seq, name, origin, role, metres, step in REGIONS:
        done = sim / f"sequences/{seq}/simulation.json"
        if not (done.exists() and json.loads(done.read_text()).get("complete")):
            st.run(f"simulate {name}", [BUILD, "simulate", "--osm", PBF, "--origin", origin, f"--bbox={BBOX}",
                                        "--out", sim, "--seq", seq, "--drive", metres, "--step", step,
                                        "--seed", seed + int(seq), "--sensor", SENSOR], logs / f"simulate-{name}.txt")
        tiles = out / f"tiles/{name}_train"
        if not (tiles / "manifest.json").exists():
            st.run(f"tiles {name}", [BUILD, "tiles", "--osm", PBF, "--trajectory", sim / f"sequences/{seq}/kitti_{seq}.csv",
                                     "--mode", "train", "--out", tiles], logs / f"tiles-{name}.txt")
    seq, name, origin = TEST[:3]
    db = out / f"tiles/{name}_roads"
    if not (db / "manifest.json").exists():
        st.run(f"road database {name}", [BUILD, "tiles", "--osm", PBF, "--origin", origin, f"--bbox={BBOX}",
                                         "--db-inset", "50", "--mode", "db", "--out", db], logs / "tiles-roads.txt")
    shards = out / "shards"
    if not (shards / "complete").exists():
        cmd = [BUILD, "shards", "--scans", sim, "--sequences", ",".join(r[0] for r in REGIONS), "--out", shards]
        for r in REGIONS:
            cmd += ["--trajectory", sim / f"sequences/{r[0]}/kitti_{r[0]}.csv", "--tiles", out / f"tiles/{r[1]}_train"]
        cmd += ["--tiles", db]
        st.run("shards", cmd, logs / "shards.txt")
        (shards / "complete").write_text("")
    stats = {}
    for seq, name, *_ in TRAIN_TOWNS:
        traj = out / f"positions/kitti_{seq}.csv"
        lengths = offset_trajectory(sim / f"sequences/{seq}/kitti_{seq}.csv", traj, random.Random(seed * 1000 + int(seq)))
        stats[name] = {"tiles": len(lengths), "mean_offset_m": sum(lengths) / len(lengths), "max_offset_m": max(lengths)}
        tiles = out / f"tiles/{name}_offset"
        if not (tiles / "manifest.json").exists():
            st.run(f"tiles {name} offset", [BUILD, "tiles", "--osm", PBF, "--trajectory", traj, "--mode", "train",
                                            "--out", tiles], logs / f"tiles-{name}-offset.txt")
    (out / "offsets.json").write_text(json.dumps(stats, indent=2) + "\n")
    shards = out / "shards-offset"
    if not (shards / "complete").exists():
        cmd = [BUILD, "shards", "--scans", sim, "--sequences", ",".join(r[0] for r in TRAIN_TOWNS + [VAL]), "--out", shards]
        for seq, name, *_ in TRAIN_TOWNS + [VAL]:
            tiles = out / f"tiles/{name}_offset" if seq != VAL[0] else out / f"tiles/{name}_train"
            cmd += ["--trajectory", sim / f"sequences/{seq}/kitti_{seq}.csv", "--tiles", tiles]
        st.run("shards offset", cmd, logs / "shards-offset.txt")
        (shards / "complete").write_text("")


def offset_trajectory(src: Path, dst: Path, rng: random.Random) -> list:
    """Copy a trajectory CSV with each position moved by a random offset uniform in a disc of
    OFFSET_M; return the offsets' lengths."""
    with open(src) as f:
        rows = list(csv.DictReader(f))
    lengths = []
    for row in rows:
        r, a = OFFSET_M * math.sqrt(rng.random()), rng.uniform(0.0, 2.0 * math.pi)
        lat = float(row["lat_deg"])
        row["lat_deg"] = repr(lat + math.degrees(r * math.sin(a) / EARTH_RADIUS_M))
        row["lon_deg"] = repr(float(row["lon_deg"]) + math.degrees(r * math.cos(a) / (EARTH_RADIUS_M * math.cos(math.radians(lat)))))
        lengths.append(r)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(dst)
    return lengths


def train_cmd(out: Path, shards: str, seed: int, epochs: int, d: Path) -> list:
    """The training command of every run: the small configuration on the training towns of
    `shards`, validated on the validation town, into `d`."""
    toml = out / "train.toml"
    toml.write_text(TRAIN_TOML)
    cmd = [TRAIN, "train", "--shards", out / shards, "--config", toml, "--small", "--points-per-scan", POINTS,
           "--batch-size", BATCH, "--epochs", epochs, "--seed", seed, "--val-set", f"train-{VAL[0]}", "--out", d]
    return cmd + [a for r in TRAIN_TOWNS for a in ("--train-set", f"train-{r[0]}")]


def train(out: Path, seed: int, epochs: int, st: Stages, only: list):
    for run, extra, shards in RUNS:
        d = out / "runs" / run
        if (d / "complete").exists() or (only and run not in only):
            continue
        cmd = train_cmd(out, shards, seed, epochs, d)
        if (d / "checkpoints").exists():
            cmd.append("--resume")
        st.run(f"train {run}", cmd + extra, out / f"logs/train-{run}.txt")
        (d / "complete").write_text("")


def evaluate(out: Path, seed: int, st: Stages):
    seq, name = TEST[:2]
    common = ["--shards", out / "shards", "--set", f"eval-{seq}-{name}_roads", "--map", out / f"tiles/{name}_roads"]
    ev = out / "eval"
    if not (ev / "comparison.csv").exists():
        st.run("eval methods", [TRAIN, "eval", "--methods", "opal,building1,building2,building-rms,scan-context",
                                "--model", out / "runs/opal", "--out", ev] + common, out / "logs/eval-methods.txt")
    if not (ev / "opal-rot/metrics.json").exists():
        st.run("eval opal-rot", [TRAIN, "eval", "--model", out / "runs/opal", "--rotate-queries", seed,
                                 "--out", ev / "opal-rot"] + common, out / "logs/eval-opal-rot.txt")
    # the main run on a training town, the validation town and the test town, each town's scans
    # against its own training tiles (a tile at every pose): the towns it trained on against
    # unseen ones, and on Vaduz the road database against tiles at the poses
    for seq, name, _, role, _, _ in REGIONS:
        if seq in ("01", "05", "10") and not (ev / f"towns/{name}/metrics.json").exists():
            st.run(f"eval opal on {name}", [TRAIN, "eval", "--model", out / "runs/opal", "--shards", out / "shards",
                                            "--set", f"train-{seq}", "--out", ev / f"towns/{name}"],
                   out / f"logs/eval-town-{name}.txt")
    if not (ev / "towns/vaduz-building2/metrics.json").exists():
        st.run("eval building2 on vaduz", [TRAIN, "eval", "--method", "building2", "--shards", out / "shards",
                                           "--set", f"train-{TEST[0]}", "--out", ev / "towns/vaduz-building2"],
               out / "logs/eval-town-vaduz-building2.txt")
    # the checkpoint the reference's rule (lowest validation loss) would have kept
    loss_epoch = loss_pick(out / "runs/opal")
    if loss_epoch != best_epoch(out / "runs/opal") and not (ev / "opal-loss-pick/metrics.json").exists():
        st.run("eval opal, lowest validation loss", [TRAIN, "eval", "--model", checkpoint(out / "runs/opal", loss_epoch),
                                                      "--out", ev / "opal-loss-pick"] + common,
               out / "logs/eval-opal-loss-pick.txt")
    for run, *_ in RUNS[1:]:
        if not (out / f"runs/{run}/complete").exists():
            print(f"== eval {run}: skipped, its training run is not complete", flush=True)
        elif not (ev / f"ablation-{run}/metrics.json").exists():
            st.run(f"eval {run}", [TRAIN, "eval", "--model", out / f"runs/{run}", "--out", ev / f"ablation-{run}"]
                   + common, out / f"logs/eval-{run}.txt")
    # the run on tiles at the poses against Vaduz's tiles at the poses, as the main run's towns row
    if (out / "runs/poses/complete").exists() and not (ev / "towns/vaduz-poses/metrics.json").exists():
        st.run("eval poses on vaduz", [TRAIN, "eval", "--model", out / "runs/poses", "--shards", out / "shards",
                                       "--set", f"train-{TEST[0]}", "--out", ev / "towns/vaduz-poses"],
               out / "logs/eval-town-vaduz-poses.txt")


def epoch_rows(run: Path) -> list:
    """A run's epochs.csv (empty when it has none yet)."""
    if not (run / "epochs.csv").exists():
        return []
    with open(run / "epochs.csv") as f:
        return list(csv.DictReader(f))


def loss_pick(run: Path) -> int:
    """The epoch of the lowest validation loss (the first of a tie)."""
    return int(min(epoch_rows(run), key=lambda e: (float(e["val_loss"]), int(e["epoch"])))["epoch"])


def best_epoch(run: Path) -> int:
    """The epoch of the run's best/ checkpoint."""
    return int(json.loads((run / "best/state.json").read_text())["stats"]["epoch"])


def checkpoint(run: Path, epoch: int) -> Path:
    return run / f"checkpoints/epoch-{epoch:04d}"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def reproduce(out: Path, seed: int, epochs: int, st: Stages):
    """The same seed again, on a small part of each stage, compared with the first run."""
    r, result = out / "reproduce", {}
    seq, name, origin, _, metres, step = next(x for x in REGIONS if x[3] == "val")
    shutil.rmtree(r, ignore_errors=True)
    st.run(f"reproduce: simulate {name}", [BUILD, "simulate", "--osm", PBF, "--origin", origin, f"--bbox={BBOX}",
                                           "--out", r / "sim", "--seq", seq, "--drive", metres, "--step", step,
                                           "--seed", seed + int(seq), "--sensor", SENSOR], r / "simulate.txt")
    files = [p.relative_to(r / "sim") for p in sorted((r / "sim").rglob("*")) if p.is_file()]
    same = sum(sha256(r / "sim" / f) == sha256(out / "sim" / f) for f in files)
    result["sim"] = {"town": name, "files": len(files), "same": same}
    cmd = train_cmd(out, RUNS[0][2], seed, epochs, r / "run") + ["--max-steps", REPRODUCE_STEPS]
    st.run("reproduce: train", cmd, r / "train.txt")
    loss = lambda d: [float(row["loss"]) for row in csv.DictReader(open(d / "metrics.csv"))][:REPRODUCE_STEPS]
    a, b = loss(r / "run"), loss(out / "runs/opal")
    result["train"] = {"steps": len(a), "max_abs_diff": max(abs(x - y) for x, y in zip(a, b))}
    test_seq, test_name = TEST[:2]
    st.run("reproduce: eval opal", [TRAIN, "eval", "--model", out / "runs/opal", "--shards", out / "shards",
                                    "--set", f"eval-{test_seq}-{test_name}_roads", "--out", r / "eval"], r / "eval.txt")
    table = lambda d: [v for k in ("top1", "top5", "top1pct")
                       for v in json.loads((d / "metrics.json").read_text())["recall"][k].values()]
    x, y = table(r / "eval"), table(out / "eval/opal")
    result["eval"] = {"values": len(x), "max_abs_diff": max(abs(p - q) for p, q in zip(x, y))}
    (r / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out/experiment-sim")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--stage", choices=["data", "train", "eval", "report", "reproduce"])
    ap.add_argument("--run", action="append", default=[], choices=[r[0] for r in RUNS],
                    help="train only this run (repeat for several; default: all)")
    a = ap.parse_args()
    for exe in (BUILD, TRAIN):
        if not exe.exists():
            sys.exit(f"experiment-sim: {exe} is missing: run `make build` first")
    if not PBF.exists():
        sys.exit(f"experiment-sim: {PBF} is missing (../shared/data beside the checkout)")
    a.out.mkdir(parents=True, exist_ok=True)
    st = Stages(a.out)
    setup = {"seed": a.seed, "epochs": a.epochs, "batch_size": BATCH, "points_per_scan": POINTS,
             "regions": REGIONS, "runs": RUNS, "offset_m": OFFSET_M, "train_toml": TRAIN_TOML}
    setup_file = a.out / "setup.json"
    if setup_file.exists() and json.loads(setup_file.read_text()) != json.loads(json.dumps(setup)):
        sys.exit(f"experiment-sim: {a.out} holds a run with another set-up ({setup_file}); use another --out")
    setup_file.write_text(json.dumps(setup, indent=2) + "\n")
    stages = [a.stage] if a.stage else ["data", "train", "eval", "report"]
    for s in stages:
        if s == "data":
            data(a.out, a.seed, st)
        elif s == "train":
            train(a.out, a.seed, a.epochs, st, a.run)
        elif s == "eval":
            evaluate(a.out, a.seed, st)
        elif s == "report":
            experiment_sim_report.report(sys.modules[__name__], a.out, a.seed, a.epochs)
        elif s == "reproduce":
            reproduce(a.out, a.seed, a.epochs, st)


if __name__ == "__main__":
    main()
