//! The Control Suite's `reacher_easy` and `ball_in_cup_catch` on the suite's own model files:
//! model facts, state observations, rewards by hand, reset distributions, episode length, the
//! physics steps per control step, and pixels.

use std::f64::consts::PI;

use ddpg_pixels::env::ball_in_cup::BallInCup;
use ddpg_pixels::env::reacher::{BIG_TARGET, Reacher, SMALL_TARGET};
use ddpg_pixels::env::{Env, EnvConfig, ObsMode, ObsSpec, Task, load_model};
use ddpg_pixels::render::{GlChoice, Physics, RenderLook};
use mujoco_rs::mujoco_c::mjtDisableBit;
use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
use rand::SeedableRng;
use rand::rngs::StdRng;

// ---- helpers ----------------------------------------------------------------------------

fn make(task: &str, obs: ObsMode, repeat: usize) -> Env {
    Env::new(EnvConfig {
        task: task.into(),
        obs,
        action_repeat: repeat,
        image_size: 64,
        look: RenderLook::Cheap,
        gl: GlChoice::Auto,
        ..Default::default()
    })
    .unwrap()
}

fn id(m: &MjModel, kind: MjtObjBase, name: &str) -> usize {
    m.name_to_id(kind, name)
        .unwrap_or_else(|| panic!("no {kind:?} named '{name}'"))
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, v.sqrt())
}

/// Simulated time of the physics (s).
fn time(env: &Env) -> f64 {
    env.physics().ffi().time
}

/// Number of bytes that differ between two frames.
fn differing(a: &[u8], b: &[u8]) -> usize {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).filter(|(x, y)| x != y).count()
}

/// Standard deviation of a frame's bytes (a blank frame has next to none).
fn spread(img: &[u8]) -> f64 {
    let xs: Vec<f64> = img.iter().map(|&v| v as f64).collect();
    mean_std(&xs).1
}

fn assert_close(got: &[f32], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let w = *w as f32;
        assert!(
            (g - w).abs() <= 1e-6 * w.abs().max(1.0),
            "{what}, entry {i}: {g} vs {w}"
        );
    }
}

/// Runs agent steps with a fixed action until the episode's last one; returns their number.
fn steps_to_episode_end(env: &mut Env, action: &[f32]) -> usize {
    let mut n = 0;
    loop {
        let ts = env.step(action).unwrap();
        n += 1;
        if ts.last || n > 5000 {
            return n;
        }
    }
}

// ---- reacher ----------------------------------------------------------------------------

/// Length of each arm link, shoulder to wrist and wrist to fingertip centre (m).
const LINK: f64 = 0.12;

/// The fingertip centre's (x, y) for joint angles, by hand: two links of 0.12 m turning about
/// the vertical axis, the wrist angle relative to the upper arm.
fn finger_xy(q: &[f64]) -> [f64; 2] {
    let (a, b) = (q[0], q[0] + q[1]);
    [LINK * (a.cos() + b.cos()), LINK * (a.sin() + b.sin())]
}

/// Joint angles that put the fingertip centre on `p` (|p| <= 0.24), wrist bent positively:
/// two equal links reach 2 L cos(b / 2) along the direction a + b / 2.
fn reach(p: [f64; 2]) -> [f64; 2] {
    let rho = p[0].hypot(p[1]);
    let cos_b = (rho * rho - 2.0 * LINK * LINK) / (2.0 * LINK * LINK);
    let b = cos_b.clamp(-1.0, 1.0).acos();
    [p[1].atan2(p[0]) - b / 2.0, b]
}

/// The target's (x, y) as the model holds it (a world geom: its pos is its global position).
fn target_xy(env: &Env) -> [f64; 2] {
    let m = env.physics().model();
    let p = m.geom_pos()[id(m, MjtObjBase::mjOBJ_GEOM, "target")];
    [p[0], p[1]]
}

