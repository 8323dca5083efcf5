//! `opal-train index` and `opal-train locate`: the index of the demo road database against the
//! shard-set evaluation's descriptors, locating the real labelled frames against `eval`'s
//! ranking, resuming an interrupted build, and bad input.

use crate::train::{csv_rows, fixture, tiny_run};
use crate::util::{fails_with, ok, ok_stderr, opal_train, python, sample, scratch};
use arrow_array::{Array, FixedSizeListArray, Float32Array, Float64Array, StringArray, UInt64Array};
use burn::prelude::Device;
use opal::index::format::{read_descriptors, read_manifest, read_positions};
use opal::index::Index;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The index of the fixture's road database by the tiny run's network, and the `embed` file of
/// the evaluation set of that database.
struct Indexed {
    index: PathBuf,
    embed: PathBuf,
}

fn indexed() -> &'static Indexed {
    static I: OnceLock<Indexed> = OnceLock::new();
    I.get_or_init(|| {
        let (f, dir) = (fixture(), scratch("locate-index"));
        let index = dir.join("index");
        let stderr =
            ok_stderr(opal_train(&["index", "--model", s(tiny_run()), "--tiles", s(&f.road_db), "--out", s(&index)]));
        assert!(stderr.contains("1 parts written, 0 kept"), "{stderr}");
        let embed = dir.join("embed.parquet");
        let args = ["embed", "--model", s(tiny_run()), "--shards", s(&f.shards), "--set", "eval-00-roads00"];
        ok(opal_train(&[&args[..], &["--out", s(&embed), "-q"]].concat()));
        Indexed { index, embed }
    })
}

/// The rows of an `embed` file: kind, tile_id, [lat, lon, east, north] and the descriptor.
type EmbedRow = (String, Option<u64>, [Option<f64>; 4], Vec<f32>);

fn read_embed(path: &Path) -> Vec<EmbedRow> {
    let mut out = Vec::new();
    for b in opal::util::parquet::open(path).unwrap().build().unwrap() {
        let b = b.unwrap();
        let col = |n: &str| b.column_by_name(n).unwrap().clone();
        let kinds = col("kind");
        let kinds = kinds.as_any().downcast_ref::<StringArray>().unwrap();
        let ids = col("tile_id");
        let ids = ids.as_any().downcast_ref::<UInt64Array>().unwrap();
        let pos: Vec<_> = ["lat", "lon", "east", "north"].iter().map(|n| col(n)).collect();
        let pos: Vec<&Float64Array> = pos.iter().map(|c| c.as_any().downcast_ref::<Float64Array>().unwrap()).collect();
        let desc = col("descriptor");
        let desc = desc.as_any().downcast_ref::<FixedSizeListArray>().unwrap();
        for i in 0..b.num_rows() {
            let d = desc.value(i);
            let d = d.as_any().downcast_ref::<Float32Array>().unwrap().values().to_vec();
            let p = [0, 1, 2, 3].map(|k| pos[k].is_valid(i).then(|| pos[k].value(i)));
            out.push((kinds.value(i).to_string(), ids.is_valid(i).then(|| ids.value(i)), p, d));
        }
    }
    out
}

