//! The training loop: collect with exploration, store in replay, update, evaluate, record
//! videos, checkpoint, resume. `Trainer` wires env, replay and agent; it is the only part that
//! knows about files.

pub mod config;
mod episode;
mod parallel;
pub mod playback;
pub mod rundir;
mod save;
mod setup;
mod state;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use crate::agent::{Agent, UpdateStats};
use crate::env::{Env, EnvConfig};
use crate::obs::{Obs, ObsRef, ObsSpec};
use crate::replay::{Batch, ReplayBuffer, ReplayConfig, ReplayRng};
use crate::report::{EvalRow, MetricsWriter, TrainRow};
pub use config::TrainConfig;
use episode::{current_observation, frame_of};
pub use episode::{episode_seed, eval_seed, eval_seeds, held_out_seeds, run_episodes, stats_row};
pub use rundir::{Checkpoint, Meta, RunDir};
pub use state::{EpisodeLosses, LoopState, Timers};

/// The most episodes one evaluation or recording runs (`--episodes`, `eval_episodes`).
pub const MAX_EPISODES: usize = 100_000;

/// Errors of a training run. [`TrainError::Input`] is the user's to fix (exit code 2).
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Bad input: flags, config, run directory, checkpoint.
    #[error("{0}")]
    Input(String),
    /// `--resume` of a run that has done all its steps: nothing to do, nothing written.
    #[error("{0}")]
    Complete(String),
    /// A file could not be written or read.
    #[error("{path}: {source} (files written before this are intact)")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Training diverged.
    #[error(
        "stopped: {what} became {value} at env step {step}; the last good checkpoint is {checkpoint}"
    )]
    Diverged {
        /// Which number.
        what: &'static str,
        /// Its value.
        value: f32,
        /// When.
        step: u64,
        /// The checkpoint left intact.
        checkpoint: String,
    },
    /// The actor thread (`actor_thread = true`) stopped without a transition to send.
    #[error("the actor thread stopped: {0}")]
    Actor(String),
    /// Environment error.
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
    /// Agent error.
    #[error(transparent)]
    Agent(#[from] crate::agent::AgentError),
    /// Replay error.
    #[error(transparent)]
    Replay(#[from] crate::replay::ReplayError),
}

impl TrainError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> TrainError {
        TrainError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// All steps done.
    Finished,
    /// Stopped by a signal after saving a checkpoint.
    Interrupted,
}

/// Options of `train` that are not hyperparameters.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Run directory (default: a new one under runs/).
    pub out: Option<PathBuf>,
    /// Overwrite an existing run directory.
    pub force: bool,
    /// Plain log lines instead of a progress bar.
    pub quiet: bool,
    /// The command line, recorded in config.toml.
    pub command: String,
}

/// Summary written to summary.json at the end of a run.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RunSummary {
    /// Env steps done.
    pub steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Wall-clock seconds, over every process of the run (a resumed run adds up).
    pub wall_seconds: f64,
    /// Env steps per second.
    pub env_steps_per_second: f64,
    /// Updates per second.
    pub updates_per_second: f64,
    /// Peak resident memory, bytes (of the last process).
    pub peak_rss_bytes: u64,
    /// Last evaluation mean return.
    pub final_eval: Option<f64>,
    /// Best evaluation mean return.
    pub best_eval: Option<f64>,
    /// Seconds per phase.
    pub timers: Timers,
    /// Device used.
    pub device: String,
    /// What the networks computed in, `bf16` or `fp32` (what `precision = auto` resolved to);
    /// absent in summaries written before it was recorded.
    #[serde(default)]
    pub precision: Option<String>,
    /// GL back end used for observations (pixels).
    pub gl: Option<String>,
    /// The fewest and most libtorch threads the updates of this process ran with (they
    /// differ at `threads = 0` when other processes took cores; a resumed run reports its
    /// last process); absent in summaries written before it was recorded.
    #[serde(default)]
    pub threads: Option<(usize, usize)>,
}

