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
pub mod config;
pub mod flops;
pub mod networks;
pub mod noise;
pub mod optim;
pub mod params;
pub mod policy_file;

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

pub use augment::random_shift_host;
pub use config::{AgentConfig, Exploration, PixelRange, Precision, Preset};
use networks::{Critic, Encoder, Mlp};
use noise::{AgentRng, OuNoise, linear_schedule};
use optim::Adam;
use params::{Builder, ParamSet};

use crate::replay::Batch;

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

/// Losses and mean Q of one update (NaN where not fetched or not computed this update).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Critic MSE (summed over twin heads); `None` when the update skipped the critic or the
    /// stats were not fetched.
    pub critic_loss: Option<f32>,
    /// `-mean Q(s, mu(s))` (plus the pre-tanh penalty); `None` on updates where the actor is
    /// delayed (`policy_delay > 1`) or the stats were not fetched.
    pub actor_loss: Option<f32>,
    /// Mean of the first critic's Q(s, a) over the batch; `None` with the critic loss.
    pub q_mean: Option<f32>,
}

impl UpdateStats {
    fn none() -> Self {
        UpdateStats {
            critic_loss: None,
            actor_loss: None,
            q_mean: None,
        }
    }
}

/// Which parts of an update to run (see [`Agent::update_parts`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UpdateParts {
    /// Critic (and critic encoder) gradient step.
    pub critic: bool,
    /// Actor (and actor encoder, if separate) gradient step.
    pub actor: bool,
    /// Soft target updates of every group.
    pub targets: bool,
}

/// A batch uploaded to the device.
struct Prepared {
    /// Batch size.
    n: i64,
    /// `augment_m` shifted copies of the observations, one after the other (`m * n` rows).
    obs: Tensor,
    /// `augment_k` shifted copies of the next observations (`k * n` rows).
    next_obs: Tensor,
    reward: Tensor,
    discount: Tensor,
    action: Tensor,
    target_noise: Option<Tensor>,
}

/// What a critic step leaves for the rest of the update.
struct CriticStep {
    /// The critic loss (summed over twin heads), detached.
    loss: Tensor,
    /// Mean of the first head's Q(s, a).
    q_mean: Tensor,
    /// The critic encoder's (conv output, features) of the observations, detached, which the
    /// actor step reuses.
    features: (Tensor, Tensor),
}

/// Online network, its soft-updated target and its optimiser.
pub struct Group {
    /// Trained parameters.
    pub online: ParamSet,
    /// Target copy.
    pub target: ParamSet,
    /// Adam state for `online`.
    pub adam: Adam,
}

impl Group {
    fn new(online: ParamSet, lr: f64, cfg: &AgentConfig, wd: f64) -> Self {
        let target = online.target_copy();
        let adam = Adam::new(
            &online.data,
            lr,
            cfg.adam_beta1,
            cfg.adam_beta2,
            cfg.adam_eps,
            wd,
        );
        Group {
            online,
            target,
            adam,
        }
    }

    fn step(&mut self, grad: Option<Tensor>) {
        if let Some(g) = grad {
            self.adam.step(&self.online.data, g);
        }
    }

    fn soft_update(&mut self, tau: f64) {
        self.target.soft_update_from(&self.online, tau);
    }
}

/// Every conv layer's input must hold the kernel (libtorch refuses otherwise): checks that
/// the conv stack of `cfg` fits an image of `height` x `width`.
pub fn check_conv_stack(cfg: &AgentConfig, height: usize, width: usize) -> Result<(), AgentError> {
    let k = cfg.conv_kernel as i64;
    let mut inputs = vec![(height as i64, width as i64)];
    inputs.extend(networks::conv_sizes(cfg, height, width));
    inputs.pop();
    match inputs
        .iter()
        .enumerate()
        .find(|(_, (h, w))| *h < k || *w < k)
    {
        Some((i, (h, w))) => Err(AgentError::Config(format!(
            "image {height}x{width} is too small for the conv stack (kernel {k}, strides {:?}): \
             conv layer {} would get a {h}x{w} input",
            cfg.conv_strides,
            i + 1
        ))),
        None => Ok(()),
    }
}

