//! The binary as a user runs it: smoke runs (pixels on EGL and OSMesa, state), resume,
//! SIGINT, and every bad input with its message and exit code.

use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::{Duration, Instant};

use ddpg_pixels::train::rundir::read_config_file;

mod common;
use common::{TINY_PIXELS, bin, run, text};

fn assert_exit(o: &Output, code: i32, needle: &[&str]) {
    let t = text(o);
    assert_eq!(o.status.code(), Some(code), "exit code; output:\n{t}");
    for n in needle {
        assert!(t.contains(n), "missing '{n}' in:\n{t}");
    }
    assert!(!t.contains("panicked"), "panic in:\n{t}");
}

/// A copy in `dir` of one finished 1000-env-step smoke run from state ([`state_run_1000`]
/// without extra flags), trained once per test process: the tests that need such a run take
/// their own copy, which they may change.
fn copy_of_state_run_1000(dir: &Path) {
    static RUN: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let src = RUN.get_or_init(|| {
        let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli_state_run_1000");
        let _ = std::fs::remove_dir_all(&p);
        state_run_1000(&p, &[]);
        p
    });
    copy_dir(src, dir);
}

/// Copies directory `from` to `to` (made here), with everything in it.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

/// A finished 1000-env-step smoke run from state in `dir` (one evaluation, at 1000), with
/// `extra` flags.
fn state_run_1000(dir: &Path, extra: &[&str]) {
    let mut args = vec![
        "train",
        "cartpole_swingup",
        "--obs",
        "state",
        "--smoke",
        "--out",
        dir.to_str().unwrap(),
        "--quiet",
        "--set",
        "steps=1000",
        "--set",
        "eval_every=1000",
    ];
    args.extend_from_slice(extra);
    assert_exit(&run(&args), 0, &["done: 1000 env steps"]);
}

fn gif_frames(path: &Path) -> (usize, u32, u32) {
    use image::AnimationDecoder;
    let f = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let dec = image::codecs::gif::GifDecoder::new(f).unwrap();
    let frames = dec.into_frames().collect_frames().unwrap();
    let (w, h) = frames[0].buffer().dimensions();
    (frames.len(), w, h)
}

fn check_run_dir(dir: &Path, steps: u64) {
    let cfg = read_config_file(&dir.join("config.toml")).unwrap();
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(
        text.contains("[meta]") && text.contains("commit"),
        "config.toml lacks meta"
    );
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert!(
        csv.lines().filter(|l| l.starts_with("train,")).count() >= 1,
        "{csv}"
    );
    let evals: Vec<&str> = csv.lines().filter(|l| l.starts_with("eval,")).collect();
    assert!(
        evals
            .iter()
            .any(|l| l.starts_with(&format!("eval,{steps},"))),
        "{csv}"
    );
    assert!(dir.join("metrics.jsonl").is_file());
    assert!(
        std::fs::read_dir(dir.join("tb")).unwrap().count() >= 1,
        "no TensorBoard file"
    );
    assert!(dir.join("plots/learning_curve.png").is_file());
    for ck in ["latest", "best"] {
        assert!(
            dir.join("checkpoints")
                .join(ck)
                .join("agent.ckpt")
                .is_file()
        );
        assert!(
            dir.join("checkpoints")
                .join(ck)
                .join("policy.safetensors")
                .is_file()
        );
    }
    // the policy file says how to run it: the env settings, and for pixels the look
    let desc = ddpg_pixels::agent::policy_file::read_metadata(
        &dir.join("checkpoints/latest/policy.safetensors"),
    )
    .unwrap()
    .expect("policy file without its description");
    let env = &desc["env"];
    assert_eq!(env["task"], cfg.env.task.as_str(), "{env}");
    assert_eq!(env["action_repeat"], cfg.env.action_repeat, "{env}");
    assert_eq!(env["frame_stack"], cfg.env.frame_stack, "{env}");
    // config.toml names the look the run rendered in, not `auto`, for resumes and evals on
    // other machines
    match (cfg.env.obs, cfg.env.look) {
        (ddpg_pixels::env::ObsMode::State, _) => assert!(env.get("look").is_none(), "{env}"),
        (_, ddpg_pixels::render::RenderLook::Auto) => panic!("look left to `auto`: {env}"),
        (_, q) => assert_eq!(env["look"], serde_json::to_value(q).unwrap(), "{env}"),
    }
    // the video: one frame at reset and one per agent step, at the configured size
    let gif = dir.join("videos").join(format!("eval_{steps:08}.gif"));
    let (n, w, h) = gif_frames(&gif);
    assert_eq!(
        n,
        1 + 1000 / cfg.env.action_repeat,
        "frames in {}",
        gif.display()
    );
    assert_eq!((w, h), (cfg.video_size as u32, cfg.video_size as u32));
    check_sinks(dir, steps, &gif);
}

