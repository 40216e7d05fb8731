//! Published learning curves (`--anchor`): the files they are read from and their rows.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::report::plot::Curve;
use crate::report::stats;

use super::csv::csv_fields;
use super::group::entries;
use super::*;

/// Where an anchor's scores come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnchorSource {
    /// A published curve (columns agent, frame, episode_reward).
    Published,
    /// The `curves.csv` of an earlier `compare` (columns group, env_step, eval_return_mean):
    /// a result whose run directories may be gone.
    Saved,
}

/// One published agent's (or one saved group's) scores on one task, from an anchor CSV: each
/// seed's score by env step.
#[derive(Debug, Clone, PartialEq)]
pub struct Anchor {
    /// The agent (the `agent` column), e.g. "DrQ-v2"; for a saved result, the group's setting
    /// ("pixels / default").
    pub agent: String,
    /// Published or saved.
    pub source: AnchorSource,
    /// The task (the `task` column); `None` when the CSV has no such column: it then stands
    /// beside the runs of every task.
    pub task: Option<String>,
    /// Per seed (the `seed` column, in the CSV's order of first appearance; without one, the
    /// k-th row at each step is the k-th seed), env step (`frame` or `env_step`) to score.
    pub seeds: Vec<BTreeMap<u64, f64>>,
}

impl Anchor {
    /// Its name in tables and plots: "DrQ-v2 (published)", "pixels / default (saved)".
    pub fn name(&self) -> String {
        match self.source {
            AnchorSource::Published => format!("{} (published)", self.agent),
            AnchorSource::Saved => format!("{} (saved)", self.agent),
        }
    }

    /// Whether it stands beside runs of `task`.
    pub fn applies_to(&self, task: &str) -> bool {
        self.task.as_deref().is_none_or(|t| t == task)
    }

    /// Its curve: the mean and sample std of the seeds' scores at each step.
    pub fn curve(&self) -> Curve {
        let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
        for seed in &self.seeds {
            for (&step, &v) in seed {
                at.entry(step).or_default().push(v);
            }
        }
        Curve {
            label: self.name(),
            points: at
                .iter()
                .map(|(&s, v)| {
                    let (mean, std) = stats::mean_sample_std(v);
                    (s as f64, mean, std)
                })
                .collect(),
        }
    }

    /// Its scores at `step` by the rule of [`value_at`]: each seed's last score at or before
    /// `step` and at most `step / 20` before it.
    pub fn value_at(&self, step: u64) -> Option<stats::SeedScores> {
        let vals: Vec<f64> = self
            .seeds
            .iter()
            .filter_map(|s| {
                let (&at, &v) = s.range(..=step).next_back()?;
                (at + step / 20 >= step).then_some(v)
            })
            .collect();
        stats::SeedScores::of(vals)
    }
}

/// Read the anchors of `path`: a CSV or a folder, whose `*.csv` files are read in name order.
/// A CSV is either published curves (columns agent, frame, episode_reward, and optionally
/// task) or the `curves.csv` of an earlier `compare` (group, env_step, eval_return_mean, and
/// task where it has one), a saved result. One [`Anchor`] per agent (or group) and task.
pub fn read_anchors(path: &Path) -> Result<Vec<Anchor>, CompareError> {
    let mut out = Vec::new();
    for f in anchor_files(path)? {
        out.extend(read_anchor_csv(&f)?);
    }
    Ok(out)
}

/// The CSV files an `--anchor` stands for: the file itself, or a folder's `*.csv` files in
/// name order (a folder without one is an error).
pub fn anchor_files(path: &Path) -> Result<Vec<PathBuf>, CompareError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let files = entries(path, "--anchor ", |p| {
        p.extension().is_some_and(|x| x == "csv")
    })?;
    if files.is_empty() {
        return Err(CompareError::Input(format!(
            "--anchor {}: the folder holds no .csv file",
            path.display()
        )));
    }
    Ok(files)
}

/// The registry's name of a task named `name` in a published CSV: DrQ-v2's CSVs call
/// `ball_in_cup_catch` `cup_catch`; every other name is the same.
pub(super) fn registry_name(name: &str) -> &str {
    match name {
        "cup_catch" => "ball_in_cup_catch",
        n => n,
    }
}

