//! The framing of an `.osm.pbf` file, read ourselves so that every limit of the format is
//! checked: each blob is a 4-byte big-endian length, a `BlobHeader` of that length (under
//! 64 KiB) and a `Blob` of the header's `datasize`, whose data, raw or zlib-inflated, must be
//! under 32 MiB. osmpbf's own reader cuts a zlib stream at 32 MiB without saying so, so a blob
//! is inflated here, checked, and handed to osmpbf as a raw blob to parse.

use flate2::read::ZlibDecoder;
use osmpbf::{Blob, BlobReader};
use std::io::{Cursor, Read};

/// A `BlobHeader` must be shorter than this (the format's limit).
pub const MAX_HEADER_BYTES: u64 = 64 * 1024;
/// A blob's data, compressed or not, must be shorter than this (the format's limit).
pub const MAX_BLOB_BYTES: u64 = 32 * 1024 * 1024;

/// What went wrong where: the byte offset of the blob's length prefix, and the message.
pub type FrameError = (u64, String);

/// One blob as stored: its offset in the file, its type and its `Blob` message.
#[derive(Debug)]
pub struct StoredBlob {
    pub offset: u64,
    kind: String,
    message: Vec<u8>,
}

/// The blobs of a PBF stream in file order.
pub struct Framing<R> {
    reader: R,
    offset: u64,
    failed: bool,
}

impl<R: Read> Framing<R> {
    pub fn new(reader: R) -> Framing<R> {
        Framing { reader, offset: 0, failed: false }
    }

    fn read_blob(&mut self) -> Result<Option<StoredBlob>, String> {
        let mut len = [0u8; 4];
        let got = read_full(&mut self.reader, &mut len)?;
        if got == 0 {
            return Ok(None);
        }
        if got < 4 {
            return Err(format!("the file ends inside a blob's length ({got} of 4 bytes)"));
        }
        let header_len = u64::from(u32::from_be_bytes(len));
        if header_len >= MAX_HEADER_BYTES {
            return Err(format!("a blob header of {header_len} bytes, over the format's 64 KiB limit"));
        }
        let header = read_exact(&mut self.reader, header_len as usize, "blob header")?;
        let (kind, datasize) = parse_header(&header)?;
        if datasize >= MAX_BLOB_BYTES {
            return Err(format!("a blob of {datasize} bytes, over the format's 32 MiB limit"));
        }
        let message = read_exact(&mut self.reader, datasize as usize, "blob")?;
        let blob = StoredBlob { offset: self.offset, kind, message };
        self.offset += 4 + header_len + datasize;
        Ok(Some(blob))
    }
}

impl<R: Read> Iterator for Framing<R> {
    type Item = Result<StoredBlob, FrameError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        match self.read_blob() {
            Ok(Some(b)) => Some(Ok(b)),
            Ok(None) => None,
            Err(msg) => {
                self.failed = true;
                Some(Err((self.offset, msg)))
            }
        }
    }
}

impl StoredBlob {
    /// An `OSMHeader` or `OSMData` blob (the format allows others, which readers skip).
    pub fn is_osm(&self) -> bool {
        self.kind == "OSMHeader" || self.kind == "OSMData"
    }

