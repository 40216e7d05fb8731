//! Running a saved policy outside training: finding a run's checkpoint, rebuilding its agent
//! from the run's `config.toml`, evaluating it on the training-time evaluation seeds or on
//! held-out ones, and recording rollout videos at a viewing size.

use std::path::{Path, PathBuf};

use crate::agent::policy_file::{self, EnvInfo};
use crate::agent::{Agent, parse_device};
use crate::env::{Env, EnvConfig, ObsMode};
use crate::render::{GlChoice, RenderLook};
use crate::report::EvalRow;
use crate::report::video::Video;
use crate::train::rundir::{
    AGENT_FILE, CHECKPOINTS_DIR, CONFIG_FILE, Checkpoint, CheckpointDir, POLICY_FILE, RunDir,
};
use crate::train::{
    MAX_EPISODES, TrainConfig, TrainError, eval_seeds, held_out_seeds, run_episodes, stats_row,
};

/// The run directory and checkpoint file of a `RUN_DIR|CHECKPOINT` argument: a run
/// directory's `which` checkpoint (or its latest when it has no `which`), or a checkpoint
/// file inside a run (`RUN/checkpoints/NAME/agent.ckpt` or `policy.safetensors`).
pub fn locate_checkpoint(arg: &Path, which: Checkpoint) -> Result<(PathBuf, PathBuf), TrainError> {
    let input = |m: String| TrainError::Input(m);
    if arg.is_dir() {
        if !RunDir::is_run(arg) {
            return Err(input(format!(
                "{} is not a run directory (no {CONFIG_FILE})",
                arg.display()
            )));
        }
        let run = RunDir::unlocked(arg);
        let (found, ck) = [which, Checkpoint::Latest]
            .map(|c| (c, run.checkpoint(c).agent()))
            .into_iter()
            .find(|(_, p)| p.is_file())
            .ok_or_else(|| input(format!("{} has no checkpoint", arg.display())))?;
        if found != which {
            eprintln!(
                "note: {} has no {which} checkpoint (no evaluation was saved yet); using {found}",
                arg.display()
            );
        }
        return Ok((arg.to_path_buf(), ck));
    }
    if arg.is_file() {
        if CheckpointDir::of_file(arg).is_none() {
            return Err(input(format!(
                "{} is neither a run directory nor a checkpoint \
                 (RUN/{CHECKPOINTS_DIR}/NAME/{AGENT_FILE} or {POLICY_FILE})",
                arg.display()
            )));
        }
        let run = arg
            .ancestors()
            .nth(3)
            .filter(|r| RunDir::is_run(r))
            .ok_or_else(|| {
                input(format!(
                    "{} is not inside a run directory (RUN/{CHECKPOINTS_DIR}/NAME/{AGENT_FILE} or \
                     {POLICY_FILE})",
                    arg.display()
                ))
            })?;
        return Ok((run.to_path_buf(), arg.to_path_buf()));
    }
    Err(input(format!("{} does not exist", arg.display())))
}

/// The policy description saved with checkpoint `ck`: a policy file's own, else that of the
/// `policy.safetensors` beside an `agent.ckpt`. `None` where there is none (older runs). A
/// policy file beside an agent checkpoint that cannot be read is reported and passed over,
/// since the agent checkpoint holds the weights.
pub fn saved_description(ck: &Path) -> Result<Option<serde_json::Value>, TrainError> {
    let is_policy = CheckpointDir::is_policy_file(ck);
    let file = if is_policy {
        ck.to_path_buf()
    } else {
        ck.with_file_name(POLICY_FILE)
    };
    if !is_policy && !file.is_file() {
        return Ok(None);
    }
    match policy_file::read_metadata(&file) {
        Ok(d) => Ok(d),
        Err(e) if !is_policy => {
            eprintln!("warning: {e}; the run's {CONFIG_FILE} is not checked against it");
            Ok(None)
        }
        Err(e) => Err(TrainError::Input(format!(
            "cannot load checkpoint {}: {e}",
            ck.display()
        ))),
    }
}