/// The suite's reacher model: the spec's facts.
#[test]
fn reacher_model_is_the_suites() {
    let env = make("reacher_easy", ObsMode::State, 1);
    let m = env.physics().model();
    let opt = &m.ffi().opt;
    assert_eq!(opt.timestep, 0.02);
    assert_eq!(opt.integrator, 0, "Euler");
    assert_ne!(
        opt.disableflags & mjtDisableBit::mjDSBL_CONTACT as i32,
        0,
        "contacts are disabled"
    );
    assert_eq!((m.ffi().nq, m.ffi().nv, m.ffi().nu), (2, 2, 2));
    assert_eq!(env.action_spec().low, vec![-1.0; 2]);
    assert_eq!(env.action_spec().high, vec![1.0; 2]);
    let (shoulder, wrist) = (
        id(m, MjtObjBase::mjOBJ_JOINT, "shoulder"),
        id(m, MjtObjBase::mjOBJ_JOINT, "wrist"),
    );
    // Actuators in action order: shoulder, then wrist; gear 0.05.
    assert_eq!(m.actuator_trnid()[0][0] as usize, shoulder);
    assert_eq!(m.actuator_trnid()[1][0] as usize, wrist);
    assert_eq!(m.actuator_gear()[0][0], 0.05);
    assert_eq!(m.actuator_gear()[1][0], 0.05);
    // Both hinges about z, damping 0.01; the shoulder free, the wrist within +-160 degrees.
    assert_eq!(m.jnt_axis()[shoulder], [0.0, 0.0, 1.0]);
    assert_eq!(m.jnt_axis()[wrist], [0.0, 0.0, 1.0]);
    assert_eq!(m.dof_damping(), &[0.01, 0.01]);
    assert!(!m.jnt_limited()[shoulder]);
    assert!(m.jnt_limited()[wrist]);
    let range = m.jnt_range()[wrist];
    assert!((range[0] + 160f64.to_radians()).abs() < 1e-12, "{range:?}");
    assert!((range[1] - 160f64.to_radians()).abs() < 1e-12, "{range:?}");
    // Geoms: capsule links and fingertip of radius 0.01, target 0.05 in the file.
    let geom = |name| m.geom_size()[id(m, MjtObjBase::mjOBJ_GEOM, name)][0];
    assert_eq!(geom("arm"), 0.01);
    assert_eq!(geom("hand"), 0.01);
    assert_eq!(geom("finger"), 0.01);
    assert_eq!(geom("target"), 0.05);
    // Masses at density 1000.
    for (body, mass) in [("arm", 0.0419), ("hand", 0.0356), ("finger", 0.0042)] {
        let got = m.body_mass()[id(m, MjtObjBase::mjOBJ_BODY, body)];
        assert!((got - mass).abs() < 1e-4, "{body}: {got}");
    }
    // Camera 0 is "fixed", 0.75 m above the arena; the agent's camera.
    assert_eq!(m.name_to_id(MjtObjBase::mjOBJ_CAMERA, "fixed"), Some(0));
    assert_eq!(m.name_to_id(MjtObjBase::mjOBJ_CAMERA, "hand"), Some(1));
    assert_eq!(m.cam_pos()[0], [0.0, 0.0, 0.75]);
    assert_eq!(m.cam_fovy()[0], 45.0);
    let task = env.task();
    assert_eq!(task.name(), "reacher_easy");
    assert_eq!(task.camera(), "fixed");
    assert_eq!(task.sub_steps(), 1);
    assert_eq!(task.default_action_repeat(true), 4);
    assert_eq!(env.observation_spec(), ObsSpec::State { dim: 6 });
    assert_eq!(env.episode_agent_steps(), 1000);
}

#[test]
fn reacher_reward_by_hand() {
    // 1 while the spheres touch (inclusive bound: target radius + finger radius), else 0.
    assert_eq!(Reacher::reward_of(0.0, BIG_TARGET, 0.01), 1.0);
    assert_eq!(Reacher::reward_of(0.05, BIG_TARGET, 0.01), 1.0);
    assert_eq!(Reacher::reward_of(BIG_TARGET + 0.01, BIG_TARGET, 0.01), 1.0);
    assert_eq!(Reacher::reward_of(0.0601, BIG_TARGET, 0.01), 0.0);
    assert_eq!(Reacher::reward_of(0.3, BIG_TARGET, 0.01), 0.0);
    assert_eq!(Reacher::reward_of(0.024, SMALL_TARGET, 0.01), 1.0);
    assert_eq!(Reacher::reward_of(0.026, SMALL_TARGET, 0.01), 0.0);

    let mut env = make("reacher_easy", ObsMode::State, 1);
    env.reset(Some(3)).unwrap();
    let t = target_xy(&env);
    let r = t[0].hypot(t[1]);
    let tangent = [-t[1] / r, t[0] / r];
    let finger = id(env.physics().model(), MjtObjBase::mjOBJ_GEOM, "finger");
    // The fingertip put beside the target, at a distance across its direction from the
    // shoulder (always reachable within the wrist's range).
    for (offset, want) in [
        (0.0, 1.0),
        (0.03, 1.0),
        (0.059, 1.0),
        (0.061, 0.0),
        (0.1, 0.0),
    ] {
        let p = [t[0] + offset * tangent[0], t[1] + offset * tangent[1]];
        let q = reach(p);
        env.set_state(&q, &[0.0, 0.0]).unwrap();
        let f = env.physics().geom_xpos()[finger];
        assert!(
            (f[0] - p[0]).abs() < 1e-9 && (f[1] - p[1]).abs() < 1e-9,
            "fingertip at {f:?}, wanted {p:?}"
        );
        assert_eq!(env.current_reward(), want, "offset {offset}");
        let [dx, dy] = Reacher::finger_to_target(env.physics());
        assert!((dx.hypot(dy) - offset).abs() < 1e-9);
    }
    // Anywhere: the reward is the indicator of the planar distance, by hand.
    let mut hits = 0;
    for i in 0..40 {
        let q = [-PI + 0.157 * i as f64, 2.5 * (0.31 * i as f64).sin()];
        env.set_state(&q, &[0.0, 0.0]).unwrap();
        let f = finger_xy(&q);
        let d = (t[0] - f[0]).hypot(t[1] - f[1]);
        let want = if d <= 0.06 { 1.0 } else { 0.0 };
        hits += want as usize;
        assert_eq!(env.current_reward(), want, "qpos {q:?}, distance {d}");
    }
    assert!(hits < 40, "every pose is rewarded");
}

