//! The table of environments: ids, sizes, task parameters with their sampling ranges, and a
//! constructor for each. `csp envs` prints it; [`make_env`] builds from it.

use super::{EnvError, MetaEnv, Task, cartpole, lunarlander, pendulum};

/// One physical parameter that varies across an env's tasks.
///
/// Ranges are unions of half-open intervals `[lo, hi)`; a parameter is sampled by picking one
/// interval with equal probability and then a uniform value inside it.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ParamSpec {
    /// Name, as tasks and `--task` JSON spell it (the Gymnasium attribute where there is one).
    pub name: &'static str,
    /// What the parameter is, with its unit.
    pub doc: &'static str,
    /// The value of the Gymnasium original; a `--task` that leaves the parameter out gets it.
    pub default: f64,
    /// Intervals the training tasks are drawn from.
    pub train: &'static [(f64, f64)],
    /// Intervals the test tasks are drawn from.
    pub test: &'static [(f64, f64)],
    /// Whether the value must be strictly positive (masses, lengths).
    pub positive: bool,
}

/// What an env's observation holds: the names of its values, in order, and a note on what the
/// names leave out. `csp envs` prints it, and `csp envs --json` writes it, as one line: the names
/// in brackets, then the note in parentheses.
#[derive(Clone, Copy, Debug)]
pub struct ObsDoc {
    /// Short identifiers of the observation values, in order. Formulas name their inputs by
    /// them ([`super::input_names`]), so exported formulas and golden files spell them so too.
    pub names: &'static [&'static str],
    /// What the values are beyond their names (scaling, clipping, which MuJoCo arrays); empty
    /// when the names say it all.
    pub note: &'static str,
}

impl std::fmt::Display for ObsDoc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}]", self.names.join(", "))?;
        if !self.note.is_empty() {
            write!(f, " ({})", self.note)?;
        }
        Ok(())
    }
}

// As the line it prints, so that `csp envs --json` keeps `obs_doc` a string.
impl serde::Serialize for ObsDoc {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

/// Static description of one environment.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct EnvSpec {
    /// The id, as the CLI and presets name it.
    pub id: &'static str,
    /// The Gymnasium environment whose dynamics, observation and reward it reproduces.
    pub gym_id: &'static str,
    /// One line on what varies.
    pub summary: &'static str,
    /// Observation size n.
    pub obs_dim: usize,
    /// Action size A (actions are in `[-1, 1]^A`).
    pub action_dim: usize,
    /// What the observation holds, in order: the one list of its values' names.
    pub obs_doc: ObsDoc,
    /// The shape of the JSON physical state that `reset_to_state` (and `csp env rollout --state`)
    /// takes.
    pub state_doc: &'static str,
    /// Episode length: `truncated` is set from this step on.
    pub max_path_length: usize,
    /// Number of training tasks (the front of the task list).
    pub num_train_tasks: usize,
    /// Number of test tasks (the back of the task list).
    pub num_test_tasks: usize,
    /// Whether the test tasks come from ranges disjoint from the training ranges.
    pub test_out_of_distribution: bool,
    /// The task parameters, in the order tasks list them.
    pub params: &'static [ParamSpec],
    /// Builds the env with the task list of `seed`.
    #[serde(skip)]
    pub make: fn(u64) -> Box<dyn MetaEnv>,
}