/// Bytes of host memory per network parameter, counted generously, on the CPU: the fp32
/// value, its gradient, Adam's two moments, a target copy and the bf16 copies of the
/// products.
pub const BYTES_PER_PARAM: u64 = 24;

/// Bytes of host memory per parameter where the networks live on a GPU: their initial values
/// are made in host memory and copied over.
const HOST_BYTES_PER_PARAM_STAGED: u64 = 8;

/// Refuses networks of `numel` parameters on `device` whose host memory would not fit in
/// `available` bytes (`None`: not known, not checked).
pub fn check_memory(numel: i64, device: Device, available: Option<u64>) -> Result<(), AgentError> {
    let per = if device == Device::Cpu {
        BYTES_PER_PARAM
    } else {
        HOST_BYTES_PER_PARAM_STAGED
    };
    let need = (numel.max(0) as u64).saturating_mul(per);
    match available {
        Some(avail) if need > avail => Err(AgentError::Config(format!(
            "the networks have {numel} parameters, about {:.2} GB of memory {}, more than the \
             {:.2} GB available; use a smaller agent.hidden (or agent.trunk_dim, \
             agent.conv_filters)",
            need as f64 / 1e9,
            if device == Device::Cpu {
                "with their gradients, Adam moments and target copies"
            } else {
                "to make their initial values in"
            },
            avail as f64 / 1e9
        ))),
        _ => Ok(()),
    }
}

/// Parses `auto`, `cpu`, `cuda` or `cuda:N`. `auto` is CUDA when available, else CPU;
/// asking for CUDA where there is none is an error.
pub fn parse_device(s: &str) -> Result<Device, AgentError> {
    match device_name(s)? {
        DeviceName::Auto => Ok(Device::cuda_if_available()),
        DeviceName::Cpu => Ok(Device::Cpu),
        DeviceName::Cuda(i) => check_device(Device::Cuda(i)),
    }
}

/// A device as named in a config, before the machine is asked whether it has it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceName {
    /// CUDA device 0 where there is one, else the CPU.
    Auto,
    /// The CPU.
    Cpu,
    /// CUDA device N.
    Cuda(usize),
}

/// Reads a device name (`auto`, `cpu`, `cuda`, `gpu` or `cuda:N`, any case) without asking
/// the machine, so that a config written for another machine can be checked here.
pub fn device_name(s: &str) -> Result<DeviceName, AgentError> {
    let s = s.trim().to_ascii_lowercase();
    match s.as_str() {
        "auto" => Ok(DeviceName::Auto),
        "cpu" => Ok(DeviceName::Cpu),
        "cuda" | "gpu" => Ok(DeviceName::Cuda(0)),
        _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) => Ok(DeviceName::Cuda(i)),
            _ => Err(AgentError::Device(format!(
                "unknown device {s:?}; use auto, cpu, cuda or cuda:N"
            ))),
        },
    }
}

