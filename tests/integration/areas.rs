//! Areas as OSM defines them (`--areas osmium`), case by case on hand-made files, each against
//! the reference's parser (the default), which the goldens hold to.

use crate::readers::write_xml;
use crate::util::{opal_build, png_chw, scratch};
use opal::geo::projection::Projection;
use opal::map::mosaic::{Mosaic, Region};
use opal::map::multipolygon::Areas;
use opal::map::render::render_file;
use opal::util::progress::Progress;
use std::path::{Path, PathBuf};

const ORIGIN: (f64, f64) = (48.0, 8.0);
const BUILDING: u8 = 1;

/// `<node>`s at metres East/North of [`ORIGIN`].
fn nodes(first_id: i64, en: &[(f64, f64)]) -> String {
    let proj = Projection::new(ORIGIN.0, ORIGIN.1);
    en.iter()
        .enumerate()
        .map(|(i, &(e, n))| {
            let (lat, lon) = proj.unproject(e, n);
            format!("<node id=\"{}\" lat=\"{lat:.9}\" lon=\"{lon:.9}\"/>", first_id + i as i64)
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// A closed square way of half-side `h` metres around the origin, its nodes ids id*10..id*10+3.
fn square_way(id: i64, h: f64, tags: &str) -> String {
    let n = id * 10;
    format!(
        "{}\n<way id=\"{id}\"><nd ref=\"{n}\"/><nd ref=\"{}\"/><nd ref=\"{}\"/><nd ref=\"{}\"/><nd ref=\"{n}\"/>{tags}</way>",
        nodes(n, &[(-h, -h), (h, -h), (h, h), (-h, h)]),
        n + 1,
        n + 2,
        n + 3
    )
}

fn relation(members: &[(i64, &str)], tags: &str) -> String {
    let m: String =
        members.iter().map(|(r, role)| format!("<member type=\"way\" ref=\"{r}\" role=\"{role}\"/>")).collect();
    format!("<relation id=\"1\">{m}<tag k=\"type\" v=\"multipolygon\"/>{tags}</relation>")
}

fn file(name: &str, body: &str) -> PathBuf {
    let p = scratch(&format!("areas-{name}")).join(format!("{name}.osm"));
    write_xml(&p, body);
    p
}

/// The mosaic of the 200 m square around the origin (400 x 400 px, 0.5 m per pixel).
fn render(path: &Path, areas: Areas) -> Mosaic {
    let proj = Projection::new(ORIGIN.0, ORIGIN.1);
    let region = Region::new(-100.0, -100.0, 100.0, 100.0).unwrap();
    render_file(path, &proj, &region, areas, &Progress::hidden()).unwrap().0
}

/// The areas-channel pixels of `m` that hold a building.
fn building(m: &Mosaic) -> Vec<bool> {
    m.data[..m.width * m.height].iter().map(|&v| v == BUILDING).collect()
}

/// The building pixels of a square building way of half-side `h` alone (`test` names the files).
fn alone(test: &str, h: f64) -> Vec<bool> {
    building(&render(&file(&format!("{test}-alone-{h}"), &square_way(9, h, YES)), Areas::Reference))
}

/// The pixels of `a` not in `b`.
fn minus(a: &[bool], b: &[bool]) -> Vec<bool> {
    a.iter().zip(b).map(|(a, b)| *a && !b).collect()
}

fn centre(m: &Mosaic) -> u8 {
    m.data[200 * m.width + 200]
}

const YES: &str = "<tag k=\"building\" v=\"yes\"/>";

#[test]
fn a_member_with_an_empty_role_is_an_outer_ring() {
    let f = file("empty-role", &format!("{}\n{}", square_way(5, 20.0, ""), relation(&[(5, "")], YES)));
    assert_eq!(centre(&render(&f, Areas::Reference)), 0, "the reference ignores empty roles");
    assert_eq!(centre(&render(&f, Areas::Osmium)), BUILDING);
}

#[test]
fn a_relation_of_inner_members_only_still_makes_an_area() {
    let f = file("inner-only", &format!("{}\n{}", square_way(5, 20.0, ""), relation(&[(5, "inner")], YES)));
    assert_eq!(centre(&render(&f, Areas::Reference)), 0, "the reference wants an outer member");
    assert_eq!(centre(&render(&f, Areas::Osmium)), BUILDING);
}

#[test]
fn an_old_style_multipolygon_is_assembled_and_its_outer_way_not_drawn_again() {
    // the tags on the outer way, a courtyard as the inner member, the relation untagged
    let body = format!(
        "{}\n{}\n{}",
        square_way(5, 30.0, YES),
        square_way(6, 10.0, ""),
        relation(&[(5, "outer"), (6, "inner")], "")
    );
    let f = file("old-style", &body);
    let reference = render(&f, Areas::Reference);
    assert_eq!(centre(&reference), BUILDING, "the reference draws the outer way whole");
    let osmium = render(&f, Areas::Osmium);
    assert_eq!(centre(&osmium), 0, "the courtyard is a hole");
    // the building is the outer square's pixels less the courtyard's, the way not drawn whole
    assert!(building(&osmium) == minus(&alone("old-style", 30.0), &alone("old-style", 10.0)));
}

#[test]
fn a_ring_listed_twice_does_not_cancel_itself() {
    let f = file("twice", &format!("{}\n{}", square_way(5, 20.0, ""), relation(&[(5, "outer"), (5, "outer")], YES)));
    assert_eq!(centre(&render(&f, Areas::Reference)), 0, "even-odd cancels the repeated ring");
    let osmium = render(&f, Areas::Osmium);
    assert_eq!(centre(&osmium), BUILDING);
    // filled whole, as the way alone would be
    let once = file("once", &format!("{}\n{}", square_way(5, 20.0, ""), relation(&[(5, "outer")], YES)));
    assert_eq!(osmium.data, render(&once, Areas::Osmium).data);
}

#[test]
fn a_hole_has_no_rim_of_fill() {
    let body = format!(
        "{}\n{}\n{}",
        square_way(5, 30.0, ""),
        square_way(6, 10.0, ""),
        relation(&[(5, "outer"), (6, "inner")], YES)
    );
    let f = file("rim", &body);
    let reference = render(&f, Areas::Reference);
    let osmium = render(&f, Areas::Osmium);
    // both have the hole
    assert_eq!((centre(&reference), centre(&osmium)), (0, 0));
    // OSM's: the outer square's pixels less every pixel of the courtyard's
    let (outer, court) = (alone("rim", 30.0), alone("rim", 10.0));
    assert!(building(&osmium) == minus(&outer, &court));
    // the reference's: a rim of fill on the courtyard's own pixels, all along its ring
    let rim = building(&reference).iter().zip(&court).filter(|(r, c)| **r && **c).count();
    assert!(rim > 150, "{rim}");
    assert!(minus(&building(&reference), &court) == minus(&outer, &court));
    // both outline the courtyard's wall
    let ways = |m: &Mosaic| m.data[m.width * m.height..2 * m.width * m.height].to_vec();
    assert_eq!(ways(&reference), ways(&osmium));
}

#[test]
fn the_command_takes_areas_osmium_and_keeps_the_reference_by_default() {
    let body = format!("{}\n{}", square_way(5, 20.0, ""), relation(&[(5, "")], YES));
    let f = file("cli", &body);
    let dir = f.parent().unwrap().to_path_buf();
    let mosaic = |name: &str, extra: &[&str]| {
        let out = dir.join(name);
        let args = ["tiles", "--osm", f.to_str().unwrap(), "--origin", "48,8", "--bbox=-100,-100,100,100"];
        let ran = opal_build(&[&args[..], extra, &["--mosaic", out.to_str().unwrap()]].concat());
        assert!(ran.status.success(), "{}", ran.context());
        png_chw(&out).2
    };
    let default = mosaic("default.png", &[]);
    assert_eq!(default, mosaic("reference.png", &["--areas", "reference"]));
    let osmium = mosaic("osmium.png", &["--areas", "osmium"]);
    assert_eq!((default[200 * 400 + 200], osmium[200 * 400 + 200]), (0, BUILDING));
}