/// After each step the observation is [shoulder, wrist, target - finger (x, y), velocities] of
/// the new state, the shoulder not wrapped, and the reward reads the same state.
#[test]
fn reacher_observation_and_reward_after_steps() {
    let mut env = make("reacher_easy", ObsMode::State, 1);
    env.reset(Some(1)).unwrap();
    let t = target_xy(&env);
    env.set_state(&[3.0, 0.5], &[20.0, -5.0]).unwrap();
    for k in 0..30 {
        let a: [f32; 2] = if k % 2 == 0 { [1.0, -1.0] } else { [-1.0, 1.0] };
        let ts = env.step(&a).unwrap();
        let (q, v) = (env.qpos().to_vec(), env.qvel().to_vec());
        let f = finger_xy(&q);
        let want = [q[0], q[1], t[0] - f[0], t[1] - f[1], v[0], v[1]];
        assert_close(ts.observation.state().unwrap(), &want, &format!("step {k}"));
        let d = (t[0] - f[0]).hypot(t[1] - f[1]);
        assert_eq!(
            ts.reward,
            Reacher::reward_of(d, BIG_TARGET, 0.01),
            "step {k}"
        );
    }
    // The shoulder spun past pi and the observation kept the unwrapped angle.
    let q0 = env.qpos()[0];
    assert!(q0 > PI + 0.5, "shoulder {q0}");
    let ts = env.step(&[0.0, 0.0]).unwrap();
    assert_eq!(ts.observation.state().unwrap()[0], env.qpos()[0] as f32);
}

/// Resets: target radius 0.05, shoulder uniform on the circle, wrist uniform over its range,
/// at rest; the target at a uniform angle and distance in [0.05, 0.20), and the first
/// observation already sees it there.
#[test]
fn reacher_reset_distribution() {
    let mut env = make("reacher_easy", ObsMode::State, 1);
    let wrist_max = 160f64.to_radians();
    let (mut shoulder, mut wrist, mut dist, mut sin, mut cos) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut quadrants = [0usize; 4];
    let mut seen = Vec::new();
    for s in 0..600 {
        let ts = env.reset(Some(s)).unwrap();
        assert_eq!(env.qvel(), &[0.0, 0.0]);
        let q = env.qpos().to_vec();
        assert!((-PI..PI).contains(&q[0]), "shoulder {}", q[0]);
        assert!(q[1].abs() <= wrist_max + 1e-12, "wrist {}", q[1]);
        let m = env.physics().model();
        let target = id(m, MjtObjBase::mjOBJ_GEOM, "target");
        assert_eq!(m.geom_size()[target][0], BIG_TARGET);
        assert_eq!(m.geom_pos()[target][2], 0.01);
        // Forward kinematics ran after the target moved: its global position follows.
        let gx = env.physics().geom_xpos()[target];
        let t = target_xy(&env);
        assert!((gx[0] - t[0]).abs() < 1e-12 && (gx[1] - t[1]).abs() < 1e-12);
        let f = finger_xy(&q);
        let want = [q[0], q[1], t[0] - f[0], t[1] - f[1], 0.0, 0.0];
        assert_close(
            ts.observation.state().unwrap(),
            &want,
            &format!("reset {s}"),
        );
        let r = t[0].hypot(t[1]);
        assert!(
            (0.05 - 1e-12..0.20 + 1e-12).contains(&r),
            "target distance {r}"
        );
        // x = r sin(phi), y = r cos(phi).
        let phi = t[0].atan2(t[1]).rem_euclid(2.0 * PI);
        quadrants[((phi / (PI / 2.0)) as usize).min(3)] += 1;
        shoulder.push(q[0]);
        wrist.push(q[1]);
        dist.push(r);
        sin.push(phi.sin());
        cos.push(phi.cos());
        seen.push(t);
    }
    let (m, sd) = mean_std(&shoulder);
    assert!(m.abs() < 0.3, "shoulder mean {m}");
    assert!((sd - PI / 3f64.sqrt()).abs() < 0.15, "shoulder std {sd}");
    let (m, sd) = mean_std(&wrist);
    assert!(m.abs() < 0.25, "wrist mean {m}");
    assert!(
        (sd - wrist_max / 3f64.sqrt()).abs() < 0.13,
        "wrist std {sd}"
    );
    let (m, sd) = mean_std(&dist);
    assert!((m - 0.125).abs() < 0.008, "target distance mean {m}");
    assert!(
        (sd - 0.15 / 12f64.sqrt()).abs() < 0.005,
        "target distance std {sd}"
    );
    let (ms, _) = mean_std(&sin);
    let (mc, _) = mean_std(&cos);
    assert!(
        ms.abs() < 0.12 && mc.abs() < 0.12,
        "angle not uniform: {ms} {mc}"
    );
    assert!(
        quadrants.iter().all(|&n| n > 100),
        "quadrants {quadrants:?}"
    );
    // Every reset moved the target.
    assert!(seen.windows(2).all(|w| w[0] != w[1]));
}

