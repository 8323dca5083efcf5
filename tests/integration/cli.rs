//! The `opal-build` command line: help, argument forms, and one clear error line, a non-zero
//! exit and no output file for every kind of bad input.

use crate::readers::{square, write_xml};
use crate::util::{opal_build, sample, scratch, Ran};
use std::path::{Path, PathBuf};

const KA_PBF: &str = "osm/ira_2011_09_26_drive_0005_sync.osm.pbf";
const KA_ORIGIN: &str = "49.0113,8.4231";

/// `tiles --osm OSM --origin ORIGIN --bbox BBOX --mosaic MOSAIC`.
pub(crate) fn tiles(osm: &Path, origin: &str, bbox: &str, mosaic: &Path) -> Ran {
    opal_build(&[
        "tiles",
        "--osm",
        osm.to_str().unwrap(),
        "--origin",
        origin,
        "--bbox",
        bbox,
        "--mosaic",
        mosaic.to_str().unwrap(),
    ])
}

/// Assert a failed run of case `case`: exit ≠ 0, exactly one stderr line containing every
/// `needle`, and no file left in `dir` but the inputs.
fn assert_fails(case: &str, out: &Ran, dir: &Path, inputs: &[PathBuf], needles: &[&str]) {
    let stderr = out.stderr_text();
    assert!(!out.status.success(), "{case}: expected a failure\n{}", out.context());
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{case}: one error line\n{}", out.context());
    assert!(lines[0].starts_with("opal-build: error: "), "{case}\n{}", out.context());
    for n in needles {
        assert!(lines[0].contains(n), "{case}: the error line lacks {n:?}\n{}", out.context());
    }
    let left: Vec<PathBuf> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).filter(|p| !inputs.contains(p)).collect();
    assert!(left.is_empty(), "{case}: files left behind: {left:?}");
}

#[test]
fn every_command_has_help() {
    for args in [&["--help"][..], &["tiles", "--help"], &["help", "tiles"]] {
        let out = opal_build(args);
        assert!(out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"), "{args:?}");
    }
}

#[test]
fn negative_bbox_is_accepted_in_both_forms_and_output_is_deterministic() {
    let dir = scratch("cli-bbox");
    let (a, b) = (dir.join("a.png"), dir.join("b.png"));
    let osm = sample(KA_PBF);
    let o1 = tiles(&osm, KA_ORIGIN, "-300,-300,300,300", &a);
    assert!(o1.status.success(), "{}", String::from_utf8_lossy(&o1.stderr));
    let o2 = opal_build(&[
        "tiles",
        "--osm",
        osm.to_str().unwrap(),
        &format!("--origin={KA_ORIGIN}"),
        "--bbox=-300,-300,300,300",
        "--mosaic",
        b.to_str().unwrap(),
    ]);
    assert!(o2.status.success(), "{}", String::from_utf8_lossy(&o2.stderr));
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "same input, same bytes");
    let summary = String::from_utf8_lossy(&o1.stdout);
    assert!(summary.contains("read 2163 nodes, 341 ways, 32 relations") && summary.contains("36 tiles"), "{summary}");
}

