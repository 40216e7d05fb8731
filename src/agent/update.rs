//! One update of the agent: a batch uploaded (and augmented), the TD target, the critic's
//! step on it, the actor's step on the critic's first head, and the soft target updates.

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::params::ParamSet;
use super::{Agent, AgentError, Obs, ObsSpec, augment};
use crate::replay::Batch;

/// Losses and mean Q of one update (NaN where not fetched or not computed this update).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Critic MSE (summed over twin heads); `None` when the update skipped the critic or the
    /// stats were not fetched.
    pub critic_loss: Option<f32>,
    /// `-mean Q(s, mu(s))` (plus the pre-tanh penalty); `None` on updates where the actor is
    /// delayed (`policy_delay > 1`) or the stats were not fetched.
    pub actor_loss: Option<f32>,
    /// Mean of the first critic's Q(s, a) over the batch; `None` with the critic loss.
    pub q_mean: Option<f32>,
}

impl UpdateStats {
    fn none() -> Self {
        UpdateStats {
            critic_loss: None,
            actor_loss: None,
            q_mean: None,
        }
    }
}

/// Which parts of an update to run (see [`Agent::update_parts`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UpdateParts {
    /// Critic (and critic encoder) gradient step.
    pub critic: bool,
    /// Actor (and actor encoder, if separate) gradient step.
    pub actor: bool,
    /// Soft target updates of every group.
    pub targets: bool,
}

/// A batch uploaded to the device.
pub(super) struct Prepared {
    /// Batch size.
    n: i64,
    /// `augment_m` shifted copies of the observations, one after the other (`m * n` rows).
    obs: Tensor,
    /// `augment_k` shifted copies of the next observations (`k * n` rows).
    next_obs: Tensor,
    reward: Tensor,
    discount: Tensor,
    action: Tensor,
    target_noise: Option<Tensor>,
}

/// What a critic step leaves for the rest of the update.
pub(super) struct CriticStep {
    /// The critic loss (summed over twin heads), detached.
    loss: Tensor,
    /// Mean of the first head's Q(s, a).
    q_mean: Tensor,
    /// The critic encoder's (conv output, features) of the observations, detached, which the
    /// actor step reuses.
    features: (Tensor, Tensor),
}

impl Agent {
    /// One gradient update of critic (and encoder), actor and targets; fetches the stats (one
    /// host sync). See [`Agent::update_with`].
    pub fn update(&mut self, batch: &Batch, step: u64) -> Result<UpdateStats, AgentError> {
        self.update_with(batch, step, true)
    }

    pub(super) fn check_batch(&self, batch: &Batch) -> Result<(), AgentError> {
        let n = batch.size;
        let a = self.action_dim;
        if n == 0 {
            return Err(AgentError::Shape("empty batch".into()));
        }
        if self.cfg.batch_norm && n < 2 {
            return Err(AgentError::Shape(
                "batch norm needs batches of at least 2".into(),
            ));
        }
        let chk = |what: &str, got: usize, want: usize| {
            if got != want {
                Err(AgentError::Shape(format!(
                    "batch.{what}: expected {want} values, got {got}"
                )))
            } else {
                Ok(())
            }
        };
        chk("action", batch.action.len(), n * a)?;
        chk("reward", batch.reward.len(), n)?;
        chk("discount", batch.discount.len(), n)?;
        let m = n * self.obs.numel();
        for (what, o) in [("obs", &batch.obs), ("next_obs", &batch.next_obs)] {
            if !o.view().is_kind_of(self.obs) {
                return Err(AgentError::Shape(format!(
                    "batch.{what}: expected {} observations, got {}",
                    self.obs.kind_name(),
                    o.view().kind_name()
                )));
            }
            chk(what, o.len(), m)?;
        }
        Ok(())
    }

