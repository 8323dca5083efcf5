#!/usr/bin/env python3
"""The simulated training dataset of issue 28, in one command: labelled drives through 23 towns
and city districts in 7 countries (dense centres, towns and villages; `samples/towns/README.md`
and `../shared/data/real/README.md` for the extracts), each with its training tile database (a
tile at every pose) and its road database (training draws its positives from it as the test
does, issue 29), one shard set of them
all, a picture of every town (its map, the drive, a scale bar) and of a few scans over their
tiles, and docs/results/dataset.md.

Every drive uses `opal-build simulate`'s defaults: drives placed as KITTI's are and a world that
differs from its map (README, opal-build simulate). The test towns are fixed before any training
(issue 29's protocol): Vaduz, the Karlsruhe centre and Kotka's three districts; nothing is trained
or chosen on them. Balzers and Aberdeen validate; the rest train.

Stages (each skipped when its output is complete, so a rerun resumes where it stopped):
  data     per town: the drive, its training tiles, the per-bin agreement of its scans with its
           map, its road database, its picture; then the
           shard set
  report   docs/results/dataset.md and its pictures in docs/results/dataset/

Every stage's wall time and peak memory go to OUT/stages.json and into the report.

Usage: scripts/build-dataset.py [--out DIR] [--stage data|report] [--only NAME ...]
       (default out/dataset; needs ../shared/data and a `make build`)
"""
import argparse
import json
import shutil
from pathlib import Path

from common import BUILD, ROOT, Stages, write_atomic

SENSOR = ROOT / "samples/sensors/kitti_hdl64e_s2.csv"
SHARED = ROOT.parent / "shared/data/real/osm"
TOWNS_DIR = ROOT / "samples/towns"
LI = SHARED / "other/liechtenstein-2013-08-03.osm.pbf"
KOTKA = SHARED / "other/pyrosm_test_kotka.osm.pbf"
KARLSRUHE = ROOT / "samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf"
BBOX = "-400,-400,400,400"
# a scan every 4 m: the report gives the shard set's and the scans' size on disk
DRIVE_M, STEP_M, SEED = 800, 4, 100
# the towns' squares (800 m a side around the origin) do not overlap. Eschen, Mauren, Ruggell and
# Triesenberg are left out: the 2013 Liechtenstein extract has no buildings there, and a world
# built from a map without buildings has none, unlike the real towns
TOWNS = [
    # (sequence, name, country, OSM file, origin, role)
    ("01", "schaan", "LI", LI, "47.1650,9.5100", "train"),
    ("02", "triesen", "LI", LI, "47.1060,9.5270", "train"),
    ("03", "bayreuth-north-d", "DE", TOWNS_DIR / "north-bayreuth.osm.pbf", "50.0054,11.5939", "train"),
    ("04", "bayreuth-north-e", "DE", TOWNS_DIR / "north-bayreuth.osm.pbf", "50.0269,11.5687", "train"),
    ("05", "balzers", "LI", LI, "47.0660,9.5030", "val"),
    ("06", "moscow-c", "RU", TOWNS_DIR / "moscow.osm.pbf", "55.8076,37.5882", "train"),
    ("07", "kotka-c", "FI", KOTKA, "60.5225,26.9500", "test"),
    ("08", "schellenberg", "LI", LI, "47.2310,9.5470", "train"),
    ("09", "planken", "LI", LI, "47.1850,9.5450", "train"),
    ("10", "vaduz", "LI", LI, "47.1365,9.5215", "test"),
    ("11", "karlsruhe-centre", "DE", KARLSRUHE, "49.0113,8.4231", "test"),
    ("12", "bayreuth-north-a", "DE", TOWNS_DIR / "north-bayreuth.osm.pbf", "49.9775,11.6005", "train"),
    ("13", "bayreuth-north-b", "DE", TOWNS_DIR / "north-bayreuth.osm.pbf", "50.0180,11.5027", "train"),
    ("14", "bayreuth-north-c", "DE", TOWNS_DIR / "north-bayreuth.osm.pbf", "49.9865,11.5062", "train"),
    ("15", "nuremberg-laufamholz", "DE", TOWNS_DIR / "Laufamholzstrasse.osm.pbf", "49.4655,11.1560", "train"),
    ("16", "monaco-condamine", "MC", TOWNS_DIR / "monaco.osm.pbf", "43.7343,7.4190", "train"),
    ("17", "monte-carlo", "MC", TOWNS_DIR / "monaco.osm.pbf", "43.7420,7.4260", "train"),
    ("18", "moscow-a", "RU", TOWNS_DIR / "moscow.osm.pbf", "55.8166,37.5882", "train"),
    ("19", "moscow-b", "RU", TOWNS_DIR / "moscow.osm.pbf", "55.8076,37.6122", "train"),
    ("20", "aberdeen", "GB", TOWNS_DIR / "map-sidewalk-no.osm.pbf", "57.1490,-2.0990", "val"),
    ("21", "campo-grande", "BR", TOWNS_DIR / "campo-grande.osm.pbf", "-20.4650,-54.5850", "train"),
    ("22", "kotka-a", "FI", KOTKA, "60.5300,26.9400", "test"),
    ("23", "kotka-b", "FI", KOTKA, "60.5300,26.9600", "test"),
]
# towns whose scans are drawn over their tiles (frame SCAN_FRAME)
SCAN_PICTURES = ["monaco-condamine", "schaan", "kotka-a"]
SCAN_FRAME = 100
# how built-up a drive is: the share of its bins (1°, 50 m) with a map building; a dense centre
# from DENSE, a village below VILLAGE (KITTI 07: 0.77)
DENSE, VILLAGE = 0.5, 0.2


