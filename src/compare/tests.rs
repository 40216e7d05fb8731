use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::anchors::*;
use super::csv::*;
use super::group::*;
use super::report::*;
use super::saved::*;
use super::*;
use crate::agent::Preset;
use crate::env::ObsMode;
use crate::render::GlChoice;
use crate::train::RunDir;
use crate::train::config::TrainConfig;

#[test]
fn group_labels_name_what_differs_from_the_preset() {
    let mut c = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::Pixels);
    assert_eq!(group_label(&c), "pixels / default");
    // Seeds, lengths and threads do not change the group; nor does the GL back end.
    c.seed = 7;
    c.steps = 5;
    c.threads = 1;
    c.env.gl = GlChoice::Osmesa;
    assert_eq!(group_label(&c), "pixels / default");
    // The look the preset's `auto` picked, as the run's config.toml records it.
    c.env.look = crate::render::RenderLook::Cheap;
    assert_eq!(group_label(&c), "pixels / default");
    let mut dmc = TrainConfig::preset(Preset::Default, "cartpole_swingup", ObsMode::Pixels);
    dmc.env.look = crate::render::RenderLook::Dmc;
    assert_eq!(group_label(&dmc), "pixels / default");
    c.agent.precision = crate::agent::Precision::Fp32;
    c.agent.augment = false;
    assert_eq!(
        group_label(&c),
        "pixels / default (agent.augment=false, agent.precision=fp32)"
    );
    c.env.action_repeat = 4;
    assert!(group_label(&c).ends_with("env.action_repeat=4)"));
    c.updates_per_step = 2;
    assert!(group_label(&c).starts_with("pixels / default (updates_per_step=2, agent."));
    c.actor_thread = true;
    assert!(group_label(&c).contains("updates_per_step=2, actor_thread=true, agent."));
    let s = TrainConfig::preset(Preset::Paper, "cartpole_swingup", ObsMode::State);
    assert_eq!(group_label(&s), "state / paper");
}

/// A hand-written run directory: config.toml of `obs`/default with `seed`, and eval rows
/// (step, mean) in metrics.jsonl.
fn fake_run(root: &Path, name: &str, obs: ObsMode, seed: u64, evals: &[(u64, f64)]) -> PathBuf {
    fake_task_run(root, name, "cartpole_swingup", obs, seed, evals)
}

fn fake_task_run(
    root: &Path,
    name: &str,
    task: &str,
    obs: ObsMode,
    seed: u64,
    evals: &[(u64, f64)],
) -> PathBuf {
    let d = root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    let mut c = TrainConfig::preset(Preset::Default, task, obs);
    c.seed = seed;
    let run = RunDir::unlocked(&d);
    std::fs::write(run.config_file(), toml::to_string(&c.to_toml()).unwrap()).unwrap();
    let lines: Vec<String> = evals
        .iter()
        .map(|(s, m)| {
            serde_json::json!({"kind": "eval", "step": s, "mean": m, "std": 1.0, "min": m,
                "max": m, "episodes": 10, "wall": 1.0})
            .to_string()
        })
        .collect();
    std::fs::write(run.metrics().jsonl, lines.join("\n") + "\n").unwrap();
    d
}

