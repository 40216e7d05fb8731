//! Metrics of a run: `metrics.csv` and `metrics.jsonl` (one row per training episode and per
//! evaluation) and the same scalars as TensorBoard events under `tb/`.

use std::fs::{File, OpenOptions};
use std::io::{self, BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::tboard::EventWriter;

/// One finished training episode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainRow {
    /// Env steps so far.
    pub step: u64,
    /// Episode index (from 0).
    pub episode: u64,
    /// Episode return.
    pub episode_return: f64,
    /// Mean critic loss over the episode's updates (NaN before updates start).
    pub critic_loss: f64,
    /// Mean actor loss.
    pub actor_loss: f64,
    /// Mean Q of the sampled batches.
    pub q_mean: f64,
    /// Env steps per second over the episode (wall-clock, including updates).
    pub fps: f64,
    /// Seconds since the run started (excluding time before a resume).
    pub wall: f64,
}

/// One evaluation.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EvalRow {
    /// Env steps so far.
    pub step: u64,
    /// Mean return over the evaluation episodes.
    pub mean: f64,
    /// Standard deviation of the returns.
    pub std: f64,
    /// Lowest return.
    pub min: f64,
    /// Highest return.
    pub max: f64,
    /// Episodes.
    pub episodes: usize,
    /// Seconds since the run started.
    pub wall: f64,
}

const CSV_HEADER: &str = "kind,step,episode,return,critic_loss,actor_loss,q_mean,fps,eval_mean,eval_std,eval_min,eval_max,wall";

/// Where a run's metrics go: the CSV rows, the same rows as JSON lines, and the directory of
/// TensorBoard's event files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetricsFiles {
    /// The CSV rows.
    pub csv: PathBuf,
    /// The JSON lines.
    pub jsonl: PathBuf,
    /// TensorBoard's directory.
    pub tensorboard: PathBuf,
}

/// Appends rows to the metrics files of a run directory.
pub struct MetricsWriter {
    csv: File,
    jsonl: File,
    tb: Option<EventWriter>,
    /// A TensorBoard write failed and was reported (once).
    tb_warned: bool,
}

impl MetricsWriter {
    /// Open (append) the metrics files `files`.
    pub fn open(files: &MetricsFiles) -> io::Result<MetricsWriter> {
        let new = !files.csv.exists();
        let mut csv = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&files.csv)?;
        if new {
            writeln!(csv, "{CSV_HEADER}")?;
        }
        let jsonl = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&files.jsonl)?;
        let tb = match EventWriter::create(&files.tensorboard) {
            Ok(w) => Some(w),
            Err(e) => {
                eprintln!(
                    "warning: no TensorBoard events ({}: {e})",
                    files.tensorboard.display()
                );
                None
            }
        };
        Ok(MetricsWriter {
            csv,
            jsonl,
            tb,
            tb_warned: false,
        })
    }

    /// Record a training episode.
    pub fn train(&mut self, r: &TrainRow) -> io::Result<()> {
        writeln!(
            self.csv,
            "train,{},{},{:.3},{:.6},{:.6},{:.4},{:.1},,,,,{:.1}",
            r.step,
            r.episode,
            r.episode_return,
            r.critic_loss,
            r.actor_loss,
            r.q_mean,
            r.fps,
            r.wall
        )?;
        let mut v = serde_json::to_value(r).expect("row serialises");
        v["kind"] = "train".into();
        writeln!(self.jsonl, "{v}")?;
        let s = r.step as i64;
        self.tb_scalar("charts/episodic_return", s, r.episode_return);
        // Each loss only where the episode's updates computed it (none in warm-up; no actor
        // loss when every update of the episode skipped the actor).
        for (tag, v) in [
            ("losses/critic", r.critic_loss),
            ("losses/actor", r.actor_loss),
            ("losses/q_mean", r.q_mean),
        ] {
            if v.is_finite() {
                self.tb_scalar(tag, s, v);
            }
        }
        self.tb_scalar("charts/fps", s, r.fps);
        self.flush()
    }

    /// Record an evaluation.
    pub fn eval(&mut self, r: &EvalRow) -> io::Result<()> {
        writeln!(
            self.csv,
            "eval,{},,,,,,,{:.3},{:.3},{:.3},{:.3},{:.1}",
            r.step, r.mean, r.std, r.min, r.max, r.wall
        )?;
        let mut v = serde_json::to_value(r).expect("row serialises");
        v["kind"] = "eval".into();
        writeln!(self.jsonl, "{v}")?;
        self.tb_scalar("eval/return_mean", r.step as i64, r.mean);
        self.tb_scalar("eval/return_std", r.step as i64, r.std);
        self.flush()
    }

    /// One TensorBoard scalar; a failed write is reported once and the run goes on (the CSV
    /// and JSONL files hold the same numbers).
    fn tb_scalar(&mut self, tag: &str, step: i64, value: f64) {
        let Some(tb) = &mut self.tb else { return };
        if let Err(e) = tb.scalar(tag, step, value as f32)
            && !self.tb_warned
        {
            eprintln!(
                "warning: cannot write TensorBoard events to {}: {e} (further failures are not reported)",
                tb.path().display()
            );
            self.tb_warned = true;
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        self.csv.flush()?;
        self.jsonl.flush()?;
        if let Some(tb) = &mut self.tb {
            let _ = tb.flush();
        }
        Ok(())
    }
}

