//! The finger_spin, cheetah_run and walker_walk tasks on the Control Suite's own models: the
//! models' facts, rewards and state observations checked by hand against the physics, reset
//! distributions, episode lengths, physics steps per control step, and pixels.

use ddpg_pixels::env::cheetah::Cheetah;
use ddpg_pixels::env::finger::Finger;
use ddpg_pixels::env::walker::Walker;
use ddpg_pixels::env::{Env, EnvConfig, ObsMode, ObsSpec, mujoco_log};
use ddpg_pixels::render::{GlChoice, RenderLook};
use mujoco_rs::mujoco_c::mjtDisableBit;
use mujoco_rs::prelude::{MjtCamLight, MjtObjBase};

const PI: f64 = std::f64::consts::PI;
const TASKS: [&str; 3] = ["finger_spin", "cheetah_run", "walker_walk"];

fn make(task: &str, obs: ObsMode, action_repeat: usize) -> Env {
    Env::new(EnvConfig {
        task: task.into(),
        obs,
        action_repeat,
        image_size: 64,
        gl: GlChoice::Auto,
        look: RenderLook::Cheap,
        ..Default::default()
    })
    .unwrap()
}

fn state_env(task: &str) -> Env {
    make(task, ObsMode::State, 1)
}

/// The id of a named model element.
fn id(env: &Env, kind: MjtObjBase, name: &str) -> usize {
    env.physics()
        .model()
        .name_to_id(kind, name)
        .unwrap_or_else(|| panic!("the model has no {kind:?} named '{name}'"))
}

/// The qpos address of a joint.
fn qadr(env: &Env, joint: &str) -> usize {
    env.physics().model().jnt_qposadr()[id(env, MjtObjBase::mjOBJ_JOINT, joint)] as usize
}

/// The qvel address of a joint.
fn dadr(env: &Env, joint: &str) -> usize {
    env.physics().model().jnt_dofadr()[id(env, MjtObjBase::mjOBJ_JOINT, joint)] as usize
}

/// The values of a named sensor.
fn sensor(env: &Env, name: &str) -> Vec<f64> {
    let m = env.physics().model();
    let i = id(env, MjtObjBase::mjOBJ_SENSOR, name);
    let (adr, dim) = (m.sensor_adr()[i] as usize, m.sensor_dim()[i] as usize);
    env.physics().sensordata()[adr..adr + dim].to_vec()
}

/// The names of the first `count` elements of a kind, in id order.
fn names(env: &Env, kind: MjtObjBase, count: usize) -> Vec<&str> {
    let m = env.physics().model();
    (0..count)
        .map(|i| m.id_to_name(kind, i).unwrap_or(""))
        .collect()
}

/// Joint positions: zeros but for the named joints.
fn qpos_with(env: &Env, joints: &[(&str, f64)]) -> Vec<f64> {
    let mut q = vec![0.0; env.qpos().len()];
    for &(name, value) in joints {
        q[qadr(env, name)] = value;
    }
    q
}

/// Joint velocities: zeros but for the named joints.
fn qvel_with(env: &Env, joints: &[(&str, f64)]) -> Vec<f64> {
    let mut v = vec![0.0; env.qvel().len()];
    for &(name, value) in joints {
        v[dadr(env, name)] = value;
    }
    v
}

/// The task's state observation of the current physics state (no step).
fn observe(env: &Env) -> Vec<f32> {
    let mut out = Vec::new();
    env.task().state_observation(env.physics(), &mut out);
    out
}

fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
    assert!((got - want).abs() <= tol, "{what}: {got} vs {want}");
}

/// An observation against its values computed by hand (to f32 precision).
fn assert_obs(obs: &[f32], want: &[f64], what: &str) {
    assert_eq!(obs.len(), want.len(), "{what}: length");
    for (i, (&o, &w)) in obs.iter().zip(want).enumerate() {
        assert!(
            (f64::from(o) - w).abs() <= 1e-6 * w.abs().max(1.0),
            "{what}, entry {i}: {o} vs {w}"
        );
    }
}

/// A joint's range from the model.
fn range(env: &Env, joint: &str) -> [f64; 2] {
    env.physics().model().jnt_range()[id(env, MjtObjBase::mjOBJ_JOINT, joint)]
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, v.sqrt())
}

// ---- every task ---------------------------------------------------------------------------

/// One env step advances the simulated time by sub_steps physics timesteps: the control
/// timesteps 0.02 s (finger), 0.01 s (cheetah) and 0.025 s (walker).
#[test]
fn control_step_runs_sub_steps_physics_steps() {
    for (task, sub_steps, timestep, control) in [
        ("finger_spin", 2, 0.01, 0.02),
        ("cheetah_run", 1, 0.01, 0.01),
        ("walker_walk", 10, 0.0025, 0.025),
    ] {
        let mut env = state_env(task);
        assert_eq!(env.task().sub_steps(), sub_steps, "{task}");
        assert_eq!(env.physics().model().ffi().opt.timestep, timestep, "{task}");
        env.reset(Some(0)).unwrap();
        assert_eq!(env.physics().time(), 0.0, "{task}: time at reset");
        let zero = vec![0.0f32; env.action_spec().dim];
        for k in 1..=3 {
            env.step(&zero).unwrap();
            let t = env.physics().time();
            assert_close(
                t,
                k as f64 * control,
                1e-9,
                &format!("{task}: time after {k} steps"),
            );
        }
    }
}

