//! Soft actor-critic with PEARL's encoder, as the authors' `_take_step` runs it
//! (docs/design.md section 9.2): twin Q networks on `[s, a, z]` with twin targets, fixed entropy weight,
//! reward scaling, and the step order
//! encoder posterior -> critic target -> critic + KL loss -> Q and encoder Adam steps -> soft
//! target update -> policy loss through the updated, frozen critics -> policy Adam step.
//!
//! The two critics are a two-member [`Ensemble`] on a shared input, one batched product per
//! layer; the policy loss
//! takes gradients only with respect to the action input of the frozen critics (their weights
//! enter as constants), and the critic target runs without autodiff.

use crate::config::{ConfigError, check};
use crate::nn::rng::Rng;
use crate::nn::{
    Adam, AdamConfig, AdamState, Device, Ensemble, MlpInit, NamedValues, NnError, Parameters,
    Tensor, soft_update, tensor1, tensor2, to_scalar,
};
use crate::pearl::buffer::Batch;
use crate::pearl::encoder::{ContextEncoder, EncoderConfig};
use crate::policies::{PolicySizes, TrainPolicy};

/// Section `[sac]`: the critics and the SAC losses (the authors' values by default).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden sizes of each critic.
    pub q_hidden: Vec<usize>,
    /// Discount gamma.
    pub discount: f32,
    /// Rewards are multiplied by this in the critic target.
    pub reward_scale: f32,
    /// Fixed entropy weight alpha.
    pub alpha: f32,
    /// Polyak rate of the target critics.
    pub soft_target_tau: f32,
    /// Learning rate of the policy.
    pub policy_lr: f32,
    /// Learning rate of each critic.
    pub qf_lr: f32,
}

impl Default for SacConfig {
    /// gamma 0.99, reward scale 5, alpha 0.2, tau 0.005, learning rates 3e-4, critics 300 x 3.
    fn default() -> Self {
        Self {
            q_hidden: vec![300, 300, 300],
            discount: 0.99,
            reward_scale: 5.0,
            alpha: 0.2,
            soft_target_tau: 0.005,
            policy_lr: 3e-4,
            qf_lr: 3e-4,
        }
    }
}

impl SacConfig {
    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::sizes("sac.q_hidden", &self.q_hidden)?;
        let d = self.discount;
        check::real("sac.discount", d, "in [0, 1]", (0.0..=1.0).contains(&d))?;
        let r = self.reward_scale;
        check::real("sac.reward_scale", r, "> 0", r > 0.0)?;
        check::real("sac.alpha", self.alpha, ">= 0", self.alpha >= 0.0)?;
        let tau = self.soft_target_tau;
        check::real(
            "sac.soft_target_tau",
            tau,
            "in (0, 1]",
            tau > 0.0 && tau <= 1.0,
        )?;
        check::real("sac.policy_lr", self.policy_lr, "> 0", self.policy_lr > 0.0)?;
        check::real("sac.qf_lr", self.qf_lr, "> 0", self.qf_lr > 0.0)
    }
}

/// One gradient step's data: `tasks` tasks with `rows` RL transitions and `context_rows` context
/// transitions each, grouped by task.
#[derive(Clone, Debug, Default)]
pub struct StepBatch {
    /// Number of tasks T.
    pub tasks: usize,
    /// RL rows per task B.
    pub rows: usize,
    /// The `T * B` RL transitions, task by task.
    pub rl: Batch,
    /// Context rows per task C.
    pub context_rows: usize,
    /// `[T * C, context_dim]`.
    pub context: Vec<f32>,
}

impl StepBatch {
    /// A seeded synthetic batch for benchmarks and determinism checks: Gaussian observations,
    /// rewards and next observations, actions `tanh` of Gaussians, a terminal every 50th row and
    /// Gaussian context rows of `2 n + a + 1` values.
    pub fn synthetic(
        tasks: usize,
        rows: usize,
        context_rows: usize,
        obs_dim: usize,
        action_dim: usize,
        seed: u64,
    ) -> Self {
        let (t, b, n, a) = (tasks, rows, obs_dim, action_dim);
        let mut rng = crate::nn::rng::seeded(seed, 0);
        let mut normals = |k| crate::nn::rng::normals(&mut rng, k);
        let obs = normals(t * b * n);
        let actions = normals(t * b * a).iter().map(|x| x.tanh()).collect();
        let rewards = normals(t * b);
        let next_obs = normals(t * b * n);
        let context = normals(t * context_rows * (2 * n + a + 1));
        Self {
            tasks: t,
            rows: b,
            rl: Batch {
                rows: t * b,
                obs,
                actions,
                rewards,
                next_obs,
                terminals: (0..t * b).map(|i| f32::from(i % 50 == 0)).collect(),
            },
            context_rows,
            context,
        }
    }
}

