//! The MuJoCo environments (cargo feature `mujoco`): Gymnasium 1.4.0's v5 InvertedDoublePendulum,
//! Hopper, Walker2d and HalfCheetah with their default options, on MuJoCo 3.17.0 through
//! `mujoco-rs`, the same library build the PyPI `mujoco==3.17.0` wheel ships.
//!
//! - `inverted-double-pendulum-params`, `hopper-params`, `walker2d-params`: the v5 physics,
//!   observation, reward and termination, with tasks that multiply every element of the model
//!   file's `body_mass`, `body_inertia`, `dof_damping` and `geom_friction` independently (see
//!   [`params`]), as `rand_param_envs`' `RandomEnv` does. 40 train and 10 test tasks from the same
//!   distribution, 200 steps.
//! - `cheetah-vel-ood`: HalfCheetah-v5 physics and observation with the reward
//!   `-|v_x - v_goal| - 0.05 sum a^2` (`v_x = (x_after - x_before) / dt`, Gymnasium's
//!   `x_velocity`), no termination, 200 steps; 50 train goal velocities in `[0, 2.5)` and 15 test
//!   ones in `[2.5, 3.0)`.
//!
//! A step is Gymnasium's `do_simulation`: `ctrl = action`, `frame_skip` calls of `mj_step`, then
//! `mj_rnePostConstraint`. The policy's action in `[-1, 1]^A` is mapped onto the model's
//! `ctrlrange` with [`unit_to_box`] (all four are `[-1, 1]`, so the action passes through, clipped).
//! Control costs are computed as Gymnasium computes them for its `float32` actions: the sum of
//! squares and the product with the weight in `f32` (NumPy keeps `float32`), added to the `f64`
//! terms. Observations are Gymnasium's `float64` values rounded to `f32`.
//!
//! Switching task copies the model file's model, applies the multipliers and makes fresh
//! `mjData`, so a `reset` (or `reset_to_state`) must follow before `step`. `reset(seed)` draws v5's
//! reset noise from `ChaCha8Rng::seed_from_u64(seed)`; `reset_to_state` takes
//! `{"qpos": [...], "qvel": [...]}` and does what Gymnasium's `reset` followed by `set_state` does
//! (`mj_resetData`, copy, `mj_forward`).
//!
//! The model files are Gymnasium's (`gymnasium/envs/mujoco/assets/`, fetched by
//! `scripts/setup-mujoco.sh`), embedded at build time. Every env owns its `mjModel` and `mjData`
//! (`MjModel` and `MjData<Box<MjModel>>` are `Send` in `mujoco-rs`), so no `unsafe` is needed.

pub mod params;

use super::registry::{self, EnvSpec, ObsDoc, ParamSpec};
use super::{EnvError, MetaEnv, Step, Task, unit_to_box, validate_action};
use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use std::sync::OnceLock;

/// Episode length of all four envs.
pub const MAX_PATH_LENGTH: usize = 200;

macro_rules! model_file {
    ($file:literal) => {
        include_str!(concat!(env!("CSP_MUJOCO_ASSETS"), "/", $file))
    };
}

/// Which Gymnasium v5 env an instance reproduces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// InvertedDoublePendulum-v5 (`inverted-double-pendulum-params`).
    InvertedDoublePendulum,
    /// Hopper-v5 (`hopper-params`).
    Hopper,
    /// Walker2d-v5 (`walker2d-params`).
    Walker2d,
    /// HalfCheetah-v5 with a goal velocity (`cheetah-vel-ood`).
    HalfCheetah,
}

impl Kind {
    /// All four, in registry order.
    pub const ALL: [Kind; 4] = [
        Kind::InvertedDoublePendulum,
        Kind::Hopper,
        Kind::Walker2d,
        Kind::HalfCheetah,
    ];

