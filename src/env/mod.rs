//! Environments: a MuJoCo task with the wrappers pixel and state agents need (action repeat,
//! state or pixel observation, frame stack), behind one [`Env`] type.
//!
//! `Env::step` runs `action_repeat` env steps (control steps) with the same control, sums their rewards,
//! and renders once (or once per repeat with `render_every_repeat`, the DDPG paper's input).

pub mod ball_in_cup;
pub mod cartpole;
pub mod cheetah;
pub mod finger;
mod model;
pub mod pendulum;
pub mod randomize;
pub mod reacher;
pub mod task;
pub mod tolerance;
pub mod walker;

use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use mujoco_rs::prelude::*;

pub use crate::obs::{Obs, ObsRef, ObsSpec};
use crate::render::{GlBackend, GlChoice, Physics, RenderError, RenderLook, Renderer};
pub use model::{load_model, mujoco_log};
pub use task::{ModelSource, TASKS, Task, make_task, suite_dir, task_names};

/// Errors from environments.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The task name is not registered.
    #[error("unknown task '{name}'; known tasks: {known}")]
    UnknownTask {
        /// What was asked for.
        name: String,
        /// The registered names.
        known: String,
    },
    /// The action has the wrong length.
    #[error("action has {got} numbers, the task takes {expected}")]
    ActionShape {
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The action has a NaN or infinite entry.
    #[error("action {0:?} is not finite")]
    ActionNotFinite(Vec<f32>),
    /// `step` was called before `reset` or after the episode's last step.
    #[error("step called {0}: call reset first")]
    NeedsReset(&'static str),
    /// A bad configuration value.
    #[error("bad environment setting: {0}")]
    BadConfig(String),
    /// The model failed to load.
    #[error("model failed to load: {0}")]
    Model(String),
    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The physics diverged (NaN state).
    #[error("the physics diverged (non-finite state) at step {0}")]
    Diverged(usize),
}

/// What the agent observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ObsMode {
    /// Stacked RGB frames from the task's camera.
    #[default]
    Pixels,
    /// The task's low-dimensional state vector.
    State,
}

impl ObsMode {
    /// The name as the command line and config files spell it: `pixels` or `state`.
    pub fn name(self) -> &'static str {
        match self {
            ObsMode::Pixels => "pixels",
            ObsMode::State => "state",
        }
    }
}

impl std::fmt::Display for ObsMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ObsMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "pixels" => Ok(ObsMode::Pixels),
            "state" => Ok(ObsMode::State),
            o => Err(format!(
                "unknown observation '{o}' (expected pixels or state)"
            )),
        }
    }
}

/// Environment settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Task name from the registry (`ddpg-pixels tasks`).
    pub task: String,
    /// Pixels or state.
    pub obs: ObsMode,
    /// Env steps per agent step; rewards are summed. When it does not divide the episode
    /// (e.g. 3 into 1000) the last agent step runs only the env steps left.
    pub action_repeat: usize,
    /// Frames stacked along the channel axis (pixels).
    pub frame_stack: usize,
    /// Square image side in pixels (64 as in the DDPG paper; 84 as in DrQ).
    pub image_size: usize,
    /// Render at every repeat and stack those frames (the DDPG paper's input: repeat 3, one
    /// frame per repeat). Then frame_stack must equal action_repeat.
    pub render_every_repeat: bool,
    /// GL back end.
    pub gl: GlChoice,
    /// Render look (`auto`, `cheap` or `dmc`). Config files written before the key was named
    /// `look` call it `quality`, which still reads.
    #[serde(alias = "quality")]
    pub look: RenderLook,
}

