//! Rollout videos: animated GIF through the image crate, always; MP4 too when `ffmpeg` is on
//! PATH. Frames are RGB, H x W x 3, top row first.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};

/// Frames of one video.
pub struct Video {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Milliseconds per frame.
    pub frame_ms: u32,
    /// RGB frames.
    pub frames: Vec<Vec<u8>>,
}

/// Bytes the frames of a video of `frames` RGB frames of `width` x `height` hold in memory
/// (a video is kept whole until it is written).
pub fn bytes_for(frames: usize, width: usize, height: usize) -> u64 {
    frames as u64 * width as u64 * height as u64 * 3
}

/// Refuses a video of `frames` frames at `side` x `side` whose frames would not fit in
/// `available` bytes (`None`: not known, not checked); `what` names the setting to lower.
pub fn check_memory(
    frames: usize,
    side: usize,
    available: Option<u64>,
    what: &str,
) -> Result<(), String> {
    let need = bytes_for(frames, side, side);
    match available {
        Some(avail) if need > avail => Err(format!(
            "a video of {frames} frames at {side}x{side} holds {:.2} GB in memory, more than \
             the {:.2} GB available; use a smaller {what}",
            need as f64 / 1e9,
            avail as f64 / 1e9
        )),
        _ => Ok(()),
    }
}

impl Video {
    /// An empty video.
    pub fn new(width: u32, height: u32, frame_ms: u32) -> Video {
        Video {
            width,
            height,
            frame_ms: frame_ms.max(10),
            frames: Vec::new(),
        }
    }

    /// Append an RGB frame.
    pub fn push(&mut self, rgb: &[u8]) {
        debug_assert_eq!(rgb.len(), (self.width * self.height * 3) as usize);
        self.frames.push(rgb.to_vec());
    }

    /// Write `<stem>.gif` (and `<stem>.mp4` when ffmpeg exists). Returns the files written.
    /// Writes to a temporary name first, so a failed write leaves no half file behind.
    pub fn save(&self, stem: &Path) -> io::Result<Vec<PathBuf>> {
        let mut written = vec![self.save_gif(&stem.with_extension("gif"))?];
        if ffmpeg_available()
            && let Ok(p) = self.save_mp4(&stem.with_extension("mp4"))
        {
            written.push(p);
        }
        Ok(written)
    }

    /// Write an animated GIF.
    pub fn save_gif(&self, path: &Path) -> io::Result<PathBuf> {
        crate::atomic::write_with(path, |tmp| {
            let file = BufWriter::new(File::create(tmp)?);
            let mut enc = GifEncoder::new_with_speed(file, 10);
            enc.set_repeat(Repeat::Infinite).map_err(io::Error::other)?;
            for f in &self.frames {
                let mut rgba = RgbaImage::new(self.width, self.height);
                for (px, c) in rgba.pixels_mut().zip(f.chunks_exact(3)) {
                    *px = image::Rgba([c[0], c[1], c[2], 255]);
                }
                let delay = Delay::from_numer_denom_ms(self.frame_ms, 1);
                enc.encode_frame(Frame::from_parts(rgba, 0, 0, delay))
                    .map_err(io::Error::other)?;
            }
            Ok::<(), io::Error>(())
        })?;
        Ok(path.to_path_buf())
    }

    /// Write an MP4 (H.264) by piping raw frames to ffmpeg.
    pub fn save_mp4(&self, path: &Path) -> io::Result<PathBuf> {
        crate::atomic::write_with(path, |tmp| self.pipe_to_ffmpeg(tmp))?;
        Ok(path.to_path_buf())
    }

    /// Pipes the raw frames to ffmpeg, which writes `out` (an MP4, by its extension).
    fn pipe_to_ffmpeg(&self, out: &Path) -> io::Result<()> {
        let fps = format!("{:.3}", 1000.0 / self.frame_ms as f64);
        let mut child = Command::new("ffmpeg")
            .args([
                "-loglevel",
                "error",
                "-y",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "rgb24",
                "-s",
            ])
            .arg(format!("{}x{}", self.width, self.height))
            .args([
                "-r",
                &fps,
                "-i",
                "-",
                "-pix_fmt",
                "yuv420p",
                "-vf",
                "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            ])
            .arg(out)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        {
            let mut stdin = child.stdin.take().expect("piped");
            for f in &self.frames {
                stdin.write_all(f)?;
            }
        }
        if !child.wait()?.success() {
            return Err(io::Error::other("ffmpeg failed"));
        }
        Ok(())
    }
}

/// Whether `ffmpeg` runs.
pub fn ffmpeg_available() -> bool {
    Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A video is refused where its frames, all held until it is written, would not fit.
    #[test]
    fn videos_larger_than_the_memory_are_refused() {
        assert_eq!(bytes_for(1001, 64, 64), 1001 * 64 * 64 * 3);
        let need = bytes_for(1001, 4096, 4096);
        let e = check_memory(1001, 4096, Some(need - 1), "--size").unwrap_err();
        assert!(
            e.contains("1001 frames at 4096x4096 holds 50.38 GB") && e.ends_with("smaller --size"),
            "{e}"
        );
        check_memory(1001, 4096, Some(need), "--size").unwrap();
        check_memory(1001, 4096, None, "--size").unwrap();
    }
}
