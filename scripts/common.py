"""What the scripts share: the checkout's paths, the binaries, and the stage log."""
import hashlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

# the checkout, and the binaries of the cargo profile the scripts run (PROFILE, default `ci`)
ROOT = Path(__file__).resolve().parent.parent
PROFILE = os.environ.get("PROFILE", "ci")
BUILD = ROOT / f"target/{PROFILE}/opal-build"
TRAIN = ROOT / f"target/{PROFILE}/opal-train"
# database descriptors kept between the experiments' evaluations (`opal-train eval
# --descriptor-cache`: keyed by the network's weights and the database's shards)
DESCRIPTOR_CACHE = ROOT / "out/descriptor-cache"
# the model `make demo` and the tests use, shipped by `scripts/experiment-towns.py --stage ship`
SHIPPED_MODEL = ROOT / "samples/models/opal-small-towns"


def shipped_file(commit: str, name: str) -> bytes:
    """File `name` of SHIPPED_MODEL as commit `commit` holds it."""
    return subprocess.run(["git", "-C", ROOT, "show", f"{commit}:{SHIPPED_MODEL.relative_to(ROOT)}/{name}"],
                          capture_output=True, check=True).stdout


def run_named(readme: str):
    """The experiment-towns run (its `--name`) that a shipped model's README names, or None."""
    m = re.search(r"`--name (\S+)`", readme)
    return m.group(1) if m else None


def shipped_run(commit: str):
    """The run that SHIPPED_MODEL was at commit `commit`, or None."""
    return run_named(shipped_file(commit, "README.md").decode())


def shipped_at(run: str):
    """The last commit at which SHIPPED_MODEL's weights were run `run`'s, or None."""
    commits = subprocess.run(["git", "-C", ROOT, "log", "--format=%h", "--", SHIPPED_MODEL / "model.bpk"],
                             capture_output=True, text=True, check=True).stdout.split()
    return next((c for c in commits if shipped_run(c) == run), None)


def load_script(name: str):
    """Another script of scripts/ (`name` without .py, hyphens allowed) as a module, for its tables
    and helpers; its main() does not run."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(name.replace("-", "_"), ROOT / f"scripts/{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def shipped_name() -> str:
    """The run SHIPPED_MODEL is now, or "?" where its README names none."""
    return run_named((SHIPPED_MODEL / "README.md").read_text()) or "?"


def claim_out(out: Path, model: Path):
    """An experiment's OUT holds one model's evaluations, which its stages reuse: the first run
    records the model's weights (their SHA-256) in OUT/model.json, a later one with other weights
    is refused rather than handed the first model's results."""
    weights = model / "model.bpk" if (model / "model.bpk").exists() else model / "best/model.bpk"
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    rec = out / "model.json"
    if rec.exists() and (held := json.loads(rec.read_text()))["sha256"] != digest:
        raise SystemExit(f"{out} holds the evaluations of {held['model']}'s weights, not {model}'s: "
                         "name another --out")
    if not rec.exists():
        write_atomic(rec, json.dumps({"model": str(model), "sha256": digest}) + "\n")


def write_atomic(path: Path, text: str):
    """Write `text` to `path` through a temporary beside it, so no half-written report is left."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(path)


class Stages:
    """Wall time and peak memory per command, kept in OUT/stages.json."""

    def __init__(self, out: Path):
        self.path = out / "stages.json"
        self.done = json.loads(self.path.read_text()) if self.path.exists() else {}

    def run(self, name: str, cmd: list, log: Path):
        """Run `cmd` under GNU time, its output to `log`; record (seconds, peak RSS)."""
        log.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        timed = ["/usr/bin/time", "-f", "maxrss_kb=%M"] + [str(c) for c in cmd]
        print(f"== {name}: {' '.join(str(c) for c in cmd)}", flush=True)
        with open(log, "w") as f:
            p = subprocess.run(timed, stdout=f, stderr=subprocess.STDOUT)
        text = log.read_text()
        if p.returncode != 0:
            sys.exit(f"{Path(sys.argv[0]).name}: {name} failed (exit {p.returncode}); see {log}\n{text[-2000:]}")
        rss = int(re.findall(r"maxrss_kb=(\d+)", text)[-1])
        self.done[name] = {"seconds": round(time.time() - t0, 1), "peak_rss_mib": round(rss / 1024, 1)}
        # another script may have recorded stages in OUT since this one started: keep theirs
        if self.path.exists():
            self.done = {**json.loads(self.path.read_text()), name: self.done[name]}
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.done, indent=2) + "\n")
        tmp.replace(self.path)
        print(f"   {self.done[name]['seconds']} s, {self.done[name]['peak_rss_mib']} MiB", flush=True)
