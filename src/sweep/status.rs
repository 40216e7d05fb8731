//! Where each run of a sweep stands, read from its directory, and the check that existing
//! run directories are the spec's.

use toml::Value;

use crate::train::{RunDir, TrainConfig};

use super::*;

/// Where a run stands, read from its directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunStatus {
    /// `summary.json` exists: the run finished.
    Complete,
    /// A checkpoint exists (`checkpoints/latest/trainer.json`, or the previous one if a swap
    /// was cut) and no `summary.json`: the run stopped and can be resumed.
    Resumable,
    /// Neither: the run starts from the beginning (anything left in its directory is replaced).
    New,
}

impl RunStatus {
    /// A one-word name: `complete`, `resumable` or `new`.
    pub fn as_str(&self) -> &'static str {
        match self {
            RunStatus::Complete => "complete",
            RunStatus::Resumable => "resumable",
            RunStatus::New => "new",
        }
    }
}

/// Where a run stands: complete, resumable or new (see [`RunStatus`]). With `steps` (the
/// spec's), a finished run that stopped short of them is resumable: the sweep extends it; and
/// a stopped one whose checkpoint is already at or past them is complete (a resume could not
/// go on). Without them the run's own total counts, as its latest checkpoint records it: a
/// finished run extended by hand and stopped short of its new total is resumable.
pub fn status(run: &RunSpec, steps: Option<u64>) -> RunStatus {
    let dir = RunDir::unlocked(&run.dir);
    let latest = dir.latest();
    let resumable = latest.is_some();
    let (at, going_to) = latest.as_ref().map_or((None, None), |ck| ck.progress());
    // Without the spec's steps, the run's own: the total its latest checkpoint was going to
    // (a run extended by hand past an earlier finish is not complete until it gets there).
    let target = steps.or(going_to);
    if dir.finished() && (target.is_none() || !resumable || dir.finished_steps() >= target) {
        RunStatus::Complete
    } else if resumable {
        match (target, at) {
            (Some(s), Some(at)) if at >= s => RunStatus::Complete,
            _ => RunStatus::Resumable,
        }
    } else {
        RunStatus::New
    }
}

/// Where a run stands for `sweep --list`: its status, whether a process trains it now, the
/// env steps it reached and is going to, and its latest evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct RunProgress {
    /// Complete, resumable or new, as [`status`] reads it.
    pub status: RunStatus,
    /// A process holds the run directory's lock: it is training there now.
    pub training: bool,
    /// Env steps reached: the last metrics row's while it trains, else the summary's (a
    /// complete run) or the latest checkpoint's (a resumable one).
    pub step: Option<u64>,
    /// The env steps the run goes to: the spec's, else the run's own.
    pub steps: Option<u64>,
    /// The latest evaluation at or before `step`: its env step and mean return.
    pub eval: Option<(u64, f64)>,
}

impl RunProgress {
    /// The status word: `training` for a run a process trains now (unless complete), else
    /// [`RunStatus::as_str`].
    pub fn word(&self) -> &'static str {
        if self.training && self.status != RunStatus::Complete {
            "training"
        } else {
            self.status.as_str()
        }
    }

    /// What it reached, in words: `40000 of 100000 env steps, eval 612 at 40000`; empty for
    /// a run that has not started.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        match (self.step, self.steps) {
            (Some(at), Some(of)) => parts.push(format!("{at} of {of} env steps")),
            (Some(at), None) => parts.push(format!("{at} env steps")),
            _ => {}
        }
        if let Some((at, mean)) = self.eval {
            parts.push(format!("eval {mean:.0} at {at}"));
        }
        parts.join(", ")
    }
}

