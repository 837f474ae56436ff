//! Soft actor-critic with PEARL's encoder, as the authors' `_take_step` runs it
//! (docs/design.md section 9.2): twin Q networks on `[s, a, z]` with twin targets, fixed entropy weight,
//! reward scaling, and the step order
//! encoder posterior -> critic target -> critic + KL loss -> Q and encoder Adam steps -> soft
//! target update -> policy loss through the updated, frozen critics -> policy Adam step.
//!
//! The two critics are a two-member [`Ensemble`] on a shared input, run outside burn's graph by
//! a hand-written kernel ([`Ensemble::forward_rows`], one critic per thread) whose gradients
//! reach the encoder and the policy through surrogate terms (docs/design.md section 9.4); the
//! encoder runs on plain buffers too ([`ContextEncoder::posterior_rows`]); the
//! policy loss takes gradients only with respect to the action input of the frozen critics, and
//! the critic target runs without autodiff.

use crate::config::{ConfigError, check};
use crate::nn::rng::Rng;
use crate::nn::{
    Adam, AdamConfig, AdamSlot, AdamState, Device, Ensemble, MlpInit, NamedValues, NnError,
    Parameters, RowsTape, Tensor, Wanted, soft_update, tensor2, to_scalar, to_vec,
};
use crate::pearl::buffer::Batch;
use crate::pearl::encoder::{ContextEncoder, EncoderConfig, PosteriorRows};
use crate::policies::{PolicyOutput, PolicySizes, RowsForward, TrainPolicy};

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
    /// Entropy weight alpha: fixed, or the starting value when `learn_alpha` is set.
    pub alpha: f32,
    /// Learn alpha by automatic entropy tuning (rlkit's SAC, which PEARL builds on, has it; the
    /// authors keep alpha fixed): Adam at `policy_lr` on `log alpha` so that the policy's mean
    /// `log pi` approaches `-target_entropy_per_action * action_dim`.
    pub learn_alpha: bool,
    /// The entropy `learn_alpha` steers the policy to, per action dimension (SAC's usual
    /// target, minus the action dimension, is `-1`).
    pub target_entropy_per_action: f32,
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
            learn_alpha: false,
            target_entropy_per_action: -1.0,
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
        if self.learn_alpha {
            // A learned alpha moves its logarithm, so it must start above zero.
            check::real(
                "sac.alpha",
                self.alpha,
                "> 0 when sac.learn_alpha is set",
                self.alpha > 0.0,
            )?;
        }
        let h = self.target_entropy_per_action;
        check::real("sac.target_entropy_per_action", h, "finite", h.is_finite())?;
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

    /// Whether every value of the batch (observations, actions, rewards, terminals and context
    /// rows) is finite.
    pub fn is_finite(&self) -> bool {
        let rl = &self.rl;
        [
            &rl.obs,
            &rl.actions,
            &rl.rewards,
            &rl.next_obs,
            &rl.terminals,
            &self.context,
        ]
        .iter()
        .all(|v| v.iter().all(|x| x.is_finite()))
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

    /// The first term that is not finite, with its value: the networks have diverged.
    pub fn first_non_finite(&self) -> Option<(&'static str, f32)> {
        self.terms.iter().copied().find(|(_, v)| !v.is_finite())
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

/// SAC's learner: the loss settings and the three optimisers (what only training needs).
#[derive(Clone, Debug)]
pub struct Sac {
    cfg: SacConfig,
    kl_lambda: f32,
    q_opt: Adam,
    enc_opt: Adam,
    policy_opt: Adam,
    alpha: Option<AlphaState>,
}

/// A learned entropy weight (`sac.learn_alpha`): its logarithm and that value's Adam moments.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlphaState {
    /// `ln alpha`.
    pub log_alpha: f32,
    /// Adam's moments of `log_alpha`.
    pub opt: AdamSlot,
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
    /// The learned entropy weight (`None` when alpha is fixed).
    pub alpha: Option<AlphaState>,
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
            alpha: cfg.learn_alpha.then(|| AlphaState {
                log_alpha: cfg.alpha.ln(),
                opt: AdamSlot::new(1),
            }),
        }
    }

    /// The loss settings.
    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }

    /// The entropy weight of the next step: `sac.alpha`, or the learned value.
    pub fn alpha(&self) -> f32 {
        self.alpha
            .as_ref()
            .map_or(self.cfg.alpha, |a| a.log_alpha.exp())
    }

    /// Takes the learned entropy weight of `donor` (same configuration), for `csp probe`: a
    /// fresh policy meets a finished run's critics at the alpha they were trained with. A
    /// policy-only step ([`Sac::policy_step`]) leaves it where it is.
    pub fn adopt_alpha(&mut self, donor: &Sac) {
        if self.alpha.is_some() && donor.alpha.is_some() {
            self.alpha.clone_from(&donor.alpha);
        }
    }

    /// The column names of this learner's [`StepStats`] for `policy`: [`step_terms`], then
    /// `alpha` when it is learned.
    pub fn terms(&self, policy: &dyn TrainPolicy) -> Vec<&'static str> {
        let mut terms = step_terms(policy);
        if self.alpha.is_some() {
            terms.push("alpha");
        }
        terms
    }

    /// One Adam step of a learned `log alpha` on rlkit's loss
    /// `-log_alpha (mean log pi + target)`, whose gradient is `-(mean log pi + target)`: alpha
    /// falls while the policy is more random than the target and rises once it is sharper.
    fn update_alpha(&mut self, log_pi: f32, action_dim: usize) {
        let lr = self.cfg.policy_lr;
        let target = self.cfg.target_entropy_per_action * action_dim as f32;
        if let Some(a) = &mut self.alpha {
            let grad = -(log_pi + target);
            let data = std::slice::from_mut(&mut a.log_alpha);
            a.opt.update(AdamConfig::new(lr), data, &[grad]);
        }
    }

    /// A snapshot for checkpoints.
    pub fn state(&self) -> SacState {
        SacState {
            q_opt: self.q_opt.state().clone(),
            enc_opt: self.enc_opt.state().clone(),
            policy_opt: self.policy_opt.state().clone(),
            alpha: self.alpha.clone(),
        }
    }

    /// Restores [`Sac::state`].
    pub fn load_state(&mut self, s: &SacState) -> Result<(), NnError> {
        self.q_opt.load_state(s.q_opt.clone())?;
        self.enc_opt.load_state(s.enc_opt.clone())?;
        self.policy_opt.load_state(s.policy_opt.clone())?;
        match (&self.alpha, &s.alpha) {
            (Some(_), Some(a)) if a.opt.m.len() == 1 && a.opt.v.len() == 1 => {
                self.alpha = Some(a.clone());
                Ok(())
            }
            (None, None) => Ok(()),
            _ => Err(NnError::Mismatch(
                "the saved entropy weight does not match sac.learn_alpha".into(),
            )),
        }
    }

    /// Steps 4-5: the critic loss `2 mean((Q - y)^2)` over both critics on the rows `x` (z not
    /// detached: it trains the encoder through `z`'s `latent` columns, which follow the first
    /// `z_col` of each row, `rows_per_task` rows per task) plus the weighted KL of `post`, whose
    /// samples were drawn with `eps`; the critic and encoder Adam steps and the soft target
    /// update. Returns the loss and the KL.
    fn update_critics(
        &mut self,
        nets: &mut ValueNets,
        x: Vec<f32>,
        y: &[f32],
        post: Option<(&PosteriorRows, &[f32])>,
        (z_col, rows_per_task): (usize, usize),
    ) -> (f32, f32) {
        let rows = y.len();
        let latent = nets.encoder.latent_dim();
        let tape = nets.qf.forward_rows(x, rows, true);
        let (q_loss, d_q) = critic_loss(&member_outputs(&tape), y);
        // The input's gradient feeds only the encoder (through the z columns).
        let q_grads = nets.qf.backward_rows(
            &tape,
            &d_q,
            Wanted {
                params: true,
                input: post.is_some(),
            },
        );
        drop(tape);
        let kl = post.map_or(0.0, |(p, eps)| {
            // dL/dz of each task: the z columns of the critics' input gradient, summed over the
            // task's rows.
            let cols = z_col + latent;
            let mut d_z = vec![0.0f32; p.tasks() * latent];
            for (r, row) in q_grads.input.chunks_exact(cols).enumerate() {
                let task = r / rows_per_task.max(1);
                d_z[task * latent..(task + 1) * latent]
                    .iter_mut()
                    .zip(&row[z_col..])
                    .for_each(|(d, &g)| *d += g);
            }
            // The gradient of `sum(z * dL/dz) + kl_lambda KL`, by the encoder's own backward.
            let d_post = p.surrogate_grads(eps, &d_z, self.kl_lambda);
            let grads = nets.encoder.backward_rows(p, &d_post);
            let grads = grads.into_iter().map(Some).collect();
            self.enc_opt
                .step_with(nets.encoder.params_mut(), grads, None);
            p.kl_to_prior()
        });
        let q_param_grads = q_grads.params.unwrap_or_default();
        self.q_opt.step_with(
            nets.qf.params_mut(),
            q_param_grads.into_iter().map(Some).collect(),
            None,
        );
        soft_update(&mut nets.qf_target, &nets.qf, self.cfg.soft_target_tau);
        (q_loss, kl)
    }

    /// The critic target `y = s r + (1 - d) gamma [min Q_targ(s', a', z) - alpha log pi(a'|s')]`
    /// row by row, where `next_x = [s', a', z]` holds one row per transition. Exposed for tests.
    pub fn critic_target(
        &self,
        qf_target: &Ensemble,
        rewards: &[f32],
        terminals: &[f32],
        next_x: Vec<f32>,
        next_log_pi: &[f32],
    ) -> Vec<f32> {
        let c = &self.cfg;
        let alpha = self.alpha();
        let rows = rewards.len();
        let tape = qf_target.forward_rows(next_x, rows, false);
        let q = member_outputs(&tape);
        (0..rows)
            .map(|r| {
                let v = member_min(&q, r).1 - next_log_pi[r] * alpha;
                rewards[r] * c.reward_scale + (1.0 - terminals[r]) * (v * c.discount)
            })
            .collect()
    }

    /// One meta-training gradient step on `batch`, in the authors' order: posterior, critic
    /// target, critic + KL loss, critic and encoder steps, soft target update, policy loss
    /// through the updated critics, policy step.
    ///
    /// The critics run outside burn's graph ([`Ensemble::forward_rows`]): their loss gradient
    /// reaches the encoder as the gradient of `sum(z * dL/dz)`, and the policy loss's reaches
    /// the policy as that of `sum(a * dL/da)`, whose gradients are the chain rule's exactly.
    pub fn step(
        &mut self,
        policy: &mut dyn TrainPolicy,
        nets: &mut ValueNets,
        batch: &StepBatch,
        rng: &mut Rng,
        device: &Device,
    ) -> StepStats {
        let dims = StepDims::of(batch, nets.encoder.latent_dim());
        let StepDims { t, b, n, a, l } = dims;
        let rl = &batch.rl;
        let rows = t * b;
        let inner = device.clone().inner();

        // 1. Posterior and reparameterised z for every task; the context-free control holds z at
        // the prior mean, so the encoder neither runs nor learns.
        let context_free = nets.encoder.is_context_free();
        let (z_values, post) = if context_free {
            (vec![0.0; t * l], None)
        } else {
            let post = nets
                .encoder
                .posterior_rows(batch.context.clone(), t, batch.context_rows);
            let (z, eps) = post.rsample(rng);
            (z, Some((post, eps)))
        };

        // 2. The next actions for the critic target (no gradients).
        let (next_a, next_lp) = match policy.forward_target_rows(&rl.next_obs, &z_values, t, rng) {
            Some(target) => target,
            None => {
                let next_obs = tensor2(rl.next_obs.clone(), rows, n, &inner);
                let z = tensor2(z_values.clone(), t, l, &inner);
                let (next_a, next_lp) = policy.forward_target(next_obs.reshape([t, b, n]), z, rng);
                (to_vec(next_a), to_vec(next_lp))
            }
        };
        let next_x = critic_rows((&rl.next_obs, n), (&next_a, a), (&z_values, l), b);

        // 3-5 and the first half of 6, side by side: the target critics, the critic and encoder
        // update, and the policy's forward on [s, z] (z detached, so its graph shares nothing
        // with the encoder's, and the forward reads neither the critics nor their optimiser).
        let x = critic_rows((&rl.obs, n), (&rl.actions, a), (&z_values, l), b);
        let ((q_loss, kl), pass) = rayon::join(
            || {
                let y = self.critic_target(
                    &nets.qf_target,
                    &rl.rewards,
                    &rl.terminals,
                    next_x,
                    &next_lp,
                );
                let post = post.as_ref().map(|(p, eps)| (p, eps.as_slice()));
                self.update_critics(nets, x, &y, post, (n + a, b))
            },
            || policy_pass(policy, &rl.obs, &z_values, dims, rng, device),
        );

        // 6. Policy loss `mean(alpha log pi - min Q)` through the updated critics, frozen
        // (gradients reach the action only).
        let (policy_loss, log_pi, q_pi, extra) =
            self.update_policy(policy, nets, pass, (&rl.obs, &z_values), dims, device);

        // The entropy weight this step used, then its update from this step's `log pi`.
        let alpha = self.alpha.is_some().then(|| self.alpha());
        self.update_alpha(log_pi, a);
        let values = [q_loss, kl, policy_loss, log_pi, q_pi];
        let terms = self
            .terms(policy)
            .into_iter()
            .zip(values.into_iter().chain(extra).chain(alpha))
            .collect();
        StepStats { terms }
    }

    /// A policy-only step against frozen critics and encoder (`csp probe`): the posterior of
    /// each task's context and its reparameterised z (no gradient reaches the encoder), then
    /// step 6 of [`Sac::step`]. `nets` is read, never written, so a finished run's critics can
    /// train a fresh policy. The terms are [`SAC_TERMS`] after `kl`, then the policy's own.
    pub fn policy_step(
        &mut self,
        policy: &mut dyn TrainPolicy,
        nets: &ValueNets,
        batch: &StepBatch,
        rng: &mut Rng,
        device: &Device,
    ) -> StepStats {
        let dims = StepDims::of(batch, nets.encoder.latent_dim());
        let (t, rl) = (dims.t, &batch.rl);
        let z_values = if nets.encoder.is_context_free() {
            vec![0.0; t * dims.l]
        } else {
            let post = nets
                .encoder
                .posterior_rows(batch.context.clone(), t, batch.context_rows);
            post.rsample(rng).0
        };
        let pass = policy_pass(policy, &rl.obs, &z_values, dims, rng, device);
        let (policy_loss, log_pi, q_pi, extra) =
            self.update_policy(policy, nets, pass, (&rl.obs, &z_values), dims, device);
        let terms = step_terms(policy)
            .into_iter()
            .skip(2)
            .zip([policy_loss, log_pi, q_pi].into_iter().chain(extra))
            .collect();
        StepStats { terms }
    }

    /// Step 6: the policy loss `mean(alpha log pi - min Q)` of `pass` through the critics of
    /// `nets`, frozen (gradients reach the action only), and one clipped Adam step of the
    /// policy, on the observations `obs` whose tasks' latents are `z_values`. Returns the policy
    /// loss with its extras, mean `log pi`, mean `min Q` and the policy's extra terms.
    fn update_policy(
        &mut self,
        policy: &mut dyn TrainPolicy,
        nets: &ValueNets,
        pass: PolicyPass,
        (obs, z_values): (&[f32], &[f32]),
        dims: StepDims,
        device: &Device,
    ) -> (f32, f32, f32, Vec<f32>) {
        let StepDims { t, b, n, a, l } = dims;
        let rows = t * b;
        let alpha = self.alpha();
        let (s, act_values) = match &pass {
            PolicyPass::Rows(fwd) => (fwd.samples, fwd.action.as_slice()),
            PolicyPass::Graph(out, action) => (out.samples, action.as_slice()),
        };
        let pi_rows = s * rows;
        let x_pi = critic_rows((obs, n), (act_values, a), (z_values, l), b);
        let tape = nets.qf.forward_rows(x_pi, pi_rows, true);
        let (q_pi, d_q) = min_q(&member_outputs(&tape));
        let d_x = nets.qf.backward_rows(&tape, &d_q, Wanted::INPUT).input;
        drop(tape);
        let cols = n + a + l;
        let d_act: Vec<f32> = d_x
            .chunks_exact(cols)
            .flat_map(|row| row[n..n + a].iter().copied())
            .collect();
        debug_assert_eq!(
            policy.loss_terms().len(),
            pass.extra_losses(),
            "loss_terms names each term"
        );
        let clip = policy.grad_clip();
        let (log_pi, extra) = match pass {
            PolicyPass::Rows(fwd) => {
                let log_pi = (fwd.log_prob.iter().map(|&v| f64::from(v)).sum::<f64>()
                    / pi_rows.max(1) as f64) as f32;
                let d_log_prob = alpha / pi_rows.max(1) as f32;
                let grads = policy.backward_train_rows(&fwd, &d_act, d_log_prob);
                self.policy_opt.step_with(policy.params_mut(), grads, clip);
                (log_pi, fwd.extra_losses)
            }
            PolicyPass::Graph(out, action) => {
                let act_pi: Tensor<2> = out.action.reshape([pi_rows, a]);
                debug_assert_eq!(action.len(), pi_rows * a);
                let log_pi = out.log_prob.reshape([pi_rows, 1]).mean();
                let mut loss = log_pi.clone().mul_scalar(alpha)
                    + (act_pi * tensor2(d_act, pi_rows, a, device)).sum();
                let mut extra = Vec::with_capacity(out.extra_losses.len());
                for e in out.extra_losses {
                    extra.push(to_scalar(e.clone()));
                    loss = loss + e;
                }
                let grads = loss.backward();
                self.policy_opt.step(policy.params_mut(), &grads, clip);
                (to_scalar(log_pi), extra)
            }
        };
        let policy_loss = extra.iter().fold(log_pi * alpha - q_pi, |acc, v| acc + v);

        (policy_loss, log_pi, q_pi, extra)
    }
}