/// A run listed twice, by the same or another path, or a path that does not exist, is an
/// input error; so is an anchor row that does not read (it is never dropped quietly).
#[test]
fn runs_count_once_and_anchor_rows_must_read() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let a = fake_run(root, "a", ObsMode::Pixels, 1, &[(1000, 5.0)]);
    let b = fake_run(root, "b", ObsMode::Pixels, 2, &[(1000, 7.0)]);
    assert_eq!(
        expand_run_dirs(&[a.clone(), b.clone()]).unwrap(),
        [a.clone(), b.clone()]
    );
    for twice in [
        vec![a.clone(), a.clone()],
        vec![a.clone(), root.join("./a")],
        vec![root.to_path_buf(), b.clone()],
    ] {
        let e = expand_run_dirs(&twice).unwrap_err().to_string();
        assert!(e.contains("is given twice"), "{twice:?}: {e}");
    }
    let e = expand_run_dirs(&[root.join("nope")])
        .unwrap_err()
        .to_string();
    assert!(e.contains("does not exist"), "{e}");

    let csv = root.join("anchor.csv");
    let head = "agent,frame,episode_reward\n";
    std::fs::write(&csv, format!("{head}x,1000,5\n\nx,2000,6\n")).unwrap();
    assert_eq!(read_anchors(&csv).unwrap()[0].seeds[0].len(), 2);
    for (row, what) in [
        ("x,30O,5", "frame '30O' is not a finite number"),
        ("x,1000,x", "episode_reward 'x' is not a finite number"),
        ("x,1000,NaN", "episode_reward 'NaN' is not a finite number"),
        ("x,-5,1", "negative frame"),
        ("x,1000", "no episode_reward"),
    ] {
        std::fs::write(&csv, format!("{head}x,500,1\n{row}\n")).unwrap();
        let e = read_anchors(&csv).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains(what), "{row}: {e}");
    }
    // The columns in another order: a row without its agent (or a blank one), or without
    // its task, is an error too.
    let head = "frame,episode_reward,agent,task\n";
    for (row, what) in [
        ("2000,500", "no agent"),
        ("2000,500,,cartpole_swingup", "no agent"),
        ("2000,500,x", "no task"),
    ] {
        std::fs::write(&csv, format!("{head}1000,4,x,cartpole_swingup\n{row}\n")).unwrap();
        let e = read_anchors(&csv).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains(what), "{row}: {e}");
    }
    // Rows of a task this program does not have are left out (published files hold every
    // task of the suite); dm_control's name for ball in cup reads as ours.
    std::fs::write(
        &csv,
        format!("{head}1000,4,x,cup_catch\n1000,9,x,humanoid_run\n"),
    )
    .unwrap();
    let anchors = read_anchors(&csv).unwrap();
    assert_eq!(anchors.len(), 1);
    assert_eq!(anchors[0].task.as_deref(), Some("ball_in_cup_catch"));
    std::fs::write(&csv, format!("{head}1000,9,x,humanoid_run\n")).unwrap();
    let e = read_anchors(&csv).unwrap_err().to_string();
    assert!(e.contains("no rows"), "{e}");
    assert_eq!(
        [step_label(100_000), step_label(1500), step_label(300)],
        ["100k", "1500", "300"]
    );
}

/// A group label with commas (several settings off the preset) and quotes survives the
/// round trip through `curves.csv` as a saved result.
#[test]
fn labels_with_commas_read_back_from_curves_csv() {
    for s in ["plain", "a (x=1, y=2)", "say \"hi\", twice", ""] {
        assert_eq!(csv_fields(&format!("1,{},2", csv_field(s))), ["1", s, "2"]);
    }
    assert_eq!(csv_fields("a,,b"), ["a", "", "b"]);
    let tmp = tempfile::tempdir().unwrap();
    let d = fake_run(
        tmp.path(),
        "r",
        ObsMode::Pixels,
        3,
        &[(1000, 5.0), (2000, 9.5)],
    );
    let run = RunDir::unlocked(&d);
    let mut c = run.read_config().unwrap();
    c.agent.augment = false;
    c.agent.precision = crate::agent::Precision::Fp32;
    std::fs::write(run.config_file(), toml::to_string(&c.to_toml()).unwrap()).unwrap();
    let label = "pixels / default (agent.augment=false, agent.precision=fp32)";
    let cmp = Comparison::of_runs(vec![(d, c)]).unwrap();
    let csv = tmp.path().join("curves.csv");
    std::fs::write(&csv, cmp.curves_csv()).unwrap();
    let saved = read_anchors(&csv).unwrap();
    assert_eq!(saved.len(), 1, "{saved:?}");
    assert_eq!(saved[0].agent, label);
    assert_eq!(saved[0].task.as_deref(), Some("cartpole_swingup"));
    assert_eq!(saved[0].seeds, [BTreeMap::from([(1000, 5.0), (2000, 9.5)])]);
}