/// The task writes the target's radius (and position) into the model at every reset: a hard
/// episode's small target does not leak into the next easy one, and forward kinematics shows
/// each new target.
#[test]
fn reacher_rewrites_its_target_at_every_reset() {
    let (easy, hard) = (Reacher::easy(), Reacher::hard());
    assert_eq!((easy.name(), hard.name()), ("reacher_easy", "reacher_hard"));
    assert_eq!((easy.target_size(), hard.target_size()), (0.05, 0.015));
    let model = load_model(easy.model()).unwrap();
    let mut physics: Physics = MjData::new(Box::new(model));
    let target = id(physics.model(), MjtObjBase::mjOBJ_GEOM, "target");
    let mut rng = StdRng::seed_from_u64(9);
    let mut last: Option<[f64; 3]> = None;
    for task in [hard, easy, hard, easy] {
        physics.reset();
        task.initialize_episode(&mut physics, &mut rng);
        physics.forward();
        let m = physics.model();
        assert_eq!(
            m.geom_size()[target][0],
            task.target_size(),
            "{}",
            task.name()
        );
        let pos = m.geom_pos()[target];
        assert_eq!(pos[2], 0.01);
        let x = physics.geom_xpos()[target];
        assert!(
            (0..3).all(|i| (x[i] - pos[i]).abs() < 1e-12),
            "{x:?} vs {pos:?}"
        );
        assert_ne!(last, Some(pos));
        last = Some(pos);
    }
}

/// One env step is one physics step of 0.02 s; 1000 of them make the 20 s episode.
#[test]
fn reacher_episode_and_sub_steps() {
    let mut env = make("reacher_easy", ObsMode::State, 1);
    assert_eq!(env.episode_agent_steps(), 1000);
    env.reset(Some(0)).unwrap();
    assert_eq!(time(&env), 0.0);
    env.step(&[0.3, -0.3]).unwrap();
    assert!((time(&env) - 0.02).abs() < 1e-12, "time {}", time(&env));
    let n = 1 + steps_to_episode_end(&mut env, &[0.3, -0.3]);
    assert_eq!((n, env.env_steps()), (1000, 1000));
    assert!((time(&env) - 20.0).abs() < 1e-9, "time {}", time(&env));
    assert!(env.step(&[0.0, 0.0]).is_err());
    assert_eq!(
        make("reacher_easy", ObsMode::State, 4).episode_agent_steps(),
        250
    );
}