impl EnvSpec {
    /// Builds a task of this env from a JSON object of parameter values.
    ///
    /// Parameters that the object leaves out take their Gymnasium default; an unknown key is an
    /// error that names the valid keys. The task gets id `u32::MAX` (it is not from the list).
    pub fn task_from_json(&self, value: &serde_json::Value) -> Result<Task, EnvError> {
        let invalid = |why: String| EnvError::Invalid { what: "task", why };
        let obj = value.as_object().ok_or_else(|| {
            invalid(format!(
                "expected a JSON object such as {}, got `{value}`",
                self.example_task()
            ))
        })?;
        for (key, v) in obj {
            if !self.params.iter().any(|p| p.name == key) {
                return Err(invalid(format!(
                    "unknown parameter `{key}` for {}; valid keys: {}",
                    self.id,
                    self.param_names()
                )));
            }
            if v.as_f64().is_none() {
                return Err(invalid(format!(
                    "parameter `{key}` must be a number, got `{v}`"
                )));
            }
        }
        let task = Task {
            id: u32::MAX,
            params: self
                .params
                .iter()
                .map(|p| {
                    let v = obj
                        .get(p.name)
                        .and_then(|v| v.as_f64())
                        .unwrap_or(p.default);
                    (p.name.to_string(), v)
                })
                .collect(),
        };
        self.param_values(&task)?;
        Ok(task)
    }

    /// Checks `task` against this env's parameters and returns their values in spec order.
    ///
    /// Every parameter must be present exactly once, finite, and positive where the spec says so;
    /// unknown names are an error that lists the valid ones.
    pub fn param_values(&self, task: &Task) -> Result<Vec<f64>, EnvError> {
        let invalid = |why: String| EnvError::Invalid { what: "task", why };
        for (name, _) in &task.params {
            if !self.params.iter().any(|p| p.name == name) {
                return Err(invalid(format!(
                    "unknown parameter `{name}` for {}; valid keys: {}",
                    self.id,
                    self.param_names()
                )));
            }
        }
        self.params
            .iter()
            .map(|p| {
                let mut found = task.params.iter().filter(|(n, _)| n == p.name);
                let (_, v) = found.next().ok_or_else(|| {
                    invalid(format!("parameter `{}` is missing for {}", p.name, self.id))
                })?;
                if found.next().is_some() {
                    return Err(invalid(format!("parameter `{}` is given twice", p.name)));
                }
                if !v.is_finite() || (p.positive && *v <= 0.0) {
                    let need = if p.positive {
                        "a finite number > 0"
                    } else {
                        "a finite number"
                    };
                    return Err(invalid(format!(
                        "parameter `{}` must be {need}, got {v}",
                        p.name
                    )));
                }
                Ok(*v)
            })
            .collect()
    }

    /// The parameter names, comma separated.
    pub fn param_names(&self) -> String {
        self.params
            .iter()
            .map(|p| p.name)
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// A `--task` JSON object with the default values, for messages and help.
    pub fn example_task(&self) -> String {
        let fields: Vec<String> = self
            .params
            .iter()
            .map(|p| format!("\"{}\": {:?}", p.name, p.default))
            .collect();
        format!("{{{}}}", fields.join(", "))
    }
}

/// Samples one value from a union of half-open intervals: an interval with equal probability,
/// then a uniform value in it.
pub(crate) fn sample_from(rng: &mut impl rand::Rng, intervals: &[(f64, f64)]) -> f64 {
    let (lo, hi) = if intervals.len() == 1 {
        intervals[0]
    } else {
        intervals[rng.random_range(0..intervals.len())]
    };
    rng.random_range(lo..hi)
}

/// Draws the task list of an env: `num_train` tasks from the train ranges, then `num_test` from the
/// test ranges, each parameter independently, in the order of `params`.
pub(crate) fn sample_tasks(
    seed: u64,
    params: &[ParamSpec],
    num_train: usize,
    num_test: usize,
) -> Vec<Task> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..num_train + num_test)
        .map(|i| Task {
            id: i as u32,
            params: params
                .iter()
                .map(|p| {
                    let ranges = if i < num_train { p.train } else { p.test };
                    (p.name.to_string(), sample_from(&mut rng, ranges))
                })
                .collect(),
        })
        .collect()
}

#[cfg(not(feature = "mujoco"))]
static SPECS: [EnvSpec; 3] = [cartpole::SPEC, pendulum::SPEC, lunarlander::SPEC];
#[cfg(feature = "mujoco")]
static SPECS: [EnvSpec; 7] = [
    cartpole::SPEC,
    pendulum::SPEC,
    lunarlander::SPEC,
    super::mujoco::INVERTED_DOUBLE_PENDULUM_SPEC,
    super::mujoco::HOPPER_SPEC,
    super::mujoco::WALKER2D_SPEC,
    super::mujoco::CHEETAH_VEL_SPEC,
];

