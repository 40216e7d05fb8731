//! `ddpg-pixels trace`: one episode of a task's env under seeded uniform random actions, written
//! out so that another simulator can replay it and compare (scripts/dmc-check.py does that with
//! dm_control).
//!
//! The trace directory holds `trace.json` and raw frames:
//! - `task`, `seed`, `sub_steps` (physics steps per env step), `frame_steps`;
//! - `model`: the model arrays a task may change at load or reset (body, geom and site
//!   positions, orientations, sizes and colours, and the dof damping), flattened row-major;
//! - `start`: `qpos`, `qvel`, `qacc_warmstart` (the constraint solver's warm start) and the
//!   state observation after reset;
//! - `actions`: one action per env step;
//! - `qpos`, `qvel`, `qacc_warmstart`, `obs` (the state observation) and `reward` after each env
//!   step;
//! - `frame_SSSS.rgb`: at each of `frame_steps` (0 = after reset), camera 0's 64x64 frame as
//!   raw RGB bytes, row-major, in the look the trace names (`look`).
//!
//! Env steps are control steps here: the action repeat is 1.

use std::path::{Path, PathBuf};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::env::{Env, EnvConfig, EnvError, ObsMode, chw_to_hwc};
use crate::render::{GlChoice, RenderLook};

/// Frame side of a trace.
pub const TRACE_IMAGE_SIZE: usize = 64;

/// What to trace.
#[derive(Debug, Clone)]
pub struct TraceOptions {
    /// Registry name of the task.
    pub task: String,
    /// Seed of the episode start and of the actions.
    pub seed: u64,
    /// Env steps (at most one episode).
    pub steps: usize,
    /// Env steps after which a frame is written (0 = after reset); those past `steps` are
    /// dropped.
    pub frame_steps: Vec<usize>,
    /// GL back end.
    pub gl: GlChoice,
    /// Render look.
    pub look: RenderLook,
    /// Output directory (created).
    pub out: PathBuf,
    /// Start state to set after the seeded reset (`qpos`, `qvel`; empty: the reset's own), so
    /// that a trace can begin where a task's reward terms are reached (a pendulum upright, a
    /// finger spinning, a ball in the cup).
    pub start_qpos: Vec<f64>,
    /// See [`TraceOptions::start_qpos`].
    pub start_qvel: Vec<f64>,
}

#[derive(Serialize)]
struct Start {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    qacc_warmstart: Vec<f64>,
    obs: Vec<f32>,
}

#[derive(Serialize)]
struct TraceFile {
    task: String,
    seed: u64,
    sub_steps: usize,
    look: String,
    frame_steps: Vec<usize>,
    model: std::collections::BTreeMap<&'static str, Vec<f64>>,
    start: Start,
    actions: Vec<Vec<f32>>,
    qpos: Vec<Vec<f64>>,
    qvel: Vec<Vec<f64>>,
    qacc_warmstart: Vec<Vec<f64>>,
    obs: Vec<Vec<f32>>,
    reward: Vec<f64>,
}

/// Why a trace failed.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// The env could not be made or stepped.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The output could not be written.
    #[error("cannot write {path}: {err}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        err: std::io::Error,
    },
    /// A bad option.
    #[error("{0}")]
    Bad(String),
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), TraceError> {
    std::fs::write(path, bytes).map_err(|err| TraceError::Io {
        path: path.to_path_buf(),
        err,
    })
}

fn flat<const N: usize, T: Copy + Into<f64>>(rows: &[[T; N]]) -> Vec<f64> {
    rows.iter().flatten().map(|&v| v.into()).collect()
}

