//! How a [`Trainer`] is set up: a new run (its directory, env, replay and agent), or one
//! resumed from its latest checkpoint with every counter, RNG and buffer as it was saved.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use rand::SeedableRng;

use super::config::TrainConfig;
use super::episode::episode_seed;
use super::episode::{current_observation, frame_of};
use super::rundir::{CHECKPOINTS_DIR, Meta, REPLAY_FILE, RunDir, TRAINER_FILE};
use super::state::LoopState;
use super::*;
use crate::agent::{Agent, parse_device};
use crate::env::Env;
use crate::obs::{Obs, ObsSpec};
use crate::replay::{Batch, ReplayBuffer, ReplayRng};
use crate::report::{MetricsWriter, metrics};

/// What a run is built from, apart from its directory: made and checked before anything is
/// written there.
pub(super) struct Parts {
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
    pub(super) fn build(
        cfg: &TrainConfig,
        quiet: bool,
        rng: ReplayRng,
    ) -> Result<Parts, TrainError> {
        // A resumed run's config.toml may have been edited since.
        cfg.validate().map_err(TrainError::Input)?;
        if cfg.threads > 0 {
            tch::set_num_threads(cfg.threads as i32);
        }
        let device = parse_device(&cfg.device).map_err(|e| TrainError::Input(e.to_string()))?;
        let env = Env::new(cfg.env.clone())?;
        let spec = env.observation_spec();
        let action_dim = env.action_spec().dim;
        let mut agent = Agent::new(&cfg.agent, spec, action_dim, device, cfg.seed)?;
        agent.set_noise_horizon(env.episode_agent_steps());
        if let Some(w) = crate::agent::config::emulated_bf16_warning(
            agent.compute_kind(),
            device,
            matches!(spec, ObsSpec::Pixels { .. }),
            crate::hw::cpu_has_fast_bf16(),
        ) {
            eprintln!("{w}");
        }
        if let Some(w) = cfg.warmup_warning() {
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
    pub(super) fn begin_episode(&mut self, seed: u64) -> Result<Obs, TrainError> {
        let ts = self.env.reset(Some(seed))?;
        self.agent.reset_noise();
        self.replay
            .start_episode(frame_of(&self.env, &ts.observation))?;
        Ok(ts.observation)
    }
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
                cfg.env.look = look;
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
                "{} has no checkpoint to resume from ({CHECKPOINTS_DIR}/latest is missing or holds \
                 no {TRAINER_FILE}; a run stopped before its first checkpoint starts again with \
                 --force)",
                path.display()
            ))
        })?;
        let st: LoopState = ck.read_trainer()?;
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
        let replay_file = ck.replay();
        if cfg.save_replay && !replay_file.is_file() {
            return Err(TrainError::Input(format!(
                "corrupt checkpoint {}: {REPLAY_FILE} is missing (the run saves its replay buffer \
                 with each checkpoint)",
                ck.path.display()
            )));
        }
        cfg.validate().map_err(|e| {
            TrainError::Input(format!(
                "{}: {e} (edit it to resume)",
                dir.config_file().display()
            ))
        })?;
        let corrupt = |what: String| {
            TrainError::Input(format!("corrupt checkpoint {}: {what}", ck.path.display()))
        };
        let rng = if st.replay_rng.is_empty() {
            ReplayRng::seed_from_u64(cfg.seed ^ 0x5EED_0F5A_3B1E)
        } else {
            hex_rng(&st.replay_rng).ok_or_else(|| {
                corrupt(format!(
                    "{TRAINER_FILE}: replay_rng is not a replay RNG state"
                ))
            })?
        };
        // Load and check everything before the directory is written to: a checkpoint that does
        // not load leaves the run's files as they were.
        // The weights come from agent.ckpt: a policy file beside it that cannot be read is
        // reported and passed over.
        let desc = playback::saved_description(&ck.agent())?;
        playback::keep_trained_look(&mut cfg.env, desc.as_ref());
        let mut parts = Parts::build(&cfg, quiet, rng)?;
        playback::check_against_saved(desc.as_ref(), &ck.policy(), path, &parts.agent, &parts.env)?;
        parts
            .agent
            .load(&ck.agent())
            .map_err(|e| corrupt(e.to_string()))?;
        if replay_file.is_file() {
            let (replay, rng) =
                ReplayBuffer::load_with_rng(&replay_file).map_err(|e| corrupt(e.to_string()))?;
            if replay.config() != parts.replay.config() {
                return Err(TrainError::Input(format!(
                    "{}: the replay buffer does not match the run's config",
                    ck.path.display()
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
                    .map_err(|e| corrupt(format!("{TRAINER_FILE}: env: {e}")))?;
                (current_observation(&parts.env, cfg.env.obs), false)
            }
            _ => (
                parts.begin_episode(episode_seed(cfg.seed, st.episode))?,
                true,
            ),
        };
        // Everything loaded and checked: only now drop the metrics rows past the checkpoint.
        metrics::truncate_after(&dir.metrics(), st.step)
            .map_err(|e| TrainError::io(&dir.path, e))?;
        let mut t = Self::assemble(cfg, dir, quiet, st, parts)?;
        t.obs = obs;
        if new_episode {
            t.reset_episode_stats();
        }
        Ok(t)
    }

    /// A trainer of the run in `dir` from its built parts: opens the metrics files and a
    /// TensorBoard events file, the last of the run's set-up.
    pub(super) fn assemble(
        cfg: TrainConfig,
        dir: RunDir,
        quiet: bool,
        mut st: LoopState,
        parts: Parts,
    ) -> Result<Trainer, TrainError> {
        st.steps = Some(cfg.steps);
        let files = dir.metrics();
        let metrics = MetricsWriter::open(&files).map_err(|e| TrainError::io(&files.csv, e))?;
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
}
