//! The report of a comparison: `compare.md`, the plots and `curves.csv`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::report::plot::{Curve, learning_curves};
use crate::report::stats;
use crate::train::RunSummary;

use super::csv::csv_field;
use super::group::run_name;
use super::*;

/// "mean ± std" over `n` seeds, or the value alone for one seed (whose spread is unknown).
pub(super) fn mean_std(mean: f64, std: f64, n: usize) -> String {
    if n == 1 {
        format!("{mean:.0}")
    } else {
        format!("{mean:.0} ± {std:.0}")
    }
}

impl Comparison {
    /// The markdown report: per group, the scores at each step of `at` and the runs' mean
    /// speed and memory, with a row per published agent of `anchors` on the same task, then a
    /// note on the statistics. With runs of several tasks, first one overview table per step
    /// (a row per task, a column per setting and per published agent, and the IQM over tasks),
    /// then one table per task under a `### TASK` heading.
    pub fn markdown(&self, at: &[u64], anchors: &[Anchor]) -> String {
        self.markdown_judged(at, anchors, "")
    }

    /// [`Comparison::markdown`] with `judged` (the markdown of
    /// [`Comparison::judgement_markdown`], or nothing) after the overview tables, or before the
    /// table of runs of one task.
    pub fn markdown_judged(&self, at: &[u64], anchors: &[Anchor], judged: &str) -> String {
        let mut md = String::new();
        if self.tasks.len() > 1 {
            for &step in at {
                md.push_str(&self.overview(step, anchors));
                md.push('\n');
            }
            md.push_str(judged);
            for task in &self.tasks {
                md.push_str(&format!("### {task}\n\n"));
                let groups: Vec<&RunGroup> =
                    self.groups.values().filter(|g| &g.task == task).collect();
                md.push_str(&self.table(&groups, task, at, anchors, &format!("{task}: ")));
                md.push('\n');
            }
        } else {
            let groups: Vec<&RunGroup> = self.groups.values().collect();
            let task = self.tasks.iter().next().map(String::as_str).unwrap_or("");
            md.push_str(judged);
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
        groups: &[&RunGroup],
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
        let cells = |v: Option<stats::SeedScores>| match v {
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
            let sums: Vec<&RunSummary> = g.runs.iter().filter_map(|r| r.3.as_ref()).collect();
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
/// `compare.md` (scores at the steps of `at`, and with a `baseline` setting every other
/// setting judged against it) and `curves.csv` into `out`, creating it.
pub fn write_report(
    cmp: &Comparison,
    at: &[u64],
    anchors: &[Anchor],
    baseline: Option<&str>,
    out: &Path,
) -> Result<Report, CompareError> {
    let judged = match baseline {
        Some(b) => cmp.judgement_markdown(b, at)?,
        None => String::new(),
    };
    let md = cmp.markdown_judged(at, anchors, &judged);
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
        let path = out.join(name);
        crate::atomic::write(&path, text.as_bytes())
            .map_err(|e| CompareError::Output(format!("cannot write {}: {e}", path.display())))?;
    }
    Ok(Report { markdown: md, pngs })
}

/// A 95% interval as a table shows it: `[lo, hi]`, or a note where every stratum has one
/// seed (`single`), so that resampling cannot move the value and the interval says nothing.
pub(super) fn interval((lo, hi): (f64, f64), single: bool) -> String {
    if single {
        "(one seed: no interval)".into()
    } else {
        format!("[{lo:.0}, {hi:.0}]")
    }
}