#[test]
fn the_index_holds_the_bits_of_the_evaluations_tile_descriptors_and_their_positions() {
    let i = indexed();
    let m = read_manifest(&i.index).unwrap();
    assert!(m.complete);
    let db = opal::tiledb::TileDb::open(&fixture().road_db).unwrap();
    assert_eq!((m.tiles, m.databases[0].name.as_str(), m.databases[0].tiles), (db.len(), "roads00", db.len()));
    assert_eq!(m.databases[0].files_sha256, vec![db.manifest.files[0].sha256.clone()]);
    // the model identity is the network's, however it is read
    let (_, model) = opal::train::load_model(&tiny_run().join("best"), &Device::flex()).unwrap();
    assert_eq!(m.model.sha256, opal::net::exchange::fingerprint(&model).unwrap());
    let names = vec!["roads00".to_string()];
    let part = i.index.join(&m.parts[0].name);
    let (tiles, desc) = (read_positions(&part, &names).unwrap(), read_descriptors(&part, 512).unwrap());
    // the embed file: 3 scans with their trajectory positions, then the database's tiles
    let rows = read_embed(&i.embed);
    assert_eq!(rows.len(), 3 + db.len());
    assert!(rows[..3].iter().all(|r| r.0 == "scan" && r.1.is_none() && r.2.iter().all(Option::is_some)));
    for (k, (row, meta)) in rows[3..].iter().zip(db.metas()).enumerate() {
        assert_eq!((row.1, tiles[k].tile_id), (Some(meta.tile_id), meta.tile_id), "tile {k}");
        let p = [tiles[k].lat, tiles[k].lon, tiles[k].east, tiles[k].north];
        assert_eq!(p, [meta.lat, meta.lon, meta.east, meta.north]);
        assert_eq!(row.2, p.map(Some), "embed's position of tile {k}");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&row.3), bits(&desc[k * 512..(k + 1) * 512]), "descriptor of tile {k}");
    }
    // the float32 store is the parts' descriptors, and pyarrow reads the part (GeoParquet points)
    let store = std::fs::read(i.index.join("descriptors.f32")).unwrap();
    assert_eq!(store, desc.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>());
    // the building store is the database's building rays, in index order
    let rays: Vec<u8> = db
        .read_range(0..db.len())
        .unwrap()
        .iter()
        .flat_map(|t| t.building_rays)
        .flat_map(|v| v.to_le_bytes())
        .collect();
    assert_eq!(std::fs::read(i.index.join("buildings.f32")).unwrap(), rays);
    assert_eq!(m.building_store.as_ref().map(|b| (b.rows, b.bytes)), Some((db.len(), rays.len() as u64)));
    let code = "import sys, json, pyarrow.parquet as pq; f = pq.ParquetFile(sys.argv[1]); t = f.read(); \
                print(json.dumps({'rows': t.num_rows, 'geo': json.loads(f.metadata.metadata[b'geo']), \
                'dim': t.schema.field('descriptor').type.list_size, 'wkb': len(t.column('geometry')[0].as_py())}))";
    let v: serde_json::Value =
        serde_json::from_str(&ok(crate::util::run(s(&python()), &["-c", code, s(&part)]))).unwrap();
    assert_eq!(
        (v["rows"].as_u64(), v["dim"].as_u64(), v["wkb"].as_u64()),
        (Some(db.len() as u64), Some(512), Some(21))
    );
    assert_eq!(v["geo"]["columns"]["geometry"]["geometry_types"][0], "Point");
}

/// The tile ids of the top-k per scan of a `locate` CSV, with their similarities.
fn located(csv: &Path) -> Vec<Vec<(u64, f32)>> {
    let mut out: Vec<Vec<(u64, f32)>> = Vec::new();
    for r in csv_rows(csv) {
        let frame: usize = r[1].parse().unwrap();
        if out.len() <= frame {
            out.resize(frame + 1, Vec::new());
        }
        out[frame].push((r[4].parse().unwrap(), r[10].parse().unwrap()));
    }
    out
}