    /// The registry entry.
    pub fn spec(self) -> &'static EnvSpec {
        match self {
            Kind::InvertedDoublePendulum => &INVERTED_DOUBLE_PENDULUM_SPEC,
            Kind::Hopper => &HOPPER_SPEC,
            Kind::Walker2d => &WALKER2D_SPEC,
            Kind::HalfCheetah => &CHEETAH_VEL_SPEC,
        }
    }

    /// The Gymnasium model file's name.
    pub fn model_file(self) -> &'static str {
        match self {
            Kind::InvertedDoublePendulum => "inverted_double_pendulum.xml",
            Kind::Hopper => "hopper.xml",
            Kind::Walker2d => "walker2d_v5.xml",
            Kind::HalfCheetah => "half_cheetah.xml",
        }
    }

    /// The model file's text (embedded at build time).
    pub fn model_xml(self) -> &'static str {
        match self {
            Kind::InvertedDoublePendulum => model_file!("inverted_double_pendulum.xml"),
            Kind::Hopper => model_file!("hopper.xml"),
            Kind::Walker2d => model_file!("walker2d_v5.xml"),
            Kind::HalfCheetah => model_file!("half_cheetah.xml"),
        }
    }

    /// MuJoCo steps per env step (the v5 defaults).
    pub fn frame_skip(self) -> usize {
        match self {
            Kind::InvertedDoublePendulum | Kind::HalfCheetah => 5,
            Kind::Hopper | Kind::Walker2d => 4,
        }
    }

    /// The v5 `reset_noise_scale`.
    fn reset_noise_scale(self) -> f64 {
        match self {
            Kind::InvertedDoublePendulum | Kind::HalfCheetah => 0.1,
            Kind::Hopper | Kind::Walker2d => 5e-3,
        }
    }

    /// Whether v5 draws the qvel noise from a normal distribution (else uniform, like qpos).
    fn normal_qvel_noise(self) -> bool {
        matches!(self, Kind::InvertedDoublePendulum | Kind::HalfCheetah)
    }

    /// The model file's model: compiled once per process (MuJoCo warns about
    /// `half_cheetah.xml`'s deprecated `settotalmass` each time it compiles it), then copied.
    pub fn load_model(self) -> MjModel {
        static MODELS: [OnceLock<MjModel>; 4] = [const { OnceLock::new() }; 4];
        MODELS[self as usize]
            .get_or_init(|| {
                MjModel::from_xml_string(self.model_xml())
                    .unwrap_or_else(|e| panic!("embedded {} does not load: {e}", self.model_file()))
            })
            .clone()
    }
}

const STATE_DOC: &str = "{\"qpos\": [nq numbers], \"qvel\": [nv numbers]} (MuJoCo's generalized \
                         positions and velocities, set exactly, then mj_forward, as Gymnasium's \
                         set_state)";

const PARAMS_SUMMARY: &str = "every body mass and inertia element x 1.5^k, dof damping x 1.3^k, \
                              geom friction element x 1.5^k, each k ~ U[-3, 3); test tasks from \
                              the same distribution";

fn make_idp(seed: u64) -> Box<dyn MetaEnv> {
    Box::new(MujocoEnv::new(Kind::InvertedDoublePendulum, seed))
}
fn make_hopper(seed: u64) -> Box<dyn MetaEnv> {
    Box::new(MujocoEnv::new(Kind::Hopper, seed))
}
fn make_walker2d(seed: u64) -> Box<dyn MetaEnv> {
    Box::new(MujocoEnv::new(Kind::Walker2d, seed))
}
fn make_cheetah(seed: u64) -> Box<dyn MetaEnv> {
    Box::new(MujocoEnv::new(Kind::HalfCheetah, seed))
}

/// `inverted-double-pendulum-params`.
pub const INVERTED_DOUBLE_PENDULUM_SPEC: EnvSpec = EnvSpec {
    id: "inverted-double-pendulum-params",
    gym_id: "InvertedDoublePendulum-v5",
    summary: PARAMS_SUMMARY,
    obs_dim: 9,
    action_dim: 1,
    obs_doc: ObsDoc {
        names: registry::INVERTED_DOUBLE_PENDULUM_OBS,
        note: "velocities clip(qvel, -10, 10), f_c = clip(qfrc_constraint[0], -10, 10)",
    },
    state_doc: STATE_DOC,
    max_path_length: MAX_PATH_LENGTH,
    num_train_tasks: 40,
    num_test_tasks: 10,
    test_out_of_distribution: false,
    params: params::INVERTED_DOUBLE_PENDULUM,
    make: make_idp,
};