/// A step's sizes: `t` tasks of `b` rows, observations of `n`, actions of `a`, latents of `l`.
#[derive(Clone, Copy, Debug)]
struct StepDims {
    t: usize,
    b: usize,
    n: usize,
    a: usize,
    l: usize,
}

impl StepDims {
    /// The sizes of `batch` with latents of `l`.
    fn of(batch: &StepBatch, l: usize) -> Self {
        let (t, b) = (batch.tasks, batch.rows);
        let rows = (t * b).max(1);
        Self {
            t,
            b,
            n: batch.rl.obs.len() / rows,
            a: batch.rl.actions.len() / rows,
            l,
        }
    }
}

/// The policy's training forward on the observations `obs` (z detached): on plain buffers when
/// the policy has them, otherwise in burn's graph.
fn policy_pass(
    policy: &mut dyn TrainPolicy,
    obs: &[f32],
    z_values: &[f32],
    dims: StepDims,
    rng: &mut Rng,
    device: &Device,
) -> PolicyPass {
    let StepDims { t, b, n, l, .. } = dims;
    match policy.forward_train_rows(obs, z_values, t, rng) {
        Some(fwd) => PolicyPass::Rows(fwd),
        None => {
            let obs = tensor2(obs.to_vec(), t * b, n, device);
            let z = tensor2(z_values.to_vec(), t, l, device);
            let out = policy.forward_train(obs.reshape([t, b, n]), z, rng);
            let action = to_vec(out.action.clone());
            PolicyPass::Graph(Box::new(out), action)
        }
    }
}

