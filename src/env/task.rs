//! The task interface and the registry of tasks by name. A new MuJoCo task is a model (one of
//! the Control Suite's files, or MJCF in assets/) and a file implementing [`Task`], registered
//! in [`TASKS`].

use std::path::PathBuf;

use rand::rngs::StdRng;

use super::EnvError;
use super::ball_in_cup::BallInCup;
use super::cartpole::Cartpole;
use super::cheetah::Cheetah;
use super::finger::Finger;
use super::pendulum::Pendulum;
use super::reacher::Reacher;
use super::walker::Walker;
use crate::render::Physics;

/// Where a task's MJCF model comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelSource {
    /// MJCF text compiled into the program (from assets/).
    Embedded(&'static str),
    /// A file of the Control Suite's model directory ([`suite_dir`]), loaded with MuJoCo's
    /// file loader so that its `common/` includes resolve.
    Suite(&'static str),
}

/// The id of the element of `kind` named `name` in a task's model. The tasks' models are pinned
/// files, so a missing name is a broken installation: it panics naming the element.
pub(crate) fn element_id(
    model: &mujoco_rs::prelude::MjModel,
    kind: mujoco_rs::wrappers::mj_model::MjtObjBase,
    name: &str,
) -> usize {
    model
        .name_to_id(kind, name)
        .unwrap_or_else(|| panic!("the task's model has no {kind:?} named '{name}'"))
}

/// The directory of the Control Suite's model files: `$DDPG_PIXELS_SUITE` if set, else the one
/// `scripts/setup-deps` installed when this program was built (the dm_control wheel's
/// `suite/` folder, version pinned there).
pub fn suite_dir() -> Option<PathBuf> {
    std::env::var_os("DDPG_PIXELS_SUITE")
        .map(PathBuf::from)
        .or_else(|| option_env!("DDPG_PIXELS_SUITE_DIR").map(PathBuf::from))
}

/// The dm_control release whose Control Suite files the tasks load (`scripts/setup-deps`
/// installs the same one).
pub const SUITE_VERSION: &str = "1.0.52";

/// SHA-256 of every Control Suite file the tasks load (each task's model and the `common/`
/// files they all include), as the dm_control wheel ships them, in `sha256sum` format.
const SUITE_SHA256: &str = include_str!("../../assets/dmc-suite-1.0.52.sha256");

/// Environment variable that lets the tasks load suite files that differ from dm_control's.
pub const SUITE_UNCHECKED_VAR: &str = "DDPG_PIXELS_SUITE_UNCHECKED";

/// The pinned SHA-256 of a suite file (a path relative to the suite folder), if it has one.
pub fn suite_sha256(file: &str) -> Option<&'static str> {
    SUITE_SHA256.lines().find_map(|l| {
        let (hash, name) = l.split_once("  ")?;
        (name == file).then_some(hash)
    })
}

/// Checks that `file` of the suite folder `dir`, and the `common/` files every suite model
/// includes, are dm_control's own bytes, so a task runs dm_control's model and look exactly. A
/// file edited in place (a copy changed for an experiment) is refused with the name of the
/// file; `DDPG_PIXELS_SUITE_UNCHECKED=1` allows it.
pub fn verify_suite_files(dir: &std::path::Path, file: &str) -> Result<(), String> {
    use sha2::Digest;
    let pinned: Vec<(&str, &str)> = SUITE_SHA256
        .lines()
        .filter_map(|l| l.split_once("  "))
        .filter(|(_, n)| *n == file || n.starts_with("common/"))
        .collect();
    if !pinned.iter().any(|(_, n)| *n == file) {
        return Err(format!(
            "{file} is not one of the pinned dm_control {SUITE_VERSION} suite files"
        ));
    }
    for (expected, name) in pinned {
        let path = dir.join(name);
        let bytes = std::fs::read(&path).map_err(|e| {
            format!(
                "{}: {e} (run scripts/setup-deps, or set DDPG_PIXELS_SUITE to dm_control's \
                 suite/ folder)",
                path.display()
            )
        })?;
        let got: String = sha2::Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        if got != expected {
            return Err(format!(
                "{} is not dm_control {SUITE_VERSION}'s file (SHA-256 {got}, expected \
                 {expected}): run scripts/setup-deps to restore the suite's models, or set \
                 {SUITE_UNCHECKED_VAR}=1 to run on the changed file",
                path.display()
            ));
        }
    }
    Ok(())
}

