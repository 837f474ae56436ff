//! Meta-environments: a family of tasks that share dynamics and differ in physical parameters.
//!
//! Each environment exposes its task list as a pure function of a seed (train tasks first, test
//! tasks last), takes continuous actions in `[-1, 1]^A` (mapped affinely onto the env's own action
//! box, as rlkit's `NormalizedBoxEnv` does) and reports Gymnasium's `terminated` / `truncated`.
//! The interface is object safe so physics engines (Box2D, MuJoCo) fit behind it too.

use std::fmt;

/// What went wrong inside an environment.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EnvError {
    /// No environment of that id exists.
    #[error("unknown environment `{id}`; valid ids: {valid}")]
    UnknownEnv {
        /// The id asked for.
        id: String,
        /// The ids that exist, comma separated.
        valid: String,
    },
    /// An action had the wrong length.
    #[error("action has {got} values, the environment takes {expected}")]
    ActionDim {
        /// Length given.
        got: usize,
        /// Length expected.
        expected: usize,
    },
    /// An action value was NaN or infinite.
    #[error("action value {index} is not finite ({value})")]
    NonFiniteAction {
        /// Position in the action.
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// A task index outside the task list.
    #[error("task index {index} is out of range (the env has {count} tasks)")]
    TaskIndex {
        /// Index given.
        index: usize,
        /// Number of tasks.
        count: usize,
    },
    /// A task or state description that does not fit the environment.
    #[error("invalid {what}: {why}")]
    Invalid {
        /// What was invalid (for example "task", "state").
        what: &'static str,
        /// Why.
        why: String,
    },
    /// `step` was called before `reset`.
    #[error("step called before reset")]
    NotReset,
    /// A MuJoCo env was asked for in a build without the `mujoco` cargo feature.
    #[error(
        "environment `{id}` needs MuJoCo, which this build leaves out: run \
         `bash scripts/setup-mujoco.sh`, then rebuild with `--features mujoco` (e.g. \
         `cargo build --release -p csp-host --features mujoco`)"
    )]
    NeedsMujoco {
        /// The id asked for.
        id: String,
    },
}

/// One task: named physical parameters, in the order the env documents them.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Task {
    /// Position in the env's task list (train tasks first, test tasks last).
    pub id: u32,
    /// Parameter names and values.
    pub params: Vec<(String, f64)>,
}

impl Task {
    /// The value of parameter `name`, if the task has it.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.params.iter().find(|(n, _)| n == name).map(|(_, v)| *v)
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "task {}", self.id)?;
        for (n, v) in &self.params {
            write!(f, " {n}={v:.4}")?;
        }
        Ok(())
    }
}

/// What one step returns.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Vec<f32>,
    /// Reward of the step, in the env's own scale (reward scaling happens in the trainer).
    pub reward: f64,
    /// The episode ended in a terminal state (Gymnasium's `terminated`).
    pub terminated: bool,
    /// The episode was cut at the time limit (Gymnasium's `truncated`).
    pub truncated: bool,
}

/// A task family with its dynamics.
pub trait MetaEnv: Send {
    /// The env id, as the CLI names it.
    fn id(&self) -> &'static str;
    /// Observation size n.
    fn obs_dim(&self) -> usize;
    /// Action size A.
    fn action_dim(&self) -> usize;
    /// Episode length at which `truncated` is set.
    fn max_path_length(&self) -> usize;
    /// All tasks: the first `num_train_tasks()` are for training, the rest for testing.
    fn tasks(&self) -> &[Task];
    /// Number of training tasks at the front of `tasks()`.
    fn num_train_tasks(&self) -> usize;
    /// Switches to task `index` of `tasks()`.
    fn set_task(&mut self, index: usize) -> Result<(), EnvError> {
        let task = self
            .tasks()
            .get(index)
            .cloned()
            .ok_or(EnvError::TaskIndex {
                index,
                count: self.tasks().len(),
            })?;
        self.set_task_params(&task)
    }
    /// Switches to an arbitrary task given by its parameters (used by sweeps and `env rollout`).
    fn set_task_params(&mut self, task: &Task) -> Result<(), EnvError>;
    /// Starts an episode with the env's own initial-state distribution, seeded.
    fn reset(&mut self, seed: u64) -> Vec<f32>;
    /// Starts an episode from a given physical state (a JSON value whose shape the env documents).
    fn reset_to_state(&mut self, state: &serde_json::Value) -> Result<Vec<f32>, EnvError>;
    /// Applies an action in `[-1, 1]^A`.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
}

pub mod cartpole;
pub mod lunarlander;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod pendulum;
mod registry;

pub use registry::{
    EnvSpec, MUJOCO_ENV_IDS, ObsDoc, ParamSpec, env_spec, env_specs, make_env, unavailable_env_ids,
};

/// Checks that `action` has `expected` values and that all of them are finite.
///
/// Every env calls this first in [`MetaEnv::step`], so a NaN from a diverged policy is reported
/// where it enters instead of poisoning the physics.
pub fn validate_action(action: &[f32], expected: usize) -> Result<(), EnvError> {
    if action.len() != expected {
        return Err(EnvError::ActionDim {
            got: action.len(),
            expected,
        });
    }
    match action.iter().position(|a| !a.is_finite()) {
        Some(index) => Err(EnvError::NonFiniteAction {
            index,
            value: action[index],
        }),
        None => Ok(()),
    }
}

