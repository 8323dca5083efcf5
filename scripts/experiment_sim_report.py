"""The report stage of scripts/experiment-sim.py: docs/results/sim-liechtenstein.md and its pictures,
and the shipped model, from the files the other stages wrote. Every function takes the
experiment's set-up from `sim`, the experiment-sim module."""
import collections
import csv
import json
import shutil
import subprocess
from pathlib import Path

def plot(sim, labelled: list, png: Path):
    """`opal-train plot` of (label, folder) pairs into `png`."""
    subprocess.run([sim.TRAIN, "plot", *[f"{label}={d}" for label, d in labelled], "--out", png, "--quiet"], check=True)


def queries(d: Path) -> list:
    with open(d / "queries.csv") as f:
        return list(csv.DictReader(f))


def failures(ev: Path) -> list:
    """Where OPAL's top-1 fails and Building²'s succeeds: the queries with and without a building
    descriptor (Building² ranks only those), the tiles that are the top-1 of many queries, and
    the spread of OPAL's top-1 similarities. Returns Markdown lines."""
    o, b = queries(ev / "opal"), queries(ev / "building2")
    hit = lambda q: q["hit_5m"] == "1"
    with_b = [i for i, q in enumerate(b) if q["top1_tile_id"]]
    without = [i for i, q in enumerate(b) if not q["top1_tile_id"]]
    share = lambda idx, qs: (sum(hit(qs[i]) for i in idx), len(idx))
    both = sum(hit(o[i]) and hit(b[i]) for i in range(len(o)))
    only_o, only_b = sum(hit(q) for q in o) - both, sum(hit(q) for q in b) - both
    hubs = collections.Counter(q["top1_tile_id"] for q in o).most_common()
    sims = [float(q["similarity"]) for q in o]
    mean = sum(sims) / len(sims)
    sd = (sum((x - mean) ** 2 for x in sims) / len(sims)) ** 0.5
    mean_of = lambda want: (lambda v: sum(v) / max(len(v), 1))([float(q["similarity"]) for q in o if hit(q) == want])
    frac = lambda t: f"{t[0]} of {t[1]} ({t[0] / max(t[1], 1):.3f})"
    return ["| queries | OPAL top-1 @5 m | Building² top-1 @5 m |", "|---|---|---|",
            f"| with a building descriptor | {frac(share(with_b, o))} | {frac(share(with_b, b))} |",
            f"| without (Building² cannot rank them) | {frac(share(without, o))} | 0 |", "",
            f"Both hit {both} queries; only OPAL {only_o}, only Building² {only_b}. OPAL's top-1 goes to "
            f"{len(hubs)} distinct tiles for {len(o)} queries; the most frequent one is the top-1 of "
            f"{hubs[0][1]} queries, the five most frequent of {sum(n for _, n in hubs[:5])}. Its top-1 "
            f"cosine similarities are {mean:.3f} ± {sd:.3f} (mean ± sd): {mean_of(True):.3f} for hits, "
            f"{mean_of(False):.3f} for misses."]