/// The evaluation rows of a metrics JSON-lines file, in order.
pub fn read_eval_rows(jsonl: &Path) -> io::Result<Vec<EvalRow>> {
    read_eval_rows_counted(jsonl).map(|(rows, _)| rows)
}

/// [`read_eval_rows`], and how many non-empty lines did not read as a metrics row (a line
/// torn by a killed process, or a damaged file), left out.
pub fn read_eval_rows_counted(jsonl: &Path) -> io::Result<(Vec<EvalRow>, usize)> {
    let f = File::open(jsonl)?;
    let mut rows = Vec::new();
    let mut unread = 0;
    for line in BufReader::new(f).lines() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
            unread += 1;
            continue;
        };
        match v.get("kind").and_then(|k| k.as_str()) {
            Some("eval") => match serde_json::from_value::<EvalRow>(v) {
                Ok(r) => rows.push(r),
                Err(_) => unread += 1,
            },
            Some(_) => {}
            None => unread += 1,
        }
    }
    Ok((rows, unread))
}

/// Drop metrics rows past `step` (a resume continues from its checkpoint's step, so rows
/// written after that checkpoint by the interrupted run would otherwise repeat).
pub fn truncate_after(files: &MetricsFiles, step: u64) -> io::Result<()> {
    for (path, is_csv) in [(&files.csv, true), (&files.jsonl, false)] {
        let Ok(text) = std::fs::read_to_string(path) else {
            continue;
        };
        let kept: Vec<&str> = text
            .lines()
            .filter(|l| {
                let s = if is_csv {
                    l.split(',').nth(1).and_then(|s| s.parse::<u64>().ok())
                } else {
                    serde_json::from_str::<serde_json::Value>(l)
                        .ok()
                        .and_then(|v| v["step"].as_u64())
                };
                s.is_none_or(|s| s <= step)
            })
            .collect();
        crate::atomic::write(path, (kept.join("\n") + "\n").as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Evaluation rows read back in order; train rows are skipped, and lines that are not
    /// metrics rows (a torn last line, damage) are counted, not taken as rows.
    #[test]
    fn eval_rows_read_back_and_unreadable_lines_are_counted() {
        let dir = tempfile::tempdir().unwrap();
        let eval = |step: u64, mean: f64| {
            format!(
                r#"{{"kind":"eval","step":{step},"mean":{mean},"std":0.0,"min":0.0,"max":1.0,"episodes":1,"wall":1.0}}"#
            )
        };
        let train = r#"{"kind":"train","step":1000,"episode":0}"#;
        let text = [
            eval(1000, 5.0),
            train.into(),
            String::new(),
            eval(2000, 6.0),
            "not json".into(),
            r#"{"step":3000}"#.into(),
            r#"{"kind":"eval","step":"x"}"#.into(),
            r#"{"kind":"eval","step":4000,"me"#.into(),
        ]
        .join("\n");
        let jsonl = dir.path().join("rows.jsonl");
        std::fs::write(&jsonl, text).unwrap();
        let (rows, unread) = read_eval_rows_counted(&jsonl).unwrap();
        let got: Vec<(u64, f64)> = rows.iter().map(|r| (r.step, r.mean)).collect();
        assert_eq!(got, [(1000, 5.0), (2000, 6.0)]);
        assert_eq!(unread, 4);
        assert_eq!(read_eval_rows(&jsonl).unwrap().len(), 2);
        assert!(read_eval_rows(&dir.path().join("none")).is_err());
    }
}
