//! Every hyperparameter of the agent in one struct, and the named presets.
//!
//! A preset is a complete [`AgentConfig`]; any field can be overridden afterwards, either in
//! code or from a TOML/JSON table with [`AgentConfig::with_overrides`]. Unknown keys are
//! rejected so that a typo never silently falls back to a default.

use serde::{Deserialize, Serialize};

use super::AgentError;

/// How the exploration noise added to `mu(s)` is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Exploration {
    /// Ornstein-Uhlenbeck process (the paper): `x += theta * (0 - x) * dt + sigma * sqrt(dt) * N(0, 1)`,
    /// reset at every episode start.
    Ou,
    /// Independent Gaussian noise whose std decays linearly from `std_start` to `std_end`
    /// over `std_steps` environment steps (DrQ-v2).
    Gaussian,
    /// Gaussian noise correlated in time, with power spectrum `1 / f^noise_beta` over each
    /// episode (pink for `noise_beta = 1`, as in Eberhard et al. 2023), scaled by the same std
    /// schedule as `Gaussian`; a new sequence per episode.
    Colored,
}

/// Range the u8 pixels are mapped to inside the encoder's forward pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelRange {
    /// `x / 255` in [0, 1] (the paper).
    ZeroOne,
    /// `x / 255 - 0.5` in [-0.5, 0.5] (DrQ-v2).
    Centered,
}

/// Numeric precision of the forward/backward compute.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Plain float32 everywhere.
    Fp32,
    /// bfloat16 for the products over pixels: the convolutions, the encoder trunk's matrix
    /// product and the actor trunk's (weights and inputs cast in the forward pass; without a
    /// trunk, the conv-feature columns of a head's first layer). Everything else in fp32:
    /// master weights, Adam state, LayerNorm, batch norm, the actor and critic MLP heads
    /// (hidden layers, the action input, the output layer), losses and target accumulation.
    /// A state agent has no such products and computes entirely in fp32. Runs anywhere, but
    /// is only fast with hardware bf16.
    Bf16,
    /// `bf16` on CUDA devices of compute capability 8.0 or later (Ampere on, where cuDNN and
    /// cuBLAS run bf16 natively) and on CPUs with `avx512_bf16` or AMX (from /proc/cpuinfo),
    /// else `fp32`.
    Auto,
}

/// Whether `auto` precision computes in bf16 on `device`.
pub fn auto_is_bf16(device: tch::Device) -> bool {
    match device {
        tch::Device::Cpu => crate::hw::cpu_has_fast_bf16(),
        tch::Device::Cuda(i) => crate::hw::cuda_has_fast_bf16(i),
        _ => false,
    }
}

/// The warning for a pixel agent whose products compute in bf16 on a CPU without bf16 units
/// (`avx512_bf16` or AMX): libtorch emulates them there, several times slower than fp32.
/// `None` where bf16 is not asked for, not used (state agents compute in fp32), on another
/// device, or where the CPU has the units.
pub fn emulated_bf16_warning(
    kind: tch::Kind,
    device: tch::Device,
    pixels: bool,
    cpu_has_fast_bf16: bool,
) -> Option<String> {
    (pixels && kind == tch::Kind::BFloat16 && device == tch::Device::Cpu && !cpu_has_fast_bf16)
        .then(|| {
            "warning: precision bf16 on a CPU without avx512_bf16 or AMX: libtorch emulates \
             bf16 products here, so the pixel update runs several times slower than in fp32 \
             (`--precision auto` picks fp32 on this CPU)"
                .to_string()
        })
}

/// The tensor kind the networks compute in for `p` on `device`.
pub fn compute_kind(p: Precision, device: tch::Device) -> tch::Kind {
    let bf16 = match p {
        Precision::Fp32 => false,
        Precision::Bf16 => true,
        Precision::Auto => auto_is_bf16(device),
    };
    if bf16 {
        tch::Kind::BFloat16
    } else {
        tch::Kind::Float
    }
}