/// Reads where `run` stands (see [`RunProgress`]); `steps` is the spec's, as for [`status`].
pub fn progress(run: &RunSpec, steps: Option<u64>) -> RunProgress {
    let st = status(run, steps);
    let dir = RunDir::unlocked(&run.dir);
    let training = crate::train::rundir::in_use(&run.dir);
    let latest = dir.latest();
    let (saved, going_to) = latest.as_ref().map_or((None, None), |ck| ck.progress());
    let jsonl = dir.metrics().jsonl;
    let step = if training {
        last_metrics_step(&jsonl).or(saved)
    } else {
        match st {
            RunStatus::Complete => dir.finished_steps().or(saved),
            RunStatus::Resumable => saved,
            RunStatus::New => None,
        }
    };
    // Evaluations past the step reached (rows a stopped run logged after its checkpoint, which
    // a resume drops) are not where it stands.
    let eval = match st {
        RunStatus::New if !training => None,
        _ => crate::report::metrics::read_eval_rows(&jsonl)
            .ok()
            .and_then(|rows| {
                rows.iter()
                    .rev()
                    .find(|r| step.is_none_or(|s| r.step <= s))
                    .map(|r| (r.step, r.mean))
            }),
    };
    RunProgress {
        status: st,
        training,
        step,
        steps: steps.or(going_to).or_else(|| dir.finished_steps()),
        eval,
    }
}

/// The env step of the last row of a metrics JSON-lines file that reads as one.
fn last_metrics_step(jsonl: &std::path::Path) -> Option<u64> {
    let text = std::fs::read_to_string(jsonl).ok()?;
    text.lines().rev().find_map(|l| {
        serde_json::from_str::<serde_json::Value>(l)
            .ok()
            .and_then(|v| v.get("step").and_then(|s| s.as_u64()))
    })
}

/// The settings a run of the sweep trains with, as `train_args` starts it (threads and steps
/// aside).
pub(super) fn planned_config(run: &RunSpec, spec: &SweepSpec) -> Result<TrainConfig, String> {
    let mut cfg = TrainConfig::preset(spec.preset, &run.task, run.obs).with_sets(&run.sets)?;
    cfg.seed = run.seed;
    Ok(cfg)
}

/// The dotted keys whose values differ between two config tables.
pub(super) fn differing_keys(
    a: &toml::Table,
    b: &toml::Table,
    prefix: &str,
    out: &mut Vec<String>,
) {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for k in keys {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (a.get(k), b.get(k)) {
            (Some(Value::Table(x)), Some(Value::Table(y))) => differing_keys(x, y, &path, out),
            (x, y) if x != y => {
                let show = |v: Option<&Value>| v.map_or("missing".to_string(), |v| v.to_string());
                out.push(format!(
                    "{path} = {} there, {} in the spec",
                    show(x),
                    show(y)
                ));
            }
            _ => {}
        }
    }
}

/// Refuses a sweep whose existing run directories it would misreport or lose: a run made
/// with other settings than the spec gives it now (it would be skipped or resumed as if it
/// were the spec's), and a run with training progress but no checkpoint to resume from (it
/// would be started again, its files replaced), unless a process is training it now (its run
/// directory is locked: a Slurm array task, say, before its first checkpoint). Threads and
/// steps may differ: the sweep sets its own threads, and extends runs to its steps.
pub fn check_existing(spec: &SweepSpec, runs: &[RunSpec]) -> Result<(), SweepError> {
    let mut problems = Vec::new();
    for run in runs {
        let dir = RunDir::unlocked(&run.dir);
        if !RunDir::is_run(&run.dir) {
            continue;
        }
        let theirs = dir.read_config().map_err(|e| input(e.to_string()))?;
        let mut ours = planned_config(run, spec).map_err(input)?;
        // A run records the look its machine picked for `auto`.
        if ours.env.look == crate::render::RenderLook::Auto {
            ours.env.look = theirs.env.look;
        }
        let norm = |mut c: TrainConfig| {
            c.threads = 0;
            c.steps = 0;
            c.env.gl = crate::render::GlChoice::Auto;
            c.to_toml()
        };
        let mut diff = Vec::new();
        differing_keys(&norm(theirs), &norm(ours), "", &mut diff);
        if !diff.is_empty() {
            problems.push(format!(
                "{} was made with other settings: {}",
                run.dir.display(),
                diff.join("; ")
            ));
        } else if status(run, spec.steps) == RunStatus::New
            && dir.has_progress()
            && !crate::train::rundir::in_use(&run.dir)
        {
            problems.push(format!(
                "{} has trained but has no checkpoint to resume from (it stopped before its \
                 first checkpoint)",
                run.dir.display()
            ));
        }
    }
    if problems.is_empty() {
        return Ok(());
    }
    Err(input(format!(
        "the sweep would misreport or overwrite existing runs:\n  {}\nremove those run \
         directories to run them again with the spec's settings, or give the sweep another out",
        problems.join("\n  ")
    )))
}
