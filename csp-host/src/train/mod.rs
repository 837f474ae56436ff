//! Meta-training: PEARL's schedule (docs/design.md section 5) around the SAC step of
//! [`crate::sac`]. One iteration reads `collect -> train_steps -> evaluate -> record`.
//!
//! The parts, one job each:
//! - [`Agent`] (agent.rs): what acts, the policy, the context encoder and the critics; saved on
//!   its own (`agent.bin`) for export, evaluation and sweeps;
//! - [`TrainState`] (state.rs): what only training needs, optimisers, replay buffers, RNG
//!   positions, counters and metrics; saved with the agent in `checkpoint.bin`;
//! - [`RunDir`] (run_dir.rs): the run folder's files, atomic writes, CSV, plots and the
//!   `--force` cleanup;
//! - [`MetricsRow`] (metrics.rs): one row per iteration, every value with its column name.
//!
//! Everything random comes from ChaCha streams of the run seed, and the CPU backend runs single
//! threaded, so a run resumed from a checkpoint continues to exactly the result of an
//! uninterrupted run.

mod agent;
pub mod memory;
mod metrics;
pub mod probe;
mod run_dir;
mod state;

pub use agent::{
    AGENT_FORMAT, Agent, AgentFile, AgentState, CspAgent, LoadedAgent, build_policy, save_agent,
};
pub use metrics::{FIXED_COLUMNS, Metric, MetricsRow, csv as metrics_csv};
pub use run_dir::{
    AGENT_FILE, CHECKPOINT_FILE, CONFIG_FILE, CURVE_STEM, FORMULAS_FILE, METRICS_FILE, RUN_FILES,
    RunDir,
};
pub use state::{CHECKPOINT_FORMAT, Checkpoint, TrainState, TrainStateFile, v1, v2};

use crate::config::{ConfigError, RunConfig, TrainConfig};
use crate::envs::{EnvError, MetaEnv, make_env};
use crate::nn::rng::seeded;
use crate::nn::{Device, NnError, train_device};
use crate::pearl::buffer::MultiTaskBuffer;
use crate::pearl::protocol::{EvalError, TaskEval, evaluate_tasks};
use crate::pearl::sampler::{CollectSizes, CollectSpec, collect};
use crate::policies::{AnyPolicy, PolicyError, PolicyKind};
use crate::sac::{StepBatch, step_terms};
use rand::Rng as _;
use std::path::PathBuf;
use std::time::Instant;

/// The ChaCha stream of initialisation.
pub const STREAM_INIT: u64 = 0;
/// The ChaCha stream of evaluation (salted per evaluation).
pub const STREAM_EVAL: u64 = 3;

/// Errors of training and evaluation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Environment failure.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Evaluation failure.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// Policy failure.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// Unknown policy kind.
    #[error("unknown policy `{0}`; valid policies: {valid}", valid = PolicyKind::names())]
    UnknownPolicy(String),
    /// A policy that cannot run on this env.
    #[error("policy `{policy}` is not available for env `{env}`")]
    Unsupported {
        /// The policy.
        policy: String,
        /// The env.
        env: String,
    },
    /// A run of another policy where a CSP run is needed.
    #[error("run uses policy `{0}`; only `csp` runs export to a symbolic policy bank")]
    NotCsp(PolicyKind),
    /// The configuration asks for more memory than the machine has.
    #[error(
        "the run needs about {need} of memory ({parts}) and this machine has {available} available; the largest part grows with `{keys}`"
    )]
    OutOfMemory {
        /// The keys of the largest part.
        keys: &'static str,
        /// The estimate.
        need: String,
        /// The estimate by part.
        parts: String,
        /// What the machine has.
        available: String,
    },
    /// The worker threads could not be started.
    #[error("cannot start {threads} worker threads: {why}")]
    Threads {
        /// The count asked for.
        threads: usize,
        /// The system's reason.
        why: String,
    },
    /// The run folder exists.
    #[error(
        "run folder {0} already exists and is not empty; pass --force to overwrite it or --resume to continue it"
    )]
    Exists(PathBuf),
    /// File-system failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// `--iterations` below what a resumed run has already done, or on an untrained policy.
    #[error("cannot extend the run to {asked} iterations: {why}")]
    Extend {
        /// The total asked for.
        asked: usize,
        /// Why not.
        why: String,
    },
    /// A checkpoint that cannot be used.
    #[error("checkpoint {path}: {why}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// A state that does not fit the networks.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// Plotting failure.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
    /// A probe that cannot run (`csp probe`).
    #[error("probe: {0}")]
    Probe(String),
    /// A gradient step gave a non-finite loss: the networks have diverged. Nothing of the
    /// iteration is recorded or saved.
    #[error(
        "training diverged at iteration {iteration}, gradient step {step}: `{term}` is {value} ({}); {}",
        batch_note(*.finite_batch),
        kept_note(*iteration, *.checkpoint)
    )]
    Diverged {
        /// The iteration (from 0).
        iteration: usize,
        /// The gradient step within it (from 0).
        step: usize,
        /// The first non-finite loss term.
        term: &'static str,
        /// Its value.
        value: f32,
        /// Whether every value of the step's minibatch was finite (if not, the env's data).
        finite_batch: bool,
        /// The iteration of the run folder's checkpoint, if it has one.
        checkpoint: Option<usize>,
    },
}