#[test]
fn locate_on_the_real_labelled_frames_gives_evals_top_k_and_recall() {
    // the shipped (trained) network: the tiny run's similarities differ by float32 rounding only
    let (f, dir) = (fixture(), scratch("locate-frames"));
    let model = sample(crate::util::SHIPPED_MODEL);
    let index = dir.join("index");
    ok(opal_train(&["index", "--model", s(&model), "--tiles", s(&f.road_db), "--out", s(&index), "-q"]));
    let embed = dir.join("embed.parquet");
    let args = ["embed", "--model", s(&model), "--shards", s(&f.shards), "--set", "eval-00-roads00"];
    ok(opal_train(&[&args[..], &["--out", s(&embed), "-q"]].concat()));
    // eval's ranking: its top_k over the set's descriptors (those of the embed file)
    let rows = read_embed(&embed);
    let flat = |r: &[EmbedRow]| opal::net::retrieval::Descriptors {
        dim: 512,
        values: r.iter().flat_map(|r| r.3.clone()).collect(),
    };
    let (queries, db) = (flat(&rows[..3]), flat(&rows[3..]));
    let expected = opal::net::retrieval::top_k(&queries, &db, 5, &Device::flex());
    let ids: Vec<u64> = rows[3..].iter().map(|r| r.1.unwrap()).collect();
    let eval_dir = dir.join("eval");
    let args = ["eval", "--model", s(&model), "--shards", s(&f.shards), "--set", "eval-00-roads00", "--map"];
    let eval_table = ok(opal_train(&[&args[..], &[s(&f.road_db), "--out", s(&eval_dir), "-q"]].concat()));
    let (root, trajectory) = (sample("kitti"), sample("kitti/kitti_00.csv"));
    let scans = ["--scans", s(&root), "--sequences", "00", "--trajectory", s(&trajectory)];
    // exact search, the compact codes with every tile a candidate, and with 25 of the 94 (the
    // recall table reads the top 25)
    for (name, extra) in
        [("exact", &["--exact"][..]), ("compact", &[][..]), ("compact-25", &["--candidates", "25"][..])]
    {
        let csv = dir.join(format!("{name}.csv"));
        let args = ["locate", "--index", s(&index), "--model", s(&model)];
        let table = ok(opal_train(&[&args[..], &scans, extra, &["--out", s(&csv)]].concat()));
        assert_eq!(table, eval_table, "{name}: the recall table is eval's");
        let got = located(&csv);
        assert_eq!(got.len(), 3);
        for (q, (g, e)) in got.iter().zip(&expected).enumerate() {
            let want: Vec<u64> = e.iter().map(|&(row, _)| ids[row]).collect();
            assert_eq!(g.iter().map(|r| r.0).collect::<Vec<_>>(), want, "{name}: scan {q}");
            for (a, b) in g.iter().zip(e) {
                assert!((a.1 - b.1).abs() <= 1e-6, "{name}: scan {q}: similarity {} against {}", a.1, b.1);
            }
        }
        let errors: Vec<f64> = csv_rows(&csv).iter().map(|r| r[13].parse().unwrap()).collect();
        assert!(errors.iter().all(|e| e.is_finite() && *e >= 0.0 && *e < 60.0), "{errors:?}");
    }
    // re-ranked by the buildings, locate ranks as eval does
    let args = ["eval", "--model", s(&model), "--shards", s(&f.shards), "--set", "eval-00-roads00", "--rerank", "5"];
    let eval_reranked = ok(opal_train(&[&args[..], &["--out", s(&dir.join("eval-rerank")), "-q"]].concat()));
    let csv = dir.join("rerank.csv");
    let args = ["locate", "--index", s(&index), "--model", s(&model), "--exact", "--rerank", "5"];
    assert_eq!(ok(opal_train(&[&args[..], &scans, &["--out", s(&csv)]].concat())), eval_reranked);
    // one scan file with its labels, to GeoJSON and Parquet
    let scan = sample("kitti/sequences/00/velodyne/000001.bin");
    let labels = sample("kitti/sequences/00/labels/000001.label");
    for out in [dir.join("one.geojson"), dir.join("one.parquet")] {
        let args = ["locate", "--index", s(&index), "--model", s(&model), "--scan", s(&scan)];
        ok(opal_train(&[&args[..], &["--labels", s(&labels), "--top-k", "3", "--out", s(&out), "-q"]].concat()));
    }
    let geo: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("one.geojson")).unwrap()).unwrap();
    let features = geo["features"].as_array().unwrap();
    assert_eq!(features.len(), 3);
    assert_eq!(
        (features[0]["properties"]["frame"].as_i64(), features[2]["properties"]["rank"].as_i64()),
        (Some(1), Some(3))
    );
    let n: usize =
        opal::util::parquet::open(&dir.join("one.parquet")).unwrap().metadata().file_metadata().num_rows() as usize;
    assert_eq!(n, 3);
}

#[test]
fn an_interrupted_index_resumes_from_its_finished_parts() {
    let (f, dir) = (fixture(), scratch("locate-resume"));
    let index = dir.join("index");
    let args =
        ["index", "--model", s(tiny_run()), "--tiles", s(&f.road_db), "--part-tiles", "40", "--out", s(&index), "-q"];
    ok(opal_train(&args));
    let first = read_manifest(&index).unwrap();
    assert_eq!(first.parts.iter().map(|p| p.rows).collect::<Vec<_>>(), vec![40, 40, first.tiles - 80]);
    // as a kill would leave it: the last part missing, the manifest not complete
    std::fs::remove_file(index.join(&first.parts[2].name)).unwrap();
    let mut m = first.clone();
    m.complete = false;
    m.parts.truncate(2);
    opal::index::format::write_manifest(&index, &m).unwrap();
    let stderr = ok_stderr(opal_train(&args[..args.len() - 1]));
    assert!(stderr.contains("1 parts written, 2 kept"), "{stderr}");
    assert_eq!(read_manifest(&index).unwrap(), first, "the resumed index is the uninterrupted one");
    // another network's index is not overwritten
    let shipped = sample(crate::util::SHIPPED_MODEL);
    let other = ["index", "--model", s(&shipped), "--tiles", s(&f.road_db), "--out", s(&index)];
    fails_with(opal_train(&other), &["index.json", "an index of another network", "remove it"]);
    assert_eq!(read_manifest(&index).unwrap(), first);
}

