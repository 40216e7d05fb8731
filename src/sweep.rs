//! Sweeps: many training runs from one spec file, run here a few at a time or as a Slurm job
//! array, each one resumable.
//!
//! `ddpg-pixels sweep SPEC.toml` expands the spec into runs (tasks x observation modes x every
//! combination of the axes x seeds), checks each run's configuration up front, and runs them
//! as `ddpg-pixels train` child processes, `--jobs` at a time. A run whose directory holds a
//! `summary.json` is complete and skipped (unless it falls short of the spec's steps, or of
//! the total its latest checkpoint was extended to); one with a checkpoint
//! (`checkpoints/latest`) is resumed; any other starts anew. Rerunning the same command after
//! a crash, an interrupt or a time limit goes on where the sweep stopped.
//!
//! # The spec file
//!
//! ```toml
//! tasks = ["cartpole_swingup"]          # required, non-empty, each a registered task
//! seeds = [1, 2, 3, 4, 5]               # required, non-empty, no seed twice
//! obs = ["pixels", "state"]             # optional, default ["pixels"]
//! preset = "default"                    # optional, default "default"
//! steps = 100000                        # optional (the preset's otherwise)
//! out = "runs/sweep"                    # required: the output root, relative to this file
//! threads = 1                           # optional: libtorch threads per run
//!                                       # (default: the cores / --jobs, at least 1)
//! set = { "agent.n_step" = 3 }          # optional: settings every run gets
//!
//! [axes]                                # optional: each key a setting, each value an array
//! "agent.batch_size" = [64, 256]
//! "updates_per_step" = [1, 2]
//! ```
//!
//! Setting keys are the dotted keys of `--set` (those of a run's `config.toml`); a nested
//! table (`[axes.agent]` with `batch_size = [64, 256]`) means the same as the dotted key.
//! `seed`, `threads`, `preset`, `env.task` and `env.obs` belong to the sweep's own keys and
//! cannot be set or swept; nor can `steps` when the spec has a top-level `steps`.
//!
//! # Runs, their order and their names
//!
//! Runs are numbered from 0 in a fixed order: for each task, for each observation mode, for
//! each combination of the axes, for each seed. Axes are ordered by key name (a TOML table is
//! read sorted, not in file order), the first varying slowest. A run is named
//! `{task}_{obs}_{preset}`, then `_{name}{value}` for each axis, where `name` is the key's last
//! dotted part and an array value is joined by `x`, then `_seed{seed}`; any character outside
//! `A-Za-z0-9._-` becomes `-`. The spec above gives, first,
//! `cartpole_swingup_pixels_default_batch_size64_updates_per_step1_seed1`, and its directory is
//! `runs/sweep/` plus that name. Two runs with the same name are an error.
//!
//! # Interrupts
//!
//! Each child runs in its own process group, so a Ctrl-C at the terminal reaches the sweep
//! only; the sweep forwards SIGINT to its running children (each saves a checkpoint and exits),
//! starts no more runs and waits for them. A second interrupt is forwarded too, and makes the
//! children stop without saving. SIGTERM (a Slurm time limit, with `--signal=B:TERM@120`) does
//! the same as Ctrl-C.

use std::collections::{HashMap, VecDeque};
use std::fs::{self, OpenOptions};
use std::io::Write as _;
use std::num::NonZeroUsize;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use toml::Value;

use crate::cli::CliError;
use crate::env::{ObsMode, make_task, task_names};
use crate::train::config::{MAX_THREADS, Preset};
use crate::train::rundir::read_config_file;
use crate::train::{RunDir, TrainConfig};

/// The top-level keys of a spec file.
const SPEC_KEYS: &[&str] = &[
    "tasks", "seeds", "obs", "preset", "steps", "out", "threads", "set", "axes",
];

/// The file in each run directory that takes a local sweep's child output.
const LOG_FILE: &str = "sweep.log";

/// How often running children are polled.
const POLL: Duration = Duration::from_millis(200);

/// How often a local sweep prints its totals.
const TOTALS_EVERY: Duration = Duration::from_secs(30);

/// A sweep's failure: bad input (exit code 2) or a runtime failure (exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The spec, the command line or a run's configuration is wrong.
    #[error("{0}")]
    Input(String),
    /// Something failed while running.
    #[error("{0}")]
    Runtime(String),
}

impl SweepError {
    /// The process exit code.
    pub fn code(&self) -> u8 {
        match self {
            SweepError::Input(_) => 2,
            SweepError::Runtime(_) => 1,
        }
    }

    /// The same error, its message prefixed with `what: `.
    fn context(self, what: &str) -> Self {
        match self {
            SweepError::Input(m) => SweepError::Input(format!("{what}: {m}")),
            SweepError::Runtime(m) => SweepError::Runtime(format!("{what}: {m}")),
        }
    }
}

impl From<SweepError> for CliError {
    fn from(e: SweepError) -> Self {
        match e {
            SweepError::Input(m) => CliError::Input(m),
            SweepError::Runtime(m) => CliError::Runtime(m),
        }
    }
}

fn input(msg: impl Into<String>) -> SweepError {
    SweepError::Input(msg.into())
}

/// A parsed sweep spec (see the module documentation for the file format).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSpec {
    /// Registered task names, in file order.
    pub tasks: Vec<String>,
    /// Seeds, in file order, each once.
    pub seeds: Vec<u64>,
    /// Observation modes, in file order.
    pub obs: Vec<ObsMode>,
    /// The train preset every run starts from.
    pub preset: Preset,
    /// Env steps per run; `None` keeps the preset's (and a resumed run's own).
    pub steps: Option<u64>,
    /// The output root; each run's directory is `out/NAME`.
    pub out: PathBuf,
    /// Swept settings: dotted key and its values, ordered by key.
    pub axes: Vec<(String, Vec<toml::Value>)>,
    /// Settings every run gets, as `key=value`.
    pub set: Vec<String>,
    /// libtorch threads per run; `None`: the available cores shared among the jobs.
    pub threads: Option<usize>,
}

/// One run of a sweep.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunSpec {
    /// Position in the expansion order, from 0 (a Slurm array task's index).
    pub index: usize,
    /// The run's name, unique in the sweep.
    pub name: String,
    /// The run directory: the spec's `out` joined with the name.
    pub dir: PathBuf,
    /// Task name.
    pub task: String,
    /// Observation mode.
    pub obs: ObsMode,
    /// Seed.
    pub seed: u64,
    /// The spec's fixed settings, then this run's axis values, as `key=value`.
    pub sets: Vec<String>,
}

/// Where a run stands, read from its directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunStatus {
    /// `summary.json` exists: the run finished.
    Complete,
    /// A checkpoint exists (`checkpoints/latest/trainer.json`, or the previous one if a swap
    /// was cut) and no `summary.json`: the run stopped and can be resumed.
    Resumable,
    /// Neither: the run starts from the beginning (anything left in its directory is replaced).
    New,
}

impl RunStatus {
    /// A one-word name: `complete`, `resumable` or `new`.
    pub fn as_str(&self) -> &'static str {
        match self {
            RunStatus::Complete => "complete",
            RunStatus::Resumable => "resumable",
            RunStatus::New => "new",
        }
    }
}

/// Options of the Slurm script.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (the limit of each array task, e.g. `04:00:00`).
    pub time: Option<String>,
    /// `--cpus-per-task`, also each run's libtorch threads.
    pub cpus_per_task: usize,
    /// `--gres` (e.g. `gpu:1`).
    pub gres: Option<String>,
}

/// What a local sweep did.
#[derive(Debug, Clone, Default)]
pub struct SweepReport {
    /// Per run, in order: name; status (`done`, `skipped`, `failed: ...`, `interrupted`, or
    /// `not started` after an interrupt); the final evaluation return (`final_eval` of its
    /// `summary.json`); wall-clock seconds (the summary's `wall_seconds`, else as measured
    /// here).
    pub rows: Vec<(String, String, Option<f64>, Option<f64>)>,
    /// The sweep was interrupted (Ctrl-C or SIGTERM).
    pub interrupted: bool,
    /// Runs that failed.
    pub failed: usize,
}

impl SweepReport {
    /// A markdown table of the runs.
    pub fn table(&self) -> String {
        let cell = |v: Option<f64>, digits: usize| {
            v.map_or_else(|| "-".to_string(), |v| format!("{v:.digits$}"))
        };
        let mut s =
            String::from("| run | status | final eval | wall-clock (s) |\n|---|---|---|---|\n");
        for (name, status, eval, wall) in &self.rows {
            s.push_str(&format!(
                "| {name} | {} | {} | {} |\n",
                status.replace('|', "\\|"),
                cell(*eval, 1),
                cell(*wall, 0)
            ));
        }
        s
    }
}

