#!/usr/bin/env python3
"""Calibrate `opal-build simulate`'s lateral offset (--lateral-mean, --lateral-sd) to KITTI 00:
seeded drives through KITTI 00's own road network (samples/osm/ira_kitti_00.osm, the roads the
real drive took), each against the road database built around it, for a grid of means and
standard deviations; prints each drive's share of poses within 1 m and 2 m of a database tile
beside KITTI 00's (the reference's trajectory against its road database) and the pair nearest
it. The simulator's own sampling of the road database (a tile every metre, restarting at every
node) and its carriageway limits are in the loop, which a fit of a plain normal offset misses
(scripts/check_drive_placement.py prints that fit).

Usage: .venv/bin/python scripts/calibrate_lateral.py [--out DIR]  (needs a `make build`)
"""
import argparse
import itertools
import subprocess
from pathlib import Path

import check_drive_placement as placement

from common import BUILD, ROOT

OSM = ROOT / "samples/osm/ira_kitti_00.osm"
ORIGIN, BBOX = "48.9814,8.3961", "-900,-900,900,900"
MEANS = [0.7, 0.9, 1.1]
SDS = [0.6, 0.8, 1.0]


def drive(out: Path, mean: float, sd: float) -> dict:
    sim, db = out / f"sim-{mean}-{sd}", out / f"db-{mean}-{sd}"
    traj = sim / "sequences/00/kitti_00.csv"
    if not (db / "manifest.json").exists():
        subprocess.run([BUILD, "simulate", "--osm", OSM, "--origin", ORIGIN, f"--bbox={BBOX}", "--out", sim, "--seq", "00",
                        "--drive", "6000", "--step", "5", "--no-distractors", "--seed", "3", "--sensor",
                        ROOT / "samples/sensors/kitti_hdl64e_s2.csv", "--lateral-mean", str(mean), "--lateral-sd", str(sd),
                        ], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        subprocess.run([BUILD, "tiles", "--osm", OSM, "--origin", ORIGIN, f"--bbox={BBOX}", "--mode", "db", "--around", traj,
                        "--margin", "20", "--out", db], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return placement.shares(placement.nearest(placement.csv_latlon(traj), placement.db_latlon(db)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "out/calibrate-lateral")
    a = ap.parse_args()
    kitti = placement.shares(placement.nearest(
        placement.csv_latlon(placement.REFERENCE / "kitti_trajectories/kitti_00.csv"),
        placement.csv_latlon(placement.REFERENCE / "osm_databases/kitti_00_db.csv")))
    print(placement.line("KITTI 00", kitti))
    best = None
    for mean, sd in itertools.product(MEANS, SDS):
        s = drive(a.out, mean, sd)
        err = abs(s["within_1m"] - kitti["within_1m"]) + abs(s["within_2m"] - kitti["within_2m"])
        print(placement.line(f"mean {mean} m, sd {sd} m", s))
        if best is None or err < best[0]:
            best = (err, mean, sd)
    print(f"nearest KITTI 00: --lateral-mean {best[1]} --lateral-sd {best[2]}")


if __name__ == "__main__":
    main()
