#!/usr/bin/env python3
"""Benchmark `opal-build tiles` (release build).

1. In-process (`cargo bench --bench tiles`, scripts/bench/tiles.rs): read + render of the two
   golden regions, and 1000 random crops (the reference: 0.28-0.41 s for 1000 `query` calls).
2. The command on the two golden regions; for each input it runs the command RUNS times and reports
  - read + render: the library's own timing of reading the OSM file and rendering every tile
    (what the reference's `TileManager.from_bbox` does, 2.6-2.7 s for Vaduz and 0.71-0.76 s for
    Kotka on this machine), min and median;
  - whole command: wall time of the fresh process, from its start to its exit (reading, rendering,
    encoding and writing the mosaic PNG), min and median, against the issue's target of 50x the
    reference's median from_bbox (55 ms for Vaduz);
  - peak memory: the largest maximum resident set size of the runs.

3. A road database the size of KITTI 00's (~8800 tiles: Vaduz, 50 m inset) from the PBF to Parquet:
   wall time, peak memory, size on disk.

Usage: scripts/bench-tiles.py [RUNS]    (default 10; needs ../shared/data beside the checkout)
"""
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import ROOT

SHARED = ROOT.parent / "shared" / "data"
CASES = [
    # name, input, origin, bbox, reference from_bbox seconds (min, median)
    ("vaduz (whole-country Liechtenstein PBF, 100 tiles)", "real/osm/other/liechtenstein-2013-08-03.osm.pbf",
     "47.1365,9.5215", "-500,-500,500,500", (2.575, 2.743)),
    ("kotka (48 tiles)", "real/osm/other/pyrosm_test_kotka.osm.pbf", "60.53,26.955", "-400,-300,400,300", (0.714, 0.763)),
]


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    subprocess.run(["cargo", "bench", "--locked", "--quiet", "--bench", "tiles"], cwd=ROOT, check=True)
    subprocess.run(["cargo", "build", "--release", "--locked", "--quiet"], cwd=ROOT, check=True)
    exe = ROOT / "target" / "release" / "opal-build"
    with tempfile.TemporaryDirectory() as tmp:
        for name, src, origin, bbox, ref in CASES:
            inner, wall, rss = [], [], []
            for _ in range(runs):
                cmd = [str(exe), "tiles", "--osm", str(SHARED / src), "--origin", origin, f"--bbox={bbox}",
                       "--mosaic", f"{tmp}/mosaic.png"]
                t = time.perf_counter()
                child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
                stdout = child.stdout.read()
                _, status, usage = os.wait4(child.pid, 0)  # this child's own peak RSS
                wall.append(time.perf_counter() - t)
                child.returncode = os.waitstatus_to_exitcode(status)
                if child.returncode != 0:
                    sys.exit(f"{' '.join(cmd)}: exit status {child.returncode}")
                m = re.search(r"read ([\d.]+) s, render ([\d.]+) s", stdout)
                inner.append(float(m.group(1)) + float(m.group(2)))
                rss.append(usage.ru_maxrss)
            lo, med = min(inner), statistics.median(inner)
            target = ref[1] / 50
            print(f"{name}: read+render min {lo * 1e3:.1f} ms, median {med * 1e3:.1f} ms "
                  f"({ref[0] / lo:.0f}x / {ref[1] / med:.0f}x faster than the reference's {ref[0]:.2f} / {ref[1]:.2f} s); "
                  f"whole command min {min(wall) * 1e3:.1f} ms, median {statistics.median(wall) * 1e3:.1f} ms "
                  f"(50x the reference's median: {target * 1e3:.0f} ms); peak RSS {max(rss) / 1024:.1f} MiB")
        wall, rss = [], []
        for _ in range(max(3, runs // 2)):
            cmd = ["/usr/bin/time", "-f", "TIME %e %M", str(exe), "tiles", "--osm",
                   str(SHARED / "real/osm/other/liechtenstein-2013-08-03.osm.pbf"), "--origin", "47.1365,9.5215",
                   "--bbox=-500,-500,500,500", "--db-inset", "50", "--out", f"{tmp}/db", "--mode", "db"]
            p = subprocess.run(cmd, capture_output=True, text=True, check=True)
            t = re.search(r"TIME ([\d.]+) (\d+)", p.stderr)
            wall.append(float(t.group(1)))
            rss.append(int(t.group(2)))
        tiles = int(re.search(r"wrote (\d+) db tiles", p.stdout).group(1))
        size = sum(f.stat().st_size for f in Path(f"{tmp}/db").glob("tiles*.parquet"))
        print(f"road database, {tiles} tiles, PBF to Parquet: min {min(wall):.2f} s, median {statistics.median(wall):.2f} s; "
              f"peak RSS {max(rss) / 1024:.0f} MiB; tiles on disk {size / 1e6:.1f} MB ({size / tiles:.0f} B per tile, "
              f"raw raster 120000 B)")


if __name__ == "__main__":
    main()
