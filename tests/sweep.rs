//! `ddpg-pixels sweep` as a user runs it: a grid of small state runs two at a time, a run
//! killed mid-way and resumed by rerunning the sweep, a run that fails while the others finish,
//! and the listing, dry run and Slurm script.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{bin, run, text};

/// A spec of small state runs (`steps` env steps each, a 32-32 agent: the sweep is what these
/// tests check) with `axes` (TOML lines of `[axes]`).
fn write_spec(dir: &Path, steps: u64, seeds: &str, axes: &str) -> String {
    let spec = format!(
        r#"tasks = ["cartpole_balance"]
seeds = {seeds}
obs = ["state"]
steps = {steps}
out = "runs"
threads = 1
set = {{ "agent.hidden" = [32, 32], "agent.warmup_steps" = 300, "agent.batch_size" = 32, "eval_every" = 1000, "eval_episodes" = 1, "video_every" = 0, "checkpoint_every" = 500 }}

[axes]
{axes}
"#
    );
    let path = dir.join("sweep.toml");
    std::fs::write(&path, spec).unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn local_sweep_runs_skips_and_lists() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), 1000, "[1, 2]", r#""agent.tau" = [0.01, 0.05]"#);
    let o = run(&["sweep", &spec, "--list"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let list = String::from_utf8_lossy(&o.stdout).to_string();
    let names: Vec<&str> = list
        .lines()
        .map(|l| l.split_whitespace().last().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "cartpole_balance_state_default_tau0.01_seed1",
            "cartpole_balance_state_default_tau0.01_seed2",
            "cartpole_balance_state_default_tau0.05_seed1",
            "cartpole_balance_state_default_tau0.05_seed2",
        ]
    );
    assert!(list.lines().all(|l| l.contains(" new ")), "{list}");
    // The dry run prints the exact train command of each run.
    let o = run(&["sweep", &spec, "--dry-run"]);
    let dry = String::from_utf8_lossy(&o.stdout).to_string();
    assert_eq!(dry.lines().count(), 4, "{dry}");
    assert!(
        dry.lines().next().unwrap().contains(
            "train cartpole_balance --obs state --preset default --seed 1 --steps 1000 --out"
        ),
        "{dry}"
    );
    assert!(dry.contains("--set agent.tau=0.05"), "{dry}");

    let o = run(&["sweep", &spec, "--jobs", "2"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    for n in &names {
        let d = tmp.path().join("runs").join(n);
        assert!(
            d.join("summary.json").is_file(),
            "{n} incomplete:\n{}",
            text(&o)
        );
        let cfg = std::fs::read_to_string(d.join("config.toml")).unwrap();
        assert!(cfg.contains("threads = 1"), "{cfg}");
    }
    let table = std::fs::read_to_string(tmp.path().join("runs/sweep.md")).unwrap();
    assert_eq!(table.matches("| done |").count(), 4, "{table}");
    // Rerun: everything is complete and skipped.
    let o = run(&["sweep", &spec, "--jobs", "2"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert_eq!(text(&o).matches("complete").count(), 4, "{}", text(&o));
    // The listing says how far each run got and its last evaluation.
    let o = run(&["sweep", &spec, "--list"]);
    let list = String::from_utf8_lossy(&o.stdout).to_string();
    assert_eq!(list.lines().count(), 4, "{list}");
    for (line, name) in list.lines().zip(&names) {
        let words: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(words[1..4], ["complete", name, "1000"], "{list}");
        assert!(line.contains(" 1000 of 1000 env steps, eval "), "{list}");
        assert!(line.ends_with(" at 1000"), "{list}");
    }
}

#[test]
fn a_killed_run_resumes_and_a_failed_run_does_not_stop_the_others() {
    let tmp = tempfile::tempdir().unwrap();
    // The second axis value asks for a replay far larger than any machine: that run fails
    // when it starts (exit 2), the first runs to the end.
    let spec = write_spec(
        tmp.path(),
        3000,
        "[1]",
        r#""agent.replay_capacity" = [100000, 100000000000000]"#,
    );
    let runs = tmp.path().join("runs");
    let good = runs.join("cartpole_balance_state_default_replay_capacity100000_seed1");
    let sweep = bin()
        .args(["sweep", &spec, "--jobs", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Kill the good run's train process once it has saved a checkpoint.
    let t0 = Instant::now();
    while !good.join("checkpoints/latest/trainer.json").is_file() {
        assert!(t0.elapsed() < Duration::from_secs(600), "no checkpoint");
        std::thread::sleep(Duration::from_millis(50));
    }
    let pids = Command::new("pgrep")
        .args(["-f", good.to_str().unwrap()])
        .output()
        .unwrap();
    let pids = String::from_utf8_lossy(&pids.stdout).to_string();
    let mut killed = 0;
    for pid in pids.split_whitespace() {
        if pid.parse::<u32>().unwrap() != sweep.id() {
            let _ = Command::new("kill").args(["-9", pid]).status();
            killed += 1;
        }
    }
    assert!(killed >= 1, "no train process found");
    let o = sweep.wait_with_output().unwrap();
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("FAILED"), "{t}");
    assert!(
        !good.join("summary.json").is_file(),
        "the killed run completed:\n{t}"
    );

    // Rerun: the killed run resumes from its checkpoint and completes; the failing one fails
    // again, and is reported.
    let o = run(&["sweep", &spec, "--jobs", "2"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("resuming"), "{t}");
    assert!(
        good.join("summary.json").is_file(),
        "not resumed to the end:\n{t}"
    );
    let log = std::fs::read_to_string(good.join("sweep.log")).unwrap();
    assert!(log.contains("from env step"), "{log}");
    let table = std::fs::read_to_string(runs.join("sweep.md")).unwrap();
    assert!(
        table.contains("| done |") && table.contains("failed"),
        "{table}"
    );
}

#[test]
fn bad_specs_exit_2_and_slurm_script_is_an_array() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), 1000, "[1, 2, 3]", r#""agent.batchsize" = [1]"#);
    let o = run(&["sweep", &spec, "--list"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("batchsize"), "{}", text(&o));
    assert!(!text(&o).contains("panicked"));
    let spec = write_spec(tmp.path(), 1000, "[]", r#""agent.tau" = [0.01]"#);
    let o = run(&["sweep", &spec, "--list"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("seeds"), "{}", text(&o));
    // Settings a run would refuse only once built are refused for the whole sweep, naming
    // the run, before any starts: the sweep's first run is a good one, and no run directory
    // is made.
    for (axes, what) in [
        (
            r#""agent.n_step" = [3, 1000]"#,
            "agent.n_step 1000 is longer than an episode",
        ),
        (r#"device = ["cpu", "tpu"]"#, "unknown device \"tpu\""),
    ] {
        let spec = write_spec(tmp.path(), 1000, "[1]", axes);
        let o = run(&["sweep", &spec, "--jobs", "1"]);
        assert_eq!(o.status.code(), Some(2), "{axes}: {}", text(&o));
        assert!(
            text(&o).contains("cartpole_balance from state with") && text(&o).contains(what),
            "{axes}: {}",
            text(&o)
        );
        assert!(
            !tmp.path().join("runs").exists(),
            "{axes}: a run directory was made"
        );
    }

    let spec = write_spec(
        tmp.path(),
        1000,
        "[1, 2, 3]",
        r#""agent.tau" = [0.01, 0.02]"#,
    );
    let o = run(&[
        "sweep",
        &spec,
        "--slurm",
        "--time",
        "01:00:00",
        "--cpus-per-task",
        "2",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let script = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(script.contains("#SBATCH --array=0-5"), "{script}");
    assert!(script.contains("#SBATCH --requeue"), "{script}");
    assert!(script.contains("#SBATCH --time=01:00:00"), "{script}");
    assert!(
        script.contains("--index $SLURM_ARRAY_TASK_ID --threads 2"),
        "{script}"
    );
    let saved = std::fs::read_to_string(tmp.path().join("runs/sweep.sbatch")).unwrap();
    assert_eq!(saved, script);
}

#[test]
fn an_array_task_signalled_like_slurm_saves_resumes_and_then_skips() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), 6000, "[1, 2]", r#""agent.tau" = [0.01]"#);
    let o = run(&["sweep", &spec, "--index", "2"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("out of range"), "{}", text(&o));

    let dir = tmp
        .path()
        .join("runs/cartpole_balance_state_default_tau0.01_seed2");
    let task = bin()
        .args(["sweep", &spec, "--index", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !dir.join("checkpoints/latest/trainer.json").is_file() {
        assert!(t0.elapsed() < Duration::from_secs(600), "no checkpoint");
        std::thread::sleep(Duration::from_millis(50));
    }
    // Slurm's scancel and requeue signal every process of the task: SIGTERM to each process
    // that runs this run. The run gets it once, saves a checkpoint and exits 0.
    let pids = Command::new("pgrep")
        .args(["-f", dir.to_str().unwrap()])
        .output()
        .unwrap();
    let pids = String::from_utf8_lossy(&pids.stdout).to_string();
    let pids: Vec<&str> = pids.split_whitespace().collect();
    assert_eq!(pids, [task.id().to_string()], "one process per array task");
    let _ = Command::new("kill").args(["-TERM", pids[0]]).status();
    let o = task.wait_with_output().unwrap();
    let t = text(&o);
    assert_eq!(o.status.code(), Some(0), "{t}");
    assert!(t.contains("checkpoint saved"), "{t}");
    assert!(!dir.join("summary.json").is_file(), "completed:\n{t}");

    // The requeued task resumes and completes; a third start skips it.
    let o = run(&["sweep", &spec, "--index", "1"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(0), "{t}");
    assert!(t.contains("resuming") && t.contains("from env step"), "{t}");
    assert!(dir.join("summary.json").is_file(), "{t}");
    let o = run(&["sweep", &spec, "--index", "1"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert!(text(&o).contains("complete"), "{}", text(&o));
    assert!(
        !tmp.path()
            .join("runs/cartpole_balance_state_default_tau0.01_seed1")
            .exists(),
        "--index 1 touched run 0"
    );
}