/// What the sinks hold: metrics.jsonl matches metrics.csv row for row, the TensorBoard event
/// file decodes and carries the evaluation's mean, and no video frame is blank.
fn check_sinks(dir: &Path, steps: u64, gif: &Path) {
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let jsonl = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    let objs: Vec<serde_json::Value> = jsonl
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), objs.len(), "csv:\n{csv}\njsonl:\n{jsonl}");
    let num = |s: &str| s.parse::<f64>().unwrap();
    for (r, o) in rows.iter().zip(&objs) {
        let f: Vec<&str> = r.split(',').collect();
        assert_eq!(o["kind"], f[0], "{r} vs {o}");
        assert_eq!(
            o["step"].as_u64().unwrap(),
            f[1].parse::<u64>().unwrap(),
            "{r} vs {o}"
        );
        let (key, col) = if f[0] == "eval" {
            ("mean", 8)
        } else {
            ("episode_return", 3)
        };
        assert!(
            (o[key].as_f64().unwrap() - num(f[col])).abs() <= 5e-4,
            "{r} vs {o}"
        );
    }
    let eval = objs
        .iter()
        .find(|o| o["kind"] == "eval" && o["step"] == steps)
        .expect("an eval row at the end");
    let tb: Vec<_> = std::fs::read_dir(dir.join("tb"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    let scalars: Vec<(String, i64, f32)> = tb
        .iter()
        .flat_map(|p| ddpg_pixels::report::tboard::read_scalars(p).unwrap())
        .collect();
    let tb_mean = scalars
        .iter()
        .find(|(t, s, _)| t == "eval/return_mean" && *s == steps as i64)
        .unwrap_or_else(|| panic!("no eval/return_mean at {steps} in {scalars:?}"));
    assert_eq!(tb_mean.2, eval["mean"].as_f64().unwrap() as f32);
    assert!(
        scalars
            .iter()
            .any(|(t, _, _)| t == "charts/episodic_return")
    );
    // Every frame of the video shows something: its pixel values spread.
    use image::AnimationDecoder;
    let f = std::io::BufReader::new(std::fs::File::open(gif).unwrap());
    let frames = image::codecs::gif::GifDecoder::new(f)
        .unwrap()
        .into_frames()
        .collect_frames()
        .unwrap();
    for (k, fr) in frames.iter().enumerate() {
        let px: Vec<f64> = fr.buffer().pixels().map(|p| f64::from(p.0[1])).collect();
        let m = px.iter().sum::<f64>() / px.len() as f64;
        let sd = (px.iter().map(|x| (x - m).powi(2)).sum::<f64>() / px.len() as f64).sqrt();
        assert!(
            sd > 5.0,
            "frame {k} of {} is blank (std {sd:.2})",
            gif.display()
        );
    }
}

fn eval_json(args: &[&str]) -> serde_json::Value {
    let mut a = vec!["eval"];
    a.extend_from_slice(args);
    a.push("--json");
    let o = run(&a);
    assert_exit(&o, 0, &[]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.lines().count(), 1, "one JSON line: {out}");
    serde_json::from_str(out.trim()).unwrap()
}

fn returns_of(v: &serde_json::Value) -> Vec<f64> {
    v["returns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// `eval` of a checkpoint gives the training-time evaluation's number; `--seed` runs held-out
/// episodes, the same for the same seed and other ones for another.
#[test]
fn eval_repeats_training_and_runs_held_out_seeds() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    smoke(
        &dir,
        &[
            "--obs",
            "state",
            "--set",
            "eval_episodes=3",
            "--set",
            "threads=1",
        ],
    );
    let jsonl = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let row: serde_json::Value = jsonl
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| v["kind"] == "eval" && v["step"] == 2000)
        .expect("an eval row at 2000");
    let v = eval_json(&[d, "--checkpoint", "latest", "--episodes", "3"]);
    assert_eq!(v["checkpoint_step"], 2000);
    assert_eq!(v["episodes"], 3);
    let want = row["mean"].as_f64().unwrap();
    assert!(
        (v["mean"].as_f64().unwrap() - want).abs() < 1e-9,
        "eval {} vs training-time evaluation {want}",
        v["mean"]
    );
    let eval_seeds: Vec<u64> = vec![1_000_000_000, 1_000_000_001, 1_000_000_002];
    assert_eq!(v["seeds"], serde_json::json!(eval_seeds));

    let a = eval_json(&[
        d,
        "--checkpoint",
        "latest",
        "--episodes",
        "3",
        "--seed",
        "7",
    ]);
    let b = eval_json(&[
        d,
        "--checkpoint",
        "latest",
        "--episodes",
        "3",
        "--seed",
        "7",
    ]);
    let c = eval_json(&[
        d,
        "--checkpoint",
        "latest",
        "--episodes",
        "3",
        "--seed",
        "8",
    ]);
    assert_eq!(a["seeds"], b["seeds"]);
    assert_eq!(returns_of(&a), returns_of(&b), "same --seed, same episodes");
    assert_ne!(a["seeds"], c["seeds"]);
    assert_ne!(
        returns_of(&a),
        returns_of(&c),
        "another --seed, other episodes"
    );
    for s in a["seeds"].as_array().unwrap() {
        assert!(!eval_seeds.contains(&s.as_u64().unwrap()));
    }
    assert_ne!(returns_of(&a), returns_of(&v));
    // The text output says which seeds ran.
    let o = run(&[
        "eval",
        d,
        "--checkpoint",
        "latest",
        "--episodes",
        "2",
        "--seed",
        "7",
    ]);
    assert_exit(
        &o,
        0,
        &["(env step 2000)", "seeds: held-out seeds from --seed 7"],
    );
    let o = run(&["eval", d, "--checkpoint", "latest", "--episodes", "1"]);
    assert_exit(
        &o,
        0,
        &["seeds: the training-time evaluation seeds: 1000000000"],
    );
}

/// MuJoCo's warnings (cheetah's model warns that `settotalmass` is deprecated when `tasks`
/// compiles it) reach neither the terminal nor a MUJOCO_LOG.TXT in the working directory;
/// `DDPG_PIXELS_MUJOCO_LOG=1` prints them, which shows the warning is really raised.
/// From pixels too, `eval` of the latest checkpoint on the training-time evaluation seeds gives
/// that evaluation's row exactly (mean and std), and `record` of one seed gives the same
/// frames, byte for byte, each time.
#[test]
fn pixel_eval_repeats_training_and_record_repeats_its_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let mut args = vec!["--set", "eval_episodes=2", "--set", "threads=1"];
    args.extend(TINY_PIXELS);
    smoke(&dir, &args);
    let jsonl = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let row: serde_json::Value = jsonl
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| v["kind"] == "eval" && v["step"] == 2000)
        .expect("an eval row at 2000");
    let v = eval_json(&[d, "--checkpoint", "latest", "--episodes", "2"]);
    assert_eq!(v["checkpoint_step"], 2000);
    for k in ["mean", "std"] {
        let (got, want) = (v[k].as_f64().unwrap(), row[k].as_f64().unwrap());
        assert!(
            (got - want).abs() < 1e-9,
            "{k}: eval {got} vs training {want}"
        );
    }
    let frames = |name: &str| {
        let out = tmp.path().join(name);
        let o = run(&[
            "record",
            "cartpole_swingup",
            "--policy",
            d,
            "--size",
            "48",
            "--seed",
            "3",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_exit(&o, 0, &[]);
        let gifs: Vec<std::path::PathBuf> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "gif"))
            .collect();
        assert_eq!(gifs.len(), 1, "{gifs:?}");
        std::fs::read(&gifs[0]).unwrap()
    };
    let (a, b) = (frames("a"), frames("b"));
    assert!(a.len() > 1000 && a == b, "two recordings of seed 3 differ");
}

#[test]
fn mujoco_warnings_stay_off_the_terminal_and_out_of_the_working_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let o = bin().arg("tasks").current_dir(tmp.path()).output().unwrap();
    assert_exit(&o, 0, &["cheetah_run"]);
    let t = text(&o);
    assert!(!t.contains("settotalmass"), "warning on the terminal:\n{t}");
    let log = tmp.path().join("MUJOCO_LOG.TXT");
    assert!(!log.exists(), "MUJOCO_LOG.TXT written");
    let o = bin()
        .arg("tasks")
        .env("DDPG_PIXELS_MUJOCO_LOG", "1")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_exit(&o, 0, &["settotalmass"]);
    assert!(!log.exists(), "MUJOCO_LOG.TXT written with the log printed");
}

/// TD3's delayed actor end to end: a smoke run with `agent.policy_delay=2` finishes and logs
/// the actor losses of the updates that ran the actor (which updates those are is checked in
/// tests/agent.rs).
#[test]
fn smoke_state_with_policy_delay_2() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    smoke(
        &dir,
        &[
            "--obs",
            "state",
            "--set",
            "agent.policy_delay=2",
            "--set",
            "threads=1",
        ],
    );
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let actor_losses: Vec<f64> = csv
        .lines()
        .filter(|l| l.starts_with("train,"))
        .filter_map(|l| l.split(',').nth(5)?.parse::<f64>().ok())
        .filter(|v| v.is_finite())
        .collect();
    assert!(!actor_losses.is_empty(), "no actor loss logged:\n{csv}");
}

/// `update_every = 2` runs the updates on every second agent step only: from state (action
/// repeat 2) a 1000-env-step run past a 400-step warm-up makes 300 agent steps that may update,
/// and updates on the 150 of them whose index is even; at the default, on all 300.
#[test]
fn update_every_2_updates_on_every_second_agent_step() {
    let tmp = tempfile::tempdir().unwrap();
    for (every, updates) in [("1", 300), ("2", 150)] {
        let dir = tmp.path().join(every);
        state_run_1000(&dir, &["--set", &format!("update_every={every}")]);
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(
            summary["updates"], updates,
            "update_every={every}: {summary}"
        );
    }
}

/// `train cartpole_swingup --smoke --quiet --out DIR EXTRA...`, checked to exit 0 after 2000
/// env steps with a complete run directory; returns the output and the summary.
fn smoke(dir: &Path, extra: &[&str]) -> (Output, serde_json::Value) {
    let d = dir.to_str().unwrap();
    let mut args = vec![
        "train",
        "cartpole_swingup",
        "--smoke",
        "--quiet",
        "--out",
        d,
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert_exit(&o, 0, &["done: 2000 env steps"]);
    check_run_dir(dir, 2000);
    let summary =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    (o, summary)
}

#[test]
fn smoke_pixels_egl_then_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let (o, _) = smoke(&dir, &["--gl", "egl"]);
    assert!(text(&o).contains("eval at step 2000"));
    // resume it once, extending the run: the step counter continues
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--resume",
        d,
        "--steps",
        "2400",
        "--quiet",
    ]);
    assert_exit(&o, 0, &["done: 2400 env steps"]);
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert!(csv.contains("eval,2400,"), "{csv}");
    assert_eq!(
        csv.lines().filter(|l| l.starts_with("eval,2000,")).count(),
        1,
        "no duplicated rows after resume"
    );
    let st: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("checkpoints/latest/trainer.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(st["step"], 2400);
}

/// A pixel run directory from before the critic's LayerNorm existed (no `critic_layer_norm` in
/// its config.toml, no LayerNorm weights in its checkpoint) resumes as it ran: the missing key
/// reads as off, whatever the default preset has.
#[test]
fn a_pixel_run_without_critic_layer_norm_in_its_config_resumes_as_it_ran() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let mut args = vec!["--set", "agent.critic_layer_norm=false"];
    args.extend(TINY_PIXELS);
    smoke(&dir, &args);
    let p = dir.join("config.toml");
    let cfg = std::fs::read_to_string(&p).unwrap();
    assert!(cfg.contains("critic_layer_norm = false"), "{cfg}");
    let older: String = cfg
        .lines()
        .filter(|l| !l.starts_with("critic_layer_norm"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&p, older).unwrap();
    let o = run(&["train", "--resume", d, "--steps", "2400", "--quiet"]);
    assert_exit(&o, 0, &["done: 2400 env steps"]);
}

