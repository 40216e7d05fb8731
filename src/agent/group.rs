//! A parameter group: online parameters, their soft-updated target copy and their Adam
//! state.

use tch::Tensor;

use super::AgentConfig;
use super::optim::Adam;
use super::params::ParamSet;

/// Online network, its soft-updated target and its optimiser.
pub struct ParamGroup {
    /// Trained parameters.
    pub online: ParamSet,
    /// Target copy.
    pub target: ParamSet,
    /// Adam state for `online`.
    pub adam: Adam,
}

impl ParamGroup {
    pub(super) fn new(online: ParamSet, lr: f64, cfg: &AgentConfig, wd: f64) -> Self {
        let target = online.target_copy();
        let adam = Adam::new(
            &online.data,
            lr,
            cfg.adam_beta1,
            cfg.adam_beta2,
            cfg.adam_eps,
            wd,
        );
        ParamGroup {
            online,
            target,
            adam,
        }
    }

    pub(super) fn step(&mut self, grad: Option<Tensor>) {
        if let Some(g) = grad {
            self.adam.step(&self.online.data, g);
        }
    }

    pub(super) fn soft_update(&mut self, tau: f64) {
        self.target.soft_update_from(&self.online, tau);
    }
}
