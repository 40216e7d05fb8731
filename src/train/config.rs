//! Every value of a training run in one struct, the presets, and the override layers
//! (config file, `--set key=value`). The resolved config is written to each run directory.

use serde::{Deserialize, Serialize};

use crate::agent::AgentConfig;
use crate::agent::Preset;
use crate::env::{EnvConfig, ObsMode};

/// A training run's full configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The preset this config started from.
    pub preset: Preset,
    /// Seed of everything random: networks, exploration, replay sampling, episode starts.
    pub seed: u64,
    /// Env steps (control steps, 1000 per episode) to train for, the unit papers report,
    /// whatever the action repeat.
    pub steps: u64,
    /// Compute device: auto, cpu, cuda or cuda:N.
    pub device: String,
    /// libtorch intra-op threads. 0: up to libtorch's default (one per core), fewer while other
    /// processes use the cores, polled every 2 s ([`crate::hw::CoreShare`]); N: always N, for
    /// runs that must repeat exactly.
    pub threads: usize,
    /// Gradient updates per agent step once warm-up is over.
    pub updates_per_step: usize,
    /// The updates run on every this many agent steps: 1, every agent step; 2, every second
    /// one (the agent steps done before it a multiple of 2), as DrQ-v2 does. Absent in older
    /// configs: 1.
    #[serde(default = "one")]
    pub update_every: u64,
    /// Step and render the training env on an actor thread (with a CPU copy of the policy)
    /// while the learner updates. Off: the sequential loop, bit-for-bit reproducible.
    #[serde(default)]
    pub actor_thread: bool,
    /// With `actor_thread`: send the actor fresh policy weights every this many agent steps.
    #[serde(default = "one")]
    pub actor_sync_every: u64,
    /// Evaluate every this many env steps (and at the end).
    pub eval_every: u64,
    /// Episodes per evaluation (deterministic policy, fixed evaluation seeds).
    pub eval_episodes: usize,
    /// Record an evaluation video every this many env steps and at the end (0: no videos).
    pub video_every: u64,
    /// Side of the video frames in pixels (independent of the agent's image size).
    pub video_size: usize,
    /// Save a checkpoint every this many env steps (and at the end and on Ctrl-C).
    pub checkpoint_every: u64,
    /// Save the replay buffer with each checkpoint, so `--resume` continues exactly.
    pub save_replay: bool,
    /// Plain log line every this many env steps (non-terminal or --quiet).
    pub log_every: u64,
    /// Environment settings.
    pub env: EnvConfig,
    /// Agent hyperparameters.
    pub agent: AgentConfig,
}

fn one() -> u64 {
    1
}

/// The most libtorch threads a run asks for, more than any one machine has cores: libtorch
/// aborts the process where it cannot start the threads it is asked for.
pub const MAX_THREADS: usize = 1024;

impl TrainConfig {
    /// A preset for a task and observation mode.
    pub fn preset(preset: Preset, task: &str, obs: ObsMode) -> TrainConfig {
        let pixels = obs == ObsMode::Pixels;
        let mut agent = AgentConfig::preset(preset, pixels);
        let base_env = EnvConfig {
            task: task.to_string(),
            obs,
            ..EnvConfig::default()
        };
        let (env, steps) = match preset {
            // The task's own action repeat: on cartpole 8 from pixels (DrQ and PlaNet), so a
            // 100k-step run needs 12.5k agent steps; state updates are ~10x cheaper, so the
            // state agent takes repeat 2 there (DrQ-v2's choice). Other tasks: the literature's.
            Preset::Default => (
                EnvConfig {
                    action_repeat: crate::env::make_task(task)
                        .map(|t| t.default_action_repeat(pixels))
                        .unwrap_or(if pixels { 8 } else { 2 }),
                    frame_stack: 3,
                    ..base_env
                },
                100_000,
            ),
            // The DDPG paper: action repeat 3 with a render at every repeat.
            Preset::Paper => (
                EnvConfig {
                    action_repeat: 3,
                    frame_stack: 3,
                    render_every_repeat: pixels,
                    ..base_env
                },
                100_000,
            ),
        };
        if preset == Preset::Default && pixels {
            // From pixels, 1000 agent steps of uniform random actions before the first update
            // (DrQ's seed steps): 8000 env steps on cartpole (repeat 8). State keeps the agent
            // preset's 20k env steps.
            agent.warmup_steps = 1000 * env.action_repeat as u64;
        }
        TrainConfig {
            preset,
            seed: 1,
            steps,
            device: "auto".into(),
            threads: 0,
            // One update of batch 256 per agent step, pixels and state: on cartpole from pixels
            // (repeat 8) 12.4k updates, 3.2M samples, in 100k env steps.
            updates_per_step: 1,
            update_every: 1,
            actor_thread: false,
            actor_sync_every: 1,
            eval_every: 10_000,
            eval_episodes: 10,
            video_every: 50_000,
            video_size: 256,
            checkpoint_every: 20_000,
            save_replay: true,
            log_every: 5_000,
            env,
            agent,
        }
    }

