//! The subcommands behind the binary, as library functions (so tests can call them too).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use crate::agent::{Agent, Precision, parse_device};
use crate::env::{Env, EnvConfig, ObsMode};
use crate::render::GlChoice;
use crate::report::plot::{Curve, learning_curves};
use crate::report::video::Video;
use crate::report::{read_eval_rows, stats};
use crate::train::rundir::read_config_file;
use crate::train::{
    Outcome, RunOptions, Summary, TrainConfig, TrainError, Trainer, run_episodes, stats_row,
};

/// A command's failure: bad input (exit code 2) or a runtime failure (exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// The user's input is wrong.
    #[error("{0}")]
    Input(String),
    /// Something failed while running.
    #[error("{0}")]
    Runtime(String),
}

impl CliError {
    /// The process exit code.
    pub fn code(&self) -> u8 {
        match self {
            CliError::Input(_) => 2,
            CliError::Runtime(_) => 1,
        }
    }
}

impl From<TrainError> for CliError {
    fn from(e: TrainError) -> Self {
        match e {
            TrainError::Input(m) => CliError::Input(m),
            TrainError::Env(crate::env::EnvError::UnknownTask { .. })
            | TrainError::Env(crate::env::EnvError::BadConfig(_)) => CliError::Input(e.to_string()),
            TrainError::Agent(crate::agent::AgentError::Config(_)) => {
                CliError::Input(e.to_string())
            }
            other => CliError::Runtime(other.to_string()),
        }
    }
}

/// `ddpg-pixels train` arguments (parsed by clap in `main.rs`).
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Task name (see `ddpg-pixels tasks`); optional with --resume, where the run directory
    /// names it (a TASK that differs is refused).
    pub task: Option<String>,
    /// Observation: pixels (3 stacked RGB frames) or state (the task's state vector).
    #[arg(long, default_value = "pixels")]
    pub obs: ObsMode,
    /// Hyperparameter preset: default (tuned for fast CPU learning) or paper (Lillicrap et al. 2016).
    #[arg(long, default_value = "default")]
    pub preset: String,
    /// Environment (physics) steps to train for, whatever the action repeat [preset: 100000].
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed of networks, exploration, replay sampling and episode starts [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory [default: runs/TASK_OBS_PRESET_seedS, with -2, -3... if taken].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing run directory.
    #[arg(long)]
    pub force: bool,
    /// GL back end for pixels: egl or osmesa [default: $MUJOCO_GL, else egl then osmesa].
    #[arg(long)]
    pub gl: Option<GlChoice>,
    /// Compute device: auto, cpu, cuda or cuda:N [default: auto].
    #[arg(long)]
    pub device: Option<String>,
    /// Compute precision: fp32, bf16 (bf16 convs and trunk products over pixels; fp32 heads,
    /// weights and losses; state agents always fp32), or
    /// auto (bf16 on CPUs with avx512_bf16/AMX and GPUs of compute capability 8.0+) [preset: auto].
    #[arg(long, value_parser = parse_precision)]
    pub precision: Option<Precision>,
    /// A TOML file of settings (same keys as a run's config.toml) applied over the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one setting, e.g. --set agent.batch_size=64 --set env.action_repeat=4 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Continue the stopped run in DIR from its latest checkpoint (--steps may extend it).
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// A real but tiny run (2000 env steps, small batch, one evaluation and video) for CI.
    #[arg(long)]
    pub smoke: bool,
    /// Plain log lines instead of a progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// The command line, recorded in config.toml (set by the caller, not parsed).
    #[arg(skip)]
    pub command: String,
}

/// `--precision` values, as `agent.precision` takes them.
fn parse_precision(s: &str) -> Result<Precision, String> {
    match s {
        "auto" => Ok(Precision::Auto),
        "fp32" => Ok(Precision::Fp32),
        "bf16" => Ok(Precision::Bf16),
        _ => Err(format!("unknown precision '{s}'; use auto, fp32 or bf16")),
    }
}

