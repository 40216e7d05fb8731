//! Settings judged against a baseline setting, the way a candidate default is judged: task by
//! task on the seeds both ran, its mean minus the baseline's beside the baseline's seed spread
//! on those seeds, and the IQM over all the paired runs of both.

use std::collections::{BTreeMap, BTreeSet};

use crate::report::stats;

use super::group::score_at;
use super::report::interval;
use super::*;

/// One task of a judgement: a setting's runs and the baseline's on the seeds both ran.
#[derive(Debug, Clone, PartialEq)]
pub struct PairedTask {
    /// The task.
    pub task: String,
    /// The seeds both ran (with a score at the step), ascending.
    pub seeds: Vec<u64>,
    /// The setting's scores on those seeds, in seed order.
    pub candidate: Vec<f64>,
    /// The baseline's scores on those seeds, in seed order.
    pub baseline: Vec<f64>,
    /// How many seeds the baseline has on the task at the step, paired or not.
    pub baseline_seeds: usize,
}

impl PairedTask {
    /// The setting's mean minus the baseline's, over the paired seeds.
    pub fn delta(&self) -> f64 {
        stats::mean(&self.candidate) - stats::mean(&self.baseline)
    }

    /// The baseline's sample std over the paired seeds; `None` below two seeds, where the
    /// spread is unknown.
    pub fn spread(&self) -> Option<f64> {
        (self.baseline.len() >= 2).then(|| stats::sample_std(&self.baseline))
    }

    /// Whether the setting falls below the baseline by more than the baseline's spread.
    pub fn drops_beyond_spread(&self) -> bool {
        self.spread().is_some_and(|s| self.delta() < -s)
    }
}

/// What the rule says of a setting against the baseline.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Every run of the baseline has its pair, the IQM over them is above the baseline's and
    /// no task falls below by more than its spread.
    Passes,
    /// Every run has its pair, and the IQM is not above the baseline's or a task falls below
    /// by more than its spread (those tasks).
    Fails {
        iqm_not_above: bool,
        tasks: Vec<String>,
    },
    /// Some of the baseline's runs have no pair yet (`paired` of `runs`); the tasks that
    /// already fall below by more than their spread.
    Incomplete {
        paired: usize,
        runs: usize,
        tasks: Vec<String>,
    },
}

/// One setting judged against the baseline at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Judgement {
    /// The setting judged, as the tables name it.
    pub setting: String,
    /// The env step.
    pub step: u64,
    /// A row per task of the baseline's on which both have a paired seed, in task order.
    pub tasks: Vec<PairedTask>,
    /// The IQM over every paired run of the setting, with its 95% stratified-bootstrap
    /// interval (tasks as strata); `None` without paired runs.
    pub candidate_iqm: Option<(f64, (f64, f64))>,
    /// The same over the baseline's runs of the same tasks and seeds.
    pub baseline_iqm: Option<(f64, (f64, f64))>,
    /// The verdict.
    pub verdict: Verdict,
}

/// Each seed's score at `step` in the runs of one task and setting; an error where a seed has
/// two runs, which leaves the pairing ambiguous.
fn seed_scores(g: &RunGroup, step: u64) -> Result<BTreeMap<u64, f64>, CompareError> {
    let mut seen: BTreeSet<u64> = BTreeSet::new();
    let mut out = BTreeMap::new();
    for (seed, dir, rows, _) in &g.runs {
        if !seen.insert(*seed) {
            return Err(CompareError::Input(format!(
                "--baseline pairs runs by seed, and {} has seed {seed} twice (one of them {}): \
                 leave one of them out",
                g.label,
                dir.display()
            )));
        }
        if let Some(v) = score_at(rows, step) {
            out.insert(*seed, v);
        }
    }
    Ok(out)
}

/// The IQM over `strata` (one per task) with its 95% interval; `None` when all are empty.
fn iqm_of(strata: &[Vec<f64>]) -> Option<(f64, (f64, f64))> {
    let pooled: Vec<f64> = strata.iter().flatten().copied().collect();
    let ci = stats::iqm_ci95(strata)?;
    Some((stats::iqm(&pooled), ci))
}

impl Comparison {
    /// The settings of the groups, as the tables name them.
    pub fn settings(&self) -> BTreeSet<&str> {
        self.groups.values().map(|g| g.setting.as_str()).collect()
    }

