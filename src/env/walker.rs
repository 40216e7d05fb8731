//! Walker walk, the DeepMind Control Suite's `walker/walk` on the suite's own model
//! (`walker.xml`): a planar biped with motorised hips, knees and ankles must stay tall and
//! upright and move forward (+x) at 1 m/s or more. The reward is dense; episodes often start
//! with the walker lying down, so it must learn to get up.

use mujoco_rs::prelude::MjtObjBase;
use rand::rngs::StdRng;

use super::randomize::randomize_limited_and_rotational_joints;
use super::task::element_id as id;
use super::task::{ModelSource, Task};
use super::tolerance::{Sigmoid, linear_tolerance, tolerance};
use crate::render::Physics;

/// The torso height (m) from which the walker counts as standing.
pub const STAND_HEIGHT: f64 = 1.2;

/// The forward speed (m/s) from which the move term of the reward is 1.
pub const WALK_SPEED: f64 = 1.0;

/// Physics steps per control step: the control timestep (0.025 s) over the model's
/// (0.0025 s).
const SUB_STEPS: usize = 10;

/// `walker_walk`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Walker;

/// The id of the torso body.
fn torso(physics: &Physics) -> usize {
    id(physics.model(), MjtObjBase::mjOBJ_BODY, "torso")
}

impl Walker {
    /// The world height (m) of the torso body's origin (the middle of the torso, not the
    /// centre of mass).
    pub fn torso_height(physics: &Physics) -> f64 {
        physics.xpos()[torso(physics)][2]
    }

    /// The zz entry of the torso's rotation matrix: the cosine of its tilt from upright.
    pub fn torso_upright(physics: &Physics) -> f64 {
        physics.xmat()[torso(physics)][8]
    }

    /// The forward (x) velocity of the whole walker's centre of mass (m/s), from the torso's
    /// `subtreelinvel` sensor.
    pub fn horizontal_velocity(physics: &Physics) -> f64 {
        let model = physics.model();
        let sensor = id(model, MjtObjBase::mjOBJ_SENSOR, "torso_subtreelinvel");
        physics.sensordata()[model.sensor_adr()[sensor] as usize]
    }

    /// How tall the walker stands: 1 from [`STAND_HEIGHT`] up, below it a Gaussian fall-off
    /// that is 0.1 at half that height lower (a Gaussian tolerance with bounds (1.2, inf),
    /// margin 0.6 and value 0.1 at the margin).
    pub fn standing(height: f64) -> f64 {
        tolerance(
            height,
            STAND_HEIGHT,
            f64::INFINITY,
            STAND_HEIGHT / 2.0,
            Sigmoid::Gaussian,
            0.1,
        )
    }

    /// The move term: the forward speed itself between 0 and 1 m/s, 1 from [`WALK_SPEED`] on,
    /// 0 when standing or going backwards (a linear tolerance with bounds (1, inf), margin 0.5
    /// and value 0.5 at the margin).
    pub fn move_reward(speed: f64) -> f64 {
        linear_tolerance(speed, WALK_SPEED, f64::INFINITY, WALK_SPEED / 2.0, 0.5)
    }

    /// The reward for a torso height, the torso's zz entry and the forward speed of the centre
    /// of mass: `stand * (5 move + 1) / 6` with `stand = (3 standing + (1 + zz) / 2) / 4`, so
    /// standing still and upright earns 1/6.
    pub fn reward_of(height: f64, torso_zz: f64, speed: f64) -> f64 {
        let upright = (1.0 + torso_zz) / 2.0;
        let stand = (3.0 * Self::standing(height) + upright) / 4.0;
        stand * (5.0 * Self::move_reward(speed) + 1.0) / 6.0
    }
}

impl Task for Walker {
    fn name(&self) -> &'static str {
        "walker_walk"
    }

    fn model(&self) -> ModelSource {
        ModelSource::Suite("walker.xml")
    }

    /// `side`: looks at the walker from its right, 30 degrees down, and follows its centre of
    /// mass.
    fn camera(&self) -> &'static str {
        "side"
    }

    fn sub_steps(&self) -> usize {
        SUB_STEPS
    }

    /// Action repeat 2 from pixels and from state, as PlaNet, CURL, DrQ, Dreamer and DrQ-v2 use.
    fn default_action_repeat(&self, _pixels: bool) -> usize {
        2
    }

    fn state_dim(&self) -> usize {
        24
    }

    /// At rest, with the torso's pitch uniform over the circle and each leg joint uniform
    /// over its range; the two root slides stay at 0. No collision check: the walker may start
    /// in the floor and fall or get pushed out from there.
    fn initialize_episode(&self, physics: &mut Physics, rng: &mut StdRng) {
        physics.qvel_mut().fill(0.0);
        randomize_limited_and_rotational_joints(physics, rng);
    }

    /// The xx and xz entries of every body's rotation matrix but the world's, interleaved per
    /// body in tree order (for a body pitched by `a` about +y: `cos a, sin a`), then the torso
    /// height, then every joint velocity: 14 + 1 + 9 numbers.
    fn state_observation(&self, physics: &Physics, out: &mut Vec<f32>) {
        out.clear();
        for m in &physics.xmat()[1..] {
            out.push(m[0] as f32);
            out.push(m[2] as f32);
        }
        out.push(Self::torso_height(physics) as f32);
        out.extend(physics.qvel().iter().map(|&v| v as f32));
    }

    fn reward(&self, physics: &Physics) -> f64 {
        Self::reward_of(
            Self::torso_height(physics),
            Self::torso_upright(physics),
            Self::horizontal_velocity(physics),
        )
    }
}
