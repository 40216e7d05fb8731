//! Runs grouped by what they trained: task, observation, preset and every setting that
//! differs from the preset.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::report::plot::Curve;
use crate::report::{EvalRow, read_eval_rows_counted, stats};
use crate::train::config::TrainConfig;
use crate::train::{RunDir, RunSummary};

use super::*;

/// One group of runs in a comparison (same task, observation mode, preset and settings).
#[derive(Debug, Clone)]
pub struct RunGroup {
    /// e.g. "pixels / default" (with runs of several tasks, "cartpole_swingup: pixels / default").
    pub label: String,
    /// The runs' task.
    pub task: String,
    /// What was trained, without the task: "pixels / default", "state / default (...)".
    pub setting: String,
    /// (seed, run dir, eval rows, summary).
    pub runs: Vec<(u64, PathBuf, Vec<EvalRow>, Option<RunSummary>)>,
}

/// Runs grouped for a comparison.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// The groups by label.
    pub groups: BTreeMap<String, RunGroup>,
    /// The tasks of the runs.
    pub tasks: BTreeSet<String>,
    /// How many of the runs are saved ones (`--include`), without a run directory.
    pub saved: usize,
}

impl Comparison {
    /// Groups runs (each a run directory and its configuration), reading their evaluations
    /// (metrics) and summary.json where there is one. With runs of several tasks each group's
    /// label starts with its task, so that no group mixes tasks.
    pub fn of_runs(runs: Vec<(PathBuf, TrainConfig)>) -> Result<Comparison, CompareError> {
        Self::of(runs, Vec::new())
    }

    /// [`Comparison::of_runs`] with `saved` runs (`--include`) beside the run directories: each
    /// joins the group of its task and setting, without a summary. A saved run that is also a
    /// run directory (same task, setting, seed and directory name) or that is saved twice is
    /// an error, as each run counts once.
    pub fn of(
        runs: Vec<(PathBuf, TrainConfig)>,
        saved: Vec<SavedRun>,
    ) -> Result<Comparison, CompareError> {
        let tasks: BTreeSet<String> = runs
            .iter()
            .map(|(_, c)| c.env.task.clone())
            .chain(saved.iter().map(|r| r.task.clone()))
            .collect();
        let label_of = |task: &str, setting: &str| {
            if tasks.len() > 1 {
                format!("{task}: {setting}")
            } else {
                setting.to_string()
            }
        };
        let mut groups: BTreeMap<String, RunGroup> = BTreeMap::new();
        for (run, cfg) in runs {
            let dir = RunDir::unlocked(&run);
            let jsonl = dir.metrics().jsonl;
            let (rows, unread) = read_eval_rows_counted(&jsonl).map_err(|e| {
                CompareError::Input(format!("{}: no metrics ({e})", jsonl.display()))
            })?;
            if unread > 0 {
                eprintln!(
                    "warning: {}: {unread} line(s) do not read as metrics rows and are left out",
                    jsonl.display()
                );
            }
            // A run still training has no summary.json yet; one that does not read is said.
            let summary: Option<RunSummary> = match dir.read_summary() {
                Some(Ok(v)) => Some(v),
                Some(Err(e)) => {
                    eprintln!(
                        "warning: {}: does not read ({e}); its wall-clock and rates are left out",
                        dir.summary_file().display()
                    );
                    None
                }
                None => None,
            };
            let setting = group_label(&cfg);
            let label = label_of(&cfg.env.task, &setting);
            groups
                .entry(label.clone())
                .or_insert_with(|| RunGroup {
                    label,
                    task: cfg.env.task.clone(),
                    setting,
                    runs: vec![],
                })
                .runs
                .push((cfg.seed, run, rows, summary));
        }
        // Where each saved run came from, by (task, setting, seed, run name). One file may hold
        // two runs of one name (run directories of one name in two folders); two files may not.
        let mut included: BTreeMap<(String, String, u64, String), PathBuf> = BTreeMap::new();
        let n_saved = saved.len();
        // The run directories' (label, seed, name, path).
        let dirs: Vec<(String, u64, String, PathBuf)> = groups
            .values()
            .flat_map(|g| {
                g.runs
                    .iter()
                    .map(|(seed, dir, _, _)| (g.label.clone(), *seed, run_name(dir), dir.clone()))
            })
            .collect();
        for r in saved {
            let label = label_of(&r.task, &r.setting);
            let key = (r.task.clone(), r.setting.clone(), r.seed, r.run.clone());
            let what = format!("run {} ({}: {}, seed {})", r.run, r.task, r.setting, r.seed);
            let matched = "runs are matched by task, setting, seed and run directory name, and \
                           each counts once";
            if let Some(first) = included.get(&key).filter(|f| **f != r.from) {
                return Err(CompareError::Input(format!(
                    "{what} is in --include {} and in --include {}: {matched}; give one of them",
                    first.display(),
                    r.from.display()
                )));
            }
            let live = dirs
                .iter()
                .find(|(l, seed, name, _)| *l == label && *seed == r.seed && *name == r.run);
            if let Some((_, _, _, dir)) = live {
                return Err(CompareError::Input(format!(
                    "{what} of --include {} is also the run directory {}: {matched}; give \
                     either the run directory or the --include",
                    r.from.display(),
                    dir.display()
                )));
            }
            included.insert(key, r.from.clone());
            groups
                .entry(label.clone())
                .or_insert_with(|| RunGroup {
                    label,
                    task: r.task.clone(),
                    setting: r.setting.clone(),
                    runs: vec![],
                })
                .runs
                .push((r.seed, PathBuf::from(&r.run), r.rows, None));
        }
        // Per-seed values are listed by seed, whichever source a run came from.
        for g in groups.values_mut() {
            g.runs.sort_by_key(|r| r.0);
        }
        Ok(Comparison {
            groups,
            tasks,
            saved: n_saved,
        })
    }
}

