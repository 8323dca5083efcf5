#!/usr/bin/env python3
"""Issue 29: the test towns with the world's differences from its map on and off. Each test
town's drive of scripts/build-dataset.py is simulated again, the same poses through two other
worlds: `--no-discrepancy` (every mapped building and tree stands where and as the map has it,
nothing stands that the map lacks, the ground is flat; parked cars and unmapped trees and poles
stay) and `--no-distractors` (the world is the map). The shipped model, its re-ranking and the
baselines are evaluated on all three against the same road databases; the differences are paired
(the same poses, the same bootstrap draws).

Stages (each skipped when its output is complete, so a rerun resumes where it stopped):
  data     the two other worlds' drives of the test towns and their shard set
  eval     every method on every world and town
  report   docs/results/discrepancy.md

Usage: scripts/experiment-discrepancy.py [--dataset DIR] [--out DIR] [--rerank K] [--stage data|eval|report]
       (defaults out/dataset, out/discrepancy, K = 100 as docs/results/towns.md chose it on the
       validation towns; needs scripts/build-dataset.py's output and a `make build`)
"""
import argparse
import json
from pathlib import Path

import numpy as np

from common import BUILD, DESCRIPTOR_CACHE, ROOT, TRAIN, Stages, claim_out, load_script, shipped_name, write_atomic

DATASET = load_script("build-dataset")
TOWNS = load_script("experiment-towns")
# (name, what, simulate's flag): the dataset's world first
WORLDS = [("as-built", "the dataset's, which differs from its map as real ones do, with distractors", None),
          ("no-discrepancy", "the map's buildings and trees as mapped, with the distractors", "--no-discrepancy"),
          ("map", "the map and nothing else", "--no-distractors")]
TESTS = [t for t in DATASET.TOWNS if t[5] == "test"]


def same_drive(a: Path, b: Path) -> bool:
    """Whether two trajectory CSVs (frame, lat, lon, altitude, heading) hold the same frames at the
    same places and headings (within 1e-7 degrees, about a centimetre): the altitude differs where
    one world's terrain is flat."""
    def rows(p: Path) -> np.ndarray:
        return np.loadtxt(p, delimiter=",", skiprows=1)[:, [0, 1, 2, 4]]
    x, y = rows(a), rows(b)
    return x.shape == y.shape and bool(np.all(np.abs(x - y) < 1e-7))


def data(a, st: Stages):
    for world, _, flag in WORLDS[1:]:
        sim = a.out / f"sim-{world}"
        for seq, name, _, osm, origin, _ in TESTS:
            seq_dir = sim / f"sequences/{seq}"
            if not DATASET.complete(seq_dir / "simulation.json", osm, origin):
                st.run(f"simulate {name} {world}",
                       [BUILD, "simulate", "--osm", osm, "--origin", origin, f"--bbox={DATASET.BBOX}", "--out", sim,
                        "--seq", seq, "--drive", DATASET.DRIVE_M, "--step", DATASET.STEP_M,
                        "--seed", DATASET.SEED + int(seq), "--sensor", DATASET.SENSOR, flag],
                       a.out / f"logs/simulate-{name}-{world}.txt")
            ours, theirs = (d / f"sequences/{seq}/kitti_{seq}.csv" for d in (sim, a.dataset / "sim"))
            if not same_drive(ours, theirs):
                raise SystemExit(f"{ours}: the drive differs from {theirs}; the comparison would not be paired")
        shards = a.out / f"shards-{world}"
        if (shards / "complete").exists():
            continue
        cmd = [BUILD, "shards", "--scans", sim, "--sequences", ",".join(t[0] for t in TESTS), "--out", shards]
        for seq, name, *_ in TESTS:
            cmd += ["--trajectory", sim / f"sequences/{seq}/kitti_{seq}.csv",
                    "--tiles", a.dataset / f"tiles/{name}_train", "--tiles", a.dataset / f"tiles/{name}_roads"]
        st.run(f"shards {world}", cmd, a.out / f"logs/shards-{world}.txt")
        (shards / "complete").write_text("")


def methods(a) -> list:
    """(name, what, eval flags) of every row."""
    opal = ["--method", "opal", "--model", TOWNS.MODEL, "--descriptor-cache", DESCRIPTOR_CACHE]
    return [("opal", f"OPAL (the shipped model, run {shipped_name()})", opal),
            ("opal-rerank", f"OPAL + re-ranking (K = {a.rerank})", opal + ["--rerank", a.rerank])] + \
        [(m, what, ["--method", m]) for m, what in TOWNS.BASELINES]


def eval_dir(a, world: str, town: str, method: str) -> Path:
    return a.out / f"eval-{world}/{town}/{method}"


def evaluate(a, st: Stages):
    for world, _, _ in WORLDS:
        shards = a.dataset / "shards" if world == "as-built" else a.out / f"shards-{world}"
        for seq, name, *_ in TESTS:
            for method, _, flags in methods(a):
                d = eval_dir(a, world, name, method)
                if (d / "metrics.json").exists():
                    continue
                cmd = [TRAIN, "eval", "--shards", shards, "--set", TOWNS.set_name(seq, name), "--out", d, "-q",
                       "--map", a.dataset / f"tiles/{name}_roads"] + flags
                st.run(f"eval {method} {world} {name}", cmd, a.out / f"logs/eval-{world}-{name}-{method}.txt")


