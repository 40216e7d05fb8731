//! The report of `ddpg-pixels compare`: runs grouped by what they trained (task, observation,
//! preset and every setting that differs from the preset), their scores at chosen env steps
//! (`compare.md`), their learning curves beside any published ones (`compare.png`) and every
//! seed's evaluations (`curves.csv`).

mod anchors;
mod csv;
mod group;
mod judge;
mod report;
mod saved;
#[cfg(test)]
mod tests;

pub use anchors::{Anchor, AnchorSource, anchor_files, read_anchors};
pub use group::{Comparison, RunGroup, expand_run_dirs, group_curve, group_label, value_at};
pub use judge::{Judgement, PairedTask, Verdict};
pub use report::{Report, step_label, write_report};
pub use saved::{SavedRun, read_saved_runs};

/// A comparison's failure: bad input (runs, anchor file) or a report that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A run or the anchor file is missing or malformed.
    #[error("{0}")]
    Input(String),
    /// Writing the report failed.
    #[error("{0}")]
    Output(String),
}

impl From<std::io::Error> for CompareError {
    fn from(e: std::io::Error) -> Self {
        CompareError::Output(e.to_string())
    }
}

/// "1 seed", "2 seeds".
pub fn seeds_text(n: usize) -> String {
    if n == 1 {
        "1 seed".into()
    } else {
        format!("{n} seeds")
    }
}