/// Maps one policy action value `a` (clipped to `[-1, 1]` first, as rlkit's `NormalizedBoxEnv`
/// does) onto the env's action interval `[low, high]`, in `f64`.
///
/// The map is `low + (a + 1) * 0.5 * (high - low)`. For a symmetric interval (`low == -high`) it is
/// computed as `a * high`, which is the same affine map without the rounding of `a + 1`; so a box
/// of `[-1, 1]` passes `a` through exactly and Pendulum's `[-2, 2]` gives exactly `2 a`.
pub fn unit_to_box(a: f32, low: f64, high: f64) -> f64 {
    let a = f64::from(a.clamp(-1.0, 1.0));
    if low == -high {
        a * high
    } else {
        low + (a + 1.0) * 0.5 * (high - low)
    }
}

/// Reads a physical state given as a JSON array of `N` finite numbers (`names` documents the
/// order in error messages, e.g. `"[x, x_dot, theta, theta_dot]"`).
pub fn parse_state<const N: usize>(
    state: &serde_json::Value,
    names: &str,
) -> Result<[f64; N], EnvError> {
    let invalid = |why: String| EnvError::Invalid { what: "state", why };
    let values = state
        .as_array()
        .ok_or_else(|| invalid(format!("expected a JSON array {names}, got `{state}`")))?;
    if values.len() != N {
        return Err(invalid(format!(
            "expected {N} values {names}, got {}",
            values.len()
        )));
    }
    let mut out = [0.0; N];
    for (i, (v, o)) in values.iter().zip(out.iter_mut()).enumerate() {
        *o = v
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| invalid(format!("value {i} is not a finite number (`{v}`)")))?;
    }
    Ok(out)
}

/// Returns of a policy that acts uniformly at random in `[-1, 1]^A`: `episodes` episodes on each
/// task of `task_indices`, in that order, one mean per task.
///
/// This is the floor a learning check compares a trained policy against. Each episode runs to
/// termination or `max_path_length()`; the env's initial states and the actions come from one
/// ChaCha8 stream seeded with `seed`, so the numbers are reproducible.
pub fn random_policy_returns(
    env: &mut dyn MetaEnv,
    task_indices: &[usize],
    episodes: usize,
    seed: u64,
) -> Result<Vec<f64>, EnvError> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut action = vec![0.0f32; env.action_dim()];
    let mut means = Vec::with_capacity(task_indices.len());
    for &task in task_indices {
        env.set_task(task)?;
        let mut total = 0.0;
        for _ in 0..episodes {
            env.reset(rng.random());
            for _ in 0..env.max_path_length() {
                for a in action.iter_mut() {
                    *a = rng.random_range(-1.0..=1.0);
                }
                let step = env.step(&action)?;
                total += step.reward;
                if step.terminated || step.truncated {
                    break;
                }
            }
        }
        means.push(total / episodes.max(1) as f64);
    }
    Ok(means)
}

/// Names of the observation values of env `id` (its spec's [`ObsDoc::names`]), for printing
/// formulas; empty for an unknown id, whose formulas print `s0, s1, ...`. A MuJoCo env has its
/// names in a build without the `mujoco` feature too.
pub fn input_names(id: &str) -> &'static [&'static str] {
    match env_spec(id) {
        Ok(spec) => spec.obs_doc.names,
        Err(_) => registry::mujoco_obs_names(id),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_returns_are_reproducible_and_plausible() {
        let mut env = make_env("cartpole-fl-ood", 0).unwrap();
        let tasks: Vec<usize> = (40..50).collect();
        let a = random_policy_returns(env.as_mut(), &tasks, 2, 5).unwrap();
        let b = random_policy_returns(env.as_mut(), &tasks, 2, 5).unwrap();
        assert_eq!(a, b);
        // Random pushes drop the pole within tens of steps: well above 0, far below 200.
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        assert!(mean > 5.0 && mean < 100.0, "{mean}");
        assert!(matches!(
            random_policy_returns(env.as_mut(), &[50], 1, 0),
            Err(EnvError::TaskIndex { index: 50, .. })
        ));
    }

    #[test]
    fn action_checks() {
        assert!(validate_action(&[0.5], 1).is_ok());
        assert!(matches!(
            validate_action(&[0.5, 0.1], 1),
            Err(EnvError::ActionDim {
                got: 2,
                expected: 1
            })
        ));
        assert!(matches!(
            validate_action(&[0.0, f32::NAN], 2),
            Err(EnvError::NonFiniteAction { index: 1, .. })
        ));
        assert!(matches!(
            validate_action(&[f32::INFINITY], 1),
            Err(EnvError::NonFiniteAction { index: 0, .. })
        ));
    }

    #[test]
    fn action_map() {
        assert_eq!(unit_to_box(0.3, -1.0, 1.0), f64::from(0.3f32));
        assert_eq!(unit_to_box(0.3, -2.0, 2.0), 2.0 * f64::from(0.3f32));
        assert_eq!(unit_to_box(7.0, -2.0, 2.0), 2.0);
        assert_eq!(unit_to_box(-7.0, -2.0, 2.0), -2.0);
        assert_eq!(unit_to_box(-1.0, 0.0, 4.0), 0.0);
        assert_eq!(unit_to_box(0.0, 0.0, 4.0), 2.0);
        assert_eq!(unit_to_box(1.0, 0.0, 4.0), 4.0);
    }

    #[test]
    fn state_parsing() {
        let s: [f64; 2] = parse_state(&serde_json::json!([0.5, -1]), "[a, b]").unwrap();
        assert_eq!(s, [0.5, -1.0]);
        let e = parse_state::<2>(&serde_json::json!([0.5]), "[a, b]").unwrap_err();
        assert!(
            e.to_string().contains("expected 2 values [a, b], got 1"),
            "{e}"
        );
        let e = parse_state::<2>(&serde_json::json!({"a": 1}), "[a, b]").unwrap_err();
        assert!(e.to_string().contains("JSON array"), "{e}");
        let e = parse_state::<2>(&serde_json::json!([1, "x"]), "[a, b]").unwrap_err();
        assert!(e.to_string().contains("value 1"), "{e}");
    }
}
