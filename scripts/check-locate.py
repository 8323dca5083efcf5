#!/usr/bin/env python3
"""How much recall the compact index loses against exact search, on a real evaluation set (issue 17).

The simulated Liechtenstein experiment's test set (scripts/experiment-sim.py): its main model, the
Vaduz road database (8787 tiles) and the 1001 scans of the Vaduz drive with their trajectory.
  1. `opal-train index` of the road database (compact codes of the default 256 axes), and a copy
     of it re-coded with 64 axes (its descriptor parts kept, only the codes fitted anew);
  2. `opal-train locate` of every scan: exact search, then the compact codes with 100 (the
     default) and 25 candidates re-ranked, for each index;
  3. the recall tables side by side, against `opal-train eval`'s own figures for the same model
     and set (eval/opal/metrics.json), in docs/results/locate-vaduz.md.

Usage: scripts/check-locate.py [--experiment out/experiment-sim] [--out out/check-locate]
       (needs a finished scripts/experiment-sim.py and a `make build`; about 20 minutes here)
"""
import argparse
import json
import re
import shutil
import subprocess
import time
from pathlib import Path

from common import ROOT, TRAIN

ROWS = ["top-1", "top-5", "top-1 %"]


def run(args, log):
    t0 = time.time()
    with open(log, "w") as f:
        p = subprocess.run([str(a) for a in args], stdout=subprocess.PIPE, stderr=f, text=True)
    if p.returncode != 0:
        raise SystemExit(f"failed ({log}): {' '.join(map(str, args))}")
    return p.stdout, time.time() - t0


def table(stdout):
    """The recall rows of a printed recall table: {row: [@1, @5, @10]}."""
    out = {}
    for line in stdout.splitlines():
        for row in ROWS + ["ceiling"]:
            m = re.match(rf"^{re.escape(row)}\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)$", line.strip())
            if m:
                out[row] = [float(v) for v in m.groups()]
    if len(out) != 4:
        raise SystemExit(f"no recall table in:\n{stdout}")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", type=Path, default=ROOT / "out/experiment-sim")
    ap.add_argument("--out", type=Path, default=ROOT / "out/check-locate")
    a = ap.parse_args()
    exp, out = a.experiment, a.out
    out.mkdir(parents=True, exist_ok=True)
    model = exp / "runs/opal"
    db = exp / "tiles/vaduz_roads"
    scans = ["--scans", exp / "sim", "--sequences", "10", "--trajectory", exp / "sim/sequences/10/kitti_10.csv"]
    indexes = {256: out / "index-256", 64: out / "index-64"}
    for d in indexes.values():
        shutil.rmtree(d, ignore_errors=True)
    times = {}
    _, times["index 256"] = run([TRAIN, "index", "--model", model, "--tiles", db, "--out", indexes[256]],
                                out / "index-256.txt")
    shutil.copytree(indexes[256], indexes[64])
    _, times["index 64 (re-coded)"] = run([TRAIN, "index", "--model", model, "--tiles", db, "--out", indexes[64],
                                           "--compact-dims", "64"], out / "index-64.txt")
    results = {}
    runs = [("exact", indexes[256], ["--exact"])]
    for dims in (256, 64):
        for cand in (100, 25):
            runs.append((f"compact {dims} axes, {cand} candidates", indexes[dims], ["--candidates", str(cand)]))
    for name, index, extra in runs:
        slug = re.sub(r"[^a-z0-9]+", "-", name).strip("-")
        stdout, times[name] = run([TRAIN, "locate", "--index", index, "--model", model, *scans, *extra,
                                   "--out", out / f"{slug}.csv"], out / f"{slug}.txt")
        results[name] = table(stdout)
        log = (out / f"{slug}.txt").read_text()
        m = re.search(r"search ([\d.]+) s", log)
        results[name]["search_s"] = float(m.group(1)) if m else None
    metrics = json.loads((exp / "eval/opal/metrics.json").read_text())
    ev = {"top-1": metrics["recall"]["top1"], "top-5": metrics["recall"]["top5"], "top-1 %": metrics["recall"]["top1pct"]}
    index_json = json.loads((indexes[256] / "index.json").read_text())
    sizes = {f.name: f.stat().st_size for f in indexes[256].iterdir()}
    codes64 = (indexes[64] / "compact.parquet").stat().st_size
    lines = [
        "# Compact index against exact search: the Vaduz test set",
        "",
        "Written by `scripts/check-locate.py` (issue 17). Model: the main run of `scripts/experiment-sim.py`",
        f"(`{model.relative_to(ROOT) if model.is_relative_to(ROOT) else model}`, {index_json['model']['descriptor_dim']}-D descriptors);",
        f"database: the Vaduz road database ({index_json['tiles']} tiles); queries: the 1001 scans of the",
        "simulated Vaduz drive, located by `opal-train locate` straight from their `.bin` and `.label` files.",
        "",
        "| search | top-1 @5 m | top-5 @5 m | top-1 % @5 m | top-1 @10 m | lost at top-1 @5 m | search time (s, all scans) |",
        "|---|---|---|---|---|---|---|",
    ]
    base = results["exact"]["top-1"][1]
    ev_row = f"| `opal-train eval` (metrics.json) | {ev['top-1']['5m']:.3f} | {ev['top-5']['5m']:.3f} | {ev['top-1 %']['5m']:.3f} | {ev['top-1']['10m']:.3f} | | |"
    lines.append(ev_row)
    for name, r in results.items():
        lost = (base - r["top-1"][1]) * 100
        lines.append(f"| {name} | {r['top-1'][1]:.3f} | {r['top-5'][1]:.3f} | {r['top-1 %'][1]:.3f} | {r['top-1'][2]:.3f} | "
                     f"{lost:+.1f} points | {r['search_s']:.2f} |")
    # the printed table has 4 decimals
    agree = all(abs(results["exact"][row][t] - ev[row][m]) < 5e-5 for row in ROWS for t, m in enumerate(["1m", "5m", "10m"]))
    lines += [
        "",
        f"Exact search {'reproduces' if agree else 'DOES NOT reproduce'} `opal-train eval`'s recall on the same model and set.",
        "",
        f"Index files (256 axes): " + ", ".join(f"{n} {s / 1e6:.2f} MB" for n, s in sorted(sizes.items())) +
        f"; the 64-axis codes: {codes64 / 1e6:.2f} MB.",
        "",
        "Wall times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in times.items()) + ".",
        "",
    ]
    report = ROOT / "docs/results/locate-vaduz.md"
    report.write_text("\n".join(lines))
    (out / "results.json").write_text(json.dumps({"results": results, "eval": ev, "times": times}, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
