#!/usr/bin/env python3
"""Issue 31: whole drives tracked with `opal-train track` on the towns of scripts/build-dataset.py.

Each method's likelihood temperature is fitted on the validation towns' drives (Balzers,
Aberdeen; `--fit-temperature`, the poses as odometry) and their geometric mean is used on the
test town's drive (Vaduz), never fitted there. On Vaduz every method is run with the poses, with
the poses plus a stated drift (2 % long, 1° per 100 m), with odometry from the scans (the poses
then measure its drift), and with the scans and a kidnap (from frame 100 the scans of 40 frames
later, 160 m on). Methods: OPAL with the issue-29 model (out/towns/run-RUN, `--run`, default ft4)
(shipped since as samples/models/opal-small-towns) and with the model shipped before it
(`opal-sim`: scripts/experiment-sim.py's, trained on simulated Liechtenstein), Building² and Scan
Context.

Stages (each skipped when its output is complete, so a rerun resumes):
  index    OUT/index/MODEL-TOWN: `opal-train index` of each town's road database
  fit      OUT/fit/METHOD-TOWN: the validation drives, temperature fitted
  choose   OUT/choose/METHOD-TOWN-VARIANT-rR-seedS: the OPAL run on the validation drives with
           odometry from the scans (and a kidnap) at each --switch-ratio R of SWITCH_RATIOS and
           the fitted temperature, to choose src/track/filter.rs's SWITCH_RATIO on (the report
           says whether it is the best)
  test     OUT/test/METHOD-VARIANT: the Vaduz drive; the OPAL run's with poses and from the
           scans also with other filter seeds (METHOD-VARIANT-seedN)
  report   docs/results/track.md

Usage: scripts/experiment-track.py [--dataset DIR] [--out DIR] [--stage index|choose|fit|test|report] [--run NAME]
       (defaults out/dataset, out/track, ft4; needs scripts/build-dataset.py's output,
       scripts/experiment-towns.py's run NAME and a `make build`)

A finished run is not redone: after a change to `track`, remove the runs it affects (for one in
the scan odometry, OUT/test/*-scans*).
"""
import argparse
import json
import math
import re
from pathlib import Path

from common import ROOT, SHIPPED_MODEL, TRAIN, Stages, shipped_at, shipped_name, write_atomic

# the issue-29 run tracked (--run; its best checkpoint, chosen on the validation towns)
RUN = "ft4"
MODELS = {"sim": ROOT / "out/models/opal-small-sim-liechtenstein"}
# method: (the index's model, the arguments that pick the method)
METHODS = {}


def shipped_note(run: str) -> str:
    """Whether run `run` is the model shipped in samples/models/ now, was once, or never was."""
    commit = shipped_at(run)
    where = f"`{SHIPPED_MODEL.relative_to(ROOT)}`"
    if commit is None:
        return "not the shipped model"
    return f"the model shipped as {where}" if shipped_name() == run else f"shipped as {where} at commit {commit}, replaced since"


def choose_run(name: str):
    """Fill MODELS and METHODS for the issue-29 run `name` (out/towns/run-NAME)."""
    MODELS[name] = ROOT / f"out/towns/run-{name}"
    METHODS.clear()
    METHODS.update({
        f"opal-{name}": (name, ["--model", MODELS[name]]),
        "opal-sim": ("sim", ["--model", MODELS["sim"]]),
        "building2": (name, ["--method", "building2"]),
        "scan-context": (name, ["--method", "scan-context"]),
    })
VALIDATION = [("05", "balzers"), ("20", "aberdeen")]
TEST = ("10", "vaduz")
DRIFT = "0.02:1"
KIDNAP = "100:40"
VARIANTS = {
    "poses": ["poses"],
    "poses+drift": ["poses", "--odometry-noise", DRIFT],
    "scans": ["poses", "--scan-odometry"],
    "scans+kidnap": ["poses", "--scan-odometry", "--kidnap", KIDNAP],
}