#[test]
fn runs_of_several_tasks_get_one_table_per_task() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let mut runs = Vec::new();
    for (i, (task, obs, score)) in [
        ("cartpole_swingup", ObsMode::Pixels, 500.0),
        ("cartpole_swingup", ObsMode::State, 800.0),
        ("walker_walk", ObsMode::Pixels, 300.0),
    ]
    .into_iter()
    .enumerate()
    {
        let d = fake_task_run(root, &format!("r{i}"), task, obs, 1, &[(100_000, score)]);
        let cfg = RunDir::unlocked(&d).read_config().unwrap();
        runs.push((d, cfg));
    }
    let cmp = Comparison::of_runs(runs).unwrap();
    let md = cmp.markdown(&[100_000], &[]);
    let cart = md.find("### cartpole_swingup").expect("cartpole heading");
    let walker = md.find("### walker_walk").expect("walker heading");
    assert!(cart < walker, "{md}");
    // The per-task tables follow the overview.
    let (cart_part, walker_part) = md[cart..].split_at(walker - cart);
    assert!(md[..cart].contains("### Return at 100k env steps"), "{md}");
    assert!(
        cart_part.contains("| pixels / default | 1 | 500 (500)"),
        "{md}"
    );
    assert!(
        cart_part.contains("| state / default | 1 | 800 (800)"),
        "{md}"
    );
    assert!(!cart_part.contains("300"), "{md}");
    assert!(
        walker_part.contains("| pixels / default | 1 | 300 (300)"),
        "{md}"
    );
    assert!(!walker_part.contains("800"), "{md}");
    assert_eq!(md.matches("| runs | seeds |").count(), 2, "{md}");
    // One task: one table, no heading.
    let one = Comparison {
        groups: cmp
            .groups
            .clone()
            .into_iter()
            .filter(|(_, g)| g.task == "walker_walk")
            .collect(),
        tasks: ["walker_walk".to_string()].into(),
        saved: 0,
    };
    let md = one.markdown(&[100_000], &[]);
    assert!(
        !md.contains("###") && md.matches("| runs | seeds |").count() == 1,
        "{md}"
    );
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
    let group = |names: &[usize]| RunGroup {
        label: "g".into(),
        task: "cartpole_swingup".into(),
        setting: "g".into(),
        runs: names
            .iter()
            .map(|&i| {
                let jsonl = RunDir::unlocked(&runs[i]).metrics().jsonl;
                let rows = crate::report::read_eval_rows(&jsonl).unwrap();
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
    assert_eq!(c.label, "ours: g (3 seeds)");
    assert_eq!(group_curve(&group(&[3])).label, "ours: g (1 seed)");
    // An anchor CSV: means over its seeds per frame, sample std.
    let csv = tmp.path().join("anchor.csv");
    std::fs::write(
        &csv,
        "frame,episode_reward,agent,seed\n0,10,drq,1\n0,20,drq,2\n100,30,drq,1\n100,50,drq,2\n",
    )
    .unwrap();
    let a = read_anchors(&csv).unwrap();
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].task, None);
    let c = a[0].curve();
    assert_eq!(c.points[0], (0.0, 15.0, 50f64.sqrt()));
    assert_eq!(c.points[1], (100.0, 40.0, 200f64.sqrt()));
    std::fs::write(&csv, "frame,reward\n0,1\n").unwrap();
    assert!(matches!(read_anchors(&csv), Err(CompareError::Input(_))));
    // compare over the sweep's root: two groups, the table's numbers.
    let out = tmp.path().join("out");
    crate::cli::compare(&crate::cli::CompareArgs {
        runs: vec![root.clone()],
        at: vec![10_000, 100_000],
        anchor: vec![],
        baseline: None,
        include: vec![],
        out: out.clone(),
    })
    .unwrap();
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
            .any(|l| l.starts_with("| state / default | 1 | 300 (300)")),
        "{md}"
    );
    assert!(md.contains("sample standard deviation"), "{md}");
    assert!(
        !md.contains("Over tasks") && !md.contains("Published"),
        "{md}"
    );

    // That curves.csv read back as a saved result gives the same rows as the runs did.
    let saved = read_anchors(&out.join("curves.csv")).unwrap();
    assert_eq!(saved.len(), 2, "{saved:?}");
    assert!(saved.iter().all(|a| a.source == AnchorSource::Saved));
    assert_eq!(saved[0].name(), "pixels / default (saved)");
    assert_eq!(saved[0].task.as_deref(), Some("cartpole_swingup"));
    let out2 = tmp.path().join("out2");
    crate::cli::compare(&crate::cli::CompareArgs {
        runs: vec![runs[3].clone()],
        at: vec![10_000, 100_000],
        anchor: vec![out.join("curves.csv")],
        baseline: None,
        include: vec![],
        out: out2.clone(),
    })
    .unwrap();
    let md2 = std::fs::read_to_string(out2.join("compare.md")).unwrap();
    let row = md2
        .lines()
        .find(|l| l.starts_with("| pixels / default (saved) |"))
        .unwrap_or_else(|| panic!("{md2}"));
    assert!(
        row.contains("| 3 | 110 ± 10 (100, 120, 110) | 110 [100, 120] |"),
        "{row}"
    );
    assert!(row.contains("| 600 ± 141 (700, 500) |"), "{row}");
    assert!(md2.contains(" Saved rows: "), "{md2}");
    // A curves.csv without a task column stands beside every task's runs.
    let old = tmp.path().join("old.csv");
    std::fs::write(
        &old,
        "group,seed,run,env_step,eval_return_mean,eval_return_std\n\
         pixels / default,1,r1,100000,700,5\npixels / default,2,r2,100000,500,5\n",
    )
    .unwrap();
    let a = read_anchors(&old).unwrap();
    assert_eq!((a.len(), a[0].task.clone()), (1, None));
    assert_eq!(a[0].value_at(100_000).unwrap().values, vec![700.0, 500.0]);
}