/// Where a divergence came from, as the error lines say it: the networks or the env's data.
pub(crate) fn batch_note(finite_batch: bool) -> &'static str {
    if finite_batch {
        "every value of its minibatch was finite"
    } else {
        "its minibatch holds non-finite values: the env's data"
    }
}

fn kept_note(iteration: usize, checkpoint: Option<usize>) -> String {
    let kept = match checkpoint {
        Some(c) => format!("the run folder keeps its checkpoint of iteration {c}"),
        None => "the run folder has no checkpoint yet".into(),
    };
    format!(
        "nothing of iteration {iteration} is saved and {kept}; a smaller `sac.reward_scale`, \
         `sac.qf_lr` or `sac.policy_lr` trains more gently"
    )
}

/// What the progress callback sees after each iteration.
#[derive(Clone, Debug, PartialEq)]
pub struct Progress {
    /// Iterations done.
    pub done: usize,
    /// Iterations in the run.
    pub total: usize,
    /// Env steps so far.
    pub env_steps: u64,
    /// The latest test return.
    pub last_test_return: Option<f64>,
    /// The latest formula of a test task's policy (CSP), as it takes shape.
    pub last_formula: Option<String>,
}

/// How to start a new run.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Env id.
    pub env: String,
    /// Policy kind, by name.
    pub policy: String,
    /// Preset name.
    pub preset: String,
    /// Seed.
    pub seed: u64,
    /// `SECTION.KEY=VALUE` overrides.
    pub overrides: Vec<String>,
    /// Run folder.
    pub out: PathBuf,
    /// Overwrite an existing run folder.
    pub force: bool,
    /// Worker threads ([`RunConfig::threads`]).
    pub threads: usize,
}

/// The evaluation of one agent on the test tasks (and on `eval.train_tasks` random train tasks
/// when `with_train`), on an RNG stream that depends only on the seed and `salt`.
pub fn evaluate_agent(
    cfg: &RunConfig,
    env: &mut dyn MetaEnv,
    agent: &mut Agent,
    salt: u64,
    with_train: bool,
) -> Result<(Vec<TaskEval>, Vec<TaskEval>), TrainError> {
    let t = &cfg.train;
    let protocol = t.protocol();
    let mut rng = seeded(
        cfg.seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        STREAM_EVAL,
    );
    let ntrain = env.num_train_tasks();
    let test: Vec<usize> = (ntrain..env.tasks().len()).collect();
    let encoder = agent.nets.as_ref().map(|n| &n.encoder);
    let latent = t.encoder.latent_dim;
    let actor = agent.policy.actor();
    let test_eval = evaluate_tasks(env, &test, actor, encoder, latent, &protocol, &mut rng)?;
    let k = t.eval.train_tasks;
    let train_eval = if with_train && k > 0 {
        let idx: Vec<usize> = (0..k).map(|_| rng.random_range(0..ntrain)).collect();
        evaluate_tasks(env, &idx, actor, encoder, latent, &protocol, &mut rng)?
    } else {
        Vec::new()
    };
    Ok((test_eval, train_eval))
}