/// 1000 env steps per episode (the time limit: 20, 10 and 25 s), rewards in [0, 1], no
/// termination; the default action repeats divide the episode.
#[test]
fn episodes_are_1000_steps() {
    for (task, seconds) in [
        ("finger_spin", 20.0),
        ("cheetah_run", 10.0),
        ("walker_walk", 25.0),
    ] {
        let mut env = state_env(task);
        assert_eq!(env.episode_agent_steps(), 1000, "{task}");
        env.reset(Some(1)).unwrap();
        let zero = vec![0.0f32; env.action_spec().dim];
        for k in 1..=1000 {
            let ts = env.step(&zero).unwrap();
            assert!(
                (0.0..=1.0).contains(&ts.reward),
                "{task}: reward {}",
                ts.reward
            );
            assert_eq!(ts.discount, 1.0, "{task}: step {k}");
            assert_eq!(ts.last, k == 1000, "{task}: step {k}");
        }
        assert!(
            env.step(&zero).is_err(),
            "{task}: stepped past the time limit"
        );
        assert_eq!(env.env_steps(), 1000, "{task}");
        assert_close(env.physics().time(), seconds, 1e-6, task);
        let repeat = env.task().default_action_repeat(true);
        let shorter = make(task, ObsMode::State, repeat);
        assert_eq!(shorter.episode_agent_steps(), 1000 / repeat, "{task}");
    }
}

/// The state dimensions and the default action repeats (PlaNet/DrQ from pixels).
#[test]
fn state_dims_and_action_repeats() {
    for (task, dim, pixels_repeat, state_repeat) in [
        ("finger_spin", 9, 2, 2),
        ("cheetah_run", 17, 4, 2),
        ("walker_walk", 24, 2, 2),
    ] {
        let mut env = state_env(task);
        assert_eq!(env.observation_spec(), ObsSpec::State { dim }, "{task}");
        assert_eq!(env.task().state_dim(), dim, "{task}");
        let ts = env.reset(Some(0)).unwrap();
        assert_eq!(ts.observation.state().unwrap().len(), dim, "{task}");
        assert_eq!(
            env.task().default_action_repeat(true),
            pixels_repeat,
            "{task}"
        );
        assert_eq!(
            env.task().default_action_repeat(false),
            state_repeat,
            "{task}"
        );
        assert_eq!(
            env.action_spec().low,
            vec![-1.0f32; env.action_spec().dim],
            "{task}"
        );
        assert_eq!(
            env.action_spec().high,
            vec![1.0f32; env.action_spec().dim],
            "{task}"
        );
    }
    // The names are in the registry.
    let names = ddpg_pixels::env::task_names();
    assert!(TASKS.iter().all(|t| names.contains(t)), "{names:?}");
}

/// Counts the distinct byte values of an image (a blank image has one or two).
fn distinct_values(img: &[u8]) -> usize {
    let mut seen = [false; 256];
    for &v in img {
        seen[v as usize] = true;
    }
    seen.iter().filter(|&&s| s).count()
}

/// Renders the task's camera at 64 x 64 in two hand-set poses: both are real images and they
/// differ; then a step's observation ends with the frame of the state the step ended in.
fn check_pixels(task: &str, camera: &str, pose_a: &[(&str, f64)], pose_b: &[(&str, f64)]) {
    let s = 64;
    let mut env = make(task, ObsMode::Pixels, 1);
    assert_eq!(env.task().camera(), camera);
    assert_eq!(
        env.observation_spec(),
        ObsSpec::Pixels {
            channels: 9,
            height: s,
            width: s
        }
    );
    let ts = env.reset(Some(0)).unwrap();
    assert_eq!(ts.observation.pixels().unwrap().len(), 9 * s * s);
    let rest = vec![0.0; env.qvel().len()];
    env.set_state(&qpos_with(&env, pose_a), &rest).unwrap();
    let a = env.render_current().unwrap();
    env.set_state(&qpos_with(&env, pose_b), &rest).unwrap();
    let b = env.render_current().unwrap();
    assert_eq!(a.len(), 3 * s * s);
    assert!(distinct_values(&a) > 20, "{task}: the frame looks blank");
    let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
    assert!(
        differ > 50,
        "{task}: only {differ} bytes differ between the poses"
    );
    let zero = vec![0.0f32; env.action_spec().dim];
    let ts = env.step(&zero).unwrap();
    let stack = ts.observation.pixels().unwrap();
    assert_eq!(stack.len(), 9 * s * s);
    let direct = env.render_current().unwrap();
    assert!(
        stack[6 * s * s..] == direct[..],
        "{task}: the step's frame is not its end state's"
    );
}