/// All hyperparameters of the DDPG agent. Values of the presets are listed in
/// [`AgentConfig::preset`]; `Default` is the `default` preset for pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    // ---- optimisation ----
    /// Adam learning rate of the actor (and of the actor's own encoder when
    /// `separate_encoders`).
    pub actor_lr: f64,
    /// Adam learning rate of the critic and of the encoder that the critic loss trains.
    pub critic_lr: f64,
    /// Adam beta1.
    pub adam_beta1: f64,
    /// Adam beta2.
    pub adam_beta2: f64,
    /// Adam epsilon.
    pub adam_eps: f64,
    /// Classic L2 weight decay added to the critic head's gradient (`g += wd * theta`; paper 1e-2).
    /// The encoder is not decayed.
    pub critic_weight_decay: f64,
    /// Soft target update rate: `theta' <- tau * theta + (1 - tau) * theta'`.
    pub tau: f64,
    /// Soft update rate of the target encoders (conv layers and trunk), which feed the TD
    /// target; 0 = `tau`, as the critic and actor targets. DrQ uses 0.05 beside a critic tau
    /// of 0.01; 1 makes the target encoder a copy of the online one after every update.
    /// Missing from a config file = 0, so older run directories read back as they ran.
    #[serde(default)]
    pub encoder_tau: f64,
    /// Weight of `mean(pre^2)` added to the actor loss, `pre` the actor's output before its
    /// tanh (SAC v1's mean regulariser, 1e-3). It only matters where the tanh saturates: there
    /// `dQ/da * (1 - mu^2)` vanishes, Adam's normalisation keeps stepping the actor outwards, and
    /// the policy can stick at an action bound; the penalty pulls it back. 0 = off (paper).
    /// Missing from a config file = 0, so run directories written before this option existed
    /// read back (and resume) as they ran.
    #[serde(default)]
    pub actor_pre_tanh_l2: f64,
    /// Multiplier applied to the replay's (n-step summed) raw reward in the TD target.
    pub reward_scale: f64,
    /// Actor (and target) updates happen every `policy_delay` critic updates (TD3: 2; 1 = DDPG).
    pub policy_delay: u64,

    // ---- values read by the train loop / replay (the agent itself does not use them) ----
    /// Discount per agent step (one replay transition, whose reward is the action repeat's sum
    /// of env-step rewards). The replay folds it into `Batch::discount`.
    pub gamma: f64,
    /// n-step returns: the replay sums `n_step` rewards and gives `gamma^n` in `Batch::discount`.
    pub n_step: usize,
    /// Minibatch size the train loop samples.
    pub batch_size: usize,
    /// Replay capacity in transitions.
    pub replay_capacity: usize,
    /// Uniform random actions (see `Agent::random_action`) for this many env steps at the start.
    pub warmup_steps: u64,

    // ---- networks ----
    /// Hidden layer widths of the actor and critic MLPs (paper: 400, 300 state; 200, 200 pixels).
    pub hidden: Vec<usize>,
    /// Index of the critic layer whose input the action joins: 0 = at the input (concatenated
    /// with the features), 1 = after the first hidden layer (paper, state).
    pub critic_action_layer: usize,
    /// Number of filters of each conv layer of the pixel encoder.
    pub conv_filters: usize,
    /// Kernel size of the conv layers.
    pub conv_kernel: usize,
    /// Stride of each conv layer; its length is the number of conv layers.
    pub conv_strides: Vec<usize>,
    /// Width of the Linear + LayerNorm + tanh trunk after the conv layers (DrQ-v2); 0 = no trunk,
    /// the flattened conv features feed the MLPs directly (paper). From state it is the width
    /// of the state trunk, which only `state_trunk` builds.
    pub trunk_dim: usize,
    /// Pixels with a trunk: the actor gets its own Linear + LayerNorm + tanh trunk, trained by
    /// the actor loss, over the detached conv features (DrQ-v2). `false`: the actor reads the
    /// critic's trunk output, detached (SAC-AE, DrQ). Ignored for state and without a trunk;
    /// not combinable with `separate_encoders` (whose actor encoder has its own trunk already).
    pub actor_trunk: bool,
    /// State: the encoder is the pixel encoder's trunk without the convs, Linear(state,
    /// `trunk_dim`) + LayerNorm + tanh, trained by the critic loss, with the actor reading its
    /// output detached, as it reads the pixel trunk's. `false`: the heads read the state vector
    /// itself (paper). Needs `trunk_dim > 0`; ignored for pixels. Missing from a config file =
    /// off, so run directories written before this option existed read back as they ran.
    #[serde(default)]
    pub state_trunk: bool,
    /// State with `state_trunk`: widths of the ELU layers between the state and the trunk's
    /// Linear + LayerNorm + tanh (TD7 and MR.Q embed the state with an ELU MLP before
    /// normalising it). Empty: the trunk reads the state itself. They belong to the encoder:
    /// trained by the critic loss, read detached by the actor. Needs `state_trunk`; ignored
    /// for pixels. Missing from a config file = empty.
    #[serde(default)]
    pub state_encoder_hidden: Vec<usize>,
    /// State with `state_trunk`: the features are the trunk's output and, beside it, the
    /// (normalised) state itself, so that the heads and the actor read both (TD7's actor and
    /// critic read the state beside its embedding). `false`: the trunk's output alone. Needs
    /// `state_trunk`; ignored for pixels. Missing from a config file = off.
    #[serde(default)]
    pub state_trunk_concat: bool,
    /// Pixel value range inside the encoder.
    pub pixel_range: PixelRange,
    /// Run the conv encoder in channels-last (NHWC) memory layout, which oneDNN prefers on CPU
    /// (measured 10-25% faster per fp32 update at 1 thread, equal or better in bf16).
    pub channels_last: bool,
    /// Final layer init: uniform in [-x, x] for weights and biases (paper: 3e-3 state, 3e-4
    /// pixels). 0 = the same fan-in uniform as the other layers (PyTorch's default).
    /// Every other layer: uniform in [-1/sqrt(fan_in), 1/sqrt(fan_in)].
    pub final_layer_init: f64,
    /// Batch normalisation (paper): on the state input / after each conv layer, after each
    /// hidden layer of the actor, and after the critic's hidden layers before the action joins.
    pub batch_norm: bool,
    /// LayerNorm after each hidden linear layer of the critic heads, before the ReLU, in fp32
    /// (RLPD's critic). The actor and the encoder are unchanged. Not combinable with
    /// `batch_norm`. Missing from a config file = off, so run directories written before this
    /// option existed read back (and resume) as they ran.
    #[serde(default)]
    pub critic_layer_norm: bool,
    /// Separate encoders for actor and critic (paper), each trained by its own loss, instead of
    /// one shared encoder trained by the critic with the actor reading detached features.
    pub separate_encoders: bool,
    /// Twin critics, the minimum of the two target Qs in the TD target (TD3 / DrQ-v2).
    pub twin_critics: bool,

    // ---- augmentation ----
    /// Random-shift augmentation (DrQ): pad `augment_pad` pixels by replication, crop back at a
    /// random offset; independent offsets for obs and next_obs. Pixels only.
    pub augment: bool,
    /// Padding of the random shift in pixels.
    pub augment_pad: usize,
    /// DrQ's K: shifted copies of each next observation, each with its own draw of the target
    /// smoothing noise; the TD target is the mean of their targets. 1 = one shift (DrQ-v2).
    /// More than 1 needs `augment`.
    pub augment_k: usize,
    /// DrQ's M: shifted copies of each observation in the critic loss, which is the mean over
    /// all of them (against the same target); the actor reads the first copy. 1 = one shift.
    /// More than 1 needs `augment`.
    pub augment_m: usize,

    // ---- exploration ----
    /// Exploration noise kind.
    pub exploration: Exploration,
    /// OU mean reversion rate.
    pub ou_theta: f64,
    /// OU diffusion.
    pub ou_sigma: f64,
    /// OU time step.
    pub ou_dt: f64,
    /// Gaussian exploration std at step 0.
    pub std_start: f64,
    /// Gaussian exploration std after `std_steps`.
    pub std_end: f64,
    /// Env steps over which the Gaussian std decays linearly.
    pub std_steps: u64,
    /// Exponent of the `Colored` exploration noise's power spectrum `1 / f^beta`: 0 is white
    /// (the same as `Gaussian`), 1 pink, 2 red. Only read with `exploration = "colored"`.
    pub noise_beta: f64,
    /// Target policy smoothing (TD3): std of the noise added to mu'(s'); 0 = off.
    pub target_noise: f64,
    /// If true the target smoothing std is the current Gaussian exploration std instead of
    /// `target_noise` (DrQ-v2). Only used when `target_noise > 0`.
    pub target_noise_follows_schedule: bool,
    /// Clip of the target smoothing noise.
    pub target_noise_clip: f64,

    /// Compute precision: `fp32`, `bf16` or `auto` (see [`Precision`]).
    pub precision: Precision,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self::default_preset(true)
    }
}

