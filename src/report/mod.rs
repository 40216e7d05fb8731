//! Sinks of a run: metrics (CSV, JSONL, TensorBoard event files), plots (PNG) and videos (GIF,
//! MP4 when ffmpeg is on PATH).

pub mod metrics;
pub mod plot;
pub mod stats;
pub mod tboard;
pub mod video;

pub use metrics::{
    EvalRow, MetricsFiles, MetricsWriter, TrainRow, read_eval_rows, read_eval_rows_counted,
};
