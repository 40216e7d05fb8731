//! dm_control's initial-state randomizers, shared by the tasks whose resets draw joint
//! positions.

use mujoco_rs::prelude::MjtJoint;
use rand::Rng;
use rand::rngs::StdRng;

use crate::render::Physics;

/// A draw uniform in `[low, high)`, or `low` when the range is empty.
pub(crate) fn uniform(rng: &mut StdRng, low: f64, high: f64) -> f64 {
    if high > low {
        rng.random_range(low..high)
    } else {
        low
    }
}

/// dm_control's `randomizers.randomize_limited_and_rotational_joints` for hinge and slide
/// joints: in joint order, each limited joint gets one draw uniform over its range, and each
/// unlimited hinge one draw uniform over `[-pi, pi)`; unlimited slides keep their positions and
/// use no draw. Ball and free joints (none in the models that use this) are left as they are.
pub fn randomize_limited_and_rotational_joints(physics: &mut Physics, rng: &mut StdRng) {
    let pi = std::f64::consts::PI;
    let njnt = physics.model().njnt() as usize;
    for j in 0..njnt {
        let model = physics.model();
        let [low, high] = model.jnt_range()[j];
        let adr = model.jnt_qposadr()[j] as usize;
        let value = match (model.jnt_type()[j], model.jnt_limited()[j]) {
            (MjtJoint::mjJNT_HINGE | MjtJoint::mjJNT_SLIDE, true) => uniform(rng, low, high),
            (MjtJoint::mjJNT_HINGE, false) => uniform(rng, -pi, pi),
            _ => continue,
        };
        physics.qpos_mut()[adr] = value;
    }
}