/// `ddpg-pixels sweep` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// The sweep spec (TOML: tasks, seeds, obs, preset, steps, out, threads, set, [axes]).
    pub spec: PathBuf,
    /// Runs at a time on this machine.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Run only the run of this index, in the foreground (what each Slurm array task does).
    #[arg(long, conflicts_with_all = ["slurm", "list"])]
    pub index: Option<usize>,
    /// libtorch threads per run, over the spec's `threads`.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print each run's index, status and name, and exit.
    #[arg(long, conflicts_with = "slurm")]
    pub list: bool,
    /// Print the exact `ddpg-pixels` command of each run (`train ...`, `train --resume ...` for a
    /// stopped one, a comment for a complete one), and exit.
    #[arg(long, conflicts_with_all = ["slurm", "list", "index"])]
    pub dry_run: bool,
    /// Write a Slurm job-array script (sbatch) for the sweep to OUT/sweep.sbatch and print it,
    /// instead of running the sweep.
    #[arg(long)]
    pub slurm: bool,
    /// With --slurm: submit the script with `sbatch` and print the job id.
    #[arg(long, requires = "slurm")]
    pub submit: bool,
    /// Slurm partition.
    #[arg(long, requires = "slurm")]
    pub partition: Option<String>,
    /// Slurm time limit of each array task, e.g. 04:00:00.
    #[arg(long, requires = "slurm")]
    pub time: Option<String>,
    /// Slurm generic resources of each array task, e.g. gpu:1.
    #[arg(long, requires = "slurm")]
    pub gres: Option<String>,
    /// CPUs of each array task, also its libtorch threads [default: --threads, else the
    /// spec's threads, else 1].
    #[arg(long, requires = "slurm")]
    pub cpus_per_task: Option<usize>,
}

/// `ddpg-pixels sweep`: list the runs, print a Slurm script, run one run (`--index`), or run
/// them all here, `--jobs` at a time, and print (and write to `OUT/sweep.md`) a table of them.
pub fn run(args: &SweepArgs) -> Result<(), SweepError> {
    let path = &args.spec;
    let label = path.display().to_string();
    let text = fs::read_to_string(path)
        .map_err(|e| input(format!("cannot read the sweep spec {label}: {e}")))?;
    let base = path.parent().unwrap_or_else(|| Path::new(""));
    let mut spec = parse_spec(&text, base).map_err(|e| e.context(&label))?;
    if let Some(t) = args.threads {
        if t == 0 || t > MAX_THREADS {
            return Err(input(format!("--threads must be in 1..={MAX_THREADS}")));
        }
        spec.threads = Some(t);
    }
    if args.jobs == 0 {
        return Err(input("--jobs must be at least 1"));
    }
    let runs = expand(&spec).map_err(|e| e.context(&label))?;
    // One array task checks its own run only: the others may be training.
    let checked: Vec<RunSpec> = match args.index {
        Some(i) => runs.iter().filter(|r| r.index == i).cloned().collect(),
        None => runs.clone(),
    };
    check_existing(&spec, &checked).map_err(|e| e.context(&label))?;
    if args.list {
        for r in &runs {
            println!(
                "{:>4}  {:<9}  {}",
                r.index,
                status(r, spec.steps).as_str(),
                r.name
            );
        }
        return Ok(());
    }
    let exe = std::env::current_exe()
        .map_err(|e| SweepError::Runtime(format!("cannot find this program's path: {e}")))?;
    if args.dry_run {
        let threads = spec.threads.unwrap_or_else(|| default_threads(args.jobs));
        let exe_word = sh_quote(&exe.display().to_string());
        for r in &runs {
            let words = match status(r, spec.steps) {
                RunStatus::Complete => {
                    println!("# {} {}: complete, skipped", r.index, r.name);
                    continue;
                }
                RunStatus::Resumable => resume_args(r, &spec),
                RunStatus::New => train_args(r, &spec, threads),
            };
            let line: Vec<String> = words.iter().map(|w| sh_quote(w)).collect();
            println!("{exe_word} {}", line.join(" "));
        }
        return Ok(());
    }
    if args.slurm {
        let cpus = args.cpus_per_task.or(spec.threads).unwrap_or(1);
        if cpus == 0 {
            return Err(input("--cpus-per-task must be at least 1"));
        }
        if let Some(t) = &args.time
            && !slurm_time_ok(t)
        {
            return Err(input(format!(
                "--time '{t}' is not a Slurm time limit (minutes, MM:SS, HH:MM:SS, D-HH, \
                 D-HH:MM or D-HH:MM:SS)"
            )));
        }
        for (flag, v) in [("--partition", &args.partition), ("--gres", &args.gres)] {
            if let Some(v) = v
                && (v.is_empty()
                    || !v
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || "_.,:=+-".contains(c)))
            {
                return Err(input(format!(
                    "{flag} '{v}': only letters, digits and _ . , : = + - belong in a Slurm name"
                )));
            }
        }
        // Slurm does not create the folder of `--output`.
        fs::create_dir_all(&spec.out).map_err(|e| {
            SweepError::Runtime(format!("cannot create {}: {e}", spec.out.display()))
        })?;
        let opts = SlurmOptions {
            partition: args.partition.clone(),
            time: args.time.clone(),
            cpus_per_task: cpus,
            gres: args.gres.clone(),
        };
        let script = slurm_script(path, &spec, &runs, &opts, &exe);
        let file = spec.out.join("sweep.sbatch");
        fs::write(&file, &script)
            .map_err(|e| SweepError::Runtime(format!("cannot write {}: {e}", file.display())))?;
        if !args.submit {
            print!("{script}");
            eprintln!(
                "sweep: {} array tasks, script written to {}; submit it with `sbatch {}` (or \
                 add --submit)",
                runs.len(),
                file.display(),
                file.display()
            );
            return Ok(());
        }
        let out = Command::new("sbatch").arg(&file).output().map_err(|e| {
            SweepError::Runtime(format!("cannot run sbatch (is Slurm installed here?): {e}"))
        })?;
        let said = String::from_utf8_lossy(&out.stdout).to_string();
        if !out.status.success() {
            return Err(SweepError::Runtime(format!(
                "sbatch {} failed ({}): {}{}",
                file.display(),
                describe(out.status),
                said,
                String::from_utf8_lossy(&out.stderr)
            )));
        }
        match said
            .split_whitespace()
            .last()
            .filter(|w| w.parse::<u64>().is_ok())
        {
            Some(id) => println!("{id}"),
            None => print!("{said}"),
        }
        eprintln!(
            "sweep: submitted {} array tasks ({}); follow them with `squeue -j JOBID`",
            runs.len(),
            file.display()
        );
        return Ok(());
    }
    if let Some(i) = args.index {
        return run_index(&spec, &runs, i, &exe);
    }
    let threads = spec.threads.unwrap_or_else(|| default_threads(args.jobs));
    eprintln!(
        "sweep: {} runs, {} at a time, {threads} libtorch thread(s) each, into {}",
        runs.len(),
        args.jobs,
        spec.out.display()
    );
    let report = run_local(&spec, &runs, args.jobs, &exe)?;
    let table = report.table();
    print!("{table}");
    let md = spec.out.join("sweep.md");
    if let Err(e) = fs::create_dir_all(&spec.out).and_then(|()| fs::write(&md, table.as_bytes())) {
        eprintln!("sweep: cannot write {}: {e}", md.display());
    }
    if report.interrupted {
        eprintln!(
            "sweep: interrupted; run the same command again to go on (complete runs are \
             skipped, stopped ones resume)"
        );
    }
    if report.failed > 0 {
        return Err(SweepError::Runtime(format!(
            "{} of {} runs failed; each run's output is in its {LOG_FILE}",
            report.failed,
            runs.len()
        )));
    }
    Ok(())
}

