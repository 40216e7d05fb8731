//! The report of `ddpg-pixels compare`: runs grouped by what they trained (task, observation,
//! preset and every setting that differs from the preset), their scores at chosen env steps
//! (`compare.md`), their learning curves beside any published ones (`compare.png`) and every
//! seed's evaluations (`curves.csv`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::plot::{Curve, learning_curves};
use super::{EvalRow, read_eval_rows_counted, stats};
use crate::train::Summary;
use crate::train::config::TrainConfig;

/// "mean ± std" over `n` seeds, or the value alone for one seed (whose spread is unknown).
fn mean_std(mean: f64, std: f64, n: usize) -> String {
    if n == 1 {
        format!("{mean:.0}")
    } else {
        format!("{mean:.0} ± {std:.0}")
    }
}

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

/// One group of runs in a comparison (same task, observation mode, preset and settings).
#[derive(Debug, Clone)]
pub struct Group {
    /// e.g. "pixels / default" (with runs of several tasks, "cartpole_swingup: pixels / default").
    pub label: String,
    /// The runs' task.
    pub task: String,
    /// What was trained, without the task: "pixels / default", "state / default (...)".
    pub setting: String,
    /// (seed, run dir, eval rows, summary).
    pub runs: Vec<(u64, PathBuf, Vec<EvalRow>, Option<Summary>)>,
}

/// Runs grouped for a comparison.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// The groups by label.
    pub groups: BTreeMap<String, Group>,
    /// The tasks of the runs.
    pub tasks: BTreeSet<String>,
    /// How many of the runs are saved ones (`--include`), without a run directory.
    pub saved: usize,
}