#[test]
fn smoke_pixels_osmesa() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut args = vec!["--gl", "osmesa", "--precision", "fp32"];
    args.extend(TINY_PIXELS);
    let (_, summary) = smoke(&dir, &args);
    assert_eq!(summary["gl"], "osmesa");
    assert_eq!(summary["precision"], "fp32");
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(cfg.contains("precision = \"fp32\""), "{cfg}");
}

/// A pixel run that asks for bf16 warns on a CPU without bf16 units (libtorch emulates bf16
/// there) and only there; fp32 pixel runs and state runs (all fp32) never do.
#[test]
fn bf16_without_bf16_units_warns_and_still_trains() {
    let tmp = tempfile::tempdir().unwrap();
    let fast = ddpg_pixels::hw::cpu_has_fast_bf16();
    let warning = "warning: precision bf16 on a CPU without avx512_bf16 or AMX";
    for (obs, precision, warns) in [
        ("pixels", "bf16", !fast),
        ("pixels", "fp32", false),
        ("state", "bf16", false),
    ] {
        let dir = tmp.path().join(format!("{obs}_{precision}"));
        // 25 agent steps, inside the warm-up: no update, so emulated bf16 costs nothing here.
        let o = run(&[
            "train",
            "cartpole_swingup",
            "--smoke",
            "--quiet",
            "--obs",
            obs,
            "--precision",
            precision,
            "--out",
            dir.to_str().unwrap(),
            "--set",
            "steps=200",
            "--set",
            "eval_every=200",
            "--set",
            "eval_episodes=1",
            "--set",
            "video_every=0",
        ]);
        assert_exit(&o, 0, &["done: 200 env steps"]);
        let t = text(&o);
        assert_eq!(
            t.matches(warning).count(),
            usize::from(warns),
            "{obs} {precision} (CPU with bf16 units: {fast}):\n{t}"
        );
    }
}

#[test]
fn smoke_state() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, summary) = smoke(&tmp.path().join("run"), &["--obs", "state"]);
    assert!(summary["gl"].is_null(), "a state run rendered observations");
    // precision auto: a state agent has nothing bf16 would speed up and computes in fp32,
    // whatever the CPU.
    assert_eq!(summary["precision"], "fp32");
}

#[test]
fn sigint_saves_and_resume_continues() {
    sigint_case(2, &[]);
}

#[test]
fn sigterm_saves_and_resume_continues() {
    sigint_case(15, &[]);
}

#[test]
fn sigint_saves_and_resume_continues_with_the_actor_thread() {
    sigint_case(2, &["--set", "actor_thread=true"]);
}

#[test]
fn actor_thread_smoke_pixels() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut args = vec!["--set", "actor_thread=true"];
    args.extend(TINY_PIXELS);
    let (_, summary) = smoke(&dir, &args);
    // The same counts as the sequential loop: 250 agent steps (action repeat 8),
    // updates_per_step updates for each after the 400-step (50 agent steps) warm-up,
    // 2 episodes, 2 training rows.
    let cfg = read_config_file(&dir.join("config.toml")).unwrap();
    let st: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("checkpoints/latest/trainer.json")).unwrap(),
    )
    .unwrap();
    let updates = 200 * cfg.updates_per_step as u64;
    assert_eq!(
        (
            &st["step"],
            &st["agent_steps"],
            &st["updates"],
            &st["episode"]
        ),
        (&2000.into(), &250.into(), &updates.into(), &2.into()),
        "{st}"
    );
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().filter(|l| l.starts_with("train,")).count(), 2);
    let t = &summary["timers"];
    for k in ["env", "act", "update", "wait"] {
        assert!(t[k].as_f64().unwrap() > 0.0, "timer {k}: {t}");
    }
}

/// Sends `signal` to a training run once it trains, checks the checkpoint it saves, resumes
/// it without naming the task and checks that it continued from the saved step.
fn sigint_case(signal: i32, extra: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let child = bin()
        .args([
            "train",
            "cartpole_swingup",
            "--obs",
            "state",
            "--steps",
            "1000000",
            "--out",
            d,
            "--quiet",
        ])
        .args([
            "--set",
            "agent.batch_size=32",
            "--set",
            "agent.warmup_steps=1200",
            "--set",
            "eval_every=1000000",
            // The resumed run ends with an evaluation: one episode, not ten.
            "--set",
            "eval_episodes=1",
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // wait until it trains (the first episode is logged), then interrupt
    let t0 = Instant::now();
    while !std::fs::read_to_string(dir.join("metrics.csv")).is_ok_and(|c| c.lines().count() >= 2) {
        assert!(t0.elapsed() < Duration::from_secs(600), "no progress");
        std::thread::sleep(Duration::from_millis(200));
    }
    // SAFETY: sending a signal to our own child.
    unsafe { libc_kill(child.id() as i32, signal) };
    let out = child.wait_with_output().unwrap();
    assert_exit(
        &out,
        0,
        &[
            "interrupted at env step",
            "Resume with: ddpg-pixels train --resume",
        ],
    );
    let st: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("checkpoints/latest/trainer.json")).unwrap(),
    )
    .unwrap();
    let saved = st["step"].as_u64().unwrap();
    assert!(saved >= 1000 && saved.is_multiple_of(2), "saved at {saved}");
    assert!(dir.join("checkpoints/latest/replay.bin").is_file());
    let target = saved + 400;
    let o = run(&[
        "train",
        "--resume",
        d,
        "--steps",
        &target.to_string(),
        "--quiet",
    ]);
    assert_exit(
        &o,
        0,
        &[
            &format!("from env step {saved} of {target}"),
            &format!("done: {target} env steps"),
        ],
    );
    // It continued: the newest checkpoint and the metrics are past the saved step.
    let st: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("checkpoints/latest/trainer.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(st["step"].as_u64(), Some(target));
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let last = csv
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(1)?.parse::<u64>().ok())
        .max()
        .unwrap();
    assert_eq!(
        last, target,
        "no metrics row at the resumed run's end:\n{csv}"
    );
}

