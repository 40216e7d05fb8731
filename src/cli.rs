//! The subcommands behind the binary, as library functions (so tests can call them too).

use std::fmt::Display;
use std::path::PathBuf;
use std::sync::atomic::Ordering;

use crate::agent::{AgentError, Precision, Preset};
use crate::compare::{self, CompareError, Comparison};
use crate::env::{EnvError, ObsMode};
use crate::render::{GlChoice, RenderError};
use crate::train::rundir::{
    CONFIG_FILE, Checkpoint, LEARNING_CURVE, METRICS_CSV, PLOTS_DIR, RunDir, VIDEOS_DIR,
};
use crate::train::{Outcome, RunOptions, TrainConfig, TrainError, Trainer, playback};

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

impl From<crate::sweep::SweepError> for CliError {
    fn from(e: crate::sweep::SweepError) -> Self {
        use crate::sweep::SweepError;
        match e {
            SweepError::Input(m) => CliError::Input(m),
            SweepError::Runtime(m) => CliError::Runtime(m),
        }
    }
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

/// Bad input, with the error's text.
fn input(e: impl Display) -> CliError {
    CliError::Input(e.to_string())
}

/// A failure of the environment while running (an unknown task is checked as input first).
impl From<EnvError> for CliError {
    fn from(e: EnvError) -> Self {
        CliError::Runtime(e.to_string())
    }
}

/// A failure of rendering while running (a GL choice is checked as input first).
impl From<RenderError> for CliError {
    fn from(e: RenderError) -> Self {
        CliError::Runtime(e.to_string())
    }
}

/// A failure of the agent while acting (devices and checkpoints are checked as input first).
impl From<AgentError> for CliError {
    fn from(e: AgentError) -> Self {
        CliError::Runtime(e.to_string())
    }
}

/// A failure to write outputs.
impl From<std::io::Error> for CliError {
    fn from(e: std::io::Error) -> Self {
        CliError::Runtime(e.to_string())
    }
}

impl From<CompareError> for CliError {
    fn from(e: CompareError) -> Self {
        match e {
            CompareError::Input(m) => CliError::Input(m),
            CompareError::Output(m) => CliError::Runtime(m),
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
    /// Observation: pixels (3 stacked RGB frames) or state (the task's state vector)
    /// [default: pixels].
    #[arg(long)]
    pub obs: Option<ObsMode>,
    /// Hyperparameter preset: default (tuned for fast CPU learning) or paper (Lillicrap et al.
    /// 2016) [default: default].
    #[arg(long, value_parser = parse_value::<Preset>)]
    pub preset: Option<Preset>,
    /// Env steps (control steps, 1000 per episode) to train for, whatever the action repeat
    /// [preset: 100000].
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

/// A flag's value through its type's `FromStr`, so that a wrong value gets the type's own
/// message (e.g. the known presets).
fn parse_value<T: std::str::FromStr<Err = String>>(s: &str) -> Result<T, String> {
    s.parse()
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
    crate::env::make_task(task).map_err(input)?;
    let obs = a.obs.unwrap_or(ObsMode::Pixels);
    let mut cfg = TrainConfig::preset(a.preset.unwrap_or_default(), task, obs);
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
        .map_err(input)?;
    if cfg.env.task != task {
        return Err(CliError::Input(format!(
            "the config names task '{}' but the command says '{task}'",
            cfg.env.task
        )));
    }
    if cfg.env.obs != obs && a.config.is_none() && a.sets.iter().all(|s| !s.starts_with("env.obs"))
    {
        cfg.env.obs = obs;
    }
    cfg.validate().map_err(CliError::Input)?;
    Ok(cfg)
}

/// `ddpg-pixels train`.
pub fn train(a: TrainArgs) -> Result<(), CliError> {
    if a.resume.is_some() {
        let given: Vec<&str> = [
            ("--set", !a.sets.is_empty()),
            ("--config", a.config.is_some()),
            ("--precision", a.precision.is_some()),
            ("--obs", a.obs.is_some()),
            ("--preset", a.preset.is_some()),
            ("--seed", a.seed.is_some()),
            ("--out", a.out.is_some()),
            ("--force", a.force),
            ("--gl", a.gl.is_some()),
            ("--device", a.device.is_some()),
            ("--smoke", a.smoke),
        ]
        .into_iter()
        .filter_map(|(flag, on)| on.then_some(flag))
        .collect();
        if !given.is_empty() {
            return Err(CliError::Input(format!(
                "{} do not apply with --resume: a resumed run continues in its own directory with \
                 the settings in its {CONFIG_FILE} (--steps may extend it)",
                given.join(", ")
            )));
        }
    }
    let mut trainer = match &a.resume {
        Some(dir) => {
            let t = match Trainer::resume(dir, a.steps, a.task.as_deref(), a.quiet) {
                Err(TrainError::Complete(m)) => {
                    eprintln!("{m}");
                    return Ok(());
                }
                r => r?,
            };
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
        "training {} from {} ({} preset), {} env steps, seed {}, into {}",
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
                "done: {} env steps, final eval return {}, best {}; run directory {} ({VIDEOS_DIR}/, \
                 {PLOTS_DIR}/{LEARNING_CURVE}, {METRICS_CSV})",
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

/// `ddpg-pixels eval` arguments (parsed by clap in `main.rs`).
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// A run directory, or a checkpoint file inside one (agent.ckpt, or policy.safetensors).
    pub run: PathBuf,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Also write a video of the first episode to RUN/videos/.
    #[arg(long)]
    pub video: bool,
    /// Which checkpoint of a run directory: best or latest.
    #[arg(long, default_value = "best", value_parser = parse_value::<Checkpoint>)]
    pub checkpoint: Checkpoint,
    /// Run held-out episodes seeded from S (the same S, the same episodes), apart from the
    /// training episodes and the training-time evaluation seeds; without it, the
    /// training-time evaluation's seeds.
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Print one JSON line: mean, std, min, max, per-episode returns, checkpoint step, seeds.
    #[arg(long)]
    pub json: bool,
}

/// `ddpg-pixels eval`: [`playback::evaluate`], printed.
pub fn eval(o: &EvalArgs) -> Result<(), CliError> {
    let e = playback::evaluate(&o.run, o.checkpoint, o.episodes, o.seed, o.video)?;
    let row = &e.stats;
    if o.json {
        let line = serde_json::json!({
            "checkpoint": e.checkpoint.display().to_string(),
            "checkpoint_step": e.checkpoint_step,
            "episodes": row.episodes,
            "mean": row.mean,
            "std": row.std,
            "min": row.min,
            "max": row.max,
            "returns": e.returns,
            "seeds": e.seeds,
            "seed": o.seed,
        });
        println!("{line}");
    } else {
        println!(
            "{}{}: {} episodes, return {:.1} +- {:.1} (min {:.1}, max {:.1})",
            e.checkpoint.display(),
            e.checkpoint_step
                .map(|s| format!(" (env step {s})"))
                .unwrap_or_default(),
            row.episodes,
            row.mean,
            row.std,
            row.min,
            row.max
        );
        let which = match o.seed {
            None => "the training-time evaluation seeds".to_string(),
            Some(s) => format!("held-out seeds from --seed {s}"),
        };
        println!(
            "seeds: {which}: {}",
            e.seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Some(v) = &e.video {
        let msg = format!("video: {}", v.display());
        if o.json {
            eprintln!("{msg}");
        } else {
            println!("{msg}");
        }
    }
    Ok(())
}

/// `ddpg-pixels record` arguments (parsed by clap in `main.rs`).
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// Task name.
    pub task: String,
    /// A run directory or checkpoint file, or `random`.
    #[arg(long, default_value = "random")]
    pub policy: String,
    /// Episodes to record.
    #[arg(long, default_value_t = 1)]
    pub episodes: usize,
    /// Video side in pixels (the agent still sees its own image size).
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// Output directory for the videos.
    #[arg(long, default_value = "videos")]
    pub out: PathBuf,
    /// GL back end: egl or osmesa.
    #[arg(long)]
    pub gl: Option<GlChoice>,
    /// Seed of the episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `ddpg-pixels record`: [`playback::record`], a line per episode.
pub fn record(r: &RecordArgs) -> Result<(), CliError> {
    let opts = playback::RecordOptions {
        task: r.task.clone(),
        policy: (r.policy != "random").then(|| PathBuf::from(&r.policy)),
        episodes: r.episodes,
        size: r.size,
        out: r.out.clone(),
        gl: r.gl,
        seed: r.seed,
    };
    playback::record(&opts, |rec| {
        println!(
            "episode {}: return {:.1}; {}",
            rec.episode,
            rec.ret,
            rec.files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    })?;
    Ok(())
}

/// `ddpg-pixels compare` arguments (parsed by clap in `main.rs`).
#[derive(Debug, Clone, clap::Args)]
pub struct CompareArgs {
    /// Run directories, or folders of them (such as a sweep's output root).
    #[arg(required_unless_present = "include")]
    pub runs: Vec<PathBuf>,
    /// The curves.csv of an earlier compare, whose runs count as ours: each joins the group of its task and setting beside the run directories (with its evaluations only; wall-clock and rates are the run directories'). Repeatable. The report may replace the file it includes (--out its folder): the new curves.csv holds its rows.
    #[arg(long)]
    pub include: Vec<PathBuf>,
    /// Env steps at which to report returns (comma-separated).
    #[arg(long, default_value = "50000,100000", value_delimiter = ',')]
    pub at: Vec<u64>,
    /// Curves to report and plot beside ours: a CSV of published curves (columns agent, frame, episode_reward, optionally task and seed), the curves.csv of an earlier compare (a saved result, e.g. results/curves.csv), or a folder of such CSVs, e.g. results/anchors/. Repeatable. A CSV with a task column stands beside that task's runs only.
    #[arg(long)]
    pub anchor: Vec<PathBuf>,
    /// A setting to judge the others against, as the tables name it (e.g. "state / default"): per task, each setting's mean minus the baseline's over the seeds both ran, beside the baseline's sample std over those seeds, and the IQM over all the paired runs; a setting passes when every run of the baseline has its pair, the IQM is above the baseline's over the same runs and no task falls below by more than the spread.
    #[arg(long)]
    pub baseline: Option<String>,
    /// Where to write compare.md, curves.csv (per seed: env step, eval return) and the plots: compare.png, or compare_TASK.png per task for runs of several tasks.
    #[arg(long, default_value = ".")]
    pub out: PathBuf,
}

/// `ddpg-pixels compare`: the report of [`crate::compare`] over the runs.
pub fn compare(a: &CompareArgs) -> Result<(), CliError> {
    let mut at = a.at.clone();
    at.sort_unstable();
    at.dedup();
    if at.len() != a.at.len() || at.first() == Some(&0) {
        return Err(CliError::Input(format!(
            "--at {:?}: the steps must be distinct and above 0",
            a.at
        )));
    }
    let runs = compare::expand_run_dirs(&a.runs)?;
    let mut loaded = Vec::with_capacity(runs.len());
    for run in runs {
        let cfg = RunDir::unlocked(&run).read_config()?;
        loaded.push((run, cfg));
    }
    // The included files by their real paths: one given twice would count its runs twice.
    let mut included: Vec<PathBuf> = Vec::new();
    let mut saved = Vec::new();
    for p in &a.include {
        let real = std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
        if included.contains(&real) {
            return Err(CliError::Input(format!(
                "--include {} is given twice: each run counts once",
                p.display()
            )));
        }
        saved.extend(compare::read_saved_runs(p)?);
        included.push(real);
    }
    let cmp = Comparison::of(loaded, saved)?;
    let mut anchors = Vec::new();
    // The report's own curves.csv may not be one of its inputs: writing it would lose them.
    let own = std::fs::canonicalize(a.out.join("curves.csv")).ok();
    for p in &a.anchor {
        let files: Vec<PathBuf> = compare::anchor_files(p)?
            .iter()
            .map(|f| std::fs::canonicalize(f).unwrap_or_else(|_| f.clone()))
            .collect();
        if let Some(own) = &own
            && files.contains(own)
        {
            return Err(CliError::Input(format!(
                "--anchor {} includes {}, which this report would overwrite; pick another --out",
                p.display(),
                own.display()
            )));
        }
        // Its rows would be shown twice, as ours and as a saved row.
        if let Some(f) = files.iter().find(|f| included.contains(f)) {
            return Err(CliError::Input(format!(
                "{} is both an --anchor and an --include: give it once",
                f.display()
            )));
        }
        anchors.extend(compare::read_anchors(p)?);
    }
    let report = compare::write_report(&cmp, &a.at, &anchors, a.baseline.as_deref(), &a.out)?;
    print!("{}", report.markdown);
    for png in &report.pngs {
        println!("plot: {}", png.display());
    }
    Ok(())
}

/// `ddpg-pixels tasks`: one line per registered task with its action and state sizes and
/// default action repeats (pixels / state).
pub fn tasks_table() -> String {
    let mut out = format!(
        "{:<24} {:>6} {:>5} {:>14}  about\n",
        "task", "action", "state", "repeat pix/st"
    );
    for (name, make, about) in crate::env::TASKS {
        let t = make();
        // The action size is the model's actuator count ("?" if the model is missing).
        let nu = crate::env::load_model(t.model())
            .map(|m| m.ffi().nu.to_string())
            .unwrap_or_else(|_| "?".into());
        let repeat = format!(
            "{} / {}",
            t.default_action_repeat(true),
            t.default_action_repeat(false)
        );
        out += &format!(
            "{name:<24} {nu:>6} {:>5} {repeat:>14}  {about}\n",
            t.state_dim()
        );
    }
    out
}
