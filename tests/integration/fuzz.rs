//! A fuzz harness that stays: the real samples (a PBF, as it is and with its blobs inflated, and an XML extract, a scan and its labels,
//! a trajectory, a tile database's Parquet file and manifest, a shard set's scan shard and
//! manifest) mutated thousands of times, each mutation read back by the library's readers, which
//! must return a result or a clean error: no panic, no hang. Seeded; bounded by
//! `OPAL_FUZZ_SECONDS` (default 100 s in `make test`), seeded by `OPAL_FUZZ_SEED` (default 1);
//! `scripts/fuzz` runs it for longer. It prints the counts per target.

use crate::util::{ok, opal_build, opal_build_shards, sample, scratch};
use opal::util::rng::Rng;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A case that takes longer than this is a hang: the harness prints it and aborts.
const HANG_S: u64 = 60;

/// One mutation of `bytes`: bit flips, a span overwritten, deleted, duplicated or inserted, a
/// truncation, or (for text) a number replaced by a hostile one or a byte-order mark added.
fn mutate(bytes: &[u8], text: bool, rng: &mut Rng) -> Vec<u8> {
    let mut v = bytes.to_vec();
    let n = v.len().max(1);
    let at = |rng: &mut Rng| rng.below(n as u64) as usize;
    let span = |rng: &mut Rng| 1 + rng.below(64.min(n as u64)) as usize;
    match rng.below(if text { 9 } else { 7 }) {
        0 => {
            for _ in 0..1 + rng.below(8) {
                let i = at(rng);
                if i < v.len() {
                    v[i] ^= 1 << rng.below(8);
                }
            }
        }
        1 => {
            let (i, k) = (at(rng), span(rng));
            for b in v.iter_mut().skip(i).take(k) {
                *b = rng.below(256) as u8;
            }
        }
        2 => v.truncate(at(rng)),
        3 => {
            let (i, k) = (at(rng), span(rng));
            v.drain(i.min(v.len())..(i + k).min(v.len()));
        }
        4 => {
            let (i, k) = (at(rng), span(rng));
            let piece: Vec<u8> = v[i.min(v.len())..(i + k).min(v.len())].to_vec();
            let j = at(rng).min(v.len());
            v.splice(j..j, piece);
        }
        5 => {
            let j = at(rng).min(v.len());
            let piece: Vec<u8> = (0..span(rng)).map(|_| rng.below(256) as u8).collect();
            v.splice(j..j, piece);
        }
        6 => v.truncate(v.len() / 16 * 16 + rng.below(16) as usize),
        7 => {
            // a number replaced by a hostile one
            let hostile = ["NaN", "inf", "-inf", "1e308", "-1e308", "", "-", "99999999999999999999", "0x10"];
            let starts: Vec<usize> =
                (1..v.len()).filter(|&i| v[i].is_ascii_digit() && !v[i - 1].is_ascii_digit()).collect();
            if !starts.is_empty() {
                let i = starts[rng.below(starts.len() as u64) as usize];
                let end = (i..v.len()).find(|&j| !(v[j].is_ascii_digit() || v[j] == b'.')).unwrap_or(v.len());
                let h = hostile[rng.below(hostile.len() as u64) as usize].as_bytes().to_vec();
                v.splice(i..end, h);
            }
        }
        _ => v.splice(0..0, *b"\xef\xbb\xbf").for_each(drop),
    }
    v
}

/// The readers of one target: a result or a clean error (the message).
type Reader = Box<dyn Fn(&Path) -> Result<(), String>>;