fn mean_score(v: &[TaskEval]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().map(TaskEval::mean).sum::<f64>() / v.len() as f64)
}

/// A run in memory: its configuration, env, agent and training state.
pub struct Trainer {
    /// Its configuration.
    pub cfg: RunConfig,
    /// The environment.
    pub env: Box<dyn MetaEnv>,
    /// Policy, encoder and critics.
    pub agent: Agent,
    /// Optimisers, buffers, RNGs, counters, metrics.
    pub state: TrainState,
    device: Device,
    /// `cfg.threads` workers: every iteration runs inside this pool, so the products' split
    /// depends on the run's setting, not on the process's global pool.
    pool: std::sync::Arc<rayon::ThreadPool>,
}

impl Trainer {
    /// A fresh run of `cfg` (nothing on disk).
    pub fn new(cfg: RunConfig) -> Result<Self, TrainError> {
        cfg.validate()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads)
            .thread_name(|i| format!("csp-train-{i}"))
            // Formulas are read from a bank built on the stack, which needs more than the
            // default 2 MiB in an unoptimised build (virtual memory only until touched).
            .stack_size(16 << 20)
            .build()
            .map_err(|e| TrainError::Threads {
                threads: cfg.threads,
                why: e.to_string(),
            })?;
        let device = train_device();
        let env = make_env(&cfg.env, cfg.seed)?;
        let (n, a) = (env.obs_dim(), env.action_dim());
        check_memory(&cfg, n, a, env.num_train_tasks())?;
        let agent = Agent::new(&cfg, n, a, &device)?;
        let state = TrainState::new(&cfg.train, cfg.seed, &agent, env.num_train_tasks(), n, a);
        Ok(Self {
            cfg,
            env,
            agent,
            state,
            device,
            pool: std::sync::Arc::new(pool),
        })
    }

    /// Total iterations of the run (1 for untrained policies: one evaluation).
    pub fn total_iterations(&self) -> usize {
        if self.state.sac.is_some() {
            self.cfg.train.schedule.num_iterations
        } else {
            1
        }
    }

    /// Runs the next iteration on the run's worker threads and returns its metrics row.
    pub fn run_iteration(&mut self, started: Instant) -> Result<MetricsRow, TrainError> {
        // A second handle, so that the iteration can borrow all of `self`.
        let pool = std::sync::Arc::clone(&self.pool);
        pool.install(|| self.iteration_body(started))
    }

    fn iteration_body(&mut self, started: Instant) -> Result<MetricsRow, TrainError> {
        let it = self.state.iteration;
        let mut metrics = Vec::new();
        if let Some(policy) = self.agent.policy.trainable_mut() {
            // Schedules first: CSP's L1 ablation prunes its rollout policies from this point.
            policy.begin_iteration(it);
            self.collect()?;
            metrics = self.train_steps()?;
        }
        let every = self.cfg.train.eval.every;
        let evaluated = (it + 1).is_multiple_of(every) || it + 1 == self.total_iterations();
        let returns = if evaluated {
            let (test, train) = evaluate_agent(
                &self.cfg,
                self.env.as_mut(),
                &mut self.agent,
                it as u64 + 1,
                true,
            )?;
            Some((mean_score(&test), mean_score(&train)))
        } else {
            None
        };
        Ok(self.record(started, metrics, returns))
    }

    /// Data collection of one iteration, as rlkit's `train` does: at iteration 0 every train
    /// task gets `num_initial_steps` on the prior; then `num_tasks_sample` random tasks get a
    /// fresh encoder buffer of `num_steps_prior` prior steps and `num_extra_rl_steps_posterior`
    /// posterior steps for the RL buffer only.
    fn collect(&mut self) -> Result<(), TrainError> {
        let c = self.cfg.train.collect.clone();
        let prior = |num_samples| CollectSpec {
            num_samples,
            update_posterior: false,
            add_to_enc_buffer: true,
        };
        let ntrain = self.env.num_train_tasks();
        if self.state.iteration == 0 && c.num_initial_steps > 0 {
            for k in 0..ntrain {
                self.collect_on(k, prior(c.num_initial_steps))?;
            }
        }
        for _ in 0..c.num_tasks_sample {
            let k = self.state.rng_collect.random_range(0..ntrain);
            self.state.enc_buffer.tasks[k].clear();
            if c.num_steps_prior > 0 {
                self.collect_on(k, prior(c.num_steps_prior))?;
            }
            if c.num_extra_rl_steps_posterior > 0 {
                let posterior = CollectSpec {
                    num_samples: c.num_extra_rl_steps_posterior,
                    update_posterior: true,
                    add_to_enc_buffer: false,
                };
                self.collect_on(k, posterior)?;
            }
        }
        Ok(())
    }

    fn collect_on(&mut self, task: usize, spec: CollectSpec) -> Result<(), TrainError> {
        let t = &self.cfg.train;
        let sizes = CollectSizes {
            max_path_length: t.collect.max_path_length,
            embedding_batch_size: t.encoder.embedding_batch_size,
            use_next_obs_in_context: t.encoder.use_next_obs_in_context,
        };
        let nets = self.agent.nets.as_ref();
        let encoder = &nets.expect("collection only for trained policies").encoder;
        self.env.set_task(task)?;
        let s = &mut self.state;
        let n = collect(
            self.env.as_mut(),
            task,
            self.agent.policy.actor(),
            encoder,
            &mut s.rl_buffer,
            &mut s.enc_buffer,
            spec,
            sizes,
            &mut s.rng_collect,
        )?;
        s.env_steps += n as u64;
        Ok(())
    }

    /// The iteration's gradient steps; returns each loss term averaged over them, by name, or
    /// [`TrainError::Diverged`] at the first step whose loss is not finite (its `checkpoint` is
    /// filled in by [`Trainer::run`]).
    fn train_steps(&mut self) -> Result<Vec<Metric>, TrainError> {
        let steps = self.cfg.train.schedule.num_train_steps_per_itr;
        let policy = self.agent.policy.trainable_mut().expect("trained policy");
        let nets = self.agent.nets.as_mut().expect("trained policy has nets");
        let ntrain = self.env.num_train_tasks();
        // The columns are known before the first step, so an iteration without gradient steps
        // keeps them, with zeros.
        let terms = match &self.state.sac {
            Some(sac) => sac.terms(policy),
            None => step_terms(policy),
        };
        let mut sums: Vec<(&'static str, f64)> = terms.into_iter().map(|n| (n, 0.0)).collect();
        for step in 0..steps {
            let s = &mut self.state;
            let buffers = (&s.rl_buffer, &s.enc_buffer);
            let batch = sample_batch(&self.cfg.train, buffers, &mut s.rng_train, ntrain);
            let sac = s.sac.as_mut().expect("trained policy has optimisers");
            let stats = sac.step(policy, nets, &batch, &mut s.rng_train, &self.device);
            // A NaN spreads through every network within a step or two and then reaches the
            // env as a NaN action; stopping here names the loss and keeps the checkpoint clean.
            if let Some((term, value)) = stats.first_non_finite() {
                return Err(TrainError::Diverged {
                    iteration: s.iteration,
                    step,
                    term,
                    value,
                    finite_batch: batch.is_finite(),
                    checkpoint: None,
                });
            }
            for ((_, acc), (_, v)) in sums.iter_mut().zip(&stats.terms) {
                *acc += f64::from(*v);
            }
        }
        let n = steps.max(1) as f64;
        Ok(sums
            .into_iter()
            .map(|(name, s)| Metric {
                name: name.into(),
                value: (s / n) as f32,
            })
            .collect())
    }

    /// Appends the iteration's row: losses, then the rollout policy's own report (CSP: its
    /// selected paths, and its formula when the iteration was evaluated).
    fn record(
        &mut self,
        started: Instant,
        mut metrics: Vec<Metric>,
        returns: Option<(Option<f64>, Option<f64>)>,
    ) -> MetricsRow {
        let mut formula = None;
        if let AnyPolicy::Csp(csp) = &self.agent.policy {
            metrics.extend(csp.rollout_metrics().into_iter().map(|(name, v)| Metric {
                name: name.into(),
                value: v as f32,
            }));
            if returns.is_some() {
                let names = crate::envs::input_names(&self.cfg.env);
                formula = Some(csp.rollout_formula(names));
            }
        }
        let (test_return, train_return) = returns.unwrap_or_default();
        let s = &mut self.state;
        let row = MetricsRow {
            iteration: s.iteration,
            env_steps: s.env_steps,
            wall_seconds: s.wall_before + started.elapsed().as_secs_f64(),
            test_return,
            train_return,
            metrics,
            formula,
        };
        s.metrics.push(row.clone());
        s.iteration += 1;
        row
    }

    /// The checkpoint of the current state.
    pub fn checkpoint(&self, wall_seconds: f64) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT,
            config: self.cfg.to_toml(),
            agent: self.agent.state(),
            train: self.state.to_file(wall_seconds),
        }
    }

    /// The metric columns of a run of this trainer's policy, for checkpoints of format 1 that
    /// stored values without names.
    fn v1_columns(&self) -> Vec<&'static str> {
        let mut c = self
            .agent
            .policy
            .trainable()
            .map(step_terms)
            .unwrap_or_default();
        if let AnyPolicy::Csp(csp) = &self.agent.policy {
            c.extend(csp.rollout_metrics().iter().map(|(n, _)| *n));
        }
        c
    }

    /// Rebuilds a run from the bytes of `checkpoint.bin` (either format).
    pub fn from_checkpoint_bytes(bytes: &[u8], path: &std::path::Path) -> Result<Self, TrainError> {
        let bad = |why: String| TrainError::Checkpoint {
            path: path.to_path_buf(),
            why,
        };
        let (format, _) =
            postcard::take_from_bytes::<u32>(bytes).map_err(|e| bad(e.to_string()))?;
        let (mut t, ck) = match format {
            CHECKPOINT_FORMAT => {
                let ck: Checkpoint = postcard::from_bytes(bytes).map_err(|e| bad(e.to_string()))?;
                (Self::new(RunConfig::from_toml(&ck.config)?)?, ck)
            }
            2 => {
                let old: v2::CheckpointV2 =
                    postcard::from_bytes(bytes).map_err(|e| bad(e.to_string()))?;
                (
                    Self::new(RunConfig::from_toml(&old.config)?)?,
                    old.upgrade(),
                )
            }
            1 => {
                let old: v1::CheckpointV1 =
                    postcard::from_bytes(bytes).map_err(|e| bad(e.to_string()))?;
                let t = Self::new(RunConfig::from_toml(&old.config)?)?;
                let ck = old.upgrade(&t.v1_columns());
                (t, ck)
            }
            f => {
                return Err(bad(format!(
                    "format {f} (this build reads {CHECKPOINT_FORMAT}, 2 and 1)"
                )));
            }
        };
        t.agent.load_state(&ck.agent).map_err(bad)?;
        t.state.load_file(ck.train).map_err(bad)?;
        Ok(t)
    }

    /// Reads `checkpoint.bin` of `dir`.
    pub fn load(dir: &RunDir) -> Result<Self, TrainError> {
        let bytes = dir.read(CHECKPOINT_FILE)?;
        Self::from_checkpoint_bytes(&bytes, &dir.file(CHECKPOINT_FILE))
    }

    /// Continues the run in `dir` after a stop or a crash: from `checkpoint.bin` when there is
    /// one, otherwise (killed before its first checkpoint) from the start with the run's
    /// `config.toml`. Temporary files a killed writer left behind are deleted first, and
    /// `metrics.csv` and `agent.bin` are rewritten from the checkpoint (a kill between the two
    /// files of a save leaves the older agent), so every file agrees with the state the run
    /// continues from.
    pub fn resume(dir: &RunDir) -> Result<Self, TrainError> {
        dir.remove_stale_temporaries()?;
        let trainer = if dir.has(CHECKPOINT_FILE) {
            Self::load(dir)?
        } else {
            Self::new(RunConfig::from_toml(&dir.read_text(CONFIG_FILE)?)?)?
        };
        dir.write_metrics(&trainer.state.metrics)?;
        if dir.has(CHECKPOINT_FILE) {
            save_agent(dir, &trainer.cfg, trainer.state.iteration, &trainer.agent)?;
        }
        Ok(trainer)
    }

    /// Sets the run's total to `iterations` (a longer run than planned, or a shorter one that
    /// still covers what is done) and records it in `config.toml` and the checkpoint. The
    /// iterations already done are kept as they are; the schedules that end at a fixed iteration
    /// (`csp.hard_epoch`) do not move, so the added iterations train the pruned network further.
    pub fn extend(&mut self, dir: &RunDir, iterations: usize) -> Result<(), TrainError> {
        let refuse = |why: String| TrainError::Extend {
            asked: iterations,
            why,
        };
        if self.state.sac.is_none() {
            return Err(refuse(format!(
                "policy `{}` is not trained",
                self.cfg.policy
            )));
        }
        if iterations < self.state.iteration.max(1) {
            return Err(refuse(format!(
                "the run has done {} already",
                self.state.iteration
            )));
        }
        let mut cfg = self.cfg.clone();
        cfg.train.schedule.num_iterations = iterations;
        let (n, a) = (self.env.obs_dim(), self.env.action_dim());
        check_memory(&cfg, n, a, self.env.num_train_tasks())?;
        dir.write(CONFIG_FILE, cfg.to_toml().as_bytes())?;
        self.cfg = cfg;
        // The checkpoint carries the configuration too: rewrite it now, so that a kill before the
        // next checkpoint resumes with the new total rather than the old one.
        if dir.has(CHECKPOINT_FILE) {
            let wall = self.state.metrics.last().map_or(0.0, |r| r.wall_seconds);
            self.save(dir, wall)?;
        }
        Ok(())
    }

    /// Writes `checkpoint.bin` and `agent.bin`.
    fn save(&self, dir: &RunDir, wall: f64) -> Result<(), TrainError> {
        let bytes =
            postcard::to_allocvec(&self.checkpoint(wall)).map_err(|e| TrainError::Checkpoint {
                path: dir.file(CHECKPOINT_FILE),
                why: e.to_string(),
            })?;
        dir.write(CHECKPOINT_FILE, &bytes)?;
        save_agent(dir, &self.cfg, self.state.iteration, &self.agent)
    }

    fn write_outputs(&self, dir: &RunDir) -> Result<(), TrainError> {
        let c = &self.cfg;
        let title = format!("{} / {} (seed {})", c.env, c.policy, c.seed);
        dir.write_outputs(&self.state.metrics, &title)
    }

    /// Runs the remaining iterations, writing metrics every iteration and a checkpoint every
    /// `schedule.checkpoint_every` iterations and at the end. `stop_after` ends early after
    /// that many iterations of this call (tests of resuming).
    pub fn run(
        &mut self,
        dir: &RunDir,
        stop_after: Option<usize>,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<(), TrainError> {
        let started = Instant::now();
        let total = self.total_iterations();
        let every = self.cfg.train.schedule.checkpoint_every;
        let mut done_here = 0;
        let mut saved_at = dir.has(CHECKPOINT_FILE).then_some(self.state.iteration);
        while self.state.iteration < total {
            let mut result = self.run_iteration(started);
            if let Err(TrainError::Diverged { checkpoint, .. }) = &mut result {
                *checkpoint = saved_at;
            }
            let row = result?;
            done_here += 1;
            let it = self.state.iteration;
            let last = it == total || stop_after == Some(done_here);
            dir.write_metrics(&self.state.metrics)?;
            if it.is_multiple_of(every) || last {
                saved_at = Some(it);
                self.save(dir, row.wall_seconds)?;
                self.write_outputs(dir)?;
            }
            progress(&Progress {
                done: it,
                total,
                env_steps: self.state.env_steps,
                last_test_return: self.state.metrics.iter().rev().find_map(|r| r.test_return),
                last_formula: row.formula,
            });
            if last {
                break;
            }
        }
        if done_here == 0 {
            // Resumed after the end (a kill between the final checkpoint and the plots): the
            // outputs are rewritten from the checkpoint so they match it.
            dir.write_metrics(&self.state.metrics)?;
            self.write_outputs(dir)?;
        }
        Ok(())
    }
}

