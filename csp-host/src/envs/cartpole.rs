//! `cartpole-fl-ood`: Gymnasium CartPole-v1 with a continuous force and tasks that vary the force
//! magnitude and the pole's half-length; the test tasks lie outside the training ranges.
//!
//! The physics is `csp_core::plants::cartpole` (one definition for host training and the device):
//! Euler steps of 0.02 s in `f64`, force `force_mag * a` for an action `a` in `[-1, 1]` (clipped
//! first). Reward and flags follow Gymnasium 1.x exactly: +1 for every step up to and including
//! the one that terminates (`|x| > 2.4` or `|theta| > 12 deg`), 0 for steps after it (Gymnasium's
//! `steps_beyond_terminated`); `truncated` is set on step 200 and every step after it, as
//! Gymnasium's `TimeLimit` does. The tests in `tests/gym_parity.rs` replay traces recorded from
//! Gymnasium itself.

use super::registry::{self, EnvSpec, ObsDoc, ParamSpec};
use super::{EnvError, MetaEnv, Step, Task, parse_state, unit_to_box, validate_action};
use csp_core::plants::cartpole::{self as plant, CartPoleParams, CartPoleState};
use rand::{Rng, SeedableRng};

/// The env id.
pub const ID: &str = "cartpole-fl-ood";
/// Episode length.
pub const MAX_PATH_LENGTH: usize = 200;
/// Training tasks at the front of the list.
pub const NUM_TRAIN_TASKS: usize = 40;
/// Out-of-distribution test tasks at the back of the list.
pub const NUM_TEST_TASKS: usize = 10;
/// Half-width of the uniform initial-state distribution (all four state values), as Gymnasium.
pub const RESET_BOUND: f64 = 0.05;

/// The task parameters: the ranges of Packer et al. 2018 ("Assessing Generalization in Deep RL");
/// test tasks take both parameters from outside the training box.
pub const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "force_mag",
        doc: "force for an action of 1 (N)",
        default: CartPoleParams::DEFAULT.force_mag,
        train: &[(5.0, 15.0)],
        test: &[(1.0, 5.0), (15.0, 20.0)],
        positive: true,
    },
    ParamSpec {
        name: "length",
        doc: "pole half-length (m); total mass and pole mass-length follow from it",
        default: CartPoleParams::DEFAULT.length,
        train: &[(0.25, 0.75)],
        test: &[(0.05, 0.25), (0.75, 1.0)],
        positive: true,
    },
];

/// The registry entry.
pub const SPEC: EnvSpec = EnvSpec {
    id: ID,
    gym_id: "CartPole-v1",
    summary: "continuous-force CartPole; force magnitude and pole length vary, test tasks out of \
              distribution",
    obs_dim: 4,
    action_dim: 1,
    obs_doc: ObsDoc {
        names: &["x", "x_dot", "theta", "theta_dot"],
        note: "",
    },
    state_doc: "[x, x_dot, theta, theta_dot]",
    max_path_length: MAX_PATH_LENGTH,
    num_train_tasks: NUM_TRAIN_TASKS,
    num_test_tasks: NUM_TEST_TASKS,
    test_out_of_distribution: true,
    params: PARAMS,
    make,
};

fn make(seed: u64) -> Box<dyn MetaEnv> {
    Box::new(CartPoleFlOod::new(seed))
}

/// The task list of `seed`: 40 training tasks (force U[5, 15), length U[0.25, 0.75)), then 10 test
/// tasks (force U[1, 5) or U[15, 20), length U[0.05, 0.25) or U[0.75, 1.0), each side with
/// probability 1/2), drawn from `ChaCha8Rng::seed_from_u64(seed)`.
pub fn sample_tasks(seed: u64) -> Vec<Task> {
    registry::sample_tasks(seed, PARAMS, NUM_TRAIN_TASKS, NUM_TEST_TASKS)
}

/// The physics of `task` (validated: both parameters present, finite and positive).
pub fn params_of(task: &Task) -> Result<CartPoleParams, EnvError> {
    let v = SPEC.param_values(task)?;
    Ok(CartPoleParams::with_task(v[0], v[1]))
}

