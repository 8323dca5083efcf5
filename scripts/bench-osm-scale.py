#!/usr/bin/env python3
"""Benchmark reading a region of a large OSM file (issue 30): `opal-build tiles --mosaic` of
Vaduz's 1 km square against `osmium extract -b` of the same box (the region and the 200 m the
reader keeps around it), from the same file, at 1x, 100x and 1000x the 2013 Liechtenstein
extract (renumbered, shifted copies written by `opal-build replicate`; copy 0 holds the region).

For each file and tool it runs RUNS times back to back (alternating the tools) and reports the
wall time (best, median) and the peak resident memory (largest), then the ratios the issue
accepts: opal's peak memory against its own at 1x (at most 1.5x), and its time against
osmium's on the same file (at most 1.2x). osmium-tool is installed with apt-get when absent.
The table goes to stdout and to docs/results/osm-scale.md.

Usage: scripts/bench-osm-scale.py [RUNS]   (default 5; PROFILE=ci uses target/ci, default release;
       the copies are kept in out/osm-scale and reused)
"""
import math
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import ROOT, write_atomic

SHARED = ROOT.parent / "shared" / "data"
SOURCE = SHARED / "real/osm/other/liechtenstein-2013-08-03.osm.pbf"
PROFILE = os.environ.get("PROFILE", "release")
EXE = ROOT / "target" / PROFILE / "opal-build"
OUT = ROOT / "out/osm-scale"
COPIES = [1, 100, 1000]
ORIGIN = (47.1365, 9.5215)
HALF_M, MARGIN_M = 500.0, 200.0  # the region's half side; the reader's margin (READ_MARGIN_M)
RUN_BYTES = 5  # a run of `region::Runs` for one region: a 4-byte id offset and a 1-byte code


def box() -> str:
    """The region and its margin in degrees, as osmium's LEFT,BOTTOM,RIGHT,TOP."""
    lat, lon = ORIGIN
    d = HALF_M + MARGIN_M
    dlat, dlon = d / 111_132.0, d / (111_320.0 * math.cos(math.radians(lat)))
    return f"{lon - dlon:.6f},{lat - dlat:.6f},{lon + dlon:.6f},{lat + dlat:.6f}"


def timed(cmd: list) -> tuple:
    """Wall seconds and peak RSS (MiB) of one fresh process."""
    t = time.perf_counter()
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"{' '.join(map(str, cmd))}: exit status {os.waitstatus_to_exitcode(status)}")
    return wall, usage.ru_maxrss / 1024


def code_runs() -> tuple:
    """Nodes of the real extract and the runs of equal outcodes against the box that their ids
    make (what `region::Runs` keeps: the one part of a read that grows with the file)."""
    opl = subprocess.run(["osmium", "cat", "-t", "node", "-f", "opl", SOURCE, "-o", "-"],
                         check=True, capture_output=True, text=True).stdout
    left, bottom, right, top = map(float, box().split(","))
    nodes, runs, last = 0, 0, None
    for line in opl.splitlines():
        f = {t[0]: t[1:] for t in line.split()}
        lon, lat = float(f["x"]), float(f["y"])
        code = (lon < left, lon > right, lat < bottom, lat > top)
        nodes += 1
        runs += code != last
        last = code
    return nodes, runs


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    if shutil.which("osmium") is None:
        subprocess.run(["apt-get", "install", "-y", "-q", "osmium-tool"], check=True)
    if PROFILE == "release":
        subprocess.run(["cargo", "build", "--release", "--locked", "--quiet"], cwd=ROOT, check=True)
    OUT.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in COPIES:
        f = OUT / f"liechtenstein-x{n}.osm.pbf"
        if not f.exists():
            subprocess.run([EXE, "replicate", SOURCE, "--copies", str(n), "--out", f], check=True)
        opal = [EXE, "tiles", "--osm", f, "--origin", f"{ORIGIN[0]},{ORIGIN[1]}",
                f"--bbox=-{HALF_M:.0f},-{HALF_M:.0f},{HALF_M:.0f},{HALF_M:.0f}", "--mosaic", OUT / "mosaic.png"]
        osmium = ["osmium", "extract", "-b", box(), f, "-o", OUT / "extract.osm.pbf", "--overwrite"]
        got = {"opal": [], "osmium": []}
        for _ in range(runs):
            got["opal"].append(timed(opal))
            got["osmium"].append(timed(osmium))
        size = f.stat().st_size / 1e6
        for tool, xs in got.items():
            walls = [w for w, _ in xs]
            rows.append((n, size, tool, min(walls), statistics.median(walls), max(r for _, r in xs)))
    base_rss = next(r[5] for r in rows if r[0] == 1 and r[2] == "opal")
    lines = ["# Reading a region of a large OSM file", "",
             f"Produced by `scripts/bench-osm-scale.py {runs}` ({PROFILE} build, {os.cpu_count()} cores): "
             "`opal-build tiles --mosaic` of Vaduz's 1 km square (read, render, PNG) against `osmium extract -b` "
             f"of the same box with the reader's 200 m margin ({box()}), from the same file; {runs} runs each, "
             "back to back.", "",
             "| file | size | tool | best | median | peak RSS | RSS / opal at 1x | time / osmium (median) |",
             "|---|---:|---|---:|---:|---:|---:|---:|"]
    for n, size, tool, best, med, rss in rows:
        other = next(r for r in rows if r[0] == n and r[2] == "osmium")
        ratio = f"{med / other[4]:.2f}" if tool == "opal" else ""
        rel = f"{rss / base_rss:.2f}" if tool == "opal" else ""
        lines.append(f"| {n}x | {size:.1f} MB | {tool} | {best:.2f} s | {med:.2f} s | {rss:.0f} MiB | {rel} | {ratio} |")
    # what a user can expect: time grows with the file (the whole file is decoded once), memory
    # with the region; from the largest file's median, per GB
    n, size, _, _, med, rss = max((r for r in rows if r[2] == "opal"), key=lambda r: r[1])
    per_gb = med / (size / 1e3)
    nodes, runs_ = code_runs()
    per_mb = nodes / (SOURCE.stat().st_size / 1e6)  # nodes per MB of PBF
    extra = lambda gb: gb * 1e3 * per_mb * runs_ / nodes * RUN_BYTES / 2**20
    lines += ["", f"Reading time grows with the file: {per_gb:.0f} s per GB here (the {n}x file's median). A state's "
              f"extract of 0.6 GB: about {0.6 * per_gb:.0f} s; a country's of 4 GB: about {4 * per_gb / 60:.1f} min.",
              "", f"Memory: {rss:.0f} MiB for a 1 km region of the {n}x file. The copies keep the extract's id order, "
              "so their nodes' outcodes change only within copy 0 and between copies, and the runs of equal codes "
              "by id (`region::Runs`, the one part of a read that grows with the file) stay few. A real extract's "
              f"do not: in the 2013 Liechtenstein extract the code for this box changes every {nodes / runs_:.0f} "
              f"node ids ({runs_} runs of {nodes} nodes). At {RUN_BYTES} bytes a run and that extract's "
              f"{per_mb / 1e3:.0f} k nodes per MB, a state's 0.6 GB extract adds about {extra(0.6):.0f} MiB to the "
              f"peak and a country's 4 GB about {extra(4):.0f} MiB (estimates from that density, not measured)."]
    text = "\n".join(lines) + "\n"
    print(text)
    path = ROOT / "docs/results/osm-scale.md"
    write_atomic(path, text)


if __name__ == "__main__":
    main()