/// A run's name in `curves.csv`: its directory's name (of the absolute path for `.` or `..`).
pub(super) fn run_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .or_else(|| {
            std::fs::canonicalize(dir)
                .ok()
                .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
        })
        .unwrap_or_else(|| dir.display().to_string())
}

/// The run directories of `compare`'s arguments: a run directory (it has a config.toml) as is;
/// any other directory, such as a sweep's output root, stands for the run directories right
/// under it, in name order.
pub fn expand_run_dirs(args: &[PathBuf]) -> Result<Vec<PathBuf>, CompareError> {
    let mut out: Vec<PathBuf> = Vec::new();
    for a in args {
        if !a.exists() {
            return Err(CompareError::Input(format!(
                "{} does not exist (compare takes run directories, or folders of them)",
                a.display()
            )));
        }
        if RunDir::is_run(a) || !a.is_dir() {
            out.push(a.clone());
            continue;
        }
        let mut found = entries(a, "", RunDir::is_run)?;
        if found.is_empty() {
            return Err(CompareError::Input(format!(
                "{} is neither a run directory nor a folder of run directories",
                a.display()
            )));
        }
        out.append(&mut found);
    }
    // One run given twice (or by two paths) would count as two seeds.
    let mut seen: BTreeMap<PathBuf, &PathBuf> = BTreeMap::new();
    for p in &out {
        let key = std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
        if let Some(first) = seen.insert(key, p) {
            return Err(CompareError::Input(format!(
                "run directory {} is given twice (also as {}): each run counts once",
                p.display(),
                first.display()
            )));
        }
    }
    Ok(out)
}

/// The entries of folder `dir` that `keep` accepts, in name order; `what` names the argument
/// in the message when the folder cannot be read.
pub(super) fn entries(
    dir: &Path,
    what: &str,
    keep: impl Fn(&Path) -> bool,
) -> Result<Vec<PathBuf>, CompareError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| CompareError::Input(format!("cannot read {what}{}: {e}", dir.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| keep(p))
        .collect();
    v.sort();
    Ok(v)
}

