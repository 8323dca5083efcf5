//! The town extracts of the simulated dataset (`samples/towns`, `scripts/build-dataset.py`): each is
//! the file its README describes (size and sha256), an OSM PBF the reader takes whole, with
//! roads to drive on and buildings to see.

use opal::map::classes::Class;
use std::path::Path;

#[test]
fn every_town_extract_is_the_file_its_readme_names_with_roads_and_buildings() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/towns");
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".osm.pbf"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 6, "{files:?}");
    for path in files {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let bytes = std::fs::metadata(&path).unwrap().len();
        let sum = opal::util::hash::sha256_file(&path).unwrap();
        let row =
            readme.lines().find(|l| l.starts_with(&format!("| {name} |"))).unwrap_or_else(|| panic!("{name}: no row"));
        assert!(row.contains(&format!("| {bytes} |")) && row.contains(&sum[..16]), "{name}: {bytes} B, {sum}: {row}");
        let osm = opal::map::osm::read(&path).unwrap();
        let buildings = osm.ways.iter().filter(|w| w.classes.area == Some(Class::BUILDING)).count();
        let roads = osm.ways.iter().filter(|w| w.classes.line.is_some_and(|c| c.name() == "road")).count();
        assert!(buildings >= 20 && roads >= 20, "{name}: {buildings} buildings, {roads} roads");
    }
}