    /// One update. `fetch_stats = false` skips copying the losses to the host (the returned
    /// stats are `None`), so on CUDA the update runs without any host synchronisation.
    pub fn update_with(
        &mut self,
        batch: &Batch,
        step: u64,
        fetch_stats: bool,
    ) -> Result<UpdateStats, AgentError> {
        let actor_turn = (self.updates + 1).is_multiple_of(self.cfg.policy_delay);
        let parts = UpdateParts {
            critic: true,
            actor: actor_turn,
            targets: actor_turn,
        };
        self.update_parts(batch, step, parts, fetch_stats)
    }

    /// Uploads a batch: (obs, next_obs, reward, discount, action, target noise), augmenting
    /// pixels when configured. Draws from the RNG exactly as an update does.
    pub(super) fn prepare(&mut self, batch: &Batch, step: u64) -> Result<Prepared, AgentError> {
        self.check_batch(batch)?;
        let n = batch.size;
        let b = n as i64;
        let a = self.action_dim as i64;
        let dev = self.device;
        let (obs, next_obs) = match (self.obs, &batch.obs, &batch.next_obs) {
            (
                ObsSpec::Pixels {
                    channels,
                    height,
                    width,
                },
                Obs::Pixels(obs),
                Obs::Pixels(next_obs),
            ) if self.cfg.augment => {
                let pad = self.cfg.augment_pad;
                let (m, k) = (self.cfg.augment_m, self.cfg.augment_k);
                let dims = [n, channels, height, width];
                // Copy i of the observations, then copy i of the next ones: with one copy of
                // each, the draws of one shift per image, observations first.
                let (mut os, mut ns) = (Vec::with_capacity(m), Vec::with_capacity(k));
                for i in 0..m.max(k) {
                    if i < m {
                        let sh = augment::draw_shifts(&mut self.rng, n, pad);
                        os.push(augment::random_shift_tensor(obs, dims, &sh, pad, dev));
                    }
                    if i < k {
                        let sh = augment::draw_shifts(&mut self.rng, n, pad);
                        ns.push(augment::random_shift_tensor(next_obs, dims, &sh, pad, dev));
                    }
                }
                let join = |mut v: Vec<Tensor>| {
                    if v.len() == 1 {
                        v.pop().unwrap()
                    } else {
                        Tensor::cat(&v, 0)
                    }
                };
                (join(os), join(ns))
            }
            _ => (
                self.obs_tensor(batch.obs.view(), n)?,
                self.obs_tensor(batch.next_obs.view(), n)?,
            ),
        };
        // Small per-sample inputs in one upload: reward, discount, action, target noise.
        let smoothing = self.cfg.target_noise > 0.0;
        // One draw of the smoothing noise per copy of the next observations.
        let copies = (next_obs.size()[0] / b) as usize;
        let mut small = Vec::with_capacity(n * (2 + (1 + copies) * self.action_dim));
        small.extend_from_slice(&batch.reward);
        small.extend_from_slice(&batch.discount);
        small.extend_from_slice(&batch.action);
        if smoothing {
            let sd = if self.cfg.target_noise_follows_schedule {
                self.exploration_std(step)
            } else {
                self.cfg.target_noise
            };
            let c = self.cfg.target_noise_clip;
            for _ in 0..copies * n * self.action_dim {
                small.push((sd * self.rng.normal()).clamp(-c, c) as f32);
            }
        }
        let small = Tensor::from_slice(&small).to_device(dev);
        let kb = copies as i64 * b;
        Ok(Prepared {
            n: b,
            obs,
            next_obs,
            reward: small.narrow(0, 0, b).view([b, 1]),
            discount: small.narrow(0, b, b).view([b, 1]),
            action: small.narrow(0, 2 * b, b * a).view([b, a]),
            target_noise: smoothing.then(|| small.narrow(0, 2 * b + b * a, kb * a).view([kb, a])),
        })
    }