/// `hopper-params`.
pub const HOPPER_SPEC: EnvSpec = EnvSpec {
    id: "hopper-params",
    gym_id: "Hopper-v5",
    summary: PARAMS_SUMMARY,
    obs_dim: 11,
    action_dim: 3,
    obs_doc: ObsDoc {
        names: registry::HOPPER_OBS,
        note: "qpos[1..], then clip(qvel, -10, 10)",
    },
    state_doc: STATE_DOC,
    max_path_length: MAX_PATH_LENGTH,
    num_train_tasks: 40,
    num_test_tasks: 10,
    test_out_of_distribution: false,
    params: params::HOPPER,
    make: make_hopper,
};

/// `walker2d-params`.
pub const WALKER2D_SPEC: EnvSpec = EnvSpec {
    id: "walker2d-params",
    gym_id: "Walker2d-v5",
    summary: PARAMS_SUMMARY,
    obs_dim: 17,
    action_dim: 6,
    obs_doc: ObsDoc {
        names: registry::WALKER2D_OBS,
        note: "qpos[1..], then clip(qvel, -10, 10); _l is the left leg",
    },
    state_doc: STATE_DOC,
    max_path_length: MAX_PATH_LENGTH,
    num_train_tasks: 40,
    num_test_tasks: 10,
    test_out_of_distribution: false,
    params: params::WALKER2D,
    make: make_walker2d,
};

/// The one parameter of `cheetah-vel-ood`.
pub const CHEETAH_VEL_PARAMS: &[ParamSpec] = &[ParamSpec {
    name: "goal_velocity",
    doc: "target forward velocity of the torso (m/s); HalfCheetah-v5 has none, 0 stands for it",
    default: 0.0,
    train: &[(0.0, 2.5)],
    test: &[(2.5, 3.0)],
    positive: false,
}];

/// `cheetah-vel-ood`.
pub const CHEETAH_VEL_SPEC: EnvSpec = EnvSpec {
    id: "cheetah-vel-ood",
    gym_id: "HalfCheetah-v5",
    summary: "HalfCheetah running at a goal velocity, reward -|v_x - v_goal| - 0.05 sum a^2; test \
              velocities lie above the training range",
    obs_dim: 17,
    action_dim: 6,
    obs_doc: ObsDoc {
        names: registry::CHEETAH_VEL_OBS,
        note: "qpos[1..], then qvel; b and f are the back and front leg",
    },
    state_doc: STATE_DOC,
    max_path_length: MAX_PATH_LENGTH,
    num_train_tasks: 50,
    num_test_tasks: 15,
    test_out_of_distribution: true,
    params: CHEETAH_VEL_PARAMS,
    make: make_cheetah,
};

/// The control cost weight of `cheetah-vel-ood` (the reward's `0.05 sum a^2`).
pub const CHEETAH_CTRL_COST_WEIGHT: f64 = 0.05;
/// Hopper-v5's and Walker2d-v5's control cost weight.
pub const LOCOMOTION_CTRL_COST_WEIGHT: f64 = 1e-3;

/// `weight * sum(a^2)` as NumPy computes it for a `float32` action: squares, a left-to-right
/// sum and the product with the weight, all in `f32`.
pub fn control_cost_f32(weight: f64, ctrl: &[f64]) -> f64 {
    let mut sum = 0.0f32;
    for &a in ctrl {
        let a = a as f32;
        sum += a * a;
    }
    f64::from(weight as f32 * sum)
}

/// One model element a task parameter multiplies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Target {
    /// `body_mass[body]`.
    Mass(usize),
    /// `body_inertia[body][axis]`.
    Inertia(usize, usize),
    /// `dof_damping[dof]`.
    Damping(usize),
    /// `geom_friction[geom][component]`.
    Friction(usize, usize),
}

