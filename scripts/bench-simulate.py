#!/usr/bin/env python3
"""Benchmark `opal-build simulate` (release build, database-only: --no-default-features).

For each region, a seeded drive of DRIVE metres with a scan every metre, run RUNS times on both
cores and RUNS times on one (RAYON_NUM_THREADS=1), from the command's own summary line:
  - scans per second of the scan loop (ray casting, noise, labels, writing the two files);
  - rays per second (64 lasers x 2000 head angles a scan);
  - world building time (read OSM, map data, poses, the 3-D world and its grid);
  - points per scan, and peak memory (GNU time's maximum resident set size).
Best and median of the runs. Target (issue 12): 25 scans/s on 2 cores, world building < 1 s
for Vaduz.

Usage: scripts/bench-simulate.py [RUNS] [DRIVE]    (default 5 runs, 100 m; needs ../shared/data)
"""
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from common import ROOT

SHARED = ROOT.parent / "shared" / "data"
CASES = [
    ("karlsruhe (samples, 800 m x 800 m)", ROOT / "samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf",
     "49.0113,8.4231", "-400,-400,400,400"),
    ("vaduz (Liechtenstein PBF, 1 km x 1 km)", SHARED / "real/osm/other/liechtenstein-2013-08-03.osm.pbf",
     "47.1365,9.5215", "-500,-500,500,500"),
]
RAYS_PER_SCAN = 64 * 2000
SUMMARY = re.compile(r"wrote (\d+) frames .*?: (\d+) points .*? built in ([\d.]+) s; scans in ([\d.]+) s")


def run(exe, osm, origin, bbox, drive, threads, out):
    cmd = ["/usr/bin/time", "-f", "maxrss_kb=%M", str(exe), "simulate", "--osm", str(osm), "--origin", origin,
           f"--bbox={bbox}", "--out", str(out), "--seq", "00", "--drive", str(drive), "--seed", "1",
           "--sensor", str(ROOT / "samples/sensors/kitti_hdl64e_s2.csv")]
    env = {"RAYON_NUM_THREADS": str(threads), "PATH": "/usr/bin:/bin"}
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    m = SUMMARY.search(p.stdout)
    frames, points, world_s, scan_s = int(m[1]), int(m[2]), float(m[3]), float(m[4])
    rss = int(re.search(r"maxrss_kb=(\d+)", p.stderr)[1]) / 1024
    subprocess.run(["rm", "-rf", str(out)], check=True)
    return frames / scan_s, world_s, points / frames, rss


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    drive = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    subprocess.run(["cargo", "build", "--release", "--locked", "--quiet", "--no-default-features", "--bin",
                    "opal-build"], cwd=ROOT, check=True)
    exe = ROOT / "target" / "release" / "opal-build"
    with tempfile.TemporaryDirectory() as tmp:
        for name, osm, origin, bbox in CASES:
            print(f"== {name}: drive {drive} m, a scan per metre, {runs} runs each")
            for threads in (2, 1):
                rs = [run(exe, osm, origin, bbox, drive, threads, Path(tmp) / "sim") for _ in range(runs)]
                sps = [r[0] for r in rs]
                world = [r[1] for r in rs]
                print(f"  {threads} core(s): {max(sps):.1f} scans/s best, {statistics.median(sps):.1f} median "
                      f"({max(sps) * RAYS_PER_SCAN / 1e6:.2f} M rays/s best); world built in "
                      f"{min(world):.3f} s best, {statistics.median(world):.3f} s median; "
                      f"{rs[0][2]:.0f} points per scan; peak memory {max(r[3] for r in rs):.0f} MB")


if __name__ == "__main__":
    main()
