//! Determinism of every registered task, from state and from pixels: the same seed and actions
//! give the same rewards, observations and frames, bit for bit; another seed gives another
//! episode.

use ddpg_pixels::env::{Env, EnvConfig, ObsMode, task_names};
use ddpg_pixels::render::{GlChoice, RenderLook};

fn make(task: &str, obs: ObsMode) -> Env {
    Env::new(EnvConfig {
        task: task.into(),
        obs,
        action_repeat: 2,
        image_size: 64,
        look: RenderLook::Cheap,
        gl: GlChoice::Auto,
        ..Default::default()
    })
    .unwrap()
}

/// One episode's first `n` agent steps from `seed` under a fixed action sequence that uses
/// every action dimension: the rewards, the qpos after each step, and the observations'
/// bytes (the start's first).
fn episode(task: &str, obs: ObsMode, seed: u64, n: usize) -> (Vec<f64>, Vec<f64>, Vec<u8>) {
    let mut env = make(task, obs);
    let dim = env.action_spec().dim;
    let first = env.reset(Some(seed)).unwrap();
    let mut bytes = obs_bytes(&first.observation);
    let (mut rewards, mut qpos) = (vec![], vec![]);
    for i in 0..n {
        let a: Vec<f32> = (0..dim)
            .map(|j| ((i * (j + 2)) as f32 * 0.37).sin())
            .collect();
        let ts = env.step(&a).unwrap();
        rewards.push(ts.reward);
        qpos.extend_from_slice(env.qpos());
        bytes.extend(obs_bytes(&ts.observation));
    }
    (rewards, qpos, bytes)
}

fn obs_bytes(o: &ddpg_pixels::obs::Obs) -> Vec<u8> {
    match (o.pixels(), o.state()) {
        (Some(p), _) => p.to_vec(),
        (None, Some(s)) => s.iter().flat_map(|v| v.to_le_bytes()).collect(),
        (None, None) => panic!("an observation without pixels or state"),
    }
}

fn check(obs: ObsMode, n: usize) {
    for task in task_names() {
        let a = episode(task, obs, 7, n);
        let b = episode(task, obs, 7, n);
        assert_eq!(a.0, b.0, "{task} {obs:?}: rewards differ for the same seed");
        assert_eq!(a.1, b.1, "{task} {obs:?}: states differ for the same seed");
        assert!(
            a.2 == b.2,
            "{task} {obs:?}: observations differ for the same seed"
        );
        let c = episode(task, obs, 8, n);
        assert_ne!(
            a.1, c.1,
            "{task} {obs:?}: seeds 7 and 8 gave the same episode"
        );
        assert!(
            a.2 != c.2,
            "{task} {obs:?}: seeds 7 and 8 gave the same observations"
        );
    }
}

#[test]
fn same_seed_same_states_and_rewards() {
    check(ObsMode::State, 200);
}

#[test]
fn same_seed_same_frames() {
    check(ObsMode::Pixels, 30);
}