/// The group's scores at `step`, summarised over its seeds (mean, sample std, IQM and its 95%
/// bootstrap interval): each seed's last evaluation at or before `step` and at most `step / 20`
/// before it (so a run stopped early does not count with an old score). Seeds without such an
/// evaluation are left out; `None` when no seed has one.
pub fn value_at(group: &RunGroup, step: u64) -> Option<stats::SeedScores> {
    let vals: Vec<f64> = group
        .runs
        .iter()
        .filter_map(|(_, _, rows, _)| score_at(rows, step))
        .collect();
    stats::SeedScores::of(vals)
}

/// One run's score at `step`: its last evaluation at or before `step` and at most `step / 20`
/// before it; `None` without one.
pub(super) fn score_at(rows: &[EvalRow], step: u64) -> Option<f64> {
    rows.iter()
        .rev()
        .find(|r| r.step <= step && r.step + step / 20 >= step)
        .map(|r| r.mean)
}

/// A comparison group's name: `obs / preset`, plus every agent or env setting that differs
/// from the preset (e.g. `pixels / default (agent.precision=fp32)`), so that modified runs are
/// never averaged with the preset's.
pub fn group_label(cfg: &TrainConfig) -> String {
    let base = format!("{} / {}", cfg.env.obs, cfg.preset);
    let preset = TrainConfig::preset(cfg.preset, &cfg.env.task, cfg.env.obs);
    // The loop's own setting that changes what is learned (the rest of the top level, seeds,
    // lengths, threads, logging and checkpoint intervals, does not).
    let mut changed = Vec::new();
    if cfg.updates_per_step != preset.updates_per_step {
        changed.push(format!("updates_per_step={}", cfg.updates_per_step));
    }
    if cfg.update_every != preset.update_every {
        changed.push(format!("update_every={}", cfg.update_every));
    }
    if cfg.actor_thread != preset.actor_thread {
        changed.push(format!("actor_thread={}", cfg.actor_thread));
    }
    let sections = [
        (
            "agent",
            serde_json::to_value(&cfg.agent),
            serde_json::to_value(&preset.agent),
        ),
        (
            "env",
            serde_json::to_value(&cfg.env),
            serde_json::to_value(&preset.env),
        ),
    ];
    for (name, got, want) in sections {
        let (Ok(serde_json::Value::Object(got)), Ok(serde_json::Value::Object(want))) = (got, want)
        else {
            continue;
        };
        for (k, v) in &got {
            // The GL back end changes how frames are made, not what is learned; a run records
            // the look the preset's `auto` picked on its machine.
            if name == "env" && (k == "gl" || (k == "look" && want.get(k) == Some(&"auto".into())))
            {
                continue;
            }
            if want.get(k) != Some(v) {
                let v = v
                    .as_str()
                    .map(str::to_string)
                    .unwrap_or_else(|| v.to_string());
                changed.push(format!("{name}.{k}={v}"));
            }
        }
    }
    if changed.is_empty() {
        base
    } else {
        format!("{base} ({})", changed.join(", "))
    }
}

/// The group's learning curve: mean and sample std over its seeds at each env step that every
/// seed evaluated at.
pub fn group_curve(g: &RunGroup) -> Curve {
    let mut steps: Vec<u64> = g
        .runs
        .iter()
        .flat_map(|r| r.2.iter().map(|e| e.step))
        .collect();
    steps.sort_unstable();
    steps.dedup();
    let points = steps
        .into_iter()
        .filter_map(|s| {
            let vals: Vec<f64> = g
                .runs
                .iter()
                .filter_map(|r| r.2.iter().find(|e| e.step == s).map(|e| e.mean))
                .collect();
            if vals.len() < g.runs.len() {
                return None;
            }
            let (mean, std) = stats::mean_sample_std(&vals);
            Some((s as f64, mean, std))
        })
        .collect();
    Curve {
        label: format!("ours: {} ({})", g.label, seeds_text(g.runs.len())),
        points,
    }
}