/// A named set of hyperparameters (`--preset`, `preset` in config.toml and sweep specs): the
/// agent's ([`AgentConfig::preset`]) and the training run's around it
/// (`TrainConfig::preset`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum Preset {
    /// Tuned for fast CPU learning.
    #[default]
    Default,
    /// Lillicrap et al. 2016.
    Paper,
}

impl Preset {
    /// Every preset, in the order they are listed.
    pub const ALL: [Preset; 2] = [Preset::Default, Preset::Paper];

    /// The name as the command line and config files spell it.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Default => "default",
            Preset::Paper => "paper",
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
                format!("unknown preset '{s}'; known presets: {}", known.join(", "))
            })
    }
}

/// The widest layer (`hidden`, `trunk_dim`, `conv_filters`) the agent builds: far past what fits in memory
/// at two layers, and low enough that a layer's element count cannot overflow.
pub const MAX_WIDTH: usize = 1 << 20;

impl AgentConfig {
    /// A named preset for pixels (`pixels = true`) or state.
    ///
    /// `paper` (Lillicrap et al. 2016): actor/critic lr 1e-4/1e-3, critic L2 1e-2, gamma 0.99,
    /// tau 1e-3, replay 1e6, batch 64 (state) / 16 (pixels), 400-300 (state) / 200-200 (pixels)
    /// ReLU MLPs with the action after the critic's first layer (state) or at the first fully
    /// connected layer (pixels), 3 conv layers of 32 3x3 filters (stride 2, 1, 1), pixels in
    /// [0, 1], final layer init 3e-3 / 3e-4, OU(0.15, 0.2), reward scale 1 / 0.1, batch norm,
    /// separate encoders, no n-step, no augmentation, single critic, no warm-up, fp32
    /// (channels-last convs: a memory layout choice, not a hyperparameter).
    ///
    /// `default` (tuned for fast CPU learning of cartpole swing-up from pixels, and on the
    /// seven benchmark tasks from state): a shared encoder with a 50-d LayerNorm+tanh trunk,
    /// trained by the critic and read detached by the actor (from state the trunk reads the
    /// state vector in place of the conv features), 200-200 MLPs (400-300 for state), action
    /// at the critic input for pixels (after the first layer for state), LayerNorm after each
    /// hidden layer of the critic heads, pixels in [-0.5, 0.5], n-step 3, random shift for
    /// pixels (pad 4), the pre-tanh penalty 1e-3 (it keeps the actor off the action bounds,
    /// see [`AgentConfig::actor_pre_tanh_l2`]), twin critics, target smoothing following the
    /// exploration std (clip 0.3), tau 0.01, batch 256, reward scale 0.1, no weight decay, no
    /// batch norm, replay 1e6 (pixels 1e5), precision `auto` (bf16 where the hardware has it),
    /// channels-last convs. From pixels: Gaussian exploration 1.0 -> 0.1 over 50k steps, lr
    /// 3e-4 both, 1000 warm-up env steps (the train preset makes it 1000 agent steps). From
    /// state: a fixed Gaussian std of 0.2, lr 1e-3 both, 20k warm-up env steps.
    pub fn preset(preset: Preset, pixels: bool) -> AgentConfig {
        match preset {
            Preset::Default => Self::default_preset(pixels),
            Preset::Paper => Self::paper_preset(pixels),
        }
    }

