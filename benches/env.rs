//! Environment speed: physics steps/s (state), rendered agent steps/s at 64x64 per GL back end
//! (cheap look), the cost of one render in the cheap and the DMC look, and per task
//! (`env_tasks`) one rendered agent step at 64x64 with action repeat 1 (one control step and
//! one render of the pixel camera, EGL, cheap look: the unit of
//! `shared/peers/dmc_env_fps.py --domain D --task T --fast-visuals`).
//! (`env_tasks_physics`) the same control steps with state observations and no render.
//! Run: `cargo bench --bench env` (one core: the env is single-threaded); one task:
//! `cargo bench --bench env -- env_tasks/walker_walk`.

use criterion::{Criterion, criterion_group, criterion_main};
use ddpg_pixels::env::{Env, EnvConfig, ObsMode};
use ddpg_pixels::render::{GlChoice, RenderLook, Renderer};
use std::hint::black_box;

fn step_loop(env: &mut Env, a: &mut f32) {
    *a = -*a;
    let ts = env.step(&[*a]).unwrap();
    if ts.last {
        env.reset(None).unwrap();
    }
    black_box(ts);
}

fn benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("env");
    let mut state = Env::new(EnvConfig {
        obs: ObsMode::State,
        ..Default::default()
    })
    .unwrap();
    state.reset(Some(0)).unwrap();
    let mut a = 0.5f32;
    g.bench_function("state_physics_step", |b| {
        b.iter(|| step_loop(&mut state, &mut a))
    });

    for (gl, name) in [(GlChoice::Egl, "egl"), (GlChoice::Osmesa, "osmesa")] {
        let mut env = Env::new(EnvConfig {
            gl,
            look: RenderLook::Cheap,
            ..Default::default()
        })
        .unwrap();
        env.reset(Some(0)).unwrap();
        g.bench_function(format!("pixels64_agent_step_cheap_{name}"), |b| {
            b.iter(|| step_loop(&mut env, &mut a))
        });
    }
    let mut env8 = Env::new(EnvConfig {
        action_repeat: 8,
        look: RenderLook::Cheap,
        ..Default::default()
    })
    .unwrap();
    env8.reset(Some(0)).unwrap();
    g.bench_function("pixels64_agent_step_repeat8_cheap", |b| {
        b.iter(|| step_loop(&mut env8, &mut a))
    });

    for (q, name) in [(RenderLook::Cheap, "cheap"), (RenderLook::Dmc, "dmc")] {
        for (gl, gname) in [(GlChoice::Egl, "egl"), (GlChoice::Osmesa, "osmesa")] {
            let mut env = Env::new(EnvConfig {
                obs: ObsMode::State,
                ..Default::default()
            })
            .unwrap();
            env.reset(Some(0)).unwrap();
            let mut r = Renderer::open(env.physics_mut(), "fixed", 64, 64, gl, q).unwrap();
            g.bench_function(format!("render64_{name}_{gname}"), |b| {
                b.iter(|| black_box(r.render(env.physics_mut()).unwrap().len()))
            });
        }
    }
    g.finish();
}

/// The pixel benchmark's tasks (the six of PlaNet and DrQ, and pendulum).
const TASKS: [&str; 7] = [
    "cartpole_swingup",
    "reacher_easy",
    "finger_spin",
    "cheetah_run",
    "walker_walk",
    "ball_in_cup_catch",
    "pendulum_swingup",
];

fn task_benches(c: &mut Criterion) {
    task_group(c, "env_tasks", ObsMode::Pixels);
    // The same control steps without the render: what of a rendered step is physics.
    task_group(c, "env_tasks_physics", ObsMode::State);
}

/// One control step (action repeat 1) of each task with `obs` observations; pixels render
/// camera 0 at 64x64 through EGL in the cheap look.
fn task_group(c: &mut Criterion, name: &str, obs: ObsMode) {
    let mut g = c.benchmark_group(name);
    for task in TASKS {
        let mut env = Env::new(EnvConfig {
            task: task.into(),
            obs,
            action_repeat: 1,
            gl: GlChoice::Egl,
            look: RenderLook::Cheap,
            ..Default::default()
        })
        .unwrap();
        env.reset(Some(0)).unwrap();
        let dim = env.action_spec().dim;
        let mut sign = 0.5f32;
        g.bench_function(task, |b| {
            b.iter(|| {
                sign = -sign;
                let action = vec![sign; dim];
                let ts = env.step(&action).unwrap();
                if ts.last {
                    env.reset(None).unwrap();
                }
                black_box(ts);
            })
        });
    }
    g.finish();
}

criterion_group! {
    name = env_benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(3));
    targets = benches, task_benches
}
criterion_main!(env_benches);
