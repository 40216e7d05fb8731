//! The networks, written functionally over [`ParamSet`] views: the same structure value runs
//! the online and the target copy (same layout, different flat buffers).

use tch::{Kind, Tensor};

use super::ObsSpec;
use super::config::{AgentConfig, PixelRange};
use super::params::{Builder, Init, ParamSet};

/// Indices of a linear (or conv) layer's weight and bias in its [`ParamSet`].
#[derive(Clone, Copy, Debug)]
pub struct Lin {
    w: usize,
    b: usize,
}

/// Indices of a batch-norm layer: affine params and running statistics.
#[derive(Clone, Copy, Debug)]
pub struct Bn {
    w: usize,
    b: usize,
    mean: usize,
    var: usize,
}

const BN_MOMENTUM: f64 = 0.01;
const BN_EPS: f64 = 1e-5;
const LN_EPS: f64 = 1e-5;

fn fan_in_init(fan_in: i64) -> Init {
    Init::Uniform(1.0 / (fan_in as f64).sqrt())
}

fn lin(b: &mut Builder, name: &str, fan_in: i64, out: i64, final_init: Option<f64>) -> Lin {
    let init = final_init.map(Init::Uniform).unwrap_or(fan_in_init(fan_in));
    Lin {
        w: b.param(&format!("{name}.weight"), &[out, fan_in], init),
        b: b.param(&format!("{name}.bias"), &[out], init),
    }
}

fn bn(b: &mut Builder, name: &str, n: i64) -> Bn {
    Bn {
        w: b.param(&format!("{name}.weight"), &[n], Init::Const(1.0)),
        b: b.param(&format!("{name}.bias"), &[n], Init::Const(0.0)),
        mean: b.buffer(&format!("{name}.running_mean"), &[n], 0.0),
        var: b.buffer(&format!("{name}.running_var"), &[n], 1.0),
    }
}

/// `x W^T + b` in the compute kind `ck`: with bf16 the fp32 master weights are cast in the
/// forward pass (the cast is differentiable, so gradients arrive in fp32).
fn apply_lin(ps: &ParamSet, l: Lin, x: &Tensor, ck: Kind) -> Tensor {
    let (w, b) = (&ps.views[l.w], &ps.views[l.b]);
    if ck == Kind::Float {
        x.to_kind(ck).linear(w, Some(b))
    } else {
        x.to_kind(ck).linear(&w.to_kind(ck), Some(&b.to_kind(ck)))
    }
}

/// A first layer over the wide conv features `x` (and the action `a` joined there): the
/// feature columns' product in the compute kind `ck`, the action columns' and the sum in fp32.
/// Equal to `cat([x, a]) W^T + b` up to the bf16 rounding of the feature product.
fn wide_lin(ps: &ParamSet, l: Lin, x: &Tensor, a: Option<&Tensor>, ck: Kind) -> Tensor {
    let (w, b) = (&ps.views[l.w], &ps.views[l.b]);
    let d = x.size()[1];
    let wx = w.narrow(1, 0, d).to_kind(ck);
    let y = x
        .to_kind(ck)
        .linear::<&Tensor>(&wx, None)
        .to_kind(Kind::Float)
        + b;
    match a {
        Some(a) => {
            let wa = w.narrow(1, d, w.size()[1] - d);
            y + a.to_kind(Kind::Float).linear::<&Tensor>(&wa, None)
        }
        None => y,
    }
}

/// Batch norm, always in fp32.
fn apply_bn(ps: &ParamSet, n: Bn, x: &Tensor, train: bool) -> Tensor {
    x.to_kind(Kind::Float).batch_norm(
        Some(&ps.views[n.w]),
        Some(&ps.views[n.b]),
        Some(&ps.buf_views[n.mean]),
        Some(&ps.buf_views[n.var]),
        train,
        BN_MOMENTUM,
        BN_EPS,
        true,
    )
}

