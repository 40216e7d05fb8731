//! Cheetah run, the DeepMind Control Suite's `cheetah/run` on the suite's own model
//! (`cheetah.xml`): a planar half-cheetah with six motorised leg joints must run forward (+x);
//! the dense reward grows linearly with the forward speed of its centre of mass and saturates
//! at 10 m/s.

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
use rand::rngs::StdRng;

use super::control_step;
use super::randomize::uniform;
use super::task::element_id as id;
use super::task::{ModelSource, Task};
use super::tolerance::linear_tolerance;
use crate::render::Physics;

/// The forward speed (m/s) from which the reward is 1.
pub const RUN_SPEED: f64 = 10.0;

/// The model's total mass (kg), which the model file sets with the compiler's `settotalmass`.
pub const TOTAL_MASS: f64 = 14.0;

/// Physics steps run with zero control at reset so that the cheetah drops onto the ground and
/// settles (2 s).
pub const SETTLE_STEPS: usize = 200;

/// `cheetah_run`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Cheetah;

impl Cheetah {
    /// The forward (x) velocity of the whole cheetah's centre of mass (m/s), from the torso's
    /// `subtreelinvel` sensor (not the torso's own velocity `qvel[rootx]`).
    pub fn speed(physics: &Physics) -> f64 {
        let model = physics.model();
        let sensor = id(model, MjtObjBase::mjOBJ_SENSOR, "torso_subtreelinvel");
        physics.sensordata()[model.sensor_adr()[sensor] as usize]
    }

    /// The reward for a forward speed: `speed / 10` between 0 and 10 m/s, 1 from 10 m/s on, 0
    /// when standing or going backwards (a linear tolerance with bounds (10, inf), margin 10
    /// and value 0 at the margin).
    pub fn reward_of(speed: f64) -> f64 {
        linear_tolerance(speed, RUN_SPEED, f64::INFINITY, RUN_SPEED, 0.0)
    }
}

impl Task for Cheetah {
    fn name(&self) -> &'static str {
        "cheetah_run"
    }

    fn model(&self) -> ModelSource {
        ModelSource::Suite("cheetah.xml")
    }

    /// `side`: looks at the cheetah from its right and follows its centre of mass.
    fn camera(&self) -> &'static str {
        "side"
    }

    /// Action repeat 4 from pixels, as PlaNet, CURL, DrQ and SAC-AE use (Dreamer and DrQ-v2
    /// use 2), and 2 from state.
    fn default_action_repeat(&self, pixels: bool) -> usize {
        if pixels { 4 } else { 2 }
    }

    /// The model file scales the masses to [`TOTAL_MASS`] with the compiler's `settotalmass`,
    /// which the pinned MuJoCo still applies (with a deprecation warning). Should a MuJoCo
    /// ignore it, the same scaling is done here on the compiled model, as the warning advises:
    /// `mj_setTotalmass`, then `mj_setConst` for the constants that depend on the masses.
    fn prepare_model(&self, model: &mut MjModel) {
        if (model.totalmass() - TOTAL_MASS).abs() > 1e-9 * TOTAL_MASS {
            model.set_totalmass(TOTAL_MASS);
            MjData::new(&mut *model).set_const();
        }
    }

    fn state_dim(&self) -> usize {
        17
    }

    /// Each limited joint (the six leg joints) uniform over its range, in joint order, with
    /// the root level at its model position; then [`SETTLE_STEPS`] physics steps with zero
    /// control, so that the cheetah drops and comes to rest in a random pose, and the clock
    /// set back to 0. (dm_control's first settling step uses the kinematics of the pose before
    /// the joints were drawn; here forward kinematics runs first, which after 2 s of settling
    /// makes no practical difference.)
    fn initialize_episode(&self, physics: &mut Physics, rng: &mut StdRng) {
        let njnt = physics.model().njnt() as usize;
        for j in 0..njnt {
            let model = physics.model();
            if !model.jnt_limited()[j] {
                continue;
            }
            let [low, high] = model.jnt_range()[j];
            let adr = model.jnt_qposadr()[j] as usize;
            physics.qpos_mut()[adr] = uniform(rng, low, high);
        }
        physics.ctrl_mut().fill(0.0);
        physics.forward();
        control_step(physics, SETTLE_STEPS);
        physics.set_time(0.0);
    }

    /// Every joint position except `rootx` (so that the state does not change with the
    /// distance travelled), then every joint velocity, `rootx`'s included: 8 + 9 numbers.
    fn state_observation(&self, physics: &Physics, out: &mut Vec<f32>) {
        let model = physics.model();
        let rootx = model.jnt_qposadr()[id(model, MjtObjBase::mjOBJ_JOINT, "rootx")] as usize;
        out.clear();
        out.extend(
            physics
                .qpos()
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != rootx)
                .map(|(_, &q)| q as f32),
        );
        out.extend(physics.qvel().iter().map(|&v| v as f32));
    }

    fn reward(&self, physics: &Physics) -> f64 {
        Self::reward_of(Self::speed(physics))
    }
}