#[test]
fn bad_input_to_index_and_locate_is_one_clear_error() {
    let (f, i, dir) = (fixture(), indexed(), scratch("locate-bad"));
    let out = dir.join("r.csv");
    let shipped = sample(crate::util::SHIPPED_MODEL);
    let scan = sample("kitti/sequences/00/velodyne/000000.bin");
    // an index made with another network
    let args = ["locate", "--index", s(&i.index), "--model", s(&shipped), "--scan", s(&scan), "--out", s(&out)];
    fails_with(opal_train(&args), &["index.json", "another network", "opal-train index"]);
    // a scan file that is no whole number of points
    let short = dir.join("000007.bin");
    std::fs::write(&short, [0u8; 10]).unwrap();
    let args = ["locate", "--index", s(&i.index), "--model", s(tiny_run()), "--scan", s(&short), "--out", s(&out)];
    fails_with(opal_train(&args), &["000007.bin", "10 bytes", "16-byte points"]);
    // an empty index, an incomplete one, and a results file of an unknown kind
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let mut m = read_manifest(&i.index).unwrap();
    (m.tiles, m.parts) = (0, Vec::new());
    opal::index::format::write_manifest(&empty, &m).unwrap();
    let args = ["locate", "--index", s(&empty), "--model", s(tiny_run()), "--scan", s(&scan), "--out", s(&out)];
    fails_with(opal_train(&args), &["empty/index.json", "holds no tiles"]);
    m.complete = false;
    opal::index::format::write_manifest(&empty, &m).unwrap();
    assert!(Index::open(&empty).err().unwrap().to_string().contains("incomplete"));
    let args = ["locate", "--index", s(&i.index), "--model", s(tiny_run()), "--scan", s(&scan), "--out", "r.txt"];
    fails_with(opal_train(&args), &["r.txt", ".csv, .parquet or .geojson"]);
    assert!(!out.exists(), "nothing written");
    // a database named twice, and a missing one
    let twice = ["index", "--model", s(tiny_run()), "--tiles", s(&f.road_db), "--tiles", s(&f.road_db)];
    fails_with(
        opal_train(&[&twice[..], &["--out", s(&dir.join("i2"))]].concat()),
        &["two databases named \"roads00\""],
    );
    let (nowhere, i3) = (dir.join("nowhere"), dir.join("i3"));
    let missing = ["index", "--model", s(tiny_run()), "--tiles", s(&nowhere), "--out", s(&i3)];
    fails_with(opal_train(&missing), &["nowhere/manifest.json"]);
    for sub in ["index", "locate"] {
        assert!(ok(opal_train(&[sub, "--help"])).contains("--out"), "{sub} --help");
    }
}