impl EnvConfig {
    /// Check the settings (the task name is checked by [`make_task`]).
    pub fn validate(&self) -> Result<(), EnvError> {
        if self.action_repeat == 0 {
            return Err(EnvError::BadConfig(
                "action_repeat must be at least 1".into(),
            ));
        }
        if self.obs == ObsMode::Pixels {
            if self.frame_stack == 0
                || self.image_size == 0
                || self.image_size > crate::render::MAX_RENDER_SIZE
            {
                return Err(EnvError::BadConfig(format!(
                    "frame_stack must be at least 1 and image_size in 1..={}",
                    crate::render::MAX_RENDER_SIZE
                )));
            }
            if self.render_every_repeat && self.frame_stack != self.action_repeat {
                return Err(EnvError::BadConfig(format!(
                    "render_every_repeat stacks one frame per repeat: frame_stack ({}) must equal action_repeat ({})",
                    self.frame_stack, self.action_repeat
                )));
            }
        }
        Ok(())
    }
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            task: "cartpole_swingup".into(),
            obs: ObsMode::Pixels,
            action_repeat: 1,
            frame_stack: 3,
            image_size: 64,
            render_every_repeat: false,
            gl: GlChoice::Auto,
            look: RenderLook::Auto,
        }
    }
}

/// Shape and bounds of actions.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionSpec {
    /// Number of controls.
    pub dim: usize,
    /// Lower bounds.
    pub low: Vec<f32>,
    /// Upper bounds.
    pub high: Vec<f32>,
}

/// One transition's outcome, as dm_control's TimeStep.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeStep {
    /// The observation after the step (or the first one after reset).
    pub observation: Obs,
    /// Sum of the env steps' rewards (0 at reset).
    pub reward: f64,
    /// 1 except at a true terminal state (cartpole has none; the time limit keeps 1).
    pub discount: f64,
    /// First step of an episode (returned by reset).
    pub first: bool,
    /// Last step of the episode (time limit reached).
    pub last: bool,
}

/// A task with its physics, optional renderer and wrappers.
pub struct Env {
    task: Box<dyn Task>,
    physics: Physics,
    renderer: Option<Renderer>,
    cfg: EnvConfig,
    rng: StdRng,
    env_steps: usize,
    needs_reset: bool,
    stack: Vec<u8>,
    state: Vec<f32>,
    action_spec: ActionSpec,
}