/// `device` when libtorch can use it: the CPU, or a CUDA device it sees.
pub fn check_device(device: Device) -> Result<Device, AgentError> {
    match device {
        Device::Cuda(i)
            if !(tch::Cuda::is_available() && i < tch::Cuda::device_count() as usize) =>
        {
            Err(AgentError::Device(format!(
                "cuda:{i} requested but libtorch sees {} CUDA device(s) (CPU-only libtorch or no GPU); use --device cpu or auto",
                if tch::Cuda::is_available() {
                    tch::Cuda::device_count()
                } else {
                    0
                }
            )))
        }
        d => Ok(d),
    }
}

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
    enc: Group,
    critic_g: Group,
    /// The actor's own encoder (`separate_encoders` only).
    actor_enc: Option<Group>,
    actor_g: Group,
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

        let enc = Group::new(be.build(&mut rng, device), cfg.critic_lr, cfg, 0.0);
        let critic_g = Group::new(
            bc.build(&mut rng, device),
            cfg.critic_lr,
            cfg,
            cfg.critic_weight_decay,
        );
        let actor_enc = b_actor_enc
            .take()
            .map(|b| Group::new(b.build(&mut rng, device), cfg.actor_lr, cfg, 0.0));
        let actor_g = Group::new(ba.build(&mut rng, device), cfg.actor_lr, cfg, 0.0);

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
    pub fn groups(&self) -> Vec<(&'static str, &Group)> {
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

    fn groups_mut(&mut self) -> Vec<(&'static str, &mut Group)> {
        let mut v = vec![("encoder", &mut self.enc), ("critic", &mut self.critic_g)];
        if let Some(g) = &mut self.actor_enc {
            v.push(("actor_encoder", g));
        }
        v.push(("actor", &mut self.actor_g));
        v
    }

    /// How many observations `obs` holds: its length over the observation size, which must
    /// divide it and be of the agent's kind (`what` names the caller in the error).
    fn obs_count(&self, obs: ObsRef, what: &str) -> Result<usize, AgentError> {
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

    fn obs_tensor(&self, obs: ObsRef, n: usize) -> Result<Tensor, AgentError> {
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
    fn actor_input(&self, (conv, feat): (Tensor, Tensor)) -> Tensor {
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

    /// One gradient update of critic (and encoder), actor and targets; fetches the stats (one
    /// host sync). See [`Agent::update_with`].
    pub fn update(&mut self, batch: &Batch, step: u64) -> Result<UpdateStats, AgentError> {
        self.update_with(batch, step, true)
    }

    fn check_batch(&self, batch: &Batch) -> Result<(), AgentError> {
        let n = batch.size;
        let a = self.action_dim;
        if n == 0 {
            return Err(AgentError::Shape("empty batch".into()));
        }
        if self.cfg.batch_norm && n < 2 {
            return Err(AgentError::Shape(
                "batch norm needs batches of at least 2".into(),
            ));
        }
        let chk = |what: &str, got: usize, want: usize| {
            if got != want {
                Err(AgentError::Shape(format!(
                    "batch.{what}: expected {want} values, got {got}"
                )))
            } else {
                Ok(())
            }
        };
        chk("action", batch.action.len(), n * a)?;
        chk("reward", batch.reward.len(), n)?;
        chk("discount", batch.discount.len(), n)?;
        let m = n * self.obs.numel();
        for (what, o) in [("obs", &batch.obs), ("next_obs", &batch.next_obs)] {
            if !o.view().is_kind_of(self.obs) {
                return Err(AgentError::Shape(format!(
                    "batch.{what}: expected {} observations, got {}",
                    self.obs.kind_name(),
                    o.view().kind_name()
                )));
            }
            chk(what, o.len(), m)?;
        }
        Ok(())
    }

    /// One update. `fetch_stats = false` skips copying the losses to the host (the returned
    /// stats are `None`), so on CUDA the update runs without any host synchronisation.
    pub fn update_with(
        &mut self,
        batch: &Batch,
        step: u64,
        fetch_stats: bool,
    ) -> Result<UpdateStats, AgentError> {
        let actor_turn = (self.updates + 1).is_multiple_of(self.cfg.policy_delay);
        let parts = UpdateParts {
            critic: true,
            actor: actor_turn,
            targets: actor_turn,
        };
        self.update_parts(batch, step, parts, fetch_stats)
    }

    /// Uploads a batch: (obs, next_obs, reward, discount, action, target noise), augmenting
    /// pixels when configured. Draws from the RNG exactly as an update does.
    fn prepare(&mut self, batch: &Batch, step: u64) -> Result<Prepared, AgentError> {
        self.check_batch(batch)?;
        let n = batch.size;
        let b = n as i64;
        let a = self.action_dim as i64;
        let dev = self.device;
        let (obs, next_obs) = match (self.obs, &batch.obs, &batch.next_obs) {
            (
                ObsSpec::Pixels {
                    channels,
                    height,
                    width,
                },
                Obs::Pixels(obs),
                Obs::Pixels(next_obs),
            ) if self.cfg.augment => {
                let pad = self.cfg.augment_pad;
                let (m, k) = (self.cfg.augment_m, self.cfg.augment_k);
                let dims = [n, channels, height, width];
                // Copy i of the observations, then copy i of the next ones: with one copy of
                // each, the draws of one shift per image, observations first.
                let (mut os, mut ns) = (Vec::with_capacity(m), Vec::with_capacity(k));
                for i in 0..m.max(k) {
                    if i < m {
                        let sh = augment::draw_shifts(&mut self.rng, n, pad);
                        os.push(augment::random_shift_tensor(obs, dims, &sh, pad, dev));
                    }
                    if i < k {
                        let sh = augment::draw_shifts(&mut self.rng, n, pad);
                        ns.push(augment::random_shift_tensor(next_obs, dims, &sh, pad, dev));
                    }
                }
                let join = |mut v: Vec<Tensor>| {
                    if v.len() == 1 {
                        v.pop().unwrap()
                    } else {
                        Tensor::cat(&v, 0)
                    }
                };
                (join(os), join(ns))
            }
            _ => (
                self.obs_tensor(batch.obs.view(), n)?,
                self.obs_tensor(batch.next_obs.view(), n)?,
            ),
        };
        // Small per-sample inputs in one upload: reward, discount, action, target noise.
        let smoothing = self.cfg.target_noise > 0.0;
        // One draw of the smoothing noise per copy of the next observations.
        let copies = (next_obs.size()[0] / b) as usize;
        let mut small = Vec::with_capacity(n * (2 + (1 + copies) * self.action_dim));
        small.extend_from_slice(&batch.reward);
        small.extend_from_slice(&batch.discount);
        small.extend_from_slice(&batch.action);
        if smoothing {
            let sd = if self.cfg.target_noise_follows_schedule {
                self.exploration_std(step)
            } else {
                self.cfg.target_noise
            };
            let c = self.cfg.target_noise_clip;
            for _ in 0..copies * n * self.action_dim {
                small.push((sd * self.rng.normal()).clamp(-c, c) as f32);
            }
        }
        let small = Tensor::from_slice(&small).to_device(dev);
        let kb = copies as i64 * b;
        Ok(Prepared {
            n: b,
            obs,
            next_obs,
            reward: small.narrow(0, 0, b).view([b, 1]),
            discount: small.narrow(0, b, b).view([b, 1]),
            action: small.narrow(0, 2 * b, b * a).view([b, a]),
            target_noise: smoothing.then(|| small.narrow(0, 2 * b + b * a, kb * a).view([kb, a])),
        })
    }

    /// `y = reward_scale * r + discount * min_i Q'_i(s', clamp(mu'(s') + noise))`, no graph;
    /// with several shifted copies of `s'` (`augment_k`), the mean over them of the second term.
    fn target_of(&self, p: &Prepared) -> Tensor {
        tch::no_grad(|| {
            let (nconv, nf) = self
                .encoder
                .forward_both(&self.enc.target, &p.next_obs, false);
            let nfa = match &self.actor_enc {
                Some(g) => self.encoder.forward(&g.target, &p.next_obs, false),
                None => self.actor_input((nconv, nf.shallow_clone())),
            };
            let mut na = self.actor.forward(&self.actor_g.target, &nfa, None, false);
            if let Some(t) = &p.target_noise {
                na = (na + t).clamp(-1.0, 1.0);
            }
            let qs = self.critic.all(&self.critic_g.target, &nf, &na, false);
            let mut tq = qs
                .iter()
                .skip(1)
                .fold(qs[0].shallow_clone(), |m, q| m.minimum(q));
            let copies = tq.size()[0] / p.n;
            if copies > 1 {
                tq = tq.view([copies, p.n, 1]).mean_dim(0, false, Kind::Float);
            }
            &p.reward * self.cfg.reward_scale + &p.discount * tq
        })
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
    fn policy_pre_tanh(&self, x: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let enc = self.actor_enc.as_ref().unwrap_or(&self.enc);
            let f = self.actor_input(self.encoder.forward_both(&enc.online, x, false));
            self.actor
                .forward_pre(&self.actor_g.online, &f, None, false)
        })
    }

    /// The TD targets the next update would regress on (one per sample; consumes RNG draws
    /// like an update does). For tests and diagnostics.
    pub fn td_target(&mut self, batch: &Batch, step: u64) -> Result<Vec<f32>, AgentError> {
        Ok(self.td_target_with_noise(batch, step)?.0)
    }

    /// [`Agent::td_target`] and the target smoothing noise it drew, `augment_k * n *
    /// action_dim` clipped values added to mu'(s') of each copy of s' in turn (empty without
    /// smoothing). For tests that recompute the target.
    pub fn td_target_with_noise(
        &mut self,
        batch: &Batch,
        step: u64,
    ) -> Result<(Vec<f32>, Vec<f32>), AgentError> {
        let p = self.prepare(batch, step)?;
        let y = self.target_of(&p);
        let noise = match &p.target_noise {
            Some(t) => Vec::try_from(t.to_device(Device::Cpu).reshape([-1]))?,
            None => Vec::new(),
        };
        Ok((Vec::try_from(y.to_device(Device::Cpu).view([-1]))?, noise))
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

    /// An update with chosen parts: the critic (and its encoder) step, the actor step, the soft
    /// target update. [`Agent::update_with`] picks them from `policy_delay`; calling the parts
    /// separately is for tests of gradient routing.
    #[doc(hidden)]
    pub fn update_parts(
        &mut self,
        batch: &Batch,
        step: u64,
        parts: UpdateParts,
        fetch_stats: bool,
    ) -> Result<UpdateStats, AgentError> {
        let p = self.prepare(batch, step)?;
        let critic = parts.critic.then(|| self.critic_step(&p));
        self.updates += 1;
        let (closs, q_mean, feat) = match critic {
            Some(c) => (Some(c.loss), Some(c.q_mean), Some(c.features)),
            None => (None, None, None),
        };
        let aloss = parts.actor.then(|| self.actor_step(&p, feat));
        if parts.targets {
            self.soft_update_targets();
        }

        if !fetch_stats {
            return Ok(UpdateStats::none());
        }
        // One host copy for all the stats that were computed.
        let have = [closs.is_some(), aloss.is_some(), q_mean.is_some()];
        let computed: Vec<Tensor> = [closs, aloss, q_mean].into_iter().flatten().collect();
        let mut v = if computed.is_empty() {
            Vec::new()
        } else {
            Vec::<f32>::try_from(Tensor::stack(&computed, 0).to_device(Device::Cpu))?
        }
        .into_iter();
        let mut next = |h: bool| if h { v.next() } else { None };
        Ok(UpdateStats {
            critic_loss: next(have[0]),
            actor_loss: next(have[1]),
            q_mean: next(have[2]),
        })
    }

    /// The critic's gradient step (critic and its encoder) on the TD target of `p`.
    fn critic_step(&mut self, p: &Prepared) -> CriticStep {
        let mut y = self.target_of(p);
        let (conv, f) = self.encoder.forward_both(&self.enc.online, &p.obs, true);
        // Several shifted copies of the observations (`augment_m`): each copy regresses on the
        // same target with the same action.
        let copies = p.obs.size()[0] / p.n;
        let action = if copies > 1 {
            y = y.repeat([copies, 1]);
            p.action.repeat([copies, 1])
        } else {
            p.action.shallow_clone()
        };
        let qs = self.critic.all(&self.critic_g.online, &f, &action, true);
        let mut loss = qs[0].mse_loss(&y, tch::Reduction::Mean);
        for q in &qs[1..] {
            loss += q.mse_loss(&y, tch::Reduction::Mean);
        }
        let q_mean = qs[0].detach().mean(Kind::Float);
        let mut g =
            ParamSet::flat_grad_of(&loss, &[&self.enc.online, &self.critic_g.online]).into_iter();
        let (ge, gc) = (g.next().flatten(), g.next().flatten());
        self.enc.step(ge);
        self.critic_g.step(gc);
        // The actor reads the first copy.
        let (conv, f) = if copies > 1 {
            (conv.narrow(0, 0, p.n), f.narrow(0, 0, p.n))
        } else {
            (conv, f)
        };
        CriticStep {
            loss: loss.detach(),
            q_mean,
            features: (conv.detach(), f.detach()),
        }
    }

    /// The actor's gradient step (actor, and its own encoder if separate) on `-Q(s, mu(s))`
    /// plus the pre-tanh penalty. `features` are the critic encoder's (conv, features) of
    /// `p.obs` when the critic step computed them this update; otherwise they are computed
    /// here. Returns the (detached) loss.
    fn actor_step(&mut self, p: &Prepared, features: Option<(Tensor, Tensor)>) -> Tensor {
        // The first shifted copy of the observations.
        let obs = p.obs.narrow(0, 0, p.n);
        let (conv, fd) = match features {
            Some(f) => f,
            None => tch::no_grad(|| self.encoder.forward_both(&self.enc.online, &obs, true)),
        };
        let fa = match &self.actor_enc {
            Some(g) => self.encoder.forward(&g.online, &obs, true),
            None => self.actor_input((conv, fd.shallow_clone())),
        };
        let pre = self
            .actor
            .forward_pre(&self.actor_g.online, &fa, None, true);
        let mu = pre.tanh();
        let q = self.critic.q1(&self.critic_g.online, &fd, &mu, true);
        let mut loss = -q.mean(Kind::Float);
        if self.cfg.actor_pre_tanh_l2 > 0.0 {
            // Keeps the tanh out of deep saturation, where dQ/da * (1 - mu^2) vanishes but
            // Adam's normalisation still steps the actor further out (SAC v1's 1e-3 mean
            // regulariser on the pre-tanh mean).
            loss += pre.square().mean(Kind::Float) * self.cfg.actor_pre_tanh_l2;
        }
        match &mut self.actor_enc {
            Some(ae) => {
                let mut g =
                    ParamSet::flat_grad_of(&loss, &[&ae.online, &self.actor_g.online]).into_iter();
                let (g1, g2) = (g.next().flatten(), g.next().flatten());
                ae.step(g1);
                self.actor_g.step(g2);
            }
            None => {
                let g = ParamSet::flat_grad_of(&loss, &[&self.actor_g.online])
                    .pop()
                    .flatten();
                self.actor_g.step(g);
            }
        }
        loss.detach()
    }

    /// Soft update of every group's target towards its online parameters, at the group's
    /// [`AgentConfig::target_rate`]: `encoder_tau` for the encoders when set, else `tau`.
    fn soft_update_targets(&mut self) {
        let rates: Vec<f64> = self
            .groups()
            .iter()
            .map(|(name, _)| self.cfg.target_rate(name))
            .collect();
        for ((_, g), rate) in self.groups_mut().into_iter().zip(rates) {
            g.soft_update(rate);
        }
    }

    /// The groups [`Agent::act`] reads: the encoder the actor uses, and the actor.
    fn policy_groups(&self) -> [&Group; 2] {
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
            ..AgentConfig::preset(config::Preset::Default, false)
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