# filter seeds besides the default (1) the OPAL run is tracked with too, to show how much of a
# figure is the filter's luck
SEEDS = [2, 3, 4, 5]
SEEDED_VARIANTS = ["poses", "scans"]
# the estimate's hysteresis (`--switch-ratio`) tried on the validation drives, with these filter
# seeds, at the temperature the fit stage chose (with the poses, where the ratio hardly matters)
SWITCH_RATIOS = [1.0, 2.0, 4.0]
CHOICE_SEEDS = [1, 2, 3]
CHOICE_VARIANTS = {"scans": (VARIANTS["scans"], CHOICE_SEEDS), "scans+kidnap": (VARIANTS["scans+kidnap"], [1])}


def done(folder: Path) -> bool:
    return (folder / "metrics.json").exists()


def track_cmd(ds: Path, index: Path, method: str, seq: str, out: Path, extra: list) -> list:
    s = ds / f"sim/sequences/{seq}"
    odo = []
    for e in extra:
        odo += ["--poses", s / "poses.txt", "--calib", s / "calib.txt"] if e == "poses" else [e]
    return [TRAIN, "track", "--index", index, *METHODS[method][1], "--scans", ds / "sim", "--sequences", seq,
            "--trajectory", s / f"kitti_{seq}.csv", *odo, "--out", out, "-q"]


def index(ds: Path, out: Path, st: Stages):
    for model in sorted({m for m, _ in METHODS.values()}):
        for _, town in VALIDATION + [TEST]:
            folder = out / f"index/{model}-{town}"
            if not (folder / "index.json").exists():
                st.run(f"index {model} {town}", [TRAIN, "index", "--model", MODELS[model], "--tiles",
                                                 ds / f"tiles/{town}_roads", "--out", folder, "-q"],
                       out / f"logs/index-{model}-{town}.txt")


def choice_runs(out: Path):
    """(folder, town's sequence, town, variant, ratio, extra arguments) of the choose stage."""
    method = next(iter(METHODS))
    for seq, town in VALIDATION:
        for variant, (extra, seeds) in CHOICE_VARIANTS.items():
            for r in SWITCH_RATIOS:
                for seed in seeds:
                    folder = out / f"choose/{method}-{town}-{variant}-r{r:g}-seed{seed}"
                    yield folder, seq, town, variant, r, extra + ["--switch-ratio", f"{r:g}", "--seed", str(seed)]


def choose(ds: Path, out: Path, st: Stages):
    method = next(iter(METHODS))
    model = METHODS[method][0]
    t = temperature(out, method)
    for folder, seq, town, variant, r, extra in choice_runs(out):
        if not done(folder):
            cmd = track_cmd(ds, out / f"index/{model}-{town}", method, seq, folder, extra + ["--temperature", f"{t:.6g}"])
            st.run(f"choose {method} {folder.name}", cmd, out / f"logs/choose-{folder.name}.txt")


def choice_table(out: Path) -> tuple:
    """The choose stage's table (lines) and the ratio with the most frames within 5 m after the
    fix, averaged over the validation drives and seeds with the scans."""
    rows, mean = [], {}
    for r in SWITCH_RATIOS:
        cells, after = [], []
        for _, town in VALIDATION:
            for variant in CHOICE_VARIANTS:
                ms = [json.loads((f / "metrics.json").read_text())["metrics"]
                      for f, _, t, v, rr, _ in choice_runs(out) if t == town and v == variant and rr == r]
                if variant == "scans":
                    a = [m["after_fix_within_5m"] or 0.0 for m in ms]
                    after += a
                    cells.append(" / ".join(pct(x) for x in a))
                else:
                    cells.append(metres(ms[0]["kidnap"]["recovered_after_m"]) if ms[0]["kidnap"] else "–")
        mean[r] = sum(after) / len(after)
        rows.append(f"| {r:g} | " + " | ".join(cells) + f" | {pct(mean[r])} |")
    head = " | ".join(f"{town} {v}" for _, town in VALIDATION for v in CHOICE_VARIANTS)
    lines = [f"| switch ratio | {head} | mean within 5 m after fix |", "|---|" + "---|" * (2 * len(VALIDATION) + 1)]
    return lines + rows, max(SWITCH_RATIOS, key=lambda r: (mean[r], -r))


def code_switch_ratio() -> float:
    text = (ROOT / "src/track/filter.rs").read_text()
    return float(re.search(r"pub const SWITCH_RATIO: f64 = ([0-9.]+);", text).group(1))