/// The element that parameter `name` (`body_mass.BODY`, `body_inertia.BODY.{x,y,z}`,
/// `dof_damping.JOINT`, `geom_friction.GEOM.{slide,spin,roll}`) multiplies in `model`.
fn resolve(model: &MjModel, name: &str) -> Option<Target> {
    let (field, rest) = name.split_once('.')?;
    let component = |rest: &str, names: [&str; 3]| {
        let (obj, c) = rest.rsplit_once('.')?;
        Some((obj.to_string(), names.iter().position(|n| *n == c)?))
    };
    match field {
        "body_mass" => model
            .name_to_id(MjtObjBase::mjOBJ_BODY, rest)
            .map(Target::Mass),
        "body_inertia" => {
            let (obj, c) = component(rest, ["x", "y", "z"])?;
            let b = model.name_to_id(MjtObjBase::mjOBJ_BODY, &obj)?;
            Some(Target::Inertia(b, c))
        }
        "dof_damping" => {
            let j = model.name_to_id(MjtObjBase::mjOBJ_JOINT, rest)?;
            let dof = usize::try_from(*model.jnt_dofadr().get(j)?).ok()?;
            Some(Target::Damping(dof))
        }
        "geom_friction" => {
            let (obj, c) = component(rest, ["slide", "spin", "roll"])?;
            let g = model.name_to_id(MjtObjBase::mjOBJ_GEOM, &obj)?;
            Some(Target::Friction(g, c))
        }
        _ => None,
    }
}

/// One of the four MuJoCo envs.
pub struct MujocoEnv {
    kind: Kind,
    /// The model file's model, which the task multipliers apply to.
    base: MjModel,
    /// What each task parameter multiplies (empty for `cheetah-vel-ood`).
    targets: Vec<Target>,
    /// The current task's model and its simulation state.
    data: MjData<Box<MjModel>>,
    tasks: Vec<Task>,
    task: Task,
    goal_velocity: f64,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    ctrl_range: Vec<[f64; 2]>,
    ctrl: Vec<f64>,
    dt: f64,
    started: bool,
    elapsed: usize,
}

impl std::fmt::Debug for MujocoEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MujocoEnv")
            .field("id", &self.kind.spec().id)
            .field("task", &self.task)
            .field("started", &self.started)
            .field("elapsed", &self.elapsed)
            .finish_non_exhaustive()
    }
}

/// The task list of `kind` for `seed` (train tasks first): each parameter of the spec drawn in
/// order from `ChaCha8Rng::seed_from_u64(seed)`, as every env of the registry does.
pub fn sample_tasks(kind: Kind, seed: u64) -> Vec<Task> {
    let spec = kind.spec();
    registry::sample_tasks(seed, spec.params, spec.num_train_tasks, spec.num_test_tasks)
}

impl MujocoEnv {
    /// The env with the task list of `seed`, set to task 0 and not yet reset.
    pub fn new(kind: Kind, seed: u64) -> Self {
        let base = kind.load_model();
        let targets: Vec<Target> = if kind == Kind::HalfCheetah {
            Vec::new()
        } else {
            kind.spec()
                .params
                .iter()
                .map(|p| {
                    resolve(&base, p.name).unwrap_or_else(|| {
                        panic!("{}: parameter {} names nothing", kind.model_file(), p.name)
                    })
                })
                .collect()
        };
        let data = MjData::new(Box::new(base.clone()));
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        let ctrl_range = base.actuator_ctrlrange().to_vec();
        let dt = base.opt().timestep * kind.frame_skip() as f64;
        let tasks = sample_tasks(kind, seed);
        let mut env = Self {
            kind,
            base,
            targets,
            data,
            task: tasks[0].clone(),
            tasks,
            goal_velocity: 0.0,
            init_qpos,
            init_qvel,
            ctrl: vec![0.0; ctrl_range.len()],
            ctrl_range,
            dt,
            started: false,
            elapsed: 0,
        };
        let task = env.task.clone();
        env.set_task_params(&task).expect("sampled tasks are valid");
        env
    }

    /// Which env this is.
    pub fn kind(&self) -> Kind {
        self.kind
    }

    /// The current task.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// The current task's model (the model file's, with the task's multipliers applied).
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The model file's model.
    pub fn base_model(&self) -> &MjModel {
        &self.base
    }

    /// Generalized positions.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Generalized velocities.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Env step length: `timestep * frame_skip` (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Gymnasium's `set_state` after `mj_resetData`: copies `qpos` and `qvel` (exact lengths,
    /// checked by the callers) and runs `mj_forward`.
    fn start(&mut self, qpos: &[f64], qvel: &[f64]) -> Vec<f32> {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.started = true;
        self.elapsed = 0;
        self.observe()
    }