/// The model arrays a task may change at load or reset, by their MuJoCo names.
fn model_arrays(env: &Env) -> std::collections::BTreeMap<&'static str, Vec<f64>> {
    let m = env.physics().model();
    let mut a = std::collections::BTreeMap::new();
    a.insert("body_pos", flat(m.body_pos()));
    a.insert("body_quat", flat(m.body_quat()));
    a.insert("geom_pos", flat(m.geom_pos()));
    a.insert("geom_quat", flat(m.geom_quat()));
    a.insert("geom_size", flat(m.geom_size()));
    a.insert("geom_rgba", flat(m.geom_rgba()));
    a.insert("site_pos", flat(m.site_pos()));
    a.insert("site_quat", flat(m.site_quat()));
    a.insert("site_size", flat(m.site_size()));
    a.insert("site_rgba", flat(m.site_rgba()));
    a.insert("dof_damping", m.dof_damping().to_vec());
    a
}

/// Run the trace and write it to `opts.out`. Returns the number of env steps written.
pub fn write_trace(opts: &TraceOptions) -> Result<usize, TraceError> {
    if opts.steps == 0 {
        return Err(TraceError::Bad("--steps must be at least 1".into()));
    }
    let cfg = EnvConfig {
        task: opts.task.clone(),
        obs: ObsMode::Pixels,
        action_repeat: 1,
        frame_stack: 1,
        image_size: TRACE_IMAGE_SIZE,
        render_every_repeat: false,
        gl: opts.gl,
        look: opts.look,
    };
    let mut env = Env::new(cfg)?;
    if opts.out.exists() && !opts.out.is_dir() {
        return Err(TraceError::Bad(format!(
            "--out {} is a file, not a directory",
            opts.out.display()
        )));
    }
    let steps = opts.steps.min(env.episode_agent_steps());
    let frame_steps: Vec<usize> = opts
        .frame_steps
        .iter()
        .copied()
        .filter(|&s| s <= steps)
        .collect();
    env.reset(Some(opts.seed))?;
    if !opts.start_qpos.is_empty() || !opts.start_qvel.is_empty() {
        if let Some(v) = opts
            .start_qpos
            .iter()
            .chain(&opts.start_qvel)
            .find(|v| !v.is_finite())
        {
            return Err(TraceError::Bad(format!(
                "--qpos/--qvel: {v} is not a finite number"
            )));
        }
        let or_reset = |given: &[f64], reset: &[f64]| {
            if given.is_empty() {
                reset.to_vec()
            } else {
                given.to_vec()
            }
        };
        let qpos = or_reset(&opts.start_qpos, env.qpos());
        let qvel = or_reset(&opts.start_qvel, env.qvel());
        env.set_state(&qpos, &qvel).map_err(|e| match e {
            EnvError::BadConfig(m) => TraceError::Bad(format!("--qpos/--qvel: {m}")),
            other => TraceError::Env(other),
        })?;
    }
    std::fs::create_dir_all(&opts.out).map_err(|err| TraceError::Io {
        path: opts.out.clone(),
        err,
    })?;
    // A trace's files are all of one run: frames of an earlier trace into the same folder go,
    // once the start state is known to be good.
    let old_frames = std::fs::read_dir(&opts.out)
        .map_err(|err| TraceError::Io {
            path: opts.out.clone(),
            err,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("frame_") && n.ends_with(".rgb"))
        });
    for p in old_frames {
        std::fs::remove_file(&p).map_err(|err| TraceError::Io { path: p, err })?;
    }
    let mut obs = Vec::new();
    let frame = |env: &mut Env, step: usize| -> Result<(), TraceError> {
        if frame_steps.contains(&step) {
            let chw = env.render_current()?;
            let hwc = chw_to_hwc(&chw, TRACE_IMAGE_SIZE, TRACE_IMAGE_SIZE);
            write(&opts.out.join(format!("frame_{step:04}.rgb")), &hwc)?;
        }
        Ok(())
    };
    env.task().state_observation(env.physics(), &mut obs);
    let start = Start {
        qpos: env.qpos().to_vec(),
        qvel: env.qvel().to_vec(),
        qacc_warmstart: env.physics().qacc_warmstart().to_vec(),
        obs: obs.clone(),
    };
    let model = model_arrays(&env);
    frame(&mut env, 0)?;
    let spec = env.action_spec().clone();
    let mut rng = StdRng::seed_from_u64(opts.seed ^ 0x7472_6163_6500);
    let mut t = TraceFile {
        task: opts.task.clone(),
        seed: opts.seed,
        sub_steps: env.task().sub_steps(),
        look: format!("{:?}", opts.look).to_lowercase(),
        frame_steps: frame_steps.clone(),
        model,
        start,
        actions: Vec::with_capacity(steps),
        qpos: Vec::with_capacity(steps),
        qvel: Vec::with_capacity(steps),
        qacc_warmstart: Vec::with_capacity(steps),
        obs: Vec::with_capacity(steps),
        reward: Vec::with_capacity(steps),
    };
    for step in 1..=steps {
        let action: Vec<f32> = (0..spec.dim)
            .map(|i| rng.random_range(spec.low[i]..=spec.high[i]))
            .collect();
        let ts = env.step(&action)?;
        env.task().state_observation(env.physics(), &mut obs);
        t.actions.push(action);
        t.qpos.push(env.qpos().to_vec());
        t.qvel.push(env.qvel().to_vec());
        t.qacc_warmstart
            .push(env.physics().qacc_warmstart().to_vec());
        t.obs.push(obs.clone());
        t.reward.push(ts.reward);
        frame(&mut env, step)?;
    }
    let json = serde_json::to_vec(&t).map_err(|e| TraceError::Io {
        path: opts.out.join("trace.json"),
        err: e.into(),
    })?;
    write(&opts.out.join("trace.json"), &json)?;
    Ok(steps)
}

