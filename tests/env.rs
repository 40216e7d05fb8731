//! Environment behaviour: rewards, resets, physics, pixels, wrappers, errors.

use ddpg_pixels::env::cartpole::Cartpole;
use ddpg_pixels::env::{Env, EnvConfig, EnvError, Obs, ObsMode, ObsSpec};
use ddpg_pixels::render::{GlChoice, RenderLook};

fn state_env(task: &str, repeat: usize) -> Env {
    Env::new(EnvConfig {
        task: task.into(),
        obs: ObsMode::State,
        action_repeat: repeat,
        ..Default::default()
    })
    .unwrap()
}

fn pixel_env(gl: GlChoice, size: usize) -> Env {
    Env::new(EnvConfig {
        gl,
        image_size: size,
        look: RenderLook::Cheap,
        ..Default::default()
    })
    .unwrap()
}

#[test]
fn dense_reward_by_hand() {
    // upright, centred, no control, still: every term is 1
    assert!((Cartpole::dense_reward(0.0, 1.0, 0.0, 0.0) - 1.0).abs() < 1e-12);
    // hanging: upright term 0
    assert!(Cartpole::dense_reward(0.0, -1.0, 0.0, 0.0).abs() < 1e-12);
    // off-centre by 1 m: centered = (1 + exp(-0.5 (s/2)^2)) / 2 = 0.781170662
    assert!((Cartpole::dense_reward(1.0, 1.0, 0.0, 0.0) - 0.781_170_662).abs() < 1e-8);
    // off-centre by the margin (2 m): centered = (1 + 0.1) / 2
    assert!((Cartpole::dense_reward(2.0, 1.0, 0.0, 0.0) - 0.55).abs() < 1e-12);
    // full control: small_control = 4/5
    assert!((Cartpole::dense_reward(0.0, 1.0, 1.0, 0.0) - 0.8).abs() < 1e-12);
    // half control: (4 + 0.75) / 5
    assert!((Cartpole::dense_reward(0.0, 1.0, 0.5, 0.0) - 0.95).abs() < 1e-12);
    // fast spin at the margin (5 rad/s): small_velocity = 0.55
    assert!((Cartpole::dense_reward(0.0, 1.0, 0.0, 5.0) - 0.55).abs() < 1e-12);
    // horizontal pole: upright = 0.5; all at once
    let r = Cartpole::dense_reward(2.0, 0.0, 1.0, -5.0);
    assert!((r - 0.5 * 0.55 * 0.8 * 0.55).abs() < 1e-12);
}

#[test]
fn sparse_reward_by_hand() {
    assert_eq!(Cartpole::sparse_reward(0.0, 1.0), 1.0);
    assert_eq!(Cartpole::sparse_reward(0.25, 0.995), 1.0);
    assert_eq!(Cartpole::sparse_reward(0.26, 1.0), 0.0);
    assert_eq!(Cartpole::sparse_reward(0.0, 0.99), 0.0);
}