/// `path` with the byte at its middle flipped.
fn flip_a_byte(path: &Path) {
    let mut bytes = std::fs::read(path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    std::fs::write(path, bytes).unwrap();
}

/// A copy of the files of the index folder `from` in `to`.
fn copy_index(from: &Path, to: &Path) -> PathBuf {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
    to.to_path_buf()
}

#[test]
fn a_scan_with_too_few_points_is_named_and_never_answered_silently() {
    let (i, dir) = (indexed(), scratch("locate-sparse"));
    let out = dir.join("r.csv");
    let locate = |scan: &Path, extra: &[&str]| {
        let args = ["locate", "--index", s(&i.index), "--model", s(tiny_run()), "--scan", s(scan), "--out", s(&out)];
        opal_train(&[&args[..], extra].concat())
    };
    // an empty scan, and one of NaN and infinite points: no point is left after the filter
    let empty = dir.join("000003.bin");
    std::fs::write(&empty, []).unwrap();
    let bad = dir.join("000004.bin");
    let points = [[f32::NAN, 1.0, 0.0, 0.5], [f32::INFINITY, 0.0, 0.0, 0.5], [3.0, f32::NEG_INFINITY, 0.0, 0.5]];
    std::fs::write(&bad, points.as_flattened().iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    for scan in [&empty, &bad] {
        let name = scan.file_name().unwrap().to_str().unwrap();
        let stderr = ok_stderr(locate(scan, &[]));
        assert!(stderr.contains(&format!("warning: {}: 0 points after the filter", s(scan))), "{stderr}");
        let rows = csv_rows(&out);
        assert!(rows.len() == 5 && rows.iter().all(|r| r[2] == "0"), "{name}: the points column: {rows:?}");
        fails_with(locate(scan, &["--min-points", "1"]), &[name, "0 points after the filter, fewer than the 1"]);
    }
    // a real scan: no warning, and its points in every row
    let real = sample("kitti/sequences/00/velodyne/000000.bin");
    let stderr = ok_stderr(locate(&real, &["--min-points", "1000"]));
    assert!(!stderr.contains("warning"), "{stderr}");
    let points: Vec<usize> = csv_rows(&out).iter().map(|r| r[2].parse().unwrap()).collect();
    assert!(points.len() == 5 && points.iter().all(|&p| p == points[0] && p > 100_000), "{points:?}");
}

#[test]
fn locate_and_verify_refuse_an_index_whose_files_differ_from_its_manifest() {
    let (i, dir) = (indexed(), scratch("locate-verify"));
    let scan = sample("kitti/sequences/00/velodyne/000000.bin");
    let out = dir.join("r.csv");
    let locate = |index: &Path| {
        let args = ["locate", "--index", s(index), "--model", s(tiny_run()), "--scan", s(&scan), "--out", s(&out)];
        opal_train(&[&args[..], &["-q"]].concat())
    };
    let verified = ok(opal_train(&["verify", s(&i.index)]));
    let m = read_manifest(&i.index).unwrap();
    let files = opal::index::format::listed_files(&m).len();
    assert_eq!(files, m.parts.len() + 4, "the parts, the codes and their projection, the two stores");
    assert!(verified.contains(&format!("{} tiles, {files} files", m.tiles)), "{verified}");
    // a flipped byte in the compact codes, a descriptor part or the building store: both refuse
    for name in ["compact.parquet", m.parts[0].name.as_str(), "buildings.f32", "projection.parquet"] {
        let damaged = copy_index(&i.index, &dir.join(format!("damaged-{name}")));
        flip_a_byte(&damaged.join(name));
        fails_with(locate(&damaged), &[name, "checksum mismatch"]);
        fails_with(opal_train(&["verify", s(&damaged)]), &[name, "checksum mismatch"]);
    }
    // the float32 store: locate checks its size only (a search reads a few rows of it), verify all
    let store = copy_index(&i.index, &dir.join("damaged-store"));
    flip_a_byte(&store.join("descriptors.f32"));
    ok(locate(&store));
    fails_with(opal_train(&["verify", s(&store)]), &["descriptors.f32", "checksum mismatch"]);
    let f = std::fs::OpenOptions::new().write(true).open(store.join("descriptors.f32")).unwrap();
    f.set_len(m.float_store.as_ref().unwrap().bytes - 4).unwrap();
    fails_with(locate(&store), &["descriptors.f32", "bytes, index.json says"]);
}

#[test]
fn an_index_of_the_reference_network_has_the_schema_and_one_identity_from_either_file() {
    // a database of the training tiles of frames 0 and 1
    let dir = scratch("locate-reference");
    let (_, db) = crate::train::two_frames(&dir);
    let shards = crate::util::shared("opal-reference/model_parity");
    let index = dir.join("index");
    ok(opal_train(&["index", "--reference-weights", s(&shards), "--tiles", s(&db), "--out", s(&index), "-q"]));
    let m = read_manifest(&index).unwrap();
    crate::util::check_schema(&index.join(&m.parts[0].name), &crate::util::root().join("schemas/index.json"));
    assert_eq!((m.tiles, m.model.descriptor_dim, m.compact.as_ref().unwrap().dims), (2, 2048, 256));
    // the torch.save checkpoint holds the same weights: the index is its network's too
    let checkpoint = crate::util::shared("opal-reference/checkpoint/opal_reference_seed0.pth.tar");
    let scan = sample("kitti/sequences/00/velodyne/000000.bin");
    let out = dir.join("r.csv");
    let args = ["locate", "--index", s(&index), "--reference-weights", s(&checkpoint), "--scan", s(&scan)];
    ok(opal_train(&[&args[..], &["--top-k", "2", "--out", s(&out), "-q"]].concat()));
    assert_eq!(csv_rows(&out).len(), 2);
}