#[test]
fn preview_is_written() {
    let dir = scratch("cli-preview");
    let (m, p) = (dir.join("m.png"), dir.join("p.png"));
    let out = opal_build(&[
        "tiles",
        "--osm",
        sample(KA_PBF).to_str().unwrap(),
        "--origin",
        KA_ORIGIN,
        "--bbox=-200,-200,200,200",
        "--mosaic",
        m.to_str().unwrap(),
        "--preview",
        p.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let (w, h, _) = opal::util::output::read_rgb_png(&p).unwrap();
    assert!(w > 800 && h >= 800, "preview {w}x{h} has the map and a legend");
}

fn pbf_bytes() -> Vec<u8> {
    std::fs::read(sample(KA_PBF)).unwrap()
}

/// One bad input: its name, what it writes into its scratch folder (the inputs it returns stay
/// there), the arguments of the run (`{dir}` is the scratch folder), and what the error line
/// must say.
struct Case {
    name: &'static str,
    inputs: fn(&Path) -> Vec<PathBuf>,
    /// Concatenated: a shared prefix and the case's own arguments.
    args: &'static [&'static [&'static str]],
    needles: &'static [&'static str],
}

/// A file `name` in `dir` with `bytes`.
fn file(dir: &Path, name: &str, bytes: &[u8]) -> Vec<PathBuf> {
    let f = dir.join(name);
    std::fs::write(&f, bytes).unwrap();
    vec![f]
}

fn ka_xml() -> String {
    std::fs::read_to_string(sample("osm/ira_2011_09_26_drive_0005_sync.osm")).unwrap()
}

/// `tiles --origin Karlsruhe --bbox ... --mosaic {dir}/m.png` (the input file is added).
const KA_MOSAIC: &[&str] = &["tiles", "--origin", KA_ORIGIN, "--bbox=-300,-300,300,300", "--mosaic", "{dir}/m.png"];
/// A mosaic of the Karlsruhe sample: `--origin`, `--bbox` and `--mosaic` follow.
const KA_SAMPLE: &[&str] = &["tiles", "--osm", "{ka}"];
/// Training tiles of the KITTI 00 extract: `--trajectory` and more follow.
const KITTI_TRAIN: &[&str] = &["tiles", "--out", "{dir}/db", "--osm", "{kitti}", "--mode", "train", "--trajectory"];

const CASES: &[Case] = &[
    Case {
        name: "truncated PBF",
        inputs: |d| {
            let b = pbf_bytes();
            file(d, "truncated.osm.pbf", &b[..b.len() / 2])
        },
        args: &[KA_MOSAIC],
        needles: &["truncated.osm.pbf", "byte offset"],
    },
    Case {
        name: "corrupt PBF",
        inputs: |d| {
            let mut b = pbf_bytes();
            let n = b.len();
            b[n / 2..n / 2 + 64].iter_mut().for_each(|v| *v ^= 0x5a);
            file(d, "corrupt.osm.pbf", &b)
        },
        args: &[KA_MOSAIC],
        needles: &["corrupt.osm.pbf", "byte offset"],
    },
    Case {
        name: "empty file",
        inputs: |d| file(d, "empty.osm.pbf", b""),
        args: &[KA_MOSAIC],
        needles: &["empty.osm.pbf", "empty"],
    },
    Case {
        name: "not OSM",
        inputs: |d| file(d, "notes.txt", b"these are not the nodes you are looking for\n"),
        args: &[KA_MOSAIC],
        needles: &["notes.txt", "not an OSM file"],
    },
    Case {
        name: "XML that is not OSM",
        inputs: |d| file(d, "other.xml", b"<?xml version=\"1.0\"?><gpx><trk/></gpx>"),
        args: &[KA_MOSAIC],
        needles: &["other.xml", "<gpx>"],
    },
    Case {
        name: "mismatched XML tag",
        inputs: |d| file(d, "mismatched.osm", ka_xml().replacen("</way>", "</wax>", 1).as_bytes()),
        args: &[KA_MOSAIC],
        needles: &["mismatched.osm", "byte offset"],
    },
    Case {
        name: "truncated XML",
        inputs: |d| {
            let text = ka_xml();
            let cut = text[..text.len() / 2].rfind('\n').unwrap();
            file(d, "truncated.osm", &text.as_bytes()[..cut])
        },
        args: &[KA_MOSAIC],
        needles: &["truncated.osm", "byte offset", "unclosed"],
    },
    Case {
        name: "XML number that is not one",
        inputs: |d| {
            write_xml(&d.join("badnumber.osm"), "<node id=\"1\" lat=\"48.0\" lon=\"east\"/>");
            vec![d.join("badnumber.osm")]
        },
        args: &[&["tiles", "--origin", "48,8", "--bbox=-300,-300,300,300", "--mosaic", "{dir}/m.png"]],
        needles: &["badnumber.osm", "byte offset", "lon=\"east\""],
    },
    Case {
        name: "region outside the data",
        inputs: |_| vec![],
        args: &[KA_SAMPLE, &["--origin", KA_ORIGIN, "--bbox=5000,5000,5200,5200", "--mosaic", "{dir}/m.png"]],
        needles: &["ira_2011_09_26_drive_0005_sync.osm.pbf", "outside the data"],
    },
    Case {
        name: "origin 25 km from the region",
        inputs: |_| vec![],
        args: &[KA_SAMPLE, &["--origin", "49.3,8.4231", "--bbox=-300,-31900,300,-31300", "--mosaic", "{dir}/m.png"]],
        needles: &["25 km"],
    },
    Case {
        name: "region not a multiple of 100 m",
        inputs: |_| vec![],
        args: &[KA_SAMPLE, &["--origin", KA_ORIGIN, "--bbox=-300,-300,350,300", "--mosaic", "{dir}/m.png"]],
        needles: &["not a multiple of 100 m"],
    },
    Case {
        name: "bbox of three numbers",
        inputs: |_| vec![],
        args: &[KA_SAMPLE, &["--origin", KA_ORIGIN, "--bbox=-300,-300,300", "--mosaic", "{dir}/m.png"]],
        needles: &["--bbox"],
    },
    Case {
        name: "a way's node beyond 25 km",
        inputs: |d| {
            let body = format!(
                "{}\n<node id=\"9\" lat=\"48.3\" lon=\"8.0\"/>\n\
                 <way id=\"77\"><nd ref=\"1\"/><nd ref=\"2\"/><nd ref=\"9\"/><tag k=\"highway\" v=\"primary\"/></way>",
                square(1, 0.0)
            );
            write_xml(&d.join("far.osm"), &body);
            vec![d.join("far.osm")]
        },
        args: &[&["tiles", "--origin", "48,8", "--bbox=-300,-300,300,300", "--mosaic", "{dir}/m.png"]],
        needles: &["far.osm", "way 77", "node 9", "25 km"],
    },
    Case {
        name: "unwritable mosaic",
        inputs: |_| vec![],
        args: &[KA_SAMPLE, &["--origin", KA_ORIGIN, "--bbox=-300,-300,300,300", "--mosaic", "{dir}/missing/m.png"]],
        needles: &["missing/m.png"],
    },
    Case {
        name: "bad CSV row",
        inputs: |d| file(d, "traj_00.csv", b"frame,lat_deg,lon_deg\n0,48.98,8.39\n1,48.98x,8.39\n"),
        args: &[KITTI_TRAIN, &["{dir}/traj_00.csv"]],
        needles: &["traj_00.csv:3", "48.98x"],
    },
    Case {
        name: "trajectory without rows",
        inputs: |d| file(d, "traj_00.csv", b"frame,lat_deg,lon_deg\n"),
        args: &[KITTI_TRAIN, &["{dir}/traj_00.csv"]],
        needles: &["traj_00.csv", "no position rows"],
    },
    Case {
        name: "positions outside the region",
        inputs: |_| vec![],
        args: &[KITTI_TRAIN, &["{kitti_csv}", "--origin", "48.98399076,8.39246072", "--bbox=-100,-100,100,100"]],
        needles: &["frame 0", "outside the region"],
    },
    Case {
        name: "positions 25 km away",
        inputs: |d| file(d, "far.csv", b"lat,lon\n48.98,8.39\n49.30,8.39\n"),
        args: &[KITTI_TRAIN, &["{dir}/far.csv", "--origin", "48.98,8.39", "--bbox=-300,-300,300,300"]],
        needles: &["frame 1", "25 km"],
    },
    Case {
        name: "a road database without roads",
        inputs: |d| {
            let body = format!(
                "{}\n<way id=\"5\"><nd ref=\"1\"/><nd ref=\"2\"/><nd ref=\"3\"/><nd ref=\"4\"/><nd ref=\"1\"/>\
                 <tag k=\"building\" v=\"yes\"/></way>",
                square(1, 0.0)
            );
            write_xml(&d.join("no_roads.osm"), &body);
            vec![d.join("no_roads.osm")]
        },
        args: &[&["tiles", "--out", "{dir}/db", "--mode", "db", "--origin", "48,8", "--bbox=-100,-100,100,100"]],
        needles: &["no_roads.osm", "road database is empty"],
    },
    Case {
        name: "a database folder under a file",
        inputs: |d| file(d, "file", b"not a folder"),
        args: &[&[
            "tiles",
            "--out",
            "{dir}/file/db",
            "--osm",
            "{ka}",
            "--mode",
            "db",
            "--origin",
            KA_ORIGIN,
            "--bbox=-300,-300,300,300",
        ]],
        needles: &["file/db"],
    },
];

/// Every bad input: one clear error line naming the file (and record), a non-zero exit, and
/// nothing left behind. A case whose inputs hold an OSM file (`.osm`, `.pbf`, `.txt`, `.xml`)
/// and whose arguments name none reads that file.
#[test]
fn bad_input_is_one_error_line_and_leaves_nothing() {
    for case in CASES {
        let dir = scratch(&format!("bad-{}", case.name.replace(' ', "-")));
        let inputs = (case.inputs)(&dir);
        let d = dir.to_str().unwrap().to_string();
        let subst = |a: &str| {
            a.replace("{dir}", &d)
                .replace("{ka}", sample(KA_PBF).to_str().unwrap())
                .replace("{kitti}", sample("osm/ira_kitti_00.osm").to_str().unwrap())
                .replace("{kitti_csv}", sample("kitti/kitti_00.csv").to_str().unwrap())
        };
        let mut args: Vec<String> = case.args.concat().iter().map(|a| subst(a)).collect();
        let osm_input = inputs.iter().find(|p| {
            p.extension().is_some_and(|e| ["osm", "pbf", "txt", "xml"].contains(&e.to_str().unwrap_or_default()))
        });
        if let (false, Some(osm)) = (args.iter().any(|a| a == "--osm"), osm_input) {
            args.extend(["--osm".to_string(), osm.to_str().unwrap().to_string()]);
        }
        let out = opal_build(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert_fails(case.name, &out, &dir, &inputs, case.needles);
    }
}

#[test]
fn an_xml_coordinate_that_is_no_latitude_or_longitude_names_its_node() {
    // a tagged node at such a coordinate was dropped silently
    let dir = scratch("bad-xml-coordinates");
    for (k, (lat, lon)) in
        [("inf", "8.0"), ("48.0", "NaN"), ("1e308", "8.0"), ("95.0", "8.0"), ("48.0", "-180.5")].iter().enumerate()
    {
        let path = dir.join(format!("coord{k}.osm"));
        let node = format!("<node id=\"7{k}\" lat=\"{lat}\" lon=\"{lon}\"><tag k=\"amenity\" v=\"bench\"/></node>");
        write_xml(&path, &node);
        let png = dir.join(format!("m{k}.png"));
        let args = ["tiles", "--osm", path.to_str().unwrap(), "--origin", "48,8", "--bbox=-300,-300,300,300"];
        let ran = opal_build(&[&args[..], &["--mosaic", png.to_str().unwrap()]].concat());
        let needle = format!("coord{k}.osm: node 7{k}: ({lat}");
        crate::util::fails_with(ran, &[&needle, "is not a latitude/longitude"]);
        assert!(!png.exists());
    }
}

/// A path whose last component is not valid UTF-8 (Linux allows any bytes but `/` and NUL).
fn non_utf8(dir: &Path, stem: &str) -> PathBuf {
    use std::os::unix::ffi::OsStrExt;
    dir.join(std::ffi::OsStr::from_bytes(&[stem.as_bytes(), b"-\xff\xfe"].concat()))
}

#[test]
fn paths_that_are_not_utf8_work_where_the_os_allows_them() {
    let dir = scratch("non-utf8");
    // tiles --out: the provenance line once unwrapped env::args
    let out = non_utf8(&dir, "db");
    let ran = std::process::Command::new(env!("CARGO_BIN_EXE_opal-build"))
        .args(["tiles", "--osm", sample("osm/ira_kitti_00.osm").to_str().unwrap(), "--mode", "train"])
        .args(["--trajectory", sample("kitti/kitti_00.csv").to_str().unwrap(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
    assert!(out.join("manifest.json").exists());
    // eval --model: metrics.json once unwrapped the JSON of the path, after all the work
    #[cfg(feature = "train")]
    {
        let model = non_utf8(&dir, "model");
        std::os::unix::fs::symlink(sample(crate::util::SHIPPED_MODEL), &model).unwrap();
        let f = crate::train::fixture();
        let eval = dir.join("eval");
        let ran = std::process::Command::new(env!("CARGO_BIN_EXE_opal-train"))
            .args(["eval", "--shards", f.shards.to_str().unwrap(), "--set", "eval-00-roads00", "-q", "--model"])
            .arg(&model)
            .args(["--out", eval.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
        let metrics = crate::util::json(&eval.join("metrics.json"));
        assert!(metrics["model"].as_str().unwrap().contains("model-\u{fffd}"), "{metrics}");
    }
}