/// Resolve the configuration of a new run: preset, then file, then --set, then flags.
pub fn resolve_config(a: &TrainArgs) -> Result<TrainConfig, CliError> {
    let task = a.task.as_deref().ok_or_else(|| {
        CliError::Input(
            "train needs a TASK (see `ddpg-pixels tasks`), or --resume RUN_DIR to continue a run"
                .into(),
        )
    })?;
    crate::env::make_task(task).map_err(|e| CliError::Input(e.to_string()))?;
    let mut cfg = TrainConfig::preset(&a.preset, task, a.obs).map_err(CliError::Input)?;
    if a.smoke {
        cfg.apply_smoke();
    }
    if let Some(path) = &a.config {
        let text = std::fs::read_to_string(path).map_err(|e| {
            CliError::Input(format!("cannot read --config {}: {e}", path.display()))
        })?;
        cfg = cfg
            .merge_file(&text)
            .map_err(|e| CliError::Input(format!("--config {}: {e}", path.display())))?;
    }
    cfg = cfg.with_sets(&a.sets).map_err(CliError::Input)?;
    if let Some(s) = a.steps {
        cfg.steps = s;
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(d) = &a.device {
        cfg.device = d.clone();
    }
    if let Some(p) = a.precision {
        cfg.agent.precision = p;
    }
    cfg.env.gl = GlChoice::resolve(a.gl.or(Some(cfg.env.gl)).filter(|g| *g != GlChoice::Auto))
        .map_err(|e| CliError::Input(e.to_string()))?;
    if cfg.env.task != task {
        return Err(CliError::Input(format!(
            "the config names task '{}' but the command says '{task}'",
            cfg.env.task
        )));
    }
    if cfg.env.obs != a.obs
        && a.config.is_none()
        && a.sets.iter().all(|s| !s.starts_with("env.obs"))
    {
        cfg.env.obs = a.obs;
    }
    cfg.validate().map_err(CliError::Input)?;
    Ok(cfg)
}

/// `ddpg-pixels train`.
pub fn train(a: TrainArgs) -> Result<(), CliError> {
    if a.resume.is_some() && (!a.sets.is_empty() || a.config.is_some() || a.precision.is_some()) {
        return Err(CliError::Input(
            "--set, --config and --precision do not apply with --resume: a resumed run keeps the \
             settings in its config.toml (--steps may extend it)"
                .into(),
        ));
    }
    let mut trainer = match &a.resume {
        Some(dir) => {
            let t = Trainer::resume(dir, a.steps, a.task.as_deref(), a.quiet)?;
            eprintln!(
                "resuming {} from env step {} of {}",
                dir.display(),
                t.state().step,
                t.config().steps
            );
            t
        }
        None => {
            let cfg = resolve_config(&a)?;
            Trainer::new(
                cfg,
                &RunOptions {
                    out: a.out.clone(),
                    force: a.force,
                    quiet: a.quiet,
                    command: a.command.clone(),
                },
            )?
        }
    };
    let stop = trainer.stop_flag();
    let _ = ctrlc::set_handler(move || {
        if stop.swap(true, Ordering::SeqCst) {
            eprintln!("second interrupt: exiting without saving");
            // At once: `exit` would run the C and C++ static destructors (libtorch, OpenMP,
            // MuJoCo) while the training thread still uses them, which can crash the process.
            // SAFETY: `_exit` ends the process without touching any state of this program.
            unsafe { libc::_exit(130) };
        }
        eprintln!("interrupt: finishing the current step and saving a checkpoint...");
    });
    let cfg = trainer.config().clone();
    eprintln!(
        "training {} from {:?} ({} preset), {} env steps, seed {}, into {}",
        cfg.env.task,
        cfg.env.obs,
        cfg.preset,
        cfg.steps,
        cfg.seed,
        trainer.dir().display()
    );
    match trainer.run()? {
        Outcome::Finished => {
            let st = trainer.state();
            println!(
                "done: {} env steps, final eval return {}, best {}; run directory {} (videos/, plots/learning_curve.png, metrics.csv)",
                st.step,
                st.last_eval
                    .map(|v| format!("{v:.1}"))
                    .unwrap_or("-".into()),
                st.best_eval
                    .map(|v| format!("{v:.1}"))
                    .unwrap_or("-".into()),
                trainer.dir().display()
            );
        }
        Outcome::Interrupted => {}
    }
    Ok(())
}

/// Find the run directory and checkpoint file of a `RUN_DIR|CHECKPOINT` argument.
pub fn locate_checkpoint(arg: &Path, which: &str) -> Result<(PathBuf, PathBuf), CliError> {
    if arg.is_dir() {
        if !arg.join("config.toml").is_file() {
            return Err(CliError::Input(format!(
                "{} is not a run directory (no config.toml)",
                arg.display()
            )));
        }
        if which != "best" && which != "latest" {
            return Err(CliError::Input(format!(
                "--checkpoint must be best or latest, not '{which}'"
            )));
        }
        let ck = [
            arg.join("checkpoints").join(which),
            arg.join("checkpoints").join("latest"),
        ]
        .into_iter()
        .map(|d| d.join("agent.ckpt"))
        .find(|p| p.is_file())
        .ok_or_else(|| CliError::Input(format!("{} has no checkpoint", arg.display())))?;
        return Ok((arg.to_path_buf(), ck));
    }
    if arg.is_file() {
        // RUN/checkpoints/NAME/agent.ckpt or RUN/checkpoints/NAME/policy.safetensors
        let run = arg
            .ancestors()
            .nth(3)
            .filter(|r| r.join("config.toml").is_file())
            .ok_or_else(|| {
                CliError::Input(format!(
                    "{} is not inside a run directory (RUN/checkpoints/NAME/agent.ckpt or policy.safetensors)",
                    arg.display()
                ))
            })?;
        return Ok((run.to_path_buf(), arg.to_path_buf()));
    }
    Err(CliError::Input(format!("{} does not exist", arg.display())))
}

fn load_agent(run: &Path, ck: &Path, cfg: &TrainConfig, env: &Env) -> Result<Agent, CliError> {
    let device = parse_device(&cfg.device).map_err(|e| CliError::Input(e.to_string()))?;
    let shape = env.observation_spec();
    let mut agent = Agent::new(&cfg.agent, shape, env.action_spec().dim, device, cfg.seed)
        .map_err(|e| CliError::Input(format!("{}: {e}", run.display())))?;
    // A policy file (RUN/checkpoints/NAME/policy.safetensors) holds the acting weights only,
    // with or without its metadata (older runs); the run's config.toml builds the agent.
    let loaded = if ck.file_name().is_some_and(|n| n == "policy.safetensors") {
        crate::agent::policy_file::load_weights(&mut agent, ck)
    } else {
        agent.load(ck)
    };
    loaded.map_err(|e| CliError::Input(format!("cannot load checkpoint {}: {e}", ck.display())))?;
    Ok(agent)
}

/// Options of `ddpg-pixels eval`.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Episodes to run.
    pub episodes: usize,
    /// Write a video of the first episode.
    pub video: bool,
    /// `best` or `latest` (for a run directory).
    pub checkpoint: String,
    /// Held-out episodes seeded from this, instead of the training-time evaluation seeds.
    pub seed: Option<u64>,
    /// One JSON line instead of the text.
    pub json: bool,
}