// ---- finger_spin ---------------------------------------------------------------------------

/// The suite's finger model as the spec describes it, with the task's two changes: the
/// spinner's damping and the hidden sites.
#[test]
fn finger_model_is_the_suites() {
    let env = state_env("finger_spin");
    let m = env.physics().model();
    let opt = &m.ffi().opt;
    assert_eq!(opt.timestep, 0.01);
    assert_eq!(opt.integrator, 0, "Euler");
    assert_eq!(opt.cone, 1, "elliptic friction cone");
    assert_eq!(opt.iterations, 200);
    assert_ne!(
        opt.disableflags & mjtDisableBit::mjDSBL_GRAVITY as i32,
        0,
        "gravity is off"
    );
    assert_eq!((m.ffi().nq, m.ffi().nv, m.ffi().nu), (3, 3, 2));
    let njnt = m.ffi().njnt as usize;
    assert_eq!(
        names(&env, MjtObjBase::mjOBJ_JOINT, njnt),
        ["proximal", "distal", "hinge"]
    );
    let gear: Vec<f64> = m.actuator_gear().iter().map(|g| g[0]).collect();
    assert_eq!(gear, [30.0, 15.0]);
    assert_eq!(m.ffi().nsensordata, 22);
    // The spinner: damping 0.03 (the file says 0.5), friction loss 0.1, no limits.
    let hinge = dadr(&env, "hinge");
    assert_eq!(m.dof_damping()[hinge], 0.03);
    assert_eq!(m.dof_frictionloss()[hinge], 0.1);
    assert!(!m.jnt_limited()[id(&env, MjtObjBase::mjOBJ_JOINT, "hinge")]);
    // The finger: damping 2.5, limits of 110 degrees either side.
    for joint in ["proximal", "distal"] {
        assert_eq!(m.dof_damping()[dadr(&env, joint)], 2.5, "{joint}");
        let [low, high] = range(&env, joint);
        assert_close(low, (-110f64).to_radians(), 1e-9, joint);
        assert_close(high, 110f64.to_radians(), 1e-9, joint);
    }
    // The proximal joint's reference angle: qpos0 = -pi/2 is the link hanging down.
    assert_close(m.qpos0()[qadr(&env, "proximal")], -PI / 2.0, 1e-12, "qpos0");
    // The target and tip markers are transparent.
    for site in ["target", "tip"] {
        let alpha = m.site_rgba()[id(&env, MjtObjBase::mjOBJ_SITE, site)][3];
        assert_eq!(alpha, 0.0, "{site} is visible");
    }
    // Masses: proximal 0.8335, distal 0.6868, spinner 2.4588.
    let mass: f64 = m.body_mass().iter().sum();
    assert_close(mass, 3.9791, 1e-3, "total mass");
    assert_eq!(env.task().camera(), "cam0");
}

#[test]
fn finger_reward_by_hand() {
    assert_eq!(Finger::reward_of(-15.0), 1.0);
    assert_eq!(Finger::reward_of(-40.0), 1.0);
    assert_eq!(Finger::reward_of(-14.99), 0.0);
    assert_eq!(Finger::reward_of(0.0), 0.0);
    // Spinning fast the other way earns nothing.
    assert_eq!(Finger::reward_of(40.0), 0.0);
    let mut env = state_env("finger_spin");
    env.reset(Some(0)).unwrap();
    // The finger hangs down, clear of the spinner.
    let q = qpos_with(&env, &[("proximal", -PI / 2.0)]);
    for (v, want) in [(-20.0, 1.0), (-10.0, 0.0), (20.0, 0.0)] {
        env.set_state(&q, &qvel_with(&env, &[("hinge", v)]))
            .unwrap();
        assert_eq!(Finger::hinge_velocity(env.physics()), v);
        assert_eq!(env.current_reward(), want, "hinge velocity {v}");
    }
    // After a step the reward reads the spinner's velocity at the step's end.
    env.set_state(&q, &qvel_with(&env, &[("hinge", -40.0)]))
        .unwrap();
    let ts = env.step(&[0.0, 0.0]).unwrap();
    let v = env.qvel()[dadr(&env, "hinge")];
    assert!(v < -15.0, "the spinner slowed to {v} in one step");
    assert_eq!(ts.reward, Finger::reward_of(v));
    assert_eq!(ts.reward, 1.0);
}

