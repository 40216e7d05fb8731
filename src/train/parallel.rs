//! The parallel collector (`actor_thread = true`). An actor thread owns the training env and
//! a CPU copy of the policy: it acts, steps and renders while the learner (the calling
//! thread) runs the updates of the previous transition, so the env's time hides behind the
//! update's. The learner sends fresh policy weights every `actor_sync_every` agent steps.
//!
//! What stays as in the sequential loop: one transition at a time into the same replay, the
//! same updates per transition and the same guard (warm-up, a batch in the replay), the same
//! episode seeds, evaluation on the learner's own policy, checkpoints at the same env steps
//! with the env mid-episode (the actor attaches its env snapshot to the transitions where a
//! checkpoint is due), and Ctrl-C saving and stopping. What differs: the actor acts with
//! weights up to [`LEAD`] + `actor_sync_every` agent steps old, and its exploration noise is a
//! stream of its own, so a run is not bit-for-bit the sequential one (the sequential loop
//! stays the default for exact reproducibility).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender, TryRecvError};
use std::time::Instant;

use indicatif::ProgressBar;
use tch::Device;

use super::episode::{current_observation, episode_seed, frame_of};
use super::{Outcome, TrainError, Trainer};
use crate::agent::{Agent, AgentConfig, PolicyWeights};
use crate::env::{Env, EnvConfig, EnvSnapshot};
use crate::obs::Obs;

/// How many transitions the actor may have sent that the learner has not taken yet.
pub const LEAD: usize = 2;

/// Learner to actor.
enum Cmd {
    /// New acting weights.
    Weights(PolicyWeights),
}

/// One agent step of the actor.
struct Step {
    action: Vec<f32>,
    reward: f64,
    discount: f64,
    last: bool,
    /// Env steps it took.
    physics: u64,
    /// The frame it produced (the newest frame of its observation, as the replay stores it).
    frame: Obs,
    /// If `last`: the first frame of the next episode (the actor has reset its env).
    next_start: Option<Obs>,
    /// The env after this step (and the reset, if any), where a checkpoint is due.
    snapshot: Option<EnvSnapshot>,
    act_s: f64,
    env_s: f64,
}

/// Actor to learner.
enum Msg {
    Step(Box<Step>),
    /// The stop flag was seen; the env after the last step sent.
    Stopped(Box<EnvSnapshot>),
    Failed(TrainError),
}

/// What the actor thread starts from.
struct ActorSetup {
    env: EnvConfig,
    agent: AgentConfig,
    seed: u64,
    /// Env steps, agent steps and episodes done so far.
    step: u64,
    agent_steps: u64,
    episode: u64,
    total: u64,
    warmup: u64,
    checkpoint_every: u64,
    snapshot: EnvSnapshot,
    weights: PolicyWeights,
    stop: Arc<AtomicBool>,
}

fn actor_main(s: ActorSetup, cmds: Receiver<Cmd>, out: SyncSender<Msg>) {
    if let Err(e) = actor_loop(s, &cmds, &out) {
        let _ = out.send(Msg::Failed(e));
    }
}

/// Runs until the learner hangs up. `Ok` also when the learner is gone (its error wins).
fn actor_loop(
    s: ActorSetup,
    cmds: &Receiver<Cmd>,
    out: &SyncSender<Msg>,
) -> Result<(), TrainError> {
    // The actor's forward pass is one small image: one libtorch thread, the rest is the
    // learner's (this sets this thread's OpenMP team only).
    tch::set_num_threads(1);
    let mut env = Env::new(s.env.clone())?;
    env.restore(&s.snapshot)?;
    let mut obs = current_observation(&env, s.env.obs);
    let spec = env.observation_spec();
    let action_dim = env.action_spec().dim;
    // Its own exploration stream, different after every resume.
    let noise_seed = episode_seed(s.seed ^ 0xAC70_12DE_5EED, s.agent_steps);
    let mut agent = Agent::new(&s.agent, spec, action_dim, Device::Cpu, noise_seed)?;
    agent.set_noise_horizon(env.episode_agent_steps());
    agent.load_policy_weights(&s.weights)?;
    let (mut step, mut episode) = (s.step, s.episode);
    let mut stopped = false;
    loop {
        loop {
            match cmds.try_recv() {
                Ok(Cmd::Weights(w)) => agent.load_policy_weights(&w)?,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return Ok(()),
            }
        }
        if !stopped && s.stop.load(Ordering::SeqCst) {
            stopped = true;
            if out.send(Msg::Stopped(Box::new(env.snapshot()))).is_err() {
                return Ok(());
            }
        }
        if stopped || step >= s.total {
            // Nothing more to collect: wait for the learner to hang up.
            match cmds.recv() {
                Ok(Cmd::Weights(_)) => continue,
                Err(_) => return Ok(()),
            }
        }
        let t = Instant::now();
        let action = if step < s.warmup {
            agent.random_action()
        } else {
            agent.act(obs.view(), true, step)?
        };
        let act_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let before = env.env_steps() as u64;
        let ts = env.step(&action)?;
        let physics = env.env_steps() as u64 - before;
        obs = ts.observation;
        let frame = frame_of(&env, &obs).to_obs();
        let next_start = if ts.last {
            episode += 1;
            let ts0 = env.reset(Some(episode_seed(s.seed, episode)))?;
            agent.reset_noise();
            obs = ts0.observation;
            Some(frame_of(&env, &obs).to_obs())
        } else {
            None
        };
        let env_s = t.elapsed().as_secs_f64();
        let prev = step;
        step += physics;
        let every = s.checkpoint_every;
        let snapshot = (prev / every != step / every || step >= s.total).then(|| env.snapshot());
        let msg = Step {
            action,
            reward: ts.reward,
            discount: ts.discount,
            last: ts.last,
            physics,
            frame,
            next_start,
            snapshot,
            act_s,
            env_s,
        };
        if out.send(Msg::Step(Box::new(msg))).is_err() {
            return Ok(());
        }
    }
}