def fit(ds: Path, out: Path, st: Stages):
    for method, (model, _) in METHODS.items():
        for seq, town in VALIDATION:
            folder = out / f"fit/{method}-{town}"
            if not done(folder):
                cmd = track_cmd(ds, out / f"index/{model}-{town}", method, seq, folder, ["poses", "--fit-temperature"])
                st.run(f"fit {method} {town}", cmd, out / f"logs/fit-{method}-{town}.txt")


def temperature(out: Path, method: str) -> float:
    """The geometric mean of the temperatures fitted on the validation drives."""
    ts = [json.loads((out / f"fit/{method}-{town}/metrics.json").read_text())["temperature"]["value"]
          for _, town in VALIDATION]
    return math.exp(sum(math.log(t) for t in ts) / len(ts))


def test(ds: Path, out: Path, st: Stages):
    seq, town = TEST
    for method, (model, _) in METHODS.items():
        t = temperature(out, method)
        for variant, extra in VARIANTS.items():
            folder = out / f"test/{method}-{variant}"
            if not done(folder):
                cmd = track_cmd(ds, out / f"index/{model}-{town}", method, seq, folder, extra + ["--temperature", f"{t:.6g}"])
                st.run(f"test {method} {variant}", cmd, out / f"logs/test-{method}-{variant}.txt")
    method = next(iter(METHODS))
    model, t = METHODS[method][0], temperature(out, method)
    for variant in SEEDED_VARIANTS:
        for seed in SEEDS:
            folder = out / f"test/{method}-{variant}-seed{seed}"
            if not done(folder):
                extra = VARIANTS[variant] + ["--temperature", f"{t:.6g}", "--seed", str(seed)]
                cmd = track_cmd(ds, out / f"index/{model}-{town}", method, seq, folder, extra)
                st.run(f"test {method} {variant} seed {seed}", cmd, out / f"logs/test-{method}-{variant}-seed{seed}.txt")


def pct(v):
    return "–" if v is None else f"{100 * v:.1f} %"


def metres(v):
    return "never" if v is None else f"{v:.0f} m"


