//! Soft actor-critic with PEARL's encoder, as the authors' `_take_step` runs it
//! (csp-reference.md 4.2): twin Q networks on `[s, a, z]` with twin targets, fixed entropy weight,
//! reward scaling, and the step order
//! encoder posterior -> critic target -> critic + KL loss -> Q and encoder Adam steps -> soft
//! target update -> policy loss through the updated, frozen critics -> policy Adam step.
//!
//! The two critics are evaluated as one batched product per layer ([`TwinMlp`]); the policy loss
//! takes gradients only with respect to the action input of the frozen critics (their weights
//! enter as constants), and the critic target runs without autodiff.

use crate::nn::rng::Rng;
use crate::nn::{
    Adam, AdamConfig, AdamState, Device, MlpInit, NamedValues, NnError, Parameters, Tensor,
    TwinMlp, soft_update, tensor2, tensor3, to_scalar,
};
use crate::pearl::encoder::ContextEncoder;
use crate::policies::Policy;

/// SAC and PEARL loss settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SacConfig {
    /// Discount gamma.
    pub discount: f32,
    /// Rewards are multiplied by this in the critic target.
    pub reward_scale: f32,
    /// Fixed entropy weight alpha.
    pub alpha: f32,
    /// Polyak rate of the target critics.
    pub soft_target_tau: f32,
    /// Weight of the KL term of the encoder loss.
    pub kl_lambda: f32,
    /// Learning rate of the policy.
    pub policy_lr: f32,
    /// Learning rate of each critic.
    pub qf_lr: f32,
    /// Learning rate of the encoder.
    pub context_lr: f32,
}

impl SacConfig {
    /// The authors' values: gamma 0.99, reward scale 5, alpha 0.2, tau 0.005, KL 0.1, lr 3e-4.
    pub fn paper() -> Self {
        Self {
            discount: 0.99,
            reward_scale: 5.0,
            alpha: 0.2,
            soft_target_tau: 0.005,
            kl_lambda: 0.1,
            policy_lr: 3e-4,
            qf_lr: 3e-4,
            context_lr: 3e-4,
        }
    }
}

/// One gradient step's data: `tasks` tasks with `rows` RL transitions and `context_rows` context
/// transitions each, all row-major and grouped by task.
#[derive(Clone, Debug, Default)]
pub struct StepBatch {
    /// Number of tasks T.
    pub tasks: usize,
    /// RL rows per task B.
    pub rows: usize,
    /// `[T * B, n]`.
    pub obs: Vec<f32>,
    /// `[T * B, A]`.
    pub actions: Vec<f32>,
    /// `[T * B]`, in the env's scale.
    pub rewards: Vec<f32>,
    /// `[T * B, n]`.
    pub next_obs: Vec<f32>,
    /// `[T * B]`, 1 for terminal.
    pub terminals: Vec<f32>,
    /// Context rows per task C.
    pub context_rows: usize,
    /// `[T * C, context_dim]`.
    pub context: Vec<f32>,
}

/// Scalar diagnostics of one step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepStats {
    /// `mean (Q1 - y)^2 + mean (Q2 - y)^2`.
    pub q_loss: f32,
    /// KL of the posteriors to the prior, summed over tasks and latent dims (before weighting).
    pub kl: f32,
    /// The policy loss, extras included.
    pub policy_loss: f32,
    /// Mean `log pi` of the policy-loss actions.
    pub log_pi: f32,
    /// Mean `min(Q1, Q2)` of the policy-loss actions.
    pub q_pi: f32,
    /// The policy's extra loss terms, in [`Policy::extra_loss_names`] order.
    pub extra: Vec<f32>,
}

/// Critics, target critics, encoder and the optimisers (the policy's optimiser included).
#[derive(Clone, Debug)]
pub struct Sac {
    cfg: SacConfig,
    obs_dim: usize,
    action_dim: usize,
    /// The twin critics.
    pub qf: TwinMlp,
    /// Their Polyak-averaged targets.
    pub qf_target: TwinMlp,
    /// The context encoder.
    pub encoder: ContextEncoder,
    q_opt: Adam,
    enc_opt: Adam,
    policy_opt: Adam,
}

/// Everything of [`Sac`] a checkpoint keeps.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SacState {
    /// Critic values.
    pub qf: Vec<NamedValues>,
    /// Target critic values.
    pub qf_target: Vec<NamedValues>,
    /// Encoder values.
    pub encoder: Vec<NamedValues>,
    /// Critic optimiser.
    pub q_opt: AdamState,
    /// Encoder optimiser.
    pub enc_opt: AdamState,
    /// Policy optimiser.
    pub policy_opt: AdamState,
}

