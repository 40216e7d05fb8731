//! Save and load of a [`ReplayBuffer`] (for resume).
//!
//! Format version 1, all integers and floats little-endian:
//!
//! ```text
//! magic    8 bytes  "DDPGRPL\x01"
//! version  u32      1
//! config   capacity u64, obs kind u8 (0 pixels, 1 state), channels/dim u64, height u64,
//!          width u64, frame_stack u64, action_dim u64, n_step u64, gamma f32
//! state    head u64, tail u64, open u8
//! rng      present u8, 32 bytes of ReplayRng state (zeros when absent)
//! used     u64      physical slots written, [0, used)
//! arrays   flags u8[used], reward f32[used], discount f32[used], action f32[used*action_dim],
//!          frames (u8 or f32)[used*frame_len]   -- ring order, i.e. physical slot order
//! footer   8 bytes  "RPLEND\0\0"
//! ```
//!
//! The file is written to a temporary file in the same directory, flushed, fsynced and then
//! renamed over the target (and the directory fsynced), so a crash mid-write leaves any
//! previous file intact.

use super::{FIRST, LAST, Obs, ObsSpec, ReplayBuffer, ReplayConfig, ReplayError, ReplayRng};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"DDPGRPL\x01";
const FOOTER: &[u8; 8] = b"RPLEND\0\0";
const VERSION: u32 = 1;
/// Bytes from the start of the file to the first array.
const HEADER_LEN: u64 = 8 + 4 + (8 + 1 + 8 * 6 + 4) + (8 + 8 + 1) + (1 + 32) + 8;
/// Elements converted per chunk when writing or reading f32 arrays.
const CHUNK: usize = 1 << 16;

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_f32s(w: &mut impl Write, xs: &[f32], scratch: &mut Vec<u8>) -> std::io::Result<()> {
    for chunk in xs.chunks(CHUNK) {
        scratch.clear();
        scratch.extend(chunk.iter().flat_map(|x| x.to_le_bytes()));
        w.write_all(scratch)?;
    }
    Ok(())
}

