//! Errors of the replay buffer.

use std::path::PathBuf;

/// Errors of the replay buffer, each with a message meant for the person running training.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The configuration cannot be used.
    #[error("invalid replay configuration: {0}")]
    InvalidConfig(String),
    /// The buffer would not fit in memory.
    #[error(
        "replay buffer of capacity {capacity} needs {} but only {} is available \
         (MemAvailable in /proc/meminfo); use a capacity of at most {suggested_capacity}",
        human_bytes(*.needed),
        human_bytes(*.available)
    )]
    InsufficientMemory {
        /// Bytes the buffer needs.
        needed: u64,
        /// Bytes available.
        available: u64,
        /// The capacity asked for.
        capacity: usize,
        /// A capacity that fits in 90% of the available memory.
        suggested_capacity: usize,
    },
    /// A frame of the wrong kind or length.
    #[error(
        "frame mismatch: buffer stores {expected_kind} frames of {expected_len} elements, got {got_kind} with {got_len}"
    )]
    FrameMismatch {
        /// The kind the buffer stores.
        expected_kind: &'static str,
        /// Elements per frame the buffer stores.
        expected_len: usize,
        /// The kind passed in.
        got_kind: &'static str,
        /// Elements passed in.
        got_len: usize,
    },
    /// An action of the wrong length.
    #[error("action has {got} elements, the buffer expects action_dim = {expected}")]
    ActionLen {
        /// Configured action_dim.
        expected: usize,
        /// Length passed in.
        got: usize,
    },
    /// A reward or discount that is NaN or infinite.
    #[error("non-finite {what} pushed: {value}")]
    NonFinite {
        /// "reward" or "discount".
        what: &'static str,
        /// The value.
        value: f32,
    },
    /// `push` without an episode open.
    #[error(
        "push called with no episode open: call start_episode after reset (and after a step with last = true)"
    )]
    NoOpenEpisode,
    /// Nothing to sample yet.
    #[error("the replay buffer has no sampleable transitions yet")]
    Empty,
    /// The batch buffers do not match the configuration.
    #[error(
        "batch buffers do not match the replay configuration for size {size}; build it with Batch::new"
    )]
    BatchMismatch {
        /// The batch's size field.
        size: usize,
    },
    /// A transition id that is not (or no longer, or not yet) available.
    #[error("transition {id} is not available in the buffer")]
    NotAvailable {
        /// The id asked for.
        id: u64,
    },
    /// A row index past the batch end.
    #[error("row {row} is outside a batch of size {size}")]
    RowOutOfRange {
        /// Row asked for.
        row: usize,
        /// Batch size.
        size: usize,
    },
    /// An I/O failure while saving or loading.
    #[error("replay file {}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// The file is not a replay buffer file.
    #[error("{} is not a replay buffer file (bad magic header)", .path.display())]
    NotReplayFile {
        /// The file.
        path: PathBuf,
    },
    /// The file has a format version this build cannot read.
    #[error("replay file {} has format version {found}; this build reads version {supported}", .path.display())]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// Version in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// The file ends early.
    #[error("replay file {} is truncated: {actual} bytes, expected {expected}", .path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Bytes expected.
        expected: u64,
        /// Bytes found.
        actual: u64,
    },
    /// The file's contents are inconsistent.
    #[error("replay file {} is corrupt: {reason}", .path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

fn human_bytes(b: u64) -> String {
    const GB: f64 = 1e9;
    if b as f64 >= 0.1 * GB {
        format!("{:.2} GB ({b} bytes)", b as f64 / GB)
    } else {
        format!("{:.1} MB ({b} bytes)", b as f64 / 1e6)
    }
}