/// With the task's low damping (0.03) a flicked spinner keeps turning: from 20 rad/s it still
/// turns at more than 5 rad/s after 0.2 s (with the file's 0.5 it would nearly stop).
#[test]
fn finger_spinner_keeps_spinning() {
    let mut env = state_env("finger_spin");
    env.reset(Some(0)).unwrap();
    let q = qpos_with(&env, &[("proximal", -PI / 2.0)]);
    env.set_state(&q, &qvel_with(&env, &[("hinge", -20.0)]))
        .unwrap();
    for _ in 0..10 {
        env.step(&[0.0, 0.0]).unwrap();
    }
    let v = env.qvel()[dadr(&env, "hinge")];
    assert!(
        (-20.0..-5.0).contains(&v),
        "spinner velocity {v} after 0.2 s"
    );
}

/// The observation: [proximal, distal, tip x, tip z] (the tip relative to the spinner),
/// velocities [proximal, distal, hinge], then ln(1 + touch) at the top and bottom.
#[test]
fn finger_state_observation_by_hand() {
    let mut env = state_env("finger_spin");
    env.reset(Some(3)).unwrap();
    // The spinner's angle a enters only through the tip's offset (-0.13 sin a, 0.13 cos a).
    let a = 0.5f64;
    let q = qpos_with(&env, &[("proximal", -1.0), ("distal", 0.4), ("hinge", a)]);
    let v = qvel_with(
        &env,
        &[("proximal", 0.3), ("distal", -0.2), ("hinge", -2.0)],
    );
    env.set_state(&q, &v).unwrap();
    let want = [
        -1.0,
        0.4,
        -0.13 * a.sin(),
        0.13 * a.cos(),
        0.3,
        -0.2,
        -2.0,
        0.0,
        0.0,
    ];
    assert_obs(&observe(&env), &want, "set state");
    // After steps, against the physics: joint positions and velocities, site and body
    // positions, and the touch sensors.
    let tip = id(&env, MjtObjBase::mjOBJ_SITE, "tip");
    let spinner = id(&env, MjtObjBase::mjOBJ_BODY, "spinner");
    for k in 0..20 {
        let u: [f32; 2] = if k % 2 == 0 { [0.8, -0.6] } else { [-0.3, 0.9] };
        let ts = env.step(&u).unwrap();
        let p = env.physics();
        let (q, v) = (p.qpos(), p.qvel());
        let (t, s) = (p.site_xpos()[tip], p.xpos()[spinner]);
        let want = [
            q[qadr(&env, "proximal")],
            q[qadr(&env, "distal")],
            t[0] - s[0],
            t[2] - s[2],
            v[dadr(&env, "proximal")],
            v[dadr(&env, "distal")],
            v[dadr(&env, "hinge")],
            sensor(&env, "touchtop")[0].ln_1p(),
            sensor(&env, "touchbottom")[0].ln_1p(),
        ];
        assert_obs(ts.observation.state().unwrap(), &want, &format!("step {k}"));
    }
}

/// The touch sensors feel a contact: with the finger straight out towards the spinner
/// (proximal angle 0 is 90 degrees from hanging) and the bar upright, the fingertip presses
/// about 3 cm into it, inside both touch sites.
#[test]
fn finger_touch_sensors_feel_the_spinner() {
    let mut env = state_env("finger_spin");
    env.reset(Some(0)).unwrap();
    env.set_state(&[0.0; 3], &[0.0; 3]).unwrap();
    assert!(env.physics().ncon() > 0, "no contact");
    let touch = Finger::touch(env.physics());
    assert!(touch[0] > 0.0 && touch[1] > 0.0, "touch {touch:?}");
    assert_eq!(touch[0], sensor(&env, "touchtop")[0]);
    assert_eq!(touch[1], sensor(&env, "touchbottom")[0]);
    let obs = observe(&env);
    assert_obs(&obs[7..], &[touch[0].ln_1p(), touch[1].ln_1p()], "touch");
}

/// Resets: the finger's joints within their limits, the spinner anywhere on the circle, at
/// rest, and never touching (the draw is repeated until no geoms touch).
#[test]
fn finger_reset_distribution() {
    let mut env = state_env("finger_spin");
    let limits = [range(&env, "proximal"), range(&env, "distal")];
    let (mut proximal, mut hinge) = (Vec::new(), Vec::new());
    for seed in 0..200 {
        env.reset(Some(seed)).unwrap();
        assert_eq!(
            env.physics().ncon(),
            0,
            "seed {seed}: the reset state has contacts"
        );
        assert!(
            env.qvel().iter().all(|&v| v == 0.0),
            "seed {seed}: not at rest"
        );
        let q = env.qpos();
        for (joint, [low, high]) in ["proximal", "distal"].into_iter().zip(limits) {
            let x = q[qadr(&env, joint)];
            assert!((low..=high).contains(&x), "seed {seed}: {joint} {x}");
        }
        let h = q[qadr(&env, "hinge")];
        assert!((-PI..PI).contains(&h), "seed {seed}: hinge {h}");
        proximal.push(q[qadr(&env, "proximal")]);
        hinge.push(h);
    }
    // Spread over the ranges.
    assert!(hinge.iter().filter(|&&h| h < -PI / 2.0).count() > 20);
    assert!(hinge.iter().filter(|&&h| h > PI / 2.0).count() > 20);
    assert!(proximal.iter().any(|&p| p < -1.5) && proximal.iter().any(|&p| p > 1.5));
    // Same seed, same start.
    env.reset(Some(7)).unwrap();
    let first = env.qpos().to_vec();
    env.reset(Some(7)).unwrap();
    assert_eq!(env.qpos(), &first[..]);
}