/// The names of the loss terms every SAC step reports, in column order; the policy's own terms
/// ([`TrainPolicy::loss_terms`]) follow.
pub const SAC_TERMS: [&str; 5] = ["q_loss", "kl", "policy_loss", "log_pi", "q_pi"];

/// The column names of a step's [`StepStats`] for `policy`: [`SAC_TERMS`], then the policy's.
pub fn step_terms(policy: &dyn TrainPolicy) -> Vec<&'static str> {
    SAC_TERMS
        .iter()
        .chain(policy.loss_terms())
        .copied()
        .collect()
}

/// Scalar diagnostics of one step, each with its column name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepStats {
    /// [`SAC_TERMS`]: `mean (Q1 - y)^2 + mean (Q2 - y)^2`, the KL of the posteriors to the prior
    /// (summed over tasks and latent dims, before weighting), the policy loss with its extras,
    /// mean `log pi` and mean `min(Q1, Q2)` of the policy-loss actions; then the policy's terms.
    pub terms: Vec<(&'static str, f32)>,
}

impl StepStats {
    /// The value of the term `name`.
    pub fn get(&self, name: &str) -> Option<f32> {
        self.terms.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }
}

/// What SAC trains beside the policy: the twin critics, their Polyak targets and the context
/// encoder. Part of the agent: export ranks masks by the critics and infers z with the encoder.
#[derive(Clone, Debug)]
pub struct ValueNets {
    /// The twin critics on `[s, a, z]`.
    pub qf: Ensemble,
    /// Their Polyak-averaged targets.
    pub qf_target: Ensemble,
    /// The context encoder.
    pub encoder: ContextEncoder,
}

/// The parameters of [`ValueNets`] a saved agent keeps.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValueNetsState {
    /// Critic values.
    pub qf: Vec<NamedValues>,
    /// Target critic values.
    pub qf_target: Vec<NamedValues>,
    /// Encoder values.
    pub encoder: Vec<NamedValues>,
}

impl ValueNets {
    /// Critics (targets start as copies) and encoder for a policy of `sizes`, initialised from
    /// `rng` in that order.
    pub fn new(
        sizes: PolicySizes,
        sac: &SacConfig,
        enc: &EncoderConfig,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let mut q_sizes = vec![sizes.obs_dim + sizes.action_dim + sizes.latent_dim];
        q_sizes.extend_from_slice(&sac.q_hidden);
        q_sizes.push(1);
        let qf = Ensemble::rlkit("qf", 2, &q_sizes, MlpInit::RLKIT, rng, device);
        let encoder = ContextEncoder::new(
            enc.context_dim(sizes.obs_dim, sizes.action_dim),
            &enc.hidden,
            sizes.latent_dim,
            rng,
            device,
        )
        .with_context_free(enc.context_free);
        Self {
            qf_target: qf.clone(),
            qf,
            encoder,
        }
    }

    /// A snapshot of the parameters.
    pub fn state(&self) -> ValueNetsState {
        ValueNetsState {
            qf: self.qf.snapshot(),
            qf_target: self.qf_target.snapshot(),
            encoder: self.encoder.snapshot(),
        }
    }

    /// Restores [`ValueNets::state`].
    pub fn load_state(&mut self, s: &ValueNetsState) -> Result<(), NnError> {
        self.qf.restore(&s.qf)?;
        self.qf_target.restore(&s.qf_target)?;
        self.encoder.restore(&s.encoder)
    }
}

/// `min(Q1, Q2)` of twin-critic outputs `[2, N, 1]`, as `[N, 1]`.
fn twin_min(q: Tensor<3>) -> Tensor<2> {
    let [_, n, _] = q.dims();
    q.clone()
        .narrow(0, 0, 1)
        .min_pair(q.narrow(0, 1, 1))
        .reshape([n, 1])
}

