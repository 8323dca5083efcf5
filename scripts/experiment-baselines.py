#!/usr/bin/env python3
"""Every form of the hand-crafted baselines side by side (issue 27): Building¹ and Building² as
their authors define them, this project's exhaustive building-rms, each with the map side cast
from the footprints (vector) and from the raster, and Scan Context published and binary, on the
Vaduz test drive of scripts/experiment-sim.py (the same simulation: seed 11, a scan every 1 m), the
same drive without map-world discrepancy (issue 28), and on the demo's simulated Karlsruhe drive
(make demo's), with the time per scan.

Stages (each skipped when its output is complete, so a rerun resumes where it stopped):
  data    the simulated drives, their road databases and shard sets
  eval    every method and map form on every drive
  report  docs/results/baselines.md, with the per-bin agreement of each drive's scans with
          its map (scripts/check-building-bins)

Every stage's wall time and peak memory go to OUT/stages.json; every number of the report comes
from the files this script writes.

Usage: scripts/experiment-baselines.py [--out DIR] [--stage data|eval|report]
       (default out/experiment-baselines, every stage in turn; needs ../shared/data and a
       `make build`)
"""
import argparse
import json
import subprocess
from pathlib import Path

from common import BUILD, ROOT, TRAIN, Stages, write_atomic

SENSOR = ROOT / "samples/sensors/kitti_hdl64e_s2.csv"
LIECHTENSTEIN = ROOT.parent / "shared/data/real/osm/other/liechtenstein-2013-08-03.osm.pbf"
KARLSRUHE = ROOT / "samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf"

# (name, what, OSM file, origin, bbox, sequence, simulate's drive flags, the road database's
# flags beyond --osm/--origin/--bbox/--out)
DRIVES = [
    ("vaduz", "the Vaduz test drive of scripts/experiment-sim.py (1000 m, a scan every 1 m)", LIECHTENSTEIN,
     "47.1365,9.5215", "-500,-500,500,500", "10", ["--drive", 1000, "--step", 1, "--seed", 11],
     ["--db-inset", 50]),
    ("vaduz-exact", "the same Vaduz drive in a world without map-world discrepancy (--no-discrepancy)", LIECHTENSTEIN,
     "47.1365,9.5215", "-500,-500,500,500", "10", ["--drive", 1000, "--step", 1, "--seed", 11, "--no-discrepancy"],
     ["--db-inset", 50]),
    ("karlsruhe", "the demo's drive through central Karlsruhe (make demo: 100 m)", KARLSRUHE,
     "49.0113,8.4231", "-400,-400,400,400", "00", ["--drive", 100],
     ["--db-inset", 50, "--around", "TRAJECTORY", "--margin", 100]),
]
# (method, map side, what): the map side only matters to the Building methods
RUNS = [("building1", "vector", "Building¹: the key alone"), ("building2", "vector", "Building²: key, then shift"),
        ("building-rms", "vector", "building-rms: every tile, RMS shift"),
        ("building1", "raster", "Building¹"), ("building2", "raster", "Building²"),
        ("building-rms", "raster", "building-rms"),
        ("scan-context", "-", "Scan Context, published"), ("scan-context-binary", "-", "Scan Context, binary")]


def run_name(method: str, side: str) -> str:
    return method if side in ("vector", "-") else f"{method}-{side}"


def data(out: Path, st: Stages):
    for name, _, osm, origin, bbox, seq, drive, db_flags in DRIVES:
        sim = out / f"sim-{name}"
        done = sim / f"sequences/{seq}/simulation.json"
        traj = sim / f"sequences/{seq}/kitti_{seq}.csv"
        if not (done.exists() and json.loads(done.read_text()).get("complete")):
            st.run(f"simulate {name}", [BUILD, "simulate", "--osm", osm, "--origin", origin, f"--bbox={bbox}", "--out", sim,
                                        "--seq", seq, *drive, "--sensor", SENSOR], out / f"logs/simulate-{name}.txt")
        db = out / f"tiles/{name}_roads"
        if not (db / "manifest.json").exists():
            flags = [traj if f == "TRAJECTORY" else f for f in db_flags]
            st.run(f"road database {name}", [BUILD, "tiles", "--osm", osm, "--origin", origin, f"--bbox={bbox}", "--mode", "db",
                                             *flags, "--out", db], out / f"logs/tiles-{name}.txt")
        shards = out / f"shards-{name}"
        if not (shards / "complete").exists():
            st.run(f"shards {name}", [BUILD, "shards", "--tiles", db, "--scans", sim, "--sequences", seq, "--trajectory", traj,
                                      "--out", shards], out / f"logs/shards-{name}.txt")
            (shards / "complete").write_text("")