/// The replay configuration for an env and agent config.
pub fn replay_config(
    env: &EnvConfig,
    spec: ObsSpec,
    action_dim: usize,
    agent: &crate::agent::AgentConfig,
) -> ReplayConfig {
    let (obs, frame_stack) = match spec {
        // With a render at every repeat the whole stack is new each step: store it as one frame.
        ObsSpec::Pixels { height, width, .. } if env.render_every_repeat => (
            ObsSpec::Pixels {
                channels: 3 * env.frame_stack,
                height,
                width,
            },
            1,
        ),
        ObsSpec::Pixels { height, width, .. } => (
            ObsSpec::Pixels {
                channels: 3,
                height,
                width,
            },
            env.frame_stack,
        ),
        ObsSpec::State { dim } => (ObsSpec::State { dim }, 1),
    };
    ReplayConfig {
        capacity: agent.replay_capacity,
        obs,
        frame_stack,
        action_dim,
        n_step: agent.n_step,
        gamma: agent.gamma as f32,
    }
}

/// A training run in progress.
pub struct Trainer {
    cfg: TrainConfig,
    dir: RunDir,
    env: Env,
    eval_env: Option<Env>,
    agent: Agent,
    replay: ReplayBuffer,
    batch: Batch,
    rng: ReplayRng,
    st: LoopState,
    obs: Obs,
    metrics: MetricsWriter,
    quiet: bool,
    stop: Arc<AtomicBool>,
    // per-episode accumulators (the losses are in `st`, saved with a checkpoint)
    ep_start: (Instant, u64),
    process_start: Instant,
    // at `threads = 0` on the CPU: the libtorch thread count follows the cores left free
    share: Option<crate::hw::CoreShare>,
    // the fewest and most threads an update ran with, in this process
    threads_seen: Option<(usize, usize)>,
}

impl Trainer {
    /// The flag that stops the loop after the current step (set it from a signal handler).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    /// The run directory.
    pub fn dir(&self) -> &Path {
        &self.dir.path
    }