/// The ids of the MuJoCo envs, which exist only in builds with the cargo feature `mujoco`.
pub const MUJOCO_ENV_IDS: [&str; 4] = [
    "inverted-double-pendulum-params",
    "hopper-params",
    "walker2d-params",
    "cheetah-vel-ood",
];

/// Observation names of `inverted-double-pendulum-params`. The MuJoCo envs' names are here, not
/// in their specs (which take them from here), because the specs exist only with the `mujoco`
/// feature and [`super::input_names`] names the inputs of their formulas in every build.
pub(crate) const INVERTED_DOUBLE_PENDULUM_OBS: &[&str] = &[
    "x", "sin_q1", "sin_q2", "cos_q1", "cos_q2", "x_dot", "q1_dot", "q2_dot", "f_c",
];
/// Observation names of `hopper-params` (see [`INVERTED_DOUBLE_PENDULUM_OBS`]).
pub(crate) const HOPPER_OBS: &[&str] = &[
    "z",
    "angle",
    "thigh",
    "leg",
    "foot",
    "x_dot",
    "z_dot",
    "angle_dot",
    "thigh_dot",
    "leg_dot",
    "foot_dot",
];
/// Observation names of `walker2d-params` (see [`INVERTED_DOUBLE_PENDULUM_OBS`]).
pub(crate) const WALKER2D_OBS: &[&str] = &[
    "z",
    "angle",
    "thigh",
    "leg",
    "foot",
    "thigh_l",
    "leg_l",
    "foot_l",
    "x_dot",
    "z_dot",
    "angle_dot",
    "thigh_dot",
    "leg_dot",
    "foot_dot",
    "thigh_l_dot",
    "leg_l_dot",
    "foot_l_dot",
];
/// Observation names of `cheetah-vel-ood` (see [`INVERTED_DOUBLE_PENDULUM_OBS`]).
pub(crate) const CHEETAH_VEL_OBS: &[&str] = &[
    "z",
    "angle",
    "bthigh",
    "bshin",
    "bfoot",
    "fthigh",
    "fshin",
    "ffoot",
    "x_dot",
    "z_dot",
    "angle_dot",
    "bthigh_dot",
    "bshin_dot",
    "bfoot_dot",
    "fthigh_dot",
    "fshin_dot",
    "ffoot_dot",
];

/// The observation names of MuJoCo env `id` in any build, with or without the `mujoco` feature
/// (empty for an id that is no MuJoCo env).
pub(crate) fn mujoco_obs_names(id: &str) -> &'static [&'static str] {
    const NAMES: [&[&str]; 4] = [
        INVERTED_DOUBLE_PENDULUM_OBS,
        HOPPER_OBS,
        WALKER2D_OBS,
        CHEETAH_VEL_OBS,
    ];
    MUJOCO_ENV_IDS
        .iter()
        .position(|&m| m == id)
        .map_or(&[], |i| NAMES[i])
}

/// The MuJoCo env ids that this build lacks (all of them without the `mujoco` feature).
pub fn unavailable_env_ids() -> &'static [&'static str] {
    if cfg!(feature = "mujoco") {
        &[]
    } else {
        &MUJOCO_ENV_IDS
    }
}

/// All environments, in the order `csp envs` lists them.
pub fn env_specs() -> &'static [EnvSpec] {
    &SPECS
}