    /// `y = reward_scale * r + discount * min_i Q'_i(s', clamp(mu'(s') + noise))`, no graph;
    /// with several shifted copies of `s'` (`augment_k`), the mean over them of the second term.
    pub(super) fn target_of(&self, p: &Prepared) -> Tensor {
        tch::no_grad(|| {
            let (nconv, nf) =
                self.encoder
                    .forward_both(&self.encoder_params.target, &p.next_obs, false);
            let nfa = match &self.actor_encoder_params {
                Some(g) => self.encoder.forward(&g.target, &p.next_obs, false),
                None => self.actor_input((nconv, nf.shallow_clone())),
            };
            let mut na = self
                .actor
                .forward(&self.actor_params.target, &nfa, None, false);
            if let Some(t) = &p.target_noise {
                na = (na + t).clamp(-1.0, 1.0);
            }
            let qs = self.critic.all(&self.critic_params.target, &nf, &na, false);
            let mut tq = qs
                .iter()
                .skip(1)
                .fold(qs[0].shallow_clone(), |m, q| m.minimum(q));
            let copies = tq.size()[0] / p.n;
            if copies > 1 {
                tq = tq.view([copies, p.n, 1]).mean_dim(0, false, Kind::Float);
            }
            &p.reward * self.cfg.reward_scale + &p.discount * tq
        })
    }

    /// The TD targets the next update would regress on (one per sample; consumes RNG draws
    /// like an update does). For tests and diagnostics.
    pub fn td_target(&mut self, batch: &Batch, step: u64) -> Result<Vec<f32>, AgentError> {
        Ok(self.td_target_with_noise(batch, step)?.0)
    }

    /// [`Agent::td_target`] and the target smoothing noise it drew, `augment_k * n *
    /// action_dim` clipped values added to mu'(s') of each copy of s' in turn (empty without
    /// smoothing). For tests that recompute the target.
    pub fn td_target_with_noise(
        &mut self,
        batch: &Batch,
        step: u64,
    ) -> Result<(Vec<f32>, Vec<f32>), AgentError> {
        let p = self.prepare(batch, step)?;
        let y = self.target_of(&p);
        let noise = match &p.target_noise {
            Some(t) => Vec::try_from(t.to_device(Device::Cpu).reshape([-1]))?,
            None => Vec::new(),
        };
        Ok((Vec::try_from(y.to_device(Device::Cpu).view([-1]))?, noise))
    }

    /// An update with chosen parts: the critic (and its encoder) step, the actor step, the soft
    /// target update. [`Agent::update_with`] picks them from `policy_delay`; calling the parts
    /// separately is for tests of gradient routing.
    #[doc(hidden)]
    pub fn update_parts(
        &mut self,
        batch: &Batch,
        step: u64,
        parts: UpdateParts,
        fetch_stats: bool,
    ) -> Result<UpdateStats, AgentError> {
        let p = self.prepare(batch, step)?;
        let critic = parts.critic.then(|| self.critic_step(&p));
        self.updates += 1;
        let (closs, q_mean, feat) = match critic {
            Some(c) => (Some(c.loss), Some(c.q_mean), Some(c.features)),
            None => (None, None, None),
        };
        let aloss = parts.actor.then(|| self.actor_step(&p, feat));
        if parts.targets {
            self.soft_update_targets();
        }

        if !fetch_stats {
            return Ok(UpdateStats::none());
        }
        // One host copy for all the stats that were computed.
        let have = [closs.is_some(), aloss.is_some(), q_mean.is_some()];
        let computed: Vec<Tensor> = [closs, aloss, q_mean].into_iter().flatten().collect();
        let mut v = if computed.is_empty() {
            Vec::new()
        } else {
            Vec::<f32>::try_from(Tensor::stack(&computed, 0).to_device(Device::Cpu))?
        }
        .into_iter();
        let mut next = |h: bool| if h { v.next() } else { None };
        Ok(UpdateStats {
            critic_loss: next(have[0]),
            actor_loss: next(have[1]),
            q_mean: next(have[2]),
        })
    }