/// The policy's training forward: on plain buffers with its own backward, or in burn's graph
/// (with its actions read out).
enum PolicyPass {
    Rows(RowsForward),
    Graph(Box<PolicyOutput>, Vec<f32>),
}

impl PolicyPass {
    /// Number of extra loss terms.
    fn extra_losses(&self) -> usize {
        match self {
            Self::Rows(fwd) => fwd.extra_losses.len(),
            Self::Graph(out, _) => out.extra_losses.len(),
        }
    }
}

/// The critics' input rows `[s, a, z]`: one row per action row (`samples x T x B`, sample-major),
/// each with its transition's observation (`obs`: `T x B` rows of `obs_dim`) and its task's
/// latent (`z`: `T` rows of `latent`, `rows_per_task` transitions each).
fn critic_rows(
    (obs, obs_dim): (&[f32], usize),
    (actions, action_dim): (&[f32], usize),
    (z, latent): (&[f32], usize),
    rows_per_task: usize,
) -> Vec<f32> {
    let rows = (obs.len() / obs_dim.max(1)).max(1);
    let mut x =
        Vec::with_capacity(actions.len() / action_dim.max(1) * (obs_dim + action_dim + latent));
    for (i, act) in actions.chunks_exact(action_dim.max(1)).enumerate() {
        let r = i % rows;
        let task = r / rows_per_task.max(1);
        x.extend_from_slice(&obs[r * obs_dim..(r + 1) * obs_dim]);
        x.extend_from_slice(act);
        x.extend_from_slice(&z[task * latent..(task + 1) * latent]);
    }
    x
}

