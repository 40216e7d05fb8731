//! Finger spin, the DeepMind Control Suite's `finger/spin` on the suite's own model
//! (`finger.xml`): a planar two-link finger, with a motor at each joint, must flick a hinged bar
//! so that it keeps turning fast in one direction. Gravity is off and the reward is sparse: 1
//! while the bar spins at 15 rad/s or faster the right way, else 0.

use mujoco_rs::prelude::{MjModel, MjtObjBase};
use rand::rngs::StdRng;

use super::randomize::randomize_limited_and_rotational_joints;
use super::task::element_id as id;
use super::task::{ModelSource, Task};
use crate::render::Physics;

/// The spinner's angular speed (rad/s) from which the reward is 1. Only spinning in the
/// negative direction about the hinge axis (0, -1, 0) counts.
pub const SPIN_VELOCITY: f64 = 15.0;

/// The damping of the spinner's hinge in this task (the model file says 0.5).
pub const SPINNER_DAMPING: f64 = 0.03;

/// The reset draws at most this many configurations while looking for one without contacts.
pub const MAX_RESET_ATTEMPTS: usize = 1000;

/// Physics steps per control step: the control timestep (0.02 s) over the model's (0.01 s).
const SUB_STEPS: usize = 2;

/// `finger_spin`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Finger;

/// The values of a named sensor.
fn sensor<'a>(physics: &'a Physics, name: &str) -> &'a [f64] {
    let model = physics.model();
    let i = id(model, MjtObjBase::mjOBJ_SENSOR, name);
    let adr = model.sensor_adr()[i] as usize;
    let dim = model.sensor_dim()[i] as usize;
    &physics.sensordata()[adr..adr + dim]
}

impl Finger {
    /// The spinner's angular velocity (rad/s, about its hinge axis (0, -1, 0)), from the
    /// `hinge_velocity` sensor.
    pub fn hinge_velocity(physics: &Physics) -> f64 {
        sensor(physics, "hinge_velocity")[0]
    }

    /// The world x and z of the spinner's `tip` site relative to the spinner body's origin,
    /// from the `tip` and `spinner` position sensors: the spinner's angle as a bounded vector
    /// (radius 0.13 m).
    pub fn tip_position(physics: &Physics) -> [f64; 2] {
        let tip = sensor(physics, "tip");
        let spinner = sensor(physics, "spinner");
        [tip[0] - spinner[0], tip[2] - spinner[2]]
    }

    /// The raw values of the touch sensors at the `touchtop` and `touchbottom` sites: the sum
    /// of the normal forces of the contacts inside each site's ellipsoid. They are computed in
    /// the acceleration stage, so after a step they are those of its last physics step.
    pub fn touch(physics: &Physics) -> [f64; 2] {
        [
            sensor(physics, "touchtop")[0],
            sensor(physics, "touchbottom")[0],
        ]
    }

    /// The reward for a spinner velocity: 1 at `-SPIN_VELOCITY` rad/s or faster in the negative
    /// direction, else 0 (spinning the other way earns nothing).
    pub fn reward_of(hinge_velocity: f64) -> f64 {
        if hinge_velocity <= -SPIN_VELOCITY {
            1.0
        } else {
            0.0
        }
    }
}

impl Task for Finger {
    fn name(&self) -> &'static str {
        "finger_spin"
    }

    fn model(&self) -> ModelSource {
        ModelSource::Suite("finger.xml")
    }

    /// `cam0`: in front of both bodies, tilted down, the camera pixel agents use.
    fn camera(&self) -> &'static str {
        "cam0"
    }

    fn sub_steps(&self) -> usize {
        SUB_STEPS
    }

    /// Action repeat 2 from pixels and from state, as PlaNet, CURL, DrQ, Dreamer and DrQ-v2 use.
    fn default_action_repeat(&self, _pixels: bool) -> usize {
        2
    }

    /// The spinner's hinge damping becomes [`SPINNER_DAMPING`] (its friction loss stays), and
    /// the `target` and `tip` sites become fully transparent so that frames show no markers.
    /// dm_control applies the same changes at every reset; nothing else changes the model, so
    /// once is the same.
    fn prepare_model(&self, model: &mut MjModel) {
        let hinge = id(model, MjtObjBase::mjOBJ_JOINT, "hinge");
        let dof = model.jnt_dofadr()[hinge] as usize;
        model.dof_damping_mut()[dof] = SPINNER_DAMPING;
        for name in ["target", "tip"] {
            let site = id(model, MjtObjBase::mjOBJ_SITE, name);
            model.site_rgba_mut()[site][3] = 0.0;
        }
    }

    fn state_dim(&self) -> usize {
        9
    }

    /// At rest, with the finger's joints uniform over their limits and the spinner's angle
    /// uniform over the circle, redrawn (after forward kinematics and collision detection)
    /// until no two geoms touch. dm_control gives up with an error after
    /// [`MAX_RESET_ATTEMPTS`] draws; here the last draw is kept then, which the pinned model
    /// never comes near (most draws are contact-free).
    fn initialize_episode(&self, physics: &mut Physics, rng: &mut StdRng) {
        physics.qvel_mut().fill(0.0);
        for _ in 0..MAX_RESET_ATTEMPTS {
            randomize_limited_and_rotational_joints(physics, rng);
            physics.forward();
            if physics.ncon() == 0 {
                break;
            }
        }
    }

    /// `[proximal angle, distal angle, tip x, tip z]` (the tip relative to the spinner), then
    /// the velocities of `[proximal, distal, spinner]`, then `ln(1 + touch)` at the top and
    /// the bottom of the fingertip; all read from the model's sensors.
    fn state_observation(&self, physics: &Physics, out: &mut Vec<f32>) {
        let [tip_x, tip_z] = Self::tip_position(physics);
        let [top, bottom] = Self::touch(physics);
        out.clear();
        out.extend(
            [
                sensor(physics, "proximal")[0],
                sensor(physics, "distal")[0],
                tip_x,
                tip_z,
                sensor(physics, "proximal_velocity")[0],
                sensor(physics, "distal_velocity")[0],
                Self::hinge_velocity(physics),
                top.ln_1p(),
                bottom.ln_1p(),
            ]
            .map(|v| v as f32),
        );
    }

    fn reward(&self, physics: &Physics) -> f64 {
        Self::reward_of(Self::hinge_velocity(physics))
    }
}