impl Trainer {
    /// The training loop with the actor thread (see the module docs).
    pub(super) fn run_parallel(
        &mut self,
        bar: Option<&ProgressBar>,
        last_log: &mut (Instant, u64),
    ) -> Result<Outcome, TrainError> {
        let setup = ActorSetup {
            env: self.cfg.env.clone(),
            agent: self.cfg.agent.clone(),
            seed: self.cfg.seed,
            step: self.st.step,
            agent_steps: self.st.agent_steps,
            episode: self.st.episode,
            total: self.cfg.steps,
            warmup: self.cfg.agent.warmup_steps,
            checkpoint_every: self.cfg.checkpoint_every,
            snapshot: self.env.snapshot(),
            weights: self.agent.policy_weights(),
            stop: self.stop.clone(),
        };
        let (cmd_tx, cmd_rx) = mpsc::channel();
        let (tx, rx) = mpsc::sync_channel(LEAD);
        std::thread::scope(|sc| {
            let actor = std::thread::Builder::new()
                .name("actor".into())
                .spawn_scoped(sc, move || actor_main(setup, cmd_rx, tx))
                .map_err(|e| TrainError::Actor(format!("could not start: {e}")))?;
            let r = self.learner_loop(&rx, cmd_tx, bar, last_log);
            // Hang up (the actor ends at its next send or command check), then join.
            drop(rx);
            let joined = actor.join();
            let out = match (r, joined) {
                (Err(e), _) => Err(e),
                (Ok(_), Err(_)) => Err(TrainError::Actor("it panicked".into())),
                (Ok(o), Ok(())) => Ok(o),
            };
            self.obs = self.current_obs()?;
            out
        })
    }

    fn learner_loop(
        &mut self,
        rx: &Receiver<Msg>,
        cmd_tx: Sender<Cmd>,
        bar: Option<&ProgressBar>,
        last_log: &mut (Instant, u64),
    ) -> Result<Outcome, TrainError> {
        let sync_every = self.cfg.actor_sync_every.max(1);
        while self.st.step < self.cfg.steps {
            let t = Instant::now();
            let msg = rx
                .recv()
                .map_err(|_| TrainError::Actor("it hung up before the run's end".into()))?;
            self.st.timers.wait += t.elapsed().as_secs_f64();
            let s = match msg {
                Msg::Step(s) => s,
                Msg::Stopped(snap) => {
                    self.env.restore(&snap)?;
                    return self.interrupted(bar);
                }
                Msg::Failed(e) => return Err(e),
            };
            let step = self.st.step;
            self.st.timers.act += s.act_s;
            self.st.timers.env += s.env_s;
            let updates = self.st.updates;
            self.learn(step)?;
            if self.st.updates > updates && (self.st.agent_steps + 1).is_multiple_of(sync_every) {
                // A send fails only if the actor is gone; its message says why.
                let _ = cmd_tx.send(Cmd::Weights(self.agent.policy_weights()));
            }
            self.st.step += s.physics;
            self.st.agent_steps += 1;
            self.st.episode_return += s.reward;
            let t = Instant::now();
            self.replay.push(
                &s.action,
                s.reward as f32,
                s.discount as f32,
                s.frame.view(),
                s.last,
            )?;
            self.st.timers.replay += t.elapsed().as_secs_f64();
            if s.last {
                self.end_episode()?;
                let first = s
                    .next_start
                    .as_ref()
                    .ok_or_else(|| TrainError::Actor("an episode ended without a reset".into()))?;
                self.begin_episode(first.view())?;
            }
            if let Some(snap) = &s.snapshot {
                // The learner's env mirrors the actor's where a checkpoint records it.
                self.env.restore(snap)?;
            }
            self.periodic(step, bar, last_log)?;
        }
        self.finish(bar)
    }
}