#[test]
fn finger_pixels_render_and_change_with_the_state() {
    check_pixels(
        "finger_spin",
        "cam0",
        &[("proximal", -PI / 2.0)],
        &[("proximal", -0.3), ("distal", 0.8), ("hinge", 1.2)],
    );
}

// ---- cheetah_run ---------------------------------------------------------------------------

/// The suite's cheetah model as the spec describes it, its masses scaled to 14 kg.
#[test]
fn cheetah_model_is_the_suites() {
    let env = state_env("cheetah_run");
    let m = env.physics().model();
    let opt = &m.ffi().opt;
    assert_eq!(opt.timestep, 0.01);
    assert_eq!(opt.integrator, 0, "Euler");
    assert_eq!(opt.gravity, [0.0, 0.0, -9.81]);
    assert_eq!((m.ffi().nq, m.ffi().nv, m.ffi().nu), (9, 9, 6));
    let joints = [
        "rootx", "rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot",
    ];
    assert_eq!(names(&env, MjtObjBase::mjOBJ_JOINT, 9), joints);
    assert_eq!(qadr(&env, "rootx"), 0, "the observation leaves out qpos[0]");
    let gear: Vec<f64> = m.actuator_gear().iter().map(|g| g[0]).collect();
    assert_eq!(gear, [120.0, 90.0, 60.0, 90.0, 60.0, 30.0]);
    for (i, joint) in joints.iter().enumerate() {
        let j = id(&env, MjtObjBase::mjOBJ_JOINT, joint);
        assert_eq!(m.jnt_limited()[j], i >= 3, "{joint}");
        assert_eq!(
            m.dof_armature()[dadr(&env, joint)],
            if i >= 3 { 0.1 } else { 0.0 }
        );
    }
    let stiffness: Vec<f64> = joints[3..]
        .iter()
        .map(|j| m.jnt_stiffness()[id(&env, MjtObjBase::mjOBJ_JOINT, j)])
        .collect();
    assert_eq!(stiffness, [240.0, 180.0, 120.0, 180.0, 120.0, 60.0]);
    // fthigh's upper limit is 0.4 degrees; bfoot goes down to -230 degrees.
    assert_close(
        range(&env, "fthigh")[1],
        0.4f64.to_radians(),
        1e-9,
        "fthigh",
    );
    assert_close(
        range(&env, "bfoot")[0],
        (-230f64).to_radians(),
        1e-9,
        "bfoot",
    );
    // settotalmass: 14 kg in all, each body as the spec lists it.
    assert_close(m.totalmass(), 14.0, 1e-9, "total mass");
    let bodies = [
        ("torso", 6.2502),
        ("bthigh", 1.5435),
        ("bshin", 1.5874),
        ("bfoot", 1.0954),
        ("fthigh", 1.4381),
        ("fshin", 1.2008),
        ("ffoot", 0.8845),
    ];
    for (body, mass) in bodies {
        let got = m.body_mass()[id(&env, MjtObjBase::mjOBJ_BODY, body)];
        assert_close(got, mass, 1e-4, body);
    }
    assert_eq!(m.ffi().nsensordata, 3);
    let side = id(&env, MjtObjBase::mjOBJ_CAMERA, "side");
    assert_eq!(m.cam_mode()[side], MjtCamLight::mjCAMLIGHT_TRACKCOM);
    assert_eq!(env.task().camera(), "side");
    // MuJoCo's deprecation warning for settotalmass went to the log, not to the terminal.
    assert!(
        mujoco_log().iter().any(|l| l.contains("settotalmass")),
        "{:?}",
        mujoco_log()
    );
}