/// Refuses a configuration whose [`memory::estimate`] exceeds the memory available, before
/// anything is allocated.
fn check_memory(cfg: &RunConfig, n: usize, a: usize, tasks: usize) -> Result<(), TrainError> {
    let e = memory::estimate(cfg, n, a, tasks);
    match memory::available_bytes() {
        Some(available) if e.total() > available => Err(TrainError::OutOfMemory {
            keys: e.largest_part_keys(cfg.policy),
            need: memory::human(e.total()),
            parts: format!(
                "parameters {}, activations {}, replay buffers {}",
                memory::human(e.parameters),
                memory::human(e.activations),
                memory::human(e.buffers)
            ),
            available: memory::human(available),
        }),
        _ => Ok(()),
    }
}

/// One gradient step's minibatch: `meta_batch` random train tasks, a context minibatch of each
/// from its encoder buffer, then an RL minibatch of each from its RL buffer.
fn sample_batch(
    t: &TrainConfig,
    (rl_buffer, enc_buffer): (&MultiTaskBuffer, &MultiTaskBuffer),
    rng: &mut crate::nn::rng::Rng,
    ntrain: usize,
) -> StepBatch {
    let (tasks, rows, context_rows) = (
        t.schedule.meta_batch,
        t.schedule.batch_size,
        t.encoder.embedding_batch_size,
    );
    let picked: Vec<usize> = (0..tasks).map(|_| rng.random_range(0..ntrain)).collect();
    let mut b = StepBatch {
        tasks,
        rows,
        context_rows,
        ..Default::default()
    };
    for &k in &picked {
        let ctx = enc_buffer.sample(k, context_rows, rng);
        b.context
            .extend(ctx.context_rows(t.encoder.use_next_obs_in_context));
    }
    for &k in &picked {
        b.rl.extend(&rl_buffer.sample(k, rows, rng));
    }
    b
}

/// The configuration a run of `opts` records: the preset over the defaults, then the overrides.
pub fn run_config(opts: &TrainOptions) -> Result<RunConfig, TrainError> {
    let policy = PolicyKind::from_name(&opts.policy)
        .ok_or_else(|| TrainError::UnknownPolicy(opts.policy.clone()))?;
    Ok(RunConfig {
        env: opts.env.clone(),
        policy,
        preset: opts.preset.clone(),
        seed: opts.seed,
        threads: opts.threads,
        overrides: opts.overrides.clone(),
        train: TrainConfig::resolve(&opts.env, &opts.preset, &opts.overrides)?,
    })
}

/// Prepares the run folder of `opts` (refusing to overwrite without `force`), writes
/// `config.toml` and returns the fresh run. Nothing is written when the configuration is bad.
pub fn start(opts: &TrainOptions) -> Result<(Trainer, RunDir), TrainError> {
    let trainer = Trainer::new(run_config(opts)?)?;
    let dir = RunDir::create(&opts.out, opts.force)?;
    dir.write(CONFIG_FILE, trainer.cfg.to_toml().as_bytes())?;
    Ok((trainer, dir))
}