/// "1 seed", "2 seeds".
pub fn seeds_text(n: usize) -> String {
    if n == 1 {
        "1 seed".into()
    } else {
        format!("{n} seeds")
    }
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
        let mut groups: BTreeMap<String, Group> = BTreeMap::new();
        for (run, cfg) in runs {
            let (rows, unread) = read_eval_rows_counted(&run).map_err(|e| {
                CompareError::Input(format!(
                    "{}: no metrics ({e})",
                    run.join("metrics.jsonl").display()
                ))
            })?;
            if unread > 0 {
                eprintln!(
                    "warning: {}: {unread} line(s) do not read as metrics rows and are left out",
                    run.join("metrics.jsonl").display()
                );
            }
            // A run still training has no summary.json yet; one that does not read is said.
            let summary: Option<Summary> = match std::fs::read(run.join("summary.json")) {
                Ok(b) => match serde_json::from_slice(&b) {
                    Ok(v) => Some(v),
                    Err(e) => {
                        eprintln!(
                            "warning: {}: does not read ({e}); its wall-clock and rates are left out",
                            run.join("summary.json").display()
                        );
                        None
                    }
                },
                Err(_) => None,
            };
            let setting = group_label(&cfg);
            let label = label_of(&cfg.env.task, &setting);
            groups
                .entry(label.clone())
                .or_insert_with(|| Group {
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
                .or_insert_with(|| Group {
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

    /// The markdown report: per group, the scores at each step of `at` and the runs' mean
    /// speed and memory, with a row per published agent of `anchors` on the same task, then a
    /// note on the statistics. With runs of several tasks, first one overview table per step
    /// (a row per task, a column per setting and per published agent, and the IQM over tasks),
    /// then one table per task under a `### TASK` heading.
    pub fn markdown(&self, at: &[u64], anchors: &[Anchor]) -> String {
        let mut md = String::new();
        if self.tasks.len() > 1 {
            for &step in at {
                md.push_str(&self.overview(step, anchors));
                md.push('\n');
            }
            for task in &self.tasks {
                md.push_str(&format!("### {task}\n\n"));
                let groups: Vec<&Group> =
                    self.groups.values().filter(|g| &g.task == task).collect();
                md.push_str(&self.table(&groups, task, at, anchors, &format!("{task}: ")));
                md.push('\n');
            }
        } else {
            let groups: Vec<&Group> = self.groups.values().collect();
            let task = self.tasks.iter().next().map(String::as_str).unwrap_or("");
            md.push_str(&self.table(&groups, task, at, anchors, ""));
        }
        md.push_str(&format!(
            "\nstd: the sample standard deviation over seeds (n - 1). IQM: the mean of the middle \
             50% of the seeds' scores (the mean below 4 seeds); its 95% interval is the percentile \
             interval of {} stratified bootstrap resamples of the seeds (rliable).",
            stats::BOOTSTRAP_REPS
        ));
        if self.tasks.len() > 1 {
            md.push_str(
                " Over tasks, the IQM pools every seed of every task and resamples the seeds \
                 within each task.",
            );
        }
        let shown: BTreeSet<bool> = anchors
            .iter()
            .filter(|a| self.tasks.iter().any(|t| a.applies_to(t)))
            .map(|a| a.source == AnchorSource::Published)
            .collect();
        let rows = match (shown.contains(&true), shown.contains(&false)) {
            (true, true) => Some("Published and saved rows"),
            (true, false) => Some("Published rows"),
            (false, true) => Some("Saved rows"),
            (false, false) => None,
        };
        if let Some(rows) = rows {
            md.push_str(&format!(
                " {rows}: the anchor CSV's seeds at the same env step, by the runs' rule."
            ));
        }
        if self.saved > 0 {
            let runs = if self.saved == 1 {
                "One run is".to_string()
            } else {
                format!("{} runs are", self.saved)
            };
            md.push_str(&format!(
                " {runs} included from an earlier compare's curves.csv (`--include`): their \
                 evaluations count in their groups; the wall-clock, rates and memory are those \
                 of the run directories alone."
            ));
        }
        md.push('\n');
        md
    }

    /// The overview at one step: a row per task, a column per setting (group label without
    /// its task) and per published agent with rows for the runs' tasks; the last row is the IQM
    /// over the tasks each column has.
    fn overview(&self, step: u64, anchors: &[Anchor]) -> String {
        let settings: BTreeSet<&str> = self.groups.values().map(|g| g.setting.as_str()).collect();
        let agents: BTreeSet<String> = anchors
            .iter()
            .filter(|a| self.tasks.iter().any(|t| a.applies_to(t)))
            .map(Anchor::name)
            .collect();
        let mut md = format!(
            "### Return at {} env steps: mean ± std (seeds)\n\n| task |",
            step_label(step)
        );
        for s in &settings {
            md.push_str(&format!(" ours: {s} |"));
        }
        for a in &agents {
            md.push_str(&format!(" {a} |"));
        }
        md.push_str("\n|---|");
        for _ in 0..settings.len() + agents.len() {
            md.push_str("---|");
        }
        md.push('\n');
        let ncols = settings.len() + agents.len();
        let mut strata: Vec<Vec<Vec<f64>>> = vec![Vec::new(); ncols];
        for task in &self.tasks {
            md.push_str(&format!("| {task} |"));
            let ours = settings.iter().map(|s| {
                self.groups
                    .values()
                    .find(|g| &g.task == task && g.setting == *s)
                    .and_then(|g| value_at(g, step))
            });
            let anchored = agents.iter().map(|ag| {
                anchors
                    .iter()
                    .find(|a| a.name() == *ag && a.applies_to(task))
                    .and_then(|a| a.value_at(step))
            });
            for (col, v) in ours.chain(anchored).enumerate() {
                match v {
                    Some(v) => {
                        md.push_str(&format!(
                            " {} ({}) |",
                            mean_std(v.mean, v.std, v.values.len()),
                            v.values.len()
                        ));
                        strata[col].push(v.values);
                    }
                    None => md.push_str(" - |"),
                }
            }
            md.push('\n');
        }
        md.push_str("| IQM over tasks [95% CI] |");
        for s in &strata {
            match stats::iqm_ci95(s) {
                Some(ci) => {
                    let pooled: Vec<f64> = s.iter().flatten().copied().collect();
                    md.push_str(&format!(
                        " {:.0} {} ({}) |",
                        stats::iqm(&pooled),
                        interval(ci, s.iter().all(|t| t.len() < 2)),
                        if s.len() == 1 {
                            "1 task".to_string()
                        } else {
                            format!("{} tasks", s.len())
                        }
                    ));
                }
                None => md.push_str(" - |"),
            }
        }
        md.push('\n');
        md
    }

    /// One markdown table of `groups` (their labels without `prefix`), then the published
    /// agents of `anchors` on `task`.
    fn table(
        &self,
        groups: &[&Group],
        task: &str,
        at: &[u64],
        anchors: &[Anchor],
        prefix: &str,
    ) -> String {
        let mut md = String::new();
        md.push_str("| runs | seeds |");
        for s in at {
            md.push_str(&format!(
                " return @ {k}: mean ± std (per seed) | IQM [95% CI] @ {k} |",
                k = step_label(*s)
            ));
        }
        md.push_str(" wall-clock (s) | env steps/s | updates/s | peak memory (GB) |\n|---|---|");
        for _ in at {
            md.push_str("---|---|");
        }
        md.push_str("---|---|---|---|\n");
        let mean = |xs: Vec<f64>| (!xs.is_empty()).then(|| stats::mean(&xs));
        let fmt =
            |v: Option<f64>, p: usize| v.map(|v| format!("{v:.p$}")).unwrap_or_else(|| "-".into());
        let cells = |v: Option<stats::Summary>| match v {
            Some(v) => format!(
                " {} ({}) | {:.0} {} |",
                mean_std(v.mean, v.std, v.values.len()),
                v.values
                    .iter()
                    .map(|x| format!("{x:.0}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                v.iqm,
                interval(v.iqm_ci, v.values.len() < 2)
            ),
            None => " - | - |".into(),
        };
        for g in groups {
            let label = g.label.strip_prefix(prefix).unwrap_or(&g.label);
            md.push_str(&format!("| {} | {} |", label, g.runs.len()));
            for &s in at {
                md.push_str(&cells(value_at(g, s)));
            }
            let sums: Vec<&Summary> = g.runs.iter().filter_map(|r| r.3.as_ref()).collect();
            md.push_str(&format!(
                " {} | {} | {} | {} |\n",
                fmt(mean(sums.iter().map(|s| s.wall_seconds).collect()), 0),
                fmt(
                    mean(sums.iter().map(|s| s.env_steps_per_second).collect()),
                    0
                ),
                fmt(mean(sums.iter().map(|s| s.updates_per_second).collect()), 1),
                fmt(
                    mean(sums.iter().map(|s| s.peak_rss_bytes as f64 / 1e9).collect()),
                    2
                ),
            ));
        }
        for a in anchors.iter().filter(|a| a.applies_to(task)) {
            let seeds = at
                .iter()
                .filter_map(|&s| a.value_at(s).map(|v| v.values.len()))
                .max()
                .unwrap_or(0);
            md.push_str(&format!("| {} | {seeds} |", a.name()));
            for &s in at {
                md.push_str(&cells(a.value_at(s)));
            }
            md.push_str(" - | - | - | - |\n");
        }
        md
    }

    /// Every seed's evaluations: group, seed, run, env step, eval return mean and std, task.
    /// `--anchor` reads it back as a saved result.
    pub fn curves_csv(&self) -> String {
        let mut csv =
            String::from("group,seed,run,env_step,eval_return_mean,eval_return_std,task\n");
        for g in self.groups.values() {
            for (seed, dir, rows, _) in &g.runs {
                let run = run_name(dir);
                for r in rows {
                    csv.push_str(&format!(
                        "{},{seed},{},{},{:.3},{:.3},{}\n",
                        csv_field(&g.label),
                        csv_field(&run),
                        r.step,
                        r.mean,
                        r.std,
                        csv_field(&g.task)
                    ));
                }
            }
        }
        csv
    }

    /// The curves of `task`'s groups, then those of the published agents of `anchors` on it,
    /// cut at twice our longest run (so that ours stay readable).
    pub fn curves(&self, task: &str, anchors: &[Anchor]) -> Vec<Curve> {
        let mut curves: Vec<Curve> = self
            .groups
            .values()
            .filter(|g| g.task == task)
            .map(group_curve)
            .collect();
        let ours = curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.0))
            .fold(0.0f64, f64::max);
        for a in anchors.iter().filter(|a| a.applies_to(task)) {
            let mut c = a.curve();
            if ours > 0.0 {
                c.points.retain(|p| p.0 <= 2.0 * ours);
            }
            curves.push(c);
        }
        curves
    }

    /// A plot's title, naming its task.
    pub fn title(task: &str) -> String {
        format!("{task}: eval return, mean ± std over seeds")
    }
}

/// The files a comparison wrote.
#[derive(Debug, Clone)]
pub struct Report {
    /// The markdown tables (also in `compare.md`).
    pub markdown: String,
    /// The plots: `compare.png` for runs of one task, else `compare_TASK.png` per task.
    pub pngs: Vec<PathBuf>,
}

/// A step count as the tables write it: `100k` for whole thousands, else the number.
pub fn step_label(step: u64) -> String {
    if step >= 1000 && step.is_multiple_of(1000) {
        format!("{}k", step / 1000)
    } else {
        step.to_string()
    }
}

/// Writes the plots (each task's curves beside the published ones of `anchors`),
/// `compare.md` (scores at the steps of `at`) and `curves.csv` into `out`, creating it.
pub fn write_report(
    cmp: &Comparison,
    at: &[u64],
    anchors: &[Anchor],
    out: &Path,
) -> Result<Report, CompareError> {
    let md = cmp.markdown(at, anchors);
    if out.exists() && !out.is_dir() {
        return Err(CompareError::Input(format!(
            "--out {} is a file, not a directory",
            out.display()
        )));
    }
    std::fs::create_dir_all(out).map_err(|e| {
        CompareError::Output(format!(
            "cannot create the --out folder {}: {e}",
            out.display()
        ))
    })?;
    let mut pngs = Vec::new();
    for task in &cmp.tasks {
        let png = if cmp.tasks.len() == 1 {
            out.join("compare.png")
        } else {
            out.join(format!("compare_{task}.png"))
        };
        learning_curves(&png, &Comparison::title(task), &cmp.curves(task, anchors))
            .map_err(CompareError::Output)?;
        pngs.push(png);
    }
    // Through a temporary file and a rename: the curves.csv replaced may be an `--include`.
    let csv = cmp.curves_csv();
    for (name, text) in [("compare.md", md.as_str()), ("curves.csv", csv.as_str())] {
        crate::train::rundir::write_atomic(&out.join(name), text.as_bytes())
            .map_err(|e| CompareError::Output(e.to_string()))?;
    }
    Ok(Report { markdown: md, pngs })
}

/// A run's name in `curves.csv`: its directory's name (of the absolute path for `.` or `..`).
fn run_name(dir: &Path) -> String {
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
        if a.join("config.toml").is_file() || !a.is_dir() {
            out.push(a.clone());
            continue;
        }
        let mut found = entries(a, "", |p| p.join("config.toml").is_file())?;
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
fn entries(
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
pub fn value_at(group: &Group, step: u64) -> Option<stats::Summary> {
    let vals: Vec<f64> = group
        .runs
        .iter()
        .filter_map(|(_, _, rows, _)| {
            rows.iter()
                .rev()
                .find(|r| r.step <= step && r.step + step / 20 >= step)
                .map(|r| r.mean)
        })
        .collect();
    stats::Summary::of(vals)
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
            if name == "env"
                && (k == "gl" || (k == "quality" && want.get(k) == Some(&"auto".into())))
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
pub fn group_curve(g: &Group) -> Curve {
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
    pub fn value_at(&self, step: u64) -> Option<stats::Summary> {
        let vals: Vec<f64> = self
            .seeds
            .iter()
            .filter_map(|s| {
                let (&at, &v) = s.range(..=step).next_back()?;
                (at + step / 20 >= step).then_some(v)
            })
            .collect();
        stats::Summary::of(vals)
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
fn registry_name(name: &str) -> &str {
    match name {
        "cup_catch" => "ball_in_cup_catch",
        n => n,
    }
}

/// A 95% interval as a table shows it: `[lo, hi]`, or a note where every stratum has one
/// seed (`single`), so that resampling cannot move the value and the interval says nothing.
fn interval((lo, hi): (f64, f64), single: bool) -> String {
    if single {
        "(one seed: no interval)".into()
    } else {
        format!("[{lo:.0}, {hi:.0}]")
    }
}

/// A CSV field as RFC 4180 writes it: quoted, with inner quotes doubled, when it holds a
/// comma, a quote or a line break (a group label such as `pixels / default (a=1, b=2)`).
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The fields of one CSV line, reading quoted fields as [`csv_field`] writes them.
fn csv_fields(line: &str) -> Vec<String> {
    let mut fields = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', true) => quoted = false,
            ('"', false) if cur.trim().is_empty() => {
                cur.clear();
                quoted = true;
            }
            (',', false) => fields.push(std::mem::take(&mut cur)),
            (c, _) => cur.push(c),
        }
    }
    fields.push(cur);
    fields
}

fn read_anchor_csv(path: &Path) -> Result<Vec<Anchor>, CompareError> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::ObsMode;
    use crate::render::GlChoice;
    use crate::train::config::Preset;

    #[test]
    fn group_labels_name_what_differs_from_the_preset() {
        let mut c = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::Pixels);
        assert_eq!(group_label(&c), "pixels / default");
        // Seeds, lengths and threads do not change the group; nor does the GL back end.
        c.seed = 7;
        c.steps = 5;
        c.threads = 1;
        c.env.gl = GlChoice::Osmesa;
        assert_eq!(group_label(&c), "pixels / default");
        // The look the preset's `auto` picked, as the run's config.toml records it.
        c.env.quality = crate::render::RenderQuality::Cheap;
        assert_eq!(group_label(&c), "pixels / default");
        let mut dmc = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::Pixels);
        dmc.env.quality = crate::render::RenderQuality::Dmc;
        assert_eq!(group_label(&dmc), "pixels / default");
        c.agent.precision = crate::agent::Precision::Fp32;
        c.agent.augment = false;
        assert_eq!(
            group_label(&c),
            "pixels / default (agent.augment=false, agent.precision=fp32)"
        );
        c.env.action_repeat = 4;
        assert!(group_label(&c).ends_with("env.action_repeat=4)"));
        c.updates_per_step = 2;
        assert!(group_label(&c).starts_with("pixels / default (updates_per_step=2, agent."));
        c.actor_thread = true;
        assert!(group_label(&c).contains("updates_per_step=2, actor_thread=true, agent."));
        let s = TrainConfig::preset(Preset::Paper, "cartpole_swingup", ObsMode::State);
        assert_eq!(group_label(&s), "state / paper");
    }

    /// A hand-written run directory: config.toml of `obs`/default with `seed`, and eval rows
    /// (step, mean) in metrics.jsonl.
    fn fake_run(root: &Path, name: &str, obs: ObsMode, seed: u64, evals: &[(u64, f64)]) -> PathBuf {
        fake_task_run(root, name, "cartpole_swingup", obs, seed, evals)
    }

    fn fake_task_run(
        root: &Path,
        name: &str,
        task: &str,
        obs: ObsMode,
        seed: u64,
        evals: &[(u64, f64)],
    ) -> PathBuf {
        let d = root.join(name);
        std::fs::create_dir_all(&d).unwrap();
        let mut c = TrainConfig::preset(Preset::Default, task, obs);
        c.seed = seed;
        std::fs::write(
            d.join("config.toml"),
            toml::to_string(&c.to_toml()).unwrap(),
        )
        .unwrap();
        let lines: Vec<String> = evals
            .iter()
            .map(|(s, m)| {
                serde_json::json!({"kind": "eval", "step": s, "mean": m, "std": 1.0, "min": m,
                    "max": m, "episodes": 10, "wall": 1.0})
                .to_string()
            })
            .collect();
        std::fs::write(d.join("metrics.jsonl"), lines.join("\n") + "\n").unwrap();
        d
    }

    /// A run listed twice, by the same or another path, or a path that does not exist, is an
    /// input error; so is an anchor row that does not read (it is never dropped quietly).
    #[test]
    fn runs_count_once_and_anchor_rows_must_read() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let a = fake_run(root, "a", ObsMode::Pixels, 1, &[(1000, 5.0)]);
        let b = fake_run(root, "b", ObsMode::Pixels, 2, &[(1000, 7.0)]);
        assert_eq!(
            expand_run_dirs(&[a.clone(), b.clone()]).unwrap(),
            [a.clone(), b.clone()]
        );
        for twice in [
            vec![a.clone(), a.clone()],
            vec![a.clone(), root.join("./a")],
            vec![root.to_path_buf(), b.clone()],
        ] {
            let e = expand_run_dirs(&twice).unwrap_err().to_string();
            assert!(e.contains("is given twice"), "{twice:?}: {e}");
        }
        let e = expand_run_dirs(&[root.join("nope")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("does not exist"), "{e}");

        let csv = root.join("anchor.csv");
        let head = "agent,frame,episode_reward\n";
        std::fs::write(&csv, format!("{head}x,1000,5\n\nx,2000,6\n")).unwrap();
        assert_eq!(read_anchors(&csv).unwrap()[0].seeds[0].len(), 2);
        for (row, what) in [
            ("x,30O,5", "frame '30O' is not a finite number"),
            ("x,1000,x", "episode_reward 'x' is not a finite number"),
            ("x,1000,NaN", "episode_reward 'NaN' is not a finite number"),
            ("x,-5,1", "negative frame"),
            ("x,1000", "no episode_reward"),
        ] {
            std::fs::write(&csv, format!("{head}x,500,1\n{row}\n")).unwrap();
            let e = read_anchors(&csv).unwrap_err().to_string();
            assert!(e.contains("line 3") && e.contains(what), "{row}: {e}");
        }
        // The columns in another order: a row without its agent (or a blank one), or without
        // its task, is an error too.
        let head = "frame,episode_reward,agent,task\n";
        for (row, what) in [
            ("2000,500", "no agent"),
            ("2000,500,,cartpole_swingup", "no agent"),
            ("2000,500,x", "no task"),
        ] {
            std::fs::write(&csv, format!("{head}1000,4,x,cartpole_swingup\n{row}\n")).unwrap();
            let e = read_anchors(&csv).unwrap_err().to_string();
            assert!(e.contains("line 3") && e.contains(what), "{row}: {e}");
        }
        // Rows of a task this program does not have are left out (published files hold every
        // task of the suite); dm_control's name for ball in cup reads as ours.
        std::fs::write(
            &csv,
            format!("{head}1000,4,x,cup_catch\n1000,9,x,humanoid_run\n"),
        )
        .unwrap();
        let anchors = read_anchors(&csv).unwrap();
        assert_eq!(anchors.len(), 1);
        assert_eq!(anchors[0].task.as_deref(), Some("ball_in_cup_catch"));
        std::fs::write(&csv, format!("{head}1000,9,x,humanoid_run\n")).unwrap();
        let e = read_anchors(&csv).unwrap_err().to_string();
        assert!(e.contains("no rows"), "{e}");
        assert_eq!(
            [step_label(100_000), step_label(1500), step_label(300)],
            ["100k", "1500", "300"]
        );
    }

    /// A group label with commas (several settings off the preset) and quotes survives the
    /// round trip through `curves.csv` as a saved result.
    #[test]
    fn labels_with_commas_read_back_from_curves_csv() {
        for s in ["plain", "a (x=1, y=2)", "say \"hi\", twice", ""] {
            assert_eq!(csv_fields(&format!("1,{},2", csv_field(s))), ["1", s, "2"]);
        }
        assert_eq!(csv_fields("a,,b"), ["a", "", "b"]);
        let tmp = tempfile::tempdir().unwrap();
        let d = fake_run(
            tmp.path(),
            "r",
            ObsMode::Pixels,
            3,
            &[(1000, 5.0), (2000, 9.5)],
        );
        let mut c = crate::train::rundir::read_config_file(&d.join("config.toml")).unwrap();
        c.agent.augment = false;
        c.agent.precision = crate::agent::Precision::Fp32;
        std::fs::write(
            d.join("config.toml"),
            toml::to_string(&c.to_toml()).unwrap(),
        )
        .unwrap();
        let label = "pixels / default (agent.augment=false, agent.precision=fp32)";
        let cmp = Comparison::of_runs(vec![(d, c)]).unwrap();
        let csv = tmp.path().join("curves.csv");
        std::fs::write(&csv, cmp.curves_csv()).unwrap();
        let saved = read_anchors(&csv).unwrap();
        assert_eq!(saved.len(), 1, "{saved:?}");
        assert_eq!(saved[0].agent, label);
        assert_eq!(saved[0].task.as_deref(), Some("cartpole_swingup"));
        assert_eq!(saved[0].seeds, [BTreeMap::from([(1000, 5.0), (2000, 9.5)])]);
    }

    #[test]
    fn runs_of_several_tasks_get_one_table_per_task() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let mut runs = Vec::new();
        for (i, (task, obs, score)) in [
            ("cartpole_swingup", ObsMode::Pixels, 500.0),
            ("cartpole_swingup", ObsMode::State, 800.0),
            ("walker_walk", ObsMode::Pixels, 300.0),
        ]
        .into_iter()
        .enumerate()
        {
            let d = fake_task_run(root, &format!("r{i}"), task, obs, 1, &[(100_000, score)]);
            let cfg = crate::train::rundir::read_config_file(&d.join("config.toml")).unwrap();
            runs.push((d, cfg));
        }
        let cmp = Comparison::of_runs(runs).unwrap();
        let md = cmp.markdown(&[100_000], &[]);
        let cart = md.find("### cartpole_swingup").expect("cartpole heading");
        let walker = md.find("### walker_walk").expect("walker heading");
        assert!(cart < walker, "{md}");
        // The per-task tables follow the overview.
        let (cart_part, walker_part) = md[cart..].split_at(walker - cart);
        assert!(md[..cart].contains("### Return at 100k env steps"), "{md}");
        assert!(
            cart_part.contains("| pixels / default | 1 | 500 (500)"),
            "{md}"
        );
        assert!(
            cart_part.contains("| state / default | 1 | 800 (800)"),
            "{md}"
        );
        assert!(!cart_part.contains("300"), "{md}");
        assert!(
            walker_part.contains("| pixels / default | 1 | 300 (300)"),
            "{md}"
        );
        assert!(!walker_part.contains("800"), "{md}");
        assert_eq!(md.matches("| runs | seeds |").count(), 2, "{md}");
        // One task: one table, no heading.
        let one = Comparison {
            groups: cmp
                .groups
                .clone()
                .into_iter()
                .filter(|(_, g)| g.task == "walker_walk")
                .collect(),
            tasks: ["walker_walk".to_string()].into(),
            saved: 0,
        };
        let md = one.markdown(&[100_000], &[]);
        assert!(
            !md.contains("###") && md.matches("| runs | seeds |").count() == 1,
            "{md}"
        );
    }

    #[test]
    fn compare_reads_values_at_steps_and_curves_by_hand() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("sweep");
        // Seed 3 stopped early (its last eval 60k) and lacks the 20k row.
        let runs = [
            fake_run(
                &root,
                "a",
                ObsMode::Pixels,
                1,
                &[(10_000, 100.0), (20_000, 200.0), (100_000, 700.0)],
            ),
            fake_run(
                &root,
                "b",
                ObsMode::Pixels,
                2,
                &[(10_000, 120.0), (20_000, 260.0), (99_000, 500.0)],
            ),
            fake_run(
                &root,
                "c",
                ObsMode::Pixels,
                3,
                &[(10_000, 110.0), (60_000, 400.0)],
            ),
            fake_run(&root, "s", ObsMode::State, 1, &[(10_000, 300.0)]),
        ];
        let group = |names: &[usize]| Group {
            label: "g".into(),
            task: "cartpole_swingup".into(),
            setting: "g".into(),
            runs: names
                .iter()
                .map(|&i| {
                    let rows = crate::report::read_eval_rows(&runs[i]).unwrap();
                    (i as u64, runs[i].clone(), rows, None)
                })
                .collect(),
        };
        let g = group(&[0, 1, 2]);
        // At 100k: each seed's last eval at or before 100k and at most 5k before it; seed 3's
        // 60k row is too old and is left out.
        let v = value_at(&g, 100_000).unwrap();
        assert_eq!(v.values, vec![700.0, 500.0]);
        assert_eq!(v.mean, 600.0);
        assert!(
            (v.std - 141.421_356_237).abs() < 1e-6,
            "sample std (n - 1): {}",
            v.std
        );
        let v = value_at(&g, 10_000).unwrap();
        assert_eq!(v.values, vec![100.0, 120.0, 110.0]);
        assert!((v.std - 10.0).abs() < 1e-12);
        assert!(value_at(&g, 5_000).is_none());
        // The curve keeps only the steps every seed has: 10k (20k lacks seed 3).
        let c = group_curve(&g);
        assert_eq!(c.points.len(), 1);
        assert_eq!(c.points[0], (10_000.0, 110.0, 10.0));
        assert_eq!(c.label, "ours: g (3 seeds)");
        assert_eq!(group_curve(&group(&[3])).label, "ours: g (1 seed)");
        // An anchor CSV: means over its seeds per frame, sample std.
        let csv = tmp.path().join("anchor.csv");
        std::fs::write(
            &csv,
            "frame,episode_reward,agent,seed\n0,10,drq,1\n0,20,drq,2\n100,30,drq,1\n100,50,drq,2\n",
        )
        .unwrap();
        let a = read_anchors(&csv).unwrap();
        assert_eq!(a.len(), 1);
        assert_eq!(a[0].task, None);
        let c = a[0].curve();
        assert_eq!(c.points[0], (0.0, 15.0, 50f64.sqrt()));
        assert_eq!(c.points[1], (100.0, 40.0, 200f64.sqrt()));
        std::fs::write(&csv, "frame,reward\n0,1\n").unwrap();
        assert!(matches!(read_anchors(&csv), Err(CompareError::Input(_))));
        // compare over the sweep's root: two groups, the table's numbers.
        let out = tmp.path().join("out");
        crate::cli::compare(&crate::cli::CompareArgs {
            runs: vec![root.clone()],
            at: vec![10_000, 100_000],
            anchor: vec![],
            include: vec![],
            out: out.clone(),
        })
        .unwrap();
        let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
        let pixels = md
            .lines()
            .find(|l| l.starts_with("| pixels / default |"))
            .unwrap();
        assert!(
            pixels.contains("| 3 | 110 ± 10 (100, 120, 110) | 110 [100, 120] |"),
            "{pixels}"
        );
        assert!(pixels.contains("| 600 ± 141 (700, 500) |"), "{pixels}");
        assert!(
            md.lines()
                .any(|l| l.starts_with("| state / default | 1 | 300 (300)")),
            "{md}"
        );
        assert!(md.contains("sample standard deviation"), "{md}");
        assert!(
            !md.contains("Over tasks") && !md.contains("Published"),
            "{md}"
        );

        // That curves.csv read back as a saved result gives the same rows as the runs did.
        let saved = read_anchors(&out.join("curves.csv")).unwrap();
        assert_eq!(saved.len(), 2, "{saved:?}");
        assert!(saved.iter().all(|a| a.source == AnchorSource::Saved));
        assert_eq!(saved[0].name(), "pixels / default (saved)");
        assert_eq!(saved[0].task.as_deref(), Some("cartpole_swingup"));
        let out2 = tmp.path().join("out2");
        crate::cli::compare(&crate::cli::CompareArgs {
            runs: vec![runs[3].clone()],
            at: vec![10_000, 100_000],
            anchor: vec![out.join("curves.csv")],
            include: vec![],
            out: out2.clone(),
        })
        .unwrap();
        let md2 = std::fs::read_to_string(out2.join("compare.md")).unwrap();
        let row = md2
            .lines()
            .find(|l| l.starts_with("| pixels / default (saved) |"))
            .unwrap_or_else(|| panic!("{md2}"));
        assert!(
            row.contains("| 3 | 110 ± 10 (100, 120, 110) | 110 [100, 120] |"),
            "{row}"
        );
        assert!(row.contains("| 600 ± 141 (700, 500) |"), "{row}");
        assert!(md2.contains(" Saved rows: "), "{md2}");
        // A curves.csv without a task column stands beside every task's runs.
        let old = tmp.path().join("old.csv");
        std::fs::write(
            &old,
            "group,seed,run,env_step,eval_return_mean,eval_return_std\n\
             pixels / default,1,r1,100000,700,5\npixels / default,2,r2,100000,500,5\n",
        )
        .unwrap();
        let a = read_anchors(&old).unwrap();
        assert_eq!((a.len(), a[0].task.clone()), (1, None));
        assert_eq!(a[0].value_at(100_000).unwrap().values, vec![700.0, 500.0]);
    }

    #[test]
    fn anchors_of_a_folder_stand_beside_their_own_tasks() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("runs");
        for (name, task, obs, seed, score) in [
            ("c1", "cartpole_swingup", ObsMode::Pixels, 1, 600.0),
            ("c2", "cartpole_swingup", ObsMode::Pixels, 2, 800.0),
            ("w1", "walker_walk", ObsMode::Pixels, 1, 300.0),
            ("w1s", "walker_walk", ObsMode::State, 1, 900.0),
        ] {
            fake_task_run(&root, name, task, obs, seed, &[(100_000, score)]);
        }
        let anchors = tmp.path().join("anchors");
        std::fs::create_dir_all(&anchors).unwrap();
        std::fs::write(
            anchors.join("a.csv"),
            ",agent,task,seed,frame,episode_reward\n\
             0,DrQ-v2,cartpole_swingup,1,100000,700\n\
             1,DrQ-v2,cartpole_swingup,2,100000,900\n\
             2,DrQ-v2,walker_walk,1,100000,100\n\
             3,DrQ-v2,walker_walk,2,100000,300\n",
        )
        .unwrap();
        std::fs::write(
            anchors.join("b.csv"),
            "agent,task,frame,episode_reward\nDrQ-v2,cheetah_run,100000,5\n",
        )
        .unwrap();
        std::fs::write(anchors.join("notes.txt"), "not a csv").unwrap();
        // DrQ-v2's name for ball_in_cup_catch.
        std::fs::write(
            anchors.join("c.csv"),
            "agent,task,frame,episode_reward\nDrQ-v2,cup_catch,100000,7\n",
        )
        .unwrap();
        let read = read_anchors(&anchors).unwrap();
        assert_eq!(read.len(), 4, "one anchor per agent and task: {read:?}");
        assert!(read[3].applies_to("ball_in_cup_catch"), "{read:?}");
        assert!(read[0].applies_to("cartpole_swingup") && !read[0].applies_to("walker_walk"));
        // 101k is 1k after the 100k rows, within 101k / 20; 50k has none.
        assert_eq!(
            read[0].value_at(101_000).unwrap().values,
            vec![700.0, 900.0]
        );
        assert!(read[0].value_at(50_000).is_none());

        let out = tmp.path().join("out");
        crate::cli::compare(&crate::cli::CompareArgs {
            runs: vec![root],
            at: vec![100_000],
            anchor: vec![anchors.clone()],
            include: vec![],
            out: out.clone(),
        })
        .unwrap();
        let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
        let line = |start: &str| {
            md.lines()
                .find(|l| l.starts_with(start))
                .unwrap_or_else(|| panic!("no line {start}: {md}"))
                .to_string()
        };
        // The overview: a column per setting and per published agent; cheetah has no runs.
        assert!(
            md.contains(
                "| task | ours: pixels / default | ours: state / default | DrQ-v2 (published) |"
            ),
            "{md}"
        );
        assert_eq!(
            line("| cartpole_swingup |"),
            "| cartpole_swingup | 700 ± 141 (2) | - | 800 ± 141 (2) |"
        );
        assert_eq!(
            line("| walker_walk |"),
            "| walker_walk | 300 (1) | 900 (1) | 200 ± 141 (2) |"
        );
        assert!(!md.contains("cheetah"), "{md}");
        assert!(
            md.contains(" Over tasks, ") && md.contains(" Published rows: "),
            "{md}"
        );
        // IQM over tasks pools the seeds: pixels (600, 800, 300) is below 4 scores, so the
        // mean 567; DrQ-v2 (700, 900, 100, 300) cuts one at each end: (300 + 700) / 2.
        let iqm = line("| IQM over tasks");
        assert!(iqm.contains("| 567 ["), "{iqm}");
        // A column with one seed per task has no interval to give.
        assert!(
            iqm.contains("(2 tasks) | 900 (one seed: no interval) (1 task) | 500 ["),
            "{iqm}"
        );
        // Per task, the published row has the seeds' values at the step.
        let (cart, walker) = md.split_at(md.find("### walker_walk").unwrap());
        assert!(
            cart.contains(
                "| DrQ-v2 (published) | 2 | 800 ± 141 (700, 900) | 800 [700, 900] | - | - | - | - |"
            ),
            "{md}"
        );
        assert!(
            walker.contains("| DrQ-v2 (published) | 2 | 200 ± 141 (100, 300) |"),
            "{md}"
        );
        // One plot per task, none for the task without runs.
        assert!(out.join("compare_cartpole_swingup.png").is_file());
        assert!(out.join("compare_walker_walk.png").is_file());
        assert!(!out.join("compare.png").exists());
        assert!(!out.join("compare_cheetah_run.png").exists());
        // The curves.csv of runs of several tasks reads back per task, named by the setting.
        let saved = read_anchors(&out.join("curves.csv")).unwrap();
        let names: Vec<(String, Option<String>)> =
            saved.iter().map(|a| (a.name(), a.task.clone())).collect();
        assert_eq!(
            names,
            [
                ("pixels / default (saved)", "cartpole_swingup"),
                ("pixels / default (saved)", "walker_walk"),
                ("state / default (saved)", "walker_walk"),
            ]
            .map(|(n, t)| (n.to_string(), Some(t.to_string())))
        );
        assert_eq!(
            saved[0].value_at(100_000).unwrap().values,
            vec![600.0, 800.0]
        );
        // A folder without CSVs is bad input.
        let empty = tmp.path().join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        assert!(matches!(read_anchors(&empty), Err(CompareError::Input(_))));
    }

    /// `--include`: the runs of an earlier compare's curves.csv join the groups of their task
    /// and setting beside run directories, bring their tasks, count once, and the report can
    /// replace the file it included without losing a row.
    #[test]
    fn included_runs_join_their_groups() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let c1 = fake_task_run(
            root,
            "c1",
            "cartpole_swingup",
            ObsMode::Pixels,
            1,
            &[(50_000, 300.0), (100_000, 600.0)],
        );
        let w1 = fake_task_run(
            root,
            "w1",
            "walker_walk",
            ObsMode::State,
            1,
            &[(100_000, 900.0)],
        );
        let c2 = fake_task_run(
            root,
            "c2",
            "cartpole_swingup",
            ObsMode::Pixels,
            2,
            &[(50_000, 500.0), (100_000, 800.0)],
        );
        let args =
            |runs: Vec<PathBuf>, include: Vec<PathBuf>, out: &Path| crate::cli::CompareArgs {
                runs,
                at: vec![50_000, 100_000],
                anchor: vec![],
                include,
                out: out.to_path_buf(),
            };
        std::fs::write(
            c2.join("summary.json"),
            serde_json::json!({"steps": 100_000, "updates": 1000, "wall_seconds": 1234.0,
                "env_steps_per_second": 50.0, "updates_per_second": 2.0,
                "peak_rss_bytes": 2_000_000_000u64, "final_eval": 800.0, "best_eval": 800.0,
                "timers": {"env": 0.0, "act": 0.0, "replay": 0.0, "update": 0.0, "eval": 0.0,
                    "io": 0.0}, "device": "cpu", "gl": null})
            .to_string(),
        )
        .unwrap();
        let first = root.join("first");
        crate::cli::compare(&args(vec![c1.clone(), w1.clone()], vec![], &first)).unwrap();
        let saved_csv = first.join("curves.csv");
        let saved = read_saved_runs(&saved_csv).unwrap();
        assert_eq!(saved.len(), 2, "{saved:?}");
        assert_eq!(
            (
                saved[0].task.as_str(),
                saved[0].setting.as_str(),
                saved[0].seed
            ),
            ("cartpole_swingup", "pixels / default", 1)
        );
        assert_eq!(saved[0].run, "c1");
        let steps: Vec<(u64, f64)> = saved[0].rows.iter().map(|r| (r.step, r.mean)).collect();
        assert_eq!(steps, [(50_000, 300.0), (100_000, 600.0)]);
        assert_eq!(saved[0].rows[0].std, 1.0);

        // One new run of cartpole beside the saved ones: cartpole's pixel group has both seeds,
        // walker (no run directory) is a task of the report.
        let second = root.join("second");
        crate::cli::compare(&args(vec![c2.clone()], vec![saved_csv.clone()], &second)).unwrap();
        let md = std::fs::read_to_string(second.join("compare.md")).unwrap();
        let line = |md: &str, start: &str| {
            md.lines()
                .find(|l| l.starts_with(start))
                .unwrap_or_else(|| panic!("no line {start}: {md}"))
                .to_string()
        };
        assert!(md.starts_with("### Return at 50k"), "{md}");
        assert_eq!(
            line(&md, "| cartpole_swingup |"),
            "| cartpole_swingup | 400 ± 141 (2) | - |"
        );
        assert_eq!(line(&md, "| walker_walk |"), "| walker_walk | - | - |");
        let at100k = &md[md.find("### Return at 100k").unwrap()..];
        assert_eq!(
            line(at100k, "| walker_walk |"),
            "| walker_walk | - | 900 (1) |"
        );
        let (cart, walker) = md.split_at(md.find("### walker_walk").unwrap());
        let row = line(cart, "| pixels / default |");
        assert!(
            row.starts_with("| pixels / default | 2 | 400 ± 141 (300, 500) |")
                && row.contains("| 700 ± 141 (600, 800) |"),
            "{row}"
        );
        // The wall-clock, rates and memory are c2's alone: c1 has none.
        assert!(row.ends_with("| 1234 | 50 | 2.0 | 2.00 |"), "{row}");
        assert!(
            line(walker, "| state / default |").starts_with("| state / default | 1 | - | - | 900"),
            "{md}"
        );
        assert!(
            md.contains("2 runs are included from an earlier compare"),
            "{md}"
        );
        assert!(second.join("compare_walker_walk.png").is_file());
        let csv = std::fs::read_to_string(second.join("curves.csv")).unwrap();
        let rows = |csv: &str| {
            let mut v: Vec<String> = csv.lines().skip(1).map(str::to_string).collect();
            v.sort();
            v
        };
        assert_eq!(rows(&csv).len(), 5, "{csv}");
        assert!(
            csv.contains(
                "cartpole_swingup: pixels / default,1,c1,100000,600.000,1.000,cartpole_swingup\n"
            ),
            "{csv}"
        );

        // Included into its own folder, the report replaces the file with the same rows.
        let only = args(vec![], vec![second.join("curves.csv")], &second);
        crate::cli::compare(&only).unwrap();
        let again = std::fs::read_to_string(second.join("curves.csv")).unwrap();
        assert_eq!(rows(&again), rows(&csv));
        assert!(!second.join("curves.tmp~").exists());

        // Each run counts once: saved twice, or saved and given as its run directory.
        let twice = args(
            vec![],
            vec![saved_csv.clone(), second.join("curves.csv")],
            &root.join("x"),
        );
        let e = crate::cli::compare(&twice).unwrap_err().to_string();
        assert!(
            e.contains("run c1 (cartpole_swingup: pixels / default, seed 1) is in --include"),
            "{e}"
        );
        assert!(
            e.contains("and in --include") && e.contains("each counts once"),
            "{e}"
        );
        let same = args(
            vec![],
            vec![saved_csv.clone(), saved_csv.clone()],
            &root.join("x"),
        );
        let e = crate::cli::compare(&same).unwrap_err().to_string();
        assert!(e.contains("is given twice"), "{e}");
        let both = args(vec![c1.clone()], vec![saved_csv.clone()], &root.join("x"));
        let e = crate::cli::compare(&both).unwrap_err().to_string();
        assert!(e.contains("is also the run directory"), "{e}");
        let mut dup = args(vec![c2.clone()], vec![saved_csv.clone()], &root.join("x"));
        dup.anchor = vec![first.clone()];
        let e = crate::cli::compare(&dup).unwrap_err().to_string();
        assert!(e.contains("is both an --anchor and an --include"), "{e}");
        assert!(!root.join("x").exists(), "nothing is written on bad input");

        // A single-task file (labels without the task) beside another task's run gets the
        // task in its label; a multi-task file alone reads as one task, without headings.
        let plain = root.join("plain.csv");
        std::fs::write(
            &plain,
            "group,seed,run,env_step,eval_return_mean,eval_return_std,task\n\
             \"state / default (agent.augment=false, agent.precision=fp32)\",4,w4,100000,\
             400,2,walker_walk\n",
        )
        .unwrap();
        let mixed = root.join("mixed");
        crate::cli::compare(&args(vec![c2.clone()], vec![plain.clone()], &mixed)).unwrap();
        let csv = std::fs::read_to_string(mixed.join("curves.csv")).unwrap();
        assert!(
            csv.contains(
                "\"walker_walk: state / default (agent.augment=false, agent.precision=fp32)\",4,\
                 w4,100000,400.000,2.000,walker_walk\n"
            ),
            "{csv}"
        );
        let alone = root.join("alone");
        let cart_only = root.join("cart.csv");
        std::fs::write(
            &cart_only,
            "group,seed,run,env_step,eval_return_mean,eval_return_std,task\n\
             cartpole_swingup: pixels / default,3,r,100000,650,1,cartpole_swingup\n\
             cartpole_swingup: pixels / default,3,q,100000,550,1,cartpole_swingup\n\
             cartpole_swingup: pixels / default,3,r,50000,250,1,cartpole_swingup\n",
        )
        .unwrap();
        // Rows of one name after another run's are a second run of that name.
        assert_eq!(read_saved_runs(&cart_only).unwrap().len(), 3);
        crate::cli::compare(&args(vec![], vec![cart_only.clone()], &alone)).unwrap();
        let md = std::fs::read_to_string(alone.join("compare.md")).unwrap();
        assert!(!md.contains("###"), "{md}");
        assert!(
            line(&md, "| pixels / default |").contains("| 3 | 250 (250) |"),
            "{md}"
        );
        assert!(md.contains("3 runs are included"), "{md}");

        // Files that are not a compare's curves.csv, or rows that do not read, are refused.
        let bad = root.join("bad.csv");
        let head = "group,seed,run,env_step,eval_return_mean,eval_return_std,task\n";
        for (text, what) in [
            (
                "group,seed,run,env_step,eval_return_mean\npixels / default,1,r,1000,5\n"
                    .to_string(),
                "no column task",
            ),
            (
                format!("{head}pixels / default,one,r,1000,5,0,cartpole_swingup\n"),
                "seed 'one'",
            ),
            (
                format!("{head}pixels / default,1,r,1000,x,0,cartpole_swingup\n"),
                "'x' is not a finite",
            ),
            (
                format!("{head}pixels / default,1,r,1000,5,0,humanoid_run\n"),
                "'humanoid_run'",
            ),
            (
                format!("{head}pixels / default,1,,1000,5,0,cartpole_swingup\n"),
                "no run",
            ),
            (
                format!("{head}pixels / default,1,a/b,1000,5,0,cartpole_swingup\n"),
                "run 'a/b' is not a run directory's name",
            ),
            (
                "agent,frame,episode_reward\nDrQ-v2,1000,5\n".to_string(),
                "published curves stand beside the runs as --anchor",
            ),
            (
                format!(
                    "{head}pixels / default,1,r,1000,5,0,cartpole_swingup\n\
                     pixels / default,1,r,1000,6,0,cartpole_swingup\n"
                ),
                "a second row of run r at env step 1000",
            ),
            (head.to_string(), "no rows"),
        ] {
            std::fs::write(&bad, &text).unwrap();
            let e = read_saved_runs(&bad).unwrap_err().to_string();
            assert!(e.contains(what), "{text}: {e}");
        }
        assert!(read_saved_runs(&root.join("none.csv")).is_err());
    }
}