#[test]
fn cheetah_reward_by_hand() {
    for (speed, want) in [
        (-3.0, 0.0),
        (0.0, 0.0),
        (2.5, 0.25),
        (9.0, 0.9),
        (10.0, 1.0),
        (14.0, 1.0),
    ] {
        assert_close(
            Cheetah::reward_of(speed),
            want,
            1e-12,
            &format!("speed {speed}"),
        );
    }
    let mut env = state_env("cheetah_run");
    env.reset(Some(0)).unwrap();
    let q = [0.0; 9];
    // Sliding forward: every body, so the centre of mass, moves at the root's speed.
    env.set_state(&q, &qvel_with(&env, &[("rootx", 3.0)]))
        .unwrap();
    assert_close(Cheetah::speed(env.physics()), 3.0, 1e-9, "speed");
    assert_close(env.current_reward(), 0.3, 1e-9, "reward");
    // Pitching about the torso's origin with the root slides at rest: the centre of mass,
    // below the origin, moves forward at w * (its height above the origin) (w < 0 pitches
    // nose down). The speed is the centre of mass's, not the root's.
    let w = -2.0;
    env.set_state(&q, &qvel_with(&env, &[("rooty", w)]))
        .unwrap();
    let torso = id(&env, MjtObjBase::mjOBJ_BODY, "torso");
    let p = env.physics();
    let want = w * (p.subtree_com()[torso][2] - p.xpos()[torso][2]);
    assert!(want > 0.1, "centre of mass speed {want}");
    assert_close(Cheetah::speed(p), want, 1e-9, "pitching speed");
    assert_close(env.current_reward(), want / 10.0, 1e-9, "pitching reward");
    // After steps, the reward reads the sensor at the step's end.
    for _ in 0..5 {
        let ts = env.step(&[1.0, -1.0, 0.5, -0.5, 1.0, 0.0]).unwrap();
        let speed = sensor(&env, "torso_subtreelinvel")[0];
        assert_eq!(ts.reward, Cheetah::reward_of(speed));
    }
}

/// The observation: qpos without rootx (qpos[1..]), then all of qvel, rootx's included.
#[test]
fn cheetah_state_observation_by_hand() {
    let mut env = state_env("cheetah_run");
    env.reset(Some(2)).unwrap();
    // rootx, rootz, rooty, then the legs within their limits.
    let q = [0.3, 0.05, 0.05, 0.2, -0.3, 0.4, -0.5, 0.3, -0.2];
    let v = [1.0, -0.2, 0.3, 0.5, -0.5, 0.2, -0.3, 0.4, -0.1];
    env.set_state(&q, &v).unwrap();
    let want: Vec<f64> = q[1..].iter().chain(&v).copied().collect();
    assert_obs(&observe(&env), &want, "set state");
    for k in 0..15 {
        let u: [f32; 6] = std::array::from_fn(|i| ((i + 2 * k) as f32 * 0.9).sin());
        let ts = env.step(&u).unwrap();
        let want: Vec<f64> = env.qpos()[1..].iter().chain(env.qvel()).copied().collect();
        assert_obs(ts.observation.state().unwrap(), &want, &format!("step {k}"));
    }
}

/// Resets: the leg joints drawn over their ranges, then 2 s of settling, so the first
/// observation is the cheetah resting on the ground (it dropped from 0.7 m), nearly still, at
/// time 0.
#[test]
fn cheetah_reset_settles_on_the_ground() {
    let mut env = state_env("cheetah_run");
    let legs = ["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"];
    let mut poses: Vec<Vec<f64>> = Vec::new();
    for seed in 0..10 {
        env.reset(Some(seed)).unwrap();
        assert_eq!(
            env.physics().time(),
            0.0,
            "seed {seed}: the clock was not reset"
        );
        let q = env.qpos();
        let z = q[qadr(&env, "rootz")];
        assert!(z < -0.05, "seed {seed}: the torso did not drop (rootz {z})");
        assert!(env.physics().ncon() > 0, "seed {seed}: not on the ground");
        let fastest = env.qvel().iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!(
            fastest < 1.0,
            "seed {seed}: not settled (|qvel| up to {fastest})"
        );
        // Within the limits (joint limits are soft: allow a small violation under load).
        for joint in legs {
            let [low, high] = range(&env, joint);
            let x = q[qadr(&env, joint)];
            assert!(
                (low - 0.05..=high + 0.05).contains(&x),
                "seed {seed}: {joint} {x}"
            );
        }
        poses.push(q.to_vec());
    }
    assert!(poses.windows(2).all(|p| p[0] != p[1]), "the poses repeat");
    env.reset(Some(4)).unwrap();
    assert_eq!(env.qpos(), &poses[4][..], "same seed, different start");
}

#[test]
fn cheetah_pixels_render_and_change_with_the_state() {
    check_pixels(
        "cheetah_run",
        "side",
        &[],
        &[("rooty", 1.2), ("bthigh", 0.8), ("fshin", -0.9)],
    );
}

// ---- walker_walk ---------------------------------------------------------------------------

