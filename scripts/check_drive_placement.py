#!/usr/bin/env python3
"""Where drives lie against their road databases: for every pose, the distance to its nearest
database tile (the tiles lie every metre along the OSM centre lines), as its median and its
shares within 1 m and 2 m, which bound recall at 1 and 2 m.

  1. the real drives: KITTI 00 and 07 (the reference's trajectories against its road databases,
     ../shared/data/opal-reference);
  2. the lateral offset that gives KITTI 00's distances in an idealised model: a normal offset
     right of the centre line (mean, standard deviation) with the pose uniform between two tiles
     along the line, fitted by Monte Carlo on a grid (scripts/calibrate_lateral.py calibrates
     `opal-build simulate`'s defaults with the simulator's own roads and database in the loop);
  3. simulated drives: each ROOT/sequences/SS/kitti_SS.csv against its database DB_DIR.

Usage: .venv/bin/python scripts/check_drive_placement.py [TRAJECTORY.csv DB_DIR ...]
       (default: the two drives of scripts/experiment-baselines.py; needs the project's .venv)
"""
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from common import ROOT

REFERENCE = ROOT.parent / "shared/data/opal-reference"
EXPERIMENT = ROOT / "out/experiment-baselines"
# mean Earth radius (m): lat/lon to local metres, far below a centimetre over a few km
EARTH_RADIUS_M = 6371008.8


def csv_latlon(path: Path) -> np.ndarray:
    rows = list(csv.DictReader(open(path)))
    return np.array([[float(r["lat_deg"]), float(r["lon_deg"])] for r in rows])


def db_latlon(db: Path) -> np.ndarray:
    manifest = json.loads((db / "manifest.json").read_text())
    parts = [pq.read_table(db / f["name"], columns=["lat", "lon"]) for f in manifest["files"]]
    return np.concatenate([np.stack([t.column("lat").to_numpy(), t.column("lon").to_numpy()], 1) for t in parts])


def nearest(poses: np.ndarray, tiles: np.ndarray) -> np.ndarray:
    """Distance (m) from every pose to its nearest tile, both lat/lon."""
    lat0, lon0 = poses[:, 0].mean(), poses[:, 1].mean()

    def metres(x):
        return np.stack([np.radians(x[:, 1] - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0)),
                         np.radians(x[:, 0] - lat0) * EARTH_RADIUS_M], 1)
    p, t = metres(poses), metres(tiles)
    out = np.empty(len(p))
    for i in range(0, len(p), 256):
        out[i:i + 256] = np.sqrt(((p[i:i + 256, None, :] - t[None, :, :]) ** 2).sum(-1).min(1))
    return out


def shares(d: np.ndarray) -> dict:
    return {"poses": len(d), "median_m": float(np.median(d)), "within_1m": float((d <= 1).mean()),
            "within_2m": float((d <= 2).mean())}


def line(name: str, s: dict) -> str:
    return (f"{name}: {s['poses']} poses, median {s['median_m']:.2f} m, {s['within_1m']:.3f} within 1 m, "
            f"{s['within_2m']:.3f} within 2 m")


def fit(target: dict) -> tuple:
    """The (mean, sd) of a normal lateral offset, on a 5 cm grid, whose distances (with the
    along-track part uniform in [0, 0.5] m) come nearest the target's shares and median."""
    rng = np.random.default_rng(0)
    n = 200_000
    along, z = rng.uniform(0, 0.5, n), rng.standard_normal(n)
    best = None
    for mean in np.arange(0.0, 2.0, 0.05):
        for sd in np.arange(0.05, 1.5, 0.05):
            d = np.hypot(mean + sd * z, along)
            s = shares(d)
            err = ((s["within_1m"] - target["within_1m"]) ** 2 + (s["within_2m"] - target["within_2m"]) ** 2
                   + ((s["median_m"] - target["median_m"]) / 2) ** 2)
            if best is None or err < best[0]:
                best = (err, round(mean, 2), round(sd, 2), s)
    return best[1:]


def main():
    real = {}
    for seq in ("00", "07"):
        d = nearest(csv_latlon(REFERENCE / f"kitti_trajectories/kitti_{seq}.csv"),
                    csv_latlon(REFERENCE / f"osm_databases/kitti_{seq}_db.csv"))
        real[seq] = shares(d)
        print(line(f"KITTI {seq}", real[seq]))
    mean, sd, s = fit(real["00"])
    print(line(f"fitted to KITTI 00: mean {mean} m right, sd {sd} m", s))
    args = sys.argv[1:]
    if not args:
        args = [str(EXPERIMENT / "sim-vaduz/sequences/10/kitti_10.csv"), str(EXPERIMENT / "tiles/vaduz_roads"),
                str(EXPERIMENT / "sim-karlsruhe/sequences/00/kitti_00.csv"), str(EXPERIMENT / "tiles/karlsruhe_roads")]
    for traj, db in zip(args[::2], args[1::2]):
        print(line(f"{traj} against {Path(db).name}", shares(nearest(csv_latlon(Path(traj)), db_latlon(Path(db))))))


if __name__ == "__main__":
    main()