/// Spatial size `(h, w)` after each conv layer of the encoder for a `height x width` input
/// (no padding: `(n - kernel) / stride + 1`); the one place the conv geometry is computed.
pub fn conv_sizes(cfg: &AgentConfig, height: usize, width: usize) -> Vec<(i64, i64)> {
    let k = cfg.conv_kernel as i64;
    let (mut h, mut w) = (height as i64, width as i64);
    cfg.conv_strides
        .iter()
        .map(|&s| {
            h = (h - k) / s as i64 + 1;
            w = (w - k) / s as i64 + 1;
            (h, w)
        })
        .collect()
}

/// Indices of a LayerNorm's weight and bias.
#[derive(Clone, Copy, Debug)]
pub struct Ln {
    w: usize,
    b: usize,
}

fn ln(b: &mut Builder, name: &str, n: i64) -> Ln {
    Ln {
        w: b.param(&format!("{name}.weight"), &[n], Init::Const(1.0)),
        b: b.param(&format!("{name}.bias"), &[n], Init::Const(0.0)),
    }
}

/// LayerNorm over the last dimension, in fp32.
fn apply_ln(ps: &ParamSet, n: Ln, x: &Tensor) -> Tensor {
    let d = ps.views[n.w].size()[0];
    x.to_kind(Kind::Float).layer_norm(
        [d],
        Some(&ps.views[n.w]),
        Some(&ps.views[n.b]),
        LN_EPS,
        true,
    )
}

/// The normalisation after a hidden layer of an MLP head.
#[derive(Clone, Copy, Debug)]
enum Norm {
    Batch(Bn),
    Layer(Ln),
}

/// A Linear + LayerNorm + tanh trunk (DrQ-v2).
#[derive(Clone, Copy, Debug)]
pub struct Trunk {
    lin: Lin,
    ln: Ln,
}

impl Trunk {
    fn build(b: &mut Builder, prefix: &str, flat: i64, t: i64) -> Trunk {
        Trunk {
            lin: lin(b, &format!("{prefix}trunk.linear"), flat, t, None),
            ln: ln(b, &format!("{prefix}trunk.ln"), t),
        }
    }

    /// A trunk of width `t` over `flat` inputs, or none for `t = 0`; with the width of the
    /// features out of it.
    fn optional(b: &mut Builder, flat: i64, t: usize) -> (Option<Trunk>, i64) {
        if t > 0 {
            let t = t as i64;
            (Some(Trunk::build(b, "", flat, t)), t)
        } else {
            (None, flat)
        }
    }

    /// The matmul in the compute kind, LayerNorm and tanh in fp32.
    fn forward(&self, ps: &ParamSet, x: &Tensor, ck: Kind) -> Tensor {
        apply_ln(ps, self.ln, &apply_lin(ps, self.lin, x, ck)).tanh()
    }
}

/// Pixel conv encoder or the state pass-through.
#[derive(Clone, Debug)]
pub enum Encoder {
    /// Conv stack (ReLU after each conv, optional BN), optional Linear+LayerNorm+tanh trunk.
    Pixels {
        /// Conv layers and their optional batch norm.
        convs: Vec<(Lin, Option<Bn>)>,
        /// Stride per conv layer.
        strides: Vec<i64>,
        /// The critic's trunk (the encoder's output layer); `None` without a trunk.
        trunk: Option<Trunk>,
        /// Width of the flattened conv features.
        conv_dim: i64,
        /// Shape (C, H, W) of the last conv layer's output.
        conv_out: [i64; 3],
        /// Pixels in [-0.5, 0.5] instead of [0, 1].
        centered: bool,
        /// NHWC memory layout for the convs.
        channels_last: bool,
        /// Compute kind of the convs and the trunk's matmul (Float or BFloat16).
        ck: Kind,
        /// Feature width out of the encoder.
        out_dim: i64,
        /// Input shape (C, H, W).
        in_shape: [i64; 3],
    },
    /// The state vector, optionally batch-normalised (paper), optionally through ELU layers
    /// (`state_encoder_hidden`) and the Linear+LayerNorm+tanh trunk (`state_trunk`), whose
    /// output may have the state beside it (`state_trunk_concat`).
    State {
        /// Input batch norm.
        bn: Option<Bn>,
        /// Linear + ELU layers between the (normalised) state and the trunk.
        hidden: Vec<Lin>,
        /// The trunk over the (normalised) state or the last ELU layer's output; `None`: the
        /// state is the features.
        trunk: Option<Trunk>,
        /// The features are the trunk's output with the (normalised) state beside it.
        concat: bool,
        /// State width.
        dim: i64,
        /// Feature width out of the encoder: `dim`, or the trunk's width (plus `dim` with
        /// `concat`).
        out_dim: i64,
    },
}