    /// The v5 observation, rounded to `f32`.
    fn observe(&self) -> Vec<f32> {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let clip = |v: f64| v.clamp(-10.0, 10.0);
        let obs: Vec<f64> = match self.kind {
            Kind::InvertedDoublePendulum => {
                let mut o = vec![qpos[0]];
                o.extend(qpos[1..].iter().map(|q| q.sin()));
                o.extend(qpos[1..].iter().map(|q| q.cos()));
                o.extend(qvel.iter().map(|&v| clip(v)));
                o.push(clip(self.data.qfrc_constraint()[0]));
                o
            }
            Kind::Hopper | Kind::Walker2d => qpos[1..]
                .iter()
                .copied()
                .chain(qvel.iter().map(|&v| clip(v)))
                .collect(),
            Kind::HalfCheetah => qpos[1..].iter().chain(qvel).copied().collect(),
        };
        obs.into_iter().map(|v| v as f32).collect()
    }

    /// Hopper-v5's and Walker2d-v5's `is_healthy` (false for NaN, as NumPy's comparisons are).
    fn is_healthy(&self) -> bool {
        let qpos = self.data.qpos();
        let (z, angle) = (qpos[1], qpos[2]);
        match self.kind {
            Kind::Hopper => {
                let state_ok = qpos[2..]
                    .iter()
                    .chain(self.data.qvel())
                    .all(|&s| -100.0 < s && s < 100.0);
                state_ok && 0.7 < z && z < f64::INFINITY && -0.2 < angle && angle < 0.2
            }
            Kind::Walker2d => 0.8 < z && z < 2.0 && -1.0 < angle && angle < 1.0,
            _ => true,
        }
    }
}

