//! The OSM files users have, case by case as libosmium's XML reader takes them (the kinds of
//! osmcode/osm-testdata's `xml/data`, written here by hand): compressed XML read as it streams,
//! a valid file without data read as empty, and what is not an OSM extract refused with one
//! error naming the file.

use crate::readers::write_xml;
use crate::util::{opal_build, sample, scratch};
use opal::map::osm;
use std::io::Write;
use std::path::{Path, PathBuf};

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut z = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    z.write_all(bytes).unwrap();
    z.finish().unwrap()
}

fn bzip2(bytes: &[u8]) -> Vec<u8> {
    let mut z = bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::default());
    z.write_all(bytes).unwrap();
    z.finish().unwrap()
}

fn file(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// The reader's error for `path`, which must name the file and say each of `needles`.
fn refused(path: &Path, needles: &[&str]) {
    let e = osm::read(path).map(|d| d.counts).expect_err(&path.display().to_string()).to_string();
    assert!(e.contains(&path.display().to_string()), "{e}");
    for n in needles {
        assert!(e.contains(n), "{}: {e:?} lacks {n:?}", path.display());
    }
}

#[test]
fn compressed_xml_reads_as_the_plain_file() {
    let dir = scratch("osm-files-compressed");
    let plain = sample("osm/ira_2011_09_26_drive_0005_sync.osm");
    let bytes = std::fs::read(&plain).unwrap();
    let want = osm::read(&plain).unwrap();
    assert!(!want.ways.is_empty());
    for (name, packed) in [("k.osm.gz", gzip(&bytes)), ("k.osm.bz2", bzip2(&bytes))] {
        let got = osm::read(&file(&dir, name, &packed)).unwrap();
        assert_eq!(
            (got.counts, got.ways, got.relations, got.nodes),
            (want.counts, want.ways.clone(), want.relations.clone(), want.nodes.clone()),
            "{name}"
        );
        assert_eq!(got.coords, want.coords, "{name}");
    }
    // two gzip members one after the other are one file (as `cat a.gz b.gz` makes)
    let half = bytes.len() / 2;
    let two = [gzip(&bytes[..half]), gzip(&bytes[half..])].concat();
    assert_eq!(osm::read(&file(&dir, "two.osm.gz", &two)).unwrap().counts, want.counts);
    // a truncated one is an error naming the file
    let gz = gzip(&bytes);
    refused(&file(&dir, "cut.osm.gz", &gz[..gz.len() / 2]), &[]);
    // the command reads it too, and draws what the plain file draws
    let m = |f: &Path, out: &str| {
        let out = dir.join(out);
        let args = ["tiles", "--osm", f.to_str().unwrap(), "--origin", "49.0113,8.4231", "--bbox=-200,-200,200,200"];
        let ran = opal_build(&[&args[..], &["--mosaic", out.to_str().unwrap()]].concat());
        assert!(ran.status.success(), "{}", ran.context());
        std::fs::read(out).unwrap()
    };
    assert!(m(&dir.join("k.osm.bz2"), "bz2.png") == m(&plain, "plain.png"), "the mosaics differ");
}

#[test]
fn a_valid_file_without_data_is_empty_not_refused() {
    let dir = scratch("osm-files-empty");
    let empty = dir.join("empty.osm");
    write_xml(&empty, "");
    let gz = file(&dir, "empty.osm.gz", &gzip(&std::fs::read(&empty).unwrap()));
    for f in [&empty, &gz] {
        let d = osm::read(f).unwrap();
        assert_eq!(d.counts, osm::Counts::default(), "{}", f.display());
        // a stage on it says that there is nothing to draw, naming the file
        let args = ["tiles", "--osm", f.to_str().unwrap(), "--origin", "48,8", "--bbox=-100,-100,100,100"];
        let ran = opal_build(&[&args[..], &["--mosaic", dir.join("m.png").to_str().unwrap()]].concat());
        let err = ran.stderr_text();
        assert!(
            !ran.status.success() && err.contains(f.to_str().unwrap()) && err.contains("no drawable data"),
            "{err}"
        );
    }
}

#[test]
fn what_is_not_an_osm_extract_is_refused_naming_the_file() {
    let dir = scratch("osm-files-refused");
    let doc = |root: &str, body: &str| format!("<?xml version='1.0' encoding='UTF-8'?>\n{root}\n{body}\n");
    let node = r#"<node id="1" lat="48" lon="8"/>"#;
    let cases: [(&str, String, &[&str]); 10] = [
        (
            "change.osc",
            doc("<osmChange version=\"0.6\">", &format!("<modify>{node}</modify></osmChange>")),
            &["osmChange"],
        ),
        (
            "in-node.osm",
            doc("<osm version=\"0.6\">", r#"<node id="1" lat="48" lon="8"><nd ref="2"/></node></osm>"#),
            &["<nd>"],
        ),
        (
            "in-way.osm",
            doc("<osm version=\"0.6\">", r#"<way id="1"><member type="node" ref="2"/></way></osm>"#),
            &["<member>"],
        ),
        (
            "in-relation.osm",
            doc("<osm version=\"0.6\">", r#"<relation id="1"><nd ref="2"/></relation></osm>"#),
            &["<nd>"],
        ),
        (
            "member-type.osm",
            doc(
                "<osm version=\"0.6\">",
                r#"<relation id="1"><member type="foo" ref="2" role="outer"/></relation></osm>"#,
            ),
            &["type=\"foo\""],
        ),
        ("top-level.osm", doc("<osm version=\"0.6\">", &format!("<someelement/>{node}</osm>")), &["<someelement>"]),
        (
            "nested.osm",
            doc(
                "<osm version=\"0.6\">",
                r#"<node id="1" lat="48" lon="8"><modify><tag k="a" v="b"/></modify></node></osm>"#,
            ),
            &["<modify>"],
        ),
        ("no-version.osm", doc("<osm>", &format!("{node}</osm>")), &["version"]),
        ("old-version.osm", doc("<osm version=\"0.5\">", &format!("{node}</osm>")), &["0.5"]),
        (
            "entity.osm",
            doc("<!DOCTYPE abc [<!ENTITY ent \"ent\">]>\n<osm version=\"0.6\">", &format!("{node}</osm>")),
            &["DOCTYPE"],
        ),
    ];
    for (name, text, needles) in cases {
        refused(&file(&dir, name, text.as_bytes()), needles);
    }
    // the same content, valid, reads
    let ok = file(
        &dir,
        "ok.osm",
        doc("<osm version=\"0.6\">", &format!("<note>ODbL</note><meta osm_base=\"x\"/>{node}</osm>")).as_bytes(),
    );
    assert_eq!(osm::read(&ok).unwrap().counts.nodes, 1);
}