    fn paper_preset(pixels: bool) -> Self {
        AgentConfig {
            actor_lr: 1e-4,
            critic_lr: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            critic_weight_decay: 1e-2,
            tau: 1e-3,
            encoder_tau: 0.0,
            actor_pre_tanh_l2: 0.0,
            reward_scale: if pixels { 0.1 } else { 1.0 },
            policy_delay: 1,
            gamma: 0.99,
            n_step: 1,
            batch_size: if pixels { 16 } else { 64 },
            replay_capacity: 1_000_000,
            warmup_steps: 0,
            hidden: if pixels {
                vec![200, 200]
            } else {
                vec![400, 300]
            },
            critic_action_layer: if pixels { 0 } else { 1 },
            conv_filters: 32,
            conv_kernel: 3,
            conv_strides: vec![2, 1, 1],
            trunk_dim: 0,
            actor_trunk: false,
            state_trunk: false,
            state_encoder_hidden: vec![],
            state_trunk_concat: false,
            pixel_range: PixelRange::ZeroOne,
            channels_last: true,
            final_layer_init: if pixels { 3e-4 } else { 3e-3 },
            batch_norm: true,
            critic_layer_norm: false,
            separate_encoders: true,
            twin_critics: false,
            augment: false,
            augment_pad: 4,
            augment_k: 1,
            augment_m: 1,
            exploration: Exploration::Ou,
            ou_theta: 0.15,
            ou_sigma: 0.2,
            ou_dt: 1.0,
            std_start: 0.2,
            std_end: 0.2,
            std_steps: 1,
            noise_beta: 1.0,
            target_noise: 0.0,
            target_noise_follows_schedule: false,
            target_noise_clip: 0.5,
            precision: Precision::Fp32,
        }
    }

