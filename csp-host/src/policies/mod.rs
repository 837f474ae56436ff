//! Policies the trainer can meta-train or evaluate, behind one interface.
//!
//! A [`Policy`] maps an observation and a task latent `z` to an action in `[-1, 1]^A`. It has two
//! paths:
//! - the **training path** on tensors ([`Policy::forward_train`] with autograd for the policy
//!   loss, [`Policy::forward_target`] without gradients for the critic target), batched as
//!   `[T, B, n]` observations with one latent per task `[T, L]`, so that a policy that generates
//!   its weights from `z` (CSP's symbolic network, a hypernetwork) does that once per task;
//! - the **rollout path** on plain slices ([`Policy::set_rollout_z`] once per latent sample, then
//!   [`Policy::act`] per step), which is where CSP regenerates its coefficients and samples its
//!   Bernoulli mask.
//!
//! Policies that are not trained (the LQR oracle) return `false` from [`Policy::trainable`] and
//! only implement the rollout path; evaluation runs them with the same protocol.

pub mod csp;
pub mod hyper;
pub mod lqr;
pub mod pearl_mlp;

use crate::envs::Task;
use crate::nn::rng::Rng;
use crate::nn::{Parameters, Tensor};

/// What the reparameterised training forward returns.
///
/// Rows are `samples` blocks of the `T` tasks: output row block `s * T + t` belongs to task `t`
/// (a policy that draws several structure samples per step, as CSP draws two relaxed masks,
/// returns `samples = 2`; the trainer repeats observations and latents to match).
pub struct PolicyOutput {
    /// `tanh(u)`, shape `[samples * T, B, A]`.
    pub action: Tensor<3>,
    /// The pre-tanh sample `u`, same shape.
    pub pre_tanh: Tensor<3>,
    /// `log pi(a | s, z)` including the tanh correction, shape `[samples * T, B, 1]`.
    pub log_prob: Tensor<3>,
    /// Number of sample blocks (1 for an ordinary stochastic policy).
    pub samples: usize,
    /// Extra terms added to the policy loss, already weighted, as one-element tensors with their
    /// graph. Names must match [`Policy::extra_loss_names`], in order.
    pub extra_losses: Vec<Tensor<1>>,
}

/// Errors a policy can report.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// The policy cannot act on this env or task.
    #[error("policy `{policy}` does not support {what}")]
    Unsupported {
        /// The policy kind.
        policy: &'static str,
        /// What it does not support.
        what: String,
    },
    /// A checkpointed state does not fit.
    #[error(transparent)]
    State(#[from] crate::nn::NnError),
}

/// The interface between the trainer/evaluator and a policy (see the module docs).
pub trait Policy: Parameters + Send {
    /// The kind, as the CLI names it (`pearl`, `lqr`, `csp`, `hyper`).
    fn kind(&self) -> &'static str;

    /// Whether the trainer optimises this policy. Untrained policies (LQR) are only evaluated.
    fn trainable(&self) -> bool {
        true
    }

    /// Reparameterised forward for the policy loss, with autograd.
    ///
    /// `obs: [T, B, n]`, `z: [T, L]` (already detached from the encoder). Noise is drawn from
    /// `rng`; schedules (CSP's temperature) follow [`Policy::begin_iteration`].
    fn forward_train(&mut self, obs: Tensor<3>, z: Tensor<2>, rng: &mut Rng) -> PolicyOutput;

    /// Sampled action and its log-probability for the critic target, without gradients:
    /// `obs: [T, B, n]`, `z: [T, L]`, returns `([T, B, A], [T, B, 1])` on the inner device.
    fn forward_target(
        &mut self,
        obs: Tensor<3>,
        z: Tensor<2>,
        rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>);