/// The spec of environment `id`.
///
/// A MuJoCo env id in a build without the `mujoco` feature is [`EnvError::NeedsMujoco`], which
/// says how to get it.
pub fn env_spec(id: &str) -> Result<&'static EnvSpec, EnvError> {
    if unavailable_env_ids().contains(&id) {
        return Err(EnvError::NeedsMujoco { id: id.to_string() });
    }
    env_specs()
        .iter()
        .find(|s| s.id == id)
        .ok_or_else(|| EnvError::UnknownEnv {
            id: id.to_string(),
            valid: env_specs()
                .iter()
                .map(|s| s.id)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// Builds environment `id` with the task list of `seed` (the list is a pure function of the seed).
pub fn make_env(id: &str, seed: u64) -> Result<Box<dyn MetaEnv>, EnvError> {
    Ok((env_spec(id)?.make)(seed))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_match_envs() {
        for spec in env_specs() {
            let env = make_env(spec.id, 3).unwrap();
            assert_eq!(env.id(), spec.id);
            assert_eq!(env.obs_dim(), spec.obs_dim);
            assert_eq!(env.action_dim(), spec.action_dim);
            assert_eq!(env.max_path_length(), spec.max_path_length);
            assert_eq!(env.num_train_tasks(), spec.num_train_tasks);
            assert_eq!(
                env.tasks().len(),
                spec.num_train_tasks + spec.num_test_tasks
            );
            for task in env.tasks() {
                spec.param_values(task).unwrap();
            }
        }
    }

    #[test]
    fn observation_names_are_the_specs() {
        for spec in env_specs() {
            assert_eq!(spec.obs_doc.names.len(), spec.obs_dim, "{}", spec.id);
            assert_eq!(super::super::input_names(spec.id), spec.obs_doc.names);
        }
        for id in MUJOCO_ENV_IDS {
            let names = super::super::input_names(id);
            assert!(!names.is_empty(), "{id}");
            if let Ok(spec) = env_spec(id) {
                assert_eq!(names, spec.obs_doc.names, "{id}");
            }
        }
        assert_eq!(super::super::input_names("nope"), &[] as &[&str]);
        let cartpole = env_spec("cartpole-fl-ood").unwrap();
        assert_eq!(cartpole.obs_doc.to_string(), "[x, x_dot, theta, theta_dot]");
        let json = serde_json::to_value(cartpole).unwrap();
        assert_eq!(json["obs_doc"], "[x, x_dot, theta, theta_dot]");
    }

    #[test]
    fn mujoco_ids_are_specs_exactly_with_the_feature() {
        let with_feature = cfg!(feature = "mujoco");
        assert_eq!(unavailable_env_ids().is_empty(), with_feature);
        for id in MUJOCO_ENV_IDS {
            assert_eq!(env_specs().iter().any(|s| s.id == id), with_feature);
            match make_env(id, 0) {
                Ok(env) => {
                    assert!(with_feature);
                    assert_eq!(env.id(), id);
                }
                Err(e) => {
                    assert!(!with_feature, "{e}");
                    assert!(matches!(e, EnvError::NeedsMujoco { .. }));
                    let text = e.to_string();
                    assert!(
                        text.contains("--features mujoco")
                            && text.contains("bash scripts/setup-mujoco.sh"),
                        "{text}"
                    );
                }
            }
        }
    }

    #[test]
    fn unknown_env_lists_valid_ids() {
        let e = make_env("nope", 0).err().unwrap().to_string();
        assert!(
            e.contains("cartpole-fl-ood") && e.contains("pendulum-params"),
            "{e}"
        );
    }

    #[test]
    fn task_json() {
        let spec = env_spec("cartpole-fl-ood").unwrap();
        let t = spec
            .task_from_json(&serde_json::json!({"length": 0.6}))
            .unwrap();
        assert_eq!(t.get("force_mag"), Some(10.0));
        assert_eq!(t.get("length"), Some(0.6));
        let e = spec
            .task_from_json(&serde_json::json!({"mass": 1}))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`mass`") && e.contains("valid keys: force_mag, length"),
            "{e}"
        );
        let e = spec
            .task_from_json(&serde_json::json!({"length": -1}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("> 0"), "{e}");
        let e = spec
            .task_from_json(&serde_json::json!([1]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("JSON object"), "{e}");
        assert_eq!(spec.example_task(), r#"{"force_mag": 10.0, "length": 0.5}"#);
    }
}
