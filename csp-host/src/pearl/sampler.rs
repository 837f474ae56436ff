//! Rollouts and PEARL's data-collection schedule (csp-reference.md 5.2).
//!
//! `collect` reproduces rlkit's `collect_data`: the belief starts at the prior, whole
//! trajectories run until at least the requested number of steps (so it overshoots), z is
//! resampled from the current belief after every trajectory, and with posterior updates the
//! belief is re-inferred after every trajectory from one context minibatch of the task's encoder
//! buffer.

use super::buffer::{MultiTaskBuffer, Transition};
use super::encoder::{Belief, ContextEncoder};
use crate::envs::{EnvError, MetaEnv};
use crate::nn::rng::Rng;
use crate::policies::Policy;
use rand::RngCore;

/// One trajectory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Path {
    /// Its transitions.
    pub transitions: Vec<Transition>,
    /// Undiscounted return.
    pub ret: f64,
}

impl Path {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.transitions.len()
    }

    /// Whether the path has no steps.
    pub fn is_empty(&self) -> bool {
        self.transitions.is_empty()
    }
}

/// Runs one trajectory of at most `max_path_length` steps with the policy's current rollout
/// latent. The env is reset with a seed drawn from `rng`; actions are clipped to `[-1, 1]`.
pub fn rollout(
    env: &mut dyn MetaEnv,
    policy: &mut dyn Policy,
    max_path_length: usize,
    deterministic: bool,
    rng: &mut Rng,
) -> Result<Path, EnvError> {
    let mut obs = env.reset(rng.next_u64());
    let mut path = Path::default();
    for _ in 0..max_path_length {
        let mut action = policy.act(&obs, deterministic, rng);
        for a in &mut action {
            *a = a.clamp(-1.0, 1.0);
        }
        let step = env.step(&action)?;
        path.ret += step.reward;
        let done = step.terminated || step.truncated;
        path.transitions.push(Transition {
            obs: std::mem::replace(&mut obs, step.obs.clone()),
            action,
            reward: step.reward as f32,
            next_obs: step.obs,
            terminal: step.terminated,
        });
        if done {
            break;
        }
    }
    Ok(path)
}

/// What one call of [`collect`] does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CollectSpec {
    /// Minimum number of steps (whole trajectories, so it can overshoot).
    pub num_samples: usize,
    /// Re-infer the posterior from the encoder buffer after every trajectory (else stay on the
    /// prior).
    pub update_posterior: bool,
    /// Also add the transitions to the encoder buffer.
    pub add_to_enc_buffer: bool,
}

/// Sizes the collector needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CollectSizes {
    /// Trajectory length limit.
    pub max_path_length: usize,
    /// Context transitions per posterior inference.
    pub embedding_batch_size: usize,
    /// Whether context rows include the next observation.
    pub use_next_obs_in_context: bool,
}

/// Collects data on train task `task` into the buffers (rlkit `collect_data`); returns the
/// number of env steps taken. The env must already be on that task.
#[allow(clippy::too_many_arguments)]
pub fn collect(
    env: &mut dyn MetaEnv,
    task: usize,
    policy: &mut dyn Policy,
    encoder: &ContextEncoder,
    rl_buffer: &mut MultiTaskBuffer,
    enc_buffer: &mut MultiTaskBuffer,
    spec: CollectSpec,
    sizes: CollectSizes,
    rng: &mut Rng,
) -> Result<usize, EnvError> {
    let mut belief = Belief::prior(encoder.latent_dim());
    let z = belief.sample(rng);
    policy.set_rollout_z(&z, rng);
    let mut total = 0;
    while total < spec.num_samples {
        // obtain_samples with max_trajs = 1 (posterior updates) or unbounded (prior only).
        loop {
            let path = rollout(env, policy, sizes.max_path_length, false, rng)?;
            total += path.len();
            for t in &path.transitions {
                rl_buffer.add(task, t);
                if spec.add_to_enc_buffer {
                    enc_buffer.add(task, t);
                }
            }
            let z = belief.sample(rng);
            policy.set_rollout_z(&z, rng);
            if spec.update_posterior || total >= spec.num_samples {
                break;
            }
        }
        if spec.update_posterior && !enc_buffer.tasks[task].is_empty() {
            let ctx = enc_buffer.sample(task, sizes.embedding_batch_size, rng);
            belief = encoder.belief(&ctx.context_rows(sizes.use_next_obs_in_context));
            let z = belief.sample(rng);
            policy.set_rollout_z(&z, rng);
        }
    }
    Ok(total)
}