impl Encoder {
    /// Declares the encoder's parameters in `b`.
    pub fn build(cfg: &AgentConfig, obs: &ObsSpec, b: &mut Builder, ck: Kind) -> Encoder {
        match *obs {
            ObsSpec::State { dim } => {
                let dim = dim as i64;
                let bn = cfg.batch_norm.then(|| bn(b, "bn_in", dim));
                let mut d = dim;
                let mut hidden = Vec::new();
                for (i, &h) in cfg.state_encoder_widths().iter().enumerate() {
                    hidden.push(lin(b, &format!("hidden{i}"), d, h as i64, None));
                    d = h as i64;
                }
                let (trunk, trunk_out) = Trunk::optional(b, d, cfg.state_trunk_width());
                let concat = cfg.state_features_concat() && trunk.is_some();
                Encoder::State {
                    bn,
                    hidden,
                    trunk,
                    concat,
                    dim,
                    out_dim: if concat { trunk_out + dim } else { trunk_out },
                }
            }
            ObsSpec::Pixels {
                channels,
                height,
                width,
            } => {
                let k = cfg.conv_kernel as i64;
                let f = cfg.conv_filters as i64;
                let mut c = channels as i64;
                let mut convs = Vec::new();
                for i in 0..cfg.conv_strides.len() {
                    let init = fan_in_init(c * k * k);
                    let l = Lin {
                        w: b.param(&format!("conv{i}.weight"), &[f, c, k, k], init),
                        b: b.param(&format!("conv{i}.bias"), &[f], init),
                    };
                    let n = cfg.batch_norm.then(|| bn(b, &format!("conv{i}.bn"), f));
                    convs.push((l, n));
                    c = f;
                }
                let (h, w) = conv_sizes(cfg, height, width)
                    .last()
                    .copied()
                    .unwrap_or((height as i64, width as i64));
                let flat = c * h * w;
                let (trunk, out_dim) = Trunk::optional(b, flat, cfg.trunk_dim);
                Encoder::Pixels {
                    convs,
                    strides: cfg.conv_strides.iter().map(|&s| s as i64).collect(),
                    trunk,
                    conv_dim: flat,
                    conv_out: [c, h, w],
                    centered: cfg.pixel_range == PixelRange::Centered,
                    channels_last: cfg.channels_last,
                    ck,
                    out_dim,
                    in_shape: [channels as i64, height as i64, width as i64],
                }
            }
        }
    }

    /// Width of the features.
    pub fn out_dim(&self) -> i64 {
        match self {
            Encoder::Pixels { out_dim, .. } | Encoder::State { out_dim, .. } => *out_dim,
        }
    }

    /// Width of the features before the trunk (the flattened conv output; state: its width).
    pub fn conv_dim(&self) -> i64 {
        match self {
            Encoder::Pixels { conv_dim, .. } => *conv_dim,
            Encoder::State { dim, .. } => *dim,
        }
    }

    /// Shape (C, H, W) of the conv output, whose flattening in (H, W, C) order is the conv
    /// features; `None` for state.
    pub fn conv_out_shape(&self) -> Option<[i64; 3]> {
        match self {
            Encoder::Pixels { conv_out, .. } => Some(*conv_out),
            Encoder::State { .. } => None,
        }
    }

    /// Index of the weight (in this encoder's group) that reads the conv features: the
    /// trunk's linear; `None` without a trunk or for state.
    pub fn conv_reading_weight(&self) -> Option<usize> {
        match self {
            Encoder::Pixels { trunk: Some(t), .. } => Some(t.lin.w),
            _ => None,
        }
    }