def complete(sim_json: Path, osm: Path, origin: str) -> bool:
    """Whether the sequence holds a finished simulation of this town (its extract and origin)."""
    if not sim_json.exists():
        return False
    rec = json.loads(sim_json.read_text())
    setup = rec.get("setup", {})
    same = setup.get("origin") == [float(v) for v in origin.split(",")] and \
        any(Path(i["path"]).name == Path(osm).name for i in setup.get("inputs", []))
    return rec.get("complete", False) and same


def town(out: Path, st: Stages, seq, name, country, osm, origin, role):
    sim, logs = out / "sim", out / "logs"
    seq_dir = sim / f"sequences/{seq}"
    traj = seq_dir / f"kitti_{seq}.csv"
    if not complete(seq_dir / "simulation.json", osm, origin):
        extra = ["--preview", out / f"scans/{name}", "--preview-every", SCAN_FRAME] if name in SCAN_PICTURES else []
        st.run(f"simulate {name}", [BUILD, "simulate", "--osm", osm, "--origin", origin, f"--bbox={BBOX}", "--out", sim,
                                    "--seq", seq, "--drive", DRIVE_M, "--step", STEP_M, "--seed", SEED + int(seq),
                                    "--sensor", SENSOR, *extra], logs / f"simulate-{name}.txt")
    tiles = out / f"tiles/{name}_train"
    if not (tiles / "manifest.json").exists():
        st.run(f"tiles {name}", [BUILD, "tiles", "--osm", osm, "--trajectory", traj, "--mode", "train", "--out", tiles],
               logs / f"tiles-{name}.txt")
    db = out / f"tiles/{name}_roads"
    if not (db / "manifest.json").exists():
        st.run(f"road database {name}", [BUILD, "tiles", "--osm", osm, "--origin", origin, f"--bbox={BBOX}",
                                         "--db-inset", 50, "--mode", "db", "--out", db], logs / f"roads-{name}.txt")
    agreement = out / f"agreement/{name}.json"
    if not agreement.exists():
        agreement.parent.mkdir(parents=True, exist_ok=True)
        st.run(f"agreement {name}", [BUILD, "agreement", "--osm", osm, "--origin", origin, f"--bbox={BBOX}", "--scans", sim,
                                     "--seq", seq, "--json", agreement], logs / f"agreement-{name}.txt")
    picture = out / f"pictures/{name}.png"
    if not picture.exists():
        picture.parent.mkdir(parents=True, exist_ok=True)
        st.run(f"picture {name}", [BUILD, "tiles", "--osm", osm, "--origin", origin, f"--bbox={BBOX}",
                                   "--mosaic", out / f"pictures/{name}-mosaic.png", "--preview", picture,
                                   "--preview-shrink", 2, "--trajectory", traj], logs / f"picture-{name}.txt")


def data(out: Path, st: Stages, only: list):
    for t in TOWNS:
        if not only or t[1] in only:
            town(out, st, *t)
    shards = out / "shards"
    if only or (shards / "complete").exists():
        return
    cmd = [BUILD, "shards", "--scans", out / "sim", "--sequences", ",".join(t[0] for t in TOWNS), "--out", shards]
    for seq, name, _, _, _, role in TOWNS:
        cmd += ["--trajectory", out / f"sim/sequences/{seq}/kitti_{seq}.csv", "--tiles", out / f"tiles/{name}_train",
                "--tiles", out / f"tiles/{name}_roads"]
    st.run("shards", cmd, out / "logs/shards.txt")
    (shards / "complete").write_text("")


def size_gb(folder: Path) -> float:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file()) / 1e9


def kind(built_up: float) -> str:
    return "dense centre" if built_up >= DENSE else "village" if built_up < VILLAGE else "town"


