//! `pendulum-params`: Gymnasium Pendulum-v1 with tasks that vary gravity, mass and length (CARL's
//! context features), train and test tasks from the same distribution.
//!
//! The physics is Pendulum-v1's, in `f64` as NumPy computes it: one explicit step of 0.05 s with
//! the angular speed clipped to `[-8, 8]`, torque `u = 2 a` for an action `a` in `[-1, 1]` (the
//! box `[-2, 2]`), reward `-(angle_normalize(th)^2 + 0.1 thdot^2 + 0.001 u^2)` from the state
//! before the step, observation `[cos th, sin th, thdot]` rounded to `f32`. Episodes never
//! terminate; `truncated` is set on step 200 and every step after it (Gymnasium's `TimeLimit`).
//! `sin`/`cos` are the platform's (`f64::sin`, glibc on Linux), the functions NumPy calls for
//! `float64` scalars; this env only runs on the host.

use super::registry::{self, EnvSpec, ObsDoc, ParamSpec};
use super::{EnvError, MetaEnv, Step, Task, parse_state, unit_to_box, validate_action};
use core::f64::consts::PI;
use rand::{Rng, SeedableRng};

/// The env id.
pub const ID: &str = "pendulum-params";
/// Episode length (Pendulum-v1's own time limit).
pub const MAX_PATH_LENGTH: usize = 200;
/// Training tasks at the front of the list.
pub const NUM_TRAIN_TASKS: usize = 40;
/// Test tasks at the back of the list (same distribution as training).
pub const NUM_TEST_TASKS: usize = 10;
/// Largest torque (N m): the action box is `[-MAX_TORQUE, MAX_TORQUE]`.
pub const MAX_TORQUE: f64 = 2.0;
/// Largest angular speed (rad/s); the speed is clipped to it after each step.
pub const MAX_SPEED: f64 = 8.0;
/// Time step (s).
pub const DT: f64 = 0.05;

/// The task parameters: each uniform in `[0.5, 1.5)` times Gymnasium's default.
pub const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "g",
        doc: "gravity (m/s^2)",
        default: PendulumPhysics::DEFAULT.g,
        train: &[(5.0, 15.0)],
        test: &[(5.0, 15.0)],
        positive: false,
    },
    ParamSpec {
        name: "m",
        doc: "mass (kg)",
        default: PendulumPhysics::DEFAULT.m,
        train: &[(0.5, 1.5)],
        test: &[(0.5, 1.5)],
        positive: true,
    },
    ParamSpec {
        name: "l",
        doc: "length (m)",
        default: PendulumPhysics::DEFAULT.l,
        train: &[(0.5, 1.5)],
        test: &[(0.5, 1.5)],
        positive: true,
    },
];

/// The registry entry.
pub const SPEC: EnvSpec = EnvSpec {
    id: ID,
    gym_id: "Pendulum-v1",
    summary: "Pendulum swing-up; gravity, mass and length vary, test tasks from the same \
              distribution",
    obs_dim: 3,
    action_dim: 1,
    obs_doc: ObsDoc {
        names: &["cos_th", "sin_th", "th_dot"],
        note: "cos and sin of the angle theta, and its rate",
    },
    state_doc: "[theta, theta_dot]",
    max_path_length: MAX_PATH_LENGTH,
    num_train_tasks: NUM_TRAIN_TASKS,
    num_test_tasks: NUM_TEST_TASKS,
    test_out_of_distribution: false,
    params: PARAMS,
    make,
};

fn make(seed: u64) -> Box<dyn MetaEnv> {
    Box::new(PendulumParamsEnv::new(seed))
}

/// Physical parameters of one pendulum task.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PendulumPhysics {
    /// Gravity (m/s^2).
    pub g: f64,
    /// Mass (kg).
    pub m: f64,
    /// Length (m).
    pub l: f64,
}

impl PendulumPhysics {
    /// Gymnasium Pendulum-v1 defaults.
    pub const DEFAULT: Self = Self {
        g: 10.0,
        m: 1.0,
        l: 1.0,
    };
}