    /// Spatial size after the conv stack, `None` for state or if it would be empty.
    pub fn check(&self) -> Result<(), String> {
        if let Encoder::Pixels {
            out_dim, in_shape, ..
        } = self
            && *out_dim <= 0
        {
            return Err(format!("image {in_shape:?} too small for the conv stack"));
        }
        Ok(())
    }

    /// Features of a batch. Pixels: `x` is u8 (B, C, H, W); the scaling to [0, 1] (or
    /// [-0.5, 0.5]) is folded into the first conv's weights and bias (`conv(x/255, w) =
    /// conv(x, w/255)`, and the -0.5 shift becomes a bias term since there is no padding), which
    /// saves a pass over the largest tensor of the update. State: `x` is f32 (B, dim).
    pub fn forward(&self, ps: &ParamSet, x: &Tensor, train: bool) -> Tensor {
        self.forward_both(ps, x, train).1
    }

    /// `(conv features, features)`: the conv output flattened in (H, W, C) order (before the
    /// trunk) and the encoder's output (after the trunk; the same tensor without one). State:
    /// the (normalised) state vector and the encoder's output.
    pub fn forward_both(&self, ps: &ParamSet, x: &Tensor, train: bool) -> (Tensor, Tensor) {
        match self {
            Encoder::State {
                bn,
                hidden,
                trunk,
                concat,
                ..
            } => {
                let s = match bn {
                    Some(n) => apply_bn(ps, *n, x, train),
                    None => x.shallow_clone(),
                };
                let mut h = s.shallow_clone();
                for &l in hidden {
                    h = apply_lin(ps, l, &h, Kind::Float).elu();
                }
                match trunk {
                    Some(t) => {
                        let f = t.forward(ps, &h, Kind::Float);
                        let f = if *concat {
                            Tensor::cat(&[&f, &s], 1)
                        } else {
                            f
                        };
                        (s, f)
                    }
                    None => (s.shallow_clone(), s),
                }
            }
            Encoder::Pixels {
                convs,
                strides,
                trunk,
                centered,
                channels_last,
                ck,
                ..
            } => {
                let ck = *ck;
                // u8 0..255 is exact in bf16 too.
                let mut h = if *channels_last {
                    // NCHW view over NHWC storage; to_kind keeps the strides.
                    x.permute([0, 2, 3, 1])
                        .contiguous()
                        .permute([0, 3, 1, 2])
                        .to_kind(ck)
                } else {
                    x.to_kind(ck)
                };
                for (i, ((l, n), &s)) in convs.iter().zip(strides).enumerate() {
                    let (w, b) = (&ps.views[l.w], &ps.views[l.b]);
                    h = if i == 0 {
                        let w0 = w * (1.0 / 255.0);
                        let b0 = if *centered {
                            b - w0.sum_dim_intlist(&[1i64, 2, 3][..], false, None) * 127.5
                        } else {
                            b.shallow_clone()
                        };
                        // (x/255 - 0.5) * w = x * w/255 - 0.5 * sum(w) = x * w0 - 127.5 * sum(w0)
                        let (w0, b0) = (w0.to_kind(ck), b0.to_kind(ck));
                        h.conv2d(&w0, Some(&b0), [s, s], [0, 0], [1, 1], 1)
                    } else {
                        let (w, b) = (w.to_kind(ck), b.to_kind(ck));
                        h.to_kind(ck)
                            .conv2d(&w, Some(&b), [s, s], [0, 0], [1, 1], 1)
                    };
                    if let Some(n) = n {
                        h = apply_bn(ps, *n, &h, train);
                    }
                    h = h.relu();
                }
                // Flattened in (H, W, C) order whatever the layout: a free view of NHWC storage
                // (flattening it as (C, H, W) costs a copy forward and a strided gradient
                // backward, ~10% of a batch-64 update). With NCHW storage the copy is here.
                let conv = h.permute([0, 2, 3, 1]).flatten(1, -1);
                match trunk {
                    Some(t) => {
                        let f = t.forward(ps, &conv, ck);
                        (conv, f)
                    }
                    None => (conv.shallow_clone(), conv),
                }
            }
        }
    }
}