#[test]
fn anchors_of_a_folder_stand_beside_their_own_tasks() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("runs");
    for (name, task, obs, seed, score) in [
        ("c1", "cartpole_swingup", ObsMode::Pixels, 1, 600.0),
        ("c2", "cartpole_swingup", ObsMode::Pixels, 2, 800.0),
        ("w1", "walker_walk", ObsMode::Pixels, 1, 300.0),
        ("w1s", "walker_walk", ObsMode::State, 1, 900.0),
    ] {
        fake_task_run(&root, name, task, obs, seed, &[(100_000, score)]);
    }
    let anchors = tmp.path().join("anchors");
    std::fs::create_dir_all(&anchors).unwrap();
    std::fs::write(
        anchors.join("a.csv"),
        ",agent,task,seed,frame,episode_reward\n\
         0,DrQ-v2,cartpole_swingup,1,100000,700\n\
         1,DrQ-v2,cartpole_swingup,2,100000,900\n\
         2,DrQ-v2,walker_walk,1,100000,100\n\
         3,DrQ-v2,walker_walk,2,100000,300\n",
    )
    .unwrap();
    std::fs::write(
        anchors.join("b.csv"),
        "agent,task,frame,episode_reward\nDrQ-v2,cheetah_run,100000,5\n",
    )
    .unwrap();
    std::fs::write(anchors.join("notes.txt"), "not a csv").unwrap();
    // DrQ-v2's name for ball_in_cup_catch.
    std::fs::write(
        anchors.join("c.csv"),
        "agent,task,frame,episode_reward\nDrQ-v2,cup_catch,100000,7\n",
    )
    .unwrap();
    let read = read_anchors(&anchors).unwrap();
    assert_eq!(read.len(), 4, "one anchor per agent and task: {read:?}");
    assert!(read[3].applies_to("ball_in_cup_catch"), "{read:?}");
    assert!(read[0].applies_to("cartpole_swingup") && !read[0].applies_to("walker_walk"));
    // 101k is 1k after the 100k rows, within 101k / 20; 50k has none.
    assert_eq!(
        read[0].value_at(101_000).unwrap().values,
        vec![700.0, 900.0]
    );
    assert!(read[0].value_at(50_000).is_none());

    let out = tmp.path().join("out");
    crate::cli::compare(&crate::cli::CompareArgs {
        runs: vec![root],
        at: vec![100_000],
        anchor: vec![anchors.clone()],
        baseline: None,
        include: vec![],
        out: out.clone(),
    })
    .unwrap();
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    let line = |start: &str| {
        md.lines()
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("no line {start}: {md}"))
            .to_string()
    };
    // The overview: a column per setting and per published agent; cheetah has no runs.
    assert!(
        md.contains(
            "| task | ours: pixels / default | ours: state / default | DrQ-v2 (published) |"
        ),
        "{md}"
    );
    assert_eq!(
        line("| cartpole_swingup |"),
        "| cartpole_swingup | 700 ± 141 (2) | - | 800 ± 141 (2) |"
    );
    assert_eq!(
        line("| walker_walk |"),
        "| walker_walk | 300 (1) | 900 (1) | 200 ± 141 (2) |"
    );
    assert!(!md.contains("cheetah"), "{md}");
    assert!(
        md.contains(" Over tasks, ") && md.contains(" Published rows: "),
        "{md}"
    );
    // IQM over tasks pools the seeds: pixels (600, 800, 300) is below 4 scores, so the
    // mean 567; DrQ-v2 (700, 900, 100, 300) cuts one at each end: (300 + 700) / 2.
    let iqm = line("| IQM over tasks");
    assert!(iqm.contains("| 567 ["), "{iqm}");
    // A column with one seed per task has no interval to give.
    assert!(
        iqm.contains("(2 tasks) | 900 (one seed: no interval) (1 task) | 500 ["),
        "{iqm}"
    );
    // Per task, the published row has the seeds' values at the step.
    let (cart, walker) = md.split_at(md.find("### walker_walk").unwrap());
    assert!(
        cart.contains(
            "| DrQ-v2 (published) | 2 | 800 ± 141 (700, 900) | 800 [700, 900] | - | - | - | - |"
        ),
        "{md}"
    );
    assert!(
        walker.contains("| DrQ-v2 (published) | 2 | 200 ± 141 (100, 300) |"),
        "{md}"
    );
    // One plot per task, none for the task without runs.
    assert!(out.join("compare_cartpole_swingup.png").is_file());
    assert!(out.join("compare_walker_walk.png").is_file());
    assert!(!out.join("compare.png").exists());
    assert!(!out.join("compare_cheetah_run.png").exists());
    // The curves.csv of runs of several tasks reads back per task, named by the setting.
    let saved = read_anchors(&out.join("curves.csv")).unwrap();
    let names: Vec<(String, Option<String>)> =
        saved.iter().map(|a| (a.name(), a.task.clone())).collect();
    assert_eq!(
        names,
        [
            ("pixels / default (saved)", "cartpole_swingup"),
            ("pixels / default (saved)", "walker_walk"),
            ("state / default (saved)", "walker_walk"),
        ]
        .map(|(n, t)| (n.to_string(), Some(t.to_string())))
    );
    assert_eq!(
        saved[0].value_at(100_000).unwrap().values,
        vec![600.0, 800.0]
    );
    // A folder without CSVs is bad input.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert!(matches!(read_anchors(&empty), Err(CompareError::Input(_))));
}

