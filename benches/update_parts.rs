//! Where a pixel update's time goes: each part of the default pixel agent's networks, at batch
//! 256 on one libtorch thread in fp32 channels-last (what `precision = auto` runs on a CPU
//! without bf16 units), forward alone (the target networks' pass, no graph) and forward with
//! backward (the online pass and its gradients), and Adam over each parameter group.
//!
//! The parts are the agent's layers rebuilt with the same libtorch calls and shapes:
//! - `input`: the u8 observation batch cast to float in channels-last layout;
//! - `conv1`..`conv3`: 32 filters 3x3 (ReLU), 9x64x64 in; `conv1` has no input gradient;
//! - `trunk`: Linear from the flattened conv output to 50, LayerNorm, tanh;
//! - `critic_head`: one critic head (Linear 51 -> 200, LayerNorm, ReLU, 200 -> 200, LayerNorm,
//!   ReLU, 200 -> 1), twin heads run two of them;
//! - `actor`: Linear 50 -> 200, ReLU, 200 -> 200, ReLU, 200 -> 1, tanh.
//!
//! Two conv geometries: `s211` is the default (strides 2, 1, 1: 31x31, 29x29, 27x27 outputs,
//! 23,328 conv features) and `s221` the cheaper candidate (strides 2, 2, 1: 31x31, 15x15,
//! 13x13, 5,408 features). `fwd_bwd` is the forward pass and the gradients of the
//! parameters (and of the input, for every layer but the first conv and the actor), returned
//! as the agent's update takes them; it includes a product and sum over the output that seeds
//! the backward pass (one pass over the output, small beside the layer).
//!
//! Run: `cargo bench --bench update_parts` (filter e.g. `-- s221`); the whole update of each
//! geometry is `cargo bench --bench update -- 'default_pixel(_s221)?_b256_t1'`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group};
use ddpg_pixels::agent::optim::Adam;
use tch::{Device, Kind, Tensor};

const BATCH: i64 = 256;
const CHANNELS: i64 = 9;
const SIZE: i64 = 64;
const FILTERS: i64 = 32;
const TRUNK: i64 = 50;
const HIDDEN: i64 = 200;
const ACTION: i64 = 1;

/// A float tensor of normal values.
fn randn(shape: &[i64]) -> Tensor {
    Tensor::randn(shape, (Kind::Float, Device::Cpu))
}

/// A weight the backward pass computes a gradient for.
fn weight(shape: &[i64]) -> Tensor {
    (randn(shape) * 0.05).set_requires_grad(true)
}

