//! Episodes and their seeds, shared by the trainer and by eval and record: the seed of each
//! training episode, the fixed evaluation seeds and held-out ones, the observation an env's
//! state gives, and deterministic-policy episodes with their returns and videos.

use std::path::Path;

use super::TrainError;
use crate::agent::Agent;
use crate::env::{Env, ObsMode};
use crate::obs::{Obs, ObsRef};
use crate::render::Renderer;
use crate::report::EvalRow;
use crate::report::video::Video;

/// Seed of training episode `i` of a run seeded `seed` (splitmix64 of both).
pub fn episode_seed(seed: u64, i: u64) -> u64 {
    let mut z = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ i.wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Seeds of the evaluation episodes: fixed, and disjoint from training's stream.
pub fn eval_seed(k: usize) -> u64 {
    EVAL_SEED_BASE + k as u64
}

const EVAL_SEED_BASE: u64 = 1_000_000_000;
/// Evaluation seeds stay below this (at most a million evaluation episodes).
const EVAL_SEED_END: u64 = EVAL_SEED_BASE + 1_000_000;

/// The seeds of the training-time evaluation's `n` episodes (what `eval` runs by default).
pub fn eval_seeds(n: usize) -> Vec<u64> {
    (0..n).map(eval_seed).collect()
}

/// Seeds of `n` held-out evaluation episodes drawn from `s`: the same `s` gives the same seeds,
/// and none of them is a training-time evaluation seed or one of the first `train_episodes`
/// training episodes of a run seeded `train_seed` (any such hash is skipped).
pub fn held_out_seeds(s: u64, n: usize, train_seed: u64, train_episodes: u64) -> Vec<u64> {
    let training: std::collections::HashSet<u64> = (0..train_episodes)
        .map(|i| episode_seed(train_seed, i))
        .collect();
    // A stream of its own: the hash of (s, k) under another key than training's.
    let key = s ^ 0xD1B5_4A32_D192_ED03;
    (0u64..)
        .map(|k| episode_seed(key, k.wrapping_add(1 << 63)))
        .filter(|v| !(EVAL_SEED_BASE..EVAL_SEED_END).contains(v) && !training.contains(v))
        .take(n)
        .collect()
}

/// The observation of `env`'s current state (after a restore: the frame stack it holds).
pub(super) fn current_observation(env: &Env, mode: ObsMode) -> Obs {
    match mode {
        ObsMode::Pixels => Obs::Pixels(env.snapshot().stack),
        ObsMode::State => {
            let mut v = Vec::new();
            env.task().state_observation(env.physics(), &mut v);
            Obs::State(v)
        }
    }
}

/// The newest frame of `obs` (what the replay stores per step): the env's latest rendered
/// frame for pixels, the whole vector for state.
pub(super) fn frame_of<'a>(env: &'a Env, obs: &'a Obs) -> ObsRef<'a> {
    match obs {
        Obs::Pixels(_) => ObsRef::Pixels(env.latest_frame()),
        Obs::State(s) => ObsRef::State(s),
    }
}

/// Mean, spread (the population standard deviation over the episodes) and range of returns
/// as an eval row; mean and std are 0 without returns.
pub fn stats_row(step: u64, returns: &[f64], wall: f64) -> EvalRow {
    let (mean, std) = if returns.is_empty() {
        (0.0, 0.0)
    } else {
        (
            crate::report::stats::mean(returns),
            crate::report::stats::population_std(returns),
        )
    };
    EvalRow {
        step,
        mean,
        std,
        min: returns.iter().cloned().fold(f64::INFINITY, f64::min),
        max: returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        episodes: returns.len(),
        wall,
    }
}

/// Run deterministic-policy episodes, one per seed of `seeds` (the training-time evaluation
/// uses [`eval_seeds`]); with `video_size`, record the first episode to `<stem>.gif` (and .mp4
/// with ffmpeg). Returns the episode returns.
pub fn run_episodes(
    env: &mut Env,
    agent: &mut Agent,
    seeds: &[u64],
    video_size: Option<usize>,
    stem: Option<&Path>,
    step: u64,
) -> Result<Vec<f64>, TrainError> {
    let mut returns = Vec::with_capacity(seeds.len());
    for (k, &seed) in seeds.iter().enumerate() {
        let mut viewer = match (k, video_size) {
            (0, Some(size)) => open_viewer(env, size),
            _ => None,
        };
        let mut video = viewer.as_ref().map(|_| {
            let size = video_size.unwrap_or(64) as u32;
            Video::new(size, size, 10 * env.config().action_repeat as u32)
        });
        let mut ts = env.reset(Some(seed))?;
        let mut ret = 0.0;
        record(env, viewer.as_mut(), video.as_mut())?;
        while !ts.last {
            let a = agent.act(ts.observation.view(), false, step)?;
            ts = env.step(&a)?;
            ret += ts.reward;
            record(env, viewer.as_mut(), video.as_mut())?;
        }
        returns.push(ret);
        if let (Some(v), Some(stem)) = (video, stem) {
            v.save(stem)
                .map_err(|e| TrainError::io(&stem.with_extension("gif"), e))?;
        }
    }
    Ok(returns)
}

fn open_viewer(env: &mut Env, size: usize) -> Option<Renderer> {
    let gl = env.config().gl;
    env.open_viewer(size, gl)
        .map_err(|e| eprintln!("warning: no video ({e})"))
        .ok()
}

fn record(
    env: &mut Env,
    viewer: Option<&mut Renderer>,
    video: Option<&mut Video>,
) -> Result<(), TrainError> {
    if let (Some(r), Some(v)) = (viewer, video) {
        let img = r
            .render(env.physics_mut())
            .map_err(crate::env::EnvError::from)?;
        v.push(img);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// metrics.csv's eval_std is the population standard deviation over the evaluation's
    /// episodes (numpy's default, ddof 0), not the sample one.
    #[test]
    fn eval_rows_spread_is_the_population_std() {
        let r = stats_row(10_000, &[1.0, 2.0, 3.0, 4.0], 12.5);
        assert_eq!((r.step, r.episodes, r.wall), (10_000, 4, 12.5));
        assert_eq!((r.mean, r.min, r.max), (2.5, 1.0, 4.0));
        assert!((r.std - 1.25f64.sqrt()).abs() < 1e-12, "{}", r.std);
        assert!(
            (r.std - (5.0f64 / 3.0).sqrt()).abs() > 0.1,
            "the sample std"
        );
        // One episode has no spread; none gives zeros.
        assert_eq!(stats_row(1, &[7.0], 0.0).std, 0.0);
        let none = stats_row(1, &[], 0.0);
        assert_eq!((none.mean, none.std, none.episodes), (0.0, 0.0, 0));
    }
}