/// `--include`: the runs of an earlier compare's curves.csv join the groups of their task
/// and setting beside run directories, bring their tasks, count once, and the report can
/// replace the file it included without losing a row.
#[test]
fn included_runs_join_their_groups() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let c1 = fake_task_run(
        root,
        "c1",
        "cartpole_swingup",
        ObsMode::Pixels,
        1,
        &[(50_000, 300.0), (100_000, 600.0)],
    );
    let w1 = fake_task_run(
        root,
        "w1",
        "walker_walk",
        ObsMode::State,
        1,
        &[(100_000, 900.0)],
    );
    let c2 = fake_task_run(
        root,
        "c2",
        "cartpole_swingup",
        ObsMode::Pixels,
        2,
        &[(50_000, 500.0), (100_000, 800.0)],
    );
    let args = |runs: Vec<PathBuf>, include: Vec<PathBuf>, out: &Path| crate::cli::CompareArgs {
        runs,
        at: vec![50_000, 100_000],
        anchor: vec![],
        baseline: None,
        include,
        out: out.to_path_buf(),
    };
    std::fs::write(
        RunDir::unlocked(&c2).summary_file(),
        serde_json::json!({"steps": 100_000, "updates": 1000, "wall_seconds": 1234.0,
            "env_steps_per_second": 50.0, "updates_per_second": 2.0,
            "peak_rss_bytes": 2_000_000_000u64, "final_eval": 800.0, "best_eval": 800.0,
            "timers": {"env": 0.0, "act": 0.0, "replay": 0.0, "update": 0.0, "eval": 0.0,
                "io": 0.0}, "device": "cpu", "gl": null})
        .to_string(),
    )
    .unwrap();
    let first = root.join("first");
    crate::cli::compare(&args(vec![c1.clone(), w1.clone()], vec![], &first)).unwrap();
    let saved_csv = first.join("curves.csv");
    let saved = read_saved_runs(&saved_csv).unwrap();
    assert_eq!(saved.len(), 2, "{saved:?}");
    assert_eq!(
        (
            saved[0].task.as_str(),
            saved[0].setting.as_str(),
            saved[0].seed
        ),
        ("cartpole_swingup", "pixels / default", 1)
    );
    assert_eq!(saved[0].run, "c1");
    let steps: Vec<(u64, f64)> = saved[0].rows.iter().map(|r| (r.step, r.mean)).collect();
    assert_eq!(steps, [(50_000, 300.0), (100_000, 600.0)]);
    assert_eq!(saved[0].rows[0].std, 1.0);

    // One new run of cartpole beside the saved ones: cartpole's pixel group has both seeds,
    // walker (no run directory) is a task of the report.
    let second = root.join("second");
    crate::cli::compare(&args(vec![c2.clone()], vec![saved_csv.clone()], &second)).unwrap();
    let md = std::fs::read_to_string(second.join("compare.md")).unwrap();
    let line = |md: &str, start: &str| {
        md.lines()
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("no line {start}: {md}"))
            .to_string()
    };
    assert!(md.starts_with("### Return at 50k"), "{md}");
    assert_eq!(
        line(&md, "| cartpole_swingup |"),
        "| cartpole_swingup | 400 ± 141 (2) | - |"
    );
    assert_eq!(line(&md, "| walker_walk |"), "| walker_walk | - | - |");
    let at100k = &md[md.find("### Return at 100k").unwrap()..];
    assert_eq!(
        line(at100k, "| walker_walk |"),
        "| walker_walk | - | 900 (1) |"
    );
    let (cart, walker) = md.split_at(md.find("### walker_walk").unwrap());
    let row = line(cart, "| pixels / default |");
    assert!(
        row.starts_with("| pixels / default | 2 | 400 ± 141 (300, 500) |")
            && row.contains("| 700 ± 141 (600, 800) |"),
        "{row}"
    );
    // The wall-clock, rates and memory are c2's alone: c1 has none.
    assert!(row.ends_with("| 1234 | 50 | 2.0 | 2.00 |"), "{row}");
    assert!(
        line(walker, "| state / default |").starts_with("| state / default | 1 | - | - | 900"),
        "{md}"
    );
    assert!(
        md.contains("2 runs are included from an earlier compare"),
        "{md}"
    );
    assert!(second.join("compare_walker_walk.png").is_file());
    let csv = std::fs::read_to_string(second.join("curves.csv")).unwrap();
    let rows = |csv: &str| {
        let mut v: Vec<String> = csv.lines().skip(1).map(str::to_string).collect();
        v.sort();
        v
    };
    assert_eq!(rows(&csv).len(), 5, "{csv}");
    assert!(
        csv.contains(
            "cartpole_swingup: pixels / default,1,c1,100000,600.000,1.000,cartpole_swingup\n"
        ),
        "{csv}"
    );

    // Included into its own folder, the report replaces the file with the same rows.
    let only = args(vec![], vec![second.join("curves.csv")], &second);
    crate::cli::compare(&only).unwrap();
    let again = std::fs::read_to_string(second.join("curves.csv")).unwrap();
    assert_eq!(rows(&again), rows(&csv));
    let temporaries: Vec<String> = std::fs::read_dir(&second)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert!(temporaries.is_empty(), "{temporaries:?}");

    // Each run counts once: saved twice, or saved and given as its run directory.
    let twice = args(
        vec![],
        vec![saved_csv.clone(), second.join("curves.csv")],
        &root.join("x"),
    );
    let e = crate::cli::compare(&twice).unwrap_err().to_string();
    assert!(
        e.contains("run c1 (cartpole_swingup: pixels / default, seed 1) is in --include"),
        "{e}"
    );
    assert!(
        e.contains("and in --include") && e.contains("each counts once"),
        "{e}"
    );
    let same = args(
        vec![],
        vec![saved_csv.clone(), saved_csv.clone()],
        &root.join("x"),
    );
    let e = crate::cli::compare(&same).unwrap_err().to_string();
    assert!(e.contains("is given twice"), "{e}");
    let both = args(vec![c1.clone()], vec![saved_csv.clone()], &root.join("x"));
    let e = crate::cli::compare(&both).unwrap_err().to_string();
    assert!(e.contains("is also the run directory"), "{e}");
    let mut dup = args(vec![c2.clone()], vec![saved_csv.clone()], &root.join("x"));
    dup.anchor = vec![first.clone()];
    let e = crate::cli::compare(&dup).unwrap_err().to_string();
    assert!(e.contains("is both an --anchor and an --include"), "{e}");
    assert!(!root.join("x").exists(), "nothing is written on bad input");

    // A single-task file (labels without the task) beside another task's run gets the
    // task in its label; a multi-task file alone reads as one task, without headings.
    let plain = root.join("plain.csv");
    std::fs::write(
        &plain,
        "group,seed,run,env_step,eval_return_mean,eval_return_std,task\n\
         \"state / default (agent.augment=false, agent.precision=fp32)\",4,w4,100000,\
         400,2,walker_walk\n",
    )
    .unwrap();
    let mixed = root.join("mixed");
    crate::cli::compare(&args(vec![c2.clone()], vec![plain.clone()], &mixed)).unwrap();
    let csv = std::fs::read_to_string(mixed.join("curves.csv")).unwrap();
    assert!(
        csv.contains(
            "\"walker_walk: state / default (agent.augment=false, agent.precision=fp32)\",4,\
             w4,100000,400.000,2.000,walker_walk\n"
        ),
        "{csv}"
    );
    let alone = root.join("alone");
    let cart_only = root.join("cart.csv");
    std::fs::write(
        &cart_only,
        "group,seed,run,env_step,eval_return_mean,eval_return_std,task\n\
         cartpole_swingup: pixels / default,3,r,100000,650,1,cartpole_swingup\n\
         cartpole_swingup: pixels / default,3,q,100000,550,1,cartpole_swingup\n\
         cartpole_swingup: pixels / default,3,r,50000,250,1,cartpole_swingup\n",
    )
    .unwrap();
    // Rows of one name after another run's are a second run of that name.
    assert_eq!(read_saved_runs(&cart_only).unwrap().len(), 3);
    crate::cli::compare(&args(vec![], vec![cart_only.clone()], &alone)).unwrap();
    let md = std::fs::read_to_string(alone.join("compare.md")).unwrap();
    assert!(!md.contains("###"), "{md}");
    assert!(
        line(&md, "| pixels / default |").contains("| 3 | 250 (250) |"),
        "{md}"
    );
    assert!(md.contains("3 runs are included"), "{md}");

    // Files that are not a compare's curves.csv, or rows that do not read, are refused.
    let bad = root.join("bad.csv");
    let head = "group,seed,run,env_step,eval_return_mean,eval_return_std,task\n";
    for (text, what) in [
        (
            "group,seed,run,env_step,eval_return_mean\npixels / default,1,r,1000,5\n".to_string(),
            "no column task",
        ),
        (
            format!("{head}pixels / default,one,r,1000,5,0,cartpole_swingup\n"),
            "seed 'one'",
        ),
        (
            format!("{head}pixels / default,1,r,1000,x,0,cartpole_swingup\n"),
            "'x' is not a finite",
        ),
        (
            format!("{head}pixels / default,1,r,1000,5,0,humanoid_run\n"),
            "'humanoid_run'",
        ),
        (
            format!("{head}pixels / default,1,,1000,5,0,cartpole_swingup\n"),
            "no run",
        ),
        (
            format!("{head}pixels / default,1,a/b,1000,5,0,cartpole_swingup\n"),
            "run 'a/b' is not a run directory's name",
        ),
        (
            "agent,frame,episode_reward\nDrQ-v2,1000,5\n".to_string(),
            "published curves stand beside the runs as --anchor",
        ),
        (
            format!(
                "{head}pixels / default,1,r,1000,5,0,cartpole_swingup\n\
                 pixels / default,1,r,1000,6,0,cartpole_swingup\n"
            ),
            "a second row of run r at env step 1000",
        ),
        (head.to_string(), "no rows"),
    ] {
        std::fs::write(&bad, &text).unwrap();
        let e = read_saved_runs(&bad).unwrap_err().to_string();
        assert!(e.contains(what), "{text}: {e}");
    }
    assert!(read_saved_runs(&root.join("none.csv")).is_err());
}

