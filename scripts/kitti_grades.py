#!/usr/bin/env python3
"""The grades real drives climb: for every KITTI odometry trajectory of the reference
(`../shared/data/opal-reference/kitti_trajectories`), the grade over each 20 m of the drive
(the OXTS altitude difference over the distance driven) and its root mean square, and the
median over the drives: the default of `opal-build simulate --terrain-grade` (issue 28).

Usage: scripts/kitti_grades.py [TRAJECTORY_DIR]
"""
import csv
import math
import statistics
import sys
from pathlib import Path

from common import ROOT

DEFAULT = ROOT.parent / "shared/data/opal-reference/kitti_trajectories"
BASE_M = 20.0


def grades(path: Path) -> list:
    rows = list(csv.DictReader(open(path)))
    lat0 = math.radians(float(rows[0]["lat_deg"]))
    pts = [(float(r["lat_deg"]) * 111_320.0, float(r["lon_deg"]) * 111_320.0 * math.cos(lat0), float(r["alt_m"]))
           for r in rows]
    out, driven, anchor, anchor_at = [], 0.0, pts[0], 0.0
    for prev, p in zip(pts, pts[1:]):
        driven += math.hypot(p[0] - prev[0], p[1] - prev[1])
        if driven - anchor_at >= BASE_M:
            out.append((p[2] - anchor[2]) / (driven - anchor_at))
            anchor, anchor_at = p, driven
    return out


def main():
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    rms = {}
    for path in sorted(folder.glob("kitti_*.csv")):
        g = grades(path)
        rms[path.stem] = math.sqrt(sum(v * v for v in g) / len(g))
        print(f"{path.stem}: {len(g)} stretches of {BASE_M:.0f} m, RMS grade {100 * rms[path.stem]:.2f} %")
    print(f"median RMS grade over {len(rms)} drives: {100 * statistics.median(rms.values()):.2f} %")


if __name__ == "__main__":
    main()
