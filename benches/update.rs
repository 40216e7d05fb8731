//! Milliseconds per agent update (pixels 9x64x64 at batch 64 and 256, state at batch 64) and
//! acting latency at batch 1, with 1 and 2 libtorch threads.
//!
//! The `peer_*` workloads match `shared/peers/torch_update.py` (3 conv 32x3x3 stride 2,1,1,
//! Linear 50 + LayerNorm + tanh, 200-200 MLPs with the action at the critic input; state:
//! 400-300 MLPs with the action at the critic input; one critic, no augmentation, tau 0.01).
//! `default_*` is the `default` preset (twin critics, random shift, target smoothing,
//! precision `auto`). `_fp32`/`_bf16` name the precision, `_cl` channels-last convs.
//!
//! `matmul2048/*` measures the machine's fp32 and bf16 matrix-product peak; every workload
//! reports FLOP/s as criterion's "elem/s" (FLOPs counted by `agent::flops`).
//!
//! Run: `cargo bench --bench update` (filter e.g. `-- pixel_fp32_b64`). A filtered run builds
//! and warms up only the selected workloads' agents, so a profile of it shows nothing else.
//!
//! On a 2-core machine shared with other work, 2 libtorch threads can be many times slower
//! than 1 (OpenMP threads spin at barriers while the other core is taken); measure on a quiet
//! machine, or compare with `OMP_WAIT_POLICY=PASSIVE`, which removes most of that penalty.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group};
use ddpg_pixels::agent::flops::update_flops;
use ddpg_pixels::agent::noise::AgentRng;
use ddpg_pixels::agent::optim::Adam;
use ddpg_pixels::agent::{Agent, AgentConfig, Obs, ObsRef, ObsSpec, Precision, Preset};
use ddpg_pixels::replay::Batch;
use tch::{Device, Kind, Tensor};

const PIXELS: ObsSpec = ObsSpec::Pixels {
    channels: 9,
    height: 64,
    width: 64,
};
const STATE: ObsSpec = ObsSpec::State { dim: 5 };

fn peer_cfg(pixels: bool) -> AgentConfig {
    let mut c = AgentConfig::preset(Preset::Default, pixels);
    c.actor_lr = 1e-4;
    c.critic_lr = 1e-3;
    c.twin_critics = false;
    c.augment = false;
    c.target_noise = 0.0;
    c.critic_action_layer = 0;
    c.pixel_range = ddpg_pixels::agent::PixelRange::ZeroOne;
    c
}

/// `m` random pixel bytes or normal state numbers.
fn rand_obs(px: bool, m: usize, rng: &mut AgentRng) -> Obs {
    if px {
        Obs::Pixels((0..m).map(|_| rng.below(256) as u8).collect())
    } else {
        Obs::State((0..m).map(|_| rng.normal() as f32).collect())
    }
}

fn batch(obs: ObsSpec, n: usize, rng: &mut AgentRng) -> Batch {
    let m = n * obs.numel();
    let px = obs.is_pixels();
    Batch {
        size: n,
        ids: (0..n as u64).collect(),
        obs: rand_obs(px, m, rng),
        next_obs: rand_obs(px, m, rng),
        action: (0..n)
            .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
            .collect(),
        reward: (0..n).map(|_| rng.uniform() as f32).collect(),
        discount: vec![0.99; n],
    }
}

fn bench_update(c: &mut Criterion, name: &str, cfg: &AgentConfig, obs: ObsSpec, n: usize) {
    for threads in [1, 2] {
        let mut g = c.benchmark_group("update");
        // Criterion's "elem/s" is then FLOP/s (counted as in `agent::flops`).
        g.throughput(Throughput::Elements(update_flops(cfg, obs, 1, n) as u64));
        if obs.is_pixels() {
            g.sample_size(10).warm_up_time(Duration::from_secs(1));
            g.measurement_time(Duration::from_secs(if n > 64 { 12 } else { 6 }));
        } else {
            g.sample_size(30).measurement_time(Duration::from_secs(4));
        }
        // Built on the first call, which criterion makes only for a selected workload, so a
        // filtered run sets up (and profiles) nothing else.
        let mut setup: Option<(Agent, Batch)> = None;
        g.bench_function(format!("{name}_b{n}_t{threads}"), |bch| {
            tch::set_num_threads(threads);
            let (agent, b) = setup.get_or_insert_with(|| {
                let mut agent = Agent::new(cfg, obs, 1, Device::Cpu, 0).unwrap();
                let b = batch(obs, n, &mut AgentRng::new(1));
                for _ in 0..3 {
                    agent.update(&b, 0).unwrap();
                }
                (agent, b)
            });
            bch.iter(|| black_box(agent.update(b, 0).unwrap()))
        });
        g.finish();
    }
}

fn with(mut c: AgentConfig, precision: Precision, channels_last: bool) -> AgentConfig {
    c.precision = precision;
    c.channels_last = channels_last;
    c
}