/// The env step a checkpoint was saved at (its `info.json` or `trainer.json`), if recorded.
fn checkpoint_step(ck: &Path) -> Option<u64> {
    let dir = ck.parent()?;
    ["info.json", "trainer.json"].iter().find_map(|f| {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(f)).ok()?).ok()?;
        v.get("step")?.as_u64()
    })
}

/// Training episodes a run has begun, at most: from its latest checkpoint's loop state, and
/// at least what its configured steps allow.
fn training_episodes(run: &Path, cfg: &TrainConfig) -> u64 {
    let per_episode = crate::env::make_task(&cfg.env.task)
        .map(|t| t.episode_physics_steps() as u64)
        .unwrap_or(1)
        .max(1);
    let saved = std::fs::read(run.join("checkpoints/latest/trainer.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v.get("episode")?.as_u64())
        .unwrap_or(0);
    (cfg.steps / per_episode + 1).max(saved + 1)
}

/// `ddpg-pixels eval`.
pub fn eval(arg: &Path, o: &EvalOptions) -> Result<(), CliError> {
    if o.episodes == 0 {
        return Err(CliError::Input("--episodes must be at least 1".into()));
    }
    let (run, ck) = locate_checkpoint(arg, &o.checkpoint)?;
    let cfg = read_config_file(&run.join("config.toml"))?;
    let mut env = Env::new(cfg.env.clone()).map_err(|e| CliError::Runtime(e.to_string()))?;
    let mut agent = load_agent(&run, &ck, &cfg, &env)?;
    let stem = run.join("videos").join("eval_cli");
    if o.video {
        std::fs::create_dir_all(run.join("videos"))
            .map_err(|e| CliError::Runtime(e.to_string()))?;
    }
    let (seeds, which) = match o.seed {
        None => (
            crate::train::eval_seeds(o.episodes),
            "the training-time evaluation seeds".to_string(),
        ),
        Some(s) => (
            crate::train::held_out_seeds(s, o.episodes, cfg.seed, training_episodes(&run, &cfg)),
            format!("held-out seeds from --seed {s}"),
        ),
    };
    let returns = run_episodes(
        &mut env,
        &mut agent,
        &seeds,
        o.video.then_some(cfg.video_size),
        Some(&stem),
        0,
    )?;
    let row = stats_row(0, &returns, 0.0);
    let step = checkpoint_step(&ck);
    if o.json {
        let line = serde_json::json!({
            "checkpoint": ck.display().to_string(),
            "checkpoint_step": step,
            "episodes": row.episodes,
            "mean": row.mean,
            "std": row.std,
            "min": row.min,
            "max": row.max,
            "returns": returns,
            "seeds": seeds,
            "seed": o.seed,
        });
        println!("{line}");
    } else {
        println!(
            "{}{}: {} episodes, return {:.1} +- {:.1} (min {:.1}, max {:.1})",
            ck.display(),
            step.map(|s| format!(" (env step {s})")).unwrap_or_default(),
            row.episodes,
            row.mean,
            row.std,
            row.min,
            row.max
        );
        println!(
            "seeds: {which}: {}",
            seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if o.video {
        let msg = format!("video: {}", stem.with_extension("gif").display());
        if o.json {
            eprintln!("{msg}");
        } else {
            println!("{msg}");
        }
    }
    Ok(())
}

/// `ddpg-pixels record`.
pub fn record(
    task: &str,
    policy: &str,
    episodes: usize,
    size: usize,
    out: &Path,
    gl: Option<GlChoice>,
    seed: u64,
) -> Result<(), CliError> {
    if episodes == 0 || size == 0 || size > crate::render::MAX_RENDER_SIZE {
        return Err(CliError::Input(format!(
            "--episodes must be >= 1 and --size in 1..={}",
            crate::render::MAX_RENDER_SIZE
        )));
    }
    crate::env::make_task(task).map_err(|e| CliError::Input(e.to_string()))?;
    let gl = GlChoice::resolve(gl).map_err(|e| CliError::Input(e.to_string()))?;
    let (mut env, mut agent) = if policy == "random" {
        let env = Env::new(EnvConfig {
            task: task.into(),
            obs: ObsMode::State,
            action_repeat: 1,
            gl,
            ..Default::default()
        })
        .map_err(|e| CliError::Runtime(e.to_string()))?;
        (env, None)
    } else {
        let (run, ck) = locate_checkpoint(Path::new(policy), "best")?;
        let mut cfg = read_config_file(&run.join("config.toml"))?;
        if cfg.env.task != task {
            return Err(CliError::Input(format!(
                "{policy} was trained on '{}', not '{task}'",
                cfg.env.task
            )));
        }
        if gl != GlChoice::Auto {
            cfg.env.gl = gl;
        }
        let env = Env::new(cfg.env.clone()).map_err(|e| CliError::Runtime(e.to_string()))?;
        let agent = load_agent(&run, &ck, &cfg, &env)?;
        (env, Some(agent))
    };
    std::fs::create_dir_all(out)
        .map_err(|e| CliError::Runtime(format!("cannot create {}: {e}", out.display())))?;
    let mut viewer = env
        .open_viewer(size, gl)
        .map_err(|e| CliError::Runtime(e.to_string()))?;
    let mut rng = crate::replay::ReplayRng::new(seed);
    for k in 0..episodes {
        let mut video = Video::new(
            size as u32,
            size as u32,
            10 * env.config().action_repeat as u32,
        );
        let mut ts = env
            .reset(Some(seed + k as u64))
            .map_err(|e| CliError::Runtime(e.to_string()))?;
        let mut ret = 0.0;
        video.push(
            viewer
                .render(env.physics_mut())
                .map_err(|e| CliError::Runtime(e.to_string()))?,
        );
        while !ts.last {
            let a = match agent.as_mut() {
                Some(ag) => ag
                    .act(ts.observation.view(), false, 0)
                    .map_err(|e| CliError::Runtime(e.to_string()))?,
                None => (0..env.action_spec().dim)
                    .map(|_| rand::Rng::random_range(&mut rng, -1.0f32..1.0))
                    .collect(),
            };
            ts = env.step(&a).map_err(|e| CliError::Runtime(e.to_string()))?;
            ret += ts.reward;
            video.push(
                viewer
                    .render(env.physics_mut())
                    .map_err(|e| CliError::Runtime(e.to_string()))?,
            );
        }
        let stem = out.join(format!(
            "{task}_{}_ep{k}",
            if agent.is_some() { "policy" } else { "random" }
        ));
        let files = video
            .save(&stem)
            .map_err(|e| CliError::Runtime(format!("cannot write {}: {e}", stem.display())))?;
        println!(
            "episode {k}: return {ret:.1}; {}",
            files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

/// One group of runs in a comparison (same observation mode and preset).
#[derive(Debug, Clone)]
pub struct Group {
    /// e.g. "pixels / default".
    pub label: String,
    /// (seed, run dir, eval rows, summary).
    pub runs: Vec<(u64, PathBuf, Vec<crate::report::EvalRow>, Option<Summary>)>,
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
pub fn group_label(cfg: &crate::train::config::TrainConfig) -> String {
    let base = format!(
        "{} / {}",
        format!("{:?}", cfg.env.obs).to_lowercase(),
        cfg.preset
    );
    let Ok(preset) =
        crate::train::config::TrainConfig::preset(&cfg.preset, &cfg.env.task, cfg.env.obs)
    else {
        return base;
    };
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
            // The GL back end changes how frames are made, not what is learned.
            if name == "env" && k == "gl" {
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

/// The run directories of `compare`'s arguments: a run directory (it has a config.toml) as is;
/// any other directory, such as a sweep's output root, stands for the run directories right
/// under it, in name order.
pub fn expand_run_dirs(args: &[PathBuf]) -> Result<Vec<PathBuf>, CliError> {
    let mut out = Vec::new();
    for a in args {
        if a.join("config.toml").is_file() || !a.is_dir() {
            out.push(a.clone());
            continue;
        }
        let mut found: Vec<PathBuf> = std::fs::read_dir(a)
            .map_err(|e| CliError::Input(format!("cannot read {}: {e}", a.display())))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("config.toml").is_file())
            .collect();
        if found.is_empty() {
            return Err(CliError::Input(format!(
                "{} is neither a run directory nor a folder of run directories",
                a.display()
            )));
        }
        found.sort();
        out.append(&mut found);
    }
    Ok(out)
}

/// `ddpg-pixels compare`.
pub fn compare(
    runs: &[PathBuf],
    at: &[u64],
    anchor: Option<&Path>,
    out: &Path,
) -> Result<(), CliError> {
    let mut groups: BTreeMap<String, Group> = BTreeMap::new();
    let runs = expand_run_dirs(runs)?;
    let mut loaded = Vec::with_capacity(runs.len());
    for run in &runs {
        loaded.push((run, read_config_file(&run.join("config.toml"))?));
    }
    // Runs of several tasks: each group's label starts with its task, so no group mixes tasks.
    let tasks: std::collections::BTreeSet<String> =
        loaded.iter().map(|(_, c)| c.env.task.clone()).collect();
    for (run, cfg) in loaded {
        let rows = read_eval_rows(run)
            .map_err(|e| CliError::Input(format!("{}: no metrics ({e})", run.display())))?;
        let summary: Option<Summary> = std::fs::read(run.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let label = if tasks.len() > 1 {
            format!("{}: {}", cfg.env.task, group_label(&cfg))
        } else {
            group_label(&cfg)
        };
        groups
            .entry(label.clone())
            .or_insert_with(|| Group {
                label,
                runs: vec![],
            })
            .runs
            .push((cfg.seed, run.clone(), rows, summary));
    }
    let mut md = String::new();
    md.push_str("| runs | seeds |");
    for s in at {
        md.push_str(&format!(
            " return @ {k}k: mean ± std (per seed) | IQM [95% CI] @ {k}k |",
            k = s / 1000
        ));
    }
    md.push_str(" wall-clock (s) | env steps/s | updates/s | peak memory (GB) |\n|---|---|");
    for _ in at {
        md.push_str("---|---|");
    }
    md.push_str("---|---|---|---|\n");
    let mean = |xs: Vec<f64>| {
        if xs.is_empty() {
            None
        } else {
            Some(xs.iter().sum::<f64>() / xs.len() as f64)
        }
    };
    let fmt =
        |v: Option<f64>, p: usize| v.map(|v| format!("{v:.p$}")).unwrap_or_else(|| "-".into());
    for g in groups.values() {
        md.push_str(&format!("| {} | {} |", g.label, g.runs.len()));
        for &s in at {
            md.push_str(&match value_at(g, s) {
                Some(v) => format!(
                    " {:.0} ± {:.0} ({}) | {:.0} [{:.0}, {:.0}] |",
                    v.mean,
                    v.std,
                    v.values
                        .iter()
                        .map(|x| format!("{x:.0}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                    v.iqm,
                    v.iqm_ci.0,
                    v.iqm_ci.1
                ),
                None => " - | - |".into(),
            });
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
    let mut curves: Vec<Curve> = groups.values().map(group_curve).collect();
    if let Some(a) = anchor {
        // Published curves are cut at twice our longest run, so that ours stay readable.
        let ours = curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.0))
            .fold(0.0f64, f64::max);
        for mut c in read_anchor(a)? {
            if ours > 0.0 {
                c.points.retain(|p| p.0 <= 2.0 * ours);
            }
            curves.push(c);
        }
    }
    std::fs::create_dir_all(out).map_err(|e| CliError::Runtime(e.to_string()))?;
    let png = out.join("compare.png");
    learning_curves(
        &png,
        &format!(
            "{}: eval return, mean ± std over seeds",
            tasks.iter().cloned().collect::<Vec<_>>().join(", ")
        ),
        &curves,
    )
    .map_err(CliError::Runtime)?;
    md.push_str(&format!(
        "\nstd: the sample standard deviation over seeds (n - 1). IQM: the mean of the middle \
         50% of the seeds' scores (the mean below 4 seeds); its 95% interval is the percentile \
         interval of {} stratified bootstrap resamples of the seeds (rliable).\n",
        stats::BOOTSTRAP_REPS
    ));
    std::fs::write(out.join("compare.md"), &md).map_err(|e| CliError::Runtime(e.to_string()))?;
    let mut csv = String::from("group,seed,run,env_step,eval_return_mean,eval_return_std\n");
    for g in groups.values() {
        for (seed, dir, rows, _) in &g.runs {
            for r in rows {
                csv.push_str(&format!(
                    "{},{seed},{},{},{:.3},{:.3}\n",
                    g.label,
                    dir.file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                    r.step,
                    r.mean,
                    r.std
                ));
            }
        }
    }
    std::fs::write(out.join("curves.csv"), csv).map_err(|e| CliError::Runtime(e.to_string()))?;
    print!("{md}");
    println!("plot: {}", png.display());
    Ok(())
}

fn group_curve(g: &Group) -> Curve {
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
            Some((s as f64, stats::mean(&vals), stats::sample_std(&vals)))
        })
        .collect();
    Curve {
        label: format!("ours: {} ({} seeds)", g.label, g.runs.len()),
        points,
    }
}

/// Read a published-curve CSV (columns include agent, frame, episode_reward).
pub fn read_anchor(path: &Path) -> Result<Vec<Curve>, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::Input(format!("cannot read --anchor {}: {e}", path.display())))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |n: &str| header.iter().position(|h| h.trim() == n);
    let (Some(ca), Some(cf), Some(cr)) = (col("agent"), col("frame"), col("episode_reward")) else {
        return Err(CliError::Input(format!(
            "{}: needs columns agent, frame, episode_reward",
            path.display()
        )));
    };
    let mut by: BTreeMap<String, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        if let (Some(a), Some(fr), Some(r)) = (
            f.get(ca),
            f.get(cf).and_then(|v| v.parse::<f64>().ok()),
            f.get(cr).and_then(|v| v.parse::<f64>().ok()),
        ) {
            by.entry(a.to_string())
                .or_default()
                .entry(fr as u64)
                .or_default()
                .push(r);
        }
    }
    Ok(by
        .into_iter()
        .map(|(agent, pts)| Curve {
            label: format!("{agent} (published)"),
            points: pts
                .into_iter()
                .map(|(s, v)| (s as f64, stats::mean(&v), stats::sample_std(&v)))
                .collect(),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::config::TrainConfig;

    #[test]
    fn group_labels_name_what_differs_from_the_preset() {
        let mut c = TrainConfig::preset("default", "cartpole_swingup", ObsMode::Pixels).unwrap();
        assert_eq!(group_label(&c), "pixels / default");
        // Seeds, lengths and threads do not change the group; nor does the GL back end.
        c.seed = 7;
        c.steps = 5;
        c.threads = 1;
        c.env.gl = GlChoice::Osmesa;
        assert_eq!(group_label(&c), "pixels / default");
        c.agent.precision = crate::agent::Precision::Fp32;
        c.agent.augment = false;
        assert_eq!(
            group_label(&c),
            "pixels / default (agent.augment=false, agent.precision=fp32)"
        );
        c.env.action_repeat = 4;
        assert!(group_label(&c).ends_with("env.action_repeat=4)"));
        c.updates_per_step = 1;
        assert!(group_label(&c).starts_with("pixels / default (updates_per_step=1, agent."));
        c.actor_thread = true;
        assert!(group_label(&c).contains("updates_per_step=1, actor_thread=true, agent."));
        let s = TrainConfig::preset("paper", "cartpole_swingup", ObsMode::State).unwrap();
        assert_eq!(group_label(&s), "state / paper");
    }

    /// A hand-written run directory: config.toml of `obs`/default with `seed`, and eval rows
    /// (step, mean) in metrics.jsonl.
    fn fake_run(root: &Path, name: &str, obs: ObsMode, seed: u64, evals: &[(u64, f64)]) -> PathBuf {
        let d = root.join(name);
        std::fs::create_dir_all(&d).unwrap();
        let mut c = TrainConfig::preset("default", "cartpole_swingup", obs).unwrap();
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
            runs: names
                .iter()
                .map(|&i| {
                    let rows = read_eval_rows(&runs[i]).unwrap();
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
        // An anchor CSV: means over its seeds per frame, sample std.
        let csv = tmp.path().join("anchor.csv");
        std::fs::write(
            &csv,
            "frame,episode_reward,agent,seed\n0,10,drq,1\n0,20,drq,2\n100,30,drq,1\n100,50,drq,2\n",
        )
        .unwrap();
        let a = read_anchor(&csv).unwrap();
        assert_eq!(a.len(), 1);
        assert_eq!(a[0].points[0], (0.0, 15.0, 50f64.sqrt()));
        assert_eq!(a[0].points[1], (100.0, 40.0, 200f64.sqrt()));
        std::fs::write(&csv, "frame,reward\n0,1\n").unwrap();
        assert!(matches!(read_anchor(&csv), Err(CliError::Input(_))));
        // compare over the sweep's root: two groups, the table's numbers.
        let out = tmp.path().join("out");
        compare(std::slice::from_ref(&root), &[10_000, 100_000], None, &out).unwrap();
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
                .any(|l| l.starts_with("| state / default | 1 | 300 ± 0 (300)")),
            "{md}"
        );
        assert!(md.contains("sample standard deviation"), "{md}");
    }
}
