//! The DDPG agent (Lillicrap et al. 2016) from pixels or from state, with the later options
//! (n-step, random-shift augmentation, twin critics and target smoothing, LayerNorm trunk).
//!
//! One code path serves both observation kinds: the pixel variant runs a conv encoder, the
//! state variant passes the state vector through (optionally batch-normalised), and the same
//! actor/critic MLPs and update follow.
//!
//! Layout of the pixel agent with the shared encoder (the default):
//! - the encoder (+ trunk) is trained by the critic loss only; the actor reads detached
//!   features;
//! - a soft-updated target encoder, target critic and target actor compute the TD target
//!   `y = reward_scale * r + discount * min_i Q'_i(s', mu'(s') [+ clipped noise])`,
//!   where `discount` comes from the replay (it already holds gamma^n and env discounts).
//!
//! Parameters of each group (encoder, critic, actor) live in one flat buffer (see
//! [`params`]); Adam ([`optim`]) and the soft updates are single passes over those buffers,
//! and their state is checkpointed bit-exactly ([`checkpoint`]).

pub mod augment;
pub mod checkpoint;
mod checks;
pub mod config;
pub mod flops;
mod group;
pub mod networks;
pub mod noise;
pub mod optim;
pub mod params;
pub mod policy_file;
mod update;

use std::path::Path;

use tch::{Device, Kind, Tensor};

pub use augment::random_shift_host;
pub use config::{AgentConfig, Exploration, PixelRange, Precision, Preset};
use networks::{Critic, Encoder, Mlp};
use noise::{AgentRng, ColoredNoise, OuNoise, linear_schedule};
use params::Builder;

pub use checks::{
    BYTES_PER_PARAM, DeviceName, check_conv_stack, check_device, check_memory, device_name,
    parse_device,
};
pub use group::ParamGroup;
pub use update::{UpdateParts, UpdateStats};

/// Length of the colored exploration noise's sequences until [`Agent::set_noise_horizon`] sets
/// the episode's: dm_control's episodes of 1000 control steps at action repeat 1.
pub const DEFAULT_NOISE_HORIZON: usize = 1000;

/// Errors of the agent module.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Invalid configuration value or unknown preset.
    #[error("agent config: {0}")]
    Config(String),
    /// Input of the wrong size or kind.
    #[error("agent input: {0}")]
    Shape(String),
    /// Device not available or not understood.
    #[error("device: {0}")]
    Device(String),
    /// Checkpoint unreadable, foreign or not matching this agent.
    #[error("checkpoint {path}: {msg}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong.
        msg: String,
    },
    /// File system error.
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
    /// libtorch error.
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

/// What the agent observes: the env's observation spec (stacked u8 frames, channel-first, or
/// an f32 state vector) is the agent's input shape as it is; inputs are [`ObsRef`]s, a batch
/// of `n` observations being one view over their concatenated data.
pub use crate::obs::{Obs, ObsRef, ObsSpec};

/// A CPU copy of an agent's acting weights (see [`Agent::policy_weights`]); `Send`, so it
/// can go to the actor thread.
pub struct PolicyWeights {
    /// (parameters, buffers) of each acting group, flat.
    sets: Vec<(Tensor, Tensor)>,
}

/// The DDPG agent.
pub struct Agent {
    cfg: AgentConfig,
    obs: ObsSpec,
    action_dim: usize,
    device: Device,
    encoder: Encoder,
    critic: Critic,
    actor: Mlp,
    /// The encoder's parameters, trained by the critic (shared with the actor unless
    /// `separate_encoders`), with their target copy and optimiser.
    encoder_params: ParamGroup,
    /// The critic heads' parameters.
    critic_params: ParamGroup,
    /// The actor's own encoder's parameters (`separate_encoders` only).
    actor_encoder_params: Option<ParamGroup>,
    /// The actor's parameters.
    actor_params: ParamGroup,
    compute_kind: Kind,
    /// The actor has its own trunk and reads the (detached) conv features.
    actor_trunk: bool,
    rng: AgentRng,
    ou: OuNoise,
    colored: ColoredNoise,
    updates: u64,
}

fn host_tensor_u8(data: &[u8], shape: &[i64], device: Device) -> Tensor {
    // SAFETY: the tensor borrows `data`; it is either copied to another device right away or
    // used only inside the caller, while `data` is alive (nothing derived from it escapes: the
    // first op on it allocates a new tensor).
    let t = unsafe { Tensor::from_blob(data.as_ptr(), shape, &[], Kind::Uint8, Device::Cpu) };
    if device == Device::Cpu {
        t
    } else {
        t.to_device(device)
    }
}