    fn default_preset(pixels: bool) -> Self {
        // From state: learning rates of 1e-3 and a fixed exploration std of 0.2 after 20k env
        // steps of uniform random actions (MR.Q's exploration); pixels keep 3e-4 and the decaying
        // std.
        let lr = if pixels { 3e-4 } else { 1e-3 };
        AgentConfig {
            actor_lr: lr,
            critic_lr: lr,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            critic_weight_decay: 0.0,
            tau: 0.01,
            encoder_tau: 0.0,
            actor_pre_tanh_l2: 1e-3,
            reward_scale: 0.1,
            policy_delay: 1,
            gamma: 0.99,
            n_step: 3,
            batch_size: 256,
            replay_capacity: if pixels { 100_000 } else { 1_000_000 },
            warmup_steps: if pixels { 1000 } else { 20_000 },
            hidden: if pixels {
                vec![200, 200]
            } else {
                vec![400, 300]
            },
            critic_action_layer: if pixels { 0 } else { 1 },
            conv_filters: 32,
            conv_kernel: 3,
            conv_strides: vec![2, 1, 1],
            trunk_dim: 50,
            actor_trunk: false,
            state_trunk: !pixels,
            state_encoder_hidden: vec![],
            state_trunk_concat: false,
            pixel_range: PixelRange::Centered,
            channels_last: true,
            final_layer_init: 0.0,
            batch_norm: false,
            critic_layer_norm: true,
            separate_encoders: false,
            twin_critics: true,
            augment: pixels,
            augment_pad: 4,
            augment_k: 1,
            augment_m: 1,
            exploration: Exploration::Gaussian,
            ou_theta: 0.15,
            ou_sigma: 0.2,
            ou_dt: 1.0,
            std_start: if pixels { 1.0 } else { 0.2 },
            std_end: if pixels { 0.1 } else { 0.2 },
            std_steps: 50_000,
            noise_beta: 1.0,
            target_noise: 0.2,
            target_noise_follows_schedule: true,
            target_noise_clip: 0.3,
            precision: Precision::Auto,
        }
    }