/// Parse a spec file's text. A relative `out` is taken relative to `base_dir` (the spec file's
/// folder). Unknown keys, wrong types, empty arrays, unknown tasks, observation modes or
/// presets, and repeated tasks, seeds or modes are [`SweepError::Input`] naming the key.
/// Setting keys and values are checked against the config by [`expand`].
pub fn parse_spec(text: &str, base_dir: &Path) -> Result<SweepSpec, SweepError> {
    let t: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| input(format!("not valid TOML: {e}")))?;
    if let Some(k) = t.keys().find(|k| !SPEC_KEYS.contains(&k.as_str())) {
        return Err(input(format!(
            "unknown key '{k}'; valid keys: {}",
            SPEC_KEYS.join(", ")
        )));
    }
    let tasks = parse_tasks(&t)?;
    let seeds = parse_seeds(&t)?;
    let obs = parse_obs(&t)?;
    let preset = match t.get("preset") {
        None => Preset::Default,
        Some(Value::String(s)) => s.parse().map_err(|e| input(format!("'preset': {e}")))?,
        Some(v) => return Err(wrong_type("preset", "a string", v)),
    };
    let steps = positive(&t, "steps")?;
    let threads = positive(&t, "threads")?
        .map(|n| {
            usize::try_from(n)
                .ok()
                .filter(|&n| n <= MAX_THREADS)
                .ok_or_else(|| input(format!("'threads' must be at most {MAX_THREADS}, not {n}")))
        })
        .transpose()?;
    let out = match t.get("out") {
        Some(Value::String(s)) if !s.is_empty() => base_dir.join(s),
        Some(Value::String(_)) => return Err(input("'out' must not be empty")),
        Some(v) => return Err(wrong_type("out", "a string (the output folder)", v)),
        None => {
            return Err(input(
                "'out' is required: the folder the runs are written to",
            ));
        }
    };
    let fixed = match t.get("set") {
        None => Vec::new(),
        Some(Value::Table(s)) => leaves("set", s)?,
        Some(v) => return Err(wrong_type("set", "a table of setting = value", v)),
    };
    let mut set = Vec::with_capacity(fixed.len());
    for (key, v) in &fixed {
        check_key("set", key, steps.is_some())?;
        let arg = value_arg(v).map_err(|e| input(format!("set: '{key}': {e}")))?;
        set.push(format!("{key}={arg}"));
    }
    let mut axes = Vec::new();
    match t.get("axes") {
        None => {}
        Some(Value::Table(a)) => {
            for (key, v) in leaves("axes", a)? {
                check_key("axes", &key, steps.is_some())?;
                if fixed.iter().any(|(k, _)| *k == key) {
                    return Err(input(format!("'{key}' is both in 'set' and in 'axes'")));
                }
                let values = match v {
                    Value::Array(vs) if !vs.is_empty() => vs,
                    _ => {
                        return Err(input(format!(
                            "axes: '{key}' must be a non-empty array of values"
                        )));
                    }
                };
                for x in &values {
                    value_arg(x).map_err(|e| input(format!("axes: '{key}': {e}")))?;
                }
                axes.push((key, values));
            }
        }
        Some(v) => return Err(wrong_type("axes", "a table of setting = [values]", v)),
    }
    Ok(SweepSpec {
        tasks,
        seeds,
        obs,
        preset,
        steps,
        out,
        axes,
        set,
        threads,
    })
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a float",
        Value::Boolean(_) => "a boolean",
        Value::Datetime(_) => "a datetime",
        Value::Array(_) => "an array",
        Value::Table(_) => "a table",
    }
}

fn wrong_type(key: &str, want: &str, got: &Value) -> SweepError {
    input(format!("'{key}' must be {want}, not {}", type_name(got)))
}

/// An optional non-empty array.
fn array<'a>(t: &'a toml::Table, key: &str) -> Result<Option<&'a [Value]>, SweepError> {
    match t.get(key) {
        None => Ok(None),
        Some(Value::Array(a)) if a.is_empty() => Err(input(format!("'{key}' must not be empty"))),
        Some(Value::Array(a)) => Ok(Some(a.as_slice())),
        Some(v) => Err(wrong_type(key, "an array", v)),
    }
}

fn parse_tasks(t: &toml::Table) -> Result<Vec<String>, SweepError> {
    let values =
        array(t, "tasks")?.ok_or_else(|| input("'tasks' is required: an array of task names"))?;
    let known = task_names();
    let mut tasks: Vec<String> = Vec::with_capacity(values.len());
    for v in values {
        let Value::String(s) = v else {
            return Err(input(format!(
                "'tasks' must hold task names (strings), not {}",
                type_name(v)
            )));
        };
        if !known.contains(&s.as_str()) {
            return Err(input(format!(
                "'tasks': unknown task '{s}'; known tasks: {}",
                known.join(", ")
            )));
        }
        if tasks.contains(s) {
            return Err(input(format!("'tasks': '{s}' is listed twice")));
        }
        tasks.push(s.clone());
    }
    Ok(tasks)
}

fn parse_seeds(t: &toml::Table) -> Result<Vec<u64>, SweepError> {
    let values = array(t, "seeds")?
        .ok_or_else(|| input("'seeds' is required: an array of seeds (integers)"))?;
    let mut seeds = Vec::with_capacity(values.len());
    for v in values {
        let seed = match v {
            Value::Integer(n) => u64::try_from(*n)
                .map_err(|_| input(format!("'seeds' must be non-negative, not {n}")))?,
            other => {
                return Err(input(format!(
                    "'seeds' must hold integers, not {}",
                    type_name(other)
                )));
            }
        };
        if seeds.contains(&seed) {
            return Err(input(format!("'seeds': {seed} is listed twice")));
        }
        seeds.push(seed);
    }
    Ok(seeds)
}

fn parse_obs(t: &toml::Table) -> Result<Vec<ObsMode>, SweepError> {
    let Some(values) = array(t, "obs")? else {
        return Ok(vec![ObsMode::Pixels]);
    };
    let mut modes = Vec::with_capacity(values.len());
    for v in values {
        let Value::String(s) = v else {
            return Err(input(format!(
                "'obs' must hold pixels or state (strings), not {}",
                type_name(v)
            )));
        };
        let mode: ObsMode = s
            .parse()
            .map_err(|e: String| input(format!("'obs': {e}")))?;
        if modes.contains(&mode) {
            return Err(input(format!("'obs': '{s}' is listed twice")));
        }
        modes.push(mode);
    }
    Ok(modes)
}

/// An optional integer of at least 1.
fn positive(t: &toml::Table, key: &str) -> Result<Option<u64>, SweepError> {
    match t.get(key) {
        None => Ok(None),
        Some(Value::Integer(n)) if *n >= 1 => u64::try_from(*n)
            .map(Some)
            .map_err(|_| input(format!("'{key}' is out of range: {n}"))),
        Some(Value::Integer(n)) => Err(input(format!("'{key}' must be at least 1, not {n}"))),
        Some(v) => Err(wrong_type(key, "an integer", v)),
    }
}

/// The leaves of a table of settings as (dotted key, value), sorted by key; nested tables
/// are walked, so `agent.batch_size` may be written quoted or as a nested table.
fn leaves(section: &str, t: &toml::Table) -> Result<Vec<(String, Value)>, SweepError> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<(String, Value)>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                Value::Table(sub) => walk(&key, sub, out),
                v => out.push((key, v.clone())),
            }
        }
    }
    let mut out = Vec::new();
    walk("", t, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(input(format!("{section}: '{}' is given twice", w[0].0)));
    }
    Ok(out)
}

/// Refuse the settings the sweep sets itself.
fn check_key(section: &str, key: &str, top_steps: bool) -> Result<(), SweepError> {
    let owner = match key {
        "seed" => "seeds",
        "threads" => "threads",
        "preset" => "preset",
        "env.task" => "tasks",
        "env.obs" => "obs",
        "steps" if top_steps => "steps",
        _ => return Ok(()),
    };
    Err(input(format!(
        "{section}: '{key}' cannot be set here: the spec's '{owner}' sets it"
    )))
}

/// A value as `--set` takes it: numbers and booleans as written, strings raw, arrays as TOML.
fn value_arg(v: &Value) -> Result<String, String> {
    match v {
        Value::String(s) => Ok(s.clone()),
        Value::Integer(n) => Ok(n.to_string()),
        Value::Float(x) => Ok(x.to_string()),
        Value::Boolean(b) => Ok(b.to_string()),
        Value::Array(items) => {
            for x in items {
                value_arg(x)?;
            }
            Ok(v.to_string())
        }
        Value::Datetime(_) => Err("a datetime is not a setting value".into()),
        Value::Table(_) => Err("a table is not a setting value".into()),
    }
}

/// A value as it appears in a run name (before the name is sanitised).
fn name_part(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Integer(n) => n.to_string(),
        Value::Float(x) => x.to_string(),
        Value::Boolean(b) => b.to_string(),
        Value::Array(items) => items.iter().map(name_part).collect::<Vec<_>>().join("x"),
        other => other.to_string(),
    }
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '-'
            }
        })
        .collect()
}

fn obs_name(obs: ObsMode) -> &'static str {
    match obs {
        ObsMode::Pixels => "pixels",
        ObsMode::State => "state",
    }
}

