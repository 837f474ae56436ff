//! `csp eval`: the evaluation protocol on a run's agent, per test task, with the LQR oracle
//! beside it where the env has one.

use crate::config::RunConfig;
use crate::nn::rng::seeded;
use crate::pearl::protocol::{TaskEval, evaluate_tasks};
use crate::policies::PolicyKind;
use crate::policies::lqr::LqrOracle;
use crate::train::{LoadedAgent, RunDir, TrainError, evaluate_agent};
use std::path::Path;

/// The evaluation of one run.
#[derive(Clone, Debug)]
pub struct RunEval {
    /// The run's configuration.
    pub config: RunConfig,
    /// Iterations the agent was trained.
    pub iteration: usize,
    /// Per test task.
    pub tasks: Vec<TaskEval>,
    /// The task parameters, per test task (display form).
    pub task_names: Vec<String>,
    /// The LQR oracle on the same tasks and protocol, where it exists (and the run is not LQR).
    pub lqr: Option<Vec<TaskEval>>,
}

impl RunEval {
    /// Mean score over test tasks.
    pub fn mean(&self) -> f64 {
        mean(&self.tasks)
    }

    /// Mean score of the oracle.
    pub fn lqr_mean(&self) -> Option<f64> {
        self.lqr.as_deref().map(mean)
    }
}

fn mean(v: &[TaskEval]) -> f64 {
    v.iter().map(TaskEval::mean).sum::<f64>() / v.len().max(1) as f64
}

/// Evaluates the agent in `dir` on its test tasks. `num_evals` overrides the runs per task.
pub fn evaluate_run(dir: &Path, num_evals: Option<usize>) -> Result<RunEval, TrainError> {
    let LoadedAgent {
        mut cfg,
        mut env,
        iteration,
        mut agent,
    } = LoadedAgent::load(&RunDir::open(dir))?;
    if let Some(n) = num_evals {
        cfg.train.eval.num_evals = n.max(1);
    }
    let (tasks, _) = evaluate_agent(&cfg, env.as_mut(), &mut agent, u64::MAX, false)?;
    let task_names = tasks
        .iter()
        .map(|e| env.tasks()[e.task].to_string())
        .collect();
    let lqr = if cfg.policy != PolicyKind::Lqr && LqrOracle::supports(&cfg.env) {
        let t = &cfg.train;
        let protocol = t.protocol();
        let mut oracle = LqrOracle::new();
        let idx: Vec<usize> = tasks.iter().map(|e| e.task).collect();
        let mut rng = seeded(cfg.seed, u64::MAX);
        Some(evaluate_tasks(
            env.as_mut(),
            &idx,
            &mut oracle,
            None,
            t.encoder.latent_dim,
            &protocol,
            &mut rng,
        )?)
    } else {
        None
    };
    Ok(RunEval {
        config: cfg,
        iteration,
        tasks,
        task_names,
        lqr,
    })
}

/// Errors of evaluating a bank or crossing a run's contexts.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckError {
    /// Loading or running the agent failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] crate::envs::EnvError),
    /// Running the cross-context matrix failed.
    #[error(transparent)]
    Adapt(#[from] crate::adapt::AdaptError),
    /// The bank was not made for this env.
    #[error("the bank does not fit env {env}: {why}")]
    Mismatch {
        /// The env id.
        env: String,
        /// What differs.
        why: String,
    },
    /// The run's policy infers no latent (the LQR oracle).
    #[error("a {0} run has no context encoder: nothing to cross")]
    NoContext(PolicyKind),
}

/// One context of a bank on its task.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BankTaskEval {
    /// The context id (the task's index in the env's list when `csp export` made the bank).
    pub context: u32,
    /// The task parameters the context carries, by name (a JSON object in `--json`).
    #[serde(serialize_with = "as_object")]
    pub params: Vec<(String, f64)>,
    /// Mean return over the episodes.
    pub mean_return: f64,
    /// Return of each episode.
    pub returns: Vec<f64>,
}

/// Writes name-value pairs as one JSON object, in their order.
fn as_object<S: serde::Serializer>(pairs: &[(String, f64)], s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut m = s.serialize_map(Some(pairs.len()))?;
    for (k, v) in pairs {
        m.serialize_entry(k, v)?;
    }
    m.end()
}

/// A bank on its env's tasks: what `csp eval --bank --json` prints.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BankEval {
    /// The env id.
    pub env: String,
    /// Mean over contexts of their mean return.
    pub mean_return: f64,
    /// Episodes per context.
    pub episodes: usize,
    /// Per context, in the bank's order.
    pub per_task: Vec<BankTaskEval>,
}

/// Runs every policy of `bank` on the task its context describes (the task rebuilt from the
/// parameter values the bank stores), `episodes` deterministic episodes of the env's length
/// each, from resets drawn from `seed`. The bank alone is enough: no run folder is read.
///
/// Episode `e` of the `i`-th context starts from the same reset as episode `e` of row `i` of
/// [`crate::adapt::compiled_cross`] with the same seed.
pub fn evaluate_bank(
    bank: &crate::bank::HostBank,
    env_id: &str,
    episodes: usize,
    seed: u64,
) -> Result<BankEval, CheckError> {
    let spec = crate::envs::env_spec(env_id)?;
    if (bank.n_obs(), bank.n_actions()) != (spec.obs_dim, spec.action_dim) {
        return Err(mismatch(
            env_id,
            format!(
                "its policies read {} observation values and give {} actions, the env has {} and {}",
                bank.n_obs(),
                bank.n_actions(),
                spec.obs_dim,
                spec.action_dim
            ),
        ));
    }
    let mut env = crate::envs::make_env(spec.id, seed)?;
    let episodes = episodes.max(1);
    let mut per_task = Vec::with_capacity(bank.len());
    for (i, policy) in bank.iter().enumerate() {
        let ctx = policy.context();
        let task = context_task(env_id, spec, env.as_ref(), ctx)?;
        let params = task.params.clone();
        env.set_task_params(&task)?;
        let returns = crate::adapt::row_seeds(seed, i, episodes)
            .into_iter()
            .map(|s| crate::export::run_compiled(env.as_mut(), &policy, spec.max_path_length, s))
            .collect::<Result<Vec<f64>, _>>()?;
        per_task.push(BankTaskEval {
            context: ctx.id,
            params,
            mean_return: returns.iter().sum::<f64>() / episodes as f64,
            returns,
        });
    }
    let mean_return =
        per_task.iter().map(|t| t.mean_return).sum::<f64>() / per_task.len().max(1) as f64;
    Ok(BankEval {
        env: spec.id.to_string(),
        mean_return,
        episodes,
        per_task,
    })
}

