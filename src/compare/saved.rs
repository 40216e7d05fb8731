//! The runs of an earlier comparison's `curves.csv` (`--include`), read back as runs of ours.

use std::path::{Path, PathBuf};

use crate::report::EvalRow;

use super::csv::csv_fields;
use super::*;

/// One run's evaluations as the `curves.csv` of an earlier `compare` saved them (`compare
/// --include`): a run whose directory may be gone, counted as ours beside the run directories.
#[derive(Debug, Clone, PartialEq)]
pub struct SavedRun {
    /// The task (the `task` column).
    pub task: String,
    /// What was trained, without the task (the `group` column, "TASK: " removed).
    pub setting: String,
    /// The `seed` column.
    pub seed: u64,
    /// The run directory's name (the `run` column).
    pub run: String,
    /// Its evaluations by env step. Only the step, mean and std are saved: the other fields
    /// are the mean (lowest, highest), 0 episodes and 0 s, and no report reads them.
    pub rows: Vec<EvalRow>,
    /// The file it was read from.
    pub from: PathBuf,
}

/// Reads the runs of `path`, the `curves.csv` of an earlier `compare` (columns group, seed,
/// run, env_step, eval_return_mean, task, and eval_return_std where it has one). A row that
/// does not read, a task this program does not have and a run with two rows at one step are
/// errors: an included result is never shown from part of its file.
pub fn read_saved_runs(path: &Path) -> Result<Vec<SavedRun>, CompareError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        CompareError::Input(format!("cannot read --include {}: {e}", path.display()))
    })?;
    let mut lines = text.lines();
    let header = csv_fields(lines.next().unwrap_or(""));
    let col = |n: &str| header.iter().position(|h| h.trim() == n);
    let need = [
        "group",
        "seed",
        "run",
        "env_step",
        "eval_return_mean",
        "task",
    ];
    let missing: Vec<&str> = need.iter().copied().filter(|n| col(n).is_none()).collect();
    if !missing.is_empty() {
        let hint = if ["agent", "frame", "episode_reward"]
            .iter()
            .all(|n| col(n).is_some())
        {
            "published curves stand beside the runs as --anchor"
        } else {
            "it takes the curves.csv that compare writes; one without a task column can stand \
             beside the runs as --anchor"
        };
        return Err(CompareError::Input(format!(
            "--include {}: no {} {} ({hint})",
            path.display(),
            if missing.len() == 1 {
                "column"
            } else {
                "columns"
            },
            missing.join(", ")
        )));
    }
    let [cg, cs, cr, ce, cm, ct] = need.map(|n| col(n).unwrap_or_default());
    let csd = col("eval_return_std");
    let known = crate::env::task::task_names();
    let mut runs: Vec<SavedRun> = Vec::new();
    for (i, l) in lines.enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let f = csv_fields(l);
        let bad = |what: String| {
            CompareError::Input(format!(
                "--include {} line {}: {what} in '{l}'",
                path.display(),
                i + 2
            ))
        };
        let field = |c: usize, name: &str| {
            f.get(c)
                .map(|v| v.trim())
                .filter(|v| !v.is_empty())
                .ok_or_else(|| bad(format!("no {name}")))
        };
        let number = |c: usize, name: &str| {
            let v = field(c, name)?;
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("{name} '{v}' is not a finite number")))
        };
        let task = field(ct, "task")?;
        if !known.contains(&task) {
            return Err(bad(format!("task '{task}' is not one of this program's")));
        }
        let group = field(cg, "group")?;
        let setting = group.strip_prefix(&format!("{task}: ")).unwrap_or(group);
        let seed = field(cs, "seed")?;
        let seed: u64 = seed
            .parse()
            .map_err(|_| bad(format!("seed '{seed}' is not a whole number")))?;
        let run = field(cr, "run")?;
        if run.contains(['/', '\\']) || run == "." || run == ".." {
            return Err(bad(format!("run '{run}' is not a run directory's name")));
        }
        let step = field(ce, "env_step")?;
        let step: u64 = step
            .parse()
            .map_err(|_| bad(format!("env_step '{step}' is not a whole number")))?;
        let mean = number(cm, "eval_return_mean")?;
        let std = match csd {
            Some(c) => number(c, "eval_return_std")?,
            None => 0.0,
        };
        let row = EvalRow {
            step,
            mean,
            std,
            min: mean,
            max: mean,
            episodes: 0,
            wall: 0.0,
        };
        // A run's rows are written together: rows of the same name after another run's are a
        // second run of that name (run directories of one name in two folders).
        let same =
            |r: &SavedRun| r.task == task && r.setting == setting && r.seed == seed && r.run == run;
        match runs.last_mut().filter(|r| same(r)) {
            Some(r) if r.rows.iter().any(|e| e.step == step) => {
                return Err(bad(format!("a second row of run {run} at env step {step}")));
            }
            Some(r) => r.rows.push(row),
            None => runs.push(SavedRun {
                task: task.to_string(),
                setting: setting.to_string(),
                seed,
                run: run.to_string(),
                rows: vec![row],
                from: path.to_path_buf(),
            }),
        }
    }
    if runs.is_empty() {
        return Err(CompareError::Input(format!(
            "--include {}: no rows",
            path.display()
        )));
    }
    for r in &mut runs {
        r.rows.sort_by_key(|e| e.step);
    }
    Ok(runs)
}