/// Pixels from camera "fixed": a real picture that shows the arm turn and the target move.
#[test]
fn reacher_pixels_show_arm_and_target() {
    let mut env = make("reacher_easy", ObsMode::Pixels, 1);
    assert_eq!(
        env.observation_spec(),
        ObsSpec::Pixels {
            channels: 9,
            height: 64,
            width: 64
        }
    );
    let ts = env.reset(Some(0)).unwrap();
    assert_eq!(ts.observation.pixels().unwrap().len(), 9 * 64 * 64);
    env.set_state(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
    let straight = env.render_current().unwrap();
    assert_eq!(straight.len(), 3 * 64 * 64);
    assert!(
        spread(&straight) > 10.0,
        "blank frame (std {})",
        spread(&straight)
    );
    env.set_state(&[PI, 0.0], &[0.0, 0.0]).unwrap();
    let turned = env.render_current().unwrap();
    let n = differing(&straight, &turned);
    assert!(n > 50, "only {n} bytes differ when the arm turns");
    // Same arm pose, next episode's target.
    env.reset(Some(1)).unwrap();
    env.set_state(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
    let moved = env.render_current().unwrap();
    let n = differing(&straight, &moved);
    assert!(n > 30, "only {n} bytes differ when the target moves");
    let ts = env.step(&[1.0, 1.0]).unwrap();
    assert_eq!(ts.observation.pixels().unwrap().len(), 9 * 64 * 64);
}

// ---- ball in cup ------------------------------------------------------------------------

/// The cup's five capsule segments in the cup body's x-z frame, and their radius.
const CUP_SEGMENTS: [[[f64; 2]; 2]; 5] = [
    [[-0.05, 0.0], [-0.05, -0.075]],
    [[-0.05, -0.075], [-0.025, -0.1]],
    [[-0.025, -0.1], [0.025, -0.1]],
    [[0.025, -0.1], [0.05, -0.075]],
    [[0.05, -0.075], [0.05, 0.0]],
];
const CUP_RADIUS: f64 = 0.008;
const BALL_RADIUS: f64 = 0.025;

/// Distance from point p to segment ab in the plane.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (vx, vz) = (b[0] - a[0], b[1] - a[1]);
    let t = (((p[0] - a[0]) * vx + (p[1] - a[1]) * vz) / (vx * vx + vz * vz)).clamp(0.0, 1.0);
    (p[0] - a[0] - t * vx).hypot(p[1] - a[1] - t * vz)
}

/// The suite's ball-in-cup model: the spec's facts.
#[test]
fn cup_model_is_the_suites() {
    let env = make("ball_in_cup_catch", ObsMode::State, 1);
    let m = env.physics().model();
    let opt = &m.ffi().opt;
    assert_eq!(opt.timestep, 0.002, "MuJoCo's default");
    assert_eq!(opt.integrator, 0, "Euler");
    assert_eq!(opt.gravity, [0.0, 0.0, -9.81]);
    assert_eq!(
        opt.disableflags & mjtDisableBit::mjDSBL_CONTACT as i32,
        0,
        "contacts are on"
    );
    assert_eq!((m.ffi().nq, m.ffi().nv, m.ffi().nu), (4, 4, 2));
    assert_eq!(env.action_spec().low, vec![-1.0; 2]);
    assert_eq!(env.action_spec().high, vec![1.0; 2]);
    // Joints in qpos order, their axes, springs and dampers.
    let axes = [
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let springs = [20.0, 20.0, 0.0, 0.0];
    let dampers = [3.0, 3.0, 0.0, 0.0];
    for (i, name) in ["cup_x", "cup_z", "ball_x", "ball_z"]
        .into_iter()
        .enumerate()
    {
        let j = id(m, MjtObjBase::mjOBJ_JOINT, name);
        assert_eq!(m.jnt_qposadr()[j] as usize, i, "{name}");
        assert_eq!(m.jnt_axis()[j], axes[i], "{name}");
        assert_eq!(m.jnt_stiffness()[j], springs[i], "{name}");
        assert_eq!(
            m.dof_damping()[m.jnt_dofadr()[j] as usize],
            dampers[i],
            "{name}"
        );
    }
    // Actuators in action order: x on cup_x, z on cup_z; gear 5.
    assert_eq!(
        m.actuator_trnid()[0][0] as usize,
        id(m, MjtObjBase::mjOBJ_JOINT, "cup_x")
    );
    assert_eq!(
        m.actuator_trnid()[1][0] as usize,
        id(m, MjtObjBase::mjOBJ_JOINT, "cup_z")
    );
    assert_eq!(m.actuator_gear()[0][0], 5.0);
    assert_eq!(m.actuator_gear()[1][0], 5.0);
    // Ball, target box (invisible group 4), string anchor, string.
    assert_eq!(
        m.geom_size()[id(m, MjtObjBase::mjOBJ_GEOM, "ball")][0],
        BALL_RADIUS
    );
    let target = id(m, MjtObjBase::mjOBJ_SITE, "target");
    assert_eq!(m.site_size()[target], [0.05, 0.006, 0.05]);
    assert_eq!(m.site_pos()[target], [0.0, 0.0, -0.05]);
    assert_eq!(m.site_group()[target], 4);
    assert_eq!(
        m.site_pos()[id(m, MjtObjBase::mjOBJ_SITE, "cup")],
        [0.0, 0.0, -0.108]
    );
    assert_eq!(m.ffi().ntendon, 1);
    assert!(m.tendon_limited()[0]);
    assert_eq!(m.tendon_range()[0], [0.0, 0.3]);
    assert_eq!(m.tendon_width()[0], 0.003);
    for (body, mass) in [("cup", 0.0652), ("ball", 0.0654)] {
        let got = m.body_mass()[id(m, MjtObjBase::mjOBJ_BODY, body)];
        assert!((got - mass).abs() < 1e-4, "{body}: {got}");
    }
    assert_eq!(m.name_to_id(MjtObjBase::mjOBJ_CAMERA, "cam0"), Some(0));
    assert_eq!(m.name_to_id(MjtObjBase::mjOBJ_CAMERA, "cam1"), Some(1));
    let task = env.task();
    assert_eq!(task.name(), "ball_in_cup_catch");
    assert_eq!(task.camera(), "cam0");
    assert_eq!(task.sub_steps(), 10);
    assert_eq!(task.default_action_repeat(true), 4);
    assert_eq!(env.observation_spec(), ObsSpec::State { dim: 8 });
    assert_eq!(env.episode_agent_steps(), 1000);
}

#[test]
fn cup_reward_by_hand() {
    let (half, r) = ([0.05, 0.05], BALL_RADIUS);
    assert_eq!(BallInCup::in_target([0.0, 0.0], half, r), 1.0);
    assert_eq!(BallInCup::in_target([0.0249, -0.0249], half, r), 1.0);
    // Strict bounds: a ball touching the box's side from inside is out.
    assert_eq!(BallInCup::in_target([0.025, 0.0], half, r), 0.0);
    assert_eq!(BallInCup::in_target([0.0, -0.025], half, r), 0.0);
    assert_eq!(BallInCup::in_target([0.03, 0.01], half, r), 0.0);
    assert_eq!(BallInCup::in_target([0.01, 0.3], half, r), 0.0);

    // Cup moved to (0.1, -0.05): the target box centre is at world (0.1, 0.5); the ball is
    // placed at world (0.1 + dx, 0.5 + dz), i.e. joint offsets (0.1 + dx, 0.3 + dz).
    let mut env = make("ball_in_cup_catch", ObsMode::State, 1);
    env.reset(Some(0)).unwrap();
    for (dx, dz, want) in [
        (0.0, 0.0, 1.0),
        (0.024, -0.024, 1.0),
        (-0.024, 0.02, 1.0),
        (0.026, 0.0, 0.0),
        (0.0, 0.026, 0.0),
        (0.0, -0.026, 0.0),
        (-0.2, 0.1, 0.0),
    ] {
        env.set_state(&[0.1, -0.05, 0.1 + dx, 0.3 + dz], &[0.0; 4])
            .unwrap();
        let d = BallInCup::ball_to_target(env.physics());
        assert!(
            (d[0] + dx).abs() < 1e-12 && (d[1] + dz).abs() < 1e-12,
            "ball_to_target {d:?} for offset ({dx}, {dz})"
        );
        assert_eq!(env.current_reward(), want, "offset ({dx}, {dz})");
    }
}

/// After each step (10 physics steps) the observation is qpos then qvel of the new state, and
/// the reward reads the same state's world positions.
#[test]
fn cup_observation_and_reward_after_steps() {
    let mut env = make("ball_in_cup_catch", ObsMode::State, 1);
    env.reset(Some(2)).unwrap();
    for k in 0..25 {
        let a: [f32; 2] = [
            if k % 3 == 0 { 1.0 } else { -0.5 },
            if k % 2 == 0 { 0.8 } else { -0.8 },
        ];
        let ts = env.step(&a).unwrap();
        let (q, v) = (env.qpos().to_vec(), env.qvel().to_vec());
        let want: Vec<f32> = q.iter().chain(&v).map(|&x| x as f32).collect();
        assert_eq!(ts.observation.state().unwrap(), &want[..], "step {k}");
        // Target site (cup_x, 0.6 + cup_z - 0.05) minus ball (ball_x, 0.2 + ball_z).
        let d = [q[0] - q[2], 0.55 + q[1] - (0.2 + q[3])];
        let got = BallInCup::ball_to_target(env.physics());
        assert!(
            (got[0] - d[0]).abs() < 1e-12 && (got[1] - d[1]).abs() < 1e-12,
            "step {k}: {got:?} vs {d:?}"
        );
        assert_eq!(
            ts.reward,
            BallInCup::in_target(d, [0.05, 0.05], BALL_RADIUS),
            "step {k}"
        );
    }
}

/// Resets: the cup at its origin, all at rest, the ball uniform over x in [-0.2, 0.2) and z in
/// [0.2, 0.5), redrawn while it touches the cup: no start overlaps a cup wall, and the string
/// is slack.
#[test]
fn cup_reset_distribution() {
    let mut env = make("ball_in_cup_catch", ObsMode::State, 1);
    let (mut xs, mut zs) = (vec![], vec![]);
    for s in 0..500 {
        env.reset(Some(s)).unwrap();
        let p = env.physics();
        assert_eq!(p.ffi().ncon, 0, "reset {s} starts in contact");
        let q = env.qpos().to_vec();
        assert_eq!(&q[..2], &[0.0, 0.0]);
        assert_eq!(env.qvel(), &[0.0; 4]);
        assert!((-0.2..0.2).contains(&q[2]), "ball_x {}", q[2]);
        assert!((0.2..0.5).contains(&q[3]), "ball_z {}", q[3]);
        // The ball's centre, in the cup's frame (cup body at world (0, 0.6)), keeps a ball
        // radius plus a capsule radius from every wall segment.
        let m = p.model();
        let cup = p.xpos()[id(m, MjtObjBase::mjOBJ_BODY, "cup")];
        let ball = p.xpos()[id(m, MjtObjBase::mjOBJ_BODY, "ball")];
        assert_eq!((cup[0], cup[2]), (0.0, 0.6));
        assert!((ball[2] - (0.2 + q[3])).abs() < 1e-12);
        let rel = [ball[0] - cup[0], ball[2] - cup[2]];
        let gap = CUP_SEGMENTS
            .iter()
            .map(|[a, b]| segment_distance(rel, *a, *b))
            .fold(f64::INFINITY, f64::min);
        assert!(
            gap >= BALL_RADIUS + CUP_RADIUS - 1e-9,
            "reset {s}: ball at {rel:?}, {gap} from the cup"
        );
        // The string (ball site to cup site) starts within its 0.3 m.
        let sb = p.site_xpos()[id(m, MjtObjBase::mjOBJ_SITE, "ball")];
        let sc = p.site_xpos()[id(m, MjtObjBase::mjOBJ_SITE, "cup")];
        let len = (0..3).map(|i| (sb[i] - sc[i]).powi(2)).sum::<f64>().sqrt();
        assert!(len <= 0.289, "reset {s}: string length {len}");
        xs.push(q[2]);
        zs.push(q[3]);
    }
    // Moments of the uniform draws after rejecting the ~18% that touch the cup (which sit
    // near x = 0, so the x spread grows a little above 0.4 / sqrt 12 = 0.115).
    let (m, sd) = mean_std(&xs);
    assert!(m.abs() < 0.02, "ball_x mean {m}");
    assert!((sd - 0.125).abs() < 0.015, "ball_x std {sd}");
    let (m, sd) = mean_std(&zs);
    assert!((m - 0.35).abs() < 0.015, "ball_z mean {m}");
    assert!((sd - 0.093).abs() < 0.012, "ball_z std {sd}");
    assert!(xs.iter().any(|&x| x < -0.18) && xs.iter().any(|&x| x > 0.18));
    // Same seed, same start.
    env.reset(Some(7)).unwrap();
    let a = env.qpos().to_vec();
    env.reset(Some(7)).unwrap();
    assert_eq!(env.qpos(), &a[..]);
}

/// One env step is 10 physics steps of 0.002 s; 1000 env steps make the 20 s episode.
#[test]
fn cup_episode_and_sub_steps() {
    let mut env = make("ball_in_cup_catch", ObsMode::State, 1);
    assert_eq!(env.episode_agent_steps(), 1000);
    env.reset(Some(0)).unwrap();
    assert_eq!(time(&env), 0.0);
    env.step(&[0.0, 0.0]).unwrap();
    let dt = env.physics().model().ffi().opt.timestep;
    assert!(
        (time(&env) - 10.0 * dt).abs() < 1e-12,
        "time {}",
        time(&env)
    );
    assert!((time(&env) - 0.02).abs() < 1e-12);
    let n = 1 + steps_to_episode_end(&mut env, &[0.2, -0.2]);
    assert_eq!((n, env.env_steps()), (1000, 1000));
    assert!((time(&env) - 20.0).abs() < 1e-9, "time {}", time(&env));
    assert!(env.step(&[0.0, 0.0]).is_err());
    assert_eq!(
        make("ball_in_cup_catch", ObsMode::State, 4).episode_agent_steps(),
        250
    );
}

/// The cup's springs carry the cup and the ball: m g / k = (0.0652 + 0.0654) 9.81 / 20 =
/// 0.064 m of sag, whether the ball hangs on the string or sits in the cup; a ball dropped
/// into the cup stays there and earns the reward.
#[test]
fn cup_springs_carry_the_ball_and_the_cup_holds_it() {
    let sag = -(0.0652 + 0.0654) * 9.81 / 20.0;
    let mut env = make("ball_in_cup_catch", ObsMode::State, 1);
    // Hanging straight below the cup, the string just slack (cup site at world z 0.492).
    env.reset(Some(0)).unwrap();
    env.set_state(&[0.0, 0.0, 0.0, -0.005], &[0.0; 4]).unwrap();
    for _ in 0..150 {
        env.step(&[0.0, 0.0]).unwrap();
    }
    let q = env.qpos().to_vec();
    assert!(
        (q[1] - sag).abs() < 0.006,
        "hanging: cup_z {} vs {sag}",
        q[1]
    );
    assert!(
        q[0].abs() < 1e-9 && q[2].abs() < 1e-9,
        "sideways drift {q:?}"
    );
    assert_eq!(env.current_reward(), 0.0);
    // Dropped from the target box's centre onto the cup's bottom.
    env.reset(Some(0)).unwrap();
    env.set_state(&[0.0, 0.0, 0.0, 0.35], &[0.0; 4]).unwrap();
    let mut total = 0.0;
    let mut last = 0.0;
    for _ in 0..150 {
        last = env.step(&[0.0, 0.0]).unwrap().reward;
        total += last;
    }
    let q = env.qpos().to_vec();
    assert!(
        (q[1] - sag).abs() < 0.006,
        "in cup: cup_z {} vs {sag}",
        q[1]
    );
    // The ball rests on the bottom capsule: 0.1 - 0.008 - 0.025 below the cup's origin.
    let rel = 0.2 + q[3] - (0.6 + q[1]);
    assert!(
        (rel + 0.067).abs() < 0.003,
        "ball {rel} below the cup origin"
    );
    assert_eq!(last, 1.0);
    assert!(total > 140.0, "reward {total} of 150");
}

/// Action 0 pushes the cup along +x, action 1 along +z (gear 5 on each slide), measured
/// against a run without action from the same state. The ball starts 0.2 m below the string's
/// anchor, so the string stays slack over these 0.06 s and nothing couples the cup's two
/// slides or the ball to them.
#[test]
fn cup_actions_push_the_cup_along_x_then_z() {
    let mut env = make("ball_in_cup_catch", ObsMode::State, 1);
    let mut run = |a: [f32; 2]| {
        env.reset(Some(0)).unwrap();
        env.set_state(&[0.0, 0.0, 0.0, 0.1], &[0.0; 4]).unwrap();
        for _ in 0..3 {
            env.step(&a).unwrap();
        }
        env.qpos().to_vec()
    };
    let rest = run([0.0, 0.0]);
    let x = run([1.0, 0.0]);
    let z = run([0.0, 1.0]);
    // 5 N on the 0.065 kg cup against the spring and damper: about 0.06 m in 0.06 s.
    assert!(x[0] - rest[0] > 0.03, "cup_x {} vs {}", x[0], rest[0]);
    assert!((x[1] - rest[1]).abs() < 1e-9, "cup_z moved under x action");
    assert!(z[1] - rest[1] > 0.03, "cup_z {} vs {}", z[1], rest[1]);
    assert!((z[0] - rest[0]).abs() < 1e-9, "cup_x moved under z action");
    for q in [&x, &z] {
        assert!((q[2] - rest[2]).abs() < 1e-9 && (q[3] - rest[3]).abs() < 1e-9);
    }
}

/// Pixels from camera "cam0": a real picture that shows the cup and the ball move.
#[test]
fn cup_pixels_show_cup_and_ball() {
    let mut env = make("ball_in_cup_catch", ObsMode::Pixels, 1);
    let ts = env.reset(Some(0)).unwrap();
    assert_eq!(ts.observation.pixels().unwrap().len(), 9 * 64 * 64);
    env.set_state(&[0.0, 0.0, -0.15, 0.35], &[0.0; 4]).unwrap();
    let before = env.render_current().unwrap();
    assert_eq!(before.len(), 3 * 64 * 64);
    assert!(
        spread(&before) > 10.0,
        "blank frame (std {})",
        spread(&before)
    );
    env.set_state(&[0.15, 0.0, 0.15, 0.35], &[0.0; 4]).unwrap();
    let after = env.render_current().unwrap();
    let n = differing(&before, &after);
    assert!(n > 30, "only {n} bytes differ when cup and ball move");
    let ts = env.step(&[0.0, 0.0]).unwrap();
    assert_eq!(ts.observation.pixels().unwrap().len(), 9 * 64 * 64);
}
