//! `opal-train eval` and `embed` on the demo shard set: recalls consistent with the per-query
//! table, descriptors to Parquet read back by pyarrow, the reference's descriptor through
//! `embed`, and re-ranking with the descriptor cache.

use crate::train::{csv_rows, fixture, tiny_run, two_frames};
use crate::util::{json, ok, opal_build_shards, opal_train, sample, scratch, shared, Ran};
use burn::prelude::{Device, Module};
use opal::shards::ShardSet;
use std::path::Path;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `opal-train eval` of the tiny run on the road database set.
fn eval_tiny(out: &Path, extra: &[&str]) -> Ran {
    let f = fixture();
    let mut args = vec!["eval", "--model", s(tiny_run()), "--shards", s(&f.shards), "--set", "eval-00-roads00"];
    args.extend(["--out", s(out)]);
    args.extend_from_slice(extra);
    opal_train(&args)
}

#[test]
fn eval_writes_recalls_consistent_with_its_per_query_table() {
    let f = fixture();
    let out = scratch("train-eval");
    let stdout = ok(eval_tiny(&out, &["--map", s(&f.road_db)]));

    assert!(stdout.contains("top-1 %") && stdout.contains("ceiling"), "{stdout}");
    let m = json(&out.join("metrics.json"));
    let db = opal::tiledb::TileDb::open(&f.road_db).unwrap();
    assert_eq!(m["database"].as_u64().unwrap() as usize, db.len());
    assert_eq!(m["queries"], 3);
    assert_eq!(m["k"]["top1pct"].as_u64().unwrap() as usize, (db.len() / 100).max(1));
    // top-1 recalls from the per-query table
    let rows = csv_rows(&out.join("queries.csv"));
    assert_eq!(rows.len(), 3);
    for (x, name) in [(7, "1m"), (8, "5m"), (9, "10m")] {
        let hits = rows.iter().filter(|r| r[x] == "1").count() as f64 / 3.0;
        assert_eq!(m["recall"]["top1"][name].as_f64().unwrap(), hits, "{name}");
        let d = rows.iter().map(|r| r[6].parse::<f64>().unwrap());
        let thr = [1.0, 5.0, 10.0][x - 7];
        assert_eq!(d.filter(|&d| d <= thr).count() as f64 / 3.0, hits);
    }
    // the ceilings, from the database and the trajectory directly
    let proj = opal::geo::projection::Projection::new(
        db.manifest.provenance.projection_origin[0],
        db.manifest.provenance.projection_origin[1],
    );
    let traj = opal::geo::positions::read_csv(&sample("kitti/kitti_00.csv"), "00", false).unwrap();
    let tiles: Vec<[f64; 2]> = db.metas().iter().map(|t| proj.project_unchecked(t.lat, t.lon)).collect();
    for (thr, name) in [(1.0, "1m"), (5.0, "5m"), (10.0, "10m")] {
        let near = traj[..3]
            .iter()
            .filter(|p| {
                let q = proj.project_unchecked(p.lat, p.lon);
                tiles.iter().any(|t| ((t[0] - q[0]).powi(2) + (t[1] - q[1]).powi(2)).sqrt() <= thr)
            })
            .count() as f64
            / 3.0;
        assert_eq!(m["upper_bound"][name].as_f64().unwrap(), near, "ceiling {name}");
    }
    // the curve starts at the top-1 row, passes the top-5 row and never falls
    let curve: Vec<Vec<f64>> = csv_rows(&out.join("recall_curve.csv"))
        .iter()
        .map(|r| r[1..].iter().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(curve.len(), 25);
    assert_eq!(curve[4][2], m["recall"]["top5"]["10m"].as_f64().unwrap());
    assert_eq!(curve[0][0], m["recall"]["top1"]["1m"].as_f64().unwrap());
    assert!(curve.windows(2).all(|w| (0..3).all(|i| w[1][i] >= w[0][i])));
    let (w, h, _) = opal::util::output::read_rgb_png(&out.join("recall_curve.png")).unwrap();
    assert!(w > 100 && h > 100);
    let (w, h, rgb) = opal::util::output::read_rgb_png(&out.join("trajectory.png")).unwrap();
    assert!(w >= 900 && h >= 800, "{w} x {h}");
    // Over the map preview, faded (0.55 of it over white): its background (245, 245, 240) shows.
    assert!(rgb.chunks(3).any(|p| p == [249, 249, 246]), "the trajectory is drawn over the map preview");
    // rotated queries: the same database, other similarities, the seed recorded
    let rot = scratch("train-eval-rot");
    ok(eval_tiny(&rot, &["--rotate-queries", "3", "-q"]));

    assert_eq!(json(&rot.join("metrics.json"))["rotate_queries"], 3);
    assert_ne!(std::fs::read(rot.join("queries.csv")).unwrap(), std::fs::read(out.join("queries.csv")).unwrap());
}

/// Read a descriptor file with pyarrow: (kind, frame, norm) per row, the list size and row count.
pub(crate) fn read_with_pyarrow(file: &Path) -> serde_json::Value {
    let py = crate::util::python();
    let code = "import sys, json, hashlib, numpy as np, pyarrow.parquet as pq\n\
        t = pq.read_table(sys.argv[1])\n\
        d = np.stack(t.column('descriptor').to_numpy(zero_copy_only=False))\n\
        print(json.dumps({'rows': t.num_rows, 'dim': t.schema.field('descriptor').type.list_size,\n\
          'kinds': t.column('kind').to_pylist(), 'frames': t.column('frame').to_pylist(),\n\
          'norms': np.linalg.norm(d, axis=1).tolist(), 'first': d[0].tolist(),\n\
          'sha256': hashlib.sha256(d.astype('<f4').tobytes()).hexdigest()}))";
    serde_json::from_str(&ok(crate::util::run(s(&py), &["-c", code, s(file)]))).unwrap()
}

#[test]
fn embed_writes_the_descriptors_that_pyarrow_reads() {
    let f = fixture();
    let file = scratch("train-embed").join("desc.parquet");
    ok(opal_train(&[
        "embed",
        "--model",
        s(tiny_run()),
        "--shards",
        s(&f.shards),
        "--set",
        "eval-00-roads00",
        "--out",
        s(&file),
        "-q",
    ]));
    let v = read_with_pyarrow(&file);
    let db = opal::tiledb::TileDb::open(&f.road_db).unwrap();
    assert_eq!(v["rows"].as_u64().unwrap() as usize, 3 + db.len());
    assert_eq!(v["dim"], 512);
    assert_eq!(v["kinds"][0], "scan");
    assert_eq!(v["kinds"][3], "tile");
    assert_eq!(v["frames"][2], 2);
    // the first row is the descriptor of scan 0 as the library computes it (batch 0 of the set)
    let device = Device::flex();
    let (_, model) = opal::train::load_model(&tiny_run().join("best"), &device).unwrap();
    let shards = ShardSet::open(&f.shards).unwrap();
    let scans: Vec<_> = (0..3).map(|k| shards.scan("00", k).unwrap()).collect();
    let ours = opal::net::retrieval::scan_descriptors(&model.valid(), &scans, 0, &device);
    let first: Vec<f64> = v["first"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert_eq!(first.len(), ours.dim);
    assert!(first.iter().zip(ours.row(0)).all(|(a, &b)| (a - b as f64).abs() < 1e-6), "pyarrow's row 0 is scan 0");
}

#[test]
fn embed_with_the_reference_weights_reproduces_the_reference_descriptor() {
    // a database of the training tiles of frames 0 and 1 only, and their scans
    let dir = scratch("train-embed-ref");
    let (two, db) = two_frames(&dir);
    let shards = dir.join("shards");
    ok(opal_build_shards(&[&db], &sample("kitti"), &two, &shards, &[]));
    let file = dir.join("desc.parquet");
    let weights = shared("opal-reference/model_parity");
    ok(opal_train(&[
        "embed",
        "--reference-weights",
        s(&weights),
        "--shards",
        s(&shards),
        "--set",
        "train-00",
        "--out",
        s(&file),
        "-q",
    ]));
    crate::util::check_schema(&file, &crate::util::root().join("schemas/descriptors.json"));
    let v = read_with_pyarrow(&file);
    assert_eq!(v["dim"], 2048);
    assert_eq!(v["kinds"], serde_json::json!(["scan", "scan", "scan", "tile", "tile"]));
    // scan 0 with all its points: the reference's pc descriptor (model_parity/activations)
    let (_, _, want) = crate::util::safetensor(&weights.join("activations.safetensors"), "pc.desc");
    let want: Vec<f32> = want.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    let got: Vec<f64> = v["first"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let worst = got.iter().zip(&want).map(|(a, b)| (a - *b as f64).abs()).fold(0.0, f64::max);
    eprintln!("reference-weights embed of scan 0: max abs diff {worst:.2e} to the reference descriptor");
    assert!(worst < 1e-5, "{worst}");
    // the same weights in the torch.save checkpoint: the same descriptors to the bit
    let from_torch = dir.join("desc-torch.parquet");
    let checkpoint = shared("opal-reference/checkpoint/opal_reference_seed0.pth.tar");
    let said = opal_train(&[
        "embed",
        "--reference-weights",
        s(&checkpoint),
        "--shards",
        s(&shards),
        "--set",
        "train-00",
        "--out",
        s(&from_torch),
    ]);
    let said = crate::util::ok_stderr(said);
    assert!(said.contains("read 221 tensors") && said.contains("skipped 20"), "{said}");
    assert_eq!(read_with_pyarrow(&from_torch)["sha256"], v["sha256"], "descriptors from the checkpoint and the shards");
}

#[test]
fn re_ranking_reorders_only_the_first_candidates_and_the_descriptor_cache_changes_nothing() {
    let cache = scratch("train-cache");
    let (plain, again, reranked) = (scratch("train-plain"), scratch("train-cached"), scratch("train-rerank"));
    let c = s(&cache);
    ok(eval_tiny(&plain, &["--descriptor-cache", c]));
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1, "one network on one database: one cache file");
    ok(eval_tiny(&again, &["--descriptor-cache", c]));
    for f in ["queries.csv", "recall_curve.csv"] {
        let read = |d: &Path| std::fs::read_to_string(d.join(f)).unwrap();
        assert_eq!(read(&plain), read(&again), "{f}: the cached descriptors are the network's");
    }
    let k = 5;
    ok(eval_tiny(&reranked, &["--descriptor-cache", c, "--rerank", &k.to_string()]));
    let (p, r) = (json(&plain.join("metrics.json")), json(&reranked.join("metrics.json")));
    assert_eq!((p["rerank"].clone(), r["rerank"].as_u64()), (serde_json::Value::Null, Some(k)));
    // the first K candidates change their order, not their set: recall@N from N = K on is the network's
    let curve = |m: &serde_json::Value| m["recall_at_n"].as_array().unwrap().clone();
    assert_eq!(curve(&p)[k as usize - 1..], curve(&r)[k as usize - 1..]);
    // the baselines rank as their authors do, re-ranking asked or not
    let both = scratch("train-rerank-both");
    ok(eval_tiny(&both, &["--methods", "opal,building2", "--rerank", "5"]));
    assert_eq!(json(&both.join("building2/metrics.json"))["rerank"], serde_json::Value::Null);
    assert_eq!(json(&both.join("opal/metrics.json"))["recall"], r["recall"]);
}
