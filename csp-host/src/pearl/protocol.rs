//! The evaluation protocol of the authors' `_do_eval` (docs/design.md section 11).
//!
//! Per task and run: start from the prior with an empty online context; roll out whole
//! trajectories with deterministic actions until at least `num_steps_per_eval` steps, appending
//! every transition to the online context; z is resampled from the current belief after each
//! trajectory, and from the `num_exp_traj_eval`-th trajectory on the posterior is inferred from
//! the whole online context after each trajectory. The run's score is the return of the last
//! trajectory.

use super::buffer::Batch;
use super::encoder::{Belief, ContextEncoder};
use super::sampler::rollout;
use crate::envs::{EnvError, MetaEnv};
use crate::nn::rng::Rng;
use crate::policies::{Actor, PolicyError};

/// Section `[eval]`: how often and how much the trainer evaluates.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Runs per task.
    pub num_evals: usize,
    /// Steps per run (whole trajectories until at least this many).
    pub num_steps_per_eval: usize,
    /// Trajectories on the prior before the posterior is used.
    pub num_exp_traj_eval: usize,
    /// Random train tasks evaluated for the train-return column (0 skips it).
    pub train_tasks: usize,
    /// Evaluate every this many iterations (and at the last).
    pub every: usize,
}

impl Default for EvalConfig {
    /// The authors': 2 runs of 600 steps, 2 exploration trajectories, every iteration, with 10
    /// train tasks.
    fn default() -> Self {
        Self {
            num_evals: 2,
            num_steps_per_eval: 600,
            num_exp_traj_eval: 2,
            train_tasks: 10,
            every: 1,
        }
    }
}

impl EvalConfig {
    /// The protocol for trajectories of at most `max_path_length` steps, deterministic actions
    /// (the authors' setting) and context rows as the encoder reads them.
    pub fn protocol(&self, max_path_length: usize, use_next_obs_in_context: bool) -> Protocol {
        Protocol {
            num_evals: self.num_evals,
            num_steps_per_eval: self.num_steps_per_eval,
            num_exp_traj_eval: self.num_exp_traj_eval,
            max_path_length,
            deterministic: true,
            use_next_obs_in_context,
        }
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), crate::config::ConfigError> {
        use crate::config::check;
        check::positive("eval.num_evals", self.num_evals)?;
        check::positive("eval.num_steps_per_eval", self.num_steps_per_eval)?;
        check::positive("eval.num_exp_traj_eval", self.num_exp_traj_eval)?;
        check::positive("eval.every", self.every)
    }
}

/// Settings of one protocol run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Protocol {
    /// Runs per task.
    pub num_evals: usize,
    /// Steps per run (whole trajectories until at least this many).
    pub num_steps_per_eval: usize,
    /// Trajectories on the prior before the posterior is used.
    pub num_exp_traj_eval: usize,
    /// Trajectory length limit.
    pub max_path_length: usize,
    /// Deterministic actions `tanh(mean)` (the authors' setting).
    pub deterministic: bool,
    /// Whether context rows include the next observation.
    pub use_next_obs_in_context: bool,
}

/// Errors of an evaluation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The policy cannot run on this task.
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// The outcome on one task.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskEval {
    /// Task index in the env's list.
    pub task: usize,
    /// Score of each run (return of its last trajectory).
    pub scores: Vec<f64>,
    /// Returns of every trajectory of every run, in order.
    pub trajectory_returns: Vec<Vec<f64>>,
}

impl TaskEval {
    /// Mean score over runs.
    pub fn mean(&self) -> f64 {
        self.scores.iter().sum::<f64>() / self.scores.len().max(1) as f64
    }
}

/// Evaluates `policy` on task `task` of `env`. `encoder` is `None` for policies that ignore the
/// latent (the LQR oracle), which then stays a prior sample.
pub fn evaluate_task(
    env: &mut dyn MetaEnv,
    task: usize,
    policy: &mut dyn Actor,
    encoder: Option<&ContextEncoder>,
    latent_dim: usize,
    cfg: &Protocol,
    rng: &mut Rng,
) -> Result<TaskEval, EvalError> {
    env.set_task(task)?;
    let task_def = env.tasks()[task].clone();
    policy.set_rollout_task(&task_def)?;
    let mut scores = Vec::with_capacity(cfg.num_evals);
    let mut all = Vec::with_capacity(cfg.num_evals);
    for _ in 0..cfg.num_evals {
        let mut belief = encoder.map_or_else(|| Belief::prior(latent_dim), ContextEncoder::prior);
        let z = belief.sample(rng);
        policy.set_rollout_z(&z, rng);
        let mut context = Batch::default();
        let mut steps = 0;
        let mut trajs = 0;
        let mut returns = Vec::new();
        while steps < cfg.num_steps_per_eval {
            let path = rollout(env, policy, cfg.max_path_length, cfg.deterministic, rng)?;
            steps += path.len();
            trajs += 1;
            returns.push(path.ret);
            path.transitions.iter().for_each(|t| context.push(t));
            let z = belief.sample(rng);
            policy.set_rollout_z(&z, rng);
            if let Some(enc) = encoder.filter(|_| trajs >= cfg.num_exp_traj_eval) {
                belief = enc.belief(&context.context_rows(cfg.use_next_obs_in_context));
                let z = belief.sample(rng);
                policy.set_rollout_z(&z, rng);
            }
        }
        scores.push(*returns.last().expect("at least one trajectory"));
        all.push(returns);
    }
    Ok(TaskEval {
        task,
        scores,
        trajectory_returns: all,
    })
}

/// Evaluates on several tasks; returns one [`TaskEval`] per task.
pub fn evaluate_tasks(
    env: &mut dyn MetaEnv,
    tasks: &[usize],
    policy: &mut dyn Actor,
    encoder: Option<&ContextEncoder>,
    latent_dim: usize,
    cfg: &Protocol,
    rng: &mut Rng,
) -> Result<Vec<TaskEval>, EvalError> {
    tasks
        .iter()
        .map(|&t| evaluate_task(env, t, policy, encoder, latent_dim, cfg, rng))
        .collect()
}