/// `x` (N, C, H, W) stored channels-last (NHWC), as the agent's encoder keeps it.
fn channels_last(x: Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Output side of a valid 3x3 convolution with stride `s`.
fn conv_out(side: i64, s: i64) -> i64 {
    (side - 3) / s + 1
}

/// A layer under test: its input (with or without a gradient), its parameters and its
/// forward pass.
struct Part {
    name: &'static str,
    input: Tensor,
    input_grad: bool,
    params: Vec<Tensor>,
    forward: Box<dyn Fn(&Tensor) -> Tensor>,
}

fn conv(name: &'static str, channels: i64, side: i64, stride: i64, input_grad: bool) -> Part {
    let (w, b) = (weight(&[FILTERS, channels, 3, 3]), weight(&[FILTERS]));
    Part {
        name,
        input: channels_last(randn(&[BATCH, channels, side, side])),
        input_grad,
        params: vec![w.shallow_clone(), b.shallow_clone()],
        forward: Box::new(move |x| {
            x.conv2d(&w, Some(&b), [stride, stride], [0, 0], [1, 1], 1)
                .relu()
        }),
    }
}

fn linear(x: &Tensor, (w, b): &(Tensor, Tensor)) -> Tensor {
    x.linear(w, Some(b))
}

fn layer(inputs: i64, outputs: i64) -> (Tensor, Tensor) {
    (weight(&[outputs, inputs]), weight(&[outputs]))
}

fn layer_norm(x: &Tensor, (g, b): &(Tensor, Tensor)) -> Tensor {
    x.layer_norm([x.size()[1]], Some(g), Some(b), 1e-5, false)
}

fn norm(n: i64) -> (Tensor, Tensor) {
    (
        Tensor::ones([n], (Kind::Float, Device::Cpu)).set_requires_grad(true),
        Tensor::zeros([n], (Kind::Float, Device::Cpu)).set_requires_grad(true),
    )
}

/// The tensors of (weight, bias) pairs.
fn params(pairs: &[&(Tensor, Tensor)]) -> Vec<Tensor> {
    pairs
        .iter()
        .flat_map(|(w, b)| [w.shallow_clone(), b.shallow_clone()])
        .collect()
}

/// The parts of one conv geometry (`strides` of the three convs).
fn parts(strides: [i64; 3]) -> Vec<Part> {
    let s1 = conv_out(SIZE, strides[0]);
    let s2 = conv_out(s1, strides[1]);
    let s3 = conv_out(s2, strides[2]);
    let features = s3 * s3 * FILTERS;
    let u8_obs =
        channels_last((randn(&[BATCH, CHANNELS, SIZE, SIZE]).abs() * 60.0).clamp(0.0, 255.0))
            .to_kind(Kind::Uint8);
    let (trunk, trunk_norm) = (layer(features, TRUNK), norm(TRUNK));
    let critic = [
        layer(TRUNK + ACTION, HIDDEN),
        layer(HIDDEN, HIDDEN),
        layer(HIDDEN, 1),
    ];
    let critic_norms = [norm(HIDDEN), norm(HIDDEN)];
    let actor = [
        layer(TRUNK, HIDDEN),
        layer(HIDDEN, HIDDEN),
        layer(HIDDEN, ACTION),
    ];
    vec![
        Part {
            name: "input",
            input: u8_obs,
            input_grad: false,
            params: Vec::new(),
            forward: Box::new(|x| {
                x.permute([0, 2, 3, 1])
                    .contiguous()
                    .permute([0, 3, 1, 2])
                    .to_kind(Kind::Float)
            }),
        },
        conv("conv1", CHANNELS, SIZE, strides[0], false),
        conv("conv2", FILTERS, s1, strides[1], true),
        conv("conv3", FILTERS, s2, strides[2], true),
        Part {
            name: "trunk",
            input: randn(&[BATCH, features]),
            input_grad: true,
            params: params(&[&trunk, &trunk_norm]),
            forward: Box::new(move |x| layer_norm(&linear(x, &trunk), &trunk_norm).tanh()),
        },
        Part {
            name: "critic_head",
            input: randn(&[BATCH, TRUNK + ACTION]),
            input_grad: true,
            params: params(&[
                &critic[0],
                &critic[1],
                &critic[2],
                &critic_norms[0],
                &critic_norms[1],
            ]),
            forward: Box::new(move |x| {
                let h = layer_norm(&linear(x, &critic[0]), &critic_norms[0]).relu();
                let h = layer_norm(&linear(&h, &critic[1]), &critic_norms[1]).relu();
                linear(&h, &critic[2])
            }),
        },
        Part {
            name: "actor",
            input: randn(&[BATCH, TRUNK]),
            input_grad: false,
            params: params(&[&actor[0], &actor[1], &actor[2]]),
            forward: Box::new(move |x| {
                let h = linear(x, &actor[0]).relu();
                let h = linear(&h, &actor[1]).relu();
                linear(&h, &actor[2]).tanh()
            }),
        },
    ]
}

fn layers(c: &mut Criterion) {
    tch::set_num_threads(1);
    for (geometry, strides) in [("s211", [2, 1, 1]), ("s221", [2, 2, 1])] {
        let mut g = c.benchmark_group(format!("parts_{geometry}"));
        g.sample_size(10)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3));
        // Built on the first call, which criterion makes only for a selected workload.
        let mut built: Option<Vec<Part>> = None;
        for (i, name) in [
            "input",
            "conv1",
            "conv2",
            "conv3",
            "trunk",
            "critic_head",
            "actor",
        ]
        .into_iter()
        .enumerate()
        {
            g.bench_function(format!("{name}_fwd_b{BATCH}_t1"), |bch| {
                let p = &built.get_or_insert_with(|| parts(strides))[i];
                assert_eq!(p.name, name);
                bch.iter(|| black_box(tch::no_grad(|| (p.forward)(&p.input))))
            });
            if name == "input" {
                continue;
            }
            g.bench_function(format!("{name}_fwd_bwd_b{BATCH}_t1"), |bch| {
                let p = &built.get_or_insert_with(|| parts(strides))[i];
                let x = if p.input_grad {
                    p.input.detach().set_requires_grad(true)
                } else {
                    p.input.shallow_clone()
                };
                // The gradients of the parameters (and of the input, where the layer below
                // needs it), returned rather than accumulated, as the agent takes them.
                let wrt: Vec<Tensor> = p
                    .params
                    .iter()
                    .map(Tensor::shallow_clone)
                    .chain(p.input_grad.then(|| x.shallow_clone()))
                    .collect();
                let seed = randn(&(p.forward)(&x).size());
                bch.iter(|| {
                    let y = (p.forward)(&x);
                    let loss = (y * &seed).sum(Kind::Float);
                    black_box(Tensor::run_backward(&[loss], &wrt, false, false))
                })
            });
        }
        g.finish();
    }
}

/// One fused Adam step over each parameter group's flat buffer: the encoder of each
/// geometry (conv weights and biases, trunk Linear and LayerNorm), the twin critic heads, the
/// actor.
fn adam(c: &mut Criterion) {
    tch::set_num_threads(1);
    let convs = FILTERS * (CHANNELS * 9 + 1) + 2 * FILTERS * (FILTERS * 9 + 1);
    let encoder = |side: i64| convs + (side * side * FILTERS + 1) * TRUNK + 2 * TRUNK;
    let head = (TRUNK + ACTION + 1) * HIDDEN + (HIDDEN + 1) * HIDDEN + HIDDEN + 1 + 4 * HIDDEN;
    let actor = (TRUNK + 1) * HIDDEN + (HIDDEN + 1) * HIDDEN + (HIDDEN + 1) * ACTION;
    let mut g = c.benchmark_group("parts_adam");
    g.sample_size(30).measurement_time(Duration::from_secs(2));
    for (name, n) in [
        ("encoder_s211", encoder(27)),
        ("encoder_s221", encoder(13)),
        ("critic_heads", 2 * head),
        ("actor", actor),
    ] {
        let mut setup: Option<(Tensor, Adam, Tensor)> = None;
        g.bench_function(format!("{name}_{n}_t1"), |bch| {
            let (p, a, grad) = setup.get_or_insert_with(|| {
                let p = randn(&[n]);
                let a = Adam::new(&p, 1e-3, 0.9, 0.999, 1e-8, 0.0);
                (p, a, randn(&[n]))
            });
            bch.iter(|| a.step(p, grad.copy()))
        });
    }
    g.finish();
}

criterion_group!(benches, layers, adam);

fn main() {
    ddpg_pixels::alloc::keep_freed_memory();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