/// Sizes of the networks.
#[derive(Clone, Debug, PartialEq)]
pub struct SacSizes {
    /// Observation size n.
    pub obs_dim: usize,
    /// Action size A.
    pub action_dim: usize,
    /// Latent size L.
    pub latent_dim: usize,
    /// Encoder input size (`2n + A + 1` with next observations, `n + A + 1` without).
    pub context_dim: usize,
    /// Hidden sizes of each critic.
    pub q_hidden: Vec<usize>,
    /// Hidden sizes of the encoder.
    pub encoder_hidden: Vec<usize>,
}

impl Sac {
    /// Builds critics (targets start as copies), encoder and optimisers for `policy`.
    pub fn new(
        cfg: SacConfig,
        sizes: &SacSizes,
        policy: &dyn Policy,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let mut q_sizes = vec![sizes.obs_dim + sizes.action_dim + sizes.latent_dim];
        q_sizes.extend_from_slice(&sizes.q_hidden);
        q_sizes.push(1);
        let qf = TwinMlp::new("qf", &q_sizes, MlpInit::RLKIT, rng, device);
        let qf_target = qf.clone();
        let encoder = ContextEncoder::new(
            sizes.context_dim,
            &sizes.encoder_hidden,
            sizes.latent_dim,
            rng,
            device,
        );
        let q_opt = Adam::for_params(AdamConfig::new(cfg.qf_lr), &qf.params());
        let enc_opt = Adam::for_params(AdamConfig::new(cfg.context_lr), &encoder.params());
        let policy_opt = Adam::for_params(AdamConfig::new(cfg.policy_lr), &policy.params());
        Self {
            cfg,
            obs_dim: sizes.obs_dim,
            action_dim: sizes.action_dim,
            qf,
            qf_target,
            encoder,
            q_opt,
            enc_opt,
            policy_opt,
        }
    }