/// The `cartpole-fl-ood` environment.
#[derive(Clone, Debug)]
pub struct CartPoleFlOod {
    tasks: Vec<Task>,
    task: Task,
    params: CartPoleParams,
    state: Option<CartPoleState>,
    elapsed: usize,
    steps_beyond_terminated: Option<u64>,
}

impl CartPoleFlOod {
    /// The env with the task list of `seed`, set to task 0 and not yet reset.
    pub fn new(seed: u64) -> Self {
        let tasks = sample_tasks(seed);
        let task = tasks[0].clone();
        let params = params_of(&task).expect("sampled tasks are valid");
        Self {
            tasks,
            task,
            params,
            state: None,
            elapsed: 0,
            steps_beyond_terminated: None,
        }
    }

    /// The physics of the current task.
    pub fn params(&self) -> &CartPoleParams {
        &self.params
    }

    /// The current task.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// The physical state `[x, x_dot, theta, theta_dot]` in `f64`, once reset.
    pub fn state(&self) -> Option<CartPoleState> {
        self.state
    }

    fn start(&mut self, state: CartPoleState) -> Vec<f32> {
        self.state = Some(state);
        self.elapsed = 0;
        self.steps_beyond_terminated = None;
        plant::observe(&state).to_vec()
    }
}

impl MetaEnv for CartPoleFlOod {
    fn id(&self) -> &'static str {
        ID
    }

    fn obs_dim(&self) -> usize {
        SPEC.obs_dim
    }

    fn action_dim(&self) -> usize {
        SPEC.action_dim
    }

    fn max_path_length(&self) -> usize {
        MAX_PATH_LENGTH
    }

    fn tasks(&self) -> &[Task] {
        &self.tasks
    }

    fn num_train_tasks(&self) -> usize {
        NUM_TRAIN_TASKS
    }

    fn set_task_params(&mut self, task: &Task) -> Result<(), EnvError> {
        self.params = params_of(task)?;
        self.task = task.clone();
        Ok(())
    }

    /// Each state value uniform in `[-0.05, 0.05)`, from `ChaCha8Rng::seed_from_u64(seed)`.
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let state = core::array::from_fn(|_| rng.random_range(-RESET_BOUND..RESET_BOUND));
        self.start(state)
    }

    /// `state` is `[x, x_dot, theta, theta_dot]`, four finite numbers.
    fn reset_to_state(&mut self, state: &serde_json::Value) -> Result<Vec<f32>, EnvError> {
        let s = parse_state::<4>(state, SPEC.state_doc)?;
        Ok(self.start(s))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        validate_action(action, 1)?;
        let state = self.state.as_ref().ok_or(EnvError::NotReset)?;
        let a = unit_to_box(action[0], -1.0, 1.0);
        let next = plant::step(&self.params, state, a);
        self.state = Some(next);
        self.elapsed += 1;
        let terminated = plant::is_terminal(&next);
        let reward = if !terminated {
            1.0
        } else if let Some(n) = self.steps_beyond_terminated.as_mut() {
            *n += 1;
            0.0
        } else {
            self.steps_beyond_terminated = Some(0);
            1.0
        };
        Ok(Step {
            obs: plant::observe(&next).to_vec(),
            reward,
            terminated,
            truncated: self.elapsed >= MAX_PATH_LENGTH,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inside(v: f64, ranges: &[(f64, f64)]) -> bool {
        ranges.iter().any(|&(lo, hi)| lo <= v && v < hi)
    }

    #[test]
    fn tasks_are_a_pure_function_of_the_seed() {
        assert_eq!(sample_tasks(7), sample_tasks(7));
        assert_ne!(sample_tasks(7), sample_tasks(8));
        assert_eq!(CartPoleFlOod::new(7).tasks(), &sample_tasks(7)[..]);
    }

    #[test]
    fn task_ranges() {
        for seed in 0..20 {
            let tasks = sample_tasks(seed);
            assert_eq!(tasks.len(), 50);
            for (i, t) in tasks.iter().enumerate() {
                assert_eq!(t.id as usize, i);
                let f = t.get("force_mag").unwrap();
                let l = t.get("length").unwrap();
                if i < NUM_TRAIN_TASKS {
                    assert!((5.0..15.0).contains(&f) && (0.25..0.75).contains(&l), "{t}");
                } else {
                    assert!(
                        inside(f, PARAMS[0].test) && inside(l, PARAMS[1].test),
                        "{t}"
                    );
                    // Out of distribution: outside the training box in both parameters.
                    assert!(
                        !inside(f, PARAMS[0].train) && !inside(l, PARAMS[1].train),
                        "{t}"
                    );
                }
            }
        }
    }

    #[test]
    fn test_tasks_use_both_sides() {
        let tasks: Vec<Task> = (0..10)
            .flat_map(|s| sample_tasks(s).split_off(40))
            .collect();
        let low_f = tasks
            .iter()
            .filter(|t| t.get("force_mag").unwrap() < 5.0)
            .count();
        let low_l = tasks
            .iter()
            .filter(|t| t.get("length").unwrap() < 0.25)
            .count();
        assert!(
            (25..=75).contains(&low_f),
            "{low_f} of 100 on the low force side"
        );
        assert!(
            (25..=75).contains(&low_l),
            "{low_l} of 100 on the low length side"
        );
    }

    #[test]
    fn reset_is_deterministic_and_in_range() {
        let mut env = CartPoleFlOod::new(0);
        let a = env.reset(5);
        let b = env.reset(5);
        assert_eq!(a, b);
        assert_ne!(a, env.reset(6));
        for seed in 0..100 {
            env.reset(seed);
            assert!(env.state().unwrap().iter().all(|v| v.abs() <= RESET_BOUND));
        }
    }

    #[test]
    fn step_follows_the_plant() {
        let mut env = CartPoleFlOod::new(0);
        env.set_task_params(
            &SPEC
                .task_from_json(&serde_json::json!({"force_mag": 12.0}))
                .unwrap(),
        )
        .unwrap();
        env.reset(1);
        let s0 = env.state().unwrap();
        let step = env.step(&[0.25]).unwrap();
        let want = plant::step(&CartPoleParams::with_task(12.0, 0.5), &s0, 0.25);
        assert_eq!(env.state().unwrap(), want);
        assert_eq!(step.obs, plant::observe(&want).to_vec());
        assert_eq!(step.reward, 1.0);
        assert!(!step.terminated && !step.truncated);
        // Actions beyond the box are clipped.
        let mut a = env.clone();
        let mut b = env.clone();
        assert_eq!(a.step(&[3.0]).unwrap(), b.step(&[1.0]).unwrap());
    }

    #[test]
    fn reward_and_flags_as_gymnasium() {
        let mut env = CartPoleFlOod::new(0);
        env.reset_to_state(&serde_json::json!([0.0, 0.0, 0.2, 2.0]))
            .unwrap();
        let s = env.step(&[0.0]).unwrap();
        assert!(s.terminated);
        assert_eq!(s.reward, 1.0, "the terminating step pays +1");
        let s = env.step(&[0.0]).unwrap();
        assert!(s.terminated);
        assert_eq!(s.reward, 0.0, "steps beyond termination pay 0");
        // Time limit.
        env.reset_to_state(&serde_json::json!([0.0, 0.0, 0.0, 0.0]))
            .unwrap();
        for t in 1..=MAX_PATH_LENGTH + 2 {
            let s = env.step(&[0.0]).unwrap();
            assert!(!s.terminated);
            assert_eq!(s.truncated, t >= MAX_PATH_LENGTH, "step {t}");
        }
    }

    #[test]
    fn errors() {
        let mut env = CartPoleFlOod::new(0);
        assert!(matches!(env.step(&[0.0]), Err(EnvError::NotReset)));
        env.reset(0);
        assert!(matches!(
            env.step(&[f32::NAN]),
            Err(EnvError::NonFiniteAction { index: 0, .. })
        ));
        assert!(matches!(
            env.step(&[0.0, 0.0]),
            Err(EnvError::ActionDim { .. })
        ));
        assert!(matches!(
            env.set_task(50),
            Err(EnvError::TaskIndex {
                index: 50,
                count: 50
            })
        ));
        assert!(env.reset_to_state(&serde_json::json!([0.0, 0.0])).is_err());
        let bad = Task {
            id: 0,
            params: vec![("force_mag".into(), 1.0), ("mass".into(), 1.0)],
        };
        assert!(env.set_task_params(&bad).is_err());
        env.set_task(45).unwrap();
        assert_eq!(env.task(), &env.tasks()[45]);
    }
}