/// Where a run's settings leave the look to the machine (`look = "auto"`), the look its
/// saved policy was trained in: a run or policy moved to a machine whose automatic choice
/// differs still sees the frames it learned from.
pub fn keep_trained_look(env: &mut EnvConfig, desc: Option<&serde_json::Value>) {
    if env.obs != ObsMode::Pixels || env.look != RenderLook::Auto {
        return;
    }
    let saved = desc.and_then(|d| serde_json::from_value(d["env"]["look"].clone()).ok());
    if let Some(look @ (RenderLook::Cheap | RenderLook::Dmc)) = saved {
        env.look = look;
    }
}

/// Refuses an agent and env built from a run's `config.toml` that differ from what its
/// checkpoint's saved policy description says (the file edited since the run): the policy
/// would be run with other settings than it was trained with.
pub fn check_against_saved(
    desc: Option<&serde_json::Value>,
    ck: &Path,
    run: &Path,
    agent: &Agent,
    env: &Env,
) -> Result<(), TrainError> {
    let Some(saved) = desc else {
        return Ok(());
    };
    let built = policy_file::describe(agent, Some(&EnvInfo::of(env)));
    let diff = policy_file::description_differences(saved, &built);
    if diff.is_empty() {
        return Ok(());
    }
    let short = |v: &str| {
        if v.chars().count() > 60 {
            format!("{}...", v.chars().take(57).collect::<String>())
        } else {
            v.to_string()
        }
    };
    let shown: Vec<String> = diff
        .iter()
        .take(6)
        .map(|(k, a, b)| {
            format!(
                "{k} is {} in the saved policy, {} in {CONFIG_FILE}",
                short(a),
                short(b)
            )
        })
        .collect();
    let more = diff.len().saturating_sub(shown.len());
    Err(TrainError::Input(format!(
        "{} does not match the policy saved with {}: {}{} (restore {CONFIG_FILE} to the run's \
         settings)",
        RunDir::unlocked(run).config_file().display(),
        ck.display(),
        shown.join("; "),
        if more > 0 {
            format!("; and {more} more")
        } else {
            String::new()
        }
    )))
}

/// The agent of run `run` (built from `cfg`, for `env`) with the weights of checkpoint `ck`:
/// a whole agent checkpoint, or a policy file (acting weights only, with or without its
/// metadata, as older runs wrote it). Where the checkpoint saved a policy description
/// (`desc`, from [`saved_description`]), the agent and env must match it.
pub fn load_agent(
    run: &Path,
    ck: &Path,
    cfg: &TrainConfig,
    env: &Env,
    desc: Option<&serde_json::Value>,
) -> Result<Agent, TrainError> {
    let device = parse_device(&cfg.device).map_err(|e| TrainError::Input(e.to_string()))?;
    let mut agent = Agent::new(
        &cfg.agent,
        env.observation_spec(),
        env.action_spec().dim,
        device,
        cfg.seed,
    )
    .map_err(|e| TrainError::Input(format!("{}: {e}", run.display())))?;
    check_against_saved(desc, ck, run, &agent, env)?;
    let loaded = if CheckpointDir::is_policy_file(ck) {
        policy_file::load_weights(&mut agent, ck)
    } else {
        agent.load(ck)
    };
    loaded
        .map_err(|e| TrainError::Input(format!("cannot load checkpoint {}: {e}", ck.display())))?;
    Ok(agent)
}

/// The env step a checkpoint was saved at (its `info.json` or `trainer.json`), if recorded.
pub fn checkpoint_step(ck: &Path) -> Option<u64> {
    CheckpointDir::of_file(ck)?.saved_step()
}

/// Training episodes a run has begun, at most: from its latest checkpoint's loop state, and
/// at least what its configured steps allow.
fn training_episodes(run: &Path, cfg: &TrainConfig) -> u64 {
    let per_episode = crate::env::make_task(&cfg.env.task)
        .map(|t| t.episode_env_steps() as u64)
        .unwrap_or(1)
        .max(1);
    let saved = RunDir::unlocked(run)
        .checkpoint(Checkpoint::Latest)
        .episodes()
        .unwrap_or(0);
    (cfg.steps / per_episode + 1).max(saved + 1)
}