def report(out: Path, path: Path, run: str):
    stages = json.loads((out / "stages.json").read_text())
    lines = [
        "# Whole drives tracked on the map (issue 31)",
        "",
        "Written by `scripts/experiment-track.py` from its runs in `out/track/`. The drives are the",
        "simulated ones of `scripts/build-dataset.py` (800 m, a scan every 4 m, 201 frames); the map is",
        "each town's road database (a tile every metre of road, 800 m square). The filter: 2000 particles",
        "on the road graph of the index's tiles, the top 200 tiles of every frame weighing them",
        "(`src/track/filter.rs`).",
        "",
        "## Temperatures, fitted on the validation drives only",
        "",
        "Each as a multiple of its drive's median spread of scores (best minus 200th), the unit the",
        "fit's grid and `track`'s default temperature (1 x spread) are in.",
        "",
        "| method | " + " | ".join(t for _, t in VALIDATION) + " | used on Vaduz (geometric mean) |",
        "|---|" + "---|" * (len(VALIDATION) + 1),
    ]
    for method in METHODS:
        fits = [json.loads((out / f"fit/{method}-{town}/metrics.json").read_text()) for _, town in VALIDATION]
        # the grid's 17th temperature is the median spread itself
        cells = [f"{f['temperature']['value']:.4g} = {f['temperature']['value'] / f['temperature']['fit']['tried'][16][0]:.2f} x "
                 f"spread ({pct(f['metrics']['within_5m'])} within 5 m)" for f in fits]
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {temperature(out, method):.4g} |")
    table, best = choice_table(out)
    code = code_switch_ratio()
    lines += [
        "",
        "## The estimate's hysteresis, chosen on the validation drives only",
        "",
        f"`{next(iter(METHODS))}` on the validation drives with odometry from the scans (seeds "
        f"{', '.join(map(str, CHOICE_SEEDS))}: within 5 m after the fix) and with a kidnap (`--kidnap {KIDNAP}`,",
        "seed 1: recovered after), at each `--switch-ratio`: the estimate leaves the cluster of particles",
        "it follows only for one that many times as large (1: always the densest, as before).",
        "",
        *table,
        "",
        f"Best on validation: {best:g}; `SWITCH_RATIO` in src/track/filter.rs, used below: {code:g}"
        + ("." if best == code else " (**not the best: change it and rerun the fit and test stages**)."),
    ]
    lines += [
        "",
        "## Vaduz (test), frames 0-200",
        "",
        f"Methods: `opal-{run}` the best checkpoint of issue 29's run {run} (`out/towns/run-{run}`; "
        f"{shipped_note(run)}), `opal-sim` the model shipped before issue 29 (scripts/experiment-sim.py's,",
        "trained on simulated Liechtenstein), Building² and Scan Context as their authors define them.",
        "",
        f"Variants: `poses` (the simulated poses as odometry), `poses+drift` (plus {DRIFT}: 2 % long and 1°",
        f"per 100 m), `scans` (scan-to-scan ICP, the poses only measuring its drift), `scans+kidnap`",
        f"(`--kidnap {KIDNAP}`: from frame 100 the scans of 40 frames later, unseen by the filter).",
        "Single: each frame's top-1 tile alone. After fix: from the first frame after which the track",
        "stays within 10 m for 50 m of driving. Filter: milliseconds per frame (median; the descriptor,",
        "the search and the odometry not included).",
        "",
        "| method | variant | single within 5 m | tracked within 5 m | within 5 m after fix | first fix after | recovered after kidnap | odometry drift per 100 m | filter ms/frame |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for method in METHODS:
        for variant in VARIANTS:
            m = json.loads((out / f"test/{method}-{variant}/metrics.json").read_text())
            k, d = m["metrics"], m["odometry"]["drift"]
            kid = "–" if k["kidnap"] is None else metres(k["kidnap"]["recovered_after_m"])
            drift = f"{d['metres_per_100m']:.1f} m, {d['degrees_per_100m']:.1f}°" if d and variant == "scans" else "–"
            lines.append(f"| {method} | {variant} | {pct(k['single_within_5m'])} | {pct(k['within_5m'])} | "
                         f"{pct(k['after_fix_within_5m'])} | {metres(k['first_fix_m'])} | {kid} | {drift} | "
                         f"{m['filter_per_frame_ms']['median']:.2f} |")
    method = next(iter(METHODS))
    lines += ["", "## Filter seeds", "",
              f"`{method}` again with filter seeds {', '.join(map(str, SEEDS))} (`--seed`; the table above is seed 1): "
              "the particles' draws alone move these figures.", "",
              "| variant | seed | tracked within 5 m | within 5 m after fix | first fix after |", "|---|---|---|---|---|"]
    for variant in SEEDED_VARIANTS:
        for seed in [1] + SEEDS:
            name = f"{method}-{variant}" + ("" if seed == 1 else f"-seed{seed}")
            k = json.loads((out / f"test/{name}/metrics.json").read_text())["metrics"]
            lines.append(f"| {variant} | {seed} | {pct(k['within_5m'])} | {pct(k['after_fix_within_5m'])} | "
                         f"{metres(k['first_fix_m'])} |")
    lines += ["", "## Time per run", "", "| run | seconds | peak MiB |", "|---|---|---|"]
    used = set(METHODS) | {m for m, _ in METHODS.values()}
    lines += [f"| {name} | {v['seconds']} | {v['peak_rss_mib']} |" for name, v in stages.items()
              if name.split()[1] in used]
    write_atomic(path, "\n".join(lines) + "\n")
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=ROOT / "out/dataset")
    ap.add_argument("--out", type=Path, default=ROOT / "out/track")
    ap.add_argument("--stage", choices=["index", "fit", "choose", "test", "report"])
    ap.add_argument("--report", type=Path, default=ROOT / "docs/results/track.md")
    ap.add_argument("--run", default=RUN, help=f"the issue-29 run whose model is tracked (default {RUN})")
    a = ap.parse_args()
    choose_run(a.run)
    a.out.mkdir(parents=True, exist_ok=True)
    st = Stages(a.out)
    stages = [a.stage] if a.stage else ["index", "fit", "choose", "test", "report"]
    for s in stages:
        if s == "index":
            index(a.dataset, a.out, st)
        elif s == "choose":
            choose(a.dataset, a.out, st)
        elif s == "fit":
            fit(a.dataset, a.out, st)
        elif s == "test":
            test(a.dataset, a.out, st)
        else:
            report(a.out, a.report, a.run)


if __name__ == "__main__":
    main()
