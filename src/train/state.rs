//! The train loop's state as a checkpoint saves it: where the run is, the current episode's
//! losses so far, and the time spent per phase.

use serde::{Deserialize, Serialize};

use crate::env::EnvSnapshot;

/// Everything of the train loop that a resume needs besides networks and replay.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LoopState {
    /// Env steps done.
    pub step: u64,
    /// Agent steps done.
    pub agent_steps: u64,
    /// Episodes started.
    pub episode: u64,
    /// Return of the current episode so far.
    pub episode_return: f64,
    /// Gradient updates done.
    pub updates: u64,
    /// Best mean evaluation return.
    pub best_eval: Option<f64>,
    /// Last mean evaluation return.
    pub last_eval: Option<f64>,
    /// Wall-clock seconds of the run before this process (resumes add up).
    pub wall: f64,
    /// Replay sampler RNG (PCG state), hex.
    pub replay_rng: String,
    /// The env mid-episode.
    pub env: Option<EnvSnapshot>,
    /// Seconds spent per phase (env, act, sample, update, eval, io).
    pub timers: Timers,
    /// The current episode's update losses so far (absent in older checkpoints: zero).
    #[serde(default)]
    pub episode_losses: EpisodeLosses,
    /// The env steps the run was going to when the checkpoint was saved: config.toml's, or
    /// the `--steps` of the resume that extended it (absent in older checkpoints:
    /// config.toml's).
    #[serde(default)]
    pub steps: Option<u64>,
}

/// The sums of one episode's update losses, each over the updates that computed it (a
/// delayed actor computes no actor loss).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLosses {
    critic: (f64, u64),
    actor: (f64, u64),
    q: (f64, u64),
}

impl EpisodeLosses {
    /// Adds an update's losses.
    pub fn add(&mut self, s: &crate::agent::UpdateStats) {
        for (acc, v) in [
            (&mut self.critic, s.critic_loss),
            (&mut self.actor, s.actor_loss),
            (&mut self.q, s.q_mean),
        ] {
            if let Some(v) = v {
                acc.0 += v as f64;
                acc.1 += 1;
            }
        }
    }

    /// The mean critic loss, actor loss and Q of the episode; NaN for one no update computed.
    pub fn means(&self) -> (f64, f64, f64) {
        let mean = |(s, n): (f64, u64)| if n == 0 { f64::NAN } else { s / n as f64 };
        (mean(self.critic), mean(self.actor), mean(self.q))
    }
}

/// Wall-clock seconds spent in each phase of the loop.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Timers {
    /// Env stepping and rendering.
    pub env: f64,
    /// Acting (policy forward).
    pub act: f64,
    /// Replay push and sample.
    pub replay: f64,
    /// Gradient updates.
    pub update: f64,
    /// Evaluation and videos.
    pub eval: f64,
    /// Checkpoints, metrics, plots.
    pub io: f64,
    /// With the actor thread: the learner waiting for the actor's next transition (then
    /// `env` and `act` are the actor thread's own time, spent beside the learner's).
    #[serde(default)]
    pub wait: f64,
}