/// A target: a sample file, whether it is text, and the readers of a mutated copy at `path`.
struct Target {
    name: &'static str,
    original: PathBuf,
    text: bool,
    /// Where the mutated copy goes (the file the readers open).
    path: PathBuf,
    read: Reader,
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// A protobuf message's fields: (number, varint value or length-delimited bytes).
fn fields(mut m: &[u8]) -> Vec<(u64, u64, &[u8])> {
    fn varint(m: &mut &[u8]) -> u64 {
        let (mut v, mut shift) = (0u64, 0);
        loop {
            let b = m[0];
            *m = &m[1..];
            v |= u64::from(b & 0x7f) << shift;
            shift += 7;
            if b & 0x80 == 0 {
                return v;
            }
        }
    }
    let mut out = Vec::new();
    while !m.is_empty() {
        let key = varint(&mut m);
        match key & 7 {
            0 => out.push((key >> 3, varint(&mut m), &[][..])),
            2 => {
                let n = varint(&mut m) as usize;
                out.push((key >> 3, 0, &m[..n]));
                m = &m[n..];
            }
            t => panic!("wire type {t} in the sample"),
        }
    }
    out
}

/// The PBF `bytes` with every blob stored raw (inflated), so that mutations reach the blocks
/// themselves instead of mostly breaking the zlib streams.
fn inflated_pbf(mut bytes: &[u8]) -> Vec<u8> {
    use std::io::Read;
    let mut out = Vec::new();
    while !bytes.is_empty() {
        let n = u32::from_be_bytes(bytes[..4].try_into().unwrap()) as usize;
        let header = fields(&bytes[4..4 + n]);
        let kind = std::str::from_utf8(header.iter().find(|f| f.0 == 1).unwrap().2).unwrap();
        let size = header.iter().find(|f| f.0 == 3).unwrap().1 as usize;
        let blob = &bytes[4 + n..4 + n + size];
        let mut raw = Vec::new();
        match fields(blob).iter().find(|f| f.0 == 1 || f.0 == 3).unwrap() {
            (1, _, data) => raw.extend_from_slice(data),
            (_, _, zlib) => drop(flate2::read::ZlibDecoder::new(*zlib).read_to_end(&mut raw).unwrap()),
        }
        crate::pbf::file_block(kind, &raw, &mut out);
        bytes = &bytes[4 + n + size..];
    }
    out
}

#[test]
fn mutated_inputs_give_results_or_clean_errors_never_panics() {
    let seconds: u64 = std::env::var("OPAL_FUZZ_SECONDS").ok().and_then(|v| v.parse().ok()).unwrap_or(100);
    let seed: u64 = std::env::var("OPAL_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
    let dir = scratch("fuzz");
    // as the binaries do: the panics the PBF reader catches itself are not printed
    opal::map::osm::quiet_reader_panics();
    // a small road database and a shard set of the 3 labelled frames, to mutate
    let start = dir.join("kitti_00.csv");
    let csv = std::fs::read_to_string(sample("kitti/kitti_00.csv")).unwrap();
    std::fs::write(&start, csv.lines().take(4).collect::<Vec<_>>().join("\n") + "\n").unwrap();
    let db = dir.join("roads");
    let osm = sample("osm/ira_kitti_00.osm");
    let (osm_s, start_s, db_s) = (osm.to_str().unwrap(), start.to_str().unwrap(), db.to_str().unwrap());
    ok(opal_build(&["tiles", "--osm", osm_s, "--mode", "db", "--around", start_s, "--margin", "20", "--out", db_s]));
    let shards = dir.join("shards");
    ok(opal_build_shards(&[&db], &sample("kitti"), &sample("kitti/kitti_00.csv"), &shards, &[]));
    let m = opal::tiledb::read_manifest(&db).unwrap();
    let sm = opal::shards::read_manifest(&shards).unwrap();
    let scan_shard = sm.shards.iter().find(|e| e.kind == opal::shards::ShardKind::Scan).unwrap().name.clone();

    // each mutated file goes into a copy of its folder, so the readers see it in place
    let copy = |name: &str, from: &Path| -> PathBuf {
        let to = dir.join(name);
        std::fs::create_dir_all(&to).unwrap();
        for e in std::fs::read_dir(from).unwrap().flatten() {
            if e.path().is_file() {
                std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
            }
        }
        to
    };
    let (db_copy, shards_copy) = (copy("db-copy", &db), copy("shards-copy", &shards));
    let pbf = sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
    let inflated = dir.join("inflated.osm.pbf");
    std::fs::write(&inflated, inflated_pbf(&std::fs::read(&pbf).unwrap())).unwrap();
    let (a, b) = (opal::map::osm::read(&pbf).unwrap(), opal::map::osm::read(&inflated).unwrap());
    assert_eq!((a.ways.len(), a.coords.len()), (b.ways.len(), b.coords.len()), "the inflated PBF holds the same map");
    let labels = sample("kitti/sequences/00/labels/000000.label");
    let bin = sample("kitti/sequences/00/velodyne/000000.bin");
    let scan_case = |bin: &Path, label: &Path| -> Result<(), String> {
        let points = opal::scan::lidar::read_bin(bin).map_err(err)?;
        let raw = opal::scan::lidar::read_labels(label, points.len()).map_err(err)?;
        opal::scan::lidar::process(&points, Some((&raw, label)), Default::default()).map(drop).map_err(err)
    };
    let targets: Vec<Target> = vec![
        Target {
            name: "PBF",
            original: pbf.clone(),
            text: false,
            path: dir.join("m.osm.pbf"),
            read: Box::new(|p| opal::map::osm::read(p).map(drop).map_err(err)),
        },
        Target {
            name: "PBF inflated",
            original: inflated.clone(),
            text: false,
            path: dir.join("mi.osm.pbf"),
            read: Box::new(|p| opal::map::osm::read(p).map(drop).map_err(err)),
        },
        Target {
            name: "XML",
            original: osm.clone(),
            text: true,
            path: dir.join("m.osm"),
            read: Box::new(|p| opal::map::osm::read(p).map(drop).map_err(err)),
        },
        Target {
            name: "scan .bin",
            original: bin.clone(),
            text: false,
            path: dir.join("000000.bin"),
            read: Box::new(move |p| scan_case(p, &labels)),
        },
        Target {
            name: "scan .label",
            original: sample("kitti/sequences/00/labels/000000.label"),
            text: false,
            path: dir.join("000000.label"),
            read: Box::new(move |p| scan_case(&bin, p)),
        },
        Target {
            name: "trajectory CSV",
            original: sample("kitti/kitti_00.csv"),
            text: true,
            path: dir.join("kitti_07.csv"),
            read: Box::new(|p| {
                let pos = opal::geo::positions::read_csv(p, "07", false).map_err(err)?;
                opal::geo::positions::read_headings(p).map_err(err)?;
                let anchor = opal::geo::positions::Anchor::parse(p.to_str().unwrap());
                assert!(pos.iter().all(|q| q.lat.is_finite() && q.lon.is_finite()), "a position that is no number");
                anchor.map(drop).map_err(err)
            }),
        },
        Target {
            name: "sensor CSV",
            original: sample("sensors/kitti_hdl64e_s2.csv"),
            text: true,
            path: dir.join("sensor.csv"),
            read: Box::new(|p| opal::sim::sensor::Sensor::read_csv(p).map(drop).map_err(err)),
        },
        Target {
            name: "tile Parquet",
            original: db.join(&m.files[0].name),
            text: false,
            path: db_copy.join(&m.files[0].name),
            read: Box::new(move |p| {
                let db = opal::tiledb::TileDb::open(p.parent().unwrap()).map_err(err)?;
                let read = db.iter().try_for_each(|t| t.map(drop)).map_err(err);
                read
            }),
        },
        Target {
            name: "tile manifest",
            original: db.join("manifest.json"),
            text: true,
            path: db_copy.join("manifest.json"),
            read: Box::new(|p| opal::tiledb::TileDb::open(p.parent().unwrap()).map(drop).map_err(err)),
        },
        Target {
            name: "scan shard",
            original: shards.join(&scan_shard),
            text: false,
            path: shards_copy.join(&scan_shard),
            read: Box::new(|p| {
                let set = opal::shards::ShardSet::open(p.parent().unwrap()).map_err(err)?;
                (0..3).try_for_each(|f| set.scan("00", f).map(drop)).map_err(err)
            }),
        },
        Target {
            name: "shard manifest",
            original: shards.join("manifest.json"),
            text: true,
            path: shards_copy.join("manifest.json"),
            read: Box::new(|p| opal::shards::ShardSet::open(p.parent().unwrap()).map(drop).map_err(err)),
        },
    ];
    let originals: Vec<Vec<u8>> = targets.iter().map(|t| std::fs::read(&t.original).unwrap()).collect();

    // the watchdog: a case running past HANG_S is a hang
    let started = Arc::new(AtomicU64::new(0));
    let case_id = Arc::new(AtomicU64::new(0));
    let t0 = Instant::now();
    {
        let (started, case_id) = (started.clone(), case_id.clone());
        std::thread::spawn(move || loop {
            std::thread::sleep(Duration::from_secs(1));
            let s = started.load(Ordering::Relaxed);
            if s > 0 && t0.elapsed().as_secs().saturating_sub(s) > HANG_S {
                eprintln!("fuzz: case {} (seed {seed}) ran past {HANG_S} s: a hang", case_id.load(Ordering::Relaxed));
                std::process::abort();
            }
        });
    }
    let mut rng = Rng::new(seed);
    let mut counts = vec![(0usize, 0usize); targets.len()];
    let mut panics = Vec::new();
    let mut case = 0u64;
    while t0.elapsed().as_secs() < seconds {
        let k = (case % targets.len() as u64) as usize;
        let t = &targets[k];
        let bytes = mutate(&originals[k], t.text, &mut rng);
        std::fs::write(&t.path, &bytes).unwrap();
        case_id.store(case, Ordering::Relaxed);
        started.store(t0.elapsed().as_secs().max(1), Ordering::Relaxed);
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (t.read)(&t.path))) {
            Ok(Ok(())) => counts[k].0 += 1,
            Ok(Err(e)) => {
                assert!(!e.trim().is_empty(), "{}: an empty error message", t.name);
                counts[k].1 += 1
            }
            Err(_) => {
                let keep = dir.join(format!("panic-{case}-{}", t.path.file_name().unwrap().to_string_lossy()));
                std::fs::write(&keep, &bytes).unwrap();
                panics.push(format!("{}: case {case}, input kept as {}", t.name, keep.display()));
            }
        }
        started.store(0, Ordering::Relaxed);
        // the next case of this target starts from the original
        std::fs::write(&t.path, &originals[k]).unwrap();
        case += 1;
    }
    for (t, (good, errors)) in targets.iter().zip(&counts) {
        println!("fuzz: {:15} {:6} mutations: {good} read, {errors} clean errors", t.name, good + errors);
    }
    println!("fuzz: {case} mutations in {:.0} s (seed {seed}), {} panics", t0.elapsed().as_secs_f64(), panics.len());
    assert!(panics.is_empty(), "{panics:#?}");
}