    /// The critic's gradient step (critic and its encoder) on the TD target of `p`.
    pub(super) fn critic_step(&mut self, p: &Prepared) -> CriticStep {
        let mut y = self.target_of(p);
        let (conv, f) = self
            .encoder
            .forward_both(&self.encoder_params.online, &p.obs, true);
        // Several shifted copies of the observations (`augment_m`): each copy regresses on the
        // same target with the same action.
        let copies = p.obs.size()[0] / p.n;
        let action = if copies > 1 {
            y = y.repeat([copies, 1]);
            p.action.repeat([copies, 1])
        } else {
            p.action.shallow_clone()
        };
        let qs = self
            .critic
            .all(&self.critic_params.online, &f, &action, true);
        let mut loss = qs[0].mse_loss(&y, tch::Reduction::Mean);
        for q in &qs[1..] {
            loss += q.mse_loss(&y, tch::Reduction::Mean);
        }
        let q_mean = qs[0].detach().mean(Kind::Float);
        let mut g = ParamSet::flat_grad_of(
            &loss,
            &[&self.encoder_params.online, &self.critic_params.online],
        )
        .into_iter();
        let (ge, gc) = (g.next().flatten(), g.next().flatten());
        self.encoder_params.step(ge);
        self.critic_params.step(gc);
        // The actor reads the first copy.
        let (conv, f) = if copies > 1 {
            (conv.narrow(0, 0, p.n), f.narrow(0, 0, p.n))
        } else {
            (conv, f)
        };
        CriticStep {
            loss: loss.detach(),
            q_mean,
            features: (conv.detach(), f.detach()),
        }
    }

    /// The actor's gradient step (actor, and its own encoder if separate) on `-Q(s, mu(s))`
    /// plus the pre-tanh penalty. `features` are the critic encoder's (conv, features) of
    /// `p.obs` when the critic step computed them this update; otherwise they are computed
    /// here. Returns the (detached) loss.
    pub(super) fn actor_step(
        &mut self,
        p: &Prepared,
        features: Option<(Tensor, Tensor)>,
    ) -> Tensor {
        // The first shifted copy of the observations.
        let obs = p.obs.narrow(0, 0, p.n);
        let (conv, fd) = match features {
            Some(f) => f,
            None => tch::no_grad(|| {
                self.encoder
                    .forward_both(&self.encoder_params.online, &obs, true)
            }),
        };
        let fa = match &self.actor_encoder_params {
            Some(g) => self.encoder.forward(&g.online, &obs, true),
            None => self.actor_input((conv, fd.shallow_clone())),
        };
        let pre = self
            .actor
            .forward_pre(&self.actor_params.online, &fa, None, true);
        let mu = pre.tanh();
        let q = self.critic.q1(&self.critic_params.online, &fd, &mu, true);
        let mut loss = -q.mean(Kind::Float);
        if self.cfg.actor_pre_tanh_l2 > 0.0 {
            // Keeps the tanh out of deep saturation, where dQ/da * (1 - mu^2) vanishes but
            // Adam's normalisation still steps the actor further out (SAC v1's 1e-3 mean
            // regulariser on the pre-tanh mean).
            loss += pre.square().mean(Kind::Float) * self.cfg.actor_pre_tanh_l2;
        }
        match &mut self.actor_encoder_params {
            Some(ae) => {
                let mut g = ParamSet::flat_grad_of(&loss, &[&ae.online, &self.actor_params.online])
                    .into_iter();
                let (g1, g2) = (g.next().flatten(), g.next().flatten());
                ae.step(g1);
                self.actor_params.step(g2);
            }
            None => {
                let g = ParamSet::flat_grad_of(&loss, &[&self.actor_params.online])
                    .pop()
                    .flatten();
                self.actor_params.step(g);
            }
        }
        loss.detach()
    }

    /// Soft update of every group's target towards its online parameters, at the group's
    /// [`AgentConfig::target_rate`]: `encoder_tau` for the encoders when set, else `tau`.
    pub(super) fn soft_update_targets(&mut self) {
        let rates: Vec<f64> = self
            .groups()
            .iter()
            .map(|(name, _)| self.cfg.target_rate(name))
            .collect();
        for ((_, g), rate) in self.groups_mut().into_iter().zip(rates) {
            g.soft_update(rate);
        }
    }
}