fn read_f32s(r: &mut impl Read, xs: &mut [f32], scratch: &mut Vec<u8>) -> std::io::Result<()> {
    for chunk in xs.chunks_mut(CHUNK) {
        scratch.resize(chunk.len() * 4, 0);
        r.read_exact(scratch)?;
        for (x, b) in chunk.iter_mut().zip(scratch.chunks_exact(4)) {
            *x = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
    }
    Ok(())
}

/// Bytes of the arrays for `used` slots.
fn arrays_len(cfg: &ReplayConfig, used: u64) -> u64 {
    let per =
        1 + 4 + 4 + 4 * cfg.action_dim as u64 + (cfg.obs.numel() * cfg.obs.elem_bytes()) as u64;
    used * per
}

impl ReplayBuffer {
    /// Saves the buffer to `path` (atomically: temporary file, fsync, rename).
    pub fn save(&self, path: &Path) -> Result<(), ReplayError> {
        self.save_with_rng(path, None)
    }

    /// Saves the buffer and, if given, the sampling RNG's state, so that after
    /// [`load_with_rng`](Self::load_with_rng) sampling continues identically.
    pub fn save_with_rng(&self, path: &Path, rng: Option<&ReplayRng>) -> Result<(), ReplayError> {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        crate::atomic::write_with(path, |tmp| self.write_to(tmp, rng)).map_err(io_err(path))?;
        // Make the rename itself durable.
        File::open(&dir)
            .and_then(|d| d.sync_all())
            .map_err(io_err(&dir))
    }

    fn write_to(&self, tmp: &Path, rng: Option<&ReplayRng>) -> std::io::Result<()> {
        let file = File::create(tmp)?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        let cfg = &self.cfg;
        w.write_all(MAGIC)?;
        w.write_all(&VERSION.to_le_bytes())?;
        let (kind, a, b, c) = match cfg.obs {
            ObsSpec::Pixels {
                channels,
                height,
                width,
            } => (0u8, channels, height, width),
            ObsSpec::State { dim } => (1u8, dim, 0, 0),
        };
        w.write_all(&(cfg.capacity as u64).to_le_bytes())?;
        w.write_all(&[kind])?;
        for v in [a, b, c, cfg.frame_stack, cfg.action_dim, cfg.n_step] {
            w.write_all(&(v as u64).to_le_bytes())?;
        }
        w.write_all(&cfg.gamma.to_le_bytes())?;
        w.write_all(&self.head.to_le_bytes())?;
        w.write_all(&self.tail.to_le_bytes())?;
        w.write_all(&[u8::from(self.open)])?;
        w.write_all(&[u8::from(rng.is_some())])?;
        w.write_all(&rng.map_or([0u8; 32], |r| r.to_bytes()))?;
        let used = (self.head - self.tail) as usize;
        w.write_all(&(used as u64).to_le_bytes())?;

        let mut scratch = Vec::with_capacity(CHUNK * 4);
        let ad = cfg.action_dim;
        let fl = self.frame_len;
        w.write_all(&self.flags[..used])?;
        write_f32s(&mut w, &self.reward[..used], &mut scratch)?;
        write_f32s(&mut w, &self.discount[..used], &mut scratch)?;
        write_f32s(&mut w, &self.action[..used * ad], &mut scratch)?;
        match &self.frames {
            Obs::Pixels(f) => w.write_all(&f[..used * fl])?,
            Obs::State(f) => write_f32s(&mut w, &f[..used * fl], &mut scratch)?,
        }
        w.write_all(FOOTER)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()
    }

    /// Loads a buffer saved by [`save`](Self::save) (checking memory as [`new`](Self::new)
    /// does). Truncated, foreign or inconsistent files give an error, never a panic.
    pub fn load(path: &Path) -> Result<Self, ReplayError> {
        Ok(Self::load_with_rng(path)?.0)
    }

    /// Loads a buffer and the RNG state stored by [`save_with_rng`](Self::save_with_rng)
    /// (`None` when the file holds none).
    pub fn load_with_rng(path: &Path) -> Result<(Self, Option<ReplayRng>), ReplayError> {
        let file = File::open(path).map_err(io_err(path))?;
        let actual = file.metadata().map_err(io_err(path))?.len();
        let mut r = BufReader::with_capacity(1 << 20, file);
        let truncated = |expected: u64| ReplayError::Truncated {
            path: path.to_path_buf(),
            expected,
            actual,
        };
        let corrupt = |reason: String| ReplayError::Corrupt {
            path: path.to_path_buf(),
            reason,
        };

        let mut magic = [0u8; 8];
        let got = read_up_to(&mut r, &mut magic).map_err(io_err(path))?;
        if magic[..got] != MAGIC[..got] || got == 0 {
            return Err(ReplayError::NotReplayFile {
                path: path.to_path_buf(),
            });
        }
        if got < 8 || actual < HEADER_LEN {
            return Err(truncated(HEADER_LEN));
        }
        let mut header = [0u8; (HEADER_LEN - 8) as usize];
        r.read_exact(&mut header).map_err(io_err(path))?;
        let mut h = Cursor(&header);
        let version = h.u32();
        if version != VERSION {
            return Err(ReplayError::UnsupportedVersion {
                path: path.to_path_buf(),
                found: version,
                supported: VERSION,
            });
        }
        let capacity = h.u64();
        let kind = h.u8();
        let dims: Vec<u64> = (0..6).map(|_| h.u64()).collect();
        let gamma = h.f32();
        let head = h.u64();
        let tail = h.u64();
        let open = h.u8();
        let has_rng = h.u8();
        let rng_bytes: [u8; 32] = h.take(32).try_into().expect("32 bytes");
        let used = h.u64();

        let small = |v: u64, what: &str| {
            usize::try_from(v)
                .ok()
                .filter(|&v| v <= 1 << 40)
                .ok_or_else(|| corrupt(format!("{what} = {v} is out of range")))
        };
        let obs = match kind {
            0 => ObsSpec::Pixels {
                channels: small(dims[0], "channels")?,
                height: small(dims[1], "height")?,
                width: small(dims[2], "width")?,
            },
            1 => ObsSpec::State {
                dim: small(dims[0], "dim")?,
            },
            k => return Err(corrupt(format!("unknown observation kind {k}"))),
        };
        let cfg = ReplayConfig {
            capacity: small(capacity, "capacity")?,
            obs,
            frame_stack: small(dims[3], "frame_stack")?,
            action_dim: small(dims[4], "action_dim")?,
            n_step: small(dims[5], "n_step")?,
            gamma,
        };
        cfg.validate()
            .map_err(|e| corrupt(format!("stored configuration: {e}")))?;
        let slots = cfg.capacity as u64 + 1;
        if tail > head || head - tail > slots || used != head - tail || (tail > 0 && used != slots)
        {
            return Err(corrupt(format!(
                "ring state head {head}, tail {tail}, used {used} for {slots} slots"
            )));
        }
        if open > 1 || has_rng > 1 {
            return Err(corrupt("flag byte out of range".into()));
        }
        let rng = match has_rng {
            1 => Some(
                ReplayRng::from_bytes(&rng_bytes)
                    .ok_or_else(|| corrupt("invalid RNG state".into()))?,
            ),
            _ => None,
        };
        let expected = HEADER_LEN + arrays_len(&cfg, used) + FOOTER.len() as u64;
        if actual < expected {
            return Err(truncated(expected));
        }
        if actual > expected {
            return Err(corrupt(format!(
                "{actual} bytes, expected {expected} (trailing data)"
            )));
        }

        let mut buf = ReplayBuffer::new(cfg)?;
        let used = used as usize;
        let ad = buf.cfg.action_dim;
        let fl = buf.frame_len;
        let mut scratch = Vec::with_capacity(CHUNK * 4);
        let mut read = |r: &mut BufReader<File>, buf: &mut ReplayBuffer| -> std::io::Result<()> {
            r.read_exact(&mut buf.flags[..used])?;
            read_f32s(r, &mut buf.reward[..used], &mut scratch)?;
            read_f32s(r, &mut buf.discount[..used], &mut scratch)?;
            read_f32s(r, &mut buf.action[..used * ad], &mut scratch)?;
            match &mut buf.frames {
                Obs::Pixels(f) => r.read_exact(&mut f[..used * fl])?,
                Obs::State(f) => read_f32s(r, &mut f[..used * fl], &mut scratch)?,
            }
            Ok(())
        };
        read(&mut r, &mut buf).map_err(|e| match e.kind() {
            std::io::ErrorKind::UnexpectedEof => truncated(expected),
            _ => io_err(path)(e),
        })?;
        let mut footer = [0u8; 8];
        r.read_exact(&mut footer).map_err(|_| truncated(expected))?;
        if &footer != FOOTER {
            return Err(corrupt("bad footer".into()));
        }

        buf.head = head;
        buf.tail = tail;
        buf.open = open == 1;
        // Check the bookkeeping the sampler relies on.
        if buf.flags[..used].iter().any(|&f| f & !(FIRST | LAST) != 0) {
            return Err(corrupt("unknown slot flags".into()));
        }
        buf.firsts = (tail..head).filter(|&g| buf.flag(g, FIRST)).count() as u64;
        for g in tail + 1..head {
            if buf.flag(g, FIRST) && !buf.flag(g - 1, LAST) {
                return Err(corrupt(format!(
                    "episode start at slot {g} without an end before it"
                )));
            }
        }
        if head > tail && buf.open == buf.flag(head - 1, LAST) {
            return Err(corrupt(
                "open-episode flag disagrees with the last slot".into(),
            ));
        }
        Ok((buf, rng))
    }
}

/// Reads until `buf` is full or EOF; returns the bytes read.
fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// Little-endian reader over a header whose length was checked beforehand.
struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> &'a [u8] {
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        a
    }
    fn u8(&mut self) -> u8 {
        self.take(1)[0]
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take(4).try_into().expect("4 bytes"))
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take(8).try_into().expect("8 bytes"))
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take(4).try_into().expect("4 bytes"))
    }
}
