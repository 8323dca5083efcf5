#!/usr/bin/env python3
"""Load one training pair from an opal-rs shard set and rebuild the reference's model inputs.

    python3 scripts/read_shards.py SHARDS_DIR [--set train-00] [--frame 0] [--json]

A pair is a scan frame and its training tile, matched by (seq, frame) as the manifest's `pairs`
sets say. The rebuilt inputs are what the reference's `PcMapLocDataset` + `collate_fn_BEV` hand
the network:
  grid_ind    int32 [N, 2]      (rho index, phi index) = divmod(cell, 360)
  features    float32 [N, 8]    [rho-c_rho, phi-c_phi, z-c_z, rho, phi, z, x, y]
  labels      int64 [N, 1]      SemanticKITTI training classes
  pc_vis_mask float32 [480, 360] (linspace(3, 50, 480) <= vis_max_range) / 50
  osm_map     int64 [3, 200, 200]
  osm_vis     float32 [480, 360] ring < vis_first_ring (what OSM_Encoder computes on the GPU)
Points are sorted by polar cell, not in scan order; the network's per-cell max-pooling does not
depend on the order.
"""
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def load_pair(shards_dir, set_name=None, frame=0):
    d = Path(shards_dir)
    m = json.loads((d / "manifest.json").read_text())
    sets = [s for s in m["sets"] if s["kind"] == "pairs" and (set_name is None or s["name"] == set_name)]
    if not sets:
        raise SystemExit(f"no pairs set {set_name!r} in {d}/manifest.json")
    s = sets[0]
    scan = None
    for e in m["shards"]:
        if e["kind"] == "scan" and e["name"].startswith(f"scans-{s['seq']}-"):
            t = pq.read_table(d / e["name"], filters=[("frame", "=", frame)])
            if t.num_rows:
                scan = t.to_pylist()[0]
                break
    tile = None
    for e in m["shards"]:
        if e["kind"] == "tile" and e["name"].startswith(f"tiles-{s['tiles']}-"):
            t = pq.read_table(d / e["name"], filters=[("seq", "=", s["seq"]), ("frame", "=", frame)])
            if t.num_rows:
                tile = t.to_pylist()[0]
                break
    if scan is None or tile is None:
        raise SystemExit(f"frame {frame} of set {s['name']} has no scan or no tile")
    cell = np.asarray(scan["cell"], dtype=np.int64)
    rings = np.linspace(3, 50, 480)
    vis_max = np.asarray(scan["vis_max_range"], dtype=np.float32)
    first = np.asarray(tile["vis_first_ring"], dtype=np.int64)
    return s, {
        "grid_ind": np.stack([cell // 360, cell % 360], axis=1).astype(np.int32),
        "features": np.asarray(scan["features"], dtype=np.float32).reshape(-1, 8),
        "labels": np.asarray(scan["labels"], dtype=np.int64).reshape(-1, 1),
        "pc_vis_mask": ((rings[:, None] <= vis_max[None, :].astype(np.float64)).astype(np.float32) / 50.0),
        "osm_map": np.frombuffer(tile["raster"], dtype=np.uint8).reshape(3, 200, 200).astype(np.int64),
        "osm_vis": (np.arange(480)[:, None] < first[None, :]).astype(np.float32),
    }


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    opts = dict(zip(sys.argv[1::1], sys.argv[2::1]))
    if not args:
        sys.exit(__doc__)
    s, x = load_pair(args[0], opts.get("--set"), int(opts.get("--frame", 0)))
    summary = {
        "set": s["name"],
        "n_points": int(x["grid_ind"].shape[0]),
        "grid_ind_sum": [int(v) for v in x["grid_ind"].sum(axis=0)],
        "features_sum": [float(v) for v in x["features"].astype(np.float64).sum(axis=0)],
        "labels_hist": [int(v) for v in np.bincount(x["labels"][:, 0], minlength=20)],
        "pc_vis_visible": int((x["pc_vis_mask"] > 0).sum()),
        "pc_vis_values": sorted({float(v) for v in np.unique(x["pc_vis_mask"])}),
        "osm_vis_visible": int(x["osm_vis"].sum()),
        "osm_map_sum": int(x["osm_map"].sum()),
    }
    if "--json" in sys.argv:
        print(json.dumps(summary))
    else:
        for k, v in x.items():
            print(f"{k:12s} {v.dtype} {list(v.shape)}")
        print(json.dumps(summary))