/// The task a bank context was made for. A context with a value per parameter is rebuilt from
/// them. A bank keeps at most [`csp_core::bank::MAX_CONTEXT_VALUES`] values, and the MuJoCo envs
/// have 30 and more parameters; their task lists are drawn from the seed, so such a context's
/// task is the env's own task of the context's id (in the list of the seed the bank is
/// evaluated with), accepted only where it starts with the values the bank kept.
fn context_task(
    env_id: &str,
    spec: &crate::envs::EnvSpec,
    env: &dyn crate::envs::MetaEnv,
    ctx: &csp_core::bank::Context,
) -> Result<crate::envs::Task, CheckError> {
    if ctx.values.len() == spec.params.len() {
        let obj = spec
            .params
            .iter()
            .zip(&ctx.values)
            .map(|(p, v)| (p.name.to_string(), serde_json::Value::from(f64::from(*v))))
            .collect();
        return Ok(spec.task_from_json(&serde_json::Value::Object(obj))?);
    }
    let kept = csp_core::bank::MAX_CONTEXT_VALUES.min(spec.params.len());
    let starts_with_kept = |t: &&crate::envs::Task| {
        ctx.values.len() == kept
            && t.params.len() == spec.params.len()
            && t.params
                .iter()
                .zip(&ctx.values)
                .all(|((_, v), c)| *v as f32 == *c)
    };
    env.tasks()
        .get(ctx.id as usize)
        .filter(starts_with_kept)
        .cloned()
        .ok_or_else(|| {
            let names: Vec<&str> = spec.params.iter().map(|p| p.name).collect();
            let why = format!(
                "context {} carries {} task values, the env's tasks have {} ({}), and the env's \
                 task {} does not start with them; this env's task list is drawn from the seed, \
                 so pass the seed of the run that made the bank (--seed)",
                ctx.id,
                ctx.values.len(),
                spec.params.len(),
                names.join(", "),
                ctx.id
            );
            mismatch(env_id, why)
        })
}

/// The error of a bank that does not fit env `env_id`, saying `why`.
fn mismatch(env_id: &str, why: String) -> CheckError {
    CheckError::Mismatch {
        env: env_id.to_string(),
        why,
    }
}

/// The full agent of the run in `dir` on each test task with each test task's inferred z: z is
/// inferred per task as `csp export` does (context collected with the protocol as `source` says,
/// one posterior sample), then every task runs `episodes` deterministic episodes on every task's z. The LQR
/// oracle, which reads the task instead of inferring it, runs every task with every task's
/// controller.
pub fn cross_run(
    dir: &Path,
    episodes: usize,
    seed: u64,
    source: crate::export::ContextSource,
) -> Result<(crate::adapt::CrossMatrix, Option<crate::adapt::Posteriors>), CheckError> {
    use crate::adapt::{CrossBy, Posteriors, agent_cross};
    let LoadedAgent {
        cfg,
        mut env,
        mut agent,
        ..
    } = LoadedAgent::load(&RunDir::open(dir))?;
    let t = &cfg.train;
    let ntrain = env.num_train_tasks();
    let tasks: Vec<usize> = (ntrain..env.tasks().len()).collect();
    let max_path_length = t.collect.max_path_length;
    let actor = agent.policy.actor();
    let Some(nets) = agent.nets.as_ref() else {
        if cfg.policy != PolicyKind::Lqr {
            return Err(CheckError::NoContext(cfg.policy));
        }
        let defs: Vec<crate::envs::Task> = tasks.iter().map(|&i| env.tasks()[i].clone()).collect();
        let by = CrossBy::Task(&defs);
        let m = agent_cross(
            env.as_mut(),
            actor,
            by,
            &tasks,
            max_path_length,
            episodes,
            seed,
        )?;
        return Ok((m, None));
    };
    let mut rng = seeded(seed, 0xE9_0127);
    let mut zs = Vec::with_capacity(tasks.len());
    let mut beliefs = Vec::with_capacity(tasks.len());
    let mut names = Vec::with_capacity(tasks.len());
    for &task in &tasks {
        env.set_task(task)?;
        names.push(env.tasks()[task].to_string());
        let (z, _, belief) = crate::export::posterior_sample(
            env.as_mut(),
            actor,
            &nets.encoder,
            t,
            source,
            &mut rng,
        )?;
        zs.push(z);
        beliefs.push(belief);
    }
    let m = agent_cross(
        env.as_mut(),
        actor,
        CrossBy::Latent(&zs),
        &tasks,
        max_path_length,
        episodes,
        seed,
    )?;
    let posteriors = Posteriors {
        tasks,
        names,
        beliefs,
    };
    Ok((m, Some(posteriors)))
}