/// SAC's learner: the loss settings and the three optimisers (what only training needs).
#[derive(Clone, Debug)]
pub struct Sac {
    cfg: SacConfig,
    kl_lambda: f32,
    q_opt: Adam,
    enc_opt: Adam,
    policy_opt: Adam,
}

/// The optimiser states of [`Sac`] a checkpoint keeps.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SacState {
    /// Critic optimiser.
    pub q_opt: AdamState,
    /// Encoder optimiser.
    pub enc_opt: AdamState,
    /// Policy optimiser.
    pub policy_opt: AdamState,
}

impl Sac {
    /// Optimisers for `nets` and `policy`.
    pub fn new(
        cfg: &SacConfig,
        enc: &EncoderConfig,
        nets: &ValueNets,
        policy: &dyn Parameters,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            kl_lambda: enc.kl_lambda,
            q_opt: Adam::for_params(AdamConfig::new(cfg.qf_lr), &nets.qf.params()),
            enc_opt: Adam::for_params(AdamConfig::new(enc.lr), &nets.encoder.params()),
            policy_opt: Adam::for_params(AdamConfig::new(cfg.policy_lr), &policy.params()),
        }
    }

    /// The loss settings.
    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }

    /// A snapshot for checkpoints.
    pub fn state(&self) -> SacState {
        SacState {
            q_opt: self.q_opt.state().clone(),
            enc_opt: self.enc_opt.state().clone(),
            policy_opt: self.policy_opt.state().clone(),
        }
    }

    /// Restores [`Sac::state`].
    pub fn load_state(&mut self, s: &SacState) -> Result<(), NnError> {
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
    /// on the inner device, `[T * B, 1]`, where `next_x = [s', a', z]` row by row. Exposed for
    /// tests.
    pub fn critic_target(
        &self,
        qf_target: &Ensemble,
        rewards: Tensor<2>,
        terminals: Tensor<2>,
        next_x: Tensor<2>,
        next_log_pi: Tensor<2>,
    ) -> Tensor<2> {
        let c = &self.cfg;
        let v = twin_min(qf_target.forward_shared(next_x, true)) - next_log_pi.mul_scalar(c.alpha);
        rewards.mul_scalar(c.reward_scale)
            + terminals.neg().add_scalar(1.0) * v.mul_scalar(c.discount)
    }

    /// One meta-training gradient step on `batch`, in the authors' order: posterior, critic
    /// target, critic + KL loss, critic and encoder steps, soft target update, policy loss
    /// through the updated critics, policy step.
    pub fn step(
        &mut self,
        policy: &mut dyn TrainPolicy,
        nets: &mut ValueNets,
        batch: &StepBatch,
        rng: &mut Rng,
        device: &Device,
    ) -> StepStats {
        let (t, b) = (batch.tasks, batch.rows);
        let rl = &batch.rl;
        let rows = t * b;
        let n = rl.obs.len() / rows.max(1);
        let a = rl.actions.len() / rows.max(1);
        let inner = device.clone().inner();

        // 1. Posterior and reparameterised z for every task; the context-free control holds z at
        // the prior mean, so the encoder neither runs nor learns.
        let context_free = nets.encoder.is_context_free();
        let (z, post) = if context_free {
            let l = nets.encoder.latent_dim();
            (tensor2(vec![0.0; t * l], t, l, device), None)
        } else {
            let ctx = ContextEncoder::context_tensor(
                batch.context.clone(),
                t,
                batch.context_rows,
                nets.encoder.input_dim(),
                device,
            );
            let post = nets.encoder.posterior(ctx);
            (post.rsample(rng), Some(post))
        };
        let z_const = z.clone().inner();

        // 2-3. Critic target without gradients.
        let next_obs = tensor2(rl.next_obs.clone(), rows, n, &inner);
        let (next_a, next_lp) =
            policy.forward_target(next_obs.clone().reshape([t, b, n]), z_const.clone(), rng);
        let next_x = Tensor::cat(
            vec![
                next_obs,
                next_a.reshape([rows, a]),
                Self::per_row(z_const, b),
            ],
            1,
        );
        let y = self.critic_target(
            &nets.qf_target,
            tensor2(rl.rewards.clone(), rows, 1, &inner),
            tensor2(rl.terminals.clone(), rows, 1, &inner),
            next_x,
            next_lp.reshape([rows, 1]),
        );
        let y: Tensor<3> = y.autodiff().reshape([1, rows, 1]);

        // 4-5. Critic loss (z not detached: it trains the encoder) plus the weighted KL.
        let obs = tensor2(rl.obs.clone(), rows, n, device);
        let act = tensor2(rl.actions.clone(), rows, a, device);
        let x = Tensor::cat(vec![obs.clone(), act, Self::per_row(z.clone(), b)], 1);
        let q = nets.qf.forward_shared(x, false);
        let q_loss = (q - y).powi_scalar(2).mean().mul_scalar(2.0);
        let kl = post.map_or_else(|| tensor1(vec![0.0], device), |p| p.kl_to_prior());
        let total = q_loss.clone() + kl.clone().mul_scalar(self.kl_lambda);
        let grads = total.backward();
        self.q_opt.step(nets.qf.params_mut(), &grads, None);
        if !context_free {
            self.enc_opt.step(nets.encoder.params_mut(), &grads, None);
        }
        drop(grads);
        soft_update(&mut nets.qf_target, &nets.qf, self.cfg.soft_target_tau);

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
        let q_pi_min = twin_min(
            nets.qf
                .forward_shared(Tensor::cat(vec![obs_rep, act_pi, z_rep], 1), true),
        );
        let log_pi: Tensor<2> = out.log_prob.reshape([s * rows, 1]);
        let mut loss = (log_pi.clone().mul_scalar(self.cfg.alpha) - q_pi_min.clone()).mean();
        debug_assert_eq!(
            policy.loss_terms().len(),
            out.extra_losses.len(),
            "loss_terms names each term"
        );
        let mut extra = Vec::with_capacity(out.extra_losses.len());
        for e in out.extra_losses {
            extra.push(to_scalar(e.clone()));
            loss = loss + e;
        }
        let grads = loss.backward();
        let clip = policy.grad_clip();
        self.policy_opt.step(policy.params_mut(), &grads, clip);

        let values = [
            to_scalar(q_loss),
            to_scalar(kl),
            to_scalar(loss),
            to_scalar(log_pi.mean()),
            to_scalar(q_pi_min.mean()),
        ];
        let terms = step_terms(policy)
            .into_iter()
            .zip(values.into_iter().chain(extra))
            .collect();
        StepStats { terms }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::seeded;
    use crate::nn::{infer_device, to_vec, train_device};
    use crate::policies::pearl_mlp::{PearlMlpConfig, PearlMlpPolicy};

    fn tiny() -> (Sac, ValueNets, PearlMlpPolicy) {
        let dev = train_device();
        let mut rng = seeded(0, 0);
        let sizes = PolicySizes {
            obs_dim: 2,
            action_dim: 1,
            latent_dim: 2,
        };
        let pcfg = PearlMlpConfig {
            hidden: vec![8],
            ..Default::default()
        };
        let policy = pcfg.init(sizes, &mut rng, &dev);
        let sac_cfg = SacConfig {
            q_hidden: vec![8],
            ..Default::default()
        };
        let enc_cfg = EncoderConfig {
            hidden: vec![8],
            ..Default::default()
        };
        let nets = ValueNets::new(sizes, &sac_cfg, &enc_cfg, &mut rng, &dev);
        let sac = Sac::new(&sac_cfg, &enc_cfg, &nets, &policy);
        (sac, nets, policy)
    }

    #[test]
    fn critic_target_formula() {
        let (sac, nets, _) = tiny();
        let dev = infer_device();
        let next_obs = tensor2(vec![0.1, 0.2, -0.3, 0.4], 2, 2, &dev);
        let next_a = tensor2(vec![0.5, -0.5], 2, 1, &dev);
        let lp = tensor2(vec![-1.0, 0.5], 2, 1, &dev);
        let z = tensor2(vec![0.0, 1.0, 1.0, 0.0], 2, 2, &dev);
        let x = Tensor::cat(vec![next_obs, next_a, z], 1);
        let y = to_vec(sac.critic_target(
            &nets.qf_target,
            tensor2(vec![1.0, 2.0], 2, 1, &dev),
            tensor2(vec![0.0, 1.0], 2, 1, &dev),
            x.clone(),
            lp,
        ));
        // By hand: min over the two target critics, row by row.
        let q = to_vec(nets.qf_target.forward_shared(x, true));
        let qmin0 = q[0].min(q[2]);
        let log_pi0 = -1.0;
        let expect0 = 5.0 * 1.0 + 0.99 * (qmin0 - 0.2 * log_pi0);
        assert!((y[0] - expect0).abs() < 1e-5, "{} vs {expect0}", y[0]);
        // Terminal row: only the scaled reward.
        assert!((y[1] - 10.0).abs() < 1e-6);
    }

    #[test]
    fn a_step_changes_all_networks_and_moves_targets_by_tau() {
        let (mut sac, mut nets, mut policy) = tiny();
        let dev = train_device();
        let mut rng = seeded(5, 0);
        let (t, b, c) = (2, 4, 3);
        let nr = |rng: &mut Rng, k| crate::nn::rng::normals(rng, k);
        let batch = StepBatch {
            tasks: t,
            rows: b,
            rl: Batch {
                rows: t * b,
                obs: nr(&mut rng, t * b * 2),
                actions: nr(&mut rng, t * b).iter().map(|x| x.tanh()).collect(),
                rewards: nr(&mut rng, t * b),
                next_obs: nr(&mut rng, t * b * 2),
                terminals: vec![0.0; t * b],
            },
            context_rows: c,
            context: nr(&mut rng, t * c * 6),
        };
        let q0 = nets.qf.snapshot();
        let qt0 = nets.qf_target.snapshot();
        let e0 = nets.encoder.snapshot();
        let p0 = policy.snapshot();
        let stats = sac.step(&mut policy, &mut nets, &batch, &mut rng, &dev);
        let names: Vec<&str> = stats.terms.iter().map(|(n, _)| *n).collect();
        assert_eq!(
            names,
            [&SAC_TERMS[..], policy.loss_terms()].concat(),
            "SAC's terms, then the policy's"
        );
        let q_loss = stats.get("q_loss").unwrap();
        assert!(q_loss.is_finite() && stats.get("policy_loss").unwrap().is_finite());
        assert!(stats.get("kl").unwrap() >= 0.0);
        assert_ne!(q0, nets.qf.snapshot());
        assert_ne!(e0, nets.encoder.snapshot());
        assert_ne!(p0, policy.snapshot());
        // target = (1 - tau) old_target + tau new_q, and old_target == old_q.
        let q1 = nets.qf.snapshot();
        let qt1 = nets.qf_target.snapshot();
        for ((a, b), c) in qt0.iter().zip(&qt1).zip(&q1) {
            for i in 0..a.values.len() {
                let expect = 0.995 * a.values[i] + 0.005 * c.values[i];
                assert!((b.values[i] - expect).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn the_context_free_control_trains_critics_and_policy_on_a_zero_latent() {
        let (_, _, mut policy) = tiny();
        let dev = train_device();
        let mut rng = seeded(0, 1);
        let sizes = PolicySizes {
            obs_dim: 2,
            action_dim: 1,
            latent_dim: 2,
        };
        let sac_cfg = SacConfig {
            q_hidden: vec![8],
            ..Default::default()
        };
        let enc_cfg = EncoderConfig {
            hidden: vec![8],
            context_free: true,
            ..Default::default()
        };
        let mut nets = ValueNets::new(sizes, &sac_cfg, &enc_cfg, &mut rng, &dev);
        let mut sac = Sac::new(&sac_cfg, &enc_cfg, &nets, &policy);
        let batch = StepBatch::synthetic(2, 4, 3, 2, 1, 9);
        let (q0, e0, p0) = (
            nets.qf.snapshot(),
            nets.encoder.snapshot(),
            policy.snapshot(),
        );
        let stats = sac.step(&mut policy, &mut nets, &batch, &mut rng, &dev);
        assert_eq!(stats.get("kl"), Some(0.0), "no posterior, no KL");
        assert!(stats.get("q_loss").unwrap().is_finite());
        assert_ne!(q0, nets.qf.snapshot());
        assert_ne!(p0, policy.snapshot());
        assert_eq!(e0, nets.encoder.snapshot(), "the encoder never learns");
        // Every belief is the point mass at the prior mean, with or without context.
        let enc = &nets.encoder;
        assert!(enc.is_context_free());
        assert_eq!(enc.prior().sample(&mut rng), vec![0.0, 0.0]);
        let rows = &batch.context[..3 * enc.input_dim()];
        assert_eq!(enc.belief(rows).sample(&mut rng), vec![0.0, 0.0]);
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
