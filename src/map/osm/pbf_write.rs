//! An `.osm.pbf` writer: a header block, then blocks of up to [`BLOCK_ELEMENTS`] elements of one
//! type each (dense nodes, ways, relations), zlib-compressed, in the order they are given. The
//! caller gives nodes, then ways, then relations, each by ascending id, for a sorted file.
//!
//! Coordinates are integers of 1e-7 degree (the PBF default granularity of 100 nanodegrees), so
//! what a PBF held is written back exactly.

use super::GeoBox;
use flate2::{write::ZlibEncoder, Compression};
use rustc_hash::FxHashMap as HashMap;
use std::io::{self, Write};

/// Elements per block at most (osmium writes 8000).
pub const BLOCK_ELEMENTS: usize = 8000;

/// A block is closed once its content reaches about this many bytes (uncompressed), so that
/// blocks of long relations stay far below the format's 32 MiB and a reader decoding several
/// at once holds little.
pub const BLOCK_BYTES: usize = 1 << 20;

/// Degrees in the writer's unit (1e-7 degree).
pub const E7: f64 = 1e7;

/// A relation member's type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MemberType {
    Node = 0,
    Way = 1,
    Relation = 2,
}

/// Protobuf encoding: a varint, a field key, a length-delimited field, a packed field.
fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn key(field: u64, wire: u64, out: &mut Vec<u8>) {
    varint(field << 3 | wire, out);
}

fn bytes_field(field: u64, bytes: &[u8], out: &mut Vec<u8>) {
    key(field, 2, out);
    varint(bytes.len() as u64, out);
    out.extend_from_slice(bytes);
}

fn varint_field(field: u64, v: u64, out: &mut Vec<u8>) {
    key(field, 0, out);
    varint(v, out);
}

fn packed(field: u64, values: impl Iterator<Item = u64>, out: &mut Vec<u8>) {
    let mut p = Vec::new();
    values.for_each(|v| varint(v, &mut p));
    bytes_field(field, &p, out);
}

/// Delta-coded, zigzagged values (ids, coordinates, member ids).
fn deltas(values: &[i64]) -> impl Iterator<Item = u64> + '_ {
    values.iter().scan(0i64, |last, &v| {
        let d = v.wrapping_sub(*last);
        *last = v;
        Some(zigzag(d))
    })
}

/// The element type of the block being filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Nodes,
    Ways,
    Relations,
}

/// One block being filled: its string table and its elements, encoded.
#[derive(Default)]
struct Block {
    strings: Vec<Vec<u8>>,
    index: HashMap<Vec<u8>, u32>,
    elements: usize,
    /// The content's size so far, about (strings, encoded messages, 3 varints per node).
    bytes: usize,
    // dense nodes
    ids: Vec<i64>,
    lats: Vec<i64>,
    lons: Vec<i64>,
    keys_vals: Vec<u64>,
    tagged: bool,
    // ways or relations, each an encoded message
    messages: Vec<u8>,
}

impl Block {
    fn string(&mut self, s: &str) -> u32 {
        if self.strings.is_empty() {
            // index 0 is the empty string, by the format's convention
            self.strings.push(Vec::new());
        }
        if let Some(&i) = self.index.get(s.as_bytes()) {
            return i;
        }
        let i = self.strings.len() as u32;
        self.bytes += s.len() + 2;
        self.strings.push(s.as_bytes().to_vec());
        self.index.insert(s.as_bytes().to_vec(), i);
        i
    }

    fn tags(&mut self, tags: &[(&str, &str)]) -> (Vec<u64>, Vec<u64>) {
        tags.iter().map(|(k, v)| (self.string(k) as u64, self.string(v) as u64)).unzip()
    }

    /// The `PrimitiveBlock` message.
    fn encode(&mut self, kind: Kind) -> Vec<u8> {
        if self.strings.is_empty() {
            self.strings.push(Vec::new());
        }
        let mut table = Vec::new();
        for s in &self.strings {
            bytes_field(1, s, &mut table);
        }
        let mut group = Vec::new();
        match kind {
            Kind::Nodes => {
                let mut dense = Vec::new();
                packed(1, deltas(&self.ids), &mut dense);
                packed(8, deltas(&self.lats), &mut dense);
                packed(9, deltas(&self.lons), &mut dense);
                if self.tagged {
                    packed(10, self.keys_vals.iter().copied(), &mut dense);
                }
                bytes_field(2, &dense, &mut group);
            }
            Kind::Ways | Kind::Relations => group.extend_from_slice(&self.messages),
        }
        let mut block = Vec::new();
        bytes_field(1, &table, &mut block);
        bytes_field(2, &group, &mut block);
        block
    }
}

