//! Running a sweep's runs here: child `train` processes a few at a time, interrupts forwarded
//! to them, and one run in the foreground for a Slurm array task.

use std::collections::VecDeque;
use std::fs::{self, OpenOptions};
use std::io::Write as _;
use std::num::NonZeroUsize;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use super::*;
use crate::train::RunDir;

/// The file in each run directory that takes a local sweep's child output.
pub(super) const LOG_FILE: &str = "sweep.log";

/// How often running children are polled.
pub(super) const POLL: Duration = Duration::from_millis(200);

/// How often a local sweep prints its totals.
pub(super) const TOTALS_EVERY: Duration = Duration::from_secs(30);

/// What a local sweep did.
#[derive(Debug, Clone, Default)]
pub struct SweepReport {
    /// Per run, in order: name; status (`done`, `skipped`, `skipped: training in another
    /// process`, `failed: ...`, `interrupted`, or `not started` after an interrupt); the final
    /// evaluation return (`final_eval` of its `summary.json`); wall-clock seconds (the
    /// summary's `wall_seconds`, else as measured here).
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

/// Interrupts (SIGINT, SIGTERM, SIGHUP) seen by this process since the handler was installed.
pub(super) static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// The outcome of installing the interrupt handler, once per process.
pub(super) static HANDLER: OnceLock<Result<(), String>> = OnceLock::new();

pub(super) fn install_handler() -> Result<(), SweepError> {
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
pub(super) fn default_threads(jobs: usize) -> usize {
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
///
/// The child starts with SIGINT at its default action: a sweep started in the background of a
/// non-interactive shell inherits SIGINT ignored, and a child that inherited that too (a shell
/// script cannot even trap a signal ignored on entry) would not stop when the sweep forwards
/// an interrupt.
pub(super) fn child_command(exe: &Path, args: &[String]) -> Command {
    let mut c = Command::new(exe);
    c.args(args).stdin(Stdio::null()).process_group(0);
    // SAFETY: the closure runs in the forked child before exec and calls only signal(2), which
    // is async-signal-safe, on a signal number and a disposition constant.
    unsafe {
        c.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    c
}

/// Spawn, trying again for a moment while the executable is busy (just written).
pub(super) fn spawn(cmd: &mut Command) -> std::io::Result<Child> {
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
pub(super) fn spawn_logged(exe: &Path, args: &[String], dir: &Path) -> Result<Child, String> {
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
pub(super) fn interrupt(child: &Child) {
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: kill(2) takes no pointers; `pid` is our own child, not yet waited for, so
        // the id cannot have been reused by another process.
        unsafe {
            libc::kill(pid, libc::SIGINT);
        }
    }
}

pub(super) fn describe(st: ExitStatus) -> String {
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        (None, None) => "ended abnormally".to_string(),
    }
}

/// `final_eval` and `wall_seconds` of a run's `summary.json`, where present.
pub(super) fn read_summary(dir: &Path) -> (Option<f64>, Option<f64>) {
    RunDir::unlocked(dir).finished_eval_and_wall()
}

pub(super) fn tag(pos: usize, n: usize, what: &str) -> String {
    format!("[{}/{n} {what}]", pos + 1)
}

/// Run a sweep on this machine, `jobs` runs at a time, each a child process `exe train ...`
/// with its output appended to `DIR/sweep.log`: complete runs are skipped, and so are runs
/// another process is training now (their run directory is locked); resumable ones are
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

pub(super) type Row = (String, String, Option<f64>, Option<f64>);

/// A running child of a local sweep.
pub(super) struct Running {
    /// Position in the run list.
    pos: usize,
    child: Child,
    started: Instant,
    /// An interrupt was forwarded to it.
    signalled: bool,
}

/// [`run_local`] with the interrupt count to watch (a rise is an interrupt).
pub(super) fn run_pool(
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
            if crate::train::rundir::in_use(&run.dir) {
                eprintln!(
                    "{} {}: another process is training it",
                    tag(pos, n, "skip"),
                    run.name
                );
                rows[pos] = Some((
                    run.name.clone(),
                    "skipped: training in another process".into(),
                    None,
                    None,
                ));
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
            let finished = RunDir::unlocked(&run.dir).finished();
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