impl Env {
    /// Build an environment. Pixel observations open a renderer (GL); state ones never touch GL.
    pub fn new(cfg: EnvConfig) -> Result<Env, EnvError> {
        let task = make_task(&cfg.task)?;
        cfg.validate()?;
        let mut model = load_model(task.model())?;
        task.prepare_model(&mut model);
        let mut physics = MjData::new(Box::new(model));
        physics.forward();
        let renderer = match cfg.obs {
            ObsMode::Pixels => Some(Renderer::open(
                &mut physics,
                task.camera(),
                cfg.image_size,
                cfg.image_size,
                cfg.gl,
                cfg.look,
            )?),
            ObsMode::State => None,
        };
        let nu = physics.model().ffi().nu as usize;
        let range = physics.model().actuator_ctrlrange();
        let action_spec = ActionSpec {
            dim: nu,
            low: range.iter().map(|r| r[0] as f32).collect(),
            high: range.iter().map(|r| r[1] as f32).collect(),
        };
        Ok(Env {
            task,
            physics,
            renderer,
            rng: StdRng::seed_from_u64(0),
            env_steps: 0,
            needs_reset: true,
            stack: Vec::new(),
            state: Vec::new(),
            action_spec,
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The task.
    pub fn task(&self) -> &dyn Task {
        self.task.as_ref()
    }

    /// The GL back end rendering the observations (None for state).
    pub fn backend(&self) -> Option<GlBackend> {
        self.renderer.as_ref().map(Renderer::backend)
    }

    /// The look the observations are rendered in, `Cheap` or `Dmc` (None for state).
    pub fn look(&self) -> Option<RenderLook> {
        self.backend()
            .map(|b| crate::render::resolve_look(self.cfg.look, b))
    }

    /// Observation shape.
    pub fn observation_spec(&self) -> ObsSpec {
        match self.cfg.obs {
            ObsMode::Pixels => ObsSpec::Pixels {
                channels: 3 * self.cfg.frame_stack,
                height: self.cfg.image_size,
                width: self.cfg.image_size,
            },
            ObsMode::State => ObsSpec::State {
                dim: self.task.state_dim(),
            },
        }
    }

    /// Action shape and bounds.
    pub fn action_spec(&self) -> &ActionSpec {
        &self.action_spec
    }

    /// Agent steps per episode: episode env steps / action repeat, rounded up (when the
    /// repeat does not divide the episode, the last agent step runs the env steps left,
    /// as dm_control's action-repeat wrappers do).
    pub fn episode_agent_steps(&self) -> usize {
        self.task
            .episode_env_steps()
            .div_ceil(self.cfg.action_repeat)
    }

    /// Env steps done in the current episode.
    pub fn env_steps(&self) -> usize {
        self.env_steps
    }

    /// Start an episode. `Some(seed)` reseeds the environment's RNG (same seed, same episode);
    /// `None` continues its stream.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<TimeStep, EnvError> {
        if let Some(s) = seed {
            self.rng = StdRng::seed_from_u64(s);
        }
        self.physics.reset();
        self.task
            .initialize_episode(&mut self.physics, &mut self.rng);
        self.physics.forward();
        self.env_steps = 0;
        self.needs_reset = false;
        if self.renderer.is_some() {
            let frame = self.render_frame()?;
            let n = frame.len();
            self.stack.resize(n * self.cfg.frame_stack, 0);
            for k in 0..self.cfg.frame_stack {
                self.stack[k * n..(k + 1) * n].copy_from_slice(&frame);
            }
        }
        Ok(self.time_step(0.0, true, false))
    }

    /// Advance by one agent step (`action_repeat` env steps). Actions outside the bounds
    /// are clipped; a wrong length or a non-finite value is an error and changes nothing.
    pub fn step(&mut self, action: &[f32]) -> Result<TimeStep, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset(if self.env_steps == 0 {
                "before the first reset"
            } else {
                "after the episode's last step"
            }));
        }
        if action.len() != self.action_spec.dim {
            return Err(EnvError::ActionShape {
                expected: self.action_spec.dim,
                got: action.len(),
            });
        }
        if action.iter().any(|a| !a.is_finite()) {
            return Err(EnvError::ActionNotFinite(action.to_vec()));
        }
        for (i, a) in action.iter().enumerate() {
            self.physics.ctrl_mut()[i] =
                a.clamp(self.action_spec.low[i], self.action_spec.high[i]) as f64;
        }
        let mut reward = 0.0;
        let frame_len = 3 * self.cfg.image_size * self.cfg.image_size;
        let left = self.task.episode_env_steps() - self.env_steps;
        let repeats = self.cfg.action_repeat.min(left);
        for k in 0..repeats {
            control_step(&mut self.physics, self.task.sub_steps());
            self.env_steps += 1;
            if !self
                .physics
                .qpos()
                .iter()
                .chain(self.physics.qvel())
                .all(|v| v.is_finite())
            {
                self.needs_reset = true;
                return Err(EnvError::Diverged(self.env_steps));
            }
            reward += self.task.reward(&self.physics);
            if self.cfg.render_every_repeat && self.renderer.is_some() {
                let frame = self.render_frame()?;
                self.stack[k * frame_len..(k + 1) * frame_len].copy_from_slice(&frame);
            }
        }
        if self.cfg.render_every_repeat
            && self.renderer.is_some()
            && repeats < self.cfg.action_repeat
        {
            // The episode's last, shorter step: repeat its last frame in the remaining slots.
            let last = self.stack[(repeats - 1) * frame_len..repeats * frame_len].to_vec();
            for k in repeats..self.cfg.action_repeat {
                self.stack[k * frame_len..(k + 1) * frame_len].copy_from_slice(&last);
            }
        }
        if !self.cfg.render_every_repeat && self.renderer.is_some() {
            let frame = self.render_frame()?;
            let n = frame.len();
            self.stack.copy_within(n.., 0);
            let end = self.stack.len();
            self.stack[end - n..].copy_from_slice(&frame);
        }
        let last = self.env_steps >= self.task.episode_env_steps();
        if last {
            self.needs_reset = true;
        }
        Ok(self.time_step(reward, false, last))
    }

    /// The newest frame of the current observation, `3 x H x W` (the whole stack with
    /// render_every_repeat). Empty for state observations.
    pub fn latest_frame(&self) -> &[u8] {
        if self.cfg.render_every_repeat {
            return &self.stack;
        }
        let n = 3 * self.cfg.image_size * self.cfg.image_size;
        if self.stack.len() < n {
            &[]
        } else {
            &self.stack[self.stack.len() - n..]
        }
    }

    /// A frame of the current physics state, `3 x H x W` (pixel envs; state envs have no
    /// renderer and return an error).
    pub fn render_current(&mut self) -> Result<Vec<u8>, EnvError> {
        if self.renderer.is_none() {
            return Err(EnvError::BadConfig(
                "a state environment has no renderer".into(),
            ));
        }
        self.render_frame()
    }

    fn render_frame(&mut self) -> Result<Vec<u8>, EnvError> {
        let r = self.renderer.as_mut().expect("pixel env has a renderer");
        let (w, h) = r.size();
        let hwc = r.render(&mut self.physics)?;
        Ok(hwc_to_chw(hwc, h, w))
    }

    fn time_step(&mut self, reward: f64, first: bool, last: bool) -> TimeStep {
        let observation = match self.cfg.obs {
            ObsMode::Pixels => Obs::Pixels(self.stack.clone()),
            ObsMode::State => {
                self.task.state_observation(&self.physics, &mut self.state);
                Obs::State(self.state.clone())
            }
        };
        TimeStep {
            observation,
            reward,
            discount: 1.0,
            first,
            last,
        }
    }

    /// The physics (MuJoCo data with its model), to read anything.
    pub fn physics(&self) -> &Physics {
        &self.physics
    }

    /// Mutable physics, e.g. to render it with another [`Renderer`] (videos).
    pub fn physics_mut(&mut self) -> &mut Physics {
        &mut self.physics
    }

    /// A renderer of the task's camera at a viewing size (videos), on `gl`, independent of
    /// the observation renderer.
    pub fn open_viewer(&mut self, size: usize, gl: GlChoice) -> Result<Renderer, RenderError> {
        let camera = self.task.camera();
        Renderer::open(&mut self.physics, camera, size, size, gl, RenderLook::Auto)
    }

    /// Joint positions.
    pub fn qpos(&self) -> &[f64] {
        self.physics.qpos()
    }

    /// Joint velocities.
    pub fn qvel(&self) -> &[f64] {
        self.physics.qvel()
    }

    /// Set the physics state and recompute everything derived from it (forward kinematics).
    /// The observation is not re-rendered until the next step.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        let (nq, nv) = (self.physics.qpos().len(), self.physics.qvel().len());
        if qpos.len() != nq || qvel.len() != nv {
            return Err(EnvError::BadConfig(format!(
                "state needs {nq} qpos and {nv} qvel values"
            )));
        }
        self.physics.qpos_mut().copy_from_slice(qpos);
        self.physics.qvel_mut().copy_from_slice(qvel);
        self.physics.forward();
        Ok(())
    }

    /// The current reward of the task for the physics state (no step).
    pub fn current_reward(&self) -> f64 {
        self.task.reward(&self.physics)
    }

    /// Everything needed to continue the current episode exactly (for resume): physics
    /// state, step count and the frame stack. The env RNG is only used at reset, and the
    /// train loop reseeds every episode, so it is not part of the snapshot.
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            qpos: self.physics.qpos().to_vec(),
            qvel: self.physics.qvel().to_vec(),
            ctrl: self.physics.ctrl().to_vec(),
            time: self.physics.ffi().time,
            env_steps: self.env_steps,
            needs_reset: self.needs_reset,
            stack: self.stack.clone(),
        }
    }

    /// Continue from a snapshot taken of an env with the same configuration.
    pub fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError> {
        if snap.ctrl.len() != self.physics.ctrl().len()
            || (!snap.stack.is_empty()
                && self.renderer.is_some()
                && snap.stack.len()
                    != 3 * self.cfg.frame_stack * self.cfg.image_size * self.cfg.image_size)
        {
            return Err(EnvError::BadConfig(
                "snapshot is from an env of another shape".into(),
            ));
        }
        self.set_state(&snap.qpos, &snap.qvel)?;
        self.physics.ctrl_mut().copy_from_slice(&snap.ctrl);
        // SAFETY: time is a plain f64 field of mjData.
        unsafe { self.physics.ffi_mut().time = snap.time };
        self.env_steps = snap.env_steps;
        self.needs_reset = snap.needs_reset;
        self.stack = snap.stack.clone();
        Ok(())
    }
}