/// Expand a spec into its runs, in the order of the module documentation, and check each
/// run's configuration (the preset, then the fixed settings, then the axis values, through
/// [`TrainConfig::with_sets`] and [`TrainConfig::validate`]): an unknown key or a value of the
/// wrong type is a [`SweepError::Input`] naming the key. Two runs of the same name are an error.
pub fn expand(spec: &SweepSpec) -> Result<Vec<RunSpec>, SweepError> {
    for (key, empty) in [
        ("tasks", spec.tasks.is_empty()),
        ("seeds", spec.seeds.is_empty()),
        ("obs", spec.obs.is_empty()),
    ] {
        if empty {
            return Err(input(format!("'{key}' must not be empty")));
        }
    }
    let mut combos: Vec<Vec<(&str, &Value)>> = vec![Vec::new()];
    for (key, values) in &spec.axes {
        if values.is_empty() {
            return Err(input(format!(
                "axes: '{key}' must be a non-empty array of values"
            )));
        }
        let key = key.as_str();
        combos = combos
            .iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((key, v));
                    c
                })
            })
            .collect();
    }
    // Per combination of the axes: the name suffix and the `key=value` settings.
    let mut variants: Vec<(String, Vec<String>)> = Vec::with_capacity(combos.len());
    for combo in &combos {
        let mut suffix = String::new();
        let mut sets = Vec::with_capacity(combo.len());
        for &(key, v) in combo {
            let arg = value_arg(v).map_err(|e| input(format!("axes: '{key}': {e}")))?;
            let short = key.rsplit('.').next().unwrap_or(key);
            suffix.push('_');
            suffix.push_str(short);
            suffix.push_str(&name_part(v));
            sets.push(format!("{key}={arg}"));
        }
        variants.push((suffix, sets));
    }
    let mut runs = Vec::new();
    let mut names: HashMap<String, usize> = HashMap::new();
    for task in &spec.tasks {
        for &obs in &spec.obs {
            for (suffix, sets) in &variants {
                for &seed in &spec.seeds {
                    let index = runs.len();
                    let name = sanitize(&format!(
                        "{task}_{}_{}{suffix}_seed{seed}",
                        obs_name(obs),
                        spec.preset
                    ));
                    if let Some(first) = names.insert(name.clone(), index) {
                        return Err(input(format!(
                            "runs {first} and {index} would both be named '{name}': give each \
                             axis distinct values (in names, characters outside A-Za-z0-9._- \
                             become '-')"
                        )));
                    }
                    let mut all = spec.set.clone();
                    all.extend(sets.iter().cloned());
                    runs.push(RunSpec {
                        index,
                        dir: spec.out.join(&name),
                        name,
                        task: task.clone(),
                        obs,
                        seed,
                        sets: all,
                    });
                }
            }
        }
    }
    for task in &spec.tasks {
        make_task(task).map_err(|e| input(format!("tasks: {e}")))?;
        for &obs in &spec.obs {
            let base = TrainConfig::preset(spec.preset, task, obs);
            let fixed = base
                .with_sets(&spec.set)
                .map_err(|e| input(format!("set: {e}")))?;
            for (_, sets) in &variants {
                let mut cfg = fixed
                    .with_sets(sets)
                    .map_err(|e| input(format!("axes: {e}")))?;
                if let Some(s) = spec.steps {
                    cfg.steps = s;
                }
                cfg.validate().map_err(|e| {
                    let with = if sets.is_empty() {
                        String::new()
                    } else {
                        format!(" with {}", sets.join(" "))
                    };
                    input(format!("{task} from {}{with}: {e}", obs_name(obs)))
                })?;
            }
        }
    }
    Ok(runs)
}

/// The arguments (after the program) of `ddpg-pixels train` for a new run: task, `--obs`,
/// `--preset`, `--seed`, `--steps` (when the spec sets it), `--out`, `--set threads=N`, a
/// `--set` per setting, `--force` (a new run's directory holds no checkpoint, only what an
/// unfinished first attempt and the sweep's log left; `train` keeps files it did not write)
/// and `--quiet`.
pub fn train_args(run: &RunSpec, spec: &SweepSpec, threads: usize) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "train".into(),
        run.task.clone(),
        "--obs".into(),
        obs_name(run.obs).into(),
        "--preset".into(),
        spec.preset.to_string(),
        "--seed".into(),
        run.seed.to_string(),
    ];
    if let Some(s) = spec.steps {
        a.push("--steps".into());
        a.push(s.to_string());
    }
    a.push("--out".into());
    a.push(run.dir.display().to_string());
    a.push("--set".into());
    a.push(format!("threads={threads}"));
    for kv in &run.sets {
        a.push("--set".into());
        a.push(kv.clone());
    }
    a.push("--force".into());
    a.push("--quiet".into());
    a
}

/// The arguments of `ddpg-pixels train` that resume a stopped run. A resumed run keeps the
/// settings of its `config.toml`, its threads included.
fn resume_args(run: &RunSpec, spec: &SweepSpec) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "train".into(),
        "--resume".into(),
        run.dir.display().to_string(),
    ];
    if let Some(s) = spec.steps {
        a.push("--steps".into());
        a.push(s.to_string());
    }
    a.push("--quiet".into());
    a
}

/// Where a run stands: complete, resumable or new (see [`RunStatus`]). With `steps` (the
/// spec's), a finished run that stopped short of them is resumable: the sweep extends it; and
/// a stopped one whose checkpoint is already at or past them is complete (a resume could not
/// go on). Without them the run's own total counts, as its latest checkpoint records it: a
/// finished run extended by hand and stopped short of its new total is resumable.
pub fn status(run: &RunSpec, steps: Option<u64>) -> RunStatus {
    let dir = RunDir::unlocked(&run.dir);
    let summary = run.dir.join("summary.json");
    let json_step = |path: PathBuf, key: &str| {
        fs::read(path)
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| v[key].as_u64())
    };
    let latest = dir.latest();
    let resumable = latest.is_some();
    let at = || {
        latest
            .as_ref()
            .and_then(|ck| json_step(ck.join("trainer.json"), "step"))
    };
    // Without the spec's steps, the run's own: the total its latest checkpoint was going to
    // (a run extended by hand past an earlier finish is not complete until it gets there).
    let target = steps.or_else(|| {
        latest
            .as_ref()
            .and_then(|ck| json_step(ck.join("trainer.json"), "steps"))
    });
    if summary.is_file()
        && (target.is_none() || !resumable || json_step(summary.clone(), "steps") >= target)
    {
        RunStatus::Complete
    } else if resumable {
        match (target, at()) {
            (Some(s), Some(at)) if at >= s => RunStatus::Complete,
            _ => RunStatus::Resumable,
        }
    } else {
        RunStatus::New
    }
}

/// Whether `t` is a time limit in one of the forms `sbatch --time` takes.
fn slurm_time_ok(t: &str) -> bool {
    let nums = |s: &str, most: usize| {
        let parts: Vec<&str> = s.split(':').collect();
        parts.len() <= most
            && parts
                .iter()
                .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
    };
    match t.split_once('-') {
        Some((days, rest)) => nums(days, 1) && nums(rest, 3),
        None => nums(t, 3),
    }
}

/// The settings a run of the sweep trains with, as `train_args` starts it (threads and steps
/// aside).
fn planned_config(run: &RunSpec, spec: &SweepSpec) -> Result<TrainConfig, String> {
    let mut cfg = TrainConfig::preset(spec.preset, &run.task, run.obs).with_sets(&run.sets)?;
    cfg.seed = run.seed;
    Ok(cfg)
}

/// The dotted keys whose values differ between two config tables.
fn differing_keys(a: &toml::Table, b: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for k in keys {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (a.get(k), b.get(k)) {
            (Some(Value::Table(x)), Some(Value::Table(y))) => differing_keys(x, y, &path, out),
            (x, y) if x != y => {
                let show = |v: Option<&Value>| v.map_or("missing".to_string(), |v| v.to_string());
                out.push(format!(
                    "{path} = {} there, {} in the spec",
                    show(x),
                    show(y)
                ));
            }
            _ => {}
        }
    }
}

/// Refuses a sweep whose existing run directories it would misreport or lose: a run made
/// with other settings than the spec gives it now (it would be skipped or resumed as if it
/// were the spec's), and a run with training progress but no checkpoint to resume from (it
/// would be started again, its files replaced). Threads and steps may differ: the sweep sets
/// its own threads, and extends runs to its steps.
pub fn check_existing(spec: &SweepSpec, runs: &[RunSpec]) -> Result<(), SweepError> {
    let mut problems = Vec::new();
    for run in runs {
        let config = run.dir.join("config.toml");
        if !config.is_file() {
            continue;
        }
        let theirs = read_config_file(&config).map_err(|e| input(e.to_string()))?;
        let mut ours = planned_config(run, spec).map_err(input)?;
        // A run records the look its machine picked for `auto`.
        if ours.env.quality == crate::render::RenderQuality::Auto {
            ours.env.quality = theirs.env.quality;
        }
        let norm = |mut c: TrainConfig| {
            c.threads = 0;
            c.steps = 0;
            c.env.gl = crate::render::GlChoice::Auto;
            c.to_toml()
        };
        let mut diff = Vec::new();
        differing_keys(&norm(theirs), &norm(ours), "", &mut diff);
        if !diff.is_empty() {
            problems.push(format!(
                "{} was made with other settings: {}",
                run.dir.display(),
                diff.join("; ")
            ));
        } else if status(run, spec.steps) == RunStatus::New
            && (run.dir.join("metrics.jsonl").is_file()
                || run.dir.join("checkpoints/best").is_dir())
        {
            problems.push(format!(
                "{} has trained but has no checkpoint to resume from (it stopped before its \
                 first checkpoint)",
                run.dir.display()
            ));
        }
    }
    if problems.is_empty() {
        return Ok(());
    }
    Err(input(format!(
        "the sweep would misreport or overwrite existing runs:\n  {}\nremove those run \
         directories to run them again with the spec's settings, or give the sweep another out",
        problems.join("\n  ")
    )))
}