/// An MLP head: hidden ReLU layers and a linear output, with an optional extra input (the
/// action) concatenated at the input of layer `join`.
///
/// Precision: the head's hidden layers, the action input and the output layer always compute
/// in fp32, whatever the agent's precision. A Q value near 64 has a bf16 step of 0.25-0.5, the
/// size of one agent step's scaled reward, so rounding there would erase the TD signal; the
/// heads are about 1% of a pixel update's compute. Only the products that read the wide conv
/// features run in the compute kind `ck` (bf16 under `precision = bf16`): the head's own trunk
/// (the DrQ-v2 actor), or, for a head without any trunk, the conv-feature columns of its first
/// layer (the action's columns of that layer stay fp32).
#[derive(Clone, Debug)]
pub struct Mlp {
    /// Own Linear + LayerNorm + tanh trunk at the input (the DrQ-v2 actor).
    trunk: Option<Trunk>,
    layers: Vec<(Lin, Option<Norm>)>,
    out: Lin,
    join: Option<usize>,
    tanh: bool,
    /// Compute kind of the products over conv features (own trunk, or a wide first layer).
    ck: Kind,
    /// The first layer reads the conv features directly (pixels, no trunk anywhere before it):
    /// its feature columns compute in `ck`.
    wide_input: bool,
}

impl Mlp {
    /// The actor: features -> hidden -> action_dim, tanh. BN after every hidden layer when
    /// `cfg.batch_norm`. With `trunk = Some(t)` the actor starts with its own Linear(in_dim,
    /// t) + LayerNorm + tanh trunk (the DrQ-v2 actor, reading the detached conv features).
    /// `wide_input`: without a trunk, the input is the flattened conv features (see [`Mlp`]).
    pub fn actor(
        cfg: &AgentConfig,
        in_dim: i64,
        action_dim: i64,
        trunk: Option<i64>,
        wide_input: bool,
        b: &mut Builder,
        ck: Kind,
    ) -> Mlp {
        let trunk = trunk.map(|t| (Trunk::build(b, "", in_dim, t), t));
        let in_dim = trunk.map_or(in_dim, |(_, t)| t);
        let mut m = Self::build(cfg, in_dim, action_dim, None, true, b, "", ck);
        m.wide_input = wide_input && trunk.is_none();
        m.trunk = trunk.map(|(t, _)| t);
        m
    }

    /// A critic head named `prefix`: (features, action) -> hidden -> 1, the action joining at
    /// `cfg.critic_action_layer`; BN after the hidden layers before the join, or with
    /// `cfg.critic_layer_norm` LayerNorm after every hidden layer. `wide_input`:
    /// the features are the flattened conv features (pixels without a trunk; see [`Mlp`]).
    pub fn critic(
        cfg: &AgentConfig,
        in_dim: i64,
        action_dim: i64,
        wide_input: bool,
        b: &mut Builder,
        prefix: &str,
        ck: Kind,
    ) -> Mlp {
        let join = cfg.critic_action_layer;
        let mut m = Self::build(
            cfg,
            in_dim,
            1,
            Some((join, action_dim)),
            false,
            b,
            prefix,
            ck,
        );
        m.wide_input = wide_input;
        m
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        cfg: &AgentConfig,
        in_dim: i64,
        out_dim: i64,
        join: Option<(usize, i64)>,
        tanh: bool,
        b: &mut Builder,
        prefix: &str,
        ck: Kind,
    ) -> Mlp {
        let mut layers = Vec::new();
        let mut d = in_dim;
        for (i, &h) in cfg.hidden.iter().enumerate() {
            if let Some((j, a)) = join
                && j == i
            {
                d += a;
            }
            let h = h as i64;
            let l = lin(b, &format!("{prefix}fc{i}"), d, h, None);
            let bn_here = cfg.batch_norm && join.is_none_or(|(j, _)| i < j);
            let n = if bn_here {
                Some(Norm::Batch(bn(b, &format!("{prefix}fc{i}.bn"), h)))
            } else if cfg.critic_layer_norm && join.is_some() {
                // Only critic heads have a joining input.
                Some(Norm::Layer(ln(b, &format!("{prefix}fc{i}.ln"), h)))
            } else {
                None
            };
            layers.push((l, n));
            d = h;
        }
        let fi = (cfg.final_layer_init > 0.0).then_some(cfg.final_layer_init);
        let out = lin(b, &format!("{prefix}out"), d, out_dim, fi);
        Mlp {
            trunk: None,
            layers,
            out,
            join: join.map(|(j, _)| j),
            tanh,
            ck,
            wide_input: false,
        }
    }