    /// The blob with its data inflated and checked against the format's limit and the declared
    /// `raw_size`, as an osmpbf blob (holding the raw data) ready to decode.
    pub fn inflate(&self) -> Result<Blob, FrameError> {
        let fail = |msg: String| (self.offset, msg);
        let fields = parse_blob(&self.message).map_err(fail)?;
        // The data goes after room for the frame that osmpbf reads it from (osmpbf builds blobs
        // only from a stream), so it is inflated into place and not copied again.
        let room = 32 + self.kind.len();
        let mut buf = vec![0u8; room];
        match (fields.raw, fields.zlib) {
            (Some(raw), _) => buf.extend_from_slice(raw),
            (None, Some(zlib)) => {
                buf.reserve(fields.raw_size.unwrap_or(0).min(MAX_BLOB_BYTES) as usize);
                ZlibDecoder::new(zlib)
                    .take(MAX_BLOB_BYTES)
                    .read_to_end(&mut buf)
                    .map_err(|e| fail(format!("the blob's zlib data does not inflate: {e}")))?;
                if (buf.len() - room) as u64 >= MAX_BLOB_BYTES {
                    return Err(fail("the blob inflates past the format's 32 MiB limit".into()));
                }
            }
            (None, None) => {
                return Err(fail(match fields.other {
                    Some(name) => format!("the blob is compressed with {name}, which this reader does not read"),
                    None => "the blob holds no data".into(),
                }))
            }
        }
        let len = buf.len() - room;
        if len as u64 >= MAX_BLOB_BYTES {
            return Err(fail(format!("a blob of {len} bytes of data, over the format's 32 MiB limit")));
        }
        if let Some(declared) = fields.raw_size.filter(|&n| n != len as u64) {
            return Err(fail(format!("the blob declares {declared} bytes of data but holds {len}")));
        }
        // The frame: length, header, and the `Blob`'s raw-data field key and length.
        let mut field = Vec::with_capacity(6);
        put_varint(&mut field, 1 << 3 | 2);
        put_varint(&mut field, len as u64);
        let header = header_bytes(&self.kind, field.len() + len);
        let frame = [&(header.len() as u32).to_be_bytes()[..], &header, &field].concat();
        let start = room - frame.len();
        buf[start..room].copy_from_slice(&frame);
        match BlobReader::new(Cursor::new(&buf[start..])).next() {
            Some(Ok(b)) => Ok(b),
            Some(Err(e)) => Err(fail(e.to_string())),
            None => Err(fail("the blob could not be re-read".into())),
        }
    }
}

/// Read until `buf` is full or the stream ends; the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> Result<usize, String> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("reading: {e}")),
        }
    }
    Ok(got)
}

/// `n` bytes of the stream, or an error naming `what` was cut.
fn read_exact(r: &mut impl Read, n: usize, what: &str) -> Result<Vec<u8>, String> {
    let mut buf = vec![0u8; n];
    let got = read_full(r, &mut buf)?;
    if got < n {
        return Err(format!("the file ends inside a {what} ({got} of {n} bytes)"));
    }
    Ok(buf)
}

