//! A minimal TensorBoard event-file writer (scalars only): TFRecord framing with masked
//! CRC-32C, and the few protobuf fields of `Event` and `Summary.Value` that scalars need.
//! (The `tboard` crate needs `protoc` at build time, which a fresh machine lacks.)

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Appends scalar summaries to `events.out.tfevents.<time>.<host>` in a directory.
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

impl EventWriter {
    /// Create a new event file in `dir` (created if missing).
    pub fn create(dir: &Path) -> io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let host = std::fs::read_to_string("/etc/hostname").unwrap_or_else(|_| "localhost".into());
        let path = dir.join(format!(
            "events.out.tfevents.{}.{}",
            now.as_secs(),
            host.trim()
        ));
        let file = OpenOptions::new().create(true).append(true).open(&path)?;
        let mut w = EventWriter {
            out: BufWriter::new(file),
            path,
        };
        // The first event names the file version.
        let mut ev = Vec::new();
        put_double(&mut ev, 1, now.as_secs_f64());
        put_bytes(&mut ev, 3, b"brain.Event:2");
        w.record(&ev)?;
        w.out.flush()?;
        Ok(w)
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write one scalar at a step.
    pub fn scalar(&mut self, tag: &str, step: i64, value: f32) -> io::Result<()> {
        let mut val = Vec::new();
        put_bytes(&mut val, 1, tag.as_bytes());
        put_float(&mut val, 2, value);
        let mut summary = Vec::new();
        put_bytes(&mut summary, 1, &val);
        let mut ev = Vec::new();
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        put_double(&mut ev, 1, now.as_secs_f64());
        put_varint_field(&mut ev, 2, step as u64);
        put_bytes(&mut ev, 5, &summary);
        self.record(&ev)
    }

    /// Flush to disk.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    fn record(&mut self, data: &[u8]) -> io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(data)?;
        self.out.write_all(&masked_crc(data).to_le_bytes())
    }
}

/// The scalars of an event file, `(tag, step, value)` in file order, checking every record's
/// framing and CRCs (the file-version record carries no scalar). For tests and tools.
pub fn read_scalars(path: &Path) -> io::Result<Vec<(String, i64, f32)>> {
    let bad = |m: &str| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{}: {m}", path.display()),
        )
    };
    let data = std::fs::read(path)?;
    let mut out = Vec::new();
    let mut at = 0;
    while at < data.len() {
        let rest = &data[at..];
        if rest.len() < 12 {
            return Err(bad("truncated record header"));
        }
        let len_bytes = &rest[..8];
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes")) as usize;
        if u32::from_le_bytes(rest[8..12].try_into().expect("4 bytes")) != masked_crc(len_bytes) {
            return Err(bad("bad length CRC"));
        }
        let end = 12 + len + 4;
        if rest.len() < end {
            return Err(bad("truncated record"));
        }
        let body = &rest[12..12 + len];
        if u32::from_le_bytes(rest[12 + len..end].try_into().expect("4 bytes")) != masked_crc(body)
        {
            return Err(bad("bad data CRC"));
        }
        let event = fields(body).ok_or_else(|| bad("bad Event"))?;
        let step = event.iter().find(|f| f.0 == 2).map_or(0, |f| f.1 as i64);
        for (_, _, summary) in event.iter().filter(|f| f.0 == 5) {
            for (_, _, value) in fields(summary)
                .ok_or_else(|| bad("bad Summary"))?
                .iter()
                .filter(|f| f.0 == 1)
            {
                let v = fields(value).ok_or_else(|| bad("bad Summary.Value"))?;
                let tag = v
                    .iter()
                    .find(|f| f.0 == 1)
                    .map(|f| String::from_utf8_lossy(f.2).into_owned());
                let val = v
                    .iter()
                    .find(|f| f.0 == 2)
                    .map(|f| f32::from_bits(f.1 as u32));
                if let (Some(tag), Some(val)) = (tag, val) {
                    out.push((tag, step, val));
                }
            }
        }
        at += end;
    }
    Ok(out)
}