def evaluate(out: Path, st: Stages):
    for name, _, _, _, _, seq, _, _ in DRIVES:
        for method, side, _ in RUNS:
            d = out / f"eval/{name}/{run_name(method, side)}"
            if (d / "metrics.json").exists():
                continue
            cmd = [TRAIN, "eval", "--method", method, "--shards", out / f"shards-{name}", "--set", f"eval-{seq}-{name}_roads",
                   "--out", d, "-q"]
            if side != "-":
                cmd += ["--building-map", side]
            st.run(f"eval {run_name(method, side)} on {name}", cmd, out / f"logs/eval-{name}-{run_name(method, side)}.txt")


def report(out: Path):
    md = ["# The hand-crafted baselines, every form", "",
          "Produced by `scripts/experiment-baselines.py` (regenerate with `scripts/experiment-baselines.py --out DIR` on a "
          "`make build`; resumable). Building¹ and Building² are Cho et al.'s (RA-L 2022) as the authors define them; "
          "building-rms is this project's exhaustive variant; the map side of the Building descriptor is cast from the "
          "footprint polygons at each tile's position (vector, the default) or taken from the tile's raster (raster). "
          "Scan Context is Kim and Kim's (IROS 2018) published form and this project's binary variant. Definitions: "
          "README, section `opal-train`, Baselines. Every drive uses `opal-build simulate`'s defaults (distractors and "
          "map-world discrepancy on) except where it says otherwise.",
          "",
          "`sim-liechtenstein.md` (commit 6118f67) predates these definitions: its Building¹ is this page's building-rms "
          "with the raster map side (bins then ran from -180°, not centred on whole degrees), and its Building² took a key "
          "of shares with an empty-bin term, squared Euclidean, before the RMS shift search.",
          ""]
    for name, what, _, _, _, _, _, _ in DRIVES:
        metrics = {run_name(m, s): json.loads((out / f"eval/{name}/{run_name(m, s)}/metrics.json").read_text())
                   for m, s, _ in RUNS}
        first = next(iter(metrics.values()))
        md += [f"## {what}", "",
               f"{first['queries']} queries, {first['database']} road-database tiles (top-1 % = top-{first['k']['top1pct']}). "
               "Time per scan: the evaluation's wall time (reading the shards, describing the database and the scans, "
               "ranking) over the queries, this 2-core machine.", "",
               "| method | map side | top-1 @1 m | @5 m | @10 m | top-5 @5 m | top-1 % @5 m | unmatched | ms per scan |",
               "|---|---|---|---|---|---|---|---|---|"]
        for method, side, label in RUNS:
            m = metrics[run_name(method, side)]
            r = m["recall"]
            md.append(f"| {label} | {side} | {r['top1']['1m']:.3f} | {r['top1']['5m']:.3f} | {r['top1']['10m']:.3f} | "
                      f"{r['top5']['5m']:.3f} | {r['top1pct']['5m']:.3f} | {m['unmatched_queries']} | "
                      f"{1e3 * m['seconds'] / m['queries']:.1f} |")
        u = first["upper_bound"]
        md += [f"| ceiling | | {u['1m']:.3f} | {u['5m']:.3f} | {u['10m']:.3f} | | | | |", ""]
    md += ["## Scans against their map, bin by bin", "",
           "Each scan at its true pose: its Building descriptor, turned by the pose's heading, against the building rays "
           "cast from the footprints at the pose (`scripts/check-building-bins`; real KITTI 07, as issue 28 quotes it: "
           "65 % of bins with a building on both sides, median difference 0.56 m, 73 % within 1 m, 12 % on the map only, "
           "1 % in the scan only).", ""]
    for name, what, osm, origin, bbox, seq, _, _ in DRIVES:
        line = subprocess.run([ROOT / "scripts/check-building-bins", osm, origin, bbox, out / f"sim-{name}", seq],
                              check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
        md.append(f"- {what}: {line}")
    md.append("")
    stages = json.loads((out / "stages.json").read_text())
    md += ["## Time and peak memory per stage", "", "| stage | wall time | peak RSS |", "|---|---|---|"]
    md += [f"| {k} | {v['seconds']} s | {v['peak_rss_mib']} MiB |" for k, v in stages.items()]
    path = ROOT / "docs/results/baselines.md"
    write_atomic(path, "\n".join(md) + "\n")
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "out/experiment-baselines")
    ap.add_argument("--stage", choices=["data", "eval", "report"])
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    st = Stages(a.out)
    if a.stage in (None, "data"):
        data(a.out, st)
    if a.stage in (None, "eval"):
        evaluate(a.out, st)
    if a.stage in (None, "report"):
        report(a.out)


if __name__ == "__main__":
    main()