    /// Applies overrides from a serde value (e.g. a parsed TOML table or JSON object) on top of
    /// this config. Unknown keys and wrongly typed values are errors.
    pub fn with_overrides(&self, overrides: &serde_json::Value) -> Result<AgentConfig, AgentError> {
        let mut base = serde_json::to_value(self)
            .map_err(|e| AgentError::Config(format!("serialise: {e}")))?;
        let (Some(dst), Some(src)) = (base.as_object_mut(), overrides.as_object()) else {
            return Err(AgentError::Config(
                "overrides must be a table/object".into(),
            ));
        };
        for (k, v) in src {
            dst.insert(k.clone(), v.clone());
        }
        let cfg: AgentConfig = serde_json::from_value(base)
            .map_err(|e| AgentError::Config(format!("bad agent override: {e}")))?;
        Ok(cfg)
    }

    /// Width of the state encoder's trunk: `trunk_dim` with `state_trunk`, else 0 (no trunk).
    pub fn state_trunk_width(&self) -> usize {
        if self.state_trunk { self.trunk_dim } else { 0 }
    }

    /// Widths of the state encoder's ELU layers before its trunk: `state_encoder_hidden` with
    /// `state_trunk`, else none.
    pub fn state_encoder_widths(&self) -> &[usize] {
        if self.state_trunk {
            &self.state_encoder_hidden
        } else {
            &[]
        }
    }

    /// Whether the state encoder's features carry the state beside the trunk's output:
    /// `state_trunk_concat` with `state_trunk`.
    pub fn state_features_concat(&self) -> bool {
        self.state_trunk && self.state_trunk_concat
    }

    /// The soft update rate of a parameter group's target (the names of `Agent::groups`):
    /// `encoder_tau` for `encoder` and `actor_encoder` when it is set, `tau` otherwise.
    pub fn target_rate(&self, group: &str) -> f64 {
        if group.ends_with("encoder") && self.encoder_tau > 0.0 {
            self.encoder_tau
        } else {
            self.tau
        }
    }