/// Writes an `.osm.pbf` stream to `out`.
pub struct PbfWriter<W: Write> {
    out: W,
    block: Block,
    kind: Option<Kind>,
}

impl<W: Write> PbfWriter<W> {
    /// Start a file: its header block, with `bbox` if given.
    pub fn new(mut out: W, bbox: Option<GeoBox>) -> io::Result<PbfWriter<W>> {
        let mut header = Vec::new();
        if let Some(b) = bbox {
            let nano = |deg: f64| zigzag((deg * 1e9).round() as i64);
            let mut bb = Vec::new();
            varint_field(1, nano(b.min_lon), &mut bb);
            varint_field(2, nano(b.max_lon), &mut bb);
            varint_field(3, nano(b.max_lat), &mut bb);
            varint_field(4, nano(b.min_lat), &mut bb);
            bytes_field(1, &bb, &mut header);
        }
        bytes_field(4, b"OsmSchema-V0.6", &mut header);
        bytes_field(4, b"DenseNodes", &mut header);
        bytes_field(5, b"Sort.Type_then_ID", &mut header);
        bytes_field(16, concat!("opal-rs ", env!("CARGO_PKG_VERSION")).as_bytes(), &mut header);
        write_blob(&mut out, "OSMHeader", &header)?;
        Ok(PbfWriter { out, block: Block::default(), kind: None })
    }

    /// Flush the block if it is of another type or full.
    fn make_room(&mut self, kind: Kind) -> io::Result<()> {
        let full = self.block.elements >= BLOCK_ELEMENTS || self.block.bytes + self.block.messages.len() >= BLOCK_BYTES;
        if self.kind.is_some_and(|k| k != kind) || full {
            self.flush()?;
        }
        self.kind = Some(kind);
        self.block.elements += 1;
        Ok(())
    }

    /// A node at `lat_e7`, `lon_e7` (1e-7 degree).
    pub fn node(&mut self, id: i64, lat_e7: i64, lon_e7: i64, tags: &[(&str, &str)]) -> io::Result<()> {
        self.make_room(Kind::Nodes)?;
        let b = &mut self.block;
        b.bytes += 12;
        b.ids.push(id);
        b.lats.push(lat_e7);
        b.lons.push(lon_e7);
        for (k, v) in tags {
            let kv = [b.string(k) as u64, b.string(v) as u64];
            b.keys_vals.extend(kv);
        }
        b.keys_vals.push(0);
        b.tagged |= !tags.is_empty();
        Ok(())
    }

    /// A way with its node references in order.
    pub fn way(&mut self, id: i64, refs: &[i64], tags: &[(&str, &str)]) -> io::Result<()> {
        self.make_room(Kind::Ways)?;
        let (keys, vals) = self.block.tags(tags);
        let mut m = Vec::new();
        varint_field(1, id as u64, &mut m);
        packed(2, keys.into_iter(), &mut m);
        packed(3, vals.into_iter(), &mut m);
        packed(8, deltas(refs), &mut m);
        bytes_field(3, &m, &mut self.block.messages);
        Ok(())
    }

    /// A relation with its members (type, id, role) in order.
    pub fn relation(&mut self, id: i64, members: &[(MemberType, i64, &str)], tags: &[(&str, &str)]) -> io::Result<()> {
        self.make_room(Kind::Relations)?;
        let (keys, vals) = self.block.tags(tags);
        let roles: Vec<u64> = members.iter().map(|m| self.block.string(m.2) as u64).collect();
        let ids: Vec<i64> = members.iter().map(|m| m.1).collect();
        let mut m = Vec::new();
        varint_field(1, id as u64, &mut m);
        packed(2, keys.into_iter(), &mut m);
        packed(3, vals.into_iter(), &mut m);
        packed(8, roles.into_iter(), &mut m);
        packed(9, deltas(&ids), &mut m);
        packed(10, members.iter().map(|m| m.0 as u64), &mut m);
        bytes_field(4, &m, &mut self.block.messages);
        Ok(())
    }