/// The suite's walker model as the spec describes it.
#[test]
fn walker_model_is_the_suites() {
    let env = state_env("walker_walk");
    let m = env.physics().model();
    let opt = &m.ffi().opt;
    assert_eq!(opt.timestep, 0.0025);
    assert_eq!(opt.integrator, 0, "Euler");
    assert_eq!(opt.gravity, [0.0, 0.0, -9.81]);
    assert_eq!((m.ffi().nq, m.ffi().nv, m.ffi().nu), (9, 9, 6));
    let joints = [
        "rootz",
        "rootx",
        "rooty",
        "right_hip",
        "right_knee",
        "right_ankle",
        "left_hip",
        "left_knee",
        "left_ankle",
    ];
    assert_eq!(names(&env, MjtObjBase::mjOBJ_JOINT, 9), joints);
    let bodies = [
        "world",
        "torso",
        "right_thigh",
        "right_leg",
        "right_foot",
        "left_thigh",
        "left_leg",
        "left_foot",
    ];
    assert_eq!(names(&env, MjtObjBase::mjOBJ_BODY, 8), bodies);
    assert_eq!(m.ffi().nbody, 8);
    let gear: Vec<f64> = m.actuator_gear().iter().map(|g| g[0]).collect();
    assert_eq!(gear, [100.0, 50.0, 20.0, 100.0, 50.0, 20.0]);
    for root in ["rootz", "rootx", "rooty"] {
        assert!(
            !m.jnt_limited()[id(&env, MjtObjBase::mjOBJ_JOINT, root)],
            "{root}"
        );
    }
    for (joint, low, high) in [
        ("hip", -20.0, 100.0),
        ("knee", -150.0, 0.0),
        ("ankle", -45.0, 45.0),
    ] {
        for side in ["right", "left"] {
            let name = format!("{side}_{joint}");
            let [l, h] = range(&env, &name);
            assert_close(l, f64::to_radians(low), 1e-9, &name);
            assert_close(h, f64::to_radians(high), 1e-9, &name);
        }
    }
    assert_close(m.totalmass(), 28.54, 0.01, "total mass");
    assert_eq!(m.ffi().nsensordata, 3);
    let side = id(&env, MjtObjBase::mjOBJ_CAMERA, "side");
    assert_eq!(m.cam_mode()[side], MjtCamLight::mjCAMLIGHT_TRACKCOM);
    assert_eq!(env.task().camera(), "side");
}

#[test]
fn walker_reward_by_hand() {
    // standing: 1 from 1.2 m up, 0.1 at 0.6 m, 0.1^(1/4) at 0.9 m (half the margin).
    assert_eq!(Walker::standing(1.2), 1.0);
    assert_eq!(Walker::standing(2.0), 1.0);
    assert_close(Walker::standing(0.6), 0.1, 1e-12, "standing at 0.6 m");
    assert_close(
        Walker::standing(0.9),
        0.1f64.powf(0.25),
        1e-12,
        "standing at 0.9 m",
    );
    // move: the speed itself between 0 and 1 m/s.
    for (speed, want) in [
        (-1.0, 0.0),
        (0.0, 0.0),
        (0.3, 0.3),
        (0.8, 0.8),
        (1.0, 1.0),
        (3.0, 1.0),
    ] {
        assert_close(
            Walker::move_reward(speed),
            want,
            1e-12,
            &format!("move at {speed}"),
        );
    }
    // Standing still and upright earns 1/6; walking at 1 m/s earns 1.
    assert_close(Walker::reward_of(1.3, 1.0, 0.0), 1.0 / 6.0, 1e-12, "still");
    assert_close(Walker::reward_of(1.3, 1.0, 1.5), 1.0, 1e-12, "walking");
    assert_close(
        Walker::reward_of(1.3, -1.0, 0.0),
        0.75 / 6.0,
        1e-12,
        "upside down",
    );
    let mut env = state_env("walker_walk");
    env.reset(Some(0)).unwrap();
    let rest = [0.0; 9];
    let upright = [0.0; 9];
    env.set_state(&upright, &rest).unwrap();
    assert_close(Walker::torso_height(env.physics()), 1.3, 1e-12, "height");
    assert_close(env.current_reward(), 1.0 / 6.0, 1e-9, "standing still");
    // Moving forward at 0.5 m/s.
    env.set_state(&upright, &qvel_with(&env, &[("rootx", 0.5)]))
        .unwrap();
    assert_close(
        Walker::horizontal_velocity(env.physics()),
        0.5,
        1e-9,
        "speed",
    );
    assert_close(env.current_reward(), 3.5 / 6.0, 1e-9, "walking at 0.5 m/s");
    // Tilted by 60 degrees: upright = (1 + cos 60) / 2 = 0.75.
    env.set_state(&qpos_with(&env, &[("rooty", PI / 3.0)]), &rest)
        .unwrap();
    assert_close(Walker::torso_upright(env.physics()), 0.5, 1e-9, "zz");
    assert_close(env.current_reward(), 3.75 / 4.0 / 6.0, 1e-9, "tilted");
    // Crouched 0.4 m lower.
    env.set_state(&qpos_with(&env, &[("rootz", -0.4)]), &rest)
        .unwrap();
    let standing = 0.1f64.powf(0.25);
    assert_close(
        env.current_reward(),
        (3.0 * standing + 1.0) / 4.0 / 6.0,
        1e-9,
        "low",
    );
    // After steps from standing, the reward reads the torso and the sensor at the step's end.
    env.set_state(&upright, &rest).unwrap();
    for _ in 0..5 {
        let ts = env.step(&[0.5, -0.5, 0.2, -0.3, 0.4, 0.0]).unwrap();
        let p = env.physics();
        let torso = id(&env, MjtObjBase::mjOBJ_BODY, "torso");
        let speed = sensor(&env, "torso_subtreelinvel")[0];
        assert_close(speed, p.subtree_linvel()[torso][0], 1e-12, "sensor");
        let want = Walker::reward_of(p.xpos()[torso][2], p.xmat()[torso][8], speed);
        assert_eq!(ts.reward, want);
    }
}