/// Every member's output of a one-output ensemble's forward.
fn member_outputs(tape: &RowsTape) -> Vec<&[f32]> {
    (0..tape.members()).map(|m| tape.output(m)).collect()
}

/// The critic loss `2 mean((Q_m - y)^2)` over every member `m` and row, and its gradient with
/// respect to each member's output (`[M, rows]`, member-major).
fn critic_loss(q: &[&[f32]], y: &[f32]) -> (f32, Vec<f32>) {
    let scale = 2.0 / (q.len() * y.len()).max(1) as f32;
    let mut d_q = Vec::with_capacity(q.len() * y.len());
    let mut squares = 0.0f64;
    for member in q {
        for (q, y) in member.iter().zip(y) {
            let e = q - y;
            squares += f64::from(e * e);
            d_q.push(2.0 * scale * e);
        }
    }
    ((squares * f64::from(scale)) as f32, d_q)
}

/// The member with the smallest output at `row` and that output: the first of equals, and a NaN
/// in member 0 stays the minimum (`min(Q1, Q2)` of the critic target and the policy loss).
fn member_min(q: &[&[f32]], row: usize) -> (usize, f32) {
    let mut best = (0, q[0][row]);
    for (m, member) in q.iter().enumerate().skip(1) {
        if member[row] < best.1 {
            best = (m, member[row]);
        }
    }
    best
}