/// The physical state `[theta, theta_dot]` (theta = 0 is upright; it is not wrapped).
pub type PendulumState = [f64; 2];

/// Gymnasium's `angle_normalize`: `((x + pi) mod 2 pi) - pi` with NumPy's floored modulo.
pub fn angle_normalize(x: f64) -> f64 {
    let two_pi = 2.0 * PI;
    let mut r = (x + PI) % two_pi;
    if r < 0.0 {
        r += two_pi;
    }
    r - PI
}

/// The cost of being in `state` and applying torque `u` (the reward is its negative).
pub fn cost(state: &PendulumState, u: f64) -> f64 {
    let [th, thdot] = *state;
    let n = angle_normalize(th);
    n * n + 0.1 * (thdot * thdot) + 0.001 * (u * u)
}

/// One step of Pendulum-v1 under torque `u` (clipped to `[-2, 2]`), written term by term as
/// Gymnasium writes it so the rounding is the same.
pub fn step(p: &PendulumPhysics, state: &PendulumState, u: f64) -> PendulumState {
    let [th, thdot] = *state;
    let u = u.clamp(-MAX_TORQUE, MAX_TORQUE);
    let newthdot =
        thdot + (3.0 * p.g / (2.0 * p.l) * th.sin() + 3.0 / (p.m * (p.l * p.l)) * u) * DT;
    let newthdot = newthdot.clamp(-MAX_SPEED, MAX_SPEED);
    let newth = th + newthdot * DT;
    [newth, newthdot]
}

/// The observation `[cos th, sin th, thdot]` as `f32`.
pub fn observe(state: &PendulumState) -> [f32; 3] {
    let [th, thdot] = *state;
    [th.cos() as f32, th.sin() as f32, thdot as f32]
}

/// The task list of `seed`: 40 training then 10 test tasks, all with g U[5, 15), m U[0.5, 1.5) and
/// l U[0.5, 1.5), drawn from `ChaCha8Rng::seed_from_u64(seed)`.
pub fn sample_tasks(seed: u64) -> Vec<Task> {
    registry::sample_tasks(seed, PARAMS, NUM_TRAIN_TASKS, NUM_TEST_TASKS)
}

/// The physics of `task` (validated: all three parameters present and finite, m and l positive).
pub fn params_of(task: &Task) -> Result<PendulumPhysics, EnvError> {
    let v = SPEC.param_values(task)?;
    Ok(PendulumPhysics {
        g: v[0],
        m: v[1],
        l: v[2],
    })
}

/// The `pendulum-params` environment.
#[derive(Clone, Debug)]
pub struct PendulumParamsEnv {
    tasks: Vec<Task>,
    task: Task,
    params: PendulumPhysics,
    state: Option<PendulumState>,
    elapsed: usize,
}

impl PendulumParamsEnv {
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
        }
    }

    /// The physics of the current task.
    pub fn params(&self) -> &PendulumPhysics {
        &self.params
    }

    /// The current task.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// The physical state `[theta, theta_dot]`, once reset.
    pub fn state(&self) -> Option<PendulumState> {
        self.state
    }

    fn start(&mut self, state: PendulumState) -> Vec<f32> {
        self.state = Some(state);
        self.elapsed = 0;
        observe(&state).to_vec()
    }
}

impl MetaEnv for PendulumParamsEnv {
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