    /// Index of the weight that reads this head's input: its own trunk's linear, else the
    /// first hidden layer (the output layer without hidden layers). Its first input columns
    /// are the features (the action, when it joins at the input, comes after them).
    pub fn input_weight(&self) -> usize {
        match &self.trunk {
            Some(t) => t.lin.w,
            None => self.layers.first().map_or(self.out.w, |(l, _)| l.w),
        }
    }

    /// Forward pass; `extra` is the action for a critic.
    pub fn forward(
        &self,
        ps: &ParamSet,
        x: &Tensor,
        extra: Option<&Tensor>,
        train: bool,
    ) -> Tensor {
        let y = self.forward_pre(ps, x, extra, train);
        if self.tanh { y.tanh() } else { y }
    }

    /// The output before the final tanh (the actor's pre-activation), in fp32.
    pub fn forward_pre(
        &self,
        ps: &ParamSet,
        x: &Tensor,
        extra: Option<&Tensor>,
        train: bool,
    ) -> Tensor {
        let fp32 = Kind::Float;
        let mut h = match &self.trunk {
            Some(t) => t.forward(ps, x, self.ck),
            None => x.shallow_clone(),
        };
        let n_layers = self.layers.len();
        for i in 0..=n_layers {
            let (l, n) = match self.layers.get(i) {
                Some(&(l, n)) => (l, n),
                None => (self.out, None),
            };
            let action = match (self.join, extra) {
                (Some(j), Some(a)) if j == i => Some(a),
                _ => None,
            };
            h = if i == 0 && self.wide_input && self.ck != fp32 {
                wide_lin(ps, l, &h, action, self.ck)
            } else {
                let input = match action {
                    Some(a) => Tensor::cat(&[h.to_kind(fp32), a.to_kind(fp32)], 1),
                    None => h,
                };
                apply_lin(ps, l, &input, fp32)
            };
            if i == n_layers {
                break;
            }
            match n {
                Some(Norm::Batch(n)) => h = apply_bn(ps, n, &h, train),
                Some(Norm::Layer(n)) => h = apply_ln(ps, n, &h),
                None => {}
            }
            h = h.relu();
        }
        h
    }
}

/// One or two critic heads over the same parameter set.
#[derive(Clone, Debug)]
pub struct Critic {
    /// The heads (`q1.`, and `q2.` with twin critics).
    pub heads: Vec<Mlp>,
}

impl Critic {
    /// Declares the heads in `b`.
    pub fn build(
        cfg: &AgentConfig,
        in_dim: i64,
        action_dim: i64,
        wide_input: bool,
        b: &mut Builder,
        ck: Kind,
    ) -> Critic {
        let n = if cfg.twin_critics { 2 } else { 1 };
        let heads = (0..n)
            .map(|i| {
                let prefix = format!("q{}.", i + 1);
                Mlp::critic(cfg, in_dim, action_dim, wide_input, b, &prefix, ck)
            })
            .collect();
        Critic { heads }
    }

    /// Q of every head, each (B, 1).
    pub fn all(&self, ps: &ParamSet, f: &Tensor, a: &Tensor, train: bool) -> Vec<Tensor> {
        self.heads
            .iter()
            .map(|h| h.forward(ps, f, Some(a), train))
            .collect()
    }

    /// Q of the first head.
    pub fn q1(&self, ps: &ParamSet, f: &Tensor, a: &Tensor, train: bool) -> Tensor {
        self.heads[0].forward(ps, f, Some(a), train)
    }
}