/// One hand-made group: task, setting and (seed, score at 100k) per run.
type GroupSpec<'a> = (&'a str, &'a str, &'a [(u64, f64)]);

/// A comparison of hand-made groups (see [`GroupSpec`]).
fn judged_comparison(groups: &[GroupSpec]) -> Comparison {
    let row = |step, mean| crate::report::EvalRow {
        step,
        mean,
        std: 0.0,
        min: mean,
        max: mean,
        episodes: 10,
        wall: 1.0,
    };
    let mut cmp = Comparison {
        groups: BTreeMap::new(),
        tasks: Default::default(),
        saved: 0,
    };
    for (task, setting, seeds) in groups {
        let label = format!("{task}: {setting}");
        let runs = seeds
            .iter()
            .map(|&(seed, score)| {
                let dir = PathBuf::from(format!("{task}_{setting}_seed{seed}"));
                // Scored at 50k as well, at a tenth, so that a step picks its own rows.
                let rows = vec![row(50_000, score / 10.0), row(100_000, score)];
                (seed, dir, rows, None)
            })
            .collect();
        cmp.tasks.insert(task.to_string());
        cmp.groups.insert(
            label.clone(),
            RunGroup {
                label,
                task: task.to_string(),
                setting: setting.to_string(),
                runs,
            },
        );
    }
    cmp
}