def report(out: Path):
    pics = ROOT / "docs/results/dataset"
    pics.mkdir(parents=True, exist_ok=True)
    rows, scans, countries = [], 0, set()
    for seq, name, country, osm, origin, role in TOWNS:
        rec = json.loads((out / f"sim/sequences/{seq}/simulation.json").read_text())
        w = rec["world"]
        tiles = json.loads((out / f"tiles/{name}_train/manifest.json").read_text())
        n_tiles = tiles["rows"]
        shutil.copy(out / f"pictures/{name}.png", pics / f"{name}.png")
        a = json.loads((out / f"agreement/{name}.json").read_text())
        median = "—" if a["median_m"] is None else f"{a['median_m']:.2f} m"
        scans += rec["frames"]
        countries.add(country)
        rows.append(f"| {seq} | {name} | {country} | {kind(a['both'] + a['map_only'])} | {role} | `{Path(osm).name}` | {origin} | "
                    f"{rec['frames']} | {n_tiles} | {w['buildings']} (+{w['unmapped_buildings']} unmapped, "
                    f"{w['buildings_left_out']} left out) | {w['parked_cars']} | {100 * (a['both'] + a['map_only']):.1f} % | "
                    f"{100 * a['both']:.1f} % | {median} |")
    md = ["# The simulated dataset: many places", "",
          "Produced by `scripts/build-dataset.py` (resumable; `--out DIR`). Every town a square of 800 m around its "
          f"origin, a drive of {DRIVE_M} m with a scan every {STEP_M} m (seed {SEED} + sequence) with `opal-build "
          "simulate`'s defaults: drives placed as KITTI's are, a world that differs from its map. Kind by how built-up "
          f"the drive is (the share of bins with a map building): a dense centre from {100 * DENSE:.0f} %, a village "
          f"below {100 * VILLAGE:.0f} %. "
          "Sources and licences of the extracts: `samples/towns/README.md`, `../shared/data/real/README.md`.", "",
          f"{len(TOWNS)} towns and districts in {len(countries)} countries ({', '.join(sorted(countries))}), "
          f"{scans} scans; one shard set of them all (OUT/shards, {size_gb(out / 'shards'):.1f} GB, "
          f"{1e3 * size_gb(out / 'shards') / scans:.2f} MB per scan; the scans themselves {size_gb(out / 'sim'):.1f} GB).", "",
          "Per-bin agreement of each drive's building points with its footprints at the true poses (`opal-build "
          "agreement`, 360 bins of 1°, 50 m): the share of bins with a map building (how built-up the drive is; real "
          "KITTI 07: 77 %), the share with a building on both sides (real KITTI 07: 65 %) and their median difference "
          "(0.56 m).", "",
          "| seq | town | country | kind | role | extract | origin | scans | training tiles | buildings in the world "
          "| parked cars | bins with a map building | both | median difference |",
          "|---|---|---|---|---|---|---|---:|---:|---|---:|---:|---:|---:|", *rows, ""]
    md += ["## The towns", "", "Each town's map (0.5 m per pixel shown at 1 m), the drive in red from its dot, a scale "
           "bar.", ""]
    md += [f"![{t[1]}](dataset/{t[1]}.png)" for t in TOWNS]
    md += ["", "## Scans over their tiles", "", f"Frame {SCAN_FRAME} of a few drives from above, coloured by label, "
           "over its training tile (`simulate --preview`).", ""]
    seqs = {t[1]: t[0] for t in TOWNS}
    for name in SCAN_PICTURES:
        src = out / f"scans/{name}/{seqs[name]}_{SCAN_FRAME:06d}.png"
        shutil.copy(src, pics / f"scan-{name}.png")
        md.append(f"![a scan in {name}](dataset/scan-{name}.png)")
    names = {t[1] for t in TOWNS}
    stages = {k: v for k, v in json.loads((out / "stages.json").read_text()).items()
              if k == "shards" or k.split()[-1] in names}
    md += ["", "## Time and peak memory per stage", "", "| stage | wall time | peak RSS |", "|---|---|---|"]
    md += [f"| {k} | {v['seconds']} s | {v['peak_rss_mib']} MiB |" for k, v in stages.items()]
    total = sum(v["seconds"] for v in stages.values())
    md += ["", f"In all {total / 60:.1f} min of stages; the largest peak {max(v['peak_rss_mib'] for v in stages.values())} "
           "MiB.", ""]
    path = ROOT / "docs/results/dataset.md"
    write_atomic(path, "\n".join(md) + "\n")
    print(f"wrote {path}: {len(TOWNS)} towns, {len(countries)} countries, {scans} scans")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "out/dataset")
    ap.add_argument("--stage", choices=["data", "report"])
    ap.add_argument("--only", nargs="*", default=[], help="only these towns' data (no shards)")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    st = Stages(a.out)
    if a.stage in (None, "data"):
        data(a.out, st, a.only)
    if a.stage in (None, "report") and not a.only:
        report(a.out)


if __name__ == "__main__":
    main()