/// A control task on a MuJoCo model: reset distribution, reward, state observation.
pub trait Task: Send {
    /// The registry name, e.g. `cartpole_swingup`.
    fn name(&self) -> &'static str;
    /// The MJCF model.
    fn model(&self) -> ModelSource;
    /// The camera pixel agents see.
    fn camera(&self) -> &'static str {
        "fixed"
    }
    /// Physics steps per control step (dm_control's `n_sub_steps`): the control is held and
    /// the reward and observation are read once, at the end of the control step.
    fn sub_steps(&self) -> usize {
        1
    }
    /// Episode length in control steps, the env steps papers count (the time limit; not a
    /// terminal state). Each control step runs [`Task::sub_steps`] physics steps.
    fn episode_env_steps(&self) -> usize {
        1000
    }
    /// The action repeat of the `default` preset: the one the pixel-RL literature uses on
    /// this task (PlaNet, DrQ), and for state a finer one.
    fn default_action_repeat(&self, pixels: bool) -> usize {
        if pixels { 8 } else { 2 }
    }
    /// Changes the task makes to its model once, after loading and before the first reset
    /// (e.g. finger's spinner damping, a hidden site's size). Nothing by default.
    fn prepare_model(&self, _model: &mut mujoco_rs::prelude::MjModel) {}
    /// Length of the state observation.
    fn state_dim(&self) -> usize;
    /// Sample the initial state (physics was reset to the model's defaults before).
    fn initialize_episode(&self, physics: &mut Physics, rng: &mut StdRng);
    /// Write the state observation into `out` (cleared first).
    fn state_observation(&self, physics: &Physics, out: &mut Vec<f32>);
    /// The reward of the current state, computed after a physics step.
    fn reward(&self, physics: &Physics) -> f64;
}

type Maker = fn() -> Box<dyn Task>;

/// All registered tasks: (name, constructor, one-line description).
pub const TASKS: &[(&str, Maker, &str)] = &[
    (
        "cartpole_swingup",
        || Box::new(Cartpole::new(true, false)),
        "swing the pole up from hanging and balance it (dense reward)",
    ),
    (
        "cartpole_balance",
        || Box::new(Cartpole::new(false, false)),
        "keep the near-upright pole balanced (dense reward)",
    ),
    (
        "cartpole_swingup_sparse",
        || Box::new(Cartpole::new(true, true)),
        "swing-up, reward 1 only when upright and centred",
    ),
    (
        "cartpole_balance_sparse",
        || Box::new(Cartpole::new(false, true)),
        "balance, reward 1 only when upright and centred",
    ),
    (
        "reacher_easy",
        || Box::new(Reacher::easy()),
        "put a two-link arm's fingertip on a 5 cm target placed at random (sparse)",
    ),
    (
        "reacher_hard",
        || Box::new(Reacher::hard()),
        "reacher with a 1.5 cm target (sparse)",
    ),
    (
        "ball_in_cup_catch",
        || Box::new(BallInCup),
        "swing a ball on a string up into a cup moved by two sprung slides (sparse)",
    ),
    (
        "finger_spin",
        || Box::new(Finger),
        "flick a hinged bar with a two-link finger so it keeps spinning fast one way (sparse)",
    ),
    (
        "cheetah_run",
        || Box::new(Cheetah),
        "run a planar half-cheetah forward; reward rises linearly to 1 at 10 m/s",
    ),
    (
        "walker_walk",
        || Box::new(Walker),
        "keep a planar biped tall and upright and walk it forward at 1 m/s or more",
    ),
    (
        "pendulum_swingup",
        || Box::new(Pendulum),
        "swing a torque-limited pendulum up and hold it within 8 degrees of upright (sparse)",
    ),
];

/// The registered task names.
pub fn task_names() -> Vec<&'static str> {
    TASKS.iter().map(|t| t.0).collect()
}

/// Make a task by name; an unknown name lists the known ones.
pub fn make_task(name: &str) -> Result<Box<dyn Task>, EnvError> {
    TASKS
        .iter()
        .find(|t| t.0 == name)
        .map(|t| (t.1)())
        .ok_or_else(|| EnvError::UnknownTask {
            name: name.to_string(),
            known: task_names().join(", "),
        })
}