    /// The smoke-run settings: a real but tiny run (CI, about a minute on 2 cores).
    pub fn apply_smoke(&mut self) {
        self.steps = 2_000;
        self.eval_every = 2_000;
        self.eval_episodes = 1;
        self.video_every = self.steps;
        self.video_size = 64;
        self.checkpoint_every = 2_000;
        self.log_every = 500;
        self.agent.batch_size = self.agent.batch_size.min(32);
        self.agent.warmup_steps = 400;
        self.agent.replay_capacity = 10_000;
        self.agent.std_steps = 2_000;
    }

    /// The warning for a run whose warm-up of random actions lasts to its end, so that it
    /// makes no update (e.g. a short run from state, whose default warm-up is 20k env steps);
    /// `None` when updates start before the last step.
    pub fn warmup_warning(&self) -> Option<String> {
        (self.agent.warmup_steps >= self.steps).then(|| {
            format!(
                "warning: agent.warmup_steps = {} env steps of random actions covers the whole \
                 run of {} env steps, so it makes no update (set agent.warmup_steps below \
                 steps, or train longer)",
                self.agent.warmup_steps, self.steps
            )
        })
    }

    /// Check values the sub-configs do not check themselves.
    pub fn validate(&self) -> Result<(), String> {
        if self.steps == 0 {
            return Err("steps must be at least 1".into());
        }
        if self.eval_episodes == 0 || self.eval_every == 0 {
            return Err("eval_every and eval_episodes must be at least 1".into());
        }
        if self.eval_episodes > super::MAX_EPISODES {
            return Err(format!(
                "eval_episodes must be at most {}",
                super::MAX_EPISODES
            ));
        }
        crate::agent::device_name(&self.device).map_err(|e| e.to_string())?;
        if self.threads > MAX_THREADS {
            return Err(format!(
                "threads must be at most {MAX_THREADS} (0 = as many as the cores left free)"
            ));
        }
        if self.video_size == 0 || self.video_size > crate::render::MAX_RENDER_SIZE {
            return Err(format!(
                "video_size must be in 1..={}",
                crate::render::MAX_RENDER_SIZE
            ));
        }
        if self.checkpoint_every == 0 || self.log_every == 0 {
            return Err("checkpoint_every and log_every must be at least 1".into());
        }
        if self.actor_sync_every == 0 {
            return Err("actor_sync_every must be at least 1".into());
        }
        if self.updates_per_step == 0 {
            return Err("updates_per_step must be at least 1 (0 would never train)".into());
        }
        if self.update_every == 0 {
            return Err("update_every must be at least 1 (0 would never train)".into());
        }
        self.env.validate().map_err(|e| e.to_string())?;
        self.agent.validate().map_err(|e| e.to_string())?;
        // What the env and agent would refuse once built, checked from the config alone (a
        // sweep checks its every run this way before any starts).
        let task = crate::env::make_task(&self.env.task).map_err(|e| e.to_string())?;
        let episode = task.episode_env_steps().div_ceil(self.env.action_repeat);
        if self.agent.n_step > episode {
            return Err(format!(
                "agent.n_step {} is longer than an episode ({episode} agent steps at action \
                 repeat {})",
                self.agent.n_step, self.env.action_repeat
            ));
        }
        if self.env.obs == crate::env::ObsMode::Pixels {
            crate::agent::check_conv_stack(&self.agent, self.env.image_size, self.env.image_size)
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// As a TOML table.
    pub fn to_toml(&self) -> toml::Table {
        toml::Table::try_from(self).expect("the config serialises")
    }

    /// From a TOML table; unknown keys and wrong types are errors naming the key.
    pub fn from_toml(t: toml::Table) -> Result<TrainConfig, String> {
        serde_path_to_error::deserialize(toml::Value::Table(t)).map_err(
            |e: serde_path_to_error::Error<toml::de::Error>| {
                let key = e.path().to_string();
                let why = e.into_inner().message().to_string();
                if key == "." {
                    why
                } else {
                    format!("{key}: {why}")
                }
            },
        )
    }

    /// Deep-merge a config file's table onto this config.
    pub fn merge_file(&self, text: &str) -> Result<TrainConfig, String> {
        let mut over: toml::Table = text
            .parse()
            .map_err(|e| format!("not valid TOML{}", toml_error(text, &e)))?;
        // A run's config.toml can be handed back: its [meta] table (command, commit, date) is
        // a record of that run, not a setting.
        over.remove("meta");
        let mut base = self.to_toml();
        merge(&mut base, over, "")?;
        Self::from_toml(base)
    }

    /// Apply `key=value` overrides (dotted keys: `agent.batch_size=64`, `env.action_repeat=4`).
    /// The value's type follows the key's current value.
    pub fn with_sets(&self, sets: &[String]) -> Result<TrainConfig, String> {
        let mut base = self.to_toml();
        for kv in sets {
            let (key, raw) = kv
                .split_once('=')
                .ok_or_else(|| format!("--set '{kv}' is not key=value"))?;
            set_path(&mut base, key.trim(), raw.trim())?;
            // A value of the right kind can still be wrong for its key (a negative count, an
            // unknown name): say which --set it was.
            Self::from_toml(base.clone()).map_err(|e| format!("--set {}: {e}", kv.trim()))?;
        }
        Self::from_toml(base)
    }
}

/// A TOML parse error of `text` as the messages end it: ` (line N): what`.
pub fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let at = e
        .span()
        .map(|sp| {
            let line = text[..sp.start.min(text.len())].matches('\n').count() + 1;
            format!(" (line {line})")
        })
        .unwrap_or_default();
    format!("{at}: {}", e.message())
}

fn merge(dst: &mut toml::Table, src: toml::Table, prefix: &str) -> Result<(), String> {
    for (k, v) in src {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (dst.get_mut(&k), v) {
            (Some(toml::Value::Table(d)), toml::Value::Table(s)) => merge(d, s, &path)?,
            (Some(slot), v) => *slot = v,
            (None, _) => {
                return Err(format!(
                    "unknown key '{path}'; valid keys here: {}",
                    keys(dst)
                ));
            }
        }
    }
    Ok(())
}

fn keys(t: &toml::Table) -> String {
    t.keys().cloned().collect::<Vec<_>>().join(", ")
}

fn set_path(root: &mut toml::Table, key: &str, raw: &str) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut table = root;
    for (i, part) in parts.iter().enumerate() {
        let here = parts[..i].join(".");
        let valid = keys(table);
        let Some(slot) = table.get_mut(*part) else {
            let at = if here.is_empty() {
                String::new()
            } else {
                format!(" under '{here}'")
            };
            return Err(format!("unknown key '{key}'{at}; valid keys: {valid}"));
        };
        if i + 1 == parts.len() {
            *slot = parse_like(slot, raw).map_err(|e| format!("--set {key}={raw}: {e}"))?;
            return Ok(());
        }
        match slot {
            toml::Value::Table(t) => table = t,
            _ => {
                return Err(format!(
                    "'{}' is a value, not a table",
                    parts[..=i].join(".")
                ));
            }
        }
    }
    Err(format!("empty key in --set {key}={raw}"))
}