/// A second signal while the first is being handled exits at once with code 130.
#[test]
fn second_signal_exits_at_once_with_130() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let mut child = bin()
        .args([
            "train",
            "cartpole_swingup",
            "--obs",
            "state",
            "--steps",
            "1000000",
        ])
        .args(["--out", d, "--quiet", "--set", "agent.warmup_steps=400"])
        .args(["--set", "eval_every=1000000", "--set", "threads=1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !std::fs::read_to_string(dir.join("metrics.csv")).is_ok_and(|c| c.lines().count() >= 2) {
        assert!(t0.elapsed() < Duration::from_secs(600), "no progress");
        std::thread::sleep(Duration::from_millis(100));
    }
    // SAFETY: signals to our own child, back to back, before it can finish its step.
    unsafe {
        libc_kill(child.id() as i32, 15);
        libc_kill(child.id() as i32, 2);
    }
    let status = child.wait().unwrap();
    let mut err = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(
        err.contains("second interrupt: exiting without saving"),
        "{err}"
    );
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

#[test]
fn bad_inputs_exit_2_with_a_message() {
    let tmp = tempfile::tempdir().unwrap();
    let o = run(&["train", "cartpole_swingupp", "--quiet"]);
    assert_exit(
        &o,
        2,
        &[
            "unknown task 'cartpole_swingupp'",
            "cartpole_swingup",
            "cartpole_balance_sparse",
        ],
    );
    let o = run(&["train", "cartpole_swingup", "--preset", "fast"]);
    assert_exit(&o, 2, &["unknown preset 'fast'", "default, paper"]);
    let o = run(&["train", "cartpole_swingup", "--set", "agent.batchsize=3"]);
    assert_exit(&o, 2, &["unknown key 'agent.batchsize'", "batch_size"]);
    let o = run(&["train", "cartpole_swingup", "--set", "agent.batch_size=big"]);
    assert_exit(&o, 2, &["expected an integer"]);
    let o = run(&["train", "cartpole_swingup", "--set", "steps"]);
    assert_exit(&o, 2, &["is not key=value"]);
    let o = run(&["train", "cartpole_swingup", "--set", "actor_sync_every=0"]);
    assert_exit(&o, 2, &["actor_sync_every must be at least 1"]);
    let file = tmp.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let o = run(&["train", "cartpole_swingup", "--out", file.to_str().unwrap()]);
    assert_exit(&o, 2, &["is a file, not a directory"]);
    let o = run(&["eval", file.to_str().unwrap()]);
    assert_exit(&o, 2, &["is neither a run directory nor a checkpoint"]);
    // Settings that would never train, or train on nonsense, are refused before the run
    // directory is made.
    let out = tmp.path().join("never");
    for (set, message) in [
        ("updates_per_step=0", "updates_per_step must be at least 1"),
        (
            "agent.replay_capacity=4",
            "larger than agent.replay_capacity 4",
        ),
        (
            "agent.n_step=200",
            "agent.n_step 200 is longer than an episode (125 agent steps",
        ),
        (
            "agent.actor_lr=inf",
            "agent.actor_lr must be a finite number, got inf",
        ),
        (
            "agent.reward_scale=nan",
            "agent.reward_scale must be a finite number, got NaN",
        ),
        ("agent.adam_eps=0", "agent.adam_eps must be > 0"),
        ("agent.std_start=-1", "agent.std_start must be >= 0"),
        ("env.image_size=9", "conv layer 3 would get a 2x2 input"),
        (
            "agent.conv_kernel=40",
            "conv layer 2 would get a 13x13 input",
        ),
        ("threads=100000", "threads must be at most 1024"),
        ("device=tpu", "unknown device \"tpu\""),
        (
            "eval_episodes=1000000",
            "eval_episodes must be at most 100000",
        ),
        (
            "agent.hidden=[2000000,8]",
            "a layer width of 2000000 is above the most this agent builds",
        ),
        (
            "agent.hidden=[500000,500000]",
            "the networks have 750085687673 parameters, about",
        ),
    ] {
        let o = run(&[
            "train",
            "cartpole_swingup",
            "--set",
            set,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_exit(&o, 2, &[message]);
        assert!(!out.exists(), "{set}: a run directory was left");
    }
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--resume",
        tmp.path().to_str().unwrap(),
        "--set",
        "threads=2",
    ]);
    assert_exit(&o, 2, &["--set do not apply with --resume"]);
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--resume",
        tmp.path().to_str().unwrap(),
        "--precision",
        "fp32",
    ]);
    assert_exit(&o, 2, &["--precision do not apply with --resume"]);
    // Flags that would start another run are refused too, all named at once: a resumed run
    // continues in its own directory with its own settings.
    let o = run(&[
        "train",
        "--resume",
        tmp.path().to_str().unwrap(),
        "--seed",
        "7",
        "--obs",
        "state",
        "--preset",
        "paper",
        "--out",
        "/tmp/elsewhere",
    ]);
    assert_exit(
        &o,
        2,
        &["--obs, --preset, --seed, --out do not apply with --resume"],
    );
    let o = run(&["train", "cartpole_swingup", "--precision", "fp16"]);
    assert_exit(&o, 2, &["unknown precision 'fp16'", "auto, fp32 or bf16"]);
    let bad_toml = tmp.path().join("bad.toml");
    std::fs::write(&bad_toml, "[agent]\ntau = \"high\"\n").unwrap();
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--config",
        bad_toml.to_str().unwrap(),
    ]);
    assert_exit(&o, 2, &["bad.toml", "agent.tau: invalid type"]);
    let o = run(&["train", "cartpole_swingup", "--gl", "vulkan"]);
    assert_exit(&o, 2, &["vulkan"]);
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--resume",
        tmp.path().join("nope").to_str().unwrap(),
    ]);
    assert_exit(&o, 2, &["does not exist"]);
    let o = run(&["eval", tmp.path().join("nope").to_str().unwrap()]);
    assert_exit(&o, 2, &["does not exist"]);
}

#[test]
fn run_dirs_are_not_overwritten_and_bad_checkpoints_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    copy_of_state_run_1000(&dir);
    let before = std::fs::read(dir.join("checkpoints/latest/agent.ckpt")).unwrap();
    // the same --out again: refused, nothing touched
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--obs",
        "state",
        "--smoke",
        "--out",
        d,
        "--quiet",
    ]);
    assert_exit(&o, 2, &["already exists", "--force"]);
    assert_eq!(
        std::fs::read(dir.join("checkpoints/latest/agent.ckpt")).unwrap(),
        before
    );
    // resume under another task name
    let o = run(&["train", "cartpole_balance", "--resume", d]);
    assert_exit(&o, 2, &["is a run of task 'cartpole_swingup'"]);
    // A row past the checkpoint (as an interrupted run leaves): a failed resume must not trim
    // it, nor touch the metrics at all.
    let mut csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    csv.push_str("eval,5000,,,,,,,1.000,0.000,1.000,1.000,9.0\n");
    std::fs::write(dir.join("metrics.csv"), &csv).unwrap();
    let jsonl = std::fs::read(dir.join("metrics.jsonl")).unwrap();
    let metrics_untouched = || {
        assert_eq!(
            std::fs::read_to_string(dir.join("metrics.csv")).unwrap(),
            csv
        );
        assert_eq!(std::fs::read(dir.join("metrics.jsonl")).unwrap(), jsonl);
    };
    // a corrupt checkpoint: clear message, exit 2, the file left as it was
    let ck = dir.join("checkpoints/latest/agent.ckpt");
    std::fs::write(&ck, b"not a checkpoint").unwrap();
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--resume",
        d,
        "--steps",
        "2000",
    ]);
    assert_exit(&o, 2, &["corrupt checkpoint"]);
    assert_eq!(std::fs::read(&ck).unwrap(), b"not a checkpoint");
    metrics_untouched();
    let o = run(&["eval", ck.to_str().unwrap()]);
    assert_exit(&o, 2, &["cannot load checkpoint"]);
    // a truncated replay file
    std::fs::write(&ck, &before).unwrap();
    let rb = dir.join("checkpoints/latest/replay.bin");
    let bytes = std::fs::read(&rb).unwrap();
    std::fs::write(&rb, &bytes[..bytes.len() / 2]).unwrap();
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--resume",
        d,
        "--steps",
        "2000",
    ]);
    assert_exit(&o, 2, &["corrupt checkpoint"]);
    metrics_untouched();
    // a replay saved under another replay configuration (n-step changed in config.toml)
    std::fs::write(&rb, &bytes).unwrap();
    let cfg_path = dir.join("config.toml");
    let cfg = std::fs::read_to_string(&cfg_path).unwrap();
    assert!(cfg.contains("n_step = 3"), "{cfg}");
    std::fs::write(&cfg_path, cfg.replace("n_step = 3", "n_step = 2")).unwrap();
    let o = run(&["train", "--resume", d, "--steps", "2000"]);
    assert_exit(
        &o,
        2,
        &["the replay buffer does not match the run's config"],
    );
    metrics_untouched();
}

