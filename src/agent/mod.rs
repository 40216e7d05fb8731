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
use noise::{AgentRng, OuNoise, linear_schedule};
use params::Builder;

pub use checks::{
    BYTES_PER_PARAM, DeviceName, check_conv_stack, check_device, check_memory, device_name,
    parse_device,
};
pub use group::ParamGroup;
pub use update::{UpdateParts, UpdateStats};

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
    /// Encoder trained by the critic (shared with the actor unless `separate_encoders`).
    enc: ParamGroup,
    critic_g: ParamGroup,
    /// The actor's own encoder (`separate_encoders` only).
    actor_enc: Option<ParamGroup>,
    actor_g: ParamGroup,
    compute_kind: Kind,
    /// The actor has its own trunk and reads the (detached) conv features.
    actor_trunk: bool,
    rng: AgentRng,
    ou: OuNoise,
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
        [&self.enc, &self.critic_g, &self.actor_g]
            .into_iter()
            .chain(self.actor_enc.as_ref())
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

        let mut b_actor_enc = cfg.separate_encoders.then(|| {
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
            .chain(b_actor_enc.as_ref())
            .fold(0i64, |n, b| n.saturating_add(b.numel()));
        check_memory(numel, device, crate::hw::mem_available())?;

        let enc = ParamGroup::new(be.build(&mut rng, device), cfg.critic_lr, cfg, 0.0);
        let critic_g = ParamGroup::new(
            bc.build(&mut rng, device),
            cfg.critic_lr,
            cfg,
            cfg.critic_weight_decay,
        );
        let actor_enc = b_actor_enc
            .take()
            .map(|b| ParamGroup::new(b.build(&mut rng, device), cfg.actor_lr, cfg, 0.0));
        let actor_g = ParamGroup::new(ba.build(&mut rng, device), cfg.actor_lr, cfg, 0.0);

        Ok(Agent {
            cfg: cfg.clone(),
            obs,
            action_dim,
            device,
            encoder,
            critic,
            actor,
            enc,
            critic_g,
            actor_enc,
            actor_g,
            compute_kind: ck,
            actor_trunk,
            rng,
            ou: OuNoise::new(action_dim, cfg.ou_theta, cfg.ou_sigma, cfg.ou_dt),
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
        let mut v = vec![("encoder", &self.enc), ("critic", &self.critic_g)];
        if let Some(g) = &self.actor_enc {
            v.push(("actor_encoder", g));
        }
        v.push(("actor", &self.actor_g));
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
            if self.actor_enc.is_some() {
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
        let mut v = vec![("encoder", &mut self.enc), ("critic", &mut self.critic_g)];
        if let Some(g) = &mut self.actor_enc {
            v.push(("actor_encoder", g));
        }
        v.push(("actor", &mut self.actor_g));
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

    /// Resets the OU process (call at every episode start).
    pub fn reset_noise(&mut self) {
        self.ou.reset();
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
            let enc = self.actor_enc.as_ref().unwrap_or(&self.enc);
            let f = self.actor_input(self.encoder.forward_both(&enc.online, x, false));
            self.actor
                .forward_pre(&self.actor_g.online, &f, None, false)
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
            let f = self.encoder.forward(&self.enc.online, &x, false);
            self.critic.q1(&self.critic_g.online, &f, &a, false)
        });
        Ok(Vec::try_from(q.to_device(Device::Cpu).view([-1]))?)
    }

    /// The critic encoder's output for a batch of `n` observations, evaluation mode, as
    /// `n * feature_dim` fp32 numbers: the trunk's output, the flattened conv features without
    /// a trunk, the state vector (after its batch norm) for state.
    pub fn features(&self, obs: ObsRef) -> Result<Vec<f32>, AgentError> {
        let n = self.obs_count(obs, "features")?;
        let x = self.obs_tensor(obs, n)?;
        let f = tch::no_grad(|| self.encoder.forward(&self.enc.online, &x, false));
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
        let q = tch::no_grad(|| self.critic.q1(&self.critic_g.online, &f, &a, false));
        Ok(Vec::try_from(q.to_device(Device::Cpu).view([-1]))?)
    }

    /// The groups [`Agent::act`] reads: the encoder the actor uses, and the actor.
    fn policy_groups(&self) -> [&ParamGroup; 2] {
        [self.actor_enc.as_ref().unwrap_or(&self.enc), &self.actor_g]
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
mod tests {
    use super::*;

    #[test]
    fn parse_device_accepts_cpu_auto_and_rejects_garbage() {
        tch::set_num_threads(1);
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        assert_eq!(parse_device(" CPU ").unwrap(), Device::Cpu);
        let auto = parse_device("auto").unwrap();
        assert_eq!(auto == Device::Cpu, !tch::Cuda::is_available());
        assert!(matches!(parse_device("tpu"), Err(AgentError::Device(_))));
        assert!(matches!(parse_device("cuda:x"), Err(AgentError::Device(_))));
        if !tch::Cuda::is_available() {
            let e = parse_device("cuda").unwrap_err().to_string();
            assert!(e.contains("cuda:0 requested"), "{e}");
        }
        // Names read without asking the machine (a config for a GPU node, checked elsewhere).
        assert_eq!(device_name(" Auto").unwrap(), DeviceName::Auto);
        assert_eq!(device_name("gpu").unwrap(), DeviceName::Cuda(0));
        assert_eq!(device_name("cuda:7").unwrap(), DeviceName::Cuda(7));
        assert!(device_name("cuda:-1").is_err() && device_name("tpu").is_err());
    }

    /// Networks too large for the memory are refused by their size, before allocation; an
    /// unknown amount of memory is not checked. Off the CPU, the host memory checked is that
    /// of the initial values alone.
    #[test]
    fn networks_larger_than_the_memory_are_refused() {
        let e = check_memory(1_000_000, Device::Cpu, Some(23_999_999))
            .unwrap_err()
            .to_string();
        assert!(e.contains("1000000 parameters, about 0.02 GB"), "{e}");
        check_memory(1_000_000, Device::Cpu, Some(24_000_000)).unwrap();
        check_memory(1_000_000, Device::Cuda(0), Some(8_000_000)).unwrap();
        let e = check_memory(1_000_000, Device::Cuda(0), Some(7_999_999))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("about 0.01 GB of memory to make their initial values in"),
            "{e}"
        );
        check_memory(i64::MAX, Device::Cpu, None).unwrap();
        assert!(check_memory(i64::MAX, Device::Cpu, Some(u64::MAX - 1)).is_err());
        // Through Agent::new, where this machine says how much memory it has and that is less
        // than the 2.9 TB these networks would take.
        let cfg = AgentConfig {
            hidden: vec![200_000, 200_000],
            ..AgentConfig::preset(Preset::Default, false)
        };
        if crate::hw::mem_available().is_some_and(|a| a < 2_000_000_000_000) {
            let obs = ObsSpec::State { dim: 5 };
            let e = Agent::new(&cfg, obs, 1, Device::Cpu, 0)
                .err()
                .unwrap()
                .to_string();
            assert!(
                e.contains("more than the") && e.contains("agent.hidden"),
                "{e}"
            );
        }
    }

    #[test]
    fn emulated_bf16_warns_only_for_pixel_bf16_on_a_cpu_without_bf16_units() {
        use config::emulated_bf16_warning as warn;
        let (bf, f) = (Kind::BFloat16, Kind::Float);
        let w = warn(bf, Device::Cpu, true, false).expect("pixel bf16 on a plain CPU");
        assert!(w.contains("avx512_bf16") && w.contains("fp32"), "{w}");
        // Any one condition missing: no warning.
        assert_eq!(warn(bf, Device::Cpu, true, true), None);
        assert_eq!(warn(f, Device::Cpu, true, false), None);
        assert_eq!(warn(bf, Device::Cpu, false, false), None);
        assert_eq!(warn(bf, Device::Cuda(0), true, false), None);
    }

    #[test]
    fn precision_resolves() {
        use crate::hw::{cpu_has_fast_bf16, cuda_compute_capability};
        use config::compute_kind;
        assert_eq!(compute_kind(Precision::Fp32, Device::Cpu), Kind::Float);
        assert_eq!(compute_kind(Precision::Bf16, Device::Cpu), Kind::BFloat16);
        let auto = compute_kind(Precision::Auto, Device::Cpu);
        assert_eq!(auto == Kind::BFloat16, cpu_has_fast_bf16());
        // CUDA: bf16 from compute capability 8.0 (asked of the driver), fp32 before it or
        // where the driver cannot say (no driver here, or no such device).
        let cap = cuda_compute_capability(0);
        if tch::Cuda::is_available() {
            let (major, minor) =
                cap.expect("libtorch sees a GPU but the driver gave no capability");
            assert!(
                (3..100).contains(&major) && (0..10).contains(&minor),
                "{major}.{minor}"
            );
        }
        assert_eq!(
            compute_kind(Precision::Auto, Device::Cuda(0)) == Kind::BFloat16,
            cap.is_some_and(|(major, _)| major >= 8)
        );
        assert_eq!(cuda_compute_capability(4096), None);
        assert_eq!(
            compute_kind(Precision::Auto, Device::Cuda(4096)),
            Kind::Float
        );
        assert_eq!(
            compute_kind(Precision::Bf16, Device::Cuda(4096)),
            Kind::BFloat16
        );
        let c: AgentConfig = toml::from_str("precision = \"bf16\"").unwrap();
        assert_eq!(c.precision, Precision::Bf16);
        assert!(toml::from_str::<AgentConfig>("precision = \"fp16\"").is_err());
    }

    #[test]
    fn presets_exist_serialise_and_reject_unknown_keys() {
        for preset in Preset::ALL {
            for pixels in [true, false] {
                let c = AgentConfig::preset(preset, pixels);
                c.validate().unwrap();
                let text = toml::to_string(&c).unwrap();
                let back: AgentConfig = toml::from_str(&text).unwrap();
                assert_eq!(back, c);
            }
        }
        assert_eq!("paper".parse::<Preset>(), Ok(Preset::Paper));
        let e = "nope".parse::<Preset>().unwrap_err();
        assert_eq!(e, "unknown preset 'nope'; known presets: default, paper");
        let paper = AgentConfig::preset(Preset::Paper, true);
        assert_eq!(
            (paper.actor_lr, paper.critic_lr, paper.tau),
            (1e-4, 1e-3, 1e-3)
        );
        assert_eq!(
            (paper.batch_size, paper.reward_scale, paper.final_layer_init),
            (16, 0.1, 3e-4)
        );
        let s = AgentConfig::preset(Preset::Paper, false);
        assert_eq!(
            (s.batch_size, s.reward_scale, s.hidden.clone()),
            (64, 1.0, vec![400, 300])
        );
        assert!(toml::from_str::<AgentConfig>("tua = 0.1").is_err());
        // Partial tables fill the rest from Default; overrides layer on a preset.
        let partial: AgentConfig = toml::from_str("tau = 0.05").unwrap();
        assert_eq!(partial.tau, 0.05);
        // ...except the pre-tanh penalty, which is off when missing (older run directories).
        assert_eq!(partial.actor_pre_tanh_l2, 0.0);
        assert_eq!(AgentConfig::default().actor_pre_tanh_l2, 1e-3);
        // ...and the critic's LayerNorm, the same way.
        assert!(!partial.critic_layer_norm);
        assert!(AgentConfig::default().critic_layer_norm);
        let o = paper
            .with_overrides(&serde_json::json!({"n_step": 3, "augment": true}))
            .unwrap();
        assert_eq!((o.n_step, o.augment, o.tau), (3, true, 1e-3));
        assert!(
            paper
                .with_overrides(&serde_json::json!({"bogus": 1}))
                .is_err()
        );
        assert!(
            paper
                .with_overrides(&serde_json::json!({"tau": "x"}))
                .is_err()
        );
    }
}