fn parse_like(current: &toml::Value, raw: &str) -> Result<toml::Value, String> {
    use toml::Value as V;
    Ok(match current {
        V::Integer(_) => V::Integer(
            raw.replace('_', "")
                .parse()
                .map_err(|_| format!("expected an integer, got '{raw}'"))?,
        ),
        V::Float(_) => V::Float(
            raw.parse()
                .map_err(|_| format!("expected a number, got '{raw}'"))?,
        ),
        V::Boolean(_) => V::Boolean(
            raw.parse()
                .map_err(|_| format!("expected true or false, got '{raw}'"))?,
        ),
        V::String(_) => V::String(raw.trim_matches('"').to_string()),
        V::Array(_) => {
            let t: toml::Table = format!("v = {raw}")
                .parse()
                .map_err(|_| format!("expected an array like [1, 2], got '{raw}'"))?;
            t["v"].clone()
        }
        V::Table(_) => return Err("is a table: set one of its keys".into()),
        V::Datetime(_) => return Err("datetimes cannot be set".into()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_resolve_and_sets_apply() {
        let c = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::Pixels);
        assert_eq!((c.env.action_repeat, c.updates_per_step), (8, 1));
        assert_eq!(c.agent.batch_size, 256);
        let s = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::State);
        assert_eq!((s.env.action_repeat, s.updates_per_step), (2, 1));
        // Warm-up: 1000 agent steps from pixels at each task's repeat, 20k env steps from state.
        assert_eq!((c.agent.warmup_steps, s.agent.warmup_steps), (8000, 20_000));
        // A run that ends inside its warm-up is warned of; the presets' runs and the smoke run
        // are not.
        assert_eq!((c.warmup_warning(), s.warmup_warning()), (None, None));
        let mut short = s.clone();
        short.steps = 20_000;
        let w = short.warmup_warning().unwrap();
        assert!(
            w.contains("agent.warmup_steps = 20000") && w.contains("20000 env steps"),
            "{w}"
        );
        short.steps = 20_001;
        assert_eq!(short.warmup_warning(), None);
        short.apply_smoke();
        assert_eq!(short.warmup_warning(), None);
        let w = TrainConfig::preset(Preset::Default, "walker_walk", ObsMode::Pixels);
        assert_eq!((w.env.action_repeat, w.agent.warmup_steps), (2, 2000));
        let r = TrainConfig::preset(Preset::Default, "reacher_easy", ObsMode::Pixels);
        assert_eq!((r.env.action_repeat, r.agent.warmup_steps), (4, 4000));
        let c2 = c
            .with_sets(&[
                "agent.batch_size=64".into(),
                "steps=5000".into(),
                "env.gl=osmesa".into(),
            ])
            .unwrap();
        assert_eq!(c2.agent.batch_size, 64);
        assert_eq!(c2.steps, 5000);
        assert_eq!(c2.env.gl, crate::render::GlChoice::Osmesa);
        let e = c.with_sets(&["agent.batchsize=64".into()]).unwrap_err();
        assert!(e.contains("unknown key") && e.contains("batch_size"), "{e}");
        let e = c.with_sets(&["steps=lots".into()]).unwrap_err();
        assert!(e.contains("expected an integer"), "{e}");
        let e = c.with_sets(&["env.gl=vulkan".into()]).unwrap_err();
        assert!(
            e.contains("--set env.gl=vulkan") && e.contains("vulkan"),
            "{e}"
        );
        let e = c.with_sets(&["agent.batch_size=-1".into()]).unwrap_err();
        assert!(e.contains("--set agent.batch_size=-1: "), "{e}");
        let p = TrainConfig::preset(Preset::Paper, "cartpole_swingup", ObsMode::Pixels);
        assert!(p.env.render_every_repeat && p.env.action_repeat == 3 && p.agent.batch_size == 16);
        assert_eq!(p.updates_per_step, 1);
        assert!(
            "fast"
                .parse::<Preset>()
                .unwrap_err()
                .contains("default, paper")
        );
        // config.toml spells the preset in lowercase.
        let text = toml::to_string(&c).unwrap();
        assert!(text.contains("preset = \"default\""), "{text}");
        let back: TrainConfig = toml::from_str(&text).unwrap();
        assert_eq!(back.preset, Preset::Default);
    }

    #[test]
    fn file_merge_round_trips() {
        let c = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::State);
        let text = toml::to_string(&c).unwrap();
        assert_eq!(c.merge_file(&text).unwrap(), c);
        let m = c.merge_file("steps = 7\n[agent]\ntau = 0.5\n").unwrap();
        assert_eq!((m.steps, m.agent.tau), (7, 0.5));
        assert!(
            c.merge_file("[agent]\ntaux = 0.5\n")
                .unwrap_err()
                .contains("agent.taux")
        );
        // A run's own config.toml, [meta] table and all, reads back as its settings.
        let dir = tempfile::tempdir().unwrap();
        let run = super::super::RunDir::create(&dir.path().join("r"), false).unwrap();
        run.write_config(&m, &super::super::Meta::now("train test"))
            .unwrap();
        let saved = std::fs::read_to_string(run.config_file()).unwrap();
        assert!(saved.contains("[meta]"), "{saved}");
        assert_eq!(c.merge_file(&saved).unwrap(), m);
        // A value of the wrong type names its key, at the top level and in a table.
        for (text, key) in [
            ("seed = \"x\"\n", "seed: "),
            ("[agent]\nbatch_size = \"x\"\n", "agent.batch_size: "),
        ] {
            let e = c.merge_file(text).unwrap_err();
            assert!(e.starts_with(key) && e.contains("invalid type"), "{e}");
        }
        // Settings past what a machine can start are refused: threads, evaluation episodes,
        // a device name no machine has.
        for (key, value, what) in [
            ("threads", "100000", "threads must be at most"),
            ("eval_episodes", "1000000", "eval_episodes must be at most"),
            ("device", "\"tpu\"", "unknown device"),
        ] {
            let e = c
                .merge_file(&format!("{key} = {value}\n"))
                .unwrap()
                .validate()
                .unwrap_err();
            assert!(e.contains(what), "{key}: {e}");
        }
        let mut ok = c.clone();
        (ok.threads, ok.eval_episodes, ok.device) = (1024, 100_000, "cuda:3".into());
        ok.validate().unwrap();
        // A TOML error names its line.
        let e = c
            .merge_file("steps = 7\n[agent]\ntau = = 0.5\n")
            .unwrap_err();
        assert!(e.contains("line 3"), "{e}");
    }
}