    /// Names of the extra policy-loss terms [`PolicyOutput::extra_losses`] carries (metrics
    /// columns; must not change during a run).
    fn extra_loss_names(&self) -> Vec<&'static str> {
        Vec::new()
    }

    /// Global gradient-norm clip for the policy's Adam step (`None` = no clipping).
    fn grad_clip(&self) -> Option<f32> {
        None
    }

    /// Hook at the start of training iteration `iteration` (0-based), for schedules.
    fn begin_iteration(&mut self, iteration: usize) {
        let _ = iteration;
    }

    /// Rollout path: a new latent sample for the following steps (once per trajectory or
    /// posterior update). CSP regenerates its coefficients and samples its mask here.
    fn set_rollout_z(&mut self, z: &[f32], rng: &mut Rng);

    /// Rollout path: the episode runs on `task` from now on. Only oracle policies (LQR) read it;
    /// learned policies must not.
    fn set_rollout_task(&mut self, task: &Task) -> Result<(), PolicyError> {
        let _ = task;
        Ok(())
    }

    /// Rollout path: the action for `obs` under the current rollout latent. `deterministic`
    /// gives `tanh(mean)`; otherwise a sample, with noise from `rng`.
    ///
    /// Hostile observations never panic. Huge finite values give a finite action in `[-1, 1]`
    /// (the networks saturate through tanh) or, where they overflow, NaN; NaN or infinite values
    /// give NaN for the neural policies (IEEE propagation) and 0 for CSP, whose formula rejects
    /// them. Every env rejects a NaN action (`EnvError::NonFiniteAction`), so training or
    /// evaluation stops with that error rather than learning from garbage. The deployed,
    /// compiled policies return errors instead (`csp_core::EvalError`).
    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Vec<f32>;

    /// Extra state beyond the parameters that a checkpoint must keep (none by default).
    fn extra_state(&self) -> Vec<u8> {
        Vec::new()
    }

    /// Restores [`Policy::extra_state`].
    fn load_extra_state(&mut self, bytes: &[u8]) -> Result<(), PolicyError> {
        let _ = bytes;
        Ok(())
    }

    /// The policy as CSP, for exporting symbolic policies (`None` for other kinds).
    fn as_csp(&self) -> Option<&csp::CspPolicy> {
        None
    }

    /// Extra per-iteration metrics of the current rollout state, as (column name, value); the
    /// names must not change during a run. CSP reports its mean selected paths per action dim.
    fn rollout_metrics(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }

    /// The current rollout policy as a readable formula, where the policy has one (CSP).
    fn rollout_formula(&self, input_names: &[&str]) -> Option<String> {
        let _ = input_names;
        None
    }
}

/// Lower clamp of a policy's log standard deviation (rlkit's).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of a policy's log standard deviation (rlkit's).
pub const LOG_STD_MAX: f32 = 2.0;

/// A rollout action of a tanh-Gaussian policy: `tanh(mean + exp(clamp(log_std)) * eps)` per
/// dimension, with `eps` standard normal from `rng` (one draw per dimension, in order).
pub fn sample_tanh_gaussian(mean: &[f32], log_std: &[f32], rng: &mut Rng) -> Vec<f32> {
    let eps = crate::nn::rng::normals(rng, mean.len());
    mean.iter()
        .zip(log_std)
        .zip(&eps)
        .map(|((m, ls), e)| (m + ls.clamp(LOG_STD_MIN, LOG_STD_MAX).exp() * e).tanh())
        .collect()
}

/// The log-density of a tanh-squashed diagonal Gaussian at pre-tanh `u`, summed over the last
/// axis: `sum[log N(u; mean, std) - log(1 - tanh(u)^2 + 1e-6)]`, shape `[.., .., 1]`.
pub fn tanh_gaussian_log_prob(
    u: Tensor<3>,
    mean: Tensor<3>,
    log_std: Tensor<3>,
    action: Tensor<3>,
) -> Tensor<3> {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    let z = (u - mean) * log_std.clone().neg().exp();
    let log_n = z.powi_scalar(2).mul_scalar(-0.5) - log_std - half_log_2pi;
    let corr = action.powi_scalar(2).neg().add_scalar(1.0 + 1e-6).log();
    (log_n - corr).sum_dim(2)
}

/// `log N(u; mean, std) - log(1 - tanh(u)^2 + 1e-6)` summed, for plain slices (tests, rollouts).
pub fn tanh_gaussian_log_prob_row(u: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    u.iter()
        .zip(mean)
        .zip(log_std)
        .map(|((&u, &m), &ls)| {
            let z = (u - m) / ls.exp();
            let a = u.tanh();
            -0.5 * z * z - ls - half_log_2pi - (1.0 - a * a + 1e-6).ln()
        })
        .sum()
}

/// The policy kinds the CLI knows.
pub const KINDS: &[&str] = &["pearl", "csp", "hyper", "lqr"];