impl MetaEnv for MujocoEnv {
    fn id(&self) -> &'static str {
        self.kind.spec().id
    }

    fn obs_dim(&self) -> usize {
        self.kind.spec().obs_dim
    }

    fn action_dim(&self) -> usize {
        self.kind.spec().action_dim
    }

    fn max_path_length(&self) -> usize {
        MAX_PATH_LENGTH
    }

    fn tasks(&self) -> &[Task] {
        &self.tasks
    }

    fn num_train_tasks(&self) -> usize {
        self.kind.spec().num_train_tasks
    }

    /// Copies the model file's model, multiplies each element by its parameter's `1.5^k` (`1.3^k`
    /// for damping) and makes fresh `mjData`; `cheetah-vel-ood` only sets the goal velocity. Either
    /// way the next `step` needs a `reset` first.
    fn set_task_params(&mut self, task: &Task) -> Result<(), EnvError> {
        let values = self.kind.spec().param_values(task)?;
        if self.kind == Kind::HalfCheetah {
            self.goal_velocity = values[0];
        } else {
            let mut model = self.base.clone();
            let params = self.kind.spec().params;
            for ((target, &k), p) in self.targets.iter().zip(&values).zip(params) {
                let base = if matches!(target, Target::Damping(_)) {
                    1.3f64
                } else {
                    1.5
                };
                let m = base.powf(k);
                if !(m.is_finite() && m > 0.0) {
                    return Err(EnvError::Invalid {
                        what: "task",
                        why: format!(
                            "parameter `{}` = {k} gives the multiplier {base}^{k} = {m}, which \
                             is not a finite positive number",
                            p.name
                        ),
                    });
                }
                match *target {
                    Target::Mass(b) => model.body_mass_mut()[b] = self.base.body_mass()[b] * m,
                    Target::Inertia(b, c) => {
                        model.body_inertia_mut()[b][c] = self.base.body_inertia()[b][c] * m
                    }
                    Target::Damping(d) => {
                        model.dof_damping_mut()[d] = self.base.dof_damping()[d] * m
                    }
                    Target::Friction(g, c) => {
                        model.geom_friction_mut()[g][c] = self.base.geom_friction()[g][c] * m
                    }
                }
            }
            self.data = MjData::new(Box::new(model));
        }
        self.task = task.clone();
        self.started = false;
        Ok(())
    }

    /// v5's reset noise from `ChaCha8Rng::seed_from_u64(seed)`: qpos = init + U[-s, s) per
    /// element, then qvel = init + U[-s, s) (Hopper, Walker2d; s = 0.005) or init + s N(0, 1)
    /// (InvertedDoublePendulum, HalfCheetah; s = 0.1).
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let s = self.kind.reset_noise_scale();
        let qpos: Vec<f64> = self
            .init_qpos
            .iter()
            .map(|q| q + rng.random_range(-s..s))
            .collect();
        let normal = self.kind.normal_qvel_noise();
        let qvel: Vec<f64> = self
            .init_qvel
            .iter()
            .map(|v| {
                if normal {
                    v + s * rng.sample::<f64, _>(StandardNormal)
                } else {
                    v + rng.random_range(-s..s)
                }
            })
            .collect();
        self.start(&qpos, &qvel)
    }

    /// `state` is `{"qpos": [nq finite numbers], "qvel": [nv finite numbers]}`.
    fn reset_to_state(&mut self, state: &serde_json::Value) -> Result<Vec<f32>, EnvError> {
        let invalid = |why: String| EnvError::Invalid { what: "state", why };
        let obj = state
            .as_object()
            .ok_or_else(|| invalid(format!("expected a JSON object {STATE_DOC}, got `{state}`")))?;
        if let Some(key) = obj.keys().find(|k| *k != "qpos" && *k != "qvel") {
            return Err(invalid(format!(
                "unknown key `{key}`; expected {STATE_DOC}"
            )));
        }
        let read = |key: &str, n: usize| -> Result<Vec<f64>, EnvError> {
            let values = obj
                .get(key)
                .and_then(|v| v.as_array())
                .ok_or_else(|| invalid(format!("`{key}` must be an array of {n} numbers")))?;
            if values.len() != n {
                return Err(invalid(format!(
                    "`{key}` has {} values, {} has {n}",
                    values.len(),
                    self.kind.spec().id
                )));
            }
            values
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                        invalid(format!("`{key}` value {i} is not a finite number (`{v}`)"))
                    })
                })
                .collect()
        };
        let qpos = read("qpos", self.init_qpos.len())?;
        let qvel = read("qvel", self.init_qvel.len())?;
        Ok(self.start(&qpos, &qvel))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        validate_action(action, self.ctrl.len())?;
        if !self.started {
            return Err(EnvError::NotReset);
        }
        for ((c, &a), [lo, hi]) in self.ctrl.iter_mut().zip(action).zip(&self.ctrl_range) {
            *c = unit_to_box(a, *lo, *hi);
        }
        let x_before = self.data.qpos()[0];
        self.data.ctrl_mut().copy_from_slice(&self.ctrl);
        for _ in 0..self.kind.frame_skip() {
            self.data.step();
        }
        self.data.rne_post_constraint();
        self.elapsed += 1;
        let x_velocity = (self.data.qpos()[0] - x_before) / self.dt;
        let (reward, terminated) = match self.kind {
            Kind::InvertedDoublePendulum => {
                let [x, _, y] = self.data.site_xpos()[0];
                let terminated = y <= 1.0;
                let qvel = self.data.qvel();
                let (v1, v2) = (qvel[1], qvel[2]);
                let dist_penalty = 0.01 * (x * x) + (y - 2.0) * (y - 2.0);
                let vel_penalty = 1e-3 * (v1 * v1) + 5e-3 * (v2 * v2);
                let alive_bonus = if terminated { 0.0 } else { 10.0 };
                (alive_bonus - dist_penalty - vel_penalty, terminated)
            }
            Kind::Hopper | Kind::Walker2d => {
                let healthy = self.is_healthy();
                let healthy_reward = if healthy { 1.0 } else { 0.0 };
                let cost = control_cost_f32(LOCOMOTION_CTRL_COST_WEIGHT, &self.ctrl);
                ((x_velocity + healthy_reward) - cost, !healthy)
            }
            Kind::HalfCheetah => {
                let cost = control_cost_f32(CHEETAH_CTRL_COST_WEIGHT, &self.ctrl);
                (-(x_velocity - self.goal_velocity).abs() + -cost, false)
            }
        };
        Ok(Step {
            obs: self.observe(),
            reward,
            terminated,
            truncated: self.elapsed >= MAX_PATH_LENGTH,
        })
    }
}

#[cfg(test)]
mod tests;