/// A saved mid-episode env state (see [`Env::snapshot`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSnapshot {
    /// Joint positions.
    pub qpos: Vec<f64>,
    /// Joint velocities.
    pub qvel: Vec<f64>,
    /// Controls.
    pub ctrl: Vec<f64>,
    /// Simulation time.
    pub time: f64,
    /// Env steps done in the episode (read from `physics_steps` in checkpoints saved before
    /// the rename).
    #[serde(alias = "physics_steps")]
    pub env_steps: usize,
    /// Whether the episode had ended.
    pub needs_reset: bool,
    /// The frame stack (pixels), empty for state; hex text in JSON (compact enough for one
    /// 9x64x64 stack).
    #[serde(with = "crate::hex::serde")]
    pub stack: Vec<u8>,
}

/// One control step of `sub_steps` physics steps, the way dm_control's default ("legacy")
/// `Physics.step` runs it, so that what is read afterwards describes the state the step ended
/// in:
/// - RK4: `mj_step` `sub_steps` times, then `mj_step1`. `mj_step` alone leaves the kinematics
///   (`xpos`, `xmat`, sites, position and velocity sensors) of the last Runge-Kutta stage, not
///   of the new `qpos`/`qvel`.
/// - Every other integrator: `mj_step1` already ran for the current state (`mj_forward` at
///   reset, or the end of the previous control step), so the step finishes with `mj_step2`,
///   runs the remaining sub-steps with `mj_step`, then runs `mj_step1`.
///
/// Either way the position and velocity stages are those of the new state, and the
/// acceleration stage (forces, touch sensors) stays that of the last sub-step, as in
/// dm_control; a full `mj_forward` would recompute that too, which dm_control does not.
pub fn control_step(physics: &mut Physics, sub_steps: usize) {
    let rk4 = physics.model().ffi().opt.integrator
        == mujoco_rs::mujoco_c::mjtIntegrator::mjINT_RK4 as i32;
    if rk4 {
        for _ in 0..sub_steps {
            physics.step();
        }
    } else {
        physics.step2();
        for _ in 1..sub_steps {
            physics.step();
        }
    }
    physics.step1();
}

/// Convert an `H x W x 3` image to `3 x H x W`.
pub fn hwc_to_chw(hwc: &[u8], h: usize, w: usize) -> Vec<u8> {
    let img = ndarray::ArrayView3::from_shape((h, w, 3), hwc).expect("an H x W x 3 image");
    img.permuted_axes([2, 0, 1]).iter().copied().collect()
}

/// Convert a `3 x H x W` frame to `H x W x 3` (for images and videos).
pub fn chw_to_hwc(chw: &[u8], h: usize, w: usize) -> Vec<u8> {
    let img = ndarray::ArrayView3::from_shape((3, h, w), chw).expect("a 3 x H x W frame");
    img.permuted_axes([1, 2, 0]).iter().copied().collect()
}