/// What [`evaluate`] ran and found.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The checkpoint file evaluated.
    pub checkpoint: PathBuf,
    /// The env step it was saved at, if recorded.
    pub checkpoint_step: Option<u64>,
    /// The episodes' seeds, in order.
    pub seeds: Vec<u64>,
    /// The episodes' returns, in order.
    pub returns: Vec<f64>,
    /// Mean, std, min and max of the returns.
    pub stats: EvalRow,
    /// The video of the first episode (`RUN/videos/eval_cli.gif`), when asked for.
    pub video: Option<PathBuf>,
}

/// Runs the deterministic policy of `arg` (see [`locate_checkpoint`]) for `episodes`
/// episodes: without `seed`, on the training-time evaluation's seeds, so the mean equals that
/// checkpoint's evaluation row in metrics.csv; with `seed`, on held-out episodes seeded from
/// it, apart from the training episodes and the evaluation seeds. With `video`, the first
/// episode is also written to `RUN/videos/eval_cli.gif`.
pub fn evaluate(
    arg: &Path,
    which: Checkpoint,
    episodes: usize,
    seed: Option<u64>,
    video: bool,
) -> Result<Evaluation, TrainError> {
    if episodes == 0 || episodes > MAX_EPISODES {
        return Err(TrainError::Input(format!(
            "--episodes must be in 1..={MAX_EPISODES}"
        )));
    }
    let (run, ck) = locate_checkpoint(arg, which)?;
    let dir = RunDir::unlocked(&run);
    let mut cfg = dir.read_config()?;
    cfg.validate()
        .map_err(|e| TrainError::Input(format!("{}: {e}", dir.config_file().display())))?;
    let desc = saved_description(&ck)?;
    keep_trained_look(&mut cfg.env, desc.as_ref());
    let mut env = Env::new(cfg.env.clone())?;
    if video {
        let frames = env.episode_agent_steps() + 1;
        crate::report::video::check_memory(
            frames,
            cfg.video_size,
            crate::hw::mem_available(),
            &format!("video_size in the run's {CONFIG_FILE}"),
        )
        .map_err(TrainError::Input)?;
    }
    let mut agent = load_agent(&run, &ck, &cfg, &env, desc.as_ref())?;
    let videos = dir.videos_dir();
    if video {
        std::fs::create_dir_all(&videos).map_err(|e| TrainError::io(&videos, e))?;
    }
    let stem = videos.join("eval_cli");
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let before = modified(&stem.with_extension("gif"));
    let seeds = match seed {
        None => eval_seeds(episodes),
        Some(s) => held_out_seeds(s, episodes, cfg.seed, training_episodes(&run, &cfg)),
    };
    let returns = run_episodes(
        &mut env,
        &mut agent,
        &seeds,
        video.then_some(cfg.video_size),
        Some(&stem),
        0,
    )?;
    Ok(Evaluation {
        checkpoint_step: checkpoint_step(&ck),
        checkpoint: ck,
        stats: stats_row(0, &returns, 0.0),
        seeds,
        returns,
        // Only a video this evaluation wrote (the viewer may not have opened).
        video: video
            .then(|| stem.with_extension("gif"))
            .filter(|p| modified(p).is_some_and(|t| Some(t) != before)),
    })
}

/// What [`record`] records.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The task.
    pub task: String,
    /// A run directory or checkpoint file whose `best` policy acts; `None`: uniform random
    /// actions.
    pub policy: Option<PathBuf>,
    /// Episodes to record.
    pub episodes: usize,
    /// Video side in pixels (the agent still sees its own image size).
    pub size: usize,
    /// Output directory.
    pub out: PathBuf,
    /// GL back end (`None`: `$MUJOCO_GL`, else the run's or the automatic choice).
    pub gl: Option<GlChoice>,
    /// Seed of the first episode (episode k uses seed + k).
    pub seed: u64,
}

/// One recorded episode.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Its index.
    pub episode: usize,
    /// Its return.
    pub ret: f64,
    /// The video files written (GIF, and MP4 where ffmpeg is on PATH).
    pub files: Vec<PathBuf>,
}