/// `compare` refuses an `--anchor` that is the curves.csv it would write (which would lose
/// that saved result), alone or inside an anchor folder, and `--at` steps that are 0 or
/// repeated; the saved file is left as it was, also when it is remade from its own rows with
/// `--include`.
#[test]
fn compare_keeps_its_inputs() {
    use ddpg_pixels::agent::Preset;
    use ddpg_pixels::env::ObsMode;
    use ddpg_pixels::train::TrainConfig;
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("r");
    std::fs::create_dir_all(&run_dir).unwrap();
    let cfg = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::State);
    std::fs::write(run_dir.join("config.toml"), toml::to_string(&cfg).unwrap()).unwrap();
    std::fs::write(
        run_dir.join("metrics.jsonl"),
        r#"{"kind":"eval","step":1000,"mean":5.0,"std":0.0,"min":5.0,"max":5.0,"episodes":1,"wall":1.0}"#,
    )
    .unwrap();
    let (r, out) = (run_dir.to_str().unwrap(), tmp.path().join("out"));
    let o = run(&["compare", r, "--at", "1000", "--out", out.to_str().unwrap()]);
    assert_exit(&o, 0, &["return @ 1k"]);
    let saved = out.join("curves.csv");
    let before = std::fs::read(&saved).unwrap();
    for anchor in [&saved, &out] {
        let o = run(&[
            "compare",
            r,
            "--at",
            "1000",
            "--anchor",
            anchor.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_exit(&o, 2, &["which this report would overwrite"]);
    }
    assert_eq!(std::fs::read(&saved).unwrap(), before);
    // `--include` of that curves.csv into its own folder, without run directories: the
    // report is remade from it and the file keeps its rows.
    let o = run(&[
        "compare",
        "--at",
        "1000",
        "--include",
        saved.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_exit(&o, 0, &["One run is included"]);
    assert_eq!(std::fs::read(&saved).unwrap(), before);
    // Neither runs nor an --include: nothing to compare.
    let o = run(&["compare", "--out", out.to_str().unwrap()]);
    assert_exit(&o, 2, &["RUNS"]);
    assert_eq!(std::fs::read(&saved).unwrap(), before);
    for at in ["0,1000", "1000,1000"] {
        let o = run(&["compare", r, "--at", at, "--out", out.to_str().unwrap()]);
        assert_exit(&o, 2, &["must be distinct and above 0"]);
    }
    // A --baseline that names no compared setting is refused before anything is written.
    let md = std::fs::read(out.join("compare.md")).unwrap();
    let baseline = |name: &str| {
        let args = ["compare", r, "--at", "1000", "--baseline", name];
        run(&[&args[..], &["--out", out.to_str().unwrap()]].concat())
    };
    let o = baseline("pixels / default");
    assert_exit(
        &o,
        2,
        &["\"pixels / default\" is none of the compared settings: \"state / default\""],
    );
    assert_eq!(std::fs::read(&saved).unwrap(), before);
    assert_eq!(std::fs::read(out.join("compare.md")).unwrap(), md);
    // The baseline alone: nothing to judge against it, and the report says so.
    let o = baseline("state / default");
    assert_exit(
        &o,
        0,
        &[
            "### Against state / default at 1k env steps",
            "No other setting",
        ],
    );
}

/// Every file under `dir` (relative path -> bytes), but the lock file, which holds the last
/// process id that took the lock.
fn tree(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, d: &Path, out: &mut std::collections::BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                if rel != ddpg_pixels::train::rundir::LOCK_FILE {
                    out.insert(rel, std::fs::read(&p).unwrap());
                }
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// Resumes that must not touch a run: one that is complete (nothing to do, exit 0), one that
/// `--steps` would cut short, one whose checkpoint lost its replay buffer, and one another
/// process holds (its lock taken here as a training process takes it); neither does `--force`
/// overwrite a run in use. Each leaves every file as it was. A run extended by `--steps` then
/// ends at its new end.
#[test]
fn resumes_that_cannot_go_on_leave_the_run_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    copy_of_state_run_1000(&dir);
    let before = tree(&dir);
    let o = run(&["train", "--resume", d]);
    assert_exit(&o, 0, &["is complete at 1000 env steps; nothing to resume"]);
    assert!(tree(&dir) == before, "a complete run's files changed");
    let o = run(&["train", "--resume", d, "--steps", "500"]);
    assert_exit(&o, 2, &["is at env step 1000; --steps 500 would end it"]);
    assert!(tree(&dir) == before, "files changed");

    // The replay buffer missing from a checkpoint that saves it: refused, not an empty replay.
    let replay = dir.join("checkpoints/latest/replay.bin");
    let saved = std::fs::read(&replay).unwrap();
    std::fs::remove_file(&replay).unwrap();
    let o = run(&["train", "--resume", d, "--steps", "1600"]);
    assert_exit(&o, 2, &["replay.bin is missing"]);
    std::fs::write(&replay, saved).unwrap();
    assert!(tree(&dir) == before, "files changed");

    // Another process's lock on the directory.
    {
        use std::os::fd::AsRawFd;
        let lock = std::fs::OpenOptions::new()
            .write(true)
            .open(dir.join(ddpg_pixels::train::rundir::LOCK_FILE))
            .unwrap();
        // SAFETY: flock on a descriptor this test owns; released when it is closed.
        assert_eq!(
            unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) },
            0
        );
        let o = run(&["train", "--resume", d, "--steps", "1600"]);
        assert_exit(&o, 2, &["is in use by another ddpg-pixels process"]);
        let o = run(&[
            "train",
            "cartpole_swingup",
            "--obs",
            "state",
            "--smoke",
            "--out",
            d,
            "--force",
        ]);
        assert_exit(&o, 2, &["is in use by another ddpg-pixels process"]);
        assert!(tree(&dir) == before, "files changed under another's lock");
    }

    // A new run forced over this one but refused once its parts are built (a replay or
    // networks that cannot fit in memory): the old run is left whole, `--force` or not.
    for (set, what) in [
        (
            "agent.replay_capacity=100000000000",
            "use a capacity of at most",
        ),
        (
            "agent.hidden=[500000,500000]",
            "with their gradients, Adam moments and target copies, more than the",
        ),
    ] {
        let o = run(&[
            "train",
            "cartpole_swingup",
            "--obs",
            "state",
            "--smoke",
            "--device",
            "cpu",
            "--out",
            d,
            "--force",
            "--set",
            set,
        ]);
        assert_exit(&o, 2, &[what]);
        assert!(
            tree(&dir) == before,
            "a refused --force run changed the old run"
        );
    }

    // Extended by --steps, the run ends there, and a plain --resume knows it.
    let o = run(&["train", "--resume", d, "--steps", "1600", "--quiet"]);
    assert_exit(&o, 0, &["done: 1600 env steps"]);
    let o = run(&["train", "--resume", d]);
    assert_exit(&o, 0, &["is complete at 1600 env steps"]);

    // Stopped mid-episode, the checkpoint holds the env's state. One whose state does not fit
    // the task is refused as corrupt before anything in the directory changes: no metrics row
    // past the checkpoint dropped, no TensorBoard file added.
    let ck = dir.join("checkpoints/latest/trainer.json");
    let mut st: serde_json::Value = serde_json::from_slice(&std::fs::read(&ck).unwrap()).unwrap();
    assert_eq!(st["env"]["needs_reset"], serde_json::json!(false), "{st}");
    st["env"]["qpos"] = serde_json::json!([0.0]);
    std::fs::write(&ck, serde_json::to_vec(&st).unwrap()).unwrap();
    let mut csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    csv.push_str("eval,1800,,,,,,,1.000,0.000,1.000,1.000,9.0\n");
    std::fs::write(dir.join("metrics.csv"), &csv).unwrap();
    let before = tree(&dir);
    let o = run(&["train", "--resume", d, "--steps", "2000"]);
    assert_exit(&o, 2, &["corrupt checkpoint", "trainer.json: env"]);
    assert!(tree(&dir) == before, "a refused resume changed the run");
}

/// A run's config.toml edited away from what its checkpoints' policy files say (a setting
/// that changes how the policy acts but not the shapes of its weights: the task, the action
/// repeat) is refused by eval, record and resume, naming the key, and leaves the run as it
/// was. Restored, the run evaluates again; an edited training hyperparameter is not refused
/// by eval or resume, nor is a resume whose policy file is damaged.
#[test]
fn a_config_edited_away_from_its_saved_policy_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    copy_of_state_run_1000(&dir);
    let p = dir.join("config.toml");
    let original = std::fs::read_to_string(&p).unwrap();
    assert!(original.contains("action_repeat = 2\n"), "{original}");
    let out = tmp.path().join("videos");
    let o = out.to_str().unwrap();
    for (from, to, key) in [
        (
            "action_repeat = 2\n",
            "action_repeat = 4\n",
            "env.action_repeat is 2 in the saved policy, 4 in config.toml",
        ),
        (
            "task = \"cartpole_swingup\"",
            "task = \"cartpole_balance\"",
            "env.task is \"cartpole_swingup\" in the saved policy, \"cartpole_balance\" in config.toml",
        ),
    ] {
        std::fs::write(&p, original.replace(from, to)).unwrap();
        let before = tree(&dir);
        let task = if from.starts_with("task") {
            "cartpole_balance"
        } else {
            "cartpole_swingup"
        };
        for args in [
            vec!["eval", d, "--episodes", "1"],
            vec!["eval", d, "--checkpoint", "latest", "--episodes", "1"],
            vec!["record", task, "--policy", d, "--episodes", "1", "--out", o],
            vec!["train", "--resume", d, "--steps", "1600"],
        ] {
            let r = run(&args);
            assert_exit(
                &r,
                2,
                &["config.toml does not match the policy saved with", key],
            );
            assert!(tree(&dir) == before, "{args:?} changed the run");
        }
        assert!(!out.exists(), "record wrote videos of a refused policy");
    }
    std::fs::write(&p, &original).unwrap();
    assert_exit(
        &run(&["eval", d, "--episodes", "1"]),
        0,
        &["1 episodes, return"],
    );
    // A training setting: evaluated, and resumed with it.
    assert!(original.contains("actor_lr = 0.001\n"), "{original}");
    std::fs::write(
        &p,
        original.replace("actor_lr = 0.001\n", "actor_lr = 0.002\n"),
    )
    .unwrap();
    assert_exit(
        &run(&["eval", d, "--episodes", "1"]),
        0,
        &["1 episodes, return"],
    );
    // The weights of a resume come from agent.ckpt: a damaged policy file beside it is
    // reported, not a reason to refuse.
    std::fs::write(
        dir.join("checkpoints/latest/policy.safetensors"),
        b"damaged",
    )
    .unwrap();
    let r = run(&["train", "--resume", d, "--steps", "1200", "--quiet"]);
    assert_exit(
        &r,
        0,
        &["done: 1200 env steps", "is not checked against it"],
    );
}