def limits(sim, out: Path, ev: Path) -> list:
    """What limits the main run and what changed it, in numbers from the other stages' files
    (Markdown lines)."""
    metric = lambda d: json.loads((d / "metrics.json").read_text()) if (d / "metrics.json").exists() else None
    top1 = lambda d: metric(d)["recall"]["top1"]["5m"] if metric(d) else None
    lines, main = ["", "## What limits the result", ""], sim.epoch_rows(out / "runs/opal")
    if len(main) >= 2:
        a, b = main[0], main[-1]
        lines.append(f"- **Budget.** Between epoch {a['epoch']} and {b['epoch']} the validation top-1 rises from "
                     f"{float(a['val_top1']):.3f} to {float(b['val_top1']):.3f} and the training loss falls from "
                     f"{float(a['train_loss']):.2f} to {float(b['train_loss']):.2f}: the run ends still learning.")
    pose_road, pose_pose = top1(ev / "ablation-poses"), top1(ev / "towns/vaduz-poses")
    road, pose = top1(ev / "opal"), top1(ev / "towns/vaduz")
    broad, bpose = top1(ev / "building2"), top1(ev / "towns/vaduz-building2")
    if None not in (pose_road, pose_pose, road, pose, broad, bpose):
        lines.append(f"- **Tiles off the pose.** Trained on tiles centred on the scans' poses (the `poses` ablation, "
                     f"this experiment's first set-up), OPAL reaches a top-1 @5 m of {pose_pose:.3f} on Vaduz's tiles at "
                     f"the poses but {pose_road:.3f} on the road database, whose tiles lie on the centre lines beside the "
                     f"car's lane (Building² {bpose:.3f} and {broad:.3f}): that network never saw the offset. With every "
                     f"training tile up to {sim.OFFSET_M:g} m off its pose (the main run) it reaches {road:.3f} on the road "
                     f"database and {pose:.3f} at the poses.")
    if len(main) >= 2 and (out / "runs/opal/best").exists():
        by_loss, kept = sim.loss_pick(out / "runs/opal"), sim.best_epoch(out / "runs/opal")
        row = lambda e: next(r for r in main if int(r["epoch"]) == e)
        picked = top1(ev / "opal-loss-pick") if by_loss != kept else road
        if picked is not None:
            lines.append(f"- **Which checkpoint.** The reference's rule, the lowest validation loss, would keep epoch "
                         f"{by_loss} (validation loss {float(row(by_loss)['val_loss']):.2f}, validation top-1 "
                         f"{float(row(by_loss)['val_top1']):.3f}; test top-1 @5 m {picked:.3f}); the highest validation "
                         f"top-1 keeps epoch {kept} ({float(row(kept)['val_loss']):.2f}, {float(row(kept)['val_top1']):.3f}). "
                         "Both are validation-town figures, never the test town's: the validation loss, over "
                         "batches of neighbouring scans, is a poor guide to retrieval here.")
    aap = sim.epoch_rows(out / "runs/aap")
    if aap and main and None not in (top1(ev / "ablation-aap"), road):
        ahead = top1(ev / "ablation-aap") > road
        lines.append(f"- **Aggregator.** With the same steps, AAP reaches a validation top-1 of "
                     f"{float(aap[-1]['val_top1']):.3f} (ARF {float(main[-1]['val_top1']):.3f}) and a test top-1 @5 m "
                     f"of {top1(ev / 'ablation-aap'):.3f} (ARF {road:.3f}): in this budget "
                     + ("ARF learns more slowly than AAP." if ahead else "ARF is ahead of AAP."))
    seen, unseen = metric(ev / "towns/schaan"), metric(ev / "towns/balzers")
    if seen and unseen:
        a, b = seen["recall"]["top1"]["5m"], unseen["recall"]["top1"]["5m"]
        lines.append(f"- **Towns seen and unseen.** Each against its own tiles at the poses, top-1 @5 m is {a:.3f} in "
                     f"Schaan (its scans trained on, {seen['database']} tiles) and {b:.3f} in Balzers (unseen, "
                     f"{unseen['database']} tiles; fewer tiles make retrieval easier): "
                     + ("part of what the network learned is the training towns themselves." if a > b else
                        "no sign that the network learned the training towns rather than the task."))
    return lines if len(lines) > 3 else []


def ship_model(sim, out: Path, seed: int, commit: str):
    """The main run's best checkpoint with its training record, as sim.MODEL."""
    run = out / "runs/opal"
    tmp = sim.MODEL.with_name(sim.MODEL.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)  # parents: out/models/ on a fresh checkout
    for f in ("config.json", "model.bpk", "state.json"):
        shutil.copy(run / "best" / f, tmp / f)
    for f in ("epochs.csv", "metrics.csv"):
        shutil.copy(run / f, tmp / f)
    plot(sim, [("opal", run)], tmp / "training.png")
    state = json.loads((run / "best/state.json").read_text())["stats"]
    (tmp / "README.md").write_text(
        "# opal-small-sim-liechtenstein\n\n"
        "The small OPAL configuration (120 x 90 polar grid, 16384 points per scan, ARF, visibility masks) "
        f"trained by `scripts/experiment-sim.py` (seed {seed}; shipped at commit {commit}) on simulated drives through four "
        f"Liechtenstein towns (Schaan, Triesen, Eschen, Mauren), each training tile up to {sim.OFFSET_M:g} m off its "
        "scan's pose; the checkpoint of the highest validation top-1 on a fifth (Balzers, tiles at the poses): "
        f"epoch {state['epoch']}, step {state['step']}, validation top-1 "
        f"{state['val_top1']:.3f}. Results on Vaduz: `docs/results/sim-liechtenstein.md`.\n\n"
        "Files: `config.json` (the training configuration, network included), `model.bpk` (Burn weights), "
        "`state.json` (the epoch's statistics), `epochs.csv` and `metrics.csv` (the run's record per epoch "
        "and per step), `training.png` (its curves).\n\n"
        f"Use: `opal-train eval --model {sim.MODEL.relative_to(sim.ROOT)} --shards DIR --set NAME`.\n\n"
        "Licence: trained on data derived from OpenStreetMap (© OpenStreetMap contributors, ODbL 1.0); the "
        "weights are a derived database under the same licence.\n")
    shutil.rmtree(sim.MODEL, ignore_errors=True)
    tmp.replace(sim.MODEL)
    return sum(f.stat().st_size for f in sim.MODEL.iterdir())