/// Records `o.episodes` episodes of a policy (or of random actions) to
/// `OUT/TASK_{policy|random}_epK.gif`, calling `done` after each.
pub fn record(o: &RecordOptions, mut done: impl FnMut(&Recording)) -> Result<(), TrainError> {
    if o.episodes == 0
        || o.episodes > MAX_EPISODES
        || o.size == 0
        || o.size > crate::render::MAX_RENDER_SIZE
    {
        return Err(TrainError::Input(format!(
            "--episodes must be in 1..={MAX_EPISODES} and --size in 1..={}",
            crate::render::MAX_RENDER_SIZE
        )));
    }
    if o.out.exists() && !o.out.is_dir() {
        return Err(TrainError::Input(format!(
            "--out {} is a file, not a directory",
            o.out.display()
        )));
    }
    let task = o.task.as_str();
    crate::env::make_task(task)?;
    let gl = GlChoice::resolve(o.gl).map_err(|e| TrainError::Input(e.to_string()))?;
    // The videos' names say whose episodes they are: the task and "random", or the run and
    // its checkpoint; then the episodes' first seed and the episode.
    let mut name = format!("{task}_random");
    let (mut env, mut agent) = match &o.policy {
        None => {
            let env = Env::new(EnvConfig {
                task: task.into(),
                obs: ObsMode::State,
                action_repeat: 1,
                gl,
                ..Default::default()
            })?;
            (env, None)
        }
        Some(policy) => {
            let (run, ck) = locate_checkpoint(policy, Checkpoint::Best)?;
            let mut cfg = RunDir::unlocked(&run).read_config()?;
            if cfg.env.task != task {
                return Err(TrainError::Input(format!(
                    "{} was trained on '{}', not '{task}'",
                    policy.display(),
                    cfg.env.task
                )));
            }
            if gl != GlChoice::Auto {
                cfg.env.gl = gl;
            }
            let desc = saved_description(&ck)?;
            keep_trained_look(&mut cfg.env, desc.as_ref());
            let env = Env::new(cfg.env.clone())?;
            let agent = load_agent(&run, &ck, &cfg, &env, desc.as_ref())?;
            let base = |p: &Path| {
                std::fs::canonicalize(p)
                    .ok()
                    .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .unwrap_or_else(|| "policy".into())
            };
            name = format!("{}_{}", base(&run), base(ck.parent().unwrap_or(&ck)));
            (env, Some(agent))
        }
    };
    crate::report::video::check_memory(
        env.episode_agent_steps() + 1,
        o.size,
        crate::hw::mem_available(),
        "--size",
    )
    .map_err(TrainError::Input)?;
    std::fs::create_dir_all(&o.out).map_err(|e| TrainError::io(&o.out, e))?;
    let render_failed = |e: crate::render::RenderError| TrainError::Env(e.into());
    let mut viewer = env.open_viewer(o.size, gl).map_err(render_failed)?;
    let mut rng = crate::replay::ReplayRng::new(o.seed);
    for k in 0..o.episodes {
        let side = o.size as u32;
        let mut video = Video::new(side, side, 10 * env.config().action_repeat as u32);
        let mut ts = env.reset(Some(o.seed + k as u64))?;
        let mut ret = 0.0;
        video.push(viewer.render(env.physics_mut()).map_err(render_failed)?);
        while !ts.last {
            let a = match agent.as_mut() {
                Some(ag) => ag.act(ts.observation.view(), false, 0)?,
                None => (0..env.action_spec().dim)
                    .map(|_| rand::Rng::random_range(&mut rng, -1.0f32..1.0))
                    .collect(),
            };
            ts = env.step(&a)?;
            ret += ts.reward;
            video.push(viewer.render(env.physics_mut()).map_err(render_failed)?);
        }
        let stem = o.out.join(format!("{name}_seed{}_ep{k}", o.seed));
        let files = video
            .save(&stem)
            .map_err(|e| TrainError::io(&stem.with_extension("gif"), e))?;
        done(&Recording {
            episode: k,
            ret,
            files,
        });
    }
    Ok(())
}