/// A run saved without its replay (`save_replay = false`) resumes with an empty one, says so,
/// and goes on to the end.
#[test]
fn resume_without_a_saved_replay() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    state_run_1000(&dir, &["--set", "save_replay=false"]);
    assert!(!dir.join("checkpoints/latest/replay.bin").exists());
    let o = run(&["train", "--resume", d, "--steps", "1600", "--quiet"]);
    assert_exit(
        &o,
        0,
        &[
            "no replay buffer (save_replay = false)",
            "done: 1600 env steps",
        ],
    );
}

/// A replay that cannot fit in memory: exit 2 with the size needed and a capacity that fits,
/// and no run directory left behind.
#[test]
fn replay_too_large_for_memory_is_refused_up_front() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--set",
        "agent.replay_capacity=100000000000",
        "--out",
        dir.to_str().unwrap(),
        "--quiet",
    ]);
    assert_exit(&o, 2, &["needs", "GB", "use a capacity of at most"]);
    let t = text(&o);
    let fits: u64 = t
        .rsplit("use a capacity of at most ")
        .next()
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no capacity in: {t}"));
    assert!(fits > 1000 && fits < 100_000_000_000, "{fits}");
    assert!(!dir.exists(), "a half-made run directory was left");
}

#[test]
fn record_and_tasks_and_doctor() {
    let tmp = tempfile::tempdir().unwrap();
    let o = run(&["tasks"]);
    assert_exit(&o, 0, &["cartpole_swingup", "cartpole_balance_sparse"]);
    let o = run(&[
        "record",
        "cartpole_swingup",
        "--size",
        "48",
        "--out",
        tmp.path().to_str().unwrap(),
    ]);
    assert_exit(&o, 0, &["episode 0: return"]);
    let (n, w, h) = gif_frames(&tmp.path().join("cartpole_swingup_random_seed0_ep0.gif"));
    assert_eq!((n, w, h), (1001, 48, 48));
    // A policy's videos are named by its run, checkpoint and seed, so that recordings of
    // other policies or seeds stand beside each other.
    let run_dir = tmp.path().join("trained");
    copy_of_state_run_1000(&run_dir);
    for (ck, seed) in [("best", "3"), ("latest", "4")] {
        let policy = run_dir.join("checkpoints").join(ck).join("agent.ckpt");
        let o = run(&[
            "record",
            "cartpole_swingup",
            "--policy",
            policy.to_str().unwrap(),
            "--size",
            "32",
            "--seed",
            seed,
            "--out",
            tmp.path().to_str().unwrap(),
        ]);
        assert_exit(&o, 0, &["episode 0: return"]);
        let gif = tmp.path().join(format!("trained_{ck}_seed{seed}_ep0.gif"));
        assert_eq!(gif_frames(&gif).1, 32, "{}", gif.display());
    }
    let o = run(&["record", "cartpole_swingup", "--size", "0"]);
    assert_exit(&o, 2, &["--size"]);
    let policy_dir = run_dir.to_str().unwrap();
    let o = run(&["doctor"]);
    let auto = if ddpg_pixels::hw::cpu_has_fast_bf16() {
        "precision auto on cpu = bf16"
    } else {
        "precision auto on cpu = fp32"
    };
    assert_exit(
        &o,
        0,
        &[
            "libtorch:  2.13.0",
            auto,
            "MuJoCo:    3.17.0",
            // The renderer is the machine's: llvmpipe here, a GPU's driver elsewhere.
            "GL egl:    ok: context opened and rendered (",
            "GL osmesa: ok: context opened and rendered (",
        ],
    );
    // A MUJOCO_GL that no command would run under is a failed check.
    let o = bin()
        .env("MUJOCO_GL", "vulkan")
        .arg("doctor")
        .output()
        .unwrap();
    assert_exit(&o, 1, &["MUJOCO_GL='vulkan' is not a GL back end"]);
    // Episodes past what an evaluation or recording runs, and a recording whose frames would
    // not fit in memory, are refused before anything runs.
    let o = run(&["eval", policy_dir, "--episodes", "1000000000000"]);
    assert_exit(&o, 2, &["--episodes must be in 1..=100000"]);
    let o = run(&["record", "cartpole_swingup", "--episodes", "1000000"]);
    assert_exit(&o, 2, &["--episodes must be in 1..=100000"]);
    let file = tmp.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    for cmd in ["record", "trace"] {
        let o = run(&[cmd, "cartpole_swingup", "--out", file.to_str().unwrap()]);
        assert_exit(&o, 2, &["is a file, not a directory"]);
    }
    let o = run(&["compare", policy_dir, "--out", file.to_str().unwrap()]);
    assert_exit(&o, 2, &["is a file, not a directory"]);
}

#[test]
fn divergence_stops_with_a_message_and_keeps_the_last_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--obs",
        "state",
        "--smoke",
        "--out",
        d,
        "--quiet",
        "--set",
        "agent.critic_lr=1e30",
        "--set",
        "agent.actor_lr=1e30",
        "--set",
        "agent.warmup_steps=600",
        "--set",
        "checkpoint_every=500",
    ]);
    assert_exit(&o, 1, &["stopped:", "became", "checkpoints/latest"]);
    // the checkpoint saved before the divergence is intact and loads
    let st: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("checkpoints/latest/trainer.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(st["step"], 500);
    let o = run(&["eval", d, "--checkpoint", "latest", "--episodes", "1"]);
    assert_exit(&o, 0, &["return"]);
}

