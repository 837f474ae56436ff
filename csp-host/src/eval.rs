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