    /// The loop state (step counters, evaluations).
    pub fn state(&self) -> &LoopState {
        &self.st
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    pub(super) fn current_obs(&mut self) -> Result<Obs, TrainError> {
        Ok(current_observation(&self.env, self.cfg.env.obs))
    }

    pub(super) fn start_episode(&mut self) -> Result<(), TrainError> {
        let ts = self
            .env
            .reset(Some(episode_seed(self.cfg.seed, self.st.episode)))?;
        self.agent.reset_noise();
        self.obs = ts.observation;
        let t = Instant::now();
        self.replay.start_episode(frame_of(&self.env, &self.obs))?;
        self.st.timers.replay += t.elapsed().as_secs_f64();
        self.reset_episode_stats();
        Ok(())
    }

    /// Zeroes the per-episode return and loss accumulators at an episode start.
    pub(super) fn reset_episode_stats(&mut self) {
        self.st.episode_return = 0.0;
        self.st.episode_losses = EpisodeLosses::default();
        self.ep_start = (Instant::now(), self.st.step);
    }

    /// The replay and loop side of an episode start whose first frame is `frame` (the env
    /// was reset elsewhere: by the actor thread).
    pub(super) fn begin_episode(&mut self, frame: ObsRef) -> Result<(), TrainError> {
        let t = Instant::now();
        self.replay.start_episode(frame)?;
        self.st.timers.replay += t.elapsed().as_secs_f64();
        self.reset_episode_stats();
        Ok(())
    }

    pub(super) fn wall(&self) -> f64 {
        self.st.wall + self.process_start.elapsed().as_secs_f64()
    }

    /// Run to the configured number of steps, or until the stop flag is set.
    pub fn run(&mut self) -> Result<Outcome, TrainError> {
        let bar = (!self.quiet && std::io::stderr().is_terminal()).then(|| {
            let b = ProgressBar::new(self.cfg.steps);
            b.set_style(
                ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} env steps  {per_sec}  eta {eta}  {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b.set_position(self.st.step);
            b
        });
        let warmup = self.cfg.agent.warmup_steps;
        let mut last_log = (Instant::now(), self.st.step);
        if self.cfg.actor_thread {
            return self.run_parallel(bar.as_ref(), &mut last_log);
        }
        while self.st.step < self.cfg.steps {
            if self.stop.load(Ordering::SeqCst) {
                return self.interrupted(bar.as_ref());
            }
            let step = self.st.step;
            // act
            let t = Instant::now();
            let action = if step < warmup {
                self.agent.random_action()
            } else {
                self.agent.act(self.obs.view(), true, step)?
            };
            self.st.timers.act += t.elapsed().as_secs_f64();
            self.learn(step)?;
            // step the env
            let t = Instant::now();
            let before = self.env.env_steps() as u64;
            let ts = self.env.step(&action)?;
            self.st.timers.env += t.elapsed().as_secs_f64();
            self.st.step += self.env.env_steps() as u64 - before;
            self.st.agent_steps += 1;
            self.st.episode_return += ts.reward;
            self.obs = ts.observation;
            let t = Instant::now();
            self.replay.push(
                &action,
                ts.reward as f32,
                ts.discount as f32,
                frame_of(&self.env, &self.obs),
                ts.last,
            )?;
            self.st.timers.replay += t.elapsed().as_secs_f64();
            if ts.last {
                self.end_episode()?;
                self.start_episode()?;
            }
            self.periodic(step, bar.as_ref(), &mut last_log)?;
        }
        self.finish(bar.as_ref())
    }

    pub(super) fn finish(&mut self, bar: Option<&ProgressBar>) -> Result<Outcome, TrainError> {
        if let Some(b) = bar {
            b.finish();
        }
        self.write_summary()?;
        Ok(Outcome::Finished)
    }

    pub(super) fn interrupted(&mut self, bar: Option<&ProgressBar>) -> Result<Outcome, TrainError> {
        let ck = self.save_latest()?;
        if let Some(b) = bar {
            b.abandon();
        }
        eprintln!(
            "interrupted at env step {}; checkpoint saved to {}. Resume with: ddpg-pixels train --resume {}",
            self.st.step,
            ck.display(),
            self.dir.path.display()
        );
        Ok(Outcome::Interrupted)
    }

    /// The updates of one agent step (`step`: env steps before it), once warm-up is over and
    /// the replay holds a batch.
    pub(super) fn learn(&mut self, step: u64) -> Result<(), TrainError> {
        if let Some(n) = self.share.as_mut().and_then(|s| s.poll())
            && n as i32 != tch::get_num_threads()
        {
            tch::set_num_threads(n as i32);
        }
        if step < self.cfg.agent.warmup_steps
            || self.replay.len() < self.cfg.agent.batch_size
            || !self.st.agent_steps.is_multiple_of(self.cfg.update_every)
        {
            return Ok(());
        }
        let n = tch::get_num_threads().max(1) as usize;
        self.threads_seen = Some(match self.threads_seen {
            Some((lo, hi)) => (lo.min(n), hi.max(n)),
            None => (n, n),
        });
        for _ in 0..self.cfg.updates_per_step {
            let t = Instant::now();
            self.replay.sample(&mut self.rng, &mut self.batch)?;
            self.st.timers.replay += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let s = self.agent.update(&self.batch, step)?;
            self.st.timers.update += t.elapsed().as_secs_f64();
            self.st.updates += 1;
            self.check_finite(&s)?;
            self.st.episode_losses.add(&s);
        }
        Ok(())
    }

    /// What follows an agent step that began at env step `prev`: evaluation (and video),
    /// checkpoint, progress.
    pub(super) fn periodic(
        &mut self,
        prev: u64,
        bar: Option<&ProgressBar>,
        last_log: &mut (Instant, u64),
    ) -> Result<(), TrainError> {
        let now = self.st.step;
        let crossed = |every: u64| every > 0 && prev / every != now / every;
        let done = now >= self.cfg.steps;
        if crossed(self.cfg.eval_every) || done {
            // A video at each crossing of video_every and at the end; none with video_every = 0.
            let video = self.cfg.video_every > 0 && (crossed(self.cfg.video_every) || done);
            self.evaluate(video)?;
        }
        if crossed(self.cfg.checkpoint_every) || done {
            self.save_latest()?;
        }
        if let Some(b) = bar {
            b.set_position(now);
            b.set_message(format!(
                "eval {} best {}",
                fmt_opt(self.st.last_eval),
                fmt_opt(self.st.best_eval)
            ));
        } else if crossed(self.cfg.log_every) {
            let dt = last_log.0.elapsed().as_secs_f64().max(1e-9);
            eprintln!(
                "step {now}/{} | {:.0} env steps/s | episodes {} | last eval {} | best {}",
                self.cfg.steps,
                (now - last_log.1) as f64 / dt,
                self.st.episode,
                fmt_opt(self.st.last_eval),
                fmt_opt(self.st.best_eval)
            );
            *last_log = (Instant::now(), now);
        }
        Ok(())
    }

    pub(super) fn check_finite(&self, s: &UpdateStats) -> Result<(), TrainError> {
        // Only the losses this update computed: a delayed actor has none.
        for (what, v) in [
            ("the critic loss", s.critic_loss),
            ("the actor loss", s.actor_loss),
            ("the mean Q value", s.q_mean),
        ] {
            let Some(v) = v else { continue };
            if !v.is_finite() {
                let checkpoint = self
                    .dir
                    .latest()
                    .map(|ck| ck.path.display().to_string())
                    .unwrap_or_else(|| "none yet (no checkpoint was saved before)".into());
                return Err(TrainError::Diverged {
                    what,
                    value: v,
                    step: self.st.step,
                    checkpoint,
                });
            }
        }
        Ok(())
    }

    pub(super) fn end_episode(&mut self) -> Result<(), TrainError> {
        let (c, a, q) = self.st.episode_losses.means();
        let dt = self.ep_start.0.elapsed().as_secs_f64().max(1e-9);
        let row = TrainRow {
            step: self.st.step,
            episode: self.st.episode,
            episode_return: self.st.episode_return,
            critic_loss: c,
            actor_loss: a,
            q_mean: q,
            fps: (self.st.step - self.ep_start.1) as f64 / dt,
            wall: self.wall(),
        };
        let t = Instant::now();
        self.metrics
            .train(&row)
            .map_err(|e| TrainError::io(&self.dir.metrics().csv, e))?;
        self.st.timers.io += t.elapsed().as_secs_f64();
        self.st.episode += 1;
        Ok(())
    }

    /// Evaluate the deterministic policy over `eval_episodes` fixed-seed episodes; optionally
    /// record the first one as a video. Updates metrics, plot and the best checkpoint.
    pub fn evaluate(&mut self, video: bool) -> Result<EvalRow, TrainError> {
        let t = Instant::now();
        if self.eval_env.is_none() {
            self.eval_env = Some(Env::new(self.cfg.env.clone())?);
        }
        let stem = self
            .dir
            .videos_dir()
            .join(format!("eval_{:08}", self.st.step));
        let returns = run_episodes(
            self.eval_env.as_mut().expect("made above"),
            &mut self.agent,
            &eval_seeds(self.cfg.eval_episodes),
            if video {
                Some(self.cfg.video_size)
            } else {
                None
            },
            Some(&stem),
            self.st.step,
        )?;
        self.st.timers.eval += t.elapsed().as_secs_f64();
        let row = stats_row(self.st.step, &returns, self.wall());
        let t = Instant::now();
        self.metrics
            .eval(&row)
            .map_err(|e| TrainError::io(&self.dir.metrics().csv, e))?;
        self.st.last_eval = Some(row.mean);
        if self.st.best_eval.is_none_or(|b| row.mean > b) {
            self.st.best_eval = Some(row.mean);
            self.save_best()?;
        }
        self.plot()?;
        self.st.timers.io += t.elapsed().as_secs_f64();
        if self.quiet || !std::io::stderr().is_terminal() {
            eprintln!(
                "eval at step {}: return {:.1} +- {:.1} over {} episodes",
                row.step, row.mean, row.std, row.episodes
            );
        }
        Ok(row)
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into())
}

/// The replay RNG's state as hex text (trainer.json).
fn rng_hex(rng: &ReplayRng) -> String {
    crate::hex::encode(&rng.to_bytes())
}

/// A replay RNG from the hex text [`rng_hex`] wrote.
fn hex_rng(s: &str) -> Option<ReplayRng> {
    let b: [u8; 32] = crate::hex::decode(s).ok()?.try_into().ok()?;
    ReplayRng::from_bytes(&b)
}