fn updates(c: &mut Criterion) {
    let (f32_, bf16) = (Precision::Fp32, Precision::Bf16);
    for n in [64, 256] {
        bench_update(
            c,
            "peer_pixel_fp32",
            &with(peer_cfg(true), f32_, false),
            PIXELS,
            n,
        );
        bench_update(
            c,
            "peer_pixel_fp32_cl",
            &with(peer_cfg(true), f32_, true),
            PIXELS,
            n,
        );
        bench_update(
            c,
            "peer_pixel_bf16",
            &with(peer_cfg(true), bf16, false),
            PIXELS,
            n,
        );
        bench_update(
            c,
            "peer_pixel_bf16_cl",
            &with(peer_cfg(true), bf16, true),
            PIXELS,
            n,
        );
    }
    bench_update(
        c,
        "peer_state_fp32",
        &with(peer_cfg(false), f32_, false),
        STATE,
        64,
    );
    bench_update(
        c,
        "peer_state_bf16",
        &with(peer_cfg(false), bf16, false),
        STATE,
        64,
    );
    let dp = AgentConfig::preset(Preset::Default, true);
    bench_update(c, "default_pixel", &dp, PIXELS, 64);
    bench_update(c, "default_pixel", &dp, PIXELS, 128);
    bench_update(c, "default_pixel", &dp, PIXELS, 256);
    // Candidates on the default: DrQ's batch (512), DrQ's two shifted copies for the target
    // and the loss, and DrQ-v2's heads (the actor's own trunk, 1024-wide layers).
    bench_update(c, "default_pixel", &dp, PIXELS, 512);
    let mut drq = dp.clone();
    drq.augment_k = 2;
    drq.augment_m = 2;
    bench_update(c, "default_pixel_k2m2", &drq, PIXELS, 256);
    let mut heads = dp.clone();
    heads.actor_trunk = true;
    heads.hidden = vec![1024, 1024];
    bench_update(c, "default_pixel_trunk_h1024", &heads, PIXELS, 256);
    // The default without the critic heads' LayerNorm: what the LayerNorm costs.
    let mut no_ln = dp.clone();
    no_ln.critic_layer_norm = false;
    bench_update(c, "default_pixel_no_critic_ln", &no_ln, PIXELS, 256);
    // The default with strides 2, 2, 1: a quarter of the conv features (13x13 against 27x27).
    let mut s221 = dp.clone();
    s221.conv_strides = vec![2, 2, 1];
    bench_update(c, "default_pixel_s221", &s221, PIXELS, 256);
    let ds = AgentConfig::preset(Preset::Default, false);
    bench_update(c, "default_state", &ds, STATE, 64);
}

/// The machine's matrix-product peak: a 2048x2048 product in fp32 and bf16 with 1 and 2
/// threads (criterion's "elem/s" is FLOP/s), the reference for the update's fraction of peak.
fn matmul_peak(c: &mut Criterion) {
    let n = 2048i64;
    for threads in [1, 2] {
        let mut g = c.benchmark_group("matmul2048");
        g.sample_size(10).measurement_time(Duration::from_secs(4));
        g.throughput(Throughput::Elements((2 * n * n * n) as u64));
        for (name, kind) in [("fp32", Kind::Float), ("bf16", Kind::BFloat16)] {
            // Made on the first call, as in `bench_update`: only when this workload is selected.
            let mut ab: Option<(Tensor, Tensor)> = None;
            g.bench_function(format!("{name}_t{threads}"), |bch| {
                tch::set_num_threads(threads);
                let (a, b) = ab.get_or_insert_with(|| {
                    let r = || Tensor::randn([n, n], (kind, Device::Cpu));
                    (r(), r())
                });
                bch.iter(|| black_box(a.matmul(b)))
            });
        }
        g.finish();
    }
}

/// One Adam step over a flat buffer the size of the pixel encoder's parameters (1.19M): the
/// fused CPU pass the agent uses against the seven tensor passes (the CUDA path).
fn adam(c: &mut Criterion) {
    let n = 1_187_670i64;
    for threads in [1, 2] {
        let mut g = c.benchmark_group("adam");
        g.sample_size(30).measurement_time(Duration::from_secs(3));
        for fused in [true, false] {
            let mut setup: Option<(Tensor, Adam, Tensor)> = None;
            let name = if fused { "fused" } else { "tensors" };
            g.bench_function(format!("{name}_1.19M_t{threads}"), |bch| {
                tch::set_num_threads(threads);
                let (p, a, grad) = setup.get_or_insert_with(|| {
                    let p = Tensor::randn([n], (Kind::Float, Device::Cpu));
                    let a = Adam::new(&p, 1e-3, 0.9, 0.999, 1e-8, 0.0);
                    (p, a, Tensor::randn([n], (Kind::Float, Device::Cpu)))
                });
                // The step consumes its gradient (as the agent's does), so each takes a copy;
                // the copy is timed in both workloads alike.
                bch.iter(|| {
                    if fused {
                        a.step(p, grad.copy())
                    } else {
                        a.step_tensors(p, grad.copy())
                    }
                })
            });
        }
        g.finish();
    }
}

fn acting(c: &mut Criterion) {
    for threads in [1, 2] {
        tch::set_num_threads(threads);
        let mut rng = AgentRng::new(2);
        let cfg = AgentConfig::preset(Preset::Default, true);
        let mut agent = Agent::new(&cfg, PIXELS, 1, Device::Cpu, 0).unwrap();
        let obs: Vec<u8> = (0..PIXELS.numel()).map(|_| rng.below(256) as u8).collect();
        let mut g = c.benchmark_group("act");
        g.sample_size(50).measurement_time(Duration::from_secs(3));
        g.bench_function(format!("pixel_b1_t{threads}"), |bch| {
            bch.iter(|| black_box(agent.act(ObsRef::Pixels(&obs), true, 0).unwrap()))
        });
        let cfg = AgentConfig::preset(Preset::Default, false);
        let mut agent = Agent::new(&cfg, STATE, 1, Device::Cpu, 0).unwrap();
        let s = [0.1f32, -0.2, 0.3, 0.0, 1.0];
        g.bench_function(format!("state_b1_t{threads}"), |bch| {
            bch.iter(|| black_box(agent.act(ObsRef::State(&s), true, 0).unwrap()))
        });
        g.finish();
    }
}

criterion_group!(benches, matmul_peak, updates, adam, acting);

fn main() {
    // As the `ddpg-pixels` binary does: an update's freed tensors stay in the heap.
    ddpg_pixels::alloc::keep_freed_memory();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