def report(sim, out: Path, seed: int, epochs: int):
    """docs/results/sim-liechtenstein.md and its pictures, from the files of the other stages,
    and the shipped model."""
    ev, docs = out / "eval", sim.ROOT / "docs/results"
    pics = docs / "sim-liechtenstein"
    shutil.rmtree(pics, ignore_errors=True)
    pics.mkdir(parents=True)
    stages = json.loads((out / "stages.json").read_text())
    offsets = json.loads((out / "offsets.json").read_text())
    offset_tiles = sum(v["tiles"] for v in offsets.values())
    mean_offset = sum(v["mean_offset_m"] * v["tiles"] for v in offsets.values()) / offset_tiles
    commit = subprocess.run(["git", "-C", sim.ROOT, "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    rows = [("OPAL", ev / "opal"), ("OPAL-Rot", ev / "opal-rot"), ("Building¹", ev / "building1"),
            ("Building²", ev / "building2"), ("building-rms", ev / "building-rms"), ("Scan Context", ev / "scan-context")]
    ablations = [("ARF, visibility, offset tiles (main run)", ev / "opal")] + [
        (f"{run}: {sim.ABLATION[run]}", ev / f"ablation-{run}") for run, *_ in sim.RUNS[1:]]
    metric = lambda d: json.loads((d / "metrics.json").read_text()) if (d / "metrics.json").exists() else None

    def recall_rows(entries):
        lines = ["| method | top-1 @1 m | @5 m | @10 m | top-5 @1 m | @5 m | @10 m | top-1 % @1 m | @5 m | @10 m |",
                 "|---|" + "---|" * 9]
        for name, d in entries:
            m = metric(d)
            if m is None:
                lines.append(f"| {name} | " + "not run | " * 9)
                continue
            r = m["recall"]
            cells = [f"{r[k][t]:.3f}" for k in ("top1", "top5", "top1pct") for t in ("1m", "5m", "10m")]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        return lines

    first = next((metric(d) for _, d in rows if metric(d)), None)
    md = ["# OPAL on simulated Liechtenstein: trained in four towns, localised in Vaduz", "",
          f"Produced by `scripts/experiment-sim.py` (seed {seed}, {epochs} epochs per run, commit {commit}); "
          "regenerate with `scripts/experiment-sim.py --out DIR` (resumable) on a `make build`.", "", "## Set-up", "",
          "| sequence | town | origin | role | drive | scans |", "|---|---|---|---|---|---|"]
    for seq, name, origin, role, metres, step in sim.REGIONS:
        record = json.loads((out / f"sim/sequences/{seq}/simulation.json").read_text())
        md.append(f"| {seq} | {name} | {origin} | {role} | {metres} m, a scan every {step} m | {record['frames']} |")
        shutil.copy(out / f"tiles/{name}_train/preview.png", pics / f"{name}.png")
    md += ["", "Each region is the 1 km square around its origin; every square is at least 1 km from Vaduz's. "
           "The drives use `opal-build simulate`'s defaults (distractors on). Training: the small configuration, "
           f"batch {sim.BATCH}, {sim.POINTS} points per scan, {epochs} epochs, the checkpoint of the highest top-1 on the "
           f"validation town. Each training town's tile is centred a random offset from its scan's pose, uniform in "
           f"a disc of {sim.OFFSET_M:g} m (mean {mean_offset:.2f} m over {offset_tiles} tiles, seeded): the road "
           "database's tiles lie on the road centre lines, never at the car's pose (see the `poses` ablation). "
           "The validation and test towns keep a tile at every pose.", ""]
    md += [f"![{r[1]}](sim-liechtenstein/{r[1]}.png)" for r in sim.REGIONS]
    done = [(label, d) for label, d in [("OPAL", ev / "opal"), ("OPAL-Rot", ev / "opal-rot"),
                                        ("Building1", ev / "building1"), ("Building2", ev / "building2"),
                                        ("BuildingRMS", ev / "building-rms"), ("ScanContext", ev / "scan-context")]
            if metric(d)]
    done_ablations = [("opal", ev / "opal")] + [(run, d) for run, *_ in sim.RUNS[1:]
                                                if metric(d := ev / f"ablation-{run}")]
    if first:
        md += ["", "## Recall on the Vaduz test drive", "",
               f"{first['queries']} queries, {first['database']} database tiles (top-1 % = top-{first['k']['top1pct']}).", ""]
        md += recall_rows(rows)
        u = first["upper_bound"]
        md += [f"| ceiling | {u['1m']:.3f} | {u['5m']:.3f} | {u['10m']:.3f} | | | | | | |", ""]
        plot(sim, done, pics / "recall.png")
        md += ["Recall@N of every method:", "", "![recall curves](sim-liechtenstein/recall.png)"]
        if (ev / "opal/trajectory.png").exists():
            shutil.copy(ev / "opal/trajectory.png", pics / "trajectory.png")
            md += ["", "OPAL's top-1 per query over the Vaduz road database (green: within 10 m):", "",
                   "![trajectory](sim-liechtenstein/trajectory.png)"]
        if metric(ev / "building2"):
            md += ["", "## OPAL and Building², query by query", ""] + failures(ev)
        towns = [(f"OPAL on {r[1]}", r[3], metric(ev / f"towns/{r[1]}")) for r in sim.REGIONS]
        towns.append(("OPAL, `poses` ablation, on vaduz", "test", metric(ev / "towns/vaduz-poses")))
        towns.append(("Building² on vaduz", "test", metric(ev / "towns/vaduz-building2")))
        if any(m for *_, m in towns):
            md += ["", "Each town's scans against its own tiles at the poses (2 m apart in the training and "
                   "validation towns, 1 m in Vaduz) instead of a road database: the towns the model trained on "
                   "against unseen ones, and on Vaduz tiles at the poses against the road database's tiles on the "
                   "centre lines:", "",
                   "| method and town | role | scans = tiles | top-1 @5 m | top-5 @5 m | top-1 % @5 m |",
                   "|---|---|---|---|---|---|"]
            for label, role, m in towns:
                if m:
                    rc = m["recall"]
                    md.append(f"| {label} | {role} | {m['queries']} | {rc['top1']['5m']:.3f} | "
                              f"{rc['top5']['5m']:.3f} | {rc['top1pct']['5m']:.3f} |")
        md += ["", "## Ablations (the same budget)", ""] + recall_rows(ablations)
        if len(done_ablations) > 1:
            plot(sim, done_ablations, pics / "ablations.png")
            md += ["", "![recall curves of the ablations](sim-liechtenstein/ablations.png)"]
        md += limits(sim, out, ev)
    md += ["", "## Training", "", "| run | epoch | steps | train loss | validation loss | validation top-1 | seconds |",
           "|---|---|---|---|---|---|---|"]
    trained = []
    for run, *_ in sim.RUNS:
        f = out / f"runs/{run}/epochs.csv"
        if f.exists():
            trained.append((run, out / f"runs/{run}"))
            for line in f.read_text().splitlines()[1:]:
                e = line.split(",")
                md.append(f"| {run} | {e[0]} | {e[1]} | {e[2]} | {e[3]} | {e[4]} | {e[6]} |")
    if trained:
        plot(sim, trained, pics / "training.png")
        val = next(r for r in sim.REGIONS if r[3] == "val")
        md += ["", f"Validation: the {val[1]} drive's scans in order, the loss over consecutive batches of {sim.BATCH} "
               "(neighbouring scans as each other's negatives, so it is higher than the shuffled training loss) "
               "and the top-1 of each scan's own tile among the town's tiles.", "",
               "![training curves](sim-liechtenstein/training.png)"]
    if (out / "runs/opal/complete").exists():
        size = ship_model(sim, out, seed, commit)
        md += ["", f"The main run's best checkpoint is packaged as `{sim.MODEL.relative_to(sim.ROOT)}` ({size / 2**20:.1f} MiB)."]
    repro = out / "reproduce/result.json"
    if repro.exists():
        r = json.loads(repro.read_text())
        md += ["", "## Reproducibility (`--stage reproduce`)", "",
               f"- The {r['sim']['town']} drive simulated again: {r['sim']['same']} of {r['sim']['files']} files identical.",
               f"- The first {r['train']['steps']} steps of the main run trained again: largest loss difference "
               f"{r['train']['max_abs_diff']:.3g}.",
               f"- OPAL's evaluation again, from the same checkpoint: largest recall difference "
               f"{r['eval']['max_abs_diff']:.3g}, over the {r['eval']['values']} values of the table."]
    md += ["", "## Time and memory per stage", "", "Wall time on the 2-core machine the script ran on, shared at "
           "times with other work (builds, tests), and the command's peak resident memory.", "",
           "| stage | wall time | peak RSS |", "|---|---|---|"]
    md += [f"| {k} | {v['seconds']} s | {v['peak_rss_mib']} MiB |" for k, v in stages.items()]
    target = docs / "sim-liechtenstein.md"
    target.with_suffix(".tmp").write_text("\n".join(md) + "\n")
    target.with_suffix(".tmp").replace(target)
    print(f"wrote {target} and {pics}/")