    /// theta uniform in `[-pi, pi)`, theta_dot uniform in `[-1, 1)`, as Gymnasium, from
    /// `ChaCha8Rng::seed_from_u64(seed)`.
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let th = rng.random_range(-PI..PI);
        let thdot = rng.random_range(-1.0..1.0);
        self.start([th, thdot])
    }

    /// `state` is `[theta, theta_dot]`, two finite numbers.
    fn reset_to_state(&mut self, state: &serde_json::Value) -> Result<Vec<f32>, EnvError> {
        let s = parse_state::<2>(state, SPEC.state_doc)?;
        Ok(self.start(s))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        validate_action(action, 1)?;
        let state = self.state.as_ref().ok_or(EnvError::NotReset)?;
        let u = unit_to_box(action[0], -MAX_TORQUE, MAX_TORQUE);
        let reward = -cost(state, u);
        let next = step(&self.params, state, u);
        self.state = Some(next);
        self.elapsed += 1;
        Ok(Step {
            obs: observe(&next).to_vec(),
            reward,
            terminated: false,
            truncated: self.elapsed >= MAX_PATH_LENGTH,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_are_a_pure_function_of_the_seed() {
        assert_eq!(sample_tasks(3), sample_tasks(3));
        assert_ne!(sample_tasks(3), sample_tasks(4));
        assert_eq!(PendulumParamsEnv::new(3).tasks(), &sample_tasks(3)[..]);
    }

    #[test]
    fn task_ranges() {
        for seed in 0..20 {
            let tasks = sample_tasks(seed);
            assert_eq!(tasks.len(), 50);
            for t in &tasks {
                let p = params_of(t).unwrap();
                assert!((5.0..15.0).contains(&p.g), "{t}");
                assert!((0.5..1.5).contains(&p.m), "{t}");
                assert!((0.5..1.5).contains(&p.l), "{t}");
            }
        }
    }

    #[test]
    fn angle_normalize_is_floored() {
        assert_eq!(angle_normalize(0.0), 0.0);
        assert!((angle_normalize(2.0 * PI + 0.5) - 0.5).abs() < 1e-12);
        assert!((angle_normalize(-2.0 * PI - 0.5) + 0.5).abs() < 1e-12);
        assert!((angle_normalize(-0.5) + 0.5).abs() < 1e-15);
        assert!((angle_normalize(3.5) - (3.5 - 2.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn reset_is_deterministic_and_in_range() {
        let mut env = PendulumParamsEnv::new(0);
        assert_eq!(env.reset(9), env.reset(9));
        for seed in 0..100 {
            env.reset(seed);
            let [th, thdot] = env.state().unwrap();
            assert!((-PI..PI).contains(&th) && (-1.0..1.0).contains(&thdot));
        }
    }

    #[test]
    fn step_reward_and_flags() {
        let mut env = PendulumParamsEnv::new(0);
        env.set_task_params(&SPEC.task_from_json(&serde_json::json!({})).unwrap())
            .unwrap();
        env.reset_to_state(&serde_json::json!([0.0, 0.0])).unwrap();
        let s = env.step(&[0.5]).unwrap();
        // Upright at rest: the cost is the torque term only; thdot = 3 u / (m l^2) dt = 0.15.
        assert_eq!(s.reward, -0.001);
        let [th, thdot] = env.state().unwrap();
        assert!(
            (thdot - 0.15).abs() < 1e-15 && (th - 0.15 * DT).abs() < 1e-15,
            "{th} {thdot}"
        );
        // Speed clipping.
        env.reset_to_state(&serde_json::json!([1.0, 7.9])).unwrap();
        env.step(&[1.0]).unwrap();
        assert_eq!(env.state().unwrap()[1], MAX_SPEED);
        for t in 2..=MAX_PATH_LENGTH + 1 {
            let s = env.step(&[0.0]).unwrap();
            assert!(!s.terminated);
            assert_eq!(s.truncated, t >= MAX_PATH_LENGTH);
        }
    }

    #[test]
    fn errors() {
        let mut env = PendulumParamsEnv::new(0);
        assert!(matches!(env.step(&[0.0]), Err(EnvError::NotReset)));
        env.reset(0);
        assert!(matches!(
            env.step(&[f32::NEG_INFINITY]),
            Err(EnvError::NonFiniteAction { .. })
        ));
        let e = env
            .reset_to_state(&serde_json::json!([0.0, 0.0, 0.0, 0.0]))
            .unwrap_err();
        assert!(e.to_string().contains("[theta, theta_dot]"), "{e}");
    }
}