/// Trains cartpole balance from state for 8k env steps (3.5k updates of batch 256 after the
/// warm-up, one libtorch thread) with the critic heads' LayerNorm, the heads reading the state
/// itself, rewards unscaled, 1000 env steps of warm-up, the exploration std decaying from 1.0
/// to 0.1, learning rates of 3e-4 and `extra` settings, and checks that it learned: the
/// evaluation at 8k and the last three training episodes must be far above what a random or
/// an initial policy earns on balance (150-350). These settings balance in about 6k env steps;
/// the state default's warm-up alone (20k env steps of random actions) is longer than the
/// test, so they keep it short.
fn learns_balance_from_state(extra: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut args = vec![
        "train",
        "cartpole_balance",
        "--obs",
        "state",
        "--steps",
        "8000",
        "--out",
        dir.to_str().unwrap(),
        "--quiet",
        "--set",
        "threads=1",
        "--set",
        "agent.critic_layer_norm=true",
        "--set",
        "agent.state_trunk=false",
        "--set",
        "agent.reward_scale=1",
        "--set",
        "agent.warmup_steps=1000",
        "--set",
        "agent.std_start=1.0",
        "--set",
        "agent.std_end=0.1",
        "--set",
        "agent.actor_lr=3e-4",
        "--set",
        "agent.critic_lr=3e-4",
        "--set",
        "eval_every=8000",
        "--set",
        "eval_episodes=3",
        "--set",
        "video_every=0",
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert_exit(&o, 0, &["done: 8000 env steps"]);
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let col = |l: &str, i: usize| l.split(',').nth(i).unwrap().parse::<f64>().unwrap();
    let eval = csv
        .lines()
        .find(|l| l.starts_with("eval,8000,"))
        .map(|l| col(l, 8))
        .unwrap();
    let train: Vec<f64> = csv
        .lines()
        .filter(|l| l.starts_with("train,"))
        .map(|l| col(l, 3))
        .collect();
    let last3 = train[train.len() - 3..].iter().sum::<f64>() / 3.0;
    assert!(eval > 700.0, "eval return {eval}\n{csv}");
    assert!(last3 > 500.0, "last training returns {last3}\n{csv}");
}

/// The training loop as a user runs it (env, replay, trainer, evaluation) learns: cartpole
/// balance from state, the default sequential loop, which is bit-reproducible.
#[test]
fn the_training_loop_learns_balance_from_state() {
    learns_balance_from_state(&[]);
}

/// The loop with the actor thread learns, and the actor acts with the learner's fresh weights
/// (the training episodes' returns come from the actor's policy, the evaluation from the
/// learner's). How often the actor takes fresh weights depends on the two threads' timing, so
/// the run is not reproducible and this test is left out of `make test`: `make test-timing`
/// runs it.
#[test]
#[ignore = "depends on thread timing; run it with `make test-timing`"]
fn actor_thread_learns_balance_from_state() {
    learns_balance_from_state(&["--set", "actor_thread=true"]);
}

/// metrics.csv without its wall-clock columns (fps, wall).
fn metrics_without_wall_clock(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != 7 && *i != 12)
                .map(|(_, f)| f)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// Runs `a` and `b` are the same run: the same metrics.csv (wall-clock aside; more than the
/// header and a few rows) and the same `files` of their latest checkpoints, byte for byte.
/// `context` ends each failure's message.
fn assert_same_run(a: &Path, b: &Path, files: &[&str], context: &str) {
    let (ma, mb) = (metrics_without_wall_clock(a), metrics_without_wall_clock(b));
    assert!(ma.len() > 4, "{ma:?}");
    for (i, (x, y)) in ma.iter().zip(&mb).enumerate() {
        assert_eq!(x, y, "metrics.csv line {i} differs{context}");
    }
    assert_eq!(ma.len(), mb.len(), "metrics.csv lengths differ{context}");
    for f in files {
        let read = |d: &Path| std::fs::read(d.join("checkpoints/latest").join(f)).unwrap();
        assert!(read(a) == read(b), "the final {f} differs{context}");
    }
}

/// A run stopped at 1500 env steps and resumed to 3000 is the same run as one that went to
/// 3000 in one go: the same metrics (wall-clock aside) and the same final agent checkpoint,
/// byte for byte. The stop falls inside an episode, whose losses span it.
#[test]
fn resume_continues_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("once"), tmp.path().join("twice"));
    let common = [
        "--obs",
        "state",
        "--seed",
        "3",
        "--quiet",
        "--set",
        "eval_every=1500",
        "--set",
        "eval_episodes=2",
        "--set",
        "video_every=0",
        "--set",
        "threads=1",
        "--set",
        "agent.warmup_steps=500",
        // A small agent: what is checked is the resume, not the network.
        "--set",
        "agent.hidden=[64, 64]",
        "--set",
        "agent.batch_size=32",
    ];
    let train = |dir: &Path, steps: &str| {
        let mut args = vec!["train", "cartpole_swingup", "--steps", steps, "--out"];
        args.push(dir.to_str().unwrap());
        args.extend_from_slice(&common);
        let o = run(&args);
        assert_exit(&o, 0, &[&format!("done: {steps} env steps")]);
    };
    train(&a, "3000");
    train(&b, "1500");
    let o = run(&[
        "train",
        "--resume",
        b.to_str().unwrap(),
        "--steps",
        "3000",
        "--quiet",
    ]);
    assert_exit(
        &o,
        0,
        &["from env step 1500 of 3000", "done: 3000 env steps"],
    );
    assert_same_run(&a, &b, &["agent.ckpt"], "");
}

/// A tiny pixel run stopped by SIGINT inside an episode and resumed is the same run as one
/// that went straight through: the same metrics (wall-clock aside), the same final agent
/// checkpoint and replay, byte for byte, wherever the signal landed.
#[test]
fn a_pixel_run_stopped_by_sigint_resumes_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("once"), tmp.path().join("twice"));
    let mut common = vec![
        "train",
        "cartpole_swingup",
        "--steps",
        "4000",
        "--seed",
        "5",
        "--quiet",
        "--set",
        "eval_every=2000",
        "--set",
        "eval_episodes=1",
        "--set",
        "video_every=0",
        "--set",
        "threads=1",
        "--set",
        "agent.warmup_steps=800",
        "--precision",
        "fp32",
    ];
    common.extend(TINY_PIXELS);
    let args = |dir: &Path| {
        let mut v: Vec<String> = common.iter().map(|s| s.to_string()).collect();
        v.extend(["--out".to_string(), dir.to_str().unwrap().to_string()]);
        v
    };
    let o = bin().args(args(&a)).output().unwrap();
    assert_exit(&o, 0, &["done: 4000 env steps"]);
    // Stops the run once its first episode is logged (env step 1000) and a little after: it is
    // then inside its second episode, whose agent steps are 8 env steps each. A busy machine
    // can leave it at the episode's boundary when the signal lands; then it is stopped again,
    // from the start.
    let stop = || {
        let child = bin()
            .args(args(&b))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while !std::fs::read_to_string(b.join("metrics.csv")).is_ok_and(|c| c.lines().count() >= 2)
        {
            assert!(t0.elapsed() < Duration::from_secs(600), "no progress");
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(300));
        // SAFETY: sending a signal to our own child.
        unsafe { libc_kill(child.id() as i32, 2) };
        let out = child.wait_with_output().unwrap();
        assert_exit(&out, 0, &["interrupted at env step"]);
        let trainer = b.join("checkpoints/latest/trainer.json");
        let st: serde_json::Value =
            serde_json::from_slice(&std::fs::read(trainer).unwrap()).unwrap();
        st["step"].as_u64().unwrap()
    };
    let mut at = stop();
    for _ in 0..3 {
        if !at.is_multiple_of(1000) {
            break;
        }
        std::fs::remove_dir_all(&b).unwrap();
        at = stop();
    }
    assert!(
        (1000..4000).contains(&at) && !at.is_multiple_of(1000),
        "stopped at {at}"
    );
    let o = run(&["train", "--resume", b.to_str().unwrap(), "--quiet"]);
    assert_exit(
        &o,
        0,
        &[
            &format!("from env step {at} of 4000"),
            "done: 4000 env steps",
        ],
    );
    assert_same_run(
        &a,
        &b,
        &["agent.ckpt", "replay.bin"],
        &format!(" (stopped at {at})"),
    );
}