#[test]
fn a_setting_is_judged_against_the_baseline_on_paired_seeds() {
    let base = "state / default";
    let (good, bad, part) = ("state / good", "state / bad", "state / part");
    let cmp = judged_comparison(&[
        (
            "cartpole_swingup",
            base,
            &[(1, 800.0), (2, 820.0), (3, 840.0)],
        ),
        ("walker_walk", base, &[(1, 200.0), (2, 300.0), (3, 400.0)]),
        // Cartpole 10 lower (inside the spread of 20), walker 200 higher.
        (
            "cartpole_swingup",
            good,
            &[(1, 790.0), (2, 810.0), (3, 830.0)],
        ),
        ("walker_walk", good, &[(1, 400.0), (2, 500.0), (3, 600.0)]),
        // Walker far higher, but cartpole 21 lower: beyond the spread of 20.
        (
            "cartpole_swingup",
            bad,
            &[(1, 779.0), (2, 799.0), (3, 819.0)],
        ),
        ("walker_walk", bad, &[(1, 900.0), (2, 900.0), (3, 900.0)]),
        // Seeds 1 and 4 of cartpole only: seed 4 has no pair.
        ("cartpole_swingup", part, &[(1, 700.0), (4, 900.0)]),
    ]);
    let j = cmp.judge(base, 100_000).unwrap();
    let names: Vec<&str> = j.iter().map(|j| j.setting.as_str()).collect();
    assert_eq!(names, [bad, good, part]);
    let (bad_j, good_j, part_j) = (&j[0], &j[1], &j[2]);

    assert_eq!(good_j.verdict, Verdict::Passes);
    let cart = &good_j.tasks[0];
    assert_eq!(cart.task, "cartpole_swingup");
    assert_eq!(cart.seeds, [1, 2, 3]);
    assert!((cart.delta() + 10.0).abs() < 1e-9);
    assert!((cart.spread().unwrap() - 20.0).abs() < 1e-9);
    assert!(!cart.drops_beyond_spread());
    // The IQM pools the six runs and cuts one at each end.
    let (iqm, (lo, hi)) = good_j.candidate_iqm.unwrap();
    assert!((iqm - (500.0 + 600.0 + 790.0 + 810.0) / 4.0).abs() < 1e-9);
    assert!(lo <= iqm && iqm <= hi);
    let (b_iqm, _) = good_j.baseline_iqm.unwrap();
    assert!((b_iqm - (300.0 + 400.0 + 800.0 + 820.0) / 4.0).abs() < 1e-9);

    assert_eq!(
        bad_j.verdict,
        Verdict::Fails {
            iqm_not_above: false,
            tasks: vec!["cartpole_swingup".into()]
        }
    );
    assert!(bad_j.tasks[0].drops_beyond_spread());

    // One cartpole seed paired of the baseline's six runs; one seed has no spread.
    assert_eq!(
        part_j.verdict,
        Verdict::Incomplete {
            paired: 1,
            runs: 6,
            tasks: vec![]
        }
    );
    assert_eq!(part_j.tasks.len(), 1);
    assert_eq!(part_j.tasks[0].seeds, [1]);
    assert_eq!(part_j.tasks[0].baseline_seeds, 3);
    assert_eq!(part_j.tasks[0].spread(), None);
    assert!(!part_j.tasks[0].drops_beyond_spread());

    // At 50k every score is a tenth: the same verdicts, from the 50k rows.
    let j50 = cmp.judge(base, 50_000).unwrap();
    assert!((j50[1].tasks[0].delta() + 1.0).abs() < 1e-9);
    assert_eq!(j50[1].verdict, Verdict::Passes);

    let md = cmp.judgement_markdown(base, &[100_000]).unwrap();
    assert!(
        md.contains("### Against state / default at 100k env steps"),
        "{md}"
    );
    assert!(
        md.contains("| state / good | -10 (3 seeds, spread 20) | +200 (3 seeds, spread 100) |"),
        "{md}"
    );
    assert!(
        md.contains("| state / bad | **-21 (3 seeds, spread 20)** |"),
        "{md}"
    );
    assert!(
        md.contains("fails: below the spread on cartpole_swingup |"),
        "{md}"
    );
    assert!(
        md.contains("| state / part | -100 (1 seed, no spread) | - |"),
        "{md}"
    );
    assert!(md.contains("not judged: 1 of 6 runs paired |"), "{md}");
    assert!(md.contains("| passes |"), "{md}");
    // The report puts the judgement after the overview, before the per-task tables.
    let full = cmp.markdown_judged(&[100_000], &[], &md);
    let (o, a, t) = (
        full.find("### Return at 100k").unwrap(),
        full.find("### Against").unwrap(),
        full.find("### cartpole_swingup").unwrap(),
    );
    assert!(o < a && a < t, "{full}");
}

