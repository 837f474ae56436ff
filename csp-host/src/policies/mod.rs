//! Policies the trainer can meta-train or evaluate, behind one interface.
//!
//! A policy maps an observation and a task latent `z` to an action in `[-1, 1]^A`. It has two
//! paths, one trait each:
//! - the **training path** [`TrainPolicy`] on tensors ([`TrainPolicy::forward_train`] with
//!   autograd for the policy loss, [`TrainPolicy::forward_target`] without gradients for the
//!   critic target), batched as
//!   `[T, B, n]` observations with one latent per task `[T, L]`, so that a policy that generates
//!   its weights from `z` (CSP's symbolic network, a hypernetwork) does that once per task; a
//!   policy may also run it on plain buffers with a hand-written backward
//!   ([`TrainPolicy::forward_train_rows`], CSP's), and the graph form is then its reference;
//! - the **rollout path** [`Actor`] on plain slices ([`Actor::set_rollout_z`] once per latent
//!   sample, then [`Actor::act`] per step), which is where CSP regenerates its coefficients and
//!   samples its Bernoulli mask.
//!
//! Policies that are not trained (the LQR oracle) implement only [`Actor`]; evaluation runs
//! them with the same protocol. [`AnyPolicy`] holds one policy of any kind.

mod any;
pub mod csp;
pub mod hyper;
pub mod lqr;
pub mod pearl_mlp;
mod tanh_gaussian;

pub use any::{AnyPolicy, PolicyKind};
pub use tanh_gaussian::{
    LOG_STD_MAX, LOG_STD_MIN, sample_tanh_gaussian, tanh_gaussian_log_prob,
    tanh_gaussian_log_prob_row, tanh_gaussian_rows, tanh_gaussian_rows_backward,
};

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
    /// graph, in [`TrainPolicy::loss_terms`] order.
    pub extra_losses: Vec<Tensor<1>>,
}

/// What a training forward on plain buffers returns ([`TrainPolicy::forward_train_rows`]): the
/// values of [`PolicyOutput`] and what the policy's own backward needs.
pub struct RowsForward {
    /// `tanh(u)`, `[samples * T * B, A]` row-major, rows ordered as [`PolicyOutput`]'s.
    pub action: Vec<f32>,
    /// `log pi(a | s, z)`, one per action row.
    pub log_prob: Vec<f32>,
    /// Number of sample blocks.
    pub samples: usize,
    /// The extra loss terms' values, already weighted, in [`TrainPolicy::loss_terms`] order.
    pub extra_losses: Vec<f32>,
    /// The policy's record of the forward, read back by its backward.
    tape: Box<dyn std::any::Any + Send>,
}

impl RowsForward {
    /// A forward's values with the policy's own record `tape`.
    pub fn new(
        action: Vec<f32>,
        log_prob: Vec<f32>,
        samples: usize,
        extra_losses: Vec<f32>,
        tape: impl std::any::Any + Send,
    ) -> Self {
        Self {
            action,
            log_prob,
            samples,
            extra_losses,
            tape: Box::new(tape),
        }
    }

    /// The policy's record, if it is a `T`.
    pub fn tape<T: 'static>(&self) -> Option<&T> {
        self.tape.downcast_ref()
    }
}

/// The rows `[s, z_task]` a policy's nets read on plain buffers: each of `obs`'s rows of
/// `obs_dim` followed by its task's latent (`z`: one row of `latent` per task, `rows_per_task`
/// observation rows each).
pub(crate) fn state_latent_rows(
    obs: &[f32],
    z: &[f32],
    (obs_dim, latent): (usize, usize),
    rows_per_task: usize,
) -> Vec<f32> {
    let mut x = Vec::with_capacity(obs.len() / obs_dim.max(1) * (obs_dim + latent));
    for (r, o) in obs.chunks_exact(obs_dim).enumerate() {
        let t = r / rows_per_task.max(1);
        x.extend_from_slice(o);
        x.extend_from_slice(&z[t * latent..(t + 1) * latent]);
    }
    x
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

/// The sizes a policy is built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PolicySizes {
    /// Observation size n.
    pub obs_dim: usize,
    /// Action size A.
    pub action_dim: usize,
    /// Latent size L.
    pub latent_dim: usize,
}

/// The rollout path: what collection, evaluation and export need of a policy.
pub trait Actor: Send {
    /// The kind.
    fn kind(&self) -> PolicyKind;