    /// Every other setting judged against `baseline` at `step`, in setting order. An error
    /// where `baseline` is not one of the settings or a group has a seed twice.
    pub fn judge(&self, baseline: &str, step: u64) -> Result<Vec<Judgement>, CompareError> {
        let settings = self.settings();
        if !settings.contains(baseline) {
            let known: Vec<String> = settings.iter().map(|s| format!("\"{s}\"")).collect();
            return Err(CompareError::Input(format!(
                "--baseline \"{baseline}\" is none of the compared settings: {}",
                known.join(", ")
            )));
        }
        let find = |task: &str, setting: &str| {
            self.groups
                .values()
                .find(|g| g.task == task && g.setting == setting)
        };
        let mut base: BTreeMap<&str, BTreeMap<u64, f64>> = BTreeMap::new();
        for task in &self.tasks {
            if let Some(g) = find(task, baseline) {
                let scores = seed_scores(g, step)?;
                if !scores.is_empty() {
                    base.insert(task.as_str(), scores);
                }
            }
        }
        let runs: usize = base.values().map(BTreeMap::len).sum();
        let mut out = Vec::new();
        for setting in settings.into_iter().filter(|s| *s != baseline) {
            let mut tasks = Vec::new();
            for (task, b) in &base {
                let Some(g) = find(task, setting) else {
                    continue;
                };
                let c = seed_scores(g, step)?;
                let seeds: Vec<u64> = b.keys().filter(|s| c.contains_key(s)).copied().collect();
                if seeds.is_empty() {
                    continue;
                }
                tasks.push(PairedTask {
                    task: task.to_string(),
                    candidate: seeds.iter().map(|s| c[s]).collect(),
                    baseline: seeds.iter().map(|s| b[s]).collect(),
                    seeds,
                    baseline_seeds: b.len(),
                });
            }
            if tasks.is_empty() {
                continue;
            }
            let candidate_iqm = iqm_of(
                &tasks
                    .iter()
                    .map(|t| t.candidate.clone())
                    .collect::<Vec<_>>(),
            );
            let baseline_iqm =
                iqm_of(&tasks.iter().map(|t| t.baseline.clone()).collect::<Vec<_>>());
            let below: Vec<String> = tasks
                .iter()
                .filter(|t| t.drops_beyond_spread())
                .map(|t| t.task.clone())
                .collect();
            let paired: usize = tasks.iter().map(|t| t.seeds.len()).sum();
            let verdict = if paired < runs {
                Verdict::Incomplete {
                    paired,
                    runs,
                    tasks: below,
                }
            } else {
                let iqm_not_above = match (candidate_iqm, baseline_iqm) {
                    (Some((c, _)), Some((b, _))) => c <= b,
                    _ => true,
                };
                if iqm_not_above || !below.is_empty() {
                    Verdict::Fails {
                        iqm_not_above,
                        tasks: below,
                    }
                } else {
                    Verdict::Passes
                }
            };
            out.push(Judgement {
                setting: setting.to_string(),
                step,
                tasks,
                candidate_iqm,
                baseline_iqm,
                verdict,
            });
        }
        Ok(out)
    }

    /// The judgement against `baseline` at each step of `at`, as markdown: a table per step
    /// with a row per setting, a column per task of the baseline's, the IQMs and the verdict.
    pub fn judgement_markdown(&self, baseline: &str, at: &[u64]) -> Result<String, CompareError> {
        let mut md = String::new();
        for &step in at {
            let judged = self.judge(baseline, step)?;
            md.push_str(&format!(
                "### Against {baseline} at {} env steps\n\n",
                step_label(step)
            ));
            let tasks: Vec<&String> = self
                .tasks
                .iter()
                .filter(|t| judged.iter().any(|j| j.tasks.iter().any(|p| &&p.task == t)))
                .collect();
            if judged.is_empty() {
                md.push_str("No other setting has runs on the baseline's tasks and seeds.\n\n");
                continue;
            }
            md.push_str("| setting |");
            for t in &tasks {
                md.push_str(&format!(" {t} |"));
            }
            md.push_str(
                " IQM, paired runs [95% CI] | the baseline's IQM, same runs | verdict |\n|---|",
            );
            for _ in 0..tasks.len() + 3 {
                md.push_str("---|");
            }
            md.push('\n');
            for j in &judged {
                md.push_str(&format!("| {} |", j.setting));
                for t in &tasks {
                    match j.tasks.iter().find(|p| &&p.task == t) {
                        Some(p) => md.push_str(&format!(" {} |", cell(p))),
                        None => md.push_str(" - |"),
                    }
                }
                let iqm = |v: Option<(f64, (f64, f64))>, single: bool| match v {
                    Some((m, ci)) => format!("{m:.0} {}", interval(ci, single)),
                    None => "-".into(),
                };
                let single = j.tasks.iter().all(|p| p.seeds.len() < 2);
                md.push_str(&format!(
                    " {} | {} | {} |\n",
                    iqm(j.candidate_iqm, single),
                    iqm(j.baseline_iqm, single),
                    verdict_text(&j.verdict)
                ));
            }
            md.push_str(&format!(
                "\nA cell: the setting's mean minus {baseline}'s over the seeds both ran (their \
                 count), and {baseline}'s sample std over those seeds (its spread); in bold where \
                 the setting is below by more than the spread. A setting passes when every run of \
                 {baseline} at this step has its pair, the IQM over the paired runs is above \
                 {baseline}'s over the same runs, and no task is in bold.\n\n"
            ));
        }
        Ok(md)
    }
}

/// A task's cell: "-150 (3 seeds, spread 24)", in bold where it drops beyond the spread.
fn cell(p: &PairedTask) -> String {
    let d = p.delta();
    let spread = match p.spread() {
        Some(s) => format!("spread {s:.0}"),
        None => "no spread".into(),
    };
    let text = format!("{d:+.0} ({}, {spread})", seeds_text(p.seeds.len()));
    if p.drops_beyond_spread() {
        format!("**{text}**")
    } else {
        text
    }
}

fn verdict_text(v: &Verdict) -> String {
    let beyond = |tasks: &[String]| {
        if tasks.is_empty() {
            String::new()
        } else {
            format!("below the spread on {}", tasks.join(", "))
        }
    };
    match v {
        Verdict::Passes => "passes".into(),
        Verdict::Fails {
            iqm_not_above,
            tasks,
        } => {
            let mut why = Vec::new();
            if *iqm_not_above {
                why.push("IQM not above".to_string());
            }
            if !tasks.is_empty() {
                why.push(beyond(tasks));
            }
            format!("fails: {}", why.join("; "))
        }
        Verdict::Incomplete {
            paired,
            runs,
            tasks,
        } => {
            let mut s = format!("not judged: {paired} of {runs} runs paired");
            if !tasks.is_empty() {
                s.push_str(&format!("; already {}", beyond(tasks)));
            }
            s
        }
    }
}