#[test]
fn env_reward_matches_physics_state() {
    let mut env = state_env("cartpole_swingup", 1);
    env.reset(Some(0)).unwrap();
    // upright and centred, at rest
    env.set_state(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
    assert!((env.current_reward() - 1.0).abs() < 1e-9);
    // hanging straight down
    env.set_state(&[0.0, std::f64::consts::PI], &[0.0, 0.0])
        .unwrap();
    assert!(env.current_reward().abs() < 1e-9);
    // off-centre, tilted, spinning
    env.set_state(&[1.0, 0.5], &[0.0, 2.0]).unwrap();
    let expect = Cartpole::dense_reward(1.0, 0.5f64.cos(), 0.0, 2.0);
    assert!((env.current_reward() - expect).abs() < 1e-9);
    // the state observation reads cos and sin of the hinge angle from the body frame
    let mut sparse = state_env("cartpole_swingup_sparse", 1);
    sparse.reset(Some(0)).unwrap();
    sparse.set_state(&[0.1, 0.05], &[0.0, 0.0]).unwrap();
    assert_eq!(sparse.current_reward(), 1.0);
    sparse.set_state(&[0.5, 0.0], &[0.0, 0.0]).unwrap();
    assert_eq!(sparse.current_reward(), 0.0);
}

#[test]
fn state_observation_is_position_cos_sin_velocities() {
    let mut env = state_env("cartpole_swingup", 1);
    env.reset(Some(3)).unwrap();
    env.set_state(&[0.3, 0.7], &[-0.2, 1.5]).unwrap();
    let ts = env.step(&[0.0]).unwrap();
    let obs = ts.observation.state().unwrap().to_vec();
    assert_eq!(obs.len(), 5);
    let (q, v) = (env.qpos().to_vec(), env.qvel().to_vec());
    assert!((obs[0] as f64 - q[0]).abs() < 1e-6);
    assert!((obs[1] as f64 - q[1].cos()).abs() < 1e-6);
    assert!((obs[2] as f64 - q[1].sin()).abs() < 1e-6);
    assert!((obs[3] as f64 - v[0]).abs() < 1e-6);
    assert!((obs[4] as f64 - v[1]).abs() < 1e-6);
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let m = xs.iter().sum::<f64>() / xs.len() as f64;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64;
    (m, v.sqrt())
}

#[test]
fn swingup_reset_distribution() {
    let mut env = state_env("cartpole_swingup", 1);
    let (mut xs, mut angles, mut vels) = (vec![], vec![], vec![]);
    for seed in 0..2000 {
        env.reset(Some(seed)).unwrap();
        xs.push(env.qpos()[0]);
        angles.push(env.qpos()[1]);
        vels.push(env.qvel()[1]);
    }
    let (mx, sx) = mean_std(&xs);
    let (ma, sa) = mean_std(&angles);
    let (mv, sv) = mean_std(&vels);
    // 0.01 N(0,1): mean within 4 standard errors (4 * 0.01 / sqrt(2000) = 9e-4)
    assert!(mx.abs() < 9e-4 && (sx - 0.01).abs() < 0.001, "x {mx} {sx}");
    assert!(
        (ma - std::f64::consts::PI).abs() < 9e-4 && (sa - 0.01).abs() < 0.001,
        "angle {ma} {sa}"
    );
    assert!(
        mv.abs() < 9e-4 && (sv - 0.01).abs() < 0.001,
        "vel {mv} {sv}"
    );
}

#[test]
fn balance_reset_distribution() {
    let mut env = state_env("cartpole_balance", 1);
    let (mut xs, mut angles) = (vec![], vec![]);
    let mut vels = [vec![], vec![]];
    for seed in 0..2000 {
        env.reset(Some(seed)).unwrap();
        xs.push(env.qpos()[0]);
        angles.push(env.qpos()[1]);
        for (v, &q) in vels.iter_mut().zip(env.qvel()) {
            v.push(q);
        }
    }
    assert!(xs.iter().all(|x| x.abs() <= 0.1) && angles.iter().all(|a| a.abs() <= 0.034));
    let (mx, sx) = mean_std(&xs);
    let (_, sa) = mean_std(&angles);
    // uniform(-a, a) has std a / sqrt(3)
    assert!(
        mx.abs() < 0.01 && (sx - 0.1 / 3f64.sqrt()).abs() < 0.004,
        "{mx} {sx}"
    );
    assert!((sa - 0.034 / 3f64.sqrt()).abs() < 0.0015, "{sa}");
    // Both velocities (cart, then hinge) 0.01 N(0,1), as in the swing-up: mean within 4
    // standard errors, std within 10%; the two draws are independent.
    assert_eq!(env.qvel().len(), 2);
    for (i, v) in vels.iter().enumerate() {
        let (m, s) = mean_std(v);
        assert!(
            m.abs() < 9e-4 && (s - 0.01).abs() < 0.001,
            "qvel[{i}] {m} {s}"
        );
    }
    let (m0, s0) = mean_std(&vels[0]);
    let (m1, s1) = mean_std(&vels[1]);
    let cov = vels[0]
        .iter()
        .zip(&vels[1])
        .map(|(a, b)| (a - m0) * (b - m1))
        .sum::<f64>()
        / (vels[0].len() - 1) as f64;
    assert!(
        (cov / (s0 * s1)).abs() < 0.1,
        "correlation {}",
        cov / (s0 * s1)
    );
}

#[test]
fn hanging_pole_stays_down_and_episode_is_1000_steps() {
    let mut env = state_env("cartpole_swingup", 1);
    env.reset(Some(1)).unwrap();
    let mut n = 0;
    loop {
        let ts = env.step(&[0.0]).unwrap();
        n += 1;
        assert_eq!(ts.discount, 1.0);
        assert!(env.qpos()[1].cos() < -0.99, "pole rose at step {n}");
        if ts.last {
            break;
        }
    }
    assert_eq!(n, 1000);
    assert!(matches!(env.step(&[0.0]), Err(EnvError::NeedsReset(_))));
}

#[test]
fn released_pole_falls() {
    let mut env = state_env("cartpole_balance", 1);
    env.reset(Some(0)).unwrap();
    env.set_state(&[0.0, 0.1], &[0.0, 0.0]).unwrap();
    let mut min_cos: f64 = 1.0;
    let mut first_down = None;
    for i in 0..300 {
        env.step(&[0.0]).unwrap();
        let c = env.qpos()[1].cos();
        min_cos = min_cos.min(c);
        if c < 0.0 && first_down.is_none() {
            first_down = Some(i);
        }
    }
    // it passes through hanging (no friction to stop it), and leaves upright within 2 s
    assert!(min_cos < -0.95, "pole never fell: min cos {min_cos}");
    assert!(
        first_down.is_some_and(|i| i < 200),
        "fell too slowly: {first_down:?}"
    );
}

#[test]
fn slider_limit_holds() {
    let mut env = state_env("cartpole_swingup", 1);
    env.reset(Some(0)).unwrap();
    let mut max_x: f64 = 0.0;
    for _ in 0..500 {
        env.step(&[1.0]).unwrap();
        max_x = max_x.max(env.qpos()[0]);
    }
    // a soft limit (solref 0.08, 1): a transient overshoot under full force, then it settles
    // where the limit force balances the motor's 10 N
    assert!(max_x > 1.8, "cart never reached the limit: {max_x}");
    assert!(max_x < 2.0, "soft limit at 1.8 broke: {max_x}");
    assert!(
        (env.qpos()[0] - 1.8).abs() < 0.05,
        "settled at {}",
        env.qpos()[0]
    );
    assert!(env.qvel()[0].abs() < 0.05);
}

#[test]
fn action_repeat_sums_rewards_and_shortens_episodes() {
    let mut one = state_env("cartpole_swingup", 1);
    let mut four = state_env("cartpole_swingup", 4);
    one.reset(Some(7)).unwrap();
    four.reset(Some(7)).unwrap();
    let mut steps = 0;
    loop {
        let a = [((steps as f32) * 0.37).sin()];
        let mut sum = 0.0;
        for _ in 0..4 {
            sum += one.step(&a).unwrap().reward;
        }
        let ts = four.step(&a).unwrap();
        steps += 1;
        assert!(
            (ts.reward - sum).abs() < 1e-9,
            "step {steps}: {} vs {sum}",
            ts.reward
        );
        if ts.last {
            break;
        }
    }
    assert_eq!(steps, 250);
    assert_eq!(four.episode_agent_steps(), 250);
}

#[test]
fn bad_actions_are_errors_and_env_stays_usable() {
    let mut env = state_env("cartpole_swingup", 1);
    assert!(matches!(env.step(&[0.0]), Err(EnvError::NeedsReset(_))));
    env.reset(Some(0)).unwrap();
    let before = env.qpos().to_vec();
    let e = env.step(&[0.0, 1.0]).unwrap_err();
    assert!(e.to_string().contains("takes 1"), "{e}");
    let e = env.step(&[f32::NAN]).unwrap_err();
    assert!(matches!(e, EnvError::ActionNotFinite(_)) && e.to_string().contains("not finite"));
    assert_eq!(
        env.qpos(),
        &before[..],
        "a rejected action must not move the physics"
    );
    assert!(env.step(&[0.5]).is_ok());
}

#[test]
fn unknown_task_lists_known_ones() {
    let e = Env::new(EnvConfig {
        task: "cartpole_swingupp".into(),
        obs: ObsMode::State,
        ..Default::default()
    })
    .err()
    .unwrap();
    let msg = e.to_string();
    for name in [
        "cartpole_swingup",
        "cartpole_balance",
        "cartpole_swingup_sparse",
        "cartpole_balance_sparse",
    ] {
        assert!(msg.contains(name), "{msg}");
    }
    assert!(
        Env::new(EnvConfig {
            action_repeat: 0,
            obs: ObsMode::State,
            ..Default::default()
        })
        .is_err()
    );
}

#[test]
fn same_seed_same_rewards() {
    let run = || {
        let mut env = state_env("cartpole_swingup", 2);
        env.reset(Some(42)).unwrap();
        (0..100)
            .map(|i| env.step(&[(i as f32 * 0.1).cos()]).unwrap().reward)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

// ---- pixels -----------------------------------------------------------------------------

fn frame(obs: &Obs, k: usize, size: usize) -> &[u8] {
    let n = 3 * size * size;
    &obs.pixels().unwrap()[k * n..(k + 1) * n]
}

#[test]
fn pixels_show_the_cart_and_change_when_it_moves() {
    let s = 64;
    let mut env = pixel_env(GlChoice::Auto, s);
    assert_eq!(
        env.observation_spec(),
        ObsSpec::Pixels {
            channels: 9,
            height: 64,
            width: 64
        }
    );
    let ts = env.reset(Some(0)).unwrap();
    let f = frame(&ts.observation, 2, s).to_vec();
    let (r, g, b) = (&f[..s * s], &f[s * s..2 * s * s], &f[2 * s * s..]);
    // not blank: a real spread of values
    let mean = f.iter().map(|&v| v as f64).sum::<f64>() / f.len() as f64;
    let var = f.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / f.len() as f64;
    assert!(var.sqrt() > 20.0, "image looks blank (std {})", var.sqrt());
    // the cart's orange-brown (0.7, 0.5, 0.3) near the centre: red > green > blue clearly
    let is_cart = |i: usize| r[i] as i32 > g[i] as i32 + 20 && g[i] as i32 > b[i] as i32 + 20;
    let centre: usize = (s / 2 - 6..s / 2 + 6)
        .flat_map(|y| (s / 2 - 8..s / 2 + 8).map(move |x| y * s + x))
        .filter(|&i| is_cart(i))
        .count();
    assert!(
        centre > 20,
        "cart colour not near the centre ({centre} pixels)"
    );
    // move the cart to the right: the cart pixels move right
    env.set_state(&[1.0, std::f64::consts::PI], &[0.0, 0.0])
        .unwrap();
    let ts2 = env.step(&[0.0]).unwrap();
    let f2 = frame(&ts2.observation, 2, s);
    assert_ne!(f2, &f[..]);
    let cart_cols = |img: &[u8]| {
        let (r, g, b) = (&img[..s * s], &img[s * s..2 * s * s], &img[2 * s * s..]);
        let cols: Vec<usize> = (0..s * s)
            .filter(|&i| r[i] as i32 > g[i] as i32 + 20 && g[i] as i32 > b[i] as i32 + 20)
            .map(|i| i % s)
            .collect();
        cols.iter().sum::<usize>() as f64 / cols.len().max(1) as f64
    };
    assert!(
        cart_cols(f2) > cart_cols(&f) + 5.0,
        "{} vs {}",
        cart_cols(f2),
        cart_cols(&f)
    );
}

#[test]
fn frame_stack_order_and_reset_fill() {
    let s = 32;
    let mut env = pixel_env(GlChoice::Auto, s);
    let ts0 = env.reset(Some(5)).unwrap();
    assert_eq!(frame(&ts0.observation, 0, s), frame(&ts0.observation, 1, s));
    assert_eq!(frame(&ts0.observation, 1, s), frame(&ts0.observation, 2, s));
    let ts1 = env.step(&[1.0]).unwrap();
    let ts2 = env.step(&[1.0]).unwrap();
    // oldest first: the newest frame of each step moves one slot towards the front
    assert_eq!(frame(&ts2.observation, 1, s), frame(&ts1.observation, 2, s));
    assert_eq!(frame(&ts2.observation, 0, s), frame(&ts1.observation, 1, s));
    assert_eq!(frame(&ts1.observation, 0, s), frame(&ts0.observation, 2, s));
    assert_ne!(frame(&ts2.observation, 2, s), frame(&ts2.observation, 1, s));
    assert_eq!(env.latest_frame(), frame(&ts2.observation, 2, s));
}

#[test]
fn render_every_repeat_stacks_one_frame_per_repeat() {
    let s = 32;
    let cfg = EnvConfig {
        image_size: s,
        action_repeat: 4,
        frame_stack: 4,
        render_every_repeat: true,
        look: RenderLook::Cheap,
        ..Default::default()
    };
    assert!(
        Env::new(EnvConfig {
            frame_stack: 3,
            ..cfg.clone()
        })
        .is_err()
    );
    let mut env = Env::new(EnvConfig {
        action_repeat: 5,
        frame_stack: 5,
        ..cfg.clone()
    })
    .unwrap();
    let mut one = Env::new(EnvConfig {
        action_repeat: 1,
        frame_stack: 1,
        render_every_repeat: false,
        ..cfg
    })
    .unwrap();
    env.reset(Some(9)).unwrap();
    one.reset(Some(9)).unwrap();
    let ts = env.step(&[1.0]).unwrap();
    for k in 0..5 {
        let single = one.step(&[1.0]).unwrap();
        assert_eq!(
            frame(&ts.observation, k, s),
            frame(&single.observation, 0, s),
            "repeat {k}"
        );
    }
}

#[test]
fn same_seed_same_pixels() {
    let run = || {
        let mut env = pixel_env(GlChoice::Auto, 32);
        env.reset(Some(11)).unwrap();
        let mut all = vec![];
        for i in 0..20 {
            all.extend(
                env.step(&[(i as f32).sin()])
                    .unwrap()
                    .observation
                    .pixels()
                    .unwrap()
                    .to_vec(),
            );
        }
        all
    };
    assert_eq!(run(), run());
}

#[test]
fn egl_and_osmesa_agree() {
    let s = 64;
    let mut a = pixel_env(GlChoice::Egl, s);
    let mut b = pixel_env(GlChoice::Osmesa, s);
    assert_eq!(a.backend().unwrap().name(), "egl");
    assert_eq!(b.backend().unwrap().name(), "osmesa");
    a.reset(Some(2)).unwrap();
    b.reset(Some(2)).unwrap();
    for i in 0..10 {
        let act = [((i as f32) * 0.7).sin()];
        let fa = a.step(&act).unwrap().observation;
        let fb = b.step(&act).unwrap().observation;
        let (pa, pb) = (fa.pixels().unwrap(), fb.pixels().unwrap());
        let mean_diff = pa
            .iter()
            .zip(pb)
            .map(|(x, y)| (*x as i32 - *y as i32).abs())
            .sum::<i32>() as f64
            / pa.len() as f64;
        assert!(mean_diff < 2.0, "step {i}: mean abs difference {mean_diff}");
    }
}

/// The GL libraries a running training process has mapped.
fn gl_libraries_of_a_training_run(obs: &str) -> Vec<String> {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_ddpg-pixels"))
        .args([
            "train",
            "cartpole_swingup",
            "--obs",
            obs,
            "--steps",
            "1000000",
            "--quiet",
        ])
        .args([
            "--set",
            "threads=1",
            // No update before the first episode ends: the libraries are mapped by then, and
            // a full-size pixel update would only cost time.
            "--set",
            "agent.warmup_steps=2000",
            "--out",
        ])
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Once it has finished an episode it has built everything it trains with.
    let t0 = std::time::Instant::now();
    while !std::fs::read_to_string(dir.join("metrics.csv")).is_ok_and(|c| c.lines().count() >= 2) {
        assert!(t0.elapsed().as_secs() < 600, "no progress");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let maps = std::fs::read_to_string(format!("/proc/{}/maps", child.id())).unwrap();
    let _ = child.kill();
    let _ = child.wait();
    let mut libs: Vec<String> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| {
            ["libEGL", "libOSMesa", "libGLX", "libGL."]
                .iter()
                .any(|n| p.contains(n))
        })
        .map(str::to_string)
        .collect();
    libs.sort();
    libs.dedup();
    libs
}

/// A state run never loads a GL library; a pixel run does (so the check can see one).
#[test]
fn state_runs_never_touch_gl() {
    let env = Env::new(EnvConfig {
        obs: ObsMode::State,
        gl: GlChoice::Osmesa,
        ..Default::default()
    })
    .unwrap();
    assert!(env.backend().is_none());
    let state = gl_libraries_of_a_training_run("state");
    assert!(state.is_empty(), "a state run mapped {state:?}");
    let pixels = gl_libraries_of_a_training_run("pixels");
    assert!(!pixels.is_empty(), "a pixel run mapped no GL library");
}

#[test]
fn action_repeat_that_does_not_divide_the_episode() {
    // The DDPG paper's repeat 3: 333 steps of 3 and a last step of 1, 1000 physics steps.
    let mut env = state_env("cartpole_swingup", 3);
    let mut one = state_env("cartpole_swingup", 1);
    env.reset(Some(4)).unwrap();
    one.reset(Some(4)).unwrap();
    let mut n = 0;
    loop {
        let ts = env.step(&[0.3]).unwrap();
        n += 1;
        let k = if n == 334 { 1 } else { 3 };
        let sum: f64 = (0..k).map(|_| one.step(&[0.3]).unwrap().reward).sum();
        assert!((ts.reward - sum).abs() < 1e-9);
        if ts.last {
            break;
        }
    }
    assert_eq!(
        (n, env.env_steps(), env.episode_agent_steps()),
        (334, 1000, 334)
    );
}

/// After a step the observation and the reward read the kinematics of the state the step
/// ended in (dm_control's step ends with `mj_step1`), not those of the integrator's last
/// Runge-Kutta stage: at 30 rad/s the two differ by about 1e-2 in cos/sin.
#[test]
fn step_observation_and_reward_read_the_new_state() {
    let mut env = state_env("cartpole_swingup", 1);
    env.reset(Some(1)).unwrap();
    env.set_state(&[0.2, 0.4], &[1.0, 30.0]).unwrap();
    for k in 0..20 {
        let u: f32 = if k % 2 == 0 { 0.7 } else { -0.4 };
        let ts = env.step(&[u]).unwrap();
        let (q, v) = (env.qpos().to_vec(), env.qvel().to_vec());
        let (c, s) = Cartpole::pole_cos_sin(env.physics());
        assert!(
            (c - q[1].cos()).abs() < 1e-9,
            "step {k}: cos {c} vs {}",
            q[1].cos()
        );
        assert!(
            (s - q[1].sin()).abs() < 1e-9,
            "step {k}: sin {s} vs {}",
            q[1].sin()
        );
        let obs = ts.observation.state().unwrap();
        let want = [q[0], q[1].cos(), q[1].sin(), v[0], v[1]].map(|x| x as f32);
        for (i, (o, w)) in obs.iter().zip(want).enumerate() {
            assert!(
                (o - w).abs() <= 1e-6 * w.abs().max(1.0),
                "step {k}, obs {i}: {o} vs {w}"
            );
        }
        let r = Cartpole::dense_reward(q[0], q[1].cos(), u as f64, v[1]);
        assert!(
            (ts.reward - r).abs() < 1e-12,
            "step {k}: reward {} vs {r}",
            ts.reward
        );
    }
}

/// The frame rendered after a step shows the state the step ended in: it equals a frame
/// rendered after setting that state directly.
#[test]
fn step_frame_shows_the_new_state() {
    let mut env = pixel_env(GlChoice::Auto, 64);
    env.reset(Some(1)).unwrap();
    env.set_state(&[0.0, 0.4], &[2.0, 40.0]).unwrap();
    for k in 0..10 {
        env.step(&[1.0]).unwrap();
        let after_step = env.latest_frame().to_vec();
        let (q, v) = (env.qpos().to_vec(), env.qvel().to_vec());
        env.set_state(&q, &v).unwrap();
        let direct = env.render_current().unwrap();
        assert!(
            after_step == direct,
            "step {k}: the frame differs from its end state's"
        );
    }
}

fn pendulum(obs: ObsMode) -> Env {
    Env::new(EnvConfig {
        task: "pendulum_swingup".into(),
        obs,
        action_repeat: 1,
        look: RenderLook::Cheap,
        image_size: 64,
        ..Default::default()
    })
    .unwrap()
}

/// The Control Suite's own pendulum model, loaded from its file: the spec's facts.
#[test]
fn pendulum_model_is_the_suites() {
    let env = pendulum(ObsMode::State);
    let m = env.physics().model();
    let opt = &m.ffi().opt;
    assert_eq!(opt.timestep, 0.02);
    assert_eq!(opt.integrator, 0, "Euler");
    assert_eq!(m.ffi().nu, 1);
    assert_eq!(m.ffi().nq, 1);
    assert_eq!(env.action_spec().low, vec![-1.0]);
    assert_eq!(env.action_spec().high, vec![1.0]);
    // All the mass (1 kg) in the bob, 0.5 m from the hinge.
    let mass: f64 = m.body_mass().iter().sum();
    assert!((mass - 1.0).abs() < 1e-12, "total mass {mass}");
    assert_eq!(env.episode_agent_steps(), 1000);
    assert_eq!(env.observation_spec(), ObsSpec::State { dim: 3 });
}

#[test]
fn pendulum_reward_and_observation_by_hand() {
    use ddpg_pixels::env::pendulum::{COS_UPRIGHT, Pendulum};
    assert!((COS_UPRIGHT - 8f64.to_radians().cos()).abs() < 1e-15);
    assert_eq!(Pendulum::reward_of(1.0), 1.0);
    assert_eq!(Pendulum::reward_of(COS_UPRIGHT), 1.0);
    assert_eq!(Pendulum::reward_of(COS_UPRIGHT - 1e-9), 0.0);
    let mut env = pendulum(ObsMode::State);
    env.reset(Some(0)).unwrap();
    for (angle, want) in [
        (0.0, 1.0),
        (7.9f64.to_radians(), 1.0),
        (8.1f64.to_radians(), 0.0),
    ] {
        env.set_state(&[angle], &[0.0]).unwrap();
        assert_eq!(env.current_reward(), want, "angle {angle}");
    }
    // After a step (Euler: mj_step2 then mj_step1), the observation and the reward read the
    // new angle: [cos, sin, velocity].
    env.set_state(&[0.05], &[9.0]).unwrap();
    for k in 0..30 {
        let ts = env.step(&[0.5]).unwrap();
        let (q, v) = (env.qpos()[0], env.qvel()[0]);
        let (c, s) = Pendulum::pole_cos_sin(env.physics());
        assert!(
            (c - q.cos()).abs() < 1e-9 && (s - q.sin()).abs() < 1e-9,
            "step {k}"
        );
        let obs = ts.observation.state().unwrap();
        assert_eq!(
            obs,
            &[q.cos() as f32, q.sin() as f32, v as f32][..],
            "step {k}"
        );
        assert_eq!(ts.reward, Pendulum::reward_of(q.cos()), "step {k}");
    }
}

/// Resets: the angle uniform in [-pi, pi), at rest.
#[test]
fn pendulum_reset_distribution() {
    let mut env = pendulum(ObsMode::State);
    let mut angles = Vec::new();
    for s in 0..400 {
        env.reset(Some(s)).unwrap();
        assert_eq!(env.qvel(), &[0.0]);
        angles.push(env.qpos()[0]);
    }
    let pi = std::f64::consts::PI;
    assert!(angles.iter().all(|a| (-pi..pi).contains(a)));
    let (m, sd) = mean_std(&angles);
    assert!(m.abs() < 0.3, "mean {m}");
    assert!((sd - pi / 3f64.sqrt()).abs() < 0.15, "std {sd}");
    assert!(angles.iter().filter(|a| a.abs() > pi / 2.0).count() > 150);
}

/// The weak motor cannot hold the pole horizontal: released there at rest, with full torque
/// against the fall, it still falls; but the motor acts, in the direction of its sign: after
/// one second from the same state, full torque against the fall leaves the pole highest, no
/// torque lower, full torque with the fall lowest.
#[test]
fn pendulum_motor_is_weaker_than_gravity() {
    let mut env = pendulum(ObsMode::State);
    env.reset(Some(0)).unwrap();
    let half_pi = std::f64::consts::FRAC_PI_2;
    let angle_after = |env: &mut Env, action: f32| {
        env.set_state(&[half_pi], &[0.0]).unwrap();
        for _ in 0..50 {
            env.step(&[action]).unwrap();
        }
        env.qpos()[0]
    };
    let against = angle_after(&mut env, -1.0);
    let none = angle_after(&mut env, 0.0);
    let with = angle_after(&mut env, 1.0);
    assert!(
        against > half_pi + 0.5,
        "angle {against}: the motor held the pole"
    );
    assert!(
        against < none - 0.05 && none < with - 0.05,
        "angles after 1 s: {against} (against the fall), {none} (no torque), {with} (with it)"
    );
}

#[test]
fn pendulum_pixels_show_the_pole() {
    let mut env = pendulum(ObsMode::Pixels);
    env.reset(Some(0)).unwrap();
    env.set_state(&[0.0], &[0.0]).unwrap();
    let up = env.render_current().unwrap();
    env.set_state(&[std::f64::consts::PI], &[0.0]).unwrap();
    let down = env.render_current().unwrap();
    assert_eq!(up.len(), 3 * 64 * 64);
    let differ = up.iter().zip(&down).filter(|(a, b)| a != b).count();
    assert!(
        differ > 50,
        "only {differ} bytes differ between pole up and down"
    );
    let ts = env.step(&[0.0]).unwrap();
    assert_eq!(ts.observation.pixels().unwrap().len(), 9 * 64 * 64);
}

/// The layout conversions move each channel value to its place and back.
#[test]
fn hwc_and_chw_conversions_are_inverse() {
    use ddpg_pixels::env::{chw_to_hwc, hwc_to_chw};
    let (h, w) = (2, 3);
    // pixel (y, x) has channels (10y + x, 100 + 10y + x, 200 + 10y + x)
    let hwc: Vec<u8> = (0..h * w)
        .flat_map(|i| {
            let v = (10 * (i / w) + i % w) as u8;
            [v, 100 + v, 200 + v]
        })
        .collect();
    let chw = hwc_to_chw(&hwc, h, w);
    assert_eq!(&chw[..6], &[0, 1, 2, 10, 11, 12]);
    assert_eq!(&chw[6..12], &[100, 101, 102, 110, 111, 112]);
    assert_eq!(chw[2 * 6 + 5], 212);
    assert_eq!(chw_to_hwc(&chw, h, w), hwc);
}

#[test]
fn obs_mode_prints_as_typed() {
    for (mode, name) in [(ObsMode::Pixels, "pixels"), (ObsMode::State, "state")] {
        assert_eq!(mode.to_string(), name);
        assert_eq!(name.parse::<ObsMode>().unwrap(), mode);
    }
}