/// Interrupts (SIGINT, SIGTERM, SIGHUP) seen by this process since the handler was installed.
static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// The outcome of installing the interrupt handler, once per process.
static HANDLER: OnceLock<Result<(), String>> = OnceLock::new();

fn install_handler() -> Result<(), SweepError> {
    HANDLER
        .get_or_init(|| {
            ctrlc::set_handler(|| {
                SIGNALS.fetch_add(1, Ordering::SeqCst);
            })
            .map_err(|e| e.to_string())
        })
        .clone()
        .map_err(|e| SweepError::Runtime(format!("cannot install the interrupt handler: {e}")))
}

/// libtorch threads per run when the spec does not say: the available cores shared among the
/// jobs, at least 1.
fn default_threads(jobs: usize) -> usize {
    let cores = std::thread::available_parallelism()
        .map(NonZeroUsize::get)
        .unwrap_or(1);
    (cores / jobs.max(1)).max(1)
}

/// A child `train` command: no stdin and its own process group (so that a terminal's Ctrl-C
/// reaches it only through the sweep). The runs share the cores through their thread counts
/// (the spec's, or [`default_threads`]), not through the OpenMP wait policy: a passive wait
/// halves a small network's speed when its run has the cores to itself (docs/benchmarks.md),
/// and the environment's own setting passes through.
fn child_command(exe: &Path, args: &[String]) -> Command {
    let mut c = Command::new(exe);
    c.args(args).stdin(Stdio::null()).process_group(0);
    c
}

/// Spawn, trying again for a moment while the executable is busy (just written).
fn spawn(cmd: &mut Command) -> std::io::Result<Child> {
    let mut tries = 0;
    loop {
        match cmd.spawn() {
            Err(e) if e.raw_os_error() == Some(libc::ETXTBSY) && tries < 20 => {
                tries += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
            other => return other,
        }
    }
}

/// Start a child with its stdout and stderr appended to `dir/sweep.log`.
fn spawn_logged(exe: &Path, args: &[String], dir: &Path) -> Result<Child, String> {
    fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let path = dir.join(LOG_FILE);
    let fail = |e: std::io::Error| format!("cannot write {}: {e}", path.display());
    let mut log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(fail)?;
    writeln!(log, "== sweep: {} {}", exe.display(), args.join(" ")).map_err(fail)?;
    let err = log.try_clone().map_err(fail)?;
    spawn(child_command(exe, args).stdout(log).stderr(err))
        .map_err(|e| format!("cannot start {}: {e}", exe.display()))
}

/// Send SIGINT to a child that has not been reaped yet.
fn interrupt(child: &Child) {
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: kill(2) takes no pointers; `pid` is our own child, not yet waited for, so
        // the id cannot have been reused by another process.
        unsafe {
            libc::kill(pid, libc::SIGINT);
        }
    }
}

fn describe(st: ExitStatus) -> String {
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        (None, None) => "ended abnormally".to_string(),
    }
}