#[test]
fn a_setting_below_on_the_iqm_fails_and_bad_baselines_are_refused() {
    let base = "state / default";
    let cmp = judged_comparison(&[
        ("cartpole_swingup", base, &[(1, 800.0), (2, 900.0)]),
        ("cartpole_swingup", "state / low", &[(1, 760.0), (2, 860.0)]),
    ]);
    let j = cmp.judge(base, 100_000).unwrap();
    // 40 lower, inside the spread of 71, but the IQM is not above.
    assert_eq!(
        j[0].verdict,
        Verdict::Fails {
            iqm_not_above: true,
            tasks: vec![]
        }
    );
    let md = cmp.judgement_markdown(base, &[100_000]).unwrap();
    assert!(md.contains("| fails: IQM not above |"), "{md}");

    let e = cmp
        .judge("state / nothing", 100_000)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("\"state / nothing\" is none of the compared settings")
            && e.contains("\"state / default\", \"state / low\""),
        "{e}"
    );
    // A seed run twice in one group leaves the pairing ambiguous.
    let mut twice = cmp.clone();
    let g = twice
        .groups
        .get_mut("cartpole_swingup: state / low")
        .unwrap();
    let mut again = g.runs[0].clone();
    again.1 = PathBuf::from("elsewhere");
    g.runs.push(again);
    let e = twice.judge(base, 100_000).unwrap_err().to_string();
    assert!(e.contains("has seed 1 twice"), "{e}");
}
