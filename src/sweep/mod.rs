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

mod grid;
mod pool;
mod slurm;
mod spec;
mod status;
#[cfg(test)]
mod tests;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

pub use grid::{RunSpec, expand, train_args};
pub use pool::{SweepReport, run_index, run_local};
pub use slurm::{SlurmOptions, slurm_script};
pub use spec::{SweepSpec, parse_spec};
pub use status::{RunProgress, RunStatus, check_existing, progress, status};

use crate::train::config::MAX_THREADS;
use grid::resume_args;
use pool::{LOG_FILE, default_threads, describe};
use slurm::{sh_quote, slurm_time_ok};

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

fn input(msg: impl Into<String>) -> SweepError {
    SweepError::Input(msg.into())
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
    /// Print each run's index, status (complete, resumable, new, or training while a process
    /// trains it), name, the env steps it reached and its latest evaluation, and exit.
    #[arg(long, conflicts_with = "slurm")]
    pub list: bool,
    /// Print the exact `ddpg-pixels` command of each run (`train ...`, `train --resume ...` for a
    /// stopped one, a comment for a complete one or one a process trains now), and exit.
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
        let width = runs.iter().map(|r| r.name.len()).max().unwrap_or(0);
        for r in &runs {
            let p = progress(r, spec.steps);
            let line = format!(
                "{:>4}  {:<9}  {:<width$}  {}",
                r.index,
                p.word(),
                r.name,
                p.describe()
            );
            println!("{}", line.trim_end());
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
                _ if crate::train::rundir::in_use(&r.dir) => {
                    println!(
                        "# {} {}: another process is training it, skipped",
                        r.index, r.name
                    );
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
