//! The training loop: collect with exploration, store in replay, update, evaluate, record
//! videos, checkpoint, resume. `Trainer` wires env, replay and agent; it is the only part that
//! knows about files.

pub mod config;
mod parallel;
pub mod playback;
pub mod rundir;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;

use crate::agent::policy_file::EnvInfo;
use crate::agent::{Agent, UpdateStats, parse_device};
use crate::env::{Env, EnvConfig, ObsMode};
use crate::obs::{Obs, ObsRef, ObsSpec};
use crate::render::Renderer;
use crate::replay::{Batch, ReplayBuffer, ReplayConfig, ReplayRng};
use crate::report::plot::{Curve, learning_curves};
use crate::report::video::Video;
use crate::report::{EvalRow, MetricsWriter, TrainRow, metrics};
pub use config::TrainConfig;
pub use rundir::{Checkpoint, EpisodeLosses, LoopState, Meta, RunDir, Timers};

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
pub struct Summary {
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

/// Seed of training episode `i` of a run seeded `seed` (splitmix64 of both).
pub fn episode_seed(seed: u64, i: u64) -> u64 {
    let mut z = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ i.wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Seeds of the evaluation episodes: fixed, and disjoint from training's stream.
pub fn eval_seed(k: usize) -> u64 {
    EVAL_SEED_BASE + k as u64
}

const EVAL_SEED_BASE: u64 = 1_000_000_000;
/// Evaluation seeds stay below this (at most a million evaluation episodes).
const EVAL_SEED_END: u64 = EVAL_SEED_BASE + 1_000_000;

/// The seeds of the training-time evaluation's `n` episodes (what `eval` runs by default).
pub fn eval_seeds(n: usize) -> Vec<u64> {
    (0..n).map(eval_seed).collect()
}

/// Seeds of `n` held-out evaluation episodes drawn from `s`: the same `s` gives the same seeds,
/// and none of them is a training-time evaluation seed or one of the first `train_episodes`
/// training episodes of a run seeded `train_seed` (any such hash is skipped).
pub fn held_out_seeds(s: u64, n: usize, train_seed: u64, train_episodes: u64) -> Vec<u64> {
    let training: std::collections::HashSet<u64> = (0..train_episodes)
        .map(|i| episode_seed(train_seed, i))
        .collect();
    // A stream of its own: the hash of (s, k) under another key than training's.
    let key = s ^ 0xD1B5_4A32_D192_ED03;
    (0u64..)
        .map(|k| episode_seed(key, k.wrapping_add(1 << 63)))
        .filter(|v| !(EVAL_SEED_BASE..EVAL_SEED_END).contains(v) && !training.contains(v))
        .take(n)
        .collect()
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

/// The observation of `env`'s current state (after a restore: the frame stack it holds).
fn current_observation(env: &Env, mode: ObsMode) -> Obs {
    match mode {
        ObsMode::Pixels => Obs::Pixels(env.snapshot().stack),
        ObsMode::State => {
            let mut v = Vec::new();
            env.task().state_observation(env.physics(), &mut v);
            Obs::State(v)
        }
    }
}

/// The newest frame of `obs` (what the replay stores per step): the env's latest rendered
/// frame for pixels, the whole vector for state.
fn frame_of<'a>(env: &'a Env, obs: &'a Obs) -> ObsRef<'a> {
    match obs {
        Obs::Pixels(_) => ObsRef::Pixels(env.latest_frame()),
        Obs::State(s) => ObsRef::State(s),
    }
}

/// What a run is built from, apart from its directory: made and checked before anything is
/// written there.
struct Parts {
    env: Env,
    agent: Agent,
    replay: ReplayBuffer,
    batch: Batch,
    rng: ReplayRng,
    share: Option<crate::hw::CoreShare>,
}

impl Parts {
    /// The env, agent and replay buffer of `cfg`, with the checks that need them (the device
    /// there, memory), and `rng` as the replay RNG.
    fn build(cfg: &TrainConfig, quiet: bool, rng: ReplayRng) -> Result<Parts, TrainError> {
        // A resumed run's config.toml may have been edited since.
        cfg.validate().map_err(TrainError::Input)?;
        if cfg.threads > 0 {
            tch::set_num_threads(cfg.threads as i32);
        }
        let device = parse_device(&cfg.device).map_err(|e| TrainError::Input(e.to_string()))?;
        let env = Env::new(cfg.env.clone())?;
        let spec = env.observation_spec();
        let action_dim = env.action_spec().dim;
        let agent = Agent::new(&cfg.agent, spec, action_dim, device, cfg.seed)?;
        if let Some(w) = crate::agent::config::emulated_bf16_warning(
            agent.compute_kind(),
            device,
            matches!(spec, ObsSpec::Pixels { .. }),
            crate::hw::cpu_has_fast_bf16(),
        ) {
            eprintln!("{w}");
        }
        let rcfg = replay_config(&cfg.env, spec, action_dim, &cfg.agent);
        let need = ReplayBuffer::bytes_needed(&rcfg);
        if !quiet {
            eprintln!(
                "replay: capacity {} transitions, {:.2} GB allocated up front",
                rcfg.capacity,
                need as f64 / 1e9
            );
        }
        let replay =
            ReplayBuffer::new(rcfg.clone()).map_err(|e| TrainError::Input(e.to_string()))?;
        // An evaluation video is held whole in memory beside the (full) replay buffer.
        if cfg.video_every > 0 {
            crate::report::video::check_memory(
                env.episode_agent_steps() + 1,
                cfg.video_size,
                crate::hw::mem_available().map(|a| a.saturating_sub(need)),
                "video_size",
            )
            .map_err(TrainError::Input)?;
        }
        // The actor thread builds a second agent of its own, on the CPU.
        if cfg.actor_thread {
            crate::agent::check_memory(agent.numel(), tch::Device::Cpu, crate::hw::mem_available())
                .map_err(|e| TrainError::Input(format!("the actor thread's copy: {e}")))?;
        }
        let batch = Batch::new(&rcfg, cfg.agent.batch_size);
        let share = if cfg.threads == 0 && device == tch::Device::Cpu {
            crate::hw::CoreShare::new(tch::get_num_threads().max(1) as usize)
        } else {
            None
        };
        Ok(Parts {
            env,
            agent,
            replay,
            batch,
            rng,
            share,
        })
    }

    /// Begins an episode from `seed`: resets the env and the exploration noise and stores the
    /// first frame. Returns its observation.
    fn begin_episode(&mut self, seed: u64) -> Result<Obs, TrainError> {
        let ts = self.env.reset(Some(seed))?;
        self.agent.reset_noise();
        self.replay
            .start_episode(frame_of(&self.env, &ts.observation))?;
        Ok(ts.observation)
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
    /// Start a new run. The directory is taken (made if missing, locked) first; the env,
    /// agent and replay are built and checked, and the first episode begun, before anything
    /// in it is written, so that a run refused (bad settings, not enough memory) leaves an
    /// existing one as it was, `--force` or not.
    pub fn new(cfg: TrainConfig, opts: &RunOptions) -> Result<Trainer, TrainError> {
        cfg.validate().map_err(TrainError::Input)?;
        let path = opts
            .out
            .clone()
            .unwrap_or_else(|| RunDir::default_path(&cfg));
        let existed = path.exists();
        let dir = RunDir::claim(&path, opts.force)?;
        let st = LoopState::default();
        let rng = ReplayRng::seed_from_u64(cfg.seed ^ 0x5EED_0F5A_3B1E);
        let made = Parts::build(&cfg, opts.quiet, rng).and_then(|mut parts| {
            let obs = parts.begin_episode(episode_seed(cfg.seed, st.episode))?;
            // config.toml records the look this machine picked for `auto`, so that a resume,
            // an eval or a record elsewhere renders the frames the policy learned from.
            let mut cfg = cfg;
            if let Some(look) = parts.env.look() {
                cfg.env.quality = look;
            }
            dir.clear()?;
            dir.write_config(&cfg, &Meta::now(&opts.command))?;
            let mut t = Self::assemble(cfg, dir, opts.quiet, st, parts)?;
            t.obs = obs;
            t.reset_episode_stats();
            Ok(t)
        });
        if made.is_err() && !existed {
            // Nothing was trained: leave no half-made run directory behind.
            let _ = std::fs::remove_dir_all(&path);
        }
        made
    }

    /// Continue a stopped run from its latest checkpoint. `steps`, if given, replaces the
    /// configured total (to extend a run).
    pub fn resume(
        path: &Path,
        steps: Option<u64>,
        task: Option<&str>,
        quiet: bool,
    ) -> Result<Trainer, TrainError> {
        if !path.is_dir() {
            let what = if path.exists() {
                "is not a directory"
            } else {
                "does not exist"
            };
            return Err(TrainError::Input(format!(
                "resume directory {} {what}",
                path.display()
            )));
        }
        let dir = RunDir::open(path)?;
        let mut cfg = dir.read_config()?;
        if let Some(task) = task
            && task != cfg.env.task
        {
            return Err(TrainError::Input(format!(
                "{} is a run of task '{}', not '{task}'",
                path.display(),
                cfg.env.task
            )));
        }
        let configured = cfg.steps;
        let ck = dir.latest().ok_or_else(|| {
            TrainError::Input(format!(
                "{} has no checkpoint to resume from (checkpoints/latest is missing or holds no \
                 trainer.json; a run stopped before its first checkpoint starts again with \
                 --force)",
                path.display()
            ))
        })?;
        let st: LoopState = serde_json::from_slice(
            &std::fs::read(ck.join("trainer.json"))
                .map_err(|e| TrainError::io(&ck.join("trainer.json"), e))?,
        )
        .map_err(|e| {
            TrainError::Input(format!(
                "corrupt checkpoint {}: trainer.json: {e}",
                ck.display()
            ))
        })?;
        // The total the run was going to (a resume's --steps may have extended config.toml's),
        // unless this resume's --steps sets a new one.
        cfg.steps = match steps {
            Some(s) if s < st.step => {
                return Err(TrainError::Input(format!(
                    "{} is at env step {}; --steps {s} would end it before that (pass a larger \
                     --steps to extend it)",
                    path.display(),
                    st.step
                )));
            }
            Some(s) => s,
            None => st.steps.unwrap_or(configured),
        };
        if st.step >= cfg.steps {
            return Err(TrainError::Complete(format!(
                "{} is complete at {} env steps; nothing to resume (pass --steps N with N above {} \
                 to extend it)",
                path.display(),
                st.step,
                st.step
            )));
        }
        let replay_file = ck.join("replay.bin");
        if cfg.save_replay && !replay_file.is_file() {
            return Err(TrainError::Input(format!(
                "corrupt checkpoint {}: replay.bin is missing (the run saves its replay buffer \
                 with each checkpoint)",
                ck.display()
            )));
        }
        cfg.validate().map_err(|e| {
            TrainError::Input(format!(
                "{}: {e} (edit it to resume)",
                path.join("config.toml").display()
            ))
        })?;
        let corrupt = |what: String| {
            TrainError::Input(format!("corrupt checkpoint {}: {what}", ck.display()))
        };
        let rng = if st.replay_rng.is_empty() {
            ReplayRng::seed_from_u64(cfg.seed ^ 0x5EED_0F5A_3B1E)
        } else {
            hex_rng(&st.replay_rng).ok_or_else(|| {
                corrupt("trainer.json: replay_rng is not a replay RNG state".into())
            })?
        };
        // Load and check everything before the directory is written to: a checkpoint that does
        // not load leaves the run's files as they were.
        // The weights come from agent.ckpt: a policy file beside it that cannot be read is
        // reported and passed over.
        let desc = playback::saved_description(&ck.join("agent.ckpt"))?;
        playback::keep_trained_look(&mut cfg.env, desc.as_ref());
        let mut parts = Parts::build(&cfg, quiet, rng)?;
        playback::check_against_saved(
            desc.as_ref(),
            &ck.join("policy.safetensors"),
            path,
            &parts.agent,
            &parts.env,
        )?;
        parts
            .agent
            .load(&ck.join("agent.ckpt"))
            .map_err(|e| corrupt(e.to_string()))?;
        if replay_file.is_file() {
            let (replay, rng) =
                ReplayBuffer::load_with_rng(&replay_file).map_err(|e| corrupt(e.to_string()))?;
            if replay.config() != parts.replay.config() {
                return Err(TrainError::Input(format!(
                    "{}: the replay buffer does not match the run's config",
                    ck.display()
                )));
            }
            parts.replay = replay;
            if let Some(rng) = rng {
                parts.rng = rng;
            }
        } else {
            eprintln!(
                "note: the checkpoint has no replay buffer (save_replay = false); resuming with an empty one"
            );
        }
        let (obs, new_episode) = match st.env.clone() {
            Some(snap) if !snap.needs_reset && !parts.replay.is_empty() => {
                parts
                    .env
                    .restore(&snap)
                    .map_err(|e| corrupt(format!("trainer.json: env: {e}")))?;
                (current_observation(&parts.env, cfg.env.obs), false)
            }
            _ => (
                parts.begin_episode(episode_seed(cfg.seed, st.episode))?,
                true,
            ),
        };
        // Everything loaded and checked: only now drop the metrics rows past the checkpoint.
        metrics::truncate_after(&dir.path, st.step).map_err(|e| TrainError::io(&dir.path, e))?;
        let mut t = Self::assemble(cfg, dir, quiet, st, parts)?;
        t.obs = obs;
        if new_episode {
            t.reset_episode_stats();
        }
        Ok(t)
    }

    /// A trainer of the run in `dir` from its built parts: opens the metrics files and a
    /// TensorBoard events file, the last of the run's set-up.
    fn assemble(
        cfg: TrainConfig,
        dir: RunDir,
        quiet: bool,
        mut st: LoopState,
        parts: Parts,
    ) -> Result<Trainer, TrainError> {
        st.steps = Some(cfg.steps);
        let metrics = MetricsWriter::open(&dir.path)
            .map_err(|e| TrainError::io(&dir.path.join("metrics.csv"), e))?;
        let Parts {
            env,
            agent,
            replay,
            batch,
            rng,
            share,
        } = parts;
        Ok(Trainer {
            cfg,
            dir,
            env,
            eval_env: None,
            agent,
            replay,
            batch,
            rng,
            st,
            obs: Obs::State(Vec::new()),
            metrics,
            quiet,
            stop: Arc::new(AtomicBool::new(false)),
            ep_start: (Instant::now(), 0),
            process_start: Instant::now(),
            share,
            threads_seen: None,
        })
    }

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

    fn current_obs(&mut self) -> Result<Obs, TrainError> {
        Ok(current_observation(&self.env, self.cfg.env.obs))
    }

    fn start_episode(&mut self) -> Result<(), TrainError> {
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
    fn reset_episode_stats(&mut self) {
        self.st.episode_return = 0.0;
        self.st.episode_losses = EpisodeLosses::default();
        self.ep_start = (Instant::now(), self.st.step);
    }

    /// The replay and loop side of an episode start whose first frame is `frame` (the env
    /// was reset elsewhere: by the actor thread).
    fn begin_episode(&mut self, frame: ObsRef) -> Result<(), TrainError> {
        let t = Instant::now();
        self.replay.start_episode(frame)?;
        self.st.timers.replay += t.elapsed().as_secs_f64();
        self.reset_episode_stats();
        Ok(())
    }

    fn wall(&self) -> f64 {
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
            let before = self.env.physics_steps() as u64;
            let ts = self.env.step(&action)?;
            self.st.timers.env += t.elapsed().as_secs_f64();
            self.st.step += self.env.physics_steps() as u64 - before;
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

    fn finish(&mut self, bar: Option<&ProgressBar>) -> Result<Outcome, TrainError> {
        if let Some(b) = bar {
            b.finish();
        }
        self.write_summary()?;
        Ok(Outcome::Finished)
    }

    fn interrupted(&mut self, bar: Option<&ProgressBar>) -> Result<Outcome, TrainError> {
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
    fn learn(&mut self, step: u64) -> Result<(), TrainError> {
        if let Some(n) = self.share.as_mut().and_then(|s| s.poll())
            && n as i32 != tch::get_num_threads()
        {
            tch::set_num_threads(n as i32);
        }
        if step < self.cfg.agent.warmup_steps || self.replay.len() < self.cfg.agent.batch_size {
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
    fn periodic(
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

    fn check_finite(&self, s: &UpdateStats) -> Result<(), TrainError> {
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
                    .map(|p| p.display().to_string())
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

    fn end_episode(&mut self) -> Result<(), TrainError> {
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
            .map_err(|e| TrainError::io(&self.dir.path.join("metrics.csv"), e))?;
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
            .path
            .join("videos")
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
            .map_err(|e| TrainError::io(&self.dir.path.join("metrics.csv"), e))?;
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

    fn plot(&self) -> Result<(), TrainError> {
        let rows = metrics::read_eval_rows(&self.dir.path)
            .map_err(|e| TrainError::io(&self.dir.path.join("metrics.jsonl"), e))?;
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
        let path = self.dir.path.join("plots").join("learning_curve.png");
        learning_curves(
            &path,
            &format!("{} (eval return)", self.cfg.env.task),
            &[curve],
        )
        .map_err(|e| TrainError::io(&path, std::io::Error::other(e)))
    }

    fn save_best(&self) -> Result<(), TrainError> {
        let st = &self.st;
        let info = EnvInfo::of(&self.env);
        self.dir.save_checkpoint(Checkpoint::Best.name(), |d| {
            self.agent.save(&d.join("agent.ckpt"))?;
            self.agent
                .save_policy_safetensors(&d.join("policy.safetensors"), Some(&info))?;
            let json = serde_json::to_vec_pretty(
                &serde_json::json!({"step": st.step, "eval_mean": st.best_eval}),
            )
            .expect("json");
            rundir::write_atomic(&d.join("info.json"), &json)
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
        let path = self.dir.save_checkpoint(Checkpoint::Latest.name(), |d| {
            agent.save(&d.join("agent.ckpt"))?;
            agent.save_policy_safetensors(&d.join("policy.safetensors"), Some(&info))?;
            if save_replay {
                replay.save_with_rng(&d.join("replay.bin"), Some(rng))?;
            }
            rundir::write_atomic(
                &d.join("trainer.json"),
                &serde_json::to_vec(&st).expect("json"),
            )
        })?;
        self.st.timers.io += t.elapsed().as_secs_f64();
        Ok(path)
    }

    fn write_summary(&self) -> Result<(), TrainError> {
        let wall = self.wall();
        let s = Summary {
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
        rundir::write_atomic(
            &self.dir.path.join("summary.json"),
            &serde_json::to_vec_pretty(&s).expect("json"),
        )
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

/// Mean, spread (the population standard deviation over the episodes) and range of returns
/// as an eval row; mean and std are 0 without returns.
pub fn stats_row(step: u64, returns: &[f64], wall: f64) -> EvalRow {
    let (mean, std) = if returns.is_empty() {
        (0.0, 0.0)
    } else {
        (
            crate::report::stats::mean(returns),
            crate::report::stats::population_std(returns),
        )
    };
    EvalRow {
        step,
        mean,
        std,
        min: returns.iter().cloned().fold(f64::INFINITY, f64::min),
        max: returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        episodes: returns.len(),
        wall,
    }
}

/// Run deterministic-policy episodes, one per seed of `seeds` (the training-time evaluation
/// uses [`eval_seeds`]); with `video_size`, record the first episode to `<stem>.gif` (and .mp4
/// with ffmpeg). Returns the episode returns.
pub fn run_episodes(
    env: &mut Env,
    agent: &mut Agent,
    seeds: &[u64],
    video_size: Option<usize>,
    stem: Option<&Path>,
    step: u64,
) -> Result<Vec<f64>, TrainError> {
    let mut returns = Vec::with_capacity(seeds.len());
    for (k, &seed) in seeds.iter().enumerate() {
        let mut viewer = match (k, video_size) {
            (0, Some(size)) => open_viewer(env, size),
            _ => None,
        };
        let mut video = viewer.as_ref().map(|_| {
            let size = video_size.unwrap_or(64) as u32;
            Video::new(size, size, 10 * env.config().action_repeat as u32)
        });
        let mut ts = env.reset(Some(seed))?;
        let mut ret = 0.0;
        record(env, viewer.as_mut(), video.as_mut())?;
        while !ts.last {
            let a = agent.act(ts.observation.view(), false, step)?;
            ts = env.step(&a)?;
            ret += ts.reward;
            record(env, viewer.as_mut(), video.as_mut())?;
        }
        returns.push(ret);
        if let (Some(v), Some(stem)) = (video, stem) {
            v.save(stem)
                .map_err(|e| TrainError::io(&stem.with_extension("gif"), e))?;
        }
    }
    Ok(returns)
}

fn open_viewer(env: &mut Env, size: usize) -> Option<Renderer> {
    let gl = env.config().gl;
    env.open_viewer(size, gl)
        .map_err(|e| eprintln!("warning: no video ({e})"))
        .ok()
}

fn record(
    env: &mut Env,
    viewer: Option<&mut Renderer>,
    video: Option<&mut Video>,
) -> Result<(), TrainError> {
    if let (Some(r), Some(v)) = (viewer, video) {
        let img = r
            .render(env.physics_mut())
            .map_err(crate::env::EnvError::from)?;
        v.push(img);
    }
    Ok(())
}