    fn flush(&mut self) -> io::Result<()> {
        if let Some(kind) = self.kind.take() {
            let data = self.block.encode(kind);
            write_blob(&mut self.out, "OSMData", &data)?;
        }
        self.block = Block::default();
        Ok(())
    }

    /// Write the last block and hand the stream back.
    pub fn finish(mut self) -> io::Result<W> {
        self.flush()?;
        self.out.flush()?;
        Ok(self.out)
    }
}

/// One file block: its length, its `BlobHeader` and a zlib `Blob` of `data`.
fn write_blob(out: &mut impl Write, kind: &str, data: &[u8]) -> io::Result<()> {
    let mut z = ZlibEncoder::new(Vec::new(), Compression::new(6));
    z.write_all(data)?;
    let zlib = z.finish()?;
    let mut blob = Vec::new();
    varint_field(2, data.len() as u64, &mut blob);
    bytes_field(3, &zlib, &mut blob);
    let mut header = Vec::new();
    bytes_field(1, kind.as_bytes(), &mut header);
    varint_field(3, blob.len() as u64, &mut header);
    out.write_all(&(header.len() as u32).to_be_bytes())?;
    out.write_all(&header)?;
    out.write_all(&blob)
}

#[cfg(test)]
mod tests {
    use super::*;
    use osmpbf::{Element, ElementReader};

    #[test]
    fn what_is_written_osmpbf_reads_back_exactly() {
        let path = std::env::temp_dir().join(format!("opal-pbf-write-{}.osm.pbf", std::process::id()));
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let bbox = GeoBox { min_lat: 47.1, min_lon: 9.5, max_lat: 47.2, max_lon: 9.6 };
        let mut w = PbfWriter::new(file, Some(bbox)).unwrap();
        // more nodes than a block holds, some tagged, negative and large ids
        let n = BLOCK_ELEMENTS as i64 + 5;
        for i in 0..n {
            let tags: &[(&str, &str)] = if i % 1000 == 7 { &[("amenity", "bench"), ("name", "ä")] } else { &[] };
            w.node(i * 3 - 2, 471_000_000 + i, -95_000_000 - 7 * i, tags).unwrap();
        }
        w.way(10_000_000_000, &[1, -2, 4, 1], &[("building", "yes")]).unwrap();
        w.way(10_000_000_001, &[7], &[]).unwrap();
        let members =
            [(MemberType::Way, 10_000_000_000, "outer"), (MemberType::Node, 4, ""), (MemberType::Relation, 9, "x")];
        w.relation(5, &members, &[("type", "multipolygon")]).unwrap();
        w.finish().unwrap();
        let (mut nodes, mut ways, mut rels) = (Vec::new(), Vec::new(), Vec::new());
        ElementReader::from_path(&path)
            .unwrap()
            .for_each(|e| match e {
                Element::DenseNode(d) => nodes.push((
                    d.id(),
                    d.nano_lat(),
                    d.nano_lon(),
                    d.tags().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>(),
                )),
                Element::Way(w) => ways.push((w.id(), w.refs().collect::<Vec<_>>(), w.tags().count())),
                Element::Relation(r) => rels.push((
                    r.id(),
                    r.members()
                        .map(|m| (m.member_id, m.role().unwrap().to_string(), m.member_type))
                        .map(|(i, r, t)| (i, t, r))
                        .collect::<Vec<_>>(),
                )),
                Element::Node(_) => panic!("dense nodes only"),
            })
            .unwrap();
        let _ = std::fs::remove_file(&path);
        assert_eq!(nodes.len() as i64, n);
        for (i, (id, lat, lon, tags)) in nodes.iter().enumerate() {
            let i = i as i64;
            assert_eq!((*id, *lat, *lon), (i * 3 - 2, (471_000_000 + i) * 100, (-95_000_000 - 7 * i) * 100));
            assert_eq!(tags.len(), if i % 1000 == 7 { 2 } else { 0 }, "node {id}");
        }
        assert_eq!(nodes[7].3, vec!["amenity=bench".to_string(), "name=ä".into()]);
        assert_eq!(ways, vec![(10_000_000_000, vec![1, -2, 4, 1], 1), (10_000_000_001, vec![7], 0)]);
        use osmpbf::RelMemberType as T;
        assert_eq!(
            rels,
            vec![(
                5,
                vec![(10_000_000_000, T::Way, "outer".into()), (4, T::Node, "".into()), (9, T::Relation, "x".into())]
            )]
        );
    }
}