/// `final_eval` and `wall_seconds` of a run's `summary.json`, where present.
fn read_summary(dir: &Path) -> (Option<f64>, Option<f64>) {
    let summary = fs::read(dir.join("summary.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok());
    let field = |k: &str| {
        summary
            .as_ref()
            .and_then(|s| s.get(k))
            .and_then(serde_json::Value::as_f64)
    };
    (field("final_eval"), field("wall_seconds"))
}

fn tag(pos: usize, n: usize, what: &str) -> String {
    format!("[{}/{n} {what}]", pos + 1)
}

/// Run a sweep on this machine, `jobs` runs at a time, each a child process `exe train ...`
/// with its output appended to `DIR/sweep.log`: complete runs are skipped, resumable ones
/// resumed, new ones started. Each run gets `spec.threads` libtorch threads, else the
/// available cores divided by `jobs` (at least 1). A failed run is reported and the others go
/// on. On Ctrl-C or SIGTERM, SIGINT is forwarded to the running children (each saves a
/// checkpoint and exits), no more runs start, and the report comes back marked interrupted.
pub fn run_local(
    spec: &SweepSpec,
    runs: &[RunSpec],
    jobs: usize,
    exe: &Path,
) -> Result<SweepReport, SweepError> {
    if jobs == 0 {
        return Err(input("--jobs must be at least 1"));
    }
    install_handler()?;
    run_pool(spec, runs, jobs, exe, &SIGNALS)
}

type Row = (String, String, Option<f64>, Option<f64>);

/// A running child of a local sweep.
struct Running {
    /// Position in the run list.
    pos: usize,
    child: Child,
    started: Instant,
    /// An interrupt was forwarded to it.
    signalled: bool,
}

/// [`run_local`] with the interrupt count to watch (a rise is an interrupt).
fn run_pool(
    spec: &SweepSpec,
    runs: &[RunSpec],
    jobs: usize,
    exe: &Path,
    signals: &AtomicUsize,
) -> Result<SweepReport, SweepError> {
    if jobs == 0 {
        return Err(input("--jobs must be at least 1"));
    }
    let threads = spec.threads.unwrap_or_else(|| default_threads(jobs));
    let n = runs.len();
    let mut rows: Vec<Option<Row>> = vec![None; n];
    let mut queue: VecDeque<usize> = (0..n).collect();
    let mut running: Vec<Running> = Vec::new();
    let (mut done, mut failed) = (0usize, 0usize);
    let mut seen = signals.load(Ordering::SeqCst);
    let mut interrupted = false;
    let mut last_totals = Instant::now();
    loop {
        let now = signals.load(Ordering::SeqCst);
        if now != seen {
            seen = now;
            if interrupted {
                eprintln!(
                    "sweep: interrupted again: stopping {} run(s) without saving",
                    running.len()
                );
            } else {
                eprintln!(
                    "sweep: interrupted: starting no more runs; waiting for {} running run(s) \
                     to save a checkpoint (interrupt again to stop them without saving)",
                    running.len()
                );
            }
            interrupted = true;
            for r in &mut running {
                interrupt(&r.child);
                r.signalled = true;
            }
        }
        while !interrupted && running.len() < jobs {
            let Some(pos) = queue.pop_front() else {
                break;
            };
            let run = &runs[pos];
            let st = status(run, spec.steps);
            if st == RunStatus::Complete {
                eprintln!("{} {}: complete", tag(pos, n, "skip"), run.name);
                let (eval, wall) = read_summary(&run.dir);
                rows[pos] = Some((run.name.clone(), "skipped".into(), eval, wall));
                done += 1;
                continue;
            }
            let (args, what) = if st == RunStatus::Resumable {
                (resume_args(run, spec), "resuming")
            } else {
                (train_args(run, spec, threads), "running")
            };
            match spawn_logged(exe, &args, &run.dir) {
                Ok(child) => {
                    eprintln!("{} {} (pid {})", tag(pos, n, what), run.name, child.id());
                    running.push(Running {
                        pos,
                        child,
                        started: Instant::now(),
                        signalled: false,
                    });
                }
                Err(e) => {
                    eprintln!("{} {}: {e}", tag(pos, n, "FAILED"), run.name);
                    rows[pos] = Some((run.name.clone(), format!("failed: {e}"), None, None));
                    failed += 1;
                }
            }
        }
        let mut i = 0;
        while i < running.len() {
            let exited = match running[i].child.try_wait() {
                Ok(None) => {
                    i += 1;
                    continue;
                }
                Ok(Some(st)) => Ok(st),
                Err(e) => {
                    let _ = running[i].child.kill();
                    let _ = running[i].child.wait();
                    Err(e)
                }
            };
            let r = running.remove(i);
            let run = &runs[r.pos];
            let secs = r.started.elapsed().as_secs_f64();
            let finished = run.dir.join("summary.json").is_file();
            let row = match exited {
                Ok(st) if st.success() && (finished || !r.signalled) => {
                    eprintln!("{} {} in {secs:.0} s", tag(r.pos, n, "done"), run.name);
                    done += 1;
                    let (eval, wall) = read_summary(&run.dir);
                    (run.name.clone(), "done".into(), eval, wall.or(Some(secs)))
                }
                Ok(st) if r.signalled => {
                    let (how, label) = if st.success() {
                        ("checkpoint saved".to_string(), "interrupted".to_string())
                    } else {
                        (describe(st), format!("interrupted ({})", describe(st)))
                    };
                    eprintln!(
                        "{} {} after {secs:.0} s ({how})",
                        tag(r.pos, n, "interrupted"),
                        run.name
                    );
                    (run.name.clone(), label, None, Some(secs))
                }
                Ok(st) => {
                    eprintln!(
                        "{} {}: {}, see {}",
                        tag(r.pos, n, "FAILED"),
                        run.name,
                        describe(st),
                        run.dir.join(LOG_FILE).display()
                    );
                    failed += 1;
                    (
                        run.name.clone(),
                        format!("failed: {}", describe(st)),
                        None,
                        Some(secs),
                    )
                }
                Err(e) => {
                    eprintln!("{} {}: cannot wait: {e}", tag(r.pos, n, "FAILED"), run.name);
                    failed += 1;
                    (
                        run.name.clone(),
                        format!("failed: cannot wait: {e}"),
                        None,
                        Some(secs),
                    )
                }
            };
            rows[r.pos] = Some(row);
        }
        if running.is_empty() && (interrupted || queue.is_empty()) {
            break;
        }
        if last_totals.elapsed() >= TOTALS_EVERY {
            eprintln!(
                "sweep: {done} done, {} running, {} waiting, {failed} failed",
                running.len(),
                queue.len()
            );
            last_totals = Instant::now();
        }
        std::thread::sleep(POLL);
    }
    eprintln!(
        "sweep: {done} done, 0 running, {} waiting, {failed} failed",
        queue.len()
    );
    let rows = rows
        .into_iter()
        .zip(runs)
        .map(|(row, run)| {
            row.unwrap_or_else(|| (run.name.clone(), "not started".into(), None, None))
        })
        .collect();
    Ok(SweepReport {
        rows,
        interrupted,
        failed,
    })
}

/// A bash script for `sbatch`: a job array of one task per run, each running
/// `exe sweep SPEC --index $SLURM_ARRAY_TASK_ID --threads C` (C = `cpus_per_task`). Tasks are
/// requeueable, get SIGTERM two minutes before the time limit (the run saves a checkpoint),
/// and append their output to `OUT/slurm-JOB_TASK.out` (a requeued task's attempts follow each
/// other there; the folder must exist before the job
/// starts). The spec path is made absolute (symlinks resolved when it exists); `exe` is used
/// as given.
pub fn slurm_script(
    spec_path: &Path,
    spec: &SweepSpec,
    runs: &[RunSpec],
    opts: &SlurmOptions,
    exe: &Path,
) -> String {
    let spec_abs = spec_path
        .canonicalize()
        .or_else(|_| std::path::absolute(spec_path))
        .unwrap_or_else(|_| spec_path.to_path_buf());
    let out = std::path::absolute(&spec.out).unwrap_or_else(|_| spec.out.clone());
    let last = runs.len().saturating_sub(1);
    let cpus = opts.cpus_per_task.max(1);
    let mut s = String::from("#!/bin/bash\n#SBATCH --job-name=ddpg-sweep\n");
    s.push_str(&format!("#SBATCH --array=0-{last}\n"));
    s.push_str(&format!("#SBATCH --cpus-per-task={cpus}\n"));
    if let Some(p) = &opts.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(t) = &opts.time {
        s.push_str(&format!("#SBATCH --time={t}\n"));
    }
    if let Some(g) = &opts.gres {
        s.push_str(&format!("#SBATCH --gres={g}\n"));
    }
    s.push_str("#SBATCH --requeue\n");
    s.push_str("#SBATCH --open-mode=append\n");
    s.push_str(&format!(
        "#SBATCH --output={}/slurm-%A_%a.out\n",
        out.display()
    ));
    s.push_str("#SBATCH --signal=B:TERM@120\n\n");
    s.push_str(&format!(
        "# {} runs of {} into {}, one per array task.\n",
        runs.len(),
        spec_abs.display(),
        out.display()
    ));
    s.push_str(
        "# SIGTERM two minutes before the time limit makes the run save a checkpoint and exit;\n\
         # a requeued or resubmitted task resumes it, and a complete run is skipped.\n",
    );
    s.push_str(&format!(
        "exec {} sweep {} --index $SLURM_ARRAY_TASK_ID --threads {cpus}\n",
        sh_quote(&exe.display().to_string()),
        sh_quote(&spec_abs.display().to_string())
    ));
    s
}

/// A word for the shell: as is when it holds only safe characters, else single-quoted.
fn sh_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// Run one run of the sweep, the one of `index`, in the foreground (a Slurm array task): skip
/// it when complete, resume it when it has a checkpoint, else train it. This process becomes
/// the `train` process (`exec`), so that a signal meant for the task reaches the run once: Slurm
/// signals every process of a job on `scancel`, preemption or requeue, and a run that got the
/// signal twice (directly and forwarded) would take the second as "exit without saving".
/// The run's SIGTERM handling then saves a checkpoint and exits. Threads: `spec.threads` (a
/// command-line `--threads` is applied by setting it), else the available cores. Returns only
/// when the run is complete already, or as an error when `exec` fails.
pub fn run_index(
    spec: &SweepSpec,
    runs: &[RunSpec],
    index: usize,
    exe: &Path,
) -> Result<(), SweepError> {
    let run = runs.iter().find(|r| r.index == index).ok_or_else(|| {
        input(format!(
            "--index {index} is out of range: the sweep has {} runs (indices 0 to {})",
            runs.len(),
            runs.len().saturating_sub(1)
        ))
    })?;
    let threads = spec.threads.unwrap_or_else(|| default_threads(1));
    let (args, what) = match status(run, spec.steps) {
        RunStatus::Complete => {
            eprintln!("skip {}: complete", run.name);
            return Ok(());
        }
        RunStatus::Resumable => (resume_args(run, spec), "resuming"),
        RunStatus::New => (train_args(run, spec, threads), "starting"),
    };
    eprintln!(
        "sweep: run {index} {}: {what} (pid {})",
        run.name,
        std::process::id()
    );
    let e = Command::new(exe).args(&args).exec();
    Err(SweepError::Runtime(format!(
        "cannot start {}: {e}",
        exe.display()
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = "tasks = [\"cartpole_swingup\"]\nseeds = [1]\nout = \"runs\"\n";

    fn spec_of(text: &str) -> SweepSpec {
        parse_spec(text, Path::new("/sweeps")).expect("the spec parses")
    }

    fn input_error(text: &str) -> String {
        match parse_spec(text, Path::new("/sweeps")).and_then(|s| expand(&s)) {
            Err(SweepError::Input(m)) => m,
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    fn script(dir: &Path, name: &str, body: &str) -> PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let p = dir.join(name);
        fs::write(&p, format!("#!/bin/sh\n{body}")).unwrap();
        fs::set_permissions(&p, fs::Permissions::from_mode(0o755)).unwrap();
        p
    }

    #[test]
    fn expansion_order_names_and_indices_are_stable() {
        let spec = spec_of(
            r#"
tasks = ["cartpole_swingup", "cartpole_balance"]
seeds = [1, 2]
obs = ["pixels", "state"]
out = "runs/sweep"
[axes]
"agent.batch_size" = [64, 256]
"#,
        );
        assert_eq!(spec.out, PathBuf::from("/sweeps/runs/sweep"));
        assert_eq!(spec.preset, Preset::Default);
        let runs = expand(&spec).unwrap();
        assert_eq!(runs.len(), 16);
        let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names[..4],
            [
                "cartpole_swingup_pixels_default_batch_size64_seed1",
                "cartpole_swingup_pixels_default_batch_size64_seed2",
                "cartpole_swingup_pixels_default_batch_size256_seed1",
                "cartpole_swingup_pixels_default_batch_size256_seed2",
            ]
        );
        let mut expected = Vec::new();
        for task in ["cartpole_swingup", "cartpole_balance"] {
            for obs in ["pixels", "state"] {
                for b in [64, 256] {
                    for seed in [1, 2] {
                        expected.push(format!("{task}_{obs}_default_batch_size{b}_seed{seed}"));
                    }
                }
            }
        }
        assert_eq!(names, expected);
        for (i, r) in runs.iter().enumerate() {
            assert_eq!(r.index, i);
            assert_eq!(r.dir, spec.out.join(&r.name));
        }
        assert_eq!(runs[4].obs, ObsMode::State);
        assert_eq!(
            (runs[15].task.as_str(), runs[15].obs, runs[15].seed),
            ("cartpole_balance", ObsMode::State, 2)
        );
        assert_eq!(runs[2].sets, ["agent.batch_size=256"]);
        assert_eq!(expand(&spec).unwrap(), runs);
    }

    #[test]
    fn names_carry_every_axis_sorted_by_key_and_array_values() {
        let spec = spec_of(
            r#"
tasks = ["cartpole_swingup"]
seeds = [3]
out = "/abs/out"
set = { "agent.n_step" = 3 }
[axes]
updates_per_step = [1, 2]
"agent.hidden" = [[1024, 1024], [512, 512]]
"#,
        );
        assert_eq!(spec.out, PathBuf::from("/abs/out"));
        assert_eq!(spec.set, ["agent.n_step=3"]);
        let runs = expand(&spec).unwrap();
        let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "cartpole_swingup_pixels_default_hidden1024x1024_updates_per_step1_seed3",
                "cartpole_swingup_pixels_default_hidden1024x1024_updates_per_step2_seed3",
                "cartpole_swingup_pixels_default_hidden512x512_updates_per_step1_seed3",
                "cartpole_swingup_pixels_default_hidden512x512_updates_per_step2_seed3",
            ]
        );
        let sets = &runs[2].sets;
        assert_eq!(sets.len(), 3);
        assert_eq!(sets[0], "agent.n_step=3");
        assert!(sets[1].starts_with("agent.hidden=["), "{sets:?}");
        assert_eq!(sets[2], "updates_per_step=1");
        let cfg = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::Pixels)
            .with_sets(sets)
            .unwrap();
        assert_eq!(cfg.agent.hidden, [512, 512]);
        assert_eq!((cfg.agent.n_step, cfg.updates_per_step), (3, 1));
    }

    #[test]
    fn nested_axis_tables_mean_dotted_keys_and_names_are_sanitised() {
        let dotted = spec_of(&format!("{BASE}[axes]\n\"agent.batch_size\" = [64]\n"));
        let nested = spec_of(&format!("{BASE}[axes.agent]\nbatch_size = [64]\n"));
        assert_eq!(dotted, nested);
        let runs = expand(&spec_of(&format!("{BASE}[axes]\ndevice = [\"cuda:0\"]\n"))).unwrap();
        assert_eq!(
            runs[0].name,
            "cartpole_swingup_pixels_default_devicecuda-0_seed1"
        );
        assert_eq!(runs[0].sets, ["device=cuda:0"]);
    }

    #[test]
    fn duplicate_names_are_an_error() {
        let e = input_error(&format!(
            "{BASE}[axes]\ndevice = [\"cuda:0\", \"cuda;0\"]\n"
        ));
        assert!(e.contains("cuda-0") && e.contains("both"), "{e}");
    }

    #[test]
    fn bad_specs_are_input_errors_naming_the_key() {
        let no_seeds = "tasks = [\"cartpole_swingup\"]\nout = \"runs\"\n";
        let cases = [
            (format!("{BASE}seed = 3\n"), "seed"),
            (format!("{no_seeds}seeds = \"1\"\n"), "seeds"),
            (format!("{no_seeds}seeds = [1.5]\n"), "seeds"),
            (format!("{no_seeds}seeds = []\n"), "seeds"),
            (format!("{no_seeds}seeds = [1, 1]\n"), "seeds"),
            (no_seeds.to_string(), "seeds"),
            (
                format!("{BASE}[axes]\n\"agent.batch_size\" = []\n"),
                "agent.batch_size",
            ),
            (
                format!("{BASE}[axes]\n\"agent.batch_size\" = 64\n"),
                "agent.batch_size",
            ),
            (
                format!("{BASE}[axes]\n\"agent.batchsize\" = [64]\n"),
                "agent.batchsize",
            ),
            (
                format!("{BASE}[axes]\n\"agent.batch_size\" = [\"x\"]\n"),
                "agent.batch_size",
            ),
            (
                format!("{BASE}set = {{ \"agent.tau\" = \"x\" }}\n"),
                "agent.tau",
            ),
            (format!("{BASE}set = {{ seed = 2 }}\n"), "seed"),
            (format!("{BASE}obs = [\"depth\"]\n"), "obs"),
            (format!("{BASE}preset = \"fast\"\n"), "preset"),
            (format!("{BASE}steps = 0\n"), "steps"),
            (format!("{BASE}threads = \"1\"\n"), "threads"),
            (
                "tasks = [\"humanoid_fly\"]\nseeds = [1]\nout = \"runs\"\n".to_string(),
                "tasks",
            ),
            (
                "tasks = [\"cartpole_swingup\"]\nseeds = [1]\n".to_string(),
                "out",
            ),
        ];
        for (text, key) in cases {
            let e = input_error(&text);
            assert!(e.contains(key), "{key} not in '{e}' for:\n{text}");
        }
        assert!(input_error("tasks = [").contains("TOML"));
        assert!(
            input_error("tasks = [\"humanoid_fly\"]\nseeds = [1]\nout = \"r\"\n")
                .contains("humanoid_fly")
        );
    }

    #[test]
    fn train_and_resume_arguments_are_exact() {
        let spec = spec_of(
            r#"
tasks = ["cartpole_swingup"]
seeds = [7]
obs = ["state"]
preset = "paper"
steps = 5000
out = "/tmp/sw"
set = { "agent.n_step" = 3 }
[axes]
"agent.batch_size" = [64]
"#,
        );
        let runs = expand(&spec).unwrap();
        let dir = "/tmp/sw/cartpole_swingup_state_paper_batch_size64_seed7";
        assert_eq!(runs[0].dir, PathBuf::from(dir));
        assert_eq!(
            train_args(&runs[0], &spec, 2),
            [
                "train",
                "cartpole_swingup",
                "--obs",
                "state",
                "--preset",
                "paper",
                "--seed",
                "7",
                "--steps",
                "5000",
                "--out",
                dir,
                "--set",
                "threads=2",
                "--set",
                "agent.n_step=3",
                "--set",
                "agent.batch_size=64",
                "--force",
                "--quiet",
            ]
        );
        assert_eq!(
            resume_args(&runs[0], &spec),
            ["train", "--resume", dir, "--steps", "5000", "--quiet"]
        );
        let no_steps = SweepSpec {
            steps: None,
            ..spec.clone()
        };
        assert!(!train_args(&runs[0], &no_steps, 1).contains(&"--steps".to_string()));
        assert_eq!(
            resume_args(&runs[0], &no_steps),
            ["train", "--resume", dir, "--quiet"]
        );
    }

    #[test]
    fn slurm_script_is_an_array_of_index_runs() {
        let tmp = tempfile::tempdir().unwrap();
        let spec_path = tmp.path().join("sweep.toml");
        let text = "tasks = [\"cartpole_swingup\"]\nseeds = [1, 2, 3]\nobs = [\"pixels\", \
                    \"state\"]\nout = \"runs\"\n";
        fs::write(&spec_path, text).unwrap();
        let spec = parse_spec(text, tmp.path()).unwrap();
        let runs = expand(&spec).unwrap();
        assert_eq!(runs.len(), 6);
        let opts = SlurmOptions {
            partition: Some("gpu".into()),
            time: Some("04:00:00".into()),
            cpus_per_task: 4,
            gres: None,
        };
        let s = slurm_script(
            &spec_path,
            &spec,
            &runs,
            &opts,
            Path::new("/opt/bin/ddpg-pixels"),
        );
        assert!(s.starts_with("#!/bin/bash\n"), "{s}");
        let abs = spec_path.canonicalize().unwrap();
        let exec = format!(
            "exec /opt/bin/ddpg-pixels sweep {} --index $SLURM_ARRAY_TASK_ID --threads 4",
            abs.display()
        );
        let output = format!("#SBATCH --output={}/slurm-%A_%a.out", spec.out.display());
        for line in [
            "#SBATCH --job-name=ddpg-sweep",
            "#SBATCH --array=0-5",
            "#SBATCH --cpus-per-task=4",
            "#SBATCH --partition=gpu",
            "#SBATCH --time=04:00:00",
            "#SBATCH --requeue",
            "#SBATCH --open-mode=append",
            "#SBATCH --signal=B:TERM@120",
            output.as_str(),
            exec.as_str(),
        ] {
            assert!(s.lines().any(|l| l == line), "'{line}' missing from\n{s}");
        }
        assert!(!s.contains("--gres"), "{s}");
        assert_eq!(sh_quote("/a b/it's"), "'/a b/it'\\''s'");
    }

    #[test]
    fn status_reads_the_run_directory() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunSpec {
            index: 0,
            name: "r".into(),
            dir: tmp.path().join("r"),
            task: "cartpole_swingup".into(),
            obs: ObsMode::Pixels,
            seed: 1,
            sets: Vec::new(),
        };
        assert_eq!(status(&run, None), RunStatus::New);
        fs::create_dir_all(&run.dir).unwrap();
        fs::write(run.dir.join(LOG_FILE), "log").unwrap();
        assert_eq!(status(&run, None), RunStatus::New);
        let old = run.dir.join("checkpoints").join(".latest.old");
        fs::create_dir_all(&old).unwrap();
        fs::write(old.join("trainer.json"), "{}").unwrap();
        assert_eq!(status(&run, None), RunStatus::Resumable);
        fs::remove_dir_all(old).unwrap();
        let latest = run.dir.join("checkpoints").join("latest");
        fs::create_dir_all(&latest).unwrap();
        fs::write(latest.join("agent.ckpt"), "").unwrap();
        assert_eq!(status(&run, None), RunStatus::New);
        fs::write(latest.join("trainer.json"), "{}").unwrap();
        assert_eq!(status(&run, None), RunStatus::Resumable);
        // Stopped at or past the spec's steps: nothing left to resume.
        fs::write(latest.join("trainer.json"), r#"{"step": 2376}"#).unwrap();
        assert_eq!(status(&run, Some(2000)), RunStatus::Complete);
        assert_eq!(status(&run, Some(2376)), RunStatus::Complete);
        assert_eq!(status(&run, Some(3000)), RunStatus::Resumable);
        assert_eq!(status(&run, None), RunStatus::Resumable);
        fs::write(run.dir.join("summary.json"), "{}").unwrap();
        assert_eq!(status(&run, None), RunStatus::Complete);
        // A finished run short of the spec's steps is resumed to them.
        fs::write(run.dir.join("summary.json"), r#"{"steps": 2000}"#).unwrap();
        assert_eq!(status(&run, Some(2000)), RunStatus::Complete);
        assert_eq!(status(&run, Some(1000)), RunStatus::Complete);
        assert_eq!(status(&run, Some(4000)), RunStatus::Resumable);
        // Finished at 2000, extended by hand to 4000 and stopped at 3000: without the spec's
        // steps the run's own total counts.
        fs::write(
            latest.join("trainer.json"),
            r#"{"step": 3000, "steps": 4000}"#,
        )
        .unwrap();
        assert_eq!(status(&run, None), RunStatus::Resumable);
        assert_eq!(status(&run, Some(2000)), RunStatus::Complete);
        assert_eq!(status(&run, Some(5000)), RunStatus::Resumable);
        // Its checkpoint at the new total, the summary not yet rewritten: nothing to resume.
        fs::write(
            latest.join("trainer.json"),
            r#"{"step": 4000, "steps": 4000}"#,
        )
        .unwrap();
        assert_eq!(status(&run, None), RunStatus::Complete);
        fs::write(run.dir.join("summary.json"), r#"{"steps": 4000}"#).unwrap();
        assert_eq!(status(&run, None), RunStatus::Complete);
        assert_eq!(status(&run, Some(5000)), RunStatus::Resumable);
    }

    /// Existing run directories that the spec does not describe (other settings), or that
    /// trained without leaving a checkpoint, stop the sweep with a list of them; a run that
    /// differs only in threads or steps, or that never started, does not.
    #[test]
    fn existing_runs_must_be_the_specs() {
        let tmp = tempfile::tempdir().unwrap();
        let spec = parse_spec(
            "tasks = [\"cartpole_swingup\"]\nseeds = [1, 2]\nobs = [\"state\"]\nsteps = 4000\n\
             out = \"runs\"\n[set]\n\"agent.batch_size\" = 64\n",
            tmp.path(),
        )
        .unwrap();
        let runs = expand(&spec).unwrap();
        check_existing(&spec, &runs).unwrap();
        let write = |run: &RunSpec, cfg: &TrainConfig| {
            fs::create_dir_all(&run.dir).unwrap();
            fs::write(run.dir.join("config.toml"), toml::to_string(cfg).unwrap()).unwrap();
        };
        let mut same = planned_config(&runs[0], &spec).unwrap();
        same.threads = 1;
        same.steps = 1000;
        // The look the spec's `auto` picked, as a run records it.
        same.env.quality = crate::render::RenderQuality::Cheap;
        write(&runs[0], &same);
        check_existing(&spec, &runs).unwrap();
        // A spec that names another look does not describe that run.
        let dmc = parse_spec(
            "tasks = [\"cartpole_swingup\"]\nseeds = [1, 2]\nobs = [\"state\"]\nsteps = 4000\n\
             out = \"runs\"\n[set]\n\"agent.batch_size\" = 64\n\"env.quality\" = \"dmc\"\n",
            tmp.path(),
        )
        .unwrap();
        let e = check_existing(&dmc, &expand(&dmc).unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("env.quality = \"cheap\" there, \"dmc\" in the spec"),
            "{e}"
        );
        let mut other = planned_config(&runs[1], &spec).unwrap();
        other.agent.batch_size = 256;
        write(&runs[1], &other);
        let e = check_existing(&spec, &runs).unwrap_err().to_string();
        assert!(
            e.contains(
                "was made with other settings: agent.batch_size = 256 there, 64 in the spec"
            ),
            "{e}"
        );
        write(&runs[1], &planned_config(&runs[1], &spec).unwrap());
        fs::write(runs[1].dir.join("metrics.jsonl"), "{}\n").unwrap();
        let e = check_existing(&spec, &runs).unwrap_err().to_string();
        assert!(e.contains("has trained but has no checkpoint"), "{e}");
        assert!(!e.contains(&runs[0].name), "{e}");
    }

    #[test]
    fn slurm_time_limits_are_checked() {
        for ok in ["30", "30:00", "04:00:00", "2-00", "2-04:00", "1-04:00:00"] {
            assert!(slurm_time_ok(ok), "{ok}");
        }
        for bad in [
            "", "garbage", "4h", "1:2:3:4", "1-", "-1", "1-2-3", "04:00:", "1 2",
        ] {
            assert!(!slurm_time_ok(bad), "{bad}");
        }
    }

    #[test]
    fn local_runs_skip_resume_start_and_survive_interrupts() {
        let tmp = tempfile::tempdir().unwrap();
        // Both scripts are written before either runs.
        let fake = script(
            tmp.path(),
            "fake-train.sh",
            "echo \"args: $*\"\necho \"omp=$OMP_WAIT_POLICY\"\n\
             case \"$*\" in *_seed2*) exit 3 ;; esac\nexit 0\n",
        );
        let trapping = script(
            tmp.path(),
            "trapping-train.sh",
            "trap 'echo saved; exit 0' INT\necho ready\ni=0\n\
             while [ $i -lt 200 ]; do sleep 0.1; i=$((i+1)); done\nexit 5\n",
        );

        let spec = parse_spec(
            "tasks = [\"cartpole_swingup\"]\nseeds = [1, 2, 3]\nobs = [\"state\"]\n\
             out = \"runs\"\nsteps = 10\nthreads = 1\n",
            tmp.path(),
        )
        .unwrap();
        let runs = expand(&spec).unwrap();
        fs::create_dir_all(&runs[0].dir).unwrap();
        fs::write(
            runs[0].dir.join("summary.json"),
            r#"{"final_eval": 512.5, "wall_seconds": 80.0}"#,
        )
        .unwrap();
        let latest = runs[2].dir.join("checkpoints").join("latest");
        fs::create_dir_all(&latest).unwrap();
        fs::write(latest.join("trainer.json"), "{}").unwrap();
        let signals = AtomicUsize::new(0);
        let report = run_pool(&spec, &runs, 2, &fake, &signals).unwrap();
        assert!(!report.interrupted);
        assert_eq!(report.failed, 1);
        assert_eq!(
            report.rows[0],
            (
                runs[0].name.clone(),
                "skipped".to_string(),
                Some(512.5),
                Some(80.0)
            )
        );
        assert_eq!(report.rows[1].1, "failed: exit 3");
        assert_eq!(report.rows[2].1, "done");
        assert!(report.table().contains("| skipped | 512.5 | 80 |"));
        assert!(!runs[0].dir.join(LOG_FILE).exists());
        let log1 = fs::read_to_string(runs[1].dir.join(LOG_FILE)).unwrap();
        assert!(
            log1.contains("--seed 2") && log1.contains("--set threads=1"),
            "{log1}"
        );
        let log2 = fs::read_to_string(runs[2].dir.join(LOG_FILE)).unwrap();
        assert!(
            log2.contains("args: train --resume") && log2.contains("--steps 10"),
            "{log2}"
        );
        let omp = std::env::var("OMP_WAIT_POLICY").unwrap_or_default();
        assert!(log2.contains(&format!("omp={omp}\n")), "{log2}");

        let spec = parse_spec(
            "tasks = [\"cartpole_balance\"]\nseeds = [1, 2]\nobs = [\"state\"]\n\
             out = \"interrupted\"\nthreads = 1\n",
            tmp.path(),
        )
        .unwrap();
        let runs = expand(&spec).unwrap();
        let log = runs[0].dir.join(LOG_FILE);
        let signals = AtomicUsize::new(0);
        let report = std::thread::scope(|s| {
            s.spawn(|| {
                let t = Instant::now();
                while t.elapsed() < Duration::from_secs(20)
                    && !fs::read_to_string(&log).is_ok_and(|l| l.lines().any(|x| x == "ready"))
                {
                    std::thread::sleep(Duration::from_millis(20));
                }
                signals.fetch_add(1, Ordering::SeqCst);
            });
            run_pool(&spec, &runs, 1, &trapping, &signals)
        })
        .unwrap();
        assert!(report.interrupted);
        assert_eq!(report.failed, 0);
        assert!(
            report.rows[0].1.starts_with("interrupted"),
            "{:?}",
            report.rows
        );
        assert_eq!(report.rows[1].1, "not started");
    }
}