    /// Checks value ranges; called by `Agent::new`.
    pub fn validate(&self) -> Result<(), AgentError> {
        let bad = |m: String| Err(AgentError::Config(m));
        // Every real-valued setting, with the least value it may take (beside being finite).
        #[derive(PartialEq)]
        enum Least {
            Any,
            AboveZero,
            Zero,
        }
        use Least::{AboveZero, Any, Zero};
        let reals = [
            ("actor_lr", self.actor_lr, AboveZero),
            ("critic_lr", self.critic_lr, AboveZero),
            ("adam_beta1", self.adam_beta1, Any),
            ("adam_beta2", self.adam_beta2, Any),
            ("adam_eps", self.adam_eps, AboveZero),
            ("critic_weight_decay", self.critic_weight_decay, Zero),
            ("tau", self.tau, Any),
            ("encoder_tau", self.encoder_tau, Any),
            ("actor_pre_tanh_l2", self.actor_pre_tanh_l2, Zero),
            ("reward_scale", self.reward_scale, AboveZero),
            ("gamma", self.gamma, Any),
            ("final_layer_init", self.final_layer_init, Zero),
            ("ou_theta", self.ou_theta, Zero),
            ("ou_sigma", self.ou_sigma, Zero),
            ("ou_dt", self.ou_dt, AboveZero),
            ("std_start", self.std_start, Zero),
            ("std_end", self.std_end, Zero),
            ("noise_beta", self.noise_beta, Zero),
            ("target_noise", self.target_noise, Zero),
            ("target_noise_clip", self.target_noise_clip, Zero),
        ];
        if let Some((name, v, _)) = reals.iter().find(|(_, v, _)| !v.is_finite()) {
            return bad(format!("agent.{name} must be a finite number, got {v}"));
        }
        for (name, v, least) in &reals {
            if *least == AboveZero && *v <= 0.0 {
                return bad(format!("agent.{name} must be > 0, got {v}"));
            }
            if *least == Zero && *v < 0.0 {
                return bad(format!("agent.{name} must be >= 0, got {v}"));
            }
        }
        if self.batch_size > self.replay_capacity {
            return bad(format!(
                "agent.batch_size {} is larger than agent.replay_capacity {}: no batch could \
                 ever be sampled",
                self.batch_size, self.replay_capacity
            ));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad(format!("tau must be in (0, 1], got {}", self.tau));
        }
        if !(0.0..=1.0).contains(&self.encoder_tau) {
            return bad(format!(
                "encoder_tau must be in [0, 1] (0 = tau), got {}",
                self.encoder_tau
            ));
        }
        if !(0.0..1.0).contains(&self.adam_beta1) || !(0.0..1.0).contains(&self.adam_beta2) {
            return bad("adam betas must be in [0, 1)".into());
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden must be a non-empty list of positive widths".into());
        }
        if let Some(w) = self
            .hidden
            .iter()
            .chain(&self.state_encoder_hidden)
            .chain([&self.trunk_dim, &self.conv_filters])
            .find(|&&w| w > MAX_WIDTH)
        {
            return bad(format!(
                "a layer width of {w} is above the most this agent builds, {MAX_WIDTH} (hidden, \
                 state_encoder_hidden, trunk_dim, conv_filters)"
            ));
        }
        if self.critic_action_layer > self.hidden.len() - 1 {
            return bad(format!(
                "critic_action_layer {} must be < the number of hidden layers {}",
                self.critic_action_layer,
                self.hidden.len()
            ));
        }
        if self.conv_strides.is_empty() || self.conv_strides.contains(&0) {
            return bad("conv_strides must be a non-empty list of positive strides".into());
        }
        if self.conv_filters == 0 || self.conv_kernel == 0 {
            return bad("conv_filters and conv_kernel must be > 0".into());
        }
        if self.state_trunk && self.trunk_dim == 0 {
            return bad("state_trunk needs a trunk: set trunk_dim > 0".into());
        }
        if !self.state_encoder_hidden.is_empty() && !self.state_trunk {
            return bad(
                "state_encoder_hidden needs state_trunk = true: its layers feed the state trunk"
                    .into(),
            );
        }
        if self.state_trunk_concat && !self.state_trunk {
            return bad(
                "state_trunk_concat needs state_trunk = true: it sets the state beside the trunk's output"
                    .into(),
            );
        }
        if self.state_encoder_hidden.contains(&0) {
            return bad("state_encoder_hidden must list positive widths".into());
        }
        if self.actor_trunk && self.separate_encoders {
            return bad(
                "actor_trunk and separate_encoders do not combine (the actor's own encoder already has its trunk)"
                    .into(),
            );
        }
        if self.critic_layer_norm && self.batch_norm {
            return bad(
                "critic_layer_norm and batch_norm do not combine: pick one normalisation for the \
                 critic (the default preset has critic_layer_norm = true: set \
                 agent.critic_layer_norm=false for batch norm)"
                    .into(),
            );
        }
        if self.policy_delay == 0 {
            return bad("policy_delay must be >= 1".into());
        }
        if self.augment_k == 0 || self.augment_m == 0 {
            return bad("augment_k and augment_m must be >= 1".into());
        }
        if (self.augment_k > 1 || self.augment_m > 1) && !self.augment {
            return bad(format!(
                "augment_k = {} and augment_m = {} need augment = true (pixels): they count shifted copies",
                self.augment_k, self.augment_m
            ));
        }
        if self.n_step == 0 || self.batch_size == 0 {
            return bad("n_step and batch_size must be >= 1".into());
        }
        Ok(())
    }
}