#[test]
fn trace_writes_the_states_the_env_goes_through() {
    use ddpg_pixels::env::{Env, EnvConfig, ObsMode};
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("t");
    let o = run(&[
        "trace",
        "cartpole_swingup",
        "--steps",
        "30",
        "--frames",
        "0,30,99",
        "--seed",
        "4",
        "--gl",
        "osmesa",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_exit(&o, 0, &["30 env steps of cartpole_swingup"]);
    let json = std::fs::read_to_string(out.join("trace.json")).unwrap();
    let tr: serde_json::Value = serde_json::from_str(&json).unwrap();
    let rows = |k: &str| -> Vec<Vec<f64>> {
        tr[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                r.as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect()
            })
            .collect()
    };
    let actions = rows("actions");
    assert_eq!(actions.len(), 30);
    assert!(actions.iter().flatten().all(|a| (-1.0..=1.0).contains(a)));
    assert_eq!(tr["frame_steps"], serde_json::json!([0, 30]));
    let ngeom = tr["model"]["geom_pos"].as_array().unwrap().len();
    assert!(
        ngeom > 0 && ngeom.is_multiple_of(3),
        "geom_pos has {ngeom} numbers"
    );

    // The same env, stepped with the recorded actions, goes through the recorded states.
    let mut env = Env::new(EnvConfig {
        task: "cartpole_swingup".into(),
        obs: ObsMode::State,
        action_repeat: 1,
        ..EnvConfig::default()
    })
    .unwrap();
    env.reset(Some(4)).unwrap();
    let start: Vec<f64> = tr["start"]["qpos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(start.len(), env.qpos().len(), "start qpos");
    assert!(
        env.qpos()
            .iter()
            .zip(&start)
            .all(|(a, b)| (a - b).abs() < 1e-12)
    );
    let (qpos, rewards) = (rows("qpos"), tr["reward"].as_array().unwrap().clone());
    assert_eq!((qpos.len(), rewards.len()), (30, 30), "trace rows");
    for (t, a) in actions.iter().enumerate() {
        let a: Vec<f32> = a.iter().map(|&v| v as f32).collect();
        let ts = env.step(&a).unwrap();
        // JSON text keeps 17 digits; its parse may land one ulp away.
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
        assert_eq!(qpos[t].len(), env.qpos().len(), "step {}: qpos row", t + 1);
        assert!(
            env.qpos().iter().zip(&qpos[t]).all(|(&a, &b)| close(a, b)),
            "step {}: {:?} vs {:?}",
            t + 1,
            env.qpos(),
            qpos[t]
        );
        assert!(
            close(ts.reward, rewards[t].as_f64().unwrap()),
            "step {}",
            t + 1
        );
    }

    // Frames: raw 64x64 RGB at the asked steps within the episode, and the pole moved.
    let f0 = std::fs::read(out.join("frame_0000.rgb")).unwrap();
    let f30 = std::fs::read(out.join("frame_0030.rgb")).unwrap();
    assert_eq!((f0.len(), f30.len()), (64 * 64 * 3, 64 * 64 * 3));
    assert_ne!(f0, f30);
    assert!(!out.join("frame_0099.rgb").exists());

    // Same seed, same trace.
    let out2 = tmp.path().join("t2");
    let o = run(&[
        "trace",
        "cartpole_swingup",
        "--steps",
        "30",
        "--seed",
        "4",
        "--gl",
        "osmesa",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_exit(&o, 0, &[]);
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out2.join("trace.json")).unwrap()).unwrap();
    assert_eq!(again["qpos"], tr["qpos"]);

    let o = run(&[
        "trace",
        "cartpole_swingdown",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_exit(&o, 2, &["unknown task 'cartpole_swingdown'"]);
    let o = run(&[
        "trace",
        "cartpole_swingup",
        "--steps",
        "0",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_exit(&o, 2, &["--steps must be at least 1"]);

    // A given start state replaces the reset's: the pole upright and still (cartpole's qpos
    // is cart position, pole angle), so the first reward is the upright one; a wrong length
    // is refused.
    let o = run(&[
        "trace",
        "cartpole_swingup",
        "--steps",
        "1",
        "--frames",
        "0",
        "--qpos",
        "0.1,0",
        "--qvel",
        "0,0",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_exit(&o, 0, &[]);
    let up: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out2.join("trace.json")).unwrap()).unwrap();
    assert_eq!(up["start"]["qpos"], serde_json::json!([0.1, 0.0]));
    assert_eq!(up["start"]["qvel"], serde_json::json!([0.0, 0.0]));
    let r0 = up["reward"][0].as_f64().unwrap();
    assert!(r0 > 0.9, "upright start, reward {r0}");
    let o = run(&[
        "trace",
        "cartpole_swingup",
        "--qpos",
        "0,0,0",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_exit(&o, 2, &["--qpos/--qvel", "2 qpos"]);
    let o = run(&[
        "trace",
        "cartpole_swingup",
        "--qpos",
        "0.1,NaN",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_exit(&o, 2, &["--qpos/--qvel: NaN is not a finite number"]);

    // A trace refused for its start state leaves the earlier trace in that folder whole.
    let kept = tree(&out);
    for bad in ["0,0,0", "0.1,inf"] {
        let o = run(&[
            "trace",
            "cartpole_swingup",
            "--qpos",
            bad,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_exit(&o, 2, &["--qpos/--qvel"]);
        assert!(tree(&out) == kept, "a refused trace changed the folder");
    }

    // A new trace into the first one's folder leaves none of its frames behind.
    assert!(out.join("frame_0030.rgb").is_file());
    let o = run(&[
        "trace",
        "cartpole_swingup",
        "--steps",
        "1",
        "--frames",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_exit(&o, 0, &[]);
    assert!(out.join("frame_0000.rgb").is_file());
    assert!(
        !out.join("frame_0030.rgb").exists(),
        "an old frame was left"
    );
}

/// At the default `threads = 0` a run gives its libtorch threads up to other processes: with
/// a busy process on every core it updates with one thread (summary.json's `threads` range).
/// It spins every core for its length, slowing every test beside it, so it runs with the
/// timing tests (`make test-timing`); the poll's arithmetic is tested on given readings in
/// `hw`.
#[test]
#[ignore = "spins every core; run with `make test-timing`"]
fn a_busy_machine_takes_threads_away() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cores < 2 {
        // With one core the run starts at one thread: nothing could be taken away.
        eprintln!("a_busy_machine_takes_threads_away: not checked on a machine with one core");
        return;
    }
    let mut spinners: Vec<std::process::Child> = (0..cores)
        .map(|_| {
            std::process::Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .spawn()
                .unwrap()
        })
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    // Without the harness's one-thread setting: libtorch's own default, one thread per core.
    let o = bin()
        .env_remove("OMP_NUM_THREADS")
        .env_remove("OMP_WAIT_POLICY")
        .args([
            "train",
            "cartpole_balance",
            "--obs",
            "state",
            "--steps",
            "2500",
            "--out",
            dir.to_str().unwrap(),
            "--quiet",
            "--set",
            "eval_every=2500",
            "--set",
            "eval_episodes=1",
            "--set",
            "video_every=0",
            "--set",
            "agent.batch_size=32",
        ])
        .output()
        .expect("binary runs");
    for c in &mut spinners {
        let _ = c.kill();
        let _ = c.wait();
    }
    assert_exit(&o, 0, &["done: 2500 env steps"]);
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    let (lo, hi) = (
        s["threads"][0].as_u64().unwrap(),
        s["threads"][1].as_u64().unwrap(),
    );
    assert_eq!(lo, 1, "{s}");
    assert!(hi >= lo && hi as usize <= cores.max(1), "{s}");
}

/// A run directory written under the earlier names of two keys, `env.quality` (now `env.look`)
/// in config.toml and the env snapshot's `physics_steps` (now `env_steps`) in a mid-episode
/// checkpoint, still evaluates and resumes.
#[test]
fn run_directories_with_earlier_key_names_still_load() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    // 1500 env steps: the last checkpoint is half way through the second episode.
    let o = run(&[
        "train",
        "cartpole_swingup",
        "--obs",
        "state",
        "--smoke",
        "--out",
        d,
        "--quiet",
        "--set",
        "steps=1500",
        "--set",
        "eval_every=1500",
        "--set",
        "checkpoint_every=1500",
    ]);
    assert_exit(&o, 0, &["done: 1500 env steps"]);
    let p = dir.join("config.toml");
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains("\nlook = \""), "{text}");
    std::fs::write(&p, text.replace("\nlook = \"", "\nquality = \"")).unwrap();
    let trainer = dir.join("checkpoints/latest/trainer.json");
    let state = std::fs::read_to_string(&trainer).unwrap();
    assert!(state.contains("\"env_steps\""), "no env snapshot: {state}");
    std::fs::write(
        &trainer,
        state.replace("\"env_steps\"", "\"physics_steps\""),
    )
    .unwrap();
    assert_exit(&run(&["eval", d, "--episodes", "1"]), 0, &["return"]);
    assert_exit(
        &run(&["eval", d, "--checkpoint", "latest", "--episodes", "1"]),
        0,
        &["return"],
    );
    assert_exit(
        &run(&["train", "--resume", d, "--steps", "2000", "--quiet"]),
        0,
        &["done: 2000 env steps"],
    );
}