/// The fields of a protobuf message: (field number, varint or fixed value, bytes of a
/// length-delimited field). `None` when malformed.
fn fields(mut b: &[u8]) -> Option<Vec<(u32, u64, &[u8])>> {
    fn varint(b: &mut &[u8]) -> Option<u64> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let (&byte, rest) = b.split_first()?;
            *b = rest;
            v |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Some(v);
            }
        }
        None
    }
    let mut out = Vec::new();
    while !b.is_empty() {
        let key = varint(&mut b)?;
        let (field, wire) = ((key >> 3) as u32, key & 7);
        match wire {
            0 => out.push((field, varint(&mut b)?, &[][..])),
            1 | 5 => {
                let n = if wire == 1 { 8 } else { 4 };
                let (v, rest) = (b.get(..n)?, &b[n..]);
                let mut x = [0u8; 8];
                x[..n].copy_from_slice(v);
                out.push((field, u64::from_le_bytes(x), &[][..]));
                b = rest;
            }
            2 => {
                let n = varint(&mut b)? as usize;
                let v = b.get(..n)?;
                out.push((field, 0, v));
                b = &b[n..];
            }
            _ => return None,
        }
    }
    Some(out)
}

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_varint_field(buf: &mut Vec<u8>, field: u32, v: u64) {
    put_varint(buf, (field as u64) << 3);
    put_varint(buf, v);
}

fn put_double(buf: &mut Vec<u8>, field: u32, v: f64) {
    put_varint(buf, ((field as u64) << 3) | 1);
    buf.extend_from_slice(&v.to_le_bytes());
}

fn put_float(buf: &mut Vec<u8>, field: u32, v: f32) {
    put_varint(buf, ((field as u64) << 3) | 5);
    buf.extend_from_slice(&v.to_le_bytes());
}

fn put_bytes(buf: &mut Vec<u8>, field: u32, v: &[u8]) {
    put_varint(buf, ((field as u64) << 3) | 2);
    put_varint(buf, v.len() as u64);
    buf.extend_from_slice(v);
}

/// CRC-32C (Castagnoli), bitwise.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_value() {
        // The standard check value of CRC-32C.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    /// The data of each record of an event file, its framing checked: length, masked CRC of
    /// the length, data, masked CRC of the data.
    fn framed_records(bytes: &[u8]) -> Vec<&[u8]> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < bytes.len() {
            let len = u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap()) as usize;
            assert_eq!(
                u32::from_le_bytes(bytes[i + 8..i + 12].try_into().unwrap()),
                masked_crc(&bytes[i..i + 8])
            );
            let data = &bytes[i + 12..i + 12 + len];
            assert_eq!(
                u32::from_le_bytes(bytes[i + 12 + len..i + 16 + len].try_into().unwrap()),
                masked_crc(data)
            );
            out.push(data);
            i += 16 + len;
        }
        out
    }

    /// The bytes of a new event file holding one scalar, `eval/return` = 1.5 at `step`.
    fn one_scalar_file(step: i64) -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalar("eval/return", step, 1.5).unwrap();
        w.flush().unwrap();
        std::fs::read(w.path()).unwrap()
    }

    #[test]
    fn records_are_framed() {
        let bytes = one_scalar_file(10);
        assert_eq!(framed_records(&bytes).len(), 2);
        assert!(bytes.windows(11).any(|w| w == b"eval/return"));
    }

    /// The records' bytes, past each event's wall time (field 1, a tag byte 0x09 and 8 bytes),
    /// are TensorBoard's `Event` messages encoded by hand from event.proto and summary.proto:
    /// `file_version` (field 3, "brain.Event:2"), then `step` (field 2, varint) and `summary`
    /// (field 5) holding one `Summary.Value` (field 1) with `tag` (field 1) and `simple_value`
    /// (field 2, a little-endian f32).
    #[test]
    fn events_are_tensorboards_protobuf_messages() {
        let bytes = one_scalar_file(300);
        let records = framed_records(&bytes);
        assert_eq!(records.len(), 2);
        for r in &records {
            assert_eq!(r[0], 0x09, "wall_time: field 1, 64-bit");
            let t = f64::from_le_bytes(r[1..9].try_into().unwrap());
            assert!(t > 1.6e9, "wall time {t}");
        }
        let mut version = vec![0x1a, 13];
        version.extend_from_slice(b"brain.Event:2");
        assert_eq!(&records[0][9..], &version[..]);
        // step 300 = varint ac 02; the value message is 2 + 11 + 5 = 18 bytes, the summary 20.
        let mut scalar = vec![0x10, 0xac, 0x02, 0x2a, 20, 0x0a, 18, 0x0a, 11];
        scalar.extend_from_slice(b"eval/return");
        scalar.extend_from_slice(&[0x15, 0x00, 0x00, 0xc0, 0x3f]);
        assert_eq!(&records[1][9..], &scalar[..]);
    }
}
