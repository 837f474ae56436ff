//! Rollouts and PEARL's data-collection schedule (docs/design.md section 5.1).
//!
//! `collect` reproduces rlkit's `collect_data`: the belief starts at the prior, whole
//! trajectories run until at least the requested number of steps (so it overshoots), z is
//! resampled from the current belief after every trajectory, and with posterior updates the
//! belief is re-inferred after every trajectory from one context minibatch of the task's encoder
//! buffer.

use super::buffer::{MultiTaskBuffer, Transition};
use super::encoder::ContextEncoder;
use crate::envs::{EnvError, MetaEnv};
use crate::nn::rng::Rng;
use crate::policies::Actor;
use rand::RngCore;

/// Section `[collect]`: PEARL's data collection per iteration (rlkit's names).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollectConfig {
    /// Steps collected on every train task at iteration 0 (prior z, both buffers).
    pub num_initial_steps: usize,
    /// Train tasks visited for data collection per iteration (with replacement).
    pub num_tasks_sample: usize,
    /// Steps per visited task with z from the prior, into both buffers.
    pub num_steps_prior: usize,
    /// Steps per visited task with z from the posterior, RL buffer only.
    pub num_extra_rl_steps_posterior: usize,
    /// Trajectory length limit.
    pub max_path_length: usize,
}

impl Default for CollectConfig {
    /// The authors' CartPole, Hopper, Walker2d and IDP values.
    fn default() -> Self {
        Self {
            num_initial_steps: 2000,
            num_tasks_sample: 5,
            num_steps_prior: 400,
            num_extra_rl_steps_posterior: 600,
            max_path_length: 200,
        }
    }
}

impl CollectConfig {
    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), crate::config::ConfigError> {
        use crate::config::check;
        check::positive("collect.max_path_length", self.max_path_length)?;
        check::holds(
            "collect.num_initial_steps",
            0,
            "at least 1 when num_steps_prior is 0 (the buffers would stay empty)",
            self.num_initial_steps > 0 || self.num_steps_prior > 0,
        )?;
        check::holds(
            "collect.num_steps_prior",
            0,
            "at least 1 when num_extra_rl_steps_posterior > 0 (posterior context comes from it)",
            self.num_extra_rl_steps_posterior == 0 || self.num_steps_prior > 0,
        )
    }
}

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
    policy: &mut dyn Actor,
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
    policy: &mut dyn Actor,
    encoder: &ContextEncoder,
    rl_buffer: &mut MultiTaskBuffer,
    enc_buffer: &mut MultiTaskBuffer,
    spec: CollectSpec,
    sizes: CollectSizes,
    rng: &mut Rng,
) -> Result<usize, EnvError> {
    let mut belief = encoder.prior();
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
