#!/usr/bin/env python3
"""How the simulated world differs from its map, held against real LiDAR (issue 28). Real KITTI
07's figures (as issue 28 quotes them: labelled building points against the OSM footprints
ray-cast from the true positions) need the OSM buildings along KITTI 07, which this repository
does not have (the `ira_kitti_XX` extracts are roads only). The stand-ins are simulated drives
through places with buildings: the Karlsruhe centre around KITTI raw drive 0005 (the one
Karlsruhe extract with buildings: the same city and mappers), and Triesen, the dataset's town
whose map is as built-up along its drive as KITTI 07's (the share of bins with a map building,
77 % there; chosen from docs/results/dataset.md by that share alone). Each drive with `opal-build simulate`'s
defaults, with the map-world discrepancy off (--no-discrepancy) and with every distractor off
(--no-distractors); for each, the per-bin agreement of the scans' building points with the
footprints at the true poses (`opal-build agreement`) beside the real figures.

Stages (each skipped when its output is complete, so a rerun resumes where it stopped):
  data    the simulations
  report  the agreement of each; docs/results/world-vs-kitti07.md

Usage: scripts/check-world.py [--out DIR] [--stage data|report] [-- SIMULATE FLAGS...]
       (default out/check-world; flags after -- go to every simulation, e.g. to try other
       discrepancy settings in another --out; needs a `make build`)
"""
import argparse
import json
from pathlib import Path

from common import BUILD, ROOT, Stages, write_atomic

SENSOR = ROOT / "samples/sensors/kitti_hdl64e_s2.csv"
SEQ = "07"
LI = ROOT.parent / "shared/data/real/osm/other/liechtenstein-2013-08-03.osm.pbf"
# (name, what, OSM file, origin, bbox, drive flags with the seed)
PLACES = [
    ("karlsruhe", "the Karlsruhe centre around KITTI raw drive 0005 (1500 m, a scan every 5 m, seed 7)",
     ROOT / "samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf", "49.0113,8.4231", "-400,-400,400,400",
     ["--drive", 1500, "--step", 5, "--seed", 7]),
    ("triesen", "Triesen, the drive of scripts/build-dataset.py (800 m, a scan every 4 m, seed 102): of the dataset's "
     "towns, the one whose map is as built-up along its drive as KITTI 07's (docs/results/dataset.md)", LI,
     "47.1060,9.5270", "-400,-400,400,400", ["--drive", 800, "--step", 4, "--seed", 102]),
]
# real KITTI 07, as issue 28 quotes it (labelled building points against the footprints ray-cast
# from the true positions): shares of all bins, median difference and share within 1 m of the
# bins with both
REAL = {"both": 0.65, "median_m": 0.56, "within_1m": 0.73, "map_only": 0.12, "scan_only": 0.01}
# the acceptance of issue 28: shares within 5 points, the median within 0.2 m
TOLERANCE = {"both": 0.05, "median_m": 0.2, "within_1m": 0.05, "map_only": 0.05, "scan_only": 0.05}
WORLDS = [("default", [], "`simulate`'s defaults"),
          ("no-discrepancy", ["--no-discrepancy"], "discrepancy off (`--no-discrepancy`)"),
          ("no-distractors", ["--no-distractors"], "world = map (`--no-distractors`)")]
COLS = [("both", "both sides", True), ("median_m", "median difference", False),
        ("within_1m", "within 1 m", True), ("map_only", "map only", True), ("scan_only", "scan only", True)]


def data(out: Path, st: Stages, extra: list):
    for place, _, osm, origin, bbox, drive in PLACES:
        for name, flags, _ in WORLDS:
            sim = out / f"sim-{place}-{name}"
            done = sim / f"sequences/{SEQ}/simulation.json"
            if done.exists() and json.loads(done.read_text()).get("complete"):
                continue
            st.run(f"simulate {place} {name}", [BUILD, "simulate", "--osm", osm, "--origin", origin, f"--bbox={bbox}",
                                                "--out", sim, "--seq", SEQ, *drive, "--sensor", SENSOR,
                                                *extra, *flags], out / f"logs/simulate-{place}-{name}.txt")