/// `mean(min_m Q_m)` over the rows, and the gradient of `-mean(min_m Q_m)` with respect to each
/// member's output (`[M, rows]`): `-1 / rows` on the smallest member of each row
/// ([`member_min`]).
fn min_q(q: &[&[f32]]) -> (f32, Vec<f32>) {
    let rows = q.first().map_or(0, |m| m.len());
    let mut d_q = vec![0.0f32; q.len() * rows];
    let per_row = -1.0 / rows.max(1) as f32;
    let mut sum = 0.0f64;
    for r in 0..rows {
        let (m, v) = member_min(q, r);
        sum += f64::from(v);
        d_q[m * rows + r] = per_row;
    }
    ((sum / rows.max(1) as f64) as f32, d_q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::seeded;
    use crate::nn::train_device;
    use crate::policies::pearl_mlp::{PearlMlpConfig, PearlMlpPolicy};

    const TINY_SIZES: PolicySizes = PolicySizes {
        obs_dim: 2,
        action_dim: 1,
        latent_dim: 2,
    };

    /// A PEARL policy of [`TINY_SIZES`] with one hidden layer of 8, initialised from `rng`.
    fn tiny_policy(rng: &mut Rng) -> PearlMlpPolicy {
        let pcfg = PearlMlpConfig {
            hidden: vec![8],
            ..Default::default()
        };
        pcfg.init(TINY_SIZES, rng, &train_device())
    }

    fn tiny() -> (Sac, ValueNets, PearlMlpPolicy) {
        let dev = train_device();
        let mut rng = seeded(0, 0);
        let sizes = TINY_SIZES;
        let policy = tiny_policy(&mut rng);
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
        // Rows [s', a', z].
        let x = vec![0.1, 0.2, 0.5, 0.0, 1.0, -0.3, 0.4, -0.5, 1.0, 0.0];
        let y = sac.critic_target(
            &nets.qf_target,
            &[1.0, 2.0],
            &[0.0, 1.0],
            x.clone(),
            &[-1.0, 0.5],
        );
        // By hand: min over the two target critics, row by row.
        let q0 = nets.qf_target.forward_row(0, &x[..5])[0];
        let q1 = nets.qf_target.forward_row(1, &x[..5])[0];
        let log_pi0 = -1.0;
        let expect0 = 5.0 * 1.0 + 0.99 * (q0.min(q1) - 0.2 * log_pi0);
        assert!((y[0] - expect0).abs() < 1e-5, "{} vs {expect0}", y[0]);
        // Terminal row: only the scaled reward.
        assert!((y[1] - 10.0).abs() < 1e-6);
    }

    #[test]
    fn a_policy_step_trains_a_fresh_policy_against_frozen_critics() {
        let (_, mut nets, mut trained) = tiny();
        let cfg = SacConfig {
            q_hidden: vec![8],
            qf_lr: 1e-2,
            policy_lr: 1e-2,
            ..Default::default()
        };
        let enc = EncoderConfig {
            hidden: vec![8],
            ..Default::default()
        };
        let dev = train_device();
        let mut rng = seeded(3, 0);
        // Critics that know the reward grows with the action: full steps on transitions whose
        // reward is 3a.
        let mut batch = StepBatch::synthetic(2, 32, 3, 2, 1, 9);
        batch.rl.rewards = batch.rl.actions.iter().map(|a| 3.0 * a).collect();
        let mut sac = Sac::new(&cfg, &enc, &nets, &trained);
        for _ in 0..150 {
            sac.step(&mut trained, &mut nets, &batch, &mut rng, &dev);
        }
        // A fresh policy against them, the critics frozen.
        let mut fresh = tiny_policy(&mut seeded(11, 0));
        let p0 = fresh.snapshot();
        let (q0, qt0, e0) = (
            nets.qf.snapshot(),
            nets.qf_target.snapshot(),
            nets.encoder.snapshot(),
        );
        let mut sac = Sac::new(&cfg, &enc, &nets, &fresh);
        let q_pi: Vec<f32> = (0..60)
            .map(|_| {
                let stats = sac.policy_step(&mut fresh, &nets, &batch, &mut rng, &dev);
                let names: Vec<&str> = stats.terms.iter().map(|(n, _)| *n).collect();
                assert_eq!(
                    names,
                    [
                        "policy_loss",
                        "log_pi",
                        "q_pi",
                        "policy_mean_reg",
                        "policy_std_reg"
                    ]
                );
                stats.get("q_pi").unwrap()
            })
            .collect();
        assert_eq!(nets.qf.snapshot(), q0);
        assert_eq!(nets.qf_target.snapshot(), qt0);
        assert_eq!(nets.encoder.snapshot(), e0);
        assert_ne!(fresh.snapshot(), p0);
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        let (first, last) = (mean(&q_pi[..10]), mean(&q_pi[50..]));
        assert!(last > first + 0.1, "q_pi {first} -> {last}: {q_pi:?}");
    }

    #[test]
    fn a_step_changes_all_networks_and_moves_targets_by_tau() {
        let (mut sac, mut nets, mut policy) = tiny();
        let dev = train_device();
        let mut rng = seeded(5, 0);
        let batch = tiny_batch(&mut rng);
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

    /// A two-task batch of the tiny sizes, drawn from `rng`.
    fn tiny_batch(rng: &mut Rng) -> StepBatch {
        let (t, b, c) = (2, 4, 3);
        let mut nr = |k| crate::nn::rng::normals(rng, k);
        StepBatch {
            tasks: t,
            rows: b,
            rl: Batch {
                rows: t * b,
                obs: nr(t * b * 2),
                actions: nr(t * b).iter().map(|x| x.tanh()).collect(),
                rewards: nr(t * b),
                next_obs: nr(t * b * 2),
                terminals: vec![0.0; t * b],
            },
            context_rows: c,
            context: nr(t * c * 6),
        }
    }

    #[test]
    fn a_learned_alpha_takes_adams_first_step_towards_the_target_entropy() {
        let (_, mut nets, mut policy) = tiny();
        let dev = train_device();
        let mut rng = seeded(5, 0);
        let batch = tiny_batch(&mut rng);
        // Targets on either side of the policy's entropy move alpha in opposite directions.
        for target in [-50.0f32, 50.0] {
            let cfg = SacConfig {
                q_hidden: vec![8],
                learn_alpha: true,
                target_entropy_per_action: target,
                ..Default::default()
            };
            let enc = EncoderConfig {
                hidden: vec![8],
                ..Default::default()
            };
            let mut sac = Sac::new(&cfg, &enc, &nets, &policy);
            // `exp(ln alpha)` is alpha to within f32 rounding.
            let start = sac.alpha();
            assert!((start - cfg.alpha).abs() < 1e-6, "{start}");
            let stats = sac.step(&mut policy, &mut nets, &batch, &mut rng, &dev);
            let names: Vec<&str> = stats.terms.iter().map(|(n, _)| *n).collect();
            assert_eq!(names.last(), Some(&"alpha"), "{names:?}");
            assert_eq!(names.len(), SAC_TERMS.len() + policy.loss_terms().len() + 1);
            assert_eq!(
                stats.get("alpha"),
                Some(start),
                "the step used the start value"
            );
            // The loss `-log_alpha (log pi + target)` has the gradient `-(log pi + target)`;
            // Adam's first step moves by the learning rate against its sign (to within eps).
            let log_pi = stats.get("log_pi").unwrap();
            let grad = -(log_pi + target);
            let moved = sac.alpha().ln() - start.ln();
            let want = -cfg.policy_lr * grad.signum();
            assert!((moved - want).abs() < 1e-6, "moved {moved}, want {want}");
            // A target entropy far below the policy's (-50 per dimension) lowers alpha.
            assert_eq!(
                moved < 0.0,
                target < 0.0,
                "target {target}, log pi {log_pi}"
            );
        }
    }

    #[test]
    fn a_learned_alpha_is_saved_and_restored_and_a_mismatch_is_refused() {
        let (fixed, mut nets, mut policy) = tiny();
        let dev = train_device();
        let mut rng = seeded(6, 0);
        let batch = tiny_batch(&mut rng);
        let cfg = SacConfig {
            q_hidden: vec![8],
            learn_alpha: true,
            ..Default::default()
        };
        let enc = EncoderConfig {
            hidden: vec![8],
            ..Default::default()
        };
        let mut sac = Sac::new(&cfg, &enc, &nets, &policy);
        for _ in 0..3 {
            sac.step(&mut policy, &mut nets, &batch, &mut rng, &dev);
        }
        let saved = sac.state();
        let learned = saved.alpha.clone().expect("a learned alpha is saved");
        assert_eq!(learned.opt.step, 3);
        assert_eq!(learned.log_alpha.exp(), sac.alpha());
        let mut again = Sac::new(&cfg, &enc, &nets, &policy);
        again.load_state(&saved).unwrap();
        assert_eq!(again.alpha(), sac.alpha());
        assert_eq!(again.state(), saved);
        // A fixed-alpha learner refuses a learned alpha's state, and the other way round.
        assert!(fixed.clone().load_state(&saved).is_err());
        assert!(again.load_state(&fixed.state()).is_err());
        // A fixed alpha saves none and reports no alpha column.
        assert_eq!(fixed.state().alpha, None);
        assert!(!fixed.terms(&policy).contains(&"alpha"));
    }

    #[test]
    fn a_learned_alpha_needs_a_positive_start() {
        let cfg = SacConfig {
            alpha: 0.0,
            learn_alpha: true,
            ..Default::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("sac.alpha"), "{e}");
        let fixed_zero = SacConfig {
            alpha: 0.0,
            ..Default::default()
        };
        assert!(fixed_zero.validate().is_ok());
        let nan_target = SacConfig {
            target_entropy_per_action: f32::NAN,
            ..Default::default()
        };
        let e = nan_target.validate().unwrap_err().to_string();
        assert!(e.contains("sac.target_entropy_per_action"), "{e}");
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
    use crate::nn::rng::{normals, seeded};
    use crate::nn::{tensor3, train_device};

    /// The two hand-written losses and their gradients against burn's autodiff of the same
    /// formulas on random critic outputs.
    #[test]
    fn the_critic_and_policy_losses_match_burns_autodiff() {
        let dev = train_device();
        let rows = 37;
        let mut rng = seeded(4, 0);
        let q = normals(&mut rng, 2 * rows);
        let y = normals(&mut rng, rows);
        let members: Vec<&[f32]> = q.chunks(rows).collect();
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * (1.0 + a.abs().max(b.abs()));

        let qt = tensor3(q.clone(), [2, rows, 1], &dev).require_grad();
        let yt = tensor3(y.clone(), [1, rows, 1], &dev);
        let loss = (qt.clone() - yt).powi_scalar(2).mean().mul_scalar(2.0);
        let want = to_scalar(loss.clone());
        let want_grad = to_vec(qt.grad(&loss.backward()).expect("gradient"));
        let (got, grad) = critic_loss(&members, &y);
        assert!(close(got, want), "critic loss {got} vs {want}");
        for (i, (a, b)) in grad.iter().zip(&want_grad).enumerate() {
            assert!(close(*a, *b), "critic loss gradient {i}: {a} vs {b}");
        }

        let qt = tensor3(q.clone(), [2, rows, 1], &dev).require_grad();
        let min = qt
            .clone()
            .narrow(0, 0, 1)
            .min_pair(qt.clone().narrow(0, 1, 1));
        let loss = min.mean().neg();
        let want = -to_scalar(loss.clone());
        let want_grad = to_vec(qt.grad(&loss.backward()).expect("gradient"));
        let (got, grad) = min_q(&members);
        assert!(close(got, want), "mean min Q {got} vs {want}");
        for (i, (a, b)) in grad.iter().zip(&want_grad).enumerate() {
            assert!(close(*a, *b), "min Q gradient {i}: {a} vs {b}");
        }
    }

    #[test]
    fn critic_rows_pair_each_action_row_with_its_observation_and_task_latent() {
        // 2 tasks x 2 rows, obs 1-d, actions 1-d, 2 samples, latent 2-d.
        let obs = [10.0, 11.0, 12.0, 13.0];
        let act = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let z = [0.5, 0.6, 0.7, 0.8];
        let x = critic_rows((&obs, 1), (&act, 1), (&z, 2), 2);
        #[rustfmt::skip]
        let want = vec![
            10.0, 0.0, 0.5, 0.6,  11.0, 1.0, 0.5, 0.6,  12.0, 2.0, 0.7, 0.8,  13.0, 3.0, 0.7, 0.8,
            10.0, 4.0, 0.5, 0.6,  11.0, 5.0, 0.5, 0.6,  12.0, 6.0, 0.7, 0.8,  13.0, 7.0, 0.7, 0.8,
        ];
        assert_eq!(x, want);
    }
}

/// The step against the same step written as one burn graph, the critics included (what the
/// step was before the critics got their own kernel): the same parameters after a step.
#[cfg(test)]
mod graph_reference {
    use super::*;
    use crate::nn::rng::seeded;
    use crate::nn::train_device;
    use crate::pearl::encoder::Posterior;
    use crate::policies::csp::CspConfig;
    use crate::policies::pearl_mlp::PearlMlpConfig;

    fn twin_min(q: Tensor<3>) -> Tensor<2> {
        let [_, n, _] = q.dims();
        q.clone()
            .narrow(0, 0, 1)
            .min_pair(q.narrow(0, 1, 1))
            .reshape([n, 1])
    }

    fn per_row(z: Tensor<2>, rows: usize) -> Tensor<2> {
        let [t, l] = z.dims();
        let z3: Tensor<3> = z.reshape([t, 1, l]).expand([t, rows, l]);
        z3.reshape([t * rows, l])
    }

    /// Each task's posterior from the batch's context rows, in burn's graph.
    fn posterior(encoder: &ContextEncoder, batch: &StepBatch, device: &Device) -> Posterior {
        let ctx = ContextEncoder::context_tensor(
            batch.context.clone(),
            batch.tasks,
            batch.context_rows,
            encoder.input_dim(),
            device,
        );
        encoder.posterior(ctx)
    }

    /// The step with the critics in burn's graph; returns (q_loss, kl, policy loss).
    fn graph_step(
        sac: &mut Sac,
        policy: &mut dyn TrainPolicy,
        nets: &mut ValueNets,
        batch: &StepBatch,
        rng: &mut Rng,
        device: &Device,
    ) -> [f32; 3] {
        let (t, b) = (batch.tasks, batch.rows);
        let rl = &batch.rl;
        let rows = t * b;
        let n = rl.obs.len() / rows;
        let a = rl.actions.len() / rows;
        let inner = device.clone().inner();
        let post = posterior(&nets.encoder, batch, device);
        let z = post.rsample(rng);
        let z_const = z.clone().inner();
        let next_obs = tensor2(rl.next_obs.clone(), rows, n, &inner);
        let (next_a, next_lp) =
            policy.forward_target(next_obs.clone().reshape([t, b, n]), z_const.clone(), rng);
        let next_x = Tensor::cat(
            vec![next_obs, next_a.reshape([rows, a]), per_row(z_const, b)],
            1,
        );
        let c = sac.cfg.clone();
        let v = twin_min(nets.qf_target.forward_shared(next_x, true))
            - next_lp.reshape([rows, 1]).mul_scalar(c.alpha);
        let y = tensor2(rl.rewards.clone(), rows, 1, &inner).mul_scalar(c.reward_scale)
            + tensor2(rl.terminals.clone(), rows, 1, &inner)
                .neg()
                .add_scalar(1.0)
                * v.mul_scalar(c.discount);
        let y: Tensor<3> = y.autodiff().reshape([1, rows, 1]);
        let obs = tensor2(rl.obs.clone(), rows, n, device);
        let act = tensor2(rl.actions.clone(), rows, a, device);
        let x = Tensor::cat(vec![obs.clone(), act, per_row(z.clone(), b)], 1);
        let q = nets.qf.forward_shared(x, false);
        let q_loss = (q - y).powi_scalar(2).mean().mul_scalar(2.0);
        let kl = post.kl_to_prior();
        let grads = (q_loss.clone() + kl.clone().mul_scalar(sac.kl_lambda)).backward();
        sac.q_opt.step(nets.qf.params_mut(), &grads, None);
        sac.enc_opt.step(nets.encoder.params_mut(), &grads, None);
        soft_update(&mut nets.qf_target, &nets.qf, c.soft_target_tau);
        let z_det = z.detach();
        let out = policy.forward_train(obs.clone().reshape([t, b, n]), z_det.clone(), rng);
        let s = out.samples;
        let obs_rep = obs.repeat_dim(0, s);
        let z_rep = per_row(z_det, b).repeat_dim(0, s);
        let act_pi: Tensor<2> = out.action.reshape([s * rows, a]);
        let q_pi_min = twin_min(
            nets.qf
                .forward_shared(Tensor::cat(vec![obs_rep, act_pi, z_rep], 1), true),
        );
        let log_pi: Tensor<2> = out.log_prob.reshape([s * rows, 1]);
        let mut loss = (log_pi.mul_scalar(c.alpha) - q_pi_min).mean();
        for e in out.extra_losses {
            loss = loss + e;
        }
        let grads = loss.backward();
        let clip = policy.grad_clip();
        sac.policy_opt.step(policy.params_mut(), &grads, clip);
        [to_scalar(q_loss), to_scalar(kl), to_scalar(loss)]
    }

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    fn check<P: TrainPolicy + Clone>(
        what: &str,
        policy: P,
        sizes: PolicySizes,
        hidden: Vec<usize>,
    ) {
        let dev = train_device();
        let mut rng = seeded(3, 0);
        let sac_cfg = SacConfig {
            q_hidden: hidden.clone(),
            ..Default::default()
        };
        let enc_cfg = EncoderConfig {
            hidden,
            ..Default::default()
        };
        let nets = ValueNets::new(sizes, &sac_cfg, &enc_cfg, &mut rng, &dev);
        let sac = Sac::new(&sac_cfg, &enc_cfg, &nets, &policy);
        let batch = StepBatch::synthetic(3, 5, 4, sizes.obs_dim, sizes.action_dim, 11);
        let (mut s1, mut n1, mut p1) = (sac.clone(), nets.clone(), policy.clone());
        let (mut s2, mut n2, mut p2) = (sac, nets, policy);
        // Three steps each, so the second and third start from moved parameters and moments.
        for step in 0..3 {
            let own = s1.step(&mut p1, &mut n1, &batch, &mut seeded(20, step), &dev);
            let graph = graph_step(
                &mut s2,
                &mut p2,
                &mut n2,
                &batch,
                &mut seeded(20, step),
                &dev,
            );
            for (name, g) in ["q_loss", "kl", "policy_loss"].iter().zip(graph) {
                let v = own.get(name).unwrap();
                assert!(
                    close(v, g, 1e-4),
                    "{what} step {step} {name}: {v} vs graph {g}"
                );
            }
        }
        let pairs = [
            ("critics", n1.qf.snapshot(), n2.qf.snapshot()),
            ("targets", n1.qf_target.snapshot(), n2.qf_target.snapshot()),
            ("encoder", n1.encoder.snapshot(), n2.encoder.snapshot()),
            ("policy", p1.snapshot(), p2.snapshot()),
        ];
        for (part, own, graph) in pairs {
            for (o, g) in own.iter().zip(&graph) {
                for (i, (a, b)) in o.values.iter().zip(&g.values).enumerate() {
                    assert!(
                        close(*a, *b, 1e-4),
                        "{what} {part} {} [{i}]: {a} vs graph {b}",
                        o.name
                    );
                }
            }
        }
    }

    #[test]
    fn the_step_matches_the_all_graph_step_with_pearls_policy() {
        let sizes = PolicySizes {
            obs_dim: 3,
            action_dim: 2,
            latent_dim: 2,
        };
        let cfg = PearlMlpConfig {
            hidden: vec![16, 16],
            ..Default::default()
        };
        let policy = cfg.init(sizes, &mut seeded(1, 0), &train_device());
        check("PEARL", policy, sizes, vec![16, 16]);
    }

    #[test]
    fn the_step_matches_the_all_graph_step_with_csps_two_samples() {
        let sizes = PolicySizes {
            obs_dim: 3,
            action_dim: 2,
            latent_dim: 2,
        };
        let policy = CspConfig::default().init(sizes, &mut seeded(1, 0), &train_device());
        check("CSP", policy, sizes, vec![16, 16]);
    }
}
