use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicUsize;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crate::agent::Preset;
use crate::env::ObsMode;
use crate::train::{Checkpoint, RunDir, TrainConfig};

use super::grid::*;
use super::pool::*;
use super::slurm::*;
use super::spec::*;
use super::status::*;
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

/// A cartpole run of its own in `dir/r`, outside any sweep.
fn lone_run(dir: &Path) -> RunSpec {
    RunSpec {
        index: 0,
        name: "r".into(),
        dir: dir.join("r"),
        task: "cartpole_swingup".into(),
        obs: ObsMode::Pixels,
        seed: 1,
        sets: Vec::new(),
    }
}

#[test]
fn status_reads_the_run_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let run = lone_run(tmp.path());
    assert_eq!(status(&run, None), RunStatus::New);
    fs::create_dir_all(&run.dir).unwrap();
    fs::write(run.dir.join(LOG_FILE), "log").unwrap();
    assert_eq!(status(&run, None), RunStatus::New);
    let dir = RunDir::unlocked(&run.dir);
    let latest = dir.checkpoint(Checkpoint::Latest);
    // The previous latest checkpoint, as a swap that was cut leaves it.
    let old = latest.path.with_file_name(".latest.old");
    fs::create_dir_all(&old).unwrap();
    fs::write(old.join(latest.trainer().file_name().unwrap()), "{}").unwrap();
    assert_eq!(status(&run, None), RunStatus::Resumable);
    fs::remove_dir_all(old).unwrap();
    fs::create_dir_all(&latest.path).unwrap();
    fs::write(latest.agent(), "").unwrap();
    assert_eq!(status(&run, None), RunStatus::New);
    fs::write(latest.trainer(), "{}").unwrap();
    assert_eq!(status(&run, None), RunStatus::Resumable);
    // Stopped at or past the spec's steps: nothing left to resume.
    fs::write(latest.trainer(), r#"{"step": 2376}"#).unwrap();
    assert_eq!(status(&run, Some(2000)), RunStatus::Complete);
    assert_eq!(status(&run, Some(2376)), RunStatus::Complete);
    assert_eq!(status(&run, Some(3000)), RunStatus::Resumable);
    assert_eq!(status(&run, None), RunStatus::Resumable);
    fs::write(dir.summary_file(), "{}").unwrap();
    assert_eq!(status(&run, None), RunStatus::Complete);
    // A finished run short of the spec's steps is resumed to them.
    fs::write(dir.summary_file(), r#"{"steps": 2000}"#).unwrap();
    assert_eq!(status(&run, Some(2000)), RunStatus::Complete);
    assert_eq!(status(&run, Some(1000)), RunStatus::Complete);
    assert_eq!(status(&run, Some(4000)), RunStatus::Resumable);
    // Finished at 2000, extended by hand to 4000 and stopped at 3000: without the spec's
    // steps the run's own total counts.
    fs::write(latest.trainer(), r#"{"step": 3000, "steps": 4000}"#).unwrap();
    assert_eq!(status(&run, None), RunStatus::Resumable);
    assert_eq!(status(&run, Some(2000)), RunStatus::Complete);
    assert_eq!(status(&run, Some(5000)), RunStatus::Resumable);
    // Its checkpoint at the new total, the summary not yet rewritten: nothing to resume.
    fs::write(latest.trainer(), r#"{"step": 4000, "steps": 4000}"#).unwrap();
    assert_eq!(status(&run, None), RunStatus::Complete);
    fs::write(dir.summary_file(), r#"{"steps": 4000}"#).unwrap();
    assert_eq!(status(&run, None), RunStatus::Complete);
    assert_eq!(status(&run, Some(5000)), RunStatus::Resumable);
}

/// What `--list` says of a run: the status word (`training` while its lock is held), the env
/// steps reached (the last metrics row while it trains, the checkpoint's when stopped, the
/// summary's when complete) of the spec's total, and the latest evaluation.
#[test]
fn progress_reads_the_steps_and_the_latest_evaluation() {
    let tmp = tempfile::tempdir().unwrap();
    let run = lone_run(tmp.path());
    let p = progress(&run, Some(4000));
    assert_eq!((p.word(), p.describe().as_str()), ("new", ""));
    fs::create_dir_all(&run.dir).unwrap();
    let dir = RunDir::unlocked(&run.dir);
    let eval = |step: u64, mean: f64| {
        format!(
            r#"{{"kind":"eval","step":{step},"mean":{mean},"std":0.0,"min":0.0,"max":1.0,"episodes":1,"wall":1.0}}"#
        )
    };
    let train = |step: u64| format!(r#"{{"kind":"train","step":{step},"episode":0}}"#);
    let rows = [
        train(1000),
        eval(1000, 12.4),
        train(2000),
        eval(2000, 611.6),
    ];
    fs::write(
        dir.metrics().jsonl,
        rows.join("\n") + "\n" + &train(3000) + "\n",
    )
    .unwrap();
    let held = RunDir::claim(&run.dir, true).unwrap();
    let p = progress(&run, Some(4000));
    assert!(p.training);
    assert_eq!(p.word(), "training");
    assert_eq!(p.describe(), "3000 of 4000 env steps, eval 612 at 2000");
    drop(held);
    // A child that another test forks at this moment holds a copy of the lock's descriptor
    // until it execs: the lock is free once no such copy is left.
    let t = Instant::now();
    while crate::train::rundir::in_use(&run.dir) {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the lock outlived its RunDir"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Stopped with metrics past its checkpoint (a resume drops those rows): the checkpoint's
    // step is where it stands.
    let latest = dir.checkpoint(Checkpoint::Latest);
    fs::create_dir_all(&latest.path).unwrap();
    fs::write(latest.trainer(), r#"{"step": 2000, "steps": 4000}"#).unwrap();
    let p = progress(&run, None);
    assert_eq!(p.word(), "resumable");
    assert_eq!(p.describe(), "2000 of 4000 env steps, eval 612 at 2000");
    // An evaluation logged after the checkpoint, by a run killed before its next one: the
    // resume drops it, so it is not shown.
    let killed = rows.join("\n") + "\n" + &eval(3000, 700.0) + "\n";
    fs::write(dir.metrics().jsonl, killed).unwrap();
    assert_eq!(
        progress(&run, None).describe(),
        "2000 of 4000 env steps, eval 612 at 2000"
    );
    assert_eq!(
        progress(&run, Some(6000)).describe(),
        "2000 of 6000 env steps, eval 612 at 2000"
    );
    fs::write(dir.summary_file(), r#"{"steps": 4000}"#).unwrap();
    fs::write(latest.trainer(), r#"{"step": 4000, "steps": 4000}"#).unwrap();
    fs::write(
        dir.metrics().jsonl,
        rows.join("\n") + "\n" + &eval(4000, 845.0),
    )
    .unwrap();
    let p = progress(&run, Some(4000));
    assert_eq!(p.word(), "complete");
    assert_eq!(p.describe(), "4000 of 4000 env steps, eval 845 at 4000");
}

/// A local sweep skips a run that another process is training (its lock held) and starts the
/// others.
#[test]
fn local_runs_skip_a_run_another_process_trains() {
    let tmp = tempfile::tempdir().unwrap();
    let fake = script(tmp.path(), "fake-train.sh", "echo \"args: $*\"\nexit 0\n");
    let spec = parse_spec(
        "tasks = [\"cartpole_swingup\"]\nseeds = [1, 2]\nobs = [\"state\"]\n\
         out = \"runs\"\nsteps = 10\nthreads = 1\n",
        tmp.path(),
    )
    .unwrap();
    let runs = expand(&spec).unwrap();
    fs::create_dir_all(&runs[0].dir).unwrap();
    let held = RunDir::claim(&runs[0].dir, true).unwrap();
    let signals = AtomicUsize::new(0);
    let report = run_pool(&spec, &runs, 2, &fake, &signals).unwrap();
    drop(held);
    assert_eq!(report.failed, 0);
    assert_eq!(report.rows[0].1, "skipped: training in another process");
    assert_eq!(report.rows[1].1, "done");
    assert!(!runs[0].dir.join(LOG_FILE).exists());
    assert!(runs[1].dir.join(LOG_FILE).exists());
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
        let config = RunDir::unlocked(&run.dir).config_file();
        fs::write(config, toml::to_string(cfg).unwrap()).unwrap();
    };
    let mut same = planned_config(&runs[0], &spec).unwrap();
    same.threads = 1;
    same.steps = 1000;
    // The look the spec's `auto` picked, as a run records it.
    same.env.look = crate::render::RenderLook::Cheap;
    write(&runs[0], &same);
    check_existing(&spec, &runs).unwrap();
    // A spec that names another look does not describe that run.
    let dmc = parse_spec(
        "tasks = [\"cartpole_swingup\"]\nseeds = [1, 2]\nobs = [\"state\"]\nsteps = 4000\n\
         out = \"runs\"\n[set]\n\"agent.batch_size\" = 64\n\"env.look\" = \"dmc\"\n",
        tmp.path(),
    )
    .unwrap();
    let e = check_existing(&dmc, &expand(&dmc).unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("env.look = \"cheap\" there, \"dmc\" in the spec"),
        "{e}"
    );
    let mut other = planned_config(&runs[1], &spec).unwrap();
    other.agent.batch_size = 256;
    write(&runs[1], &other);
    let e = check_existing(&spec, &runs).unwrap_err().to_string();
    assert!(
        e.contains("was made with other settings: agent.batch_size = 256 there, 64 in the spec"),
        "{e}"
    );
    write(&runs[1], &planned_config(&runs[1], &spec).unwrap());
    let metrics = RunDir::unlocked(&runs[1].dir).metrics();
    fs::write(metrics.jsonl, "{}\n").unwrap();
    let e = check_existing(&spec, &runs).unwrap_err().to_string();
    assert!(e.contains("has trained but has no checkpoint"), "{e}");
    assert!(!e.contains(&runs[0].name), "{e}");
    // The same run while a process trains in it (its lock held, a Slurm array task before its
    // first checkpoint): not a run to refuse, since it is in progress.
    let held = RunDir::claim(&runs[1].dir, true).unwrap();
    check_existing(&spec, &runs).unwrap();
    drop(held);
    // A child that another test forks at this moment holds a copy of the lock's descriptor
    // until it execs: the lock is free once no such copy is left.
    let t = Instant::now();
    while check_existing(&spec, &runs).is_ok() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the lock outlived its RunDir"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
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
        RunDir::unlocked(&runs[0].dir).summary_file(),
        r#"{"final_eval": 512.5, "wall_seconds": 80.0}"#,
    )
    .unwrap();
    let latest = RunDir::unlocked(&runs[2].dir).checkpoint(Checkpoint::Latest);
    fs::create_dir_all(&latest.path).unwrap();
    fs::write(latest.trainer(), "{}").unwrap();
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
    let log = fs::read_to_string(&log).unwrap();
    assert!(
        log.contains("ready\nsaved\n"),
        "the child's trap did not run:\n{log}"
    );
}

/// SigIgn of /proc/self/status, as the shell `cmd` starts reads it: the mask of ignored signals.
fn ignored_signals(mut cmd: std::process::Command) -> u64 {
    let out = cmd
        .args(["-c", "grep SigIgn /proc/self/status"])
        .stdout(std::process::Stdio::piped())
        .output()
        .unwrap();
    let line = String::from_utf8(out.stdout).unwrap();
    u64::from_str_radix(line.trim().trim_start_matches("SigIgn:").trim(), 16).unwrap()
}

/// A sweep that inherited SIGINT ignored (started with `&` from a script) still starts its
/// children with SIGINT at its default action, so that the interrupt it forwards reaches them.
#[test]
fn children_start_with_sigint_at_its_default_action() {
    let bit = 1u64 << (libc::SIGINT - 1);
    // SAFETY: signal(2) on a signal number and a disposition constant; the previous
    // disposition is put back below.
    let before = unsafe { libc::signal(libc::SIGINT, libc::SIG_IGN) };
    let plain = ignored_signals(std::process::Command::new("/bin/sh"));
    let child = ignored_signals(child_command(Path::new("/bin/sh"), &[]));
    // SAFETY: as above, restoring what signal(2) returned.
    unsafe { libc::signal(libc::SIGINT, before) };
    assert_ne!(
        plain & bit,
        0,
        "the premise: a plain child inherits SIGINT ignored"
    );
    assert_eq!(child & bit, 0, "the sweep's child inherited SIGINT ignored");
}

/// The repository's own sweep specs: each parses and expands (so every setting it names is a
/// known key with a valid value), writes into a folder of its own under `runs/`, and shows the
/// command that runs it.
#[test]
fn the_repositorys_sweep_specs_expand_into_folders_of_their_own() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let folder = root.join("results/sweeps");
    let mut files: Vec<PathBuf> = fs::read_dir(&folder)
        .expect("results/sweeps is readable")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 2,
        "expected the specs in {}",
        folder.display()
    );
    let runs_root = root.join("runs");
    let mut outs: Vec<(PathBuf, PathBuf)> = Vec::new();
    for f in &files {
        let text = fs::read_to_string(f).unwrap();
        let spec = parse_spec(&text, &folder).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let runs = expand(&spec).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert_eq!(
            runs.len(),
            spec.tasks.len() * spec.seeds.len() * spec.obs.len(),
            "{}: one run per task, seed and observation mode",
            f.display()
        );
        let out = normalise(&spec.out);
        assert_eq!(
            out.parent(),
            Some(runs_root.as_path()),
            "{}: out should be a folder of runs/",
            f.display()
        );
        if let Some((other, _)) = outs.iter().find(|(_, o)| *o == out) {
            panic!(
                "{} and {} both write into {}",
                other.display(),
                f.display(),
                out.display()
            );
        }
        outs.push((f.clone(), out));
        let name = f.file_name().unwrap().to_string_lossy();
        let command = format!("ddpg-pixels sweep results/sweeps/{name} --jobs 2");
        assert!(
            text.lines()
                .any(|l| l.starts_with('#') && l.contains(&command)),
            "{}: its comment should show `{command}`",
            f.display()
        );
    }
}

/// `path` without its `.` and `..` parts (lexically; the folders need not exist).
fn normalise(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            std::path::Component::ParentDir => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}