impl Agent {
    /// Parameters and buffers of all its networks (online copies).
    pub fn numel(&self) -> i64 {
        [
            &self.encoder_params,
            &self.critic_params,
            &self.actor_params,
        ]
        .into_iter()
        .chain(self.actor_encoder_params.as_ref())
        .fold(0i64, |n, g| n.saturating_add(g.online.numel()))
    }

    /// Builds the networks (weights from `seed`), their targets and optimisers on `device`.
    pub fn new(
        cfg: &AgentConfig,
        obs: ObsSpec,
        action_dim: usize,
        device: Device,
        seed: u64,
    ) -> Result<Self, AgentError> {
        cfg.validate()?;
        if action_dim == 0 || obs.numel() == 0 {
            return Err(AgentError::Config(
                "action_dim and observation size must be > 0".into(),
            ));
        }
        if let ObsSpec::Pixels { height, width, .. } = obs {
            check_conv_stack(cfg, height, width)?;
        }
        check_device(device)?;
        let mut rng = AgentRng::new(seed);
        // Only the pixel encoder's products run in bf16; a state agent is all fp32 heads.
        let ck = if obs.is_pixels() {
            config::compute_kind(cfg.precision, device)
        } else {
            Kind::Float
        };
        let a = action_dim as i64;

        // Every network is declared first, and its size checked against the memory, before
        // anything is allocated; the groups are then built in a fixed order (the order the
        // seeded initialisation draws in).
        let mut be = Builder::default();
        let encoder = Encoder::build(cfg, &obs, &mut be, ck);
        encoder.check().map_err(AgentError::Config)?;
        let feat = encoder.out_dim();

        let mut bc = Builder::default();
        // Heads read the conv features directly when the encoder has no trunk (pixels only).
        let wide = obs.is_pixels() && encoder.conv_dim() == feat && cfg.trunk_dim == 0;
        let critic = Critic::build(cfg, feat, a, wide, &mut bc, ck);

        let mut b_actor_encoder = cfg.separate_encoders.then(|| {
            let mut b = Builder::default();
            let _ = Encoder::build(cfg, &obs, &mut b, ck);
            b
        });

        // The DrQ-v2 actor (own trunk over the conv features) only exists where the encoder
        // has a trunk: pixels with trunk_dim > 0.
        let actor_trunk = cfg.actor_trunk && obs.is_pixels() && cfg.trunk_dim > 0;
        let mut ba = Builder::default();
        let actor = if actor_trunk {
            let t = cfg.trunk_dim as i64;
            Mlp::actor(cfg, encoder.conv_dim(), a, Some(t), false, &mut ba, ck)
        } else {
            Mlp::actor(cfg, feat, a, None, wide, &mut ba, ck)
        };
        let numel = [&be, &bc, &ba]
            .into_iter()
            .chain(b_actor_encoder.as_ref())
            .fold(0i64, |n, b| n.saturating_add(b.numel()));
        check_memory(numel, device, crate::hw::mem_available())?;

        let encoder_params = ParamGroup::new(be.build(&mut rng, device), cfg.critic_lr, cfg, 0.0);
        let critic_params = ParamGroup::new(
            bc.build(&mut rng, device),
            cfg.critic_lr,
            cfg,
            cfg.critic_weight_decay,
        );
        let actor_encoder_params = b_actor_encoder
            .take()
            .map(|b| ParamGroup::new(b.build(&mut rng, device), cfg.actor_lr, cfg, 0.0));
        let actor_params = ParamGroup::new(ba.build(&mut rng, device), cfg.actor_lr, cfg, 0.0);

        Ok(Agent {
            cfg: cfg.clone(),
            obs,
            action_dim,
            device,
            encoder,
            critic,
            actor,
            encoder_params,
            critic_params,
            actor_encoder_params,
            actor_params,
            compute_kind: ck,
            actor_trunk,
            rng,
            ou: OuNoise::new(action_dim, cfg.ou_theta, cfg.ou_sigma, cfg.ou_dt),
            colored: ColoredNoise::new(action_dim, cfg.noise_beta, DEFAULT_NOISE_HORIZON),
            updates: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &AgentConfig {
        &self.cfg
    }

    /// The observation shape.
    pub fn obs_spec(&self) -> ObsSpec {
        self.obs
    }

    /// Action dimensions.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The device the networks live on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// The resolved compute kind (`Kind::Float` or `Kind::BFloat16`, from `precision`).
    pub fn compute_kind(&self) -> Kind {
        self.compute_kind
    }

    /// Number of updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The parameter groups as `(name, group)`: `encoder`, `critic`, [`actor_encoder`], `actor`.
    pub fn groups(&self) -> Vec<(&'static str, &ParamGroup)> {
        let mut v = vec![
            ("encoder", &self.encoder_params),
            ("critic", &self.critic_params),
        ];
        if let Some(g) = &self.actor_encoder_params {
            v.push(("actor_encoder", g));
        }
        v.push(("actor", &self.actor_params));
        v
    }

    /// The weights that read the flattened conv features, as `(group, view index)`: their first
    /// `C * H * W` input columns follow the features' (H, W, C) order (checkpoint format 2;
    /// format 1 had (C, H, W)). Empty for state.
    pub fn conv_reading_weights(&self) -> Vec<(&'static str, usize)> {
        if !self.obs.is_pixels() {
            return Vec::new();
        }
        let mut v = Vec::new();
        let trunk = self.encoder.conv_reading_weight();
        if let Some(i) = trunk {
            v.push(("encoder", i));
            if self.actor_encoder_params.is_some() {
                // The actor's own encoder has the same structure, hence the same indices.
                v.push(("actor_encoder", i));
            }
        } else {
            // No trunk: the heads read the conv features themselves.
            for h in &self.critic.heads {
                v.push(("critic", h.input_weight()));
            }
        }
        if self.actor_trunk || trunk.is_none() {
            v.push(("actor", self.actor.input_weight()));
        }
        v
    }

    pub(super) fn groups_mut(&mut self) -> Vec<(&'static str, &mut ParamGroup)> {
        let mut v = vec![
            ("encoder", &mut self.encoder_params),
            ("critic", &mut self.critic_params),
        ];
        if let Some(g) = &mut self.actor_encoder_params {
            v.push(("actor_encoder", g));
        }
        v.push(("actor", &mut self.actor_params));
        v
    }

    /// How many observations `obs` holds: its length over the observation size, which must
    /// divide it and be of the agent's kind (`what` names the caller in the error).
    pub(super) fn obs_count(&self, obs: ObsRef, what: &str) -> Result<usize, AgentError> {
        let m = self.obs.numel();
        if !obs.is_kind_of(self.obs) || obs.is_empty() || !obs.len().is_multiple_of(m) {
            return Err(AgentError::Shape(format!(
                "{what}: expected {} observations of {m} numbers each, got {} {} numbers",
                self.obs.kind_name(),
                obs.len(),
                obs.kind_name()
            )));
        }
        Ok(obs.len() / m)
    }

    pub(super) fn obs_tensor(&self, obs: ObsRef, n: usize) -> Result<Tensor, AgentError> {
        let b = n as i64;
        match (self.obs, obs) {
            (
                ObsSpec::Pixels {
                    channels,
                    height,
                    width,
                },
                ObsRef::Pixels(d),
            ) => {
                if d.len() != n * self.obs.numel() {
                    return Err(AgentError::Shape(format!(
                        "pixel observations: expected {} bytes ({n} x {channels}x{height}x{width}), got {}",
                        n * self.obs.numel(),
                        d.len()
                    )));
                }
                Ok(host_tensor_u8(
                    d,
                    &[b, channels as i64, height as i64, width as i64],
                    self.device,
                ))
            }
            (ObsSpec::State { dim }, ObsRef::State(d)) => {
                if d.len() != n * dim {
                    return Err(AgentError::Shape(format!(
                        "state observations: expected {} floats ({n} x {dim}), got {}",
                        n * dim,
                        d.len()
                    )));
                }
                Ok(Tensor::from_slice(d)
                    .view([b, dim as i64])
                    .to_device(self.device))
            }
            (ObsSpec::Pixels { .. }, ObsRef::State(_)) => Err(AgentError::Shape(
                "pixel agent needs u8 observations".into(),
            )),
            (ObsSpec::State { .. }, ObsRef::Pixels(_)) => Err(AgentError::Shape(
                "state agent needs f32 observations".into(),
            )),
        }
    }

    /// Action for one observation (C*H*W bytes for pixels, the state vector for state), with
    /// exploration noise when `explore`, clamped to [-1, 1]. `step` (env steps so far) drives
    /// the Gaussian std schedule.
    pub fn act(&mut self, obs: ObsRef, explore: bool, step: u64) -> Result<Vec<f32>, AgentError> {
        let x = self.obs_tensor(obs, 1)?;
        let mu = self.policy_pre_tanh(&x).tanh();
        let mu: Vec<f32> = Vec::try_from(mu.to_device(Device::Cpu).view([-1]))?;
        let mut out = mu;
        if explore {
            match self.cfg.exploration {
                Exploration::Ou => {
                    let n = self.ou.sample(&mut self.rng);
                    out.iter_mut().zip(n).for_each(|(a, e)| *a += *e as f32);
                }
                Exploration::Gaussian => {
                    let sd = self.exploration_std(step);
                    for a in out.iter_mut() {
                        *a += (sd * self.rng.normal()) as f32;
                    }
                }
                Exploration::Colored => {
                    let sd = self.exploration_std(step);
                    let n = self.colored.sample(&mut self.rng);
                    out.iter_mut()
                        .zip(n)
                        .for_each(|(a, e)| *a += (sd * *e) as f32);
                }
            }
        }
        out.iter_mut().for_each(|a| *a = a.clamp(-1.0, 1.0));
        Ok(out)
    }

    /// What the actor reads out of `(conv features, features)`.
    pub(super) fn actor_input(&self, (conv, feat): (Tensor, Tensor)) -> Tensor {
        if self.actor_trunk { conv } else { feat }
    }

    /// The Gaussian exploration std at `step` (the schedule; also used for target smoothing
    /// when `target_noise_follows_schedule`).
    pub fn exploration_std(&self, step: u64) -> f64 {
        linear_schedule(
            self.cfg.std_start,
            self.cfg.std_end,
            self.cfg.std_steps,
            step,
        )
    }

    /// A uniform random action in [-1, 1] from the agent's seeded RNG (warm-up).
    pub fn random_action(&mut self) -> Vec<f32> {
        (0..self.action_dim)
            .map(|_| self.rng.uniform_range(-1.0, 1.0) as f32)
            .collect()
    }

    /// Resets the OU process and starts a new colored-noise sequence (call at every episode
    /// start).
    pub fn reset_noise(&mut self) {
        self.ou.reset();
        self.colored.reset();
    }

    /// Sets the length of the colored exploration noise's sequences to the episode's length in
    /// agent steps (before a checkpoint is loaded: the noise state it holds has this length).
    pub fn set_noise_horizon(&mut self, agent_steps: usize) {
        self.colored.set_horizon(agent_steps);
    }

    /// The actor's output before its tanh for a batch of observations (online networks,
    /// evaluation mode): how deep in saturation the policy is. For tests and diagnostics.
    pub fn actor_pre_tanh(&self, obs: ObsRef) -> Result<Vec<f32>, AgentError> {
        let n = self.obs_count(obs, "actor_pre_tanh")?;
        let x = self.obs_tensor(obs, n)?;
        let pre = self.policy_pre_tanh(&x);
        Ok(Vec::try_from(pre.to_device(Device::Cpu).view([-1]))?)
    }

    /// The online policy's pre-tanh output for a batch of observations, evaluation mode, no
    /// graph (acting, diagnostics).
    pub(super) fn policy_pre_tanh(&self, x: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let enc = self
                .actor_encoder_params
                .as_ref()
                .unwrap_or(&self.encoder_params);
            let f = self.actor_input(self.encoder.forward_both(&enc.online, x, false));
            self.actor
                .forward_pre(&self.actor_params.online, &f, None, false)
        })
    }

    /// Q(s, a) of the online first critic head in evaluation mode, for a batch of `n`
    /// observations and `n * action_dim` actions.
    pub fn q_values(&self, obs: ObsRef, action: &[f32]) -> Result<Vec<f32>, AgentError> {
        let n = self.obs_count(obs, "q_values")?;
        if action.len() != n * self.action_dim {
            return Err(AgentError::Shape(format!(
                "q_values: expected {} actions for {n} observations, got {}",
                n * self.action_dim,
                action.len()
            )));
        }
        let x = self.obs_tensor(obs, n)?;
        let a = Tensor::from_slice(action)
            .view([n as i64, self.action_dim as i64])
            .to_device(self.device);
        let q = tch::no_grad(|| {
            let f = self.encoder.forward(&self.encoder_params.online, &x, false);
            self.critic.q1(&self.critic_params.online, &f, &a, false)
        });
        Ok(Vec::try_from(q.to_device(Device::Cpu).view([-1]))?)
    }

    /// The critic encoder's output for a batch of `n` observations, evaluation mode, as
    /// `n * feature_dim` fp32 numbers: the trunk's output, the flattened conv features without
    /// a trunk, the state vector (after its batch norm) for state, or its trunk's output (then the
    /// state, with `state_trunk_concat`).
    pub fn features(&self, obs: ObsRef) -> Result<Vec<f32>, AgentError> {
        let n = self.obs_count(obs, "features")?;
        let x = self.obs_tensor(obs, n)?;
        let f = tch::no_grad(|| self.encoder.forward(&self.encoder_params.online, &x, false));
        Ok(Vec::try_from(
            f.to_kind(Kind::Float).to_device(Device::Cpu).view([-1]),
        )?)
    }

    /// Q(f, a) of the online first critic head in evaluation mode, on `n` feature vectors
    /// (as [`Agent::features`] gives them) and `n * action_dim` actions.
    pub fn q_of_features(
        &self,
        features: &[f32],
        action: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, AgentError> {
        let d = self.encoder.out_dim() as usize;
        if n == 0 || action.len() != n * self.action_dim || features.len() != n * d {
            return Err(AgentError::Shape(format!(
                "q_of_features: expected {n} x {d} features and {n} x {} actions, got {} and {}",
                self.action_dim,
                features.len(),
                action.len()
            )));
        }
        let f = Tensor::from_slice(features)
            .view([n as i64, d as i64])
            .to_device(self.device);
        let a = Tensor::from_slice(action)
            .view([n as i64, self.action_dim as i64])
            .to_device(self.device);
        let q = tch::no_grad(|| self.critic.q1(&self.critic_params.online, &f, &a, false));
        Ok(Vec::try_from(q.to_device(Device::Cpu).view([-1]))?)
    }

    /// The groups [`Agent::act`] reads: the encoder the actor uses, and the actor.
    fn policy_groups(&self) -> [&ParamGroup; 2] {
        [
            self.actor_encoder_params
                .as_ref()
                .unwrap_or(&self.encoder_params),
            &self.actor_params,
        ]
    }

    /// A CPU copy of the weights [`Agent::act`] reads (the actor's encoder and the actor,
    /// with batch-norm statistics), for a policy copy on another thread (the actor thread).
    pub fn policy_weights(&self) -> PolicyWeights {
        let _g = tch::no_grad_guard();
        let host = |t: &Tensor| {
            if t.device() == Device::Cpu {
                t.detach().copy()
            } else {
                t.detach().to_device(Device::Cpu)
            }
        };
        PolicyWeights {
            sets: self
                .policy_groups()
                .iter()
                .map(|g| (host(&g.online.data), host(&g.online.buf)))
                .collect(),
        }
    }

    /// Loads weights taken with [`Agent::policy_weights`] from an agent of the same
    /// configuration into this agent's acting networks (critic and optimisers untouched).
    pub fn load_policy_weights(&mut self, w: &PolicyWeights) -> Result<(), AgentError> {
        let _g = tch::no_grad_guard();
        let groups = self.policy_groups();
        let fits = w.sets.len() == groups.len()
            && groups.iter().zip(&w.sets).all(|(g, (d, b))| {
                g.online.data.size() == d.size() && g.online.buf.size() == b.size()
            });
        if !fits {
            return Err(AgentError::Shape(
                "policy weights from an agent of another architecture".into(),
            ));
        }
        for (g, (d, b)) in groups.iter().zip(&w.sets) {
            g.online.data.shallow_clone().copy_(d);
            g.online.buf.shallow_clone().copy_(b);
        }
        Ok(())
    }

    /// Saves networks, targets, optimiser states, RNG, noise state and counters to `path`
    /// (safetensors; written to a temporary file and renamed, so a crash never leaves a
    /// half-written checkpoint under `path`).
    pub fn save(&self, path: &Path) -> Result<(), AgentError> {
        checkpoint::save(self, path)
    }

    /// Restores everything [`Agent::save`] wrote. The file must come from an agent of the same
    /// architecture (observation, action size, layer layout); otherwise a clear error is
    /// returned and the agent is left unchanged.
    pub fn load(&mut self, path: &Path) -> Result<(), AgentError> {
        checkpoint::load(self, path)
    }

    /// Saves the acting networks only (encoder used by the actor as `encoder.*`, actor as
    /// `actor.*`, PyTorch naming: `conv0.weight`, `fc0.bias`, `out.weight`, ...), as
    /// safetensors loadable with `safetensors.torch.load_file`.
    /// With `env`, the description in the file's metadata also names the env settings the
    /// policy expects (see [`policy_file`]).
    pub fn save_policy_safetensors(
        &self,
        path: &Path,
        env: Option<&policy_file::EnvInfo>,
    ) -> Result<(), AgentError> {
        policy_file::save(self, path, env)
    }
}

#[cfg(test)]
mod tests;