    /// The loss settings.
    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }

    /// A snapshot for checkpoints.
    pub fn state(&self) -> SacState {
        SacState {
            qf: self.qf.snapshot(),
            qf_target: self.qf_target.snapshot(),
            encoder: self.encoder.snapshot(),
            q_opt: self.q_opt.state().clone(),
            enc_opt: self.enc_opt.state().clone(),
            policy_opt: self.policy_opt.state().clone(),
        }
    }

    /// Restores [`Sac::state`].
    pub fn load_state(&mut self, s: &SacState) -> Result<(), NnError> {
        self.qf.restore(&s.qf)?;
        self.qf_target.restore(&s.qf_target)?;
        self.encoder.restore(&s.encoder)?;
        self.q_opt.load_state(s.q_opt.clone())?;
        self.enc_opt.load_state(s.enc_opt.clone())?;
        self.policy_opt.load_state(s.policy_opt.clone())
    }

    /// `z: [T, L]` repeated to one row per transition: `[T * B, L]`.
    fn per_row(z: Tensor<2>, rows: usize) -> Tensor<2> {
        let [t, l] = z.dims();
        let z3: Tensor<3> = z.reshape([t, 1, l]).expand([t, rows, l]);
        z3.reshape([t * rows, l])
    }

    /// The critic target `y = s r + (1 - d) gamma [min Q_targ(s', a', z) - alpha log pi(a'|s')]`
    /// on the inner device, `[T * B, 1]`. Exposed for tests.
    pub fn critic_target(
        &self,
        rewards: Tensor<2>,
        terminals: Tensor<2>,
        next_obs: Tensor<2>,
        next_action: Tensor<2>,
        next_log_pi: Tensor<2>,
        z_rows: Tensor<2>,
    ) -> Tensor<2> {
        let c = &self.cfg;
        let x = Tensor::cat(vec![next_obs, next_action, z_rows], 1);
        let q = self.qf_target.forward_const(x);
        let [_, n, _] = q.dims();
        let q_min: Tensor<2> = q
            .clone()
            .narrow(0, 0, 1)
            .min_pair(q.narrow(0, 1, 1))
            .reshape([n, 1]);
        let v = q_min - next_log_pi.mul_scalar(c.alpha);
        rewards.mul_scalar(c.reward_scale)
            + terminals.neg().add_scalar(1.0) * v.mul_scalar(c.discount)
    }

    /// One meta-training gradient step on `batch`.
    pub fn step(
        &mut self,
        policy: &mut dyn Policy,
        batch: &StepBatch,
        rng: &mut Rng,
        device: &Device,
    ) -> StepStats {
        let (t, b) = (batch.tasks, batch.rows);
        let (n, a) = (self.obs_dim, self.action_dim);
        let rows = t * b;
        let inner = device.clone().inner();

        // 1. Posterior and reparameterised z for every task.
        let ctx = ContextEncoder::context_tensor(
            batch.context.clone(),
            t,
            batch.context_rows,
            self.encoder.input_dim(),
            device,
        );
        let post = self.encoder.posterior(ctx);
        let z = post.rsample(rng);
        let z_const = z.clone().inner();

        // 2-3. Critic target without gradients.
        let next_obs = tensor2(batch.next_obs.clone(), rows, n, &inner);
        let (next_a, next_lp) =
            policy.forward_target(next_obs.clone().reshape([t, b, n]), z_const.clone(), rng);
        let y = self.critic_target(
            tensor2(batch.rewards.clone(), rows, 1, &inner),
            tensor2(batch.terminals.clone(), rows, 1, &inner),
            next_obs,
            next_a.reshape([rows, a]),
            next_lp.reshape([rows, 1]),
            Self::per_row(z_const.clone(), b),
        );
        let y: Tensor<3> = y.autodiff().reshape([1, rows, 1]);

        // 4-5. Critic loss (z not detached: it trains the encoder) plus the weighted KL.
        let obs = tensor2(batch.obs.clone(), rows, n, device);
        let act = tensor2(batch.actions.clone(), rows, a, device);
        let x = Tensor::cat(vec![obs.clone(), act, Self::per_row(z.clone(), b)], 1);
        let q = self.qf.forward(x);
        let q_loss = (q - y).powi_scalar(2).mean().mul_scalar(2.0);
        let kl = post.kl_to_prior();
        let total = q_loss.clone() + kl.clone().mul_scalar(self.cfg.kl_lambda);
        let grads = total.backward();
        self.q_opt.step(self.qf.params_mut(), &grads, None);
        self.enc_opt.step(self.encoder.params_mut(), &grads, None);
        drop(grads);
        soft_update(&mut self.qf_target, &self.qf, self.cfg.soft_target_tau);

        // 6. Policy loss through the updated critics, frozen (gradients reach the action only).
        let z_det = z.detach();
        let out = policy.forward_train(obs.clone().reshape([t, b, n]), z_det.clone(), rng);
        let s = out.samples;
        let obs_rep = if s == 1 { obs } else { obs.repeat_dim(0, s) };
        let z_rows = Self::per_row(z_det, b);
        let z_rep = if s == 1 {
            z_rows
        } else {
            z_rows.repeat_dim(0, s)
        };
        let act_pi: Tensor<2> = out.action.reshape([s * rows, a]);
        let q_pi = self
            .qf
            .forward_const(Tensor::cat(vec![obs_rep, act_pi, z_rep], 1));
        let q_pi_min: Tensor<2> = q_pi
            .clone()
            .narrow(0, 0, 1)
            .min_pair(q_pi.narrow(0, 1, 1))
            .reshape([s * rows, 1]);
        let log_pi: Tensor<2> = out.log_prob.reshape([s * rows, 1]);
        let mut loss = (log_pi.clone().mul_scalar(self.cfg.alpha) - q_pi_min.clone()).mean();
        let mut extra = Vec::with_capacity(out.extra_losses.len());
        for e in out.extra_losses {
            extra.push(to_scalar(e.clone()));
            loss = loss + e;
        }
        let grads = loss.backward();
        let clip = policy.grad_clip();
        self.policy_opt.step(policy.params_mut(), &grads, clip);

        StepStats {
            q_loss: to_scalar(q_loss),
            kl: to_scalar(kl),
            policy_loss: to_scalar(loss),
            log_pi: to_scalar(log_pi.mean()),
            q_pi: to_scalar(q_pi_min.mean()),
            extra,
        }
    }

    /// Builds a rank-3 `[T, B, n]` tensor (helper for callers assembling batches).
    pub fn grouped(values: Vec<f32>, t: usize, b: usize, n: usize, device: &Device) -> Tensor<3> {
        tensor3(values, [t, b, n], device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::seeded;
    use crate::nn::{infer_device, to_vec, train_device};
    use crate::policies::pearl_mlp::{PearlMlpConfig, PearlMlpPolicy};

    fn tiny() -> (Sac, PearlMlpPolicy) {
        let dev = train_device();
        let mut rng = seeded(0, 0);
        let pcfg = PearlMlpConfig {
            obs_dim: 2,
            action_dim: 1,
            latent_dim: 2,
            hidden: vec![8],
            mean_reg: 1e-3,
            std_reg: 1e-3,
        };
        let policy = PearlMlpPolicy::new(pcfg, &mut rng, &dev);
        let sizes = SacSizes {
            obs_dim: 2,
            action_dim: 1,
            latent_dim: 2,
            context_dim: 6,
            q_hidden: vec![8],
            encoder_hidden: vec![8],
        };
        (
            Sac::new(SacConfig::paper(), &sizes, &policy, &mut rng, &dev),
            policy,
        )
    }

    #[test]
    fn critic_target_formula() {
        let (sac, _) = tiny();
        let dev = infer_device();
        let next_obs = tensor2(vec![0.1, 0.2, -0.3, 0.4], 2, 2, &dev);
        let next_a = tensor2(vec![0.5, -0.5], 2, 1, &dev);
        let lp = tensor2(vec![-1.0, 0.5], 2, 1, &dev);
        let z = tensor2(vec![0.0, 1.0, 1.0, 0.0], 2, 2, &dev);
        let y = to_vec(sac.critic_target(
            tensor2(vec![1.0, 2.0], 2, 1, &dev),
            tensor2(vec![0.0, 1.0], 2, 1, &dev),
            next_obs.clone(),
            next_a.clone(),
            lp,
            z.clone(),
        ));
        // By hand: min over the two target critics, row by row.
        let q = to_vec(
            sac.qf_target
                .forward_const(Tensor::cat(vec![next_obs, next_a, z], 1)),
        );
        let qmin0 = q[0].min(q[2]);
        let log_pi0 = -1.0;
        let expect0 = 5.0 * 1.0 + 0.99 * (qmin0 - 0.2 * log_pi0);
        assert!((y[0] - expect0).abs() < 1e-5, "{} vs {expect0}", y[0]);
        // Terminal row: only the scaled reward.
        assert!((y[1] - 10.0).abs() < 1e-6);
    }

    #[test]
    fn a_step_changes_all_networks_and_moves_targets_by_tau() {
        let (mut sac, mut policy) = tiny();
        let dev = train_device();
        let mut rng = seeded(5, 0);
        let (t, b, c) = (2, 4, 3);
        let nr = |rng: &mut Rng, k| crate::nn::rng::normals(rng, k);
        let batch = StepBatch {
            tasks: t,
            rows: b,
            obs: nr(&mut rng, t * b * 2),
            actions: nr(&mut rng, t * b).iter().map(|x| x.tanh()).collect(),
            rewards: nr(&mut rng, t * b),
            next_obs: nr(&mut rng, t * b * 2),
            terminals: vec![0.0; t * b],
            context_rows: c,
            context: nr(&mut rng, t * c * 6),
        };
        let q0 = sac.qf.snapshot();
        let qt0 = sac.qf_target.snapshot();
        let e0 = sac.encoder.snapshot();
        let p0 = policy.snapshot();
        let stats = sac.step(&mut policy, &batch, &mut rng, &dev);
        assert!(stats.q_loss.is_finite() && stats.policy_loss.is_finite() && stats.kl >= 0.0);
        assert_ne!(q0, sac.qf.snapshot());
        assert_ne!(e0, sac.encoder.snapshot());
        assert_ne!(p0, policy.snapshot());
        // target = (1 - tau) old_target + tau new_q, and old_target == old_q.
        let q1 = sac.qf.snapshot();
        let qt1 = sac.qf_target.snapshot();
        for ((a, b), c) in qt0.iter().zip(&qt1).zip(&q1) {
            for i in 0..a.values.len() {
                let expect = 0.995 * a.values[i] + 0.005 * c.values[i];
                assert!((b.values[i] - expect).abs() < 1e-6);
            }
        }
    }
}

#[cfg(test)]
mod layout_tests {
    use super::*;
    use crate::nn::{tensor2, to_vec, train_device};

    #[test]
    fn per_row_repeats_each_task_latent_in_task_major_order() {
        let dev = train_device();
        let z = tensor2(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3, 2, &dev);
        let r = to_vec(Sac::per_row(z, 2));
        assert_eq!(
            r,
            vec![1.0, 2.0, 1.0, 2.0, 3.0, 4.0, 3.0, 4.0, 5.0, 6.0, 5.0, 6.0]
        );
    }
}
