//! Hand-made PBF files the reader must refuse with one clear error naming the file and the
//! element or byte offset: a relation member of unknown type, a blob inflating past the format's
//! 32 MiB, nodes off the globe or past 64 bits.

use crate::cli::tiles;
use crate::util::{scratch, Ran};
use std::path::PathBuf;

/// Protobuf pieces for a hand-made PBF: a varint, a length-delimited field, a varint field.
fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn field_bytes(no: u64, bytes: &[u8], out: &mut Vec<u8>) {
    varint(no << 3 | 2, out);
    varint(bytes.len() as u64, out);
    out.extend_from_slice(bytes);
}

fn packed(no: u64, values: &[u64], out: &mut Vec<u8>) {
    let mut p = Vec::new();
    values.iter().for_each(|&v| varint(v, &mut p));
    field_bytes(no, &p, out);
}

/// A file block: its header (type, size) and an uncompressed blob.
pub(crate) fn file_block(kind: &str, data: &[u8], out: &mut Vec<u8>) {
    let mut blob = Vec::new();
    field_bytes(1, data, &mut blob); // raw
    varint(2 << 3, &mut blob); // raw_size
    varint(data.len() as u64, &mut blob);
    framed(kind, &blob, out);
}

/// A blob message after its length and header.
fn framed(kind: &str, blob: &[u8], out: &mut Vec<u8>) {
    let mut header = Vec::new();
    field_bytes(1, kind.as_bytes(), &mut header);
    varint(3 << 3, &mut header); // datasize
    varint(blob.len() as u64, &mut header);
    out.extend_from_slice(&(header.len() as u32).to_be_bytes());
    out.extend(header);
    out.extend_from_slice(blob);
}

/// A PBF stream's first block: an `OSMHeader` with only the schema it requires.
fn header_block() -> Vec<u8> {
    let (mut pbf, mut header) = (Vec::new(), Vec::new());
    field_bytes(4, b"OsmSchema-V0.6", &mut header);
    file_block("OSMHeader", &header, &mut pbf);
    pbf
}

/// `tiles --mosaic` of the PBF `bytes`, written as `name` in a scratch folder `scratch_name`:
/// the run and the mosaic's path.
fn mosaic_of(scratch_name: &str, name: &str, bytes: &[u8]) -> (Ran, PathBuf) {
    let dir = scratch(scratch_name);
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    let png = dir.join("m.png");
    (tiles(&path, "48,8", "-300,-300,300,300", &png), png)
}

#[test]
fn a_pbf_relation_member_of_unknown_type_is_an_error_naming_the_relation() {
    // a building multipolygon whose one member has type 3 (node 0, way 1, relation 2 exist):
    // osmpbf's member iterator unwrapped the enum and the command panicked
    let mut pbf = header_block();
    let mut strings = Vec::new();
    for s in ["", "type", "multipolygon", "building", "yes", "outer"] {
        field_bytes(1, s.as_bytes(), &mut strings);
    }
    let mut rel = Vec::new();
    varint(1 << 3, &mut rel);
    varint(4242, &mut rel); // id
    packed(2, &[1, 3], &mut rel); // keys: type, building
    packed(3, &[2, 4], &mut rel); // vals: multipolygon, yes
    packed(8, &[5], &mut rel); // roles_sid: outer
    packed(9, &[14], &mut rel); // memids (zigzag 7)
    packed(10, &[3], &mut rel); // types: unknown
    let mut group = Vec::new();
    field_bytes(4, &rel, &mut group);
    let mut block = Vec::new();
    field_bytes(1, &strings, &mut block);
    field_bytes(2, &group, &mut block);
    file_block("OSMData", &block, &mut pbf);
    let (ran, _) = mosaic_of("bad-pbf-member", "member.osm.pbf", &pbf);
    let stderr = ran.stderr_text();
    assert!(!stderr.contains("panicked"), "{}", ran.context());
    crate::util::fails_with(ran, &["member.osm.pbf: relation 4242", "a member of unknown type"]);
}

#[test]
fn a_pbf_blob_inflating_past_32_mib_is_an_error_naming_its_offset() {
    // An OSMData blob whose zlib data inflates to 33 string tables of 1 MiB each: osmpbf's
    // reader inflated only the first 32 MiB, whole fields, and parsed them as a valid block.
    use std::io::Write;
    let mut pbf = header_block();
    let offset = pbf.len();
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    let (mut strings, mut field) = (Vec::new(), Vec::new());
    field_bytes(1, &vec![b'x'; (1 << 20) - 8], &mut strings); // StringTable.s
    field_bytes(1, &strings, &mut field); // PrimitiveBlock.stringtable: 1 MiB in all
    assert_eq!(field.len(), 1 << 20);
    for _ in 0..33 {
        z.write_all(&field).unwrap();
    }
    let zlib = z.finish().unwrap();
    let mut blob = Vec::new();
    field_bytes(3, &zlib, &mut blob);
    framed("OSMData", &blob, &mut pbf);
    let (ran, png) = mosaic_of("bad-pbf-inflate", "big.osm.pbf", &pbf);
    let at = format!("big.osm.pbf: corrupt or truncated OSM PBF at byte offset {offset}");
    crate::util::fails_with(ran, &[&at, "inflates past the format's 32 MiB limit"]);
    assert!(!png.exists());
}

/// An `OSMData` block of one dense node `id` at the raw (lat, lon), granularity 100.
fn dense_node_block(id: i64, lat: i64, lon: i64) -> Vec<u8> {
    let zigzag = |v: i64| ((v << 1) ^ (v >> 63)) as u64;
    let mut dense = Vec::new();
    packed(1, &[zigzag(id)], &mut dense);
    packed(8, &[zigzag(lat)], &mut dense);
    packed(9, &[zigzag(lon)], &mut dense);
    let (mut group, mut strings, mut block) = (Vec::new(), Vec::new(), Vec::new());
    field_bytes(2, &dense, &mut group);
    field_bytes(1, b"", &mut strings);
    field_bytes(1, &strings, &mut block);
    field_bytes(2, &group, &mut block);
    let mut pbf = header_block();
    file_block("OSMData", &block, &mut pbf);
    pbf
}

#[test]
fn pbf_nodes_off_the_globe_or_past_64_bits_are_errors() {
    // 91 degrees north (raw 910 000 000 at granularity 100) is no latitude: the node was taken
    let (ran, png) = mosaic_of("bad-pbf-lat", "lat.osm.pbf", &dense_node_block(77, 910_000_000, 0));
    crate::util::fails_with(ran, &["lat.osm.pbf: node 77", "latitude 91, longitude 0: not on the globe"]);
    assert!(!png.exists());
    // a longitude whose nanodegrees (100 x raw) pass 64 bits: osmpbf's arithmetic panicked in
    // the tests' overflow-checked build and wrapped to a wrong coordinate in a release build
    let (ran, png) = mosaic_of("bad-pbf-overflow", "overflow.osm.pbf", &dense_node_block(78, 0, 1 << 60));
    let stderr = ran.stderr_text();
    assert!(!stderr.contains("panicked"), "{}", ran.context());
    let either = if stderr.contains("corrupt block") { "PBF blob 1 (from 0" } else { "node 78" };
    crate::util::fails_with(ran, &["overflow.osm.pbf: ", either]);
    assert!(!png.exists());
}