/// The observation: (xx, xz) of each body's rotation but the world's, interleaved, then the
/// torso height, then qvel.
#[test]
fn walker_state_observation_by_hand() {
    let mut env = state_env("walker_walk");
    env.reset(Some(0)).unwrap();
    // The torso pitched by 0.3 rad about +y; the right hip (axis -y) bent by 0.5 rad, so the
    // right leg's bodies are pitched by 0.3 - 0.5; the left leg's follow the torso.
    let q = qpos_with(&env, &[("rootz", 0.1), ("rooty", 0.3), ("right_hip", 0.5)]);
    let v = qvel_with(
        &env,
        &[("rootx", 0.7), ("left_knee", -1.0), ("rooty", 0.25)],
    );
    env.set_state(&q, &v).unwrap();
    let pitch = [
        ("torso", 0.3f64),
        ("right_thigh", -0.2),
        ("right_leg", -0.2),
        ("right_foot", -0.2),
        ("left_thigh", 0.3),
        ("left_leg", 0.3),
        ("left_foot", 0.3),
    ];
    let mut want = vec![0.0; 14];
    for (body, a) in pitch {
        let b = id(&env, MjtObjBase::mjOBJ_BODY, body);
        want[2 * (b - 1)] = a.cos();
        want[2 * (b - 1) + 1] = a.sin();
    }
    want.push(1.4);
    want.extend(&v);
    assert_obs(&observe(&env), &want, "set state");
    // After steps, against the physics.
    let torso = id(&env, MjtObjBase::mjOBJ_BODY, "torso");
    for k in 0..10 {
        let u: [f32; 6] = std::array::from_fn(|i| ((i + 3 * k) as f32 * 0.7).cos());
        let ts = env.step(&u).unwrap();
        let p = env.physics();
        let mut want: Vec<f64> = p.xmat()[1..].iter().flat_map(|m| [m[0], m[2]]).collect();
        want.push(p.xpos()[torso][2]);
        want.extend(p.qvel());
        assert_obs(ts.observation.state().unwrap(), &want, &format!("step {k}"));
    }
}

/// Resets: the root slides at 0, the pitch uniform over the circle, each leg joint uniform
/// over its range (one draw each), at rest.
#[test]
fn walker_reset_distribution() {
    let mut env = state_env("walker_walk");
    let legs = [
        "right_hip",
        "right_knee",
        "right_ankle",
        "left_hip",
        "left_knee",
        "left_ankle",
    ];
    let limits: Vec<[f64; 2]> = legs.iter().map(|j| range(&env, j)).collect();
    let (mut pitch, mut knee) = (Vec::new(), Vec::new());
    for seed in 0..300 {
        env.reset(Some(seed)).unwrap();
        let q = env.qpos();
        assert_eq!(q[qadr(&env, "rootz")], 0.0, "seed {seed}");
        assert_eq!(q[qadr(&env, "rootx")], 0.0, "seed {seed}");
        assert!(
            env.qvel().iter().all(|&v| v == 0.0),
            "seed {seed}: not at rest"
        );
        let a = q[qadr(&env, "rooty")];
        assert!((-PI..PI).contains(&a), "seed {seed}: pitch {a}");
        for (joint, &[low, high]) in legs.iter().zip(&limits) {
            let x = q[qadr(&env, joint)];
            assert!((low..=high).contains(&x), "seed {seed}: {joint} {x}");
        }
        assert_ne!(q[qadr(&env, "right_hip")], q[qadr(&env, "left_hip")]);
        pitch.push(a);
        knee.push(q[qadr(&env, "right_knee")]);
    }
    // Uniform over [-pi, pi): mean 0, standard deviation pi / sqrt(3).
    let (m, sd) = mean_std(&pitch);
    assert!(m.abs() < 0.3, "pitch mean {m}");
    assert!((sd - PI / 3f64.sqrt()).abs() < 0.15, "pitch std {sd}");
    // Uniform over the knee's range [-150, 0] degrees: mean -75 degrees.
    let (m, _) = mean_std(&knee);
    assert!((m - (-75f64).to_radians()).abs() < 0.15, "knee mean {m}");
    // Same seed, same start.
    env.reset(Some(11)).unwrap();
    let first = env.qpos().to_vec();
    env.reset(Some(11)).unwrap();
    assert_eq!(env.qpos(), &first[..]);
}

#[test]
fn walker_pixels_render_and_change_with_the_state() {
    check_pixels(
        "walker_walk",
        "side",
        &[],
        &[("rooty", PI / 2.0), ("right_knee", -1.2)],
    );
}