/// `ddpg-pixels trace TASK --out DIR`: one episode under seeded random actions, for checking
/// the env against another simulator (scripts/dmc-check.sh).
#[derive(clap::Args, Debug, Clone)]
pub struct TraceArgs {
    /// Task name (see `ddpg-pixels tasks`).
    pub task: String,
    /// Output directory: trace.json and frame_SSSS.rgb files (created; an earlier trace's files in
    /// it are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the episode start and of the actions.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Env steps (control steps; at most one episode).
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    /// Env steps after which to write camera 0's 64x64 frame (0 = after reset).
    #[arg(long, value_delimiter = ',', default_value = "0,1,10,100,500,1000")]
    pub frames: Vec<usize>,
    /// GL back end: egl or osmesa [default: $MUJOCO_GL, else egl then osmesa].
    #[arg(long)]
    pub gl: Option<GlChoice>,
    /// Render look: dmc (dm_control's) or cheap.
    #[arg(long, alias = "quality", default_value = "dmc")]
    pub look: RenderLook,
    /// Start from these joint positions (comma-separated, all of the model's qpos) instead
    /// of the reset's; the reset still seeds the rest of the episode (e.g. a target).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub qpos: Vec<f64>,
    /// Start from these joint velocities (comma-separated, all of the model's qvel).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub qvel: Vec<f64>,
}

/// Run `trace` and print where it went.
pub fn run(args: &TraceArgs) -> Result<(), crate::cli::CliError> {
    use crate::cli::CliError;
    crate::env::make_task(&args.task).map_err(|e| CliError::Input(e.to_string()))?;
    let opts = TraceOptions {
        task: args.task.clone(),
        seed: args.seed,
        steps: args.steps,
        frame_steps: args.frames.clone(),
        gl: GlChoice::resolve(args.gl).map_err(|e| CliError::Input(e.to_string()))?,
        look: args.look,
        out: args.out.clone(),
        start_qpos: args.qpos.clone(),
        start_qvel: args.qvel.clone(),
    };
    let n = write_trace(&opts).map_err(|e| match e {
        TraceError::Bad(m) => CliError::Input(m),
        other => CliError::Runtime(other.to_string()),
    })?;
    println!(
        "{} env steps of {} (seed {}) written to {}",
        n,
        args.task,
        args.seed,
        args.out.display()
    );
    Ok(())
}