def fmt(v, pct):
    return f"{100 * v:.1f} %" if pct else f"{v:.2f} m"


def place_report(out: Path, st: Stages, place, what, osm, origin, bbox) -> list:
    rows = {}
    for name, _, _ in WORLDS:
        js = out / f"agreement-{place}-{name}.json"
        if not js.exists():
            st.run(f"agreement {place} {name}", [BUILD, "agreement", "--osm", osm, "--origin", origin, f"--bbox={bbox}",
                                                 "--scans", out / f"sim-{place}-{name}", "--seq", SEQ, "--json", js],
                   out / f"logs/agreement-{place}-{name}.txt")
        rows[name] = json.loads(js.read_text())
    md = [f"## {what}", "", "| world | scans | " + " | ".join(c[1] for c in COLS) + " |",
          "|---|---:|" + "---:|" * len(COLS),
          "| real KITTI 07 | — | " + " | ".join(fmt(REAL[k], p) for k, _, p in COLS) + " |"]
    for name, _, what_world in WORLDS:
        r = rows[name]
        md.append(f"| {what_world} | {r['scans']} | " + " | ".join(fmt(r[k], p) for k, _, p in COLS) + " |")
    d = rows["default"]
    ok = {k: abs(d[k] - REAL[k]) <= TOLERANCE[k] for k in REAL}
    diff = lambda k, p: f"{100 * (d[k] - REAL[k]):+.1f} points" if p else f"{d[k] - REAL[k]:+.2f} m"
    seen = lambda r: r["both"] / (r["both"] + r["map_only"])
    built = rows["no-distractors"]
    md += ["", f"Bins with a map building along the drive (world = map): {100 * (built['both'] + built['map_only']):.1f} % "
           f"(real KITTI 07: {100 * (REAL['both'] + REAL['map_only']):.0f} %). The defaults against the real figures: "
           + ", ".join(f"{label} {'within' if ok[k] else 'OUTSIDE'} tolerance ({diff(k, p)})" for k, label, p in COLS)
           + f". Of the bins with a map building, the scan shows one in {100 * seen(REAL):.1f} % on real KITTI 07 and in "
           f"{100 * seen(d):.1f} % with the defaults.", ""]
    return md


def report(out: Path, st: Stages, extra: list):
    md = ["# The simulated world against real LiDAR, bin by bin", "",
          "Produced by `scripts/check-world.py` (resumable; `--out DIR`). Real KITTI 07 as issue 28 quotes it; this "
          "repository lacks the OSM buildings along KITTI 07, so the simulated side is a drive through places that have "
          "them" + (f" (simulate flags {' '.join(map(str, extra))})" if extra else "") + ". Per scan at its "
          "true pose: its Building descriptor (1° wedges of the building points, turned by the heading) against the "
          "building rays cast from the footprints (360 bins of 1°, 50 m); shares of all bins, the median difference and "
          "share within 1 m of the bins with a building on both sides. The acceptance wants the defaults within 5 points "
          "(shares) and 0.2 m (median). The share with both depends on how built-up the place is as much as on the "
          "simulation; the second place is chosen for a map as built-up along its drive as KITTI 07's.", ""]
    for place, what, osm, origin, bbox, _ in PLACES:
        md += place_report(out, st, place, what, osm, origin, bbox)
    stages = json.loads((out / "stages.json").read_text())
    md += ["## Time and peak memory per stage", "", "| stage | wall time | peak RSS |", "|---|---|---|"]
    md += [f"| {k} | {v['seconds']} s | {v['peak_rss_mib']} MiB |" for k, v in stages.items()]
    path = ROOT / "docs/results/world-vs-kitti07.md"
    write_atomic(path, "\n".join(md) + "\n")
    print("\n".join(l for l in md if l.startswith("|") and "stage" not in l or l.startswith("Bins")))
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "out/check-world")
    ap.add_argument("--stage", choices=["data", "report"])
    ap.add_argument("extra", nargs="*", help="flags for every simulation (after --)")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    st = Stages(a.out)
    if a.stage in (None, "data"):
        data(a.out, st, a.extra)
    if a.stage in (None, "report"):
        report(a.out, st, a.extra)


if __name__ == "__main__":
    main()