    /// A new latent sample for the following steps (once per trajectory or posterior update).
    /// CSP regenerates its coefficients and samples its mask here.
    fn set_rollout_z(&mut self, z: &[f32], rng: &mut Rng);

    /// The episode runs on `task` from now on. Only oracle policies (LQR) read it; learned
    /// policies must not.
    fn set_rollout_task(&mut self, task: &Task) -> Result<(), PolicyError> {
        let _ = task;
        Ok(())
    }

    /// The action for `obs` under the current rollout latent. `deterministic` gives
    /// `tanh(mean)`; otherwise a sample, with noise from `rng`.
    ///
    /// Hostile observations never panic. Huge finite values give a finite action in `[-1, 1]`
    /// (the networks saturate through tanh) or, where they overflow, NaN; NaN or infinite values
    /// give NaN for the neural policies (IEEE propagation) and 0 for CSP, whose formula rejects
    /// them. Every env rejects a NaN action (`EnvError::NonFiniteAction`), so training or
    /// evaluation stops with that error rather than learning from garbage. The deployed,
    /// compiled policies return errors instead (`csp_core::EvalError`).
    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Vec<f32>;
}

/// The training path: what the SAC step and the checkpoint need of a policy it optimises.
pub trait TrainPolicy: Actor + Parameters {
    /// Reparameterised forward for the policy loss, with autograd.
    ///
    /// `obs: [T, B, n]`, `z: [T, L]` (already detached from the encoder). Noise is drawn from
    /// `rng`; schedules (CSP's temperature) follow [`TrainPolicy::begin_iteration`].
    fn forward_train(&mut self, obs: Tensor<3>, z: Tensor<2>, rng: &mut Rng) -> PolicyOutput;

    /// Sampled action and its log-probability for the critic target, without gradients:
    /// `obs: [T, B, n]`, `z: [T, L]`, returns `([T, B, A], [T, B, 1])` on the inner device.
    fn forward_target(
        &mut self,
        obs: Tensor<3>,
        z: Tensor<2>,
        rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>);

    /// The training forward on plain buffers, outside burn's graph, for a policy with a
    /// hand-written backward ([`TrainPolicy::backward_train_rows`]); `None` (the default) when
    /// it has none, and then `rng` is untouched. `obs`: `T x B` rows of `n`, `z`: `T` rows of
    /// `L` (detached). Draws the same noise from `rng`, in the same order, as
    /// [`TrainPolicy::forward_train`], and computes the same values.
    fn forward_train_rows(
        &mut self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> Option<RowsForward> {
        let _ = (obs, z, tasks, rng);
        None
    }

    /// The gradients of `sum(action * d_action) + d_log_prob * sum(log_prob) + sum(extras)`
    /// with respect to every parameter, in [`Parameters::params`] order (`None`: not reached),
    /// from a forward of [`TrainPolicy::forward_train_rows`].
    ///
    /// # Panics
    /// If the policy has no such forward, or `fwd` is not its own.
    fn backward_train_rows(
        &self,
        fwd: &RowsForward,
        d_action: &[f32],
        d_log_prob: f32,
    ) -> Vec<Option<Vec<f32>>> {
        let _ = (fwd, d_action, d_log_prob);
        unimplemented!("this policy has no forward on rows")
    }

    /// [`TrainPolicy::forward_target`] on plain buffers (`obs`, `z` as in
    /// [`TrainPolicy::forward_train_rows`]): actions `[T * B, A]` and log-probabilities
    /// `[T * B]`, or `None` (the default, `rng` untouched) for the graph path.
    fn forward_target_rows(
        &mut self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        let _ = (obs, z, tasks, rng);
        None
    }

    /// Names of the extra policy-loss terms [`PolicyOutput::extra_losses`] carries, in order
    /// (metrics columns; fixed for a run).
    fn loss_terms(&self) -> &'static [&'static str] {
        &[]
    }

    /// Global gradient-norm clip for the policy's Adam step (`None` = no clipping).
    fn grad_clip(&self) -> Option<f32> {
        None
    }

    /// Hook at the start of training iteration `iteration` (0-based), for schedules.
    fn begin_iteration(&mut self, iteration: usize) {
        let _ = iteration;
    }

    /// Extra state beyond the parameters that a saved agent must keep (none by default).
    fn extra_state(&self) -> Vec<u8> {
        Vec::new()
    }

    /// Restores [`TrainPolicy::extra_state`].
    fn load_extra_state(&mut self, bytes: &[u8]) -> Result<(), PolicyError> {
        let _ = bytes;
        Ok(())
    }
}