def report(a):
    rows = methods(a)
    # per (world, method): per town, the frames and a [queries, 3] array of top-1 hits at 1 / 5 / 10 m
    found = {(w, m, t[1]): TOWNS.hits(eval_dir(a, w, t[1], m)) for w, _, _ in WORLDS for m, _, _ in rows for t in TESTS}
    for (w, m, town), by_frame in found.items():
        if sorted(by_frame) != sorted(found[("as-built", m, town)]):
            raise SystemExit(f"{eval_dir(a, w, town, m)}: other queries than as built; not paired")
    hits = {(w, m): [np.array([v for _, v in sorted(found[(w, m, t[1])].items())], dtype=float) for t in TESTS]
            for w, _, _ in WORLDS for m, _, _ in rows}
    pooled = {k: np.concatenate(v).mean(axis=0) for k, v in hits.items()}
    names = [t[1] for t in TESTS]
    md = ["# Issue 29: the test towns with the world's discrepancy from its map on and off", "",
          f"Produced by `scripts/experiment-discrepancy.py --rerank {a.rerank}` on `scripts/build-dataset.py`'s output. "
          "Each test town's drive (the same poses, checked) through three worlds built from its map: "
          + "; ".join(f"**{w}**: {what}" + (f" (`simulate {f}`)" if f else "") for w, what, f in WORLDS) + ". "
          "The discrepancy (`opal-build simulate --help`): buildings and trees left out, offset and reshaped footprints, "
          "unmapped buildings and barriers, graded terrain; the distractors: parked cars, unmapped trees and poles. The map, the road databases and the model "
          f"(`{TOWNS.MODEL.relative_to(ROOT)}`, trained on as-built worlds only) are the same throughout.", "",
          f"Intervals: 95 % block bootstrap (blocks of {TOWNS.BLOCK} scans within each town, {TOWNS.RESAMPLES} "
          "resamples), paired: the same draws for both worlds of a difference.", "",
          "## Top-1 @5 m pooled over the test towns", "",
          "| method | " + " | ".join(w for w, _, _ in WORLDS) + " | "
          + " | ".join(f"{w} − as-built [95 %]" for w, _, _ in WORLDS[1:]) + " |",
          "|---|" + "---:|" * (2 * len(WORLDS) - 1)]
    for m, what, _ in rows:
        cells = [f"{pooled[(w, m)][1]:.3f}" for w, _, _ in WORLDS]
        for w, _, _ in WORLDS[1:]:
            diff = [x[:, 1:2] - y[:, 1:2] for x, y in zip(hits[(w, m)], hits[("as-built", m)])]
            lo, hi = TOWNS.interval(diff, TOWNS.BOOT_SEED)
            cells.append(f"{pooled[(w, m)][1] - pooled[('as-built', m)][1]:+.3f} [{lo[0]:+.3f}, {hi[0]:+.3f}]")
        md.append(f"| {what} | " + " | ".join(cells) + " |")
    md += ["", "## OPAL − Building², top-1 @5 m pooled, in each world", "", "| world | OPAL − Building² [95 %] | "
           "OPAL + re-ranking − Building² [95 %] |", "|---|---:|---:|"]
    for w, _, _ in WORLDS:
        cells = []
        for m in ("opal", "opal-rerank"):
            diff = [x[:, 1:2] - y[:, 1:2] for x, y in zip(hits[(w, m)], hits[(w, "building2")])]
            lo, hi = TOWNS.interval(diff, TOWNS.BOOT_SEED)
            cells.append(f"{pooled[(w, m)][1] - pooled[(w, 'building2')][1]:+.3f} [{lo[0]:+.3f}, {hi[0]:+.3f}]")
        md.append(f"| {w} | " + " | ".join(cells) + " |")
    md += ["", "## Top-1 @5 m per test town", "", "| method | world | " + " | ".join(names) + " |",
           "|---|---|" + "---:|" * len(names)]
    for m, what, _ in rows:
        for w, _, _ in WORLDS:
            md.append(f"| {what} | {w} | " + " | ".join(f"{x[:, 1].mean():.3f}" for x in hits[(w, m)]) + " |")
    md += ["", "## Pooled, every threshold", "", "| method | world | top-1 @1 m | @5 m | @10 m |", "|---|---|---:|---:|---:|"]
    for m, what, _ in rows:
        for w, _, _ in WORLDS:
            md.append(f"| {what} | {w} | " + " | ".join(f"{v:.3f}" for v in pooled[(w, m)]) + " |")
    st = json.loads((a.out / "stages.json").read_text())
    md += ["", "## Time and peak memory per stage", "", "| stage | wall time | peak RSS |", "|---|---:|---:|"]
    md += [f"| {k} | {v['seconds']:.1f} s | {v['peak_rss_mib']:.1f} MiB |" for k, v in st.items()]
    path = ROOT / "docs/results/discrepancy.md"
    write_atomic(path, "\n".join(md) + "\n")
    print(f"wrote {path}: {len(rows)} methods, {len(WORLDS)} worlds, {len(TESTS)} towns")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=ROOT / "out/dataset")
    ap.add_argument("--out", type=Path, default=ROOT / "out/discrepancy")
    ap.add_argument("--rerank", type=int, default=100)
    ap.add_argument("--stage", choices=["data", "eval", "report"])
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    claim_out(a.out, TOWNS.MODEL)
    st = Stages(a.out)
    for name, stage in [("data", lambda: data(a, st)), ("eval", lambda: evaluate(a, st)), ("report", lambda: report(a))]:
        if a.stage in (None, name):
            stage()


if __name__ == "__main__":
    main()