/// A `BlobHeader` message: `type` (field 1) and `datasize` (field 3).
fn header_bytes(kind: &str, datasize: usize) -> Vec<u8> {
    let mut h = Vec::with_capacity(kind.len() + 12);
    put_field(&mut h, 1, kind.as_bytes());
    put_varint(&mut h, 3 << 3);
    put_varint(&mut h, datasize as u64);
    h
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field.
fn put_field(out: &mut Vec<u8>, number: u64, bytes: &[u8]) {
    put_varint(out, number << 3 | 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// A protobuf field's value: a varint, or the bytes of a length-delimited field.
enum Value<'a> {
    Varint(u64),
    Bytes(&'a [u8]),
    Fixed,
}

/// The (field number, value) pairs of a protobuf message.
fn fields(mut m: &[u8]) -> impl Iterator<Item = Result<(u64, Value<'_>), String>> {
    std::iter::from_fn(move || {
        if m.is_empty() {
            return None;
        }
        let mut next = || -> Result<(u64, Value), String> {
            let key = varint(&mut m)?;
            let value = match key & 7 {
                0 => Value::Varint(varint(&mut m)?),
                2 => {
                    let n = varint(&mut m)?;
                    if n > m.len() as u64 {
                        return Err(format!("a field of {n} bytes in a message of {} more", m.len()));
                    }
                    let (v, rest) = m.split_at(n as usize);
                    m = rest;
                    Value::Bytes(v)
                }
                t @ (1 | 5) => {
                    let n = if t == 1 { 8 } else { 4 };
                    m = m.get(n..).ok_or("a fixed-size field cut short")?;
                    Value::Fixed
                }
                t => return Err(format!("wire type {t} (field {})", key >> 3)),
            };
            Ok((key >> 3, value))
        };
        let r = next();
        if r.is_err() {
            m = &[];
        }
        Some(r)
    })
}

fn varint(m: &mut &[u8]) -> Result<u64, String> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let (&b, rest) = m.split_first().ok_or("a number cut short")?;
        *m = rest;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err("a number of more than 10 bytes".into())
}

/// A `BlobHeader`'s type and datasize.
fn parse_header(h: &[u8]) -> Result<(String, u64), String> {
    let (mut kind, mut size) = (None, None);
    for f in fields(h) {
        match f.map_err(|e| format!("blob header: {e}"))? {
            (1, Value::Bytes(b)) => kind = Some(String::from_utf8_lossy(b).into_owned()),
            (3, Value::Varint(v)) => size = Some(v),
            _ => {}
        }
    }
    match (kind, size) {
        (Some(k), Some(s)) => Ok((k, s)),
        _ => Err("a blob header without its type or data size".into()),
    }
}

/// The fields of a `Blob` message this reader uses.
#[derive(Default)]
struct BlobFields<'a> {
    raw: Option<&'a [u8]>,
    raw_size: Option<u64>,
    zlib: Option<&'a [u8]>,
    /// The compression of data stored in a form this reader does not read.
    other: Option<&'static str>,
}

fn parse_blob(m: &[u8]) -> Result<BlobFields<'_>, String> {
    let mut b = BlobFields::default();
    for f in fields(m) {
        match f.map_err(|e| format!("blob: {e}"))? {
            (1, Value::Bytes(v)) => b.raw = Some(v),
            (2, Value::Varint(v)) => b.raw_size = Some(v),
            (3, Value::Bytes(v)) => b.zlib = Some(v),
            (4, Value::Bytes(_)) => b.other = Some("lzma"),
            (5, Value::Bytes(_)) => b.other = Some("bzip2"),
            (6, Value::Bytes(_)) => b.other = Some("lz4"),
            (7, Value::Bytes(_)) => b.other = Some("zstd"),
            _ => {}
        }
    }
    Ok(b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flate2::{write::ZlibEncoder, Compression};
    use std::io::Write;

    /// A PBF stream of one `OSMData` blob whose zlib data inflates to `data`, declaring
    /// `raw_size`.
    fn stream(data: &[u8], raw_size: u64) -> Vec<u8> {
        let mut z = ZlibEncoder::new(Vec::new(), Compression::best());
        z.write_all(data).unwrap();
        let zlib = z.finish().unwrap();
        let mut blob = Vec::new();
        put_varint(&mut blob, 2 << 3);
        put_varint(&mut blob, raw_size);
        put_field(&mut blob, 3, &zlib);
        let header = header_bytes("OSMData", blob.len());
        let mut s = (header.len() as u32).to_be_bytes().to_vec();
        s.extend(header);
        s.extend(blob);
        s
    }

    #[test]
    fn a_blob_inflating_past_32_mib_is_an_error_not_cut() {
        let big = vec![0u8; MAX_BLOB_BYTES as usize + 10];
        let s = stream(&big, big.len() as u64);
        assert!(s.len() < 1 << 20, "zeros compress: {} bytes", s.len());
        let mut framing = Framing::new(&s[..]);
        let blob = framing.next().unwrap().unwrap();
        let (offset, msg) = blob.inflate().unwrap_err();
        assert_eq!(offset, 0);
        assert!(msg.contains("inflates past the format's 32 MiB limit"), "{msg}");
        assert!(framing.next().is_none());
    }

    #[test]
    fn a_wrong_raw_size_and_a_cut_file_are_errors_with_offsets() {
        let one = stream(b"not a block", 11);
        let mut two = one.clone();
        two.extend(stream(b"not a block", 99));
        let blobs: Vec<_> = Framing::new(&two[..]).map(|b| b.unwrap()).collect();
        assert_eq!(blobs.len(), 2);
        assert_eq!(blobs[1].offset, one.len() as u64);
        // The first blob's data is not a PrimitiveBlock, but it inflates and re-frames.
        assert!(blobs[0].inflate().is_ok());
        let (offset, msg) = blobs[1].inflate().unwrap_err();
        assert_eq!(offset, one.len() as u64);
        assert!(msg.contains("declares 99 bytes of data but holds 11"), "{msg}");
        for cut in [2, 10, one.len() - 1] {
            let mut f = Framing::new(&two[..one.len() + cut]);
            assert!(f.next().unwrap().is_ok());
            let (offset, msg) = f.next().unwrap().unwrap_err();
            assert_eq!(offset, one.len() as u64);
            assert!(msg.contains("the file ends inside"), "{cut}: {msg}");
        }
    }

    #[test]
    fn oversized_headers_and_blobs_are_refused_before_reading_them() {
        let s = [0u8, 1, 0, 0];
        let (_, msg) = Framing::new(&s[..]).next().unwrap().unwrap_err();
        assert!(msg.contains("64 KiB"), "{msg}");
        let header = header_bytes("OSMData", MAX_BLOB_BYTES as usize);
        let mut s = (header.len() as u32).to_be_bytes().to_vec();
        s.extend(header);
        let (_, msg) = Framing::new(&s[..]).next().unwrap().unwrap_err();
        assert!(msg.contains("over the format's 32 MiB limit"), "{msg}");
    }
}