pub(super) fn read_anchor_csv(path: &Path) -> Result<Vec<Anchor>, CompareError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        CompareError::Input(format!("cannot read --anchor {}: {e}", path.display()))
    })?;
    let mut lines = text.lines();
    let header = csv_fields(lines.next().unwrap_or(""));
    let col = |n: &str| header.iter().position(|h| h.trim() == n);
    let published = (col("agent"), col("frame"), col("episode_reward"));
    let saved = (col("group"), col("env_step"), col("eval_return_mean"));
    let ((ca, cf, cr), source) = match (published, saved) {
        ((Some(a), Some(f), Some(r)), _) => ((a, f, r), AnchorSource::Published),
        (_, (Some(g), Some(s), Some(r))) => ((g, s, r), AnchorSource::Saved),
        _ => {
            return Err(CompareError::Input(format!(
                "{}: needs columns agent, frame, episode_reward (published curves) or group, \
                 env_step, eval_return_mean (the curves.csv of compare)",
                path.display()
            )));
        }
    };
    let (ct, cs) = (col("task"), col("seed"));
    // (name, task) -> seed -> step -> score, seeds in order of first appearance.
    type Seeds = Vec<(String, BTreeMap<u64, f64>)>;
    let mut by: BTreeMap<(String, Option<String>), Seeds> = BTreeMap::new();
    let known = crate::env::task::task_names();
    let mut other_tasks = BTreeSet::new();
    for (i, l) in lines.enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let f = csv_fields(l);
        // A row that does not read is an error, not a row left out: a result is never shown
        // from part of a file without saying so.
        let bad = |what: &str| {
            CompareError::Input(format!(
                "--anchor {} line {}: {what} in '{l}'",
                path.display(),
                i + 2
            ))
        };
        let number = |c: usize, name: &str| {
            let v = f.get(c).ok_or_else(|| bad(&format!("no {name}")))?.trim();
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(&format!("{name} '{v}' is not a finite number")))
        };
        let fr = number(cf, header[cf].trim())?;
        if fr < 0.0 {
            return Err(bad(&format!("negative {}", header[cf].trim())));
        }
        let r = number(cr, header[cr].trim())?;
        let a = f
            .get(ca)
            .map(|a| a.trim())
            .filter(|a| !a.is_empty())
            .ok_or_else(|| bad(&format!("no {}", header[ca].trim())))?;
        let task = match ct {
            Some(c) => {
                let t = f
                    .get(c)
                    .map(|t| t.trim())
                    .filter(|t| !t.is_empty())
                    .ok_or_else(|| bad("no task"))?;
                let t = registry_name(t);
                if !known.contains(&t) {
                    // Published files cover tasks this program does not have.
                    other_tasks.insert(t.to_string());
                    continue;
                }
                Some(t.to_string())
            }
            None => None,
        };
        // A saved group of several tasks is labelled "TASK: setting"; the task is its own
        // column, so the name is the setting.
        let name = match &task {
            Some(t) if source == AnchorSource::Saved => {
                a.strip_prefix(&format!("{t}: ")).unwrap_or(a)
            }
            _ => a,
        };
        let seeds = by.entry((name.to_string(), task)).or_default();
        let step = fr as u64;
        let seed = match cs.and_then(|c| f.get(c)) {
            Some(s) => s.trim().to_string(),
            // Without a seed column: the first seed lacking this step.
            None => seeds
                .iter()
                .find(|(_, m)| !m.contains_key(&step))
                .map(|(k, _)| k.clone())
                .unwrap_or_else(|| format!("#{}", seeds.len())),
        };
        match seeds.iter_mut().find(|(k, _)| *k == seed) {
            Some((_, m)) => {
                m.insert(step, r);
            }
            None => seeds.push((seed, BTreeMap::from([(step, r)]))),
        }
    }
    if !other_tasks.is_empty() {
        eprintln!(
            "note: --anchor {}: rows of tasks this program does not have are left out ({})",
            path.display(),
            other_tasks.into_iter().collect::<Vec<_>>().join(", ")
        );
    }
    if by.is_empty() {
        return Err(CompareError::Input(format!(
            "{}: no rows with a name, a step and a score",
            path.display()
        )));
    }
    Ok(by
        .into_iter()
        .map(|((agent, task), seeds)| Anchor {
            agent,
            source,
            task,
            seeds: seeds.into_iter().map(|(_, m)| m).collect(),
        })
        .collect())
}
