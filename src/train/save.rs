//! What a run writes as it goes, beside its metrics: the learning-curve plot, the best and
//! latest checkpoints, and `summary.json` at the end.

use std::path::PathBuf;
use std::time::Instant;

use super::rundir::Checkpoint;
use super::*;
use crate::agent::policy_file::EnvInfo;
use crate::report::metrics;
use crate::report::plot::{Curve, learning_curves};

impl Trainer {
    pub(super) fn plot(&self) -> Result<(), TrainError> {
        let jsonl = self.dir.metrics().jsonl;
        let rows = metrics::read_eval_rows(&jsonl).map_err(|e| TrainError::io(&jsonl, e))?;
        let curve = Curve {
            label: format!(
                "{} {} seed {}",
                self.cfg.preset, self.cfg.env.obs, self.cfg.seed
            )
            .to_lowercase(),
            points: rows
                .iter()
                .map(|r| (r.step as f64, r.mean, r.std))
                .collect(),
        };
        let path = self.dir.learning_curve();
        learning_curves(
            &path,
            &format!("{} (eval return)", self.cfg.env.task),
            &[curve],
        )
        .map_err(|e| TrainError::io(&path, std::io::Error::other(e)))
    }

    pub(super) fn save_best(&self) -> Result<(), TrainError> {
        let st = &self.st;
        let info = EnvInfo::of(&self.env);
        self.dir.save_checkpoint(Checkpoint::Best, |d| {
            self.agent.save(&d.agent())?;
            self.agent
                .save_policy_safetensors(&d.policy(), Some(&info))?;
            d.write_info(st.step, st.best_eval)
        })?;
        Ok(())
    }

    /// Save the latest checkpoint (networks, optimisers, noise, RNGs, replay, loop state).
    pub fn save_latest(&mut self) -> Result<PathBuf, TrainError> {
        let t = Instant::now();
        let mut st = self.st.clone();
        st.wall = self.wall();
        st.replay_rng = rng_hex(&self.rng);
        st.env = Some(self.env.snapshot());
        let save_replay = self.cfg.save_replay;
        let info = EnvInfo::of(&self.env);
        let (agent, replay, rng) = (&self.agent, &self.replay, &self.rng);
        let path = self.dir.save_checkpoint(Checkpoint::Latest, |d| {
            agent.save(&d.agent())?;
            agent.save_policy_safetensors(&d.policy(), Some(&info))?;
            if save_replay {
                replay.save_with_rng(&d.replay(), Some(rng))?;
            }
            d.write_trainer(&st)
        })?;
        self.st.timers.io += t.elapsed().as_secs_f64();
        Ok(path)
    }

    pub(super) fn write_summary(&self) -> Result<(), TrainError> {
        let wall = self.wall();
        let s = RunSummary {
            steps: self.st.step,
            updates: self.st.updates,
            wall_seconds: wall,
            env_steps_per_second: self.st.step as f64 / wall.max(1e-9),
            updates_per_second: self.st.updates as f64 / wall.max(1e-9),
            peak_rss_bytes: crate::hw::peak_rss_bytes().unwrap_or(0),
            final_eval: self.st.last_eval,
            best_eval: self.st.best_eval,
            timers: self.st.timers.clone(),
            device: format!("{:?}", self.agent.device()),
            precision: Some(
                match self.agent.compute_kind() {
                    tch::Kind::BFloat16 => "bf16",
                    _ => "fp32",
                }
                .to_string(),
            ),
            gl: self.env.backend().map(|b| b.name().to_string()),
            threads: self.threads_seen,
        };
        self.dir.write_summary(&s)
    }
}
