//! Meta-training: PEARL's schedule (csp-reference.md 5.2) around the SAC step of [`crate::sac`],
//! with per-iteration metrics, learning curves and resumable checkpoints.
//!
//! A run folder holds `config.toml` (the resolved configuration), `metrics.csv` (one row per
//! iteration), `curve.png` / `curve.svg` and `checkpoint.bin` (networks, optimiser states, replay
//! buffers, RNG positions, iteration and metrics so far). Every file is written atomically.
//! Everything random comes from ChaCha streams of the run seed, and the CPU backend runs single
//! threaded, so a run resumed from a checkpoint continues to exactly the result of an
//! uninterrupted run.

use crate::config::{ConfigError, RunConfig, TrainConfig};
use crate::envs::{EnvError, MetaEnv, make_env};
use crate::nn::rng::{Rng, RngState, seeded};
use crate::nn::{Device, NamedValues, NnError, train_device};
use crate::pearl::buffer::MultiTaskBuffer;
use crate::pearl::protocol::{EvalConfig, EvalError, TaskEval, evaluate_tasks};
use crate::pearl::sampler::{CollectSizes, CollectSpec, collect};
use crate::policies::csp::{CspConfig, CspPolicy, Selector};
use crate::policies::hyper::{HyperConfig, HyperPolicy};
use crate::policies::lqr::LqrOracle;
use crate::policies::pearl_mlp::{PearlMlpConfig, PearlMlpPolicy};
use crate::policies::{KINDS, Policy, PolicyError};
use crate::sac::{Sac, SacConfig, SacSizes, SacState, StepBatch};
use rand::Rng as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// File names inside a run folder.
pub const CONFIG_FILE: &str = "config.toml";
/// Per-iteration metrics.
pub const METRICS_FILE: &str = "metrics.csv";
/// The checkpoint.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";
/// CSP's formula of the last evaluated test task, one line per evaluation (tab separated).
pub const FORMULAS_FILE: &str = "formulas.tsv";
/// Learning-curve file stem (`.png` and `.svg`).
pub const CURVE_STEM: &str = "curve";

const CHECKPOINT_FORMAT: u32 = 1;
const STREAM_INIT: u64 = 0;
const STREAM_COLLECT: u64 = 1;
const STREAM_TRAIN: u64 = 2;
const STREAM_EVAL: u64 = 3;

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
    #[error("unknown policy `{0}`; valid policies: {valid}", valid = KINDS.join(", "))]
    UnknownPolicy(String),
    /// A policy that cannot run on this env.
    #[error("policy `{policy}` is not available for env `{env}`")]
    Unsupported {
        /// The policy.
        policy: String,
        /// The env.
        env: String,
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
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// One row of `metrics.csv`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricsRow {
    /// Iteration (0-based).
    pub iteration: usize,
    /// Environment steps of data collection so far (evaluation excluded, as rlkit counts).
    pub env_steps: u64,
    /// Wall-clock seconds of training so far (across resumes).
    pub wall_seconds: f64,
    /// Mean protocol score on the test tasks, if evaluated this iteration.
    pub test_return: Option<f64>,
    /// Mean protocol score on `eval_train_tasks` random train tasks, if evaluated.
    pub train_return: Option<f64>,
    /// Loss terms averaged over the iteration's gradient steps ([`Trainer::loss_names`]),
    /// followed by the policy's rollout metrics (CSP: selected paths per action dimension of the
    /// policy of the last evaluated test task, or of the last collected train trajectory).
    pub losses: Vec<f32>,
    /// The readable formula of that rollout policy, when the policy has one (CSP) and the
    /// iteration was evaluated.
    #[serde(default)]
    pub formula: Option<String>,
}

/// The checkpoint file's content.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Checkpoint {
    /// Format version.
    pub format: u32,
    /// The run configuration (TOML).
    pub config: String,
    /// Next iteration to run.
    pub iteration: usize,
    /// Env steps so far.
    pub env_steps: u64,
    /// Wall seconds so far.
    pub wall_seconds: f64,
    /// Critics, encoder and optimisers (absent for untrained policies).
    pub sac: Option<SacState>,
    /// Policy parameters.
    pub policy: Vec<NamedValues>,
    /// Policy extra state.
    pub policy_extra: Vec<u8>,
    /// RL replay buffers.
    pub rl_buffer: MultiTaskBuffer,
    /// Encoder replay buffers.
    pub enc_buffer: MultiTaskBuffer,
    /// Collection RNG.
    pub rng_collect: RngState,
    /// Training RNG.
    pub rng_train: RngState,
    /// Metrics so far.
    pub metrics: Vec<MetricsRow>,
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
    /// Policy kind.
    pub policy: String,
    /// Preset name.
    pub preset: String,
    /// Seed.
    pub seed: u64,
    /// `KEY=VALUE` overrides.
    pub overrides: Vec<String>,
    /// Run folder.
    pub out: PathBuf,
    /// Overwrite an existing run folder.
    pub force: bool,
}

/// Builds the policy of `cfg` for an env with the given sizes.
pub fn build_policy(
    cfg: &RunConfig,
    obs_dim: usize,
    action_dim: usize,
    rng: &mut Rng,
    device: &Device,
) -> Result<Box<dyn Policy>, TrainError> {
    let t = &cfg.train;
    match cfg.policy.as_str() {
        "pearl" => Ok(Box::new(PearlMlpPolicy::new(
            PearlMlpConfig {
                obs_dim,
                action_dim,
                latent_dim: t.latent_dim,
                hidden: t.policy_hidden.clone(),
                mean_reg: t.policy_mean_reg,
                std_reg: t.policy_std_reg,
            },
            rng,
            device,
        ))),
        "csp" => {
            let mut c = CspConfig::paper(obs_dim, action_dim, t.latent_dim);
            c.arch =
                csp_core::ArchKind::from_name(&t.csp_arch).ok_or_else(|| ConfigError::Range {
                    key: "csp_arch",
                    value: t.csp_arch.clone(),
                    range: "one of arch0, arch1, dense, plain, tanh, relu",
                })?;
            c.context_hidden = t.csp_context_hidden;
            c.std_hidden = t.csp_std_hidden;
            c.hard_epoch = t.csp_hard_epoch;
            c.final_temp = t.csp_final_temp;
            c.target_ratio = t.csp_target_ratio;
            c.spls = t.csp_spls;
            c.constrain_scale = t.csp_constrain_scale;
            c.penalty_scale = t.csp_penalty_scale;
            c.l1_scale = t.csp_l1_scale;
            c.grad_norm = t.csp_grad_norm;
            c.sample_num = t.csp_sample_num;
            c.straight_through = t.csp_straight_through;
            c.selector = if t.csp_selector == "l1" {
                Selector::L1
            } else {
                Selector::Path
            };
            c.l1_max_scale = t.csp_l1_max_scale;
            Ok(Box::new(CspPolicy::new(c, rng, device)))
        }
        "hyper" => Ok(Box::new(HyperPolicy::new(
            HyperConfig {
                obs_dim,
                action_dim,
                latent_dim: t.latent_dim,
                primary_hidden: t.hyper_primary_hidden,
                hyper_hidden: t.hyper_hidden,
                blocks: t.hyper_blocks,
            },
            rng,
            device,
        ))),
        "lqr" if LqrOracle::supports(&cfg.env) => Ok(Box::new(LqrOracle::new())),
        "lqr" => Err(TrainError::Unsupported {
            policy: cfg.policy.clone(),
            env: cfg.env.clone(),
        }),
        other => Err(TrainError::UnknownPolicy(other.into())),
    }
}

/// The protocol settings of a config.
pub fn eval_config(t: &TrainConfig) -> EvalConfig {
    EvalConfig {
        num_evals: t.num_evals,
        num_steps_per_eval: t.num_steps_per_eval,
        num_exp_traj_eval: t.num_exp_traj_eval,
        max_path_length: t.max_path_length,
        deterministic: true,
        use_next_obs_in_context: t.use_next_obs_in_context,
    }
}

/// A run in memory.
pub struct Trainer {
    /// Its configuration.
    pub cfg: RunConfig,
    /// The environment.
    pub env: Box<dyn MetaEnv>,
    /// The policy.
    pub policy: Box<dyn Policy>,
    /// Critics, encoder and optimisers (`None` for untrained policies).
    pub sac: Option<Sac>,
    rl_buffer: MultiTaskBuffer,
    enc_buffer: MultiTaskBuffer,
    rng_collect: Rng,
    rng_train: Rng,
    /// Next iteration to run.
    pub iteration: usize,
    /// Env steps so far.
    pub env_steps: u64,
    wall_before: f64,
    /// Metrics so far.
    pub metrics: Vec<MetricsRow>,
    device: Device,
}

impl Trainer {
    /// A fresh run of `cfg` (nothing on disk).
    pub fn new(cfg: RunConfig) -> Result<Self, TrainError> {
        cfg.train.validate()?;
        let device = train_device();
        let env = make_env(&cfg.env, cfg.seed)?;
        let (n, a) = (env.obs_dim(), env.action_dim());
        let mut init = seeded(cfg.seed, STREAM_INIT);
        let policy = build_policy(&cfg, n, a, &mut init, &device)?;
        let t = &cfg.train;
        let sac = if policy.trainable() {
            let sizes = SacSizes {
                obs_dim: n,
                action_dim: a,
                latent_dim: t.latent_dim,
                context_dim: if t.use_next_obs_in_context {
                    2 * n + a + 1
                } else {
                    n + a + 1
                },
                q_hidden: t.q_hidden.clone(),
                encoder_hidden: t.encoder_hidden.clone(),
            };
            let sc = SacConfig {
                discount: t.discount,
                reward_scale: t.reward_scale,
                alpha: t.alpha,
                soft_target_tau: t.soft_target_tau,
                kl_lambda: t.kl_lambda,
                policy_lr: t.policy_lr,
                qf_lr: t.qf_lr,
                context_lr: t.context_lr,
            };
            Some(Sac::new(sc, &sizes, policy.as_ref(), &mut init, &device))
        } else {
            None
        };
        let ntrain = env.num_train_tasks();
        let rl_buffer = MultiTaskBuffer::new(ntrain, n, a, t.replay_buffer_size);
        let enc_buffer = MultiTaskBuffer::new(ntrain, n, a, t.replay_buffer_size);
        Ok(Self {
            rng_collect: seeded(cfg.seed, STREAM_COLLECT),
            rng_train: seeded(cfg.seed, STREAM_TRAIN),
            cfg,
            env,
            policy,
            sac,
            rl_buffer,
            enc_buffer,
            iteration: 0,
            env_steps: 0,
            wall_before: 0.0,
            metrics: Vec::new(),
            device,
        })
    }

    /// Total iterations of the run (1 for untrained policies: one evaluation).
    pub fn total_iterations(&self) -> usize {
        if self.policy.trainable() {
            self.cfg.train.num_iterations
        } else {
            1
        }
    }

    /// Names of the loss columns.
    pub fn loss_names(&self) -> Vec<String> {
        if self.sac.is_none() {
            return Vec::new();
        }
        let mut v: Vec<String> = ["q_loss", "kl", "policy_loss", "log_pi", "q_pi"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        v.extend(self.policy.extra_loss_names().iter().map(|s| s.to_string()));
        v.extend(
            self.policy
                .rollout_metrics()
                .iter()
                .map(|(n, _)| n.to_string()),
        );
        v
    }

    fn sizes(&self) -> CollectSizes {
        let t = &self.cfg.train;
        CollectSizes {
            max_path_length: t.max_path_length,
            embedding_batch_size: t.embedding_batch_size,
            use_next_obs_in_context: t.use_next_obs_in_context,
        }
    }

    fn collect_on(&mut self, task: usize, spec: CollectSpec) -> Result<(), TrainError> {
        let sizes = self.sizes();
        let sac = self
            .sac
            .as_ref()
            .expect("collection only for trained policies");
        self.env.set_task(task)?;
        let n = collect(
            self.env.as_mut(),
            task,
            self.policy.as_mut(),
            &sac.encoder,
            &mut self.rl_buffer,
            &mut self.enc_buffer,
            spec,
            sizes,
            &mut self.rng_collect,
        )?;
        self.env_steps += n as u64;
        Ok(())
    }

    fn sample_batch(&mut self) -> StepBatch {
        let t = &self.cfg.train;
        let ntrain = self.env.num_train_tasks();
        let rng = &mut self.rng_train;
        let tasks: Vec<usize> = (0..t.meta_batch)
            .map(|_| rng.random_range(0..ntrain))
            .collect();
        let mut b = StepBatch {
            tasks: t.meta_batch,
            rows: t.batch_size,
            context_rows: t.embedding_batch_size,
            ..Default::default()
        };
        for &k in &tasks {
            let ctx = self.enc_buffer.sample(k, t.embedding_batch_size, rng);
            b.context
                .extend(ctx.context_rows(t.use_next_obs_in_context));
        }
        for &k in &tasks {
            let s = self.rl_buffer.sample(k, t.batch_size, rng);
            b.obs.extend(s.obs);
            b.actions.extend(s.actions);
            b.rewards.extend(s.rewards);
            b.next_obs.extend(s.next_obs);
            b.terminals.extend(s.terminals);
        }
        b
    }

    /// Evaluates on the test tasks (and on `eval_train_tasks` random train tasks) with the
    /// protocol, on an RNG stream that depends only on the seed and `salt`.
    pub fn evaluate(
        &mut self,
        salt: u64,
        with_train: bool,
    ) -> Result<(Vec<TaskEval>, Vec<TaskEval>), TrainError> {
        let ecfg = eval_config(&self.cfg.train);
        let mut rng = seeded(
            self.cfg.seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            STREAM_EVAL,
        );
        let ntrain = self.env.num_train_tasks();
        let test: Vec<usize> = (ntrain..self.env.tasks().len()).collect();
        let encoder = self.sac.as_ref().map(|s| &s.encoder);
        let latent = self.cfg.train.latent_dim;
        let test_eval = evaluate_tasks(
            self.env.as_mut(),
            &test,
            self.policy.as_mut(),
            encoder,
            latent,
            &ecfg,
            &mut rng,
        )?;
        let k = self.cfg.train.eval_train_tasks;
        let train_eval = if with_train && k > 0 {
            let idx: Vec<usize> = (0..k).map(|_| rng.random_range(0..ntrain)).collect();
            evaluate_tasks(
                self.env.as_mut(),
                &idx,
                self.policy.as_mut(),
                encoder,
                latent,
                &ecfg,
                &mut rng,
            )?
        } else {
            Vec::new()
        };
        Ok((test_eval, train_eval))
    }

    /// Runs the next iteration and returns its metrics row.
    pub fn run_iteration(&mut self, started: Instant) -> Result<MetricsRow, TrainError> {
        let it = self.iteration;
        let total = self.total_iterations();
        let mut losses = Vec::new();
        if self.sac.is_some() {
            self.policy.begin_iteration(it);
            let t = self.cfg.train.clone();
            let ntrain = self.env.num_train_tasks();
            if it == 0 && t.num_initial_steps > 0 {
                for k in 0..ntrain {
                    self.collect_on(
                        k,
                        CollectSpec {
                            num_samples: t.num_initial_steps,
                            update_posterior: false,
                            add_to_enc_buffer: true,
                        },
                    )?;
                }
            }
            for _ in 0..t.num_tasks_sample {
                let k = self.rng_collect.random_range(0..ntrain);
                self.enc_buffer.tasks[k].clear();
                if t.num_steps_prior > 0 {
                    self.collect_on(
                        k,
                        CollectSpec {
                            num_samples: t.num_steps_prior,
                            update_posterior: false,
                            add_to_enc_buffer: true,
                        },
                    )?;
                }
                if t.num_extra_rl_steps_posterior > 0 {
                    self.collect_on(
                        k,
                        CollectSpec {
                            num_samples: t.num_extra_rl_steps_posterior,
                            update_posterior: true,
                            add_to_enc_buffer: false,
                        },
                    )?;
                }
            }
            // The loss terms only: `loss_names` also lists the rollout metrics appended below.
            let mut sums = vec![0.0f64; 5 + self.policy.extra_loss_names().len()];
            for _ in 0..t.num_train_steps_per_itr {
                let batch = self.sample_batch();
                let sac = self.sac.as_mut().expect("checked above");
                let s = sac.step(
                    self.policy.as_mut(),
                    &batch,
                    &mut self.rng_train,
                    &self.device,
                );
                let vals = [s.q_loss, s.kl, s.policy_loss, s.log_pi, s.q_pi]
                    .into_iter()
                    .chain(s.extra);
                for (acc, v) in sums.iter_mut().zip(vals) {
                    *acc += f64::from(v);
                }
            }
            let n = t.num_train_steps_per_itr.max(1) as f64;
            losses = sums.iter().map(|s| (s / n) as f32).collect();
        }
        let eval_now = (it + 1).is_multiple_of(self.cfg.train.eval_every) || it + 1 == total;
        let (test_return, train_return) = if eval_now {
            let (test, train) = self.evaluate(it as u64 + 1, true)?;
            let mean = |v: &[TaskEval]| {
                (!v.is_empty()).then(|| v.iter().map(TaskEval::mean).sum::<f64>() / v.len() as f64)
            };
            (mean(&test), mean(&train))
        } else {
            (None, None)
        };
        if self.sac.is_some() {
            losses.extend(self.policy.rollout_metrics().iter().map(|(_, v)| *v as f32));
        }
        let formula = if eval_now {
            let names = crate::envs::input_names(&self.cfg.env);
            let names: Vec<&str> = names.to_vec();
            self.policy.rollout_formula(&names)
        } else {
            None
        };
        let row = MetricsRow {
            iteration: it,
            env_steps: self.env_steps,
            wall_seconds: self.wall_before + started.elapsed().as_secs_f64(),
            test_return,
            train_return,
            losses,
            formula,
        };
        self.metrics.push(row.clone());
        self.iteration += 1;
        Ok(row)
    }

    /// The checkpoint of the current state.
    pub fn checkpoint(&self, wall_seconds: f64) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT,
            config: self.cfg.to_toml(),
            iteration: self.iteration,
            env_steps: self.env_steps,
            wall_seconds,
            sac: self.sac.as_ref().map(Sac::state),
            policy: self.policy.snapshot(),
            policy_extra: self.policy.extra_state(),
            rl_buffer: self.rl_buffer.clone(),
            enc_buffer: self.enc_buffer.clone(),
            rng_collect: RngState::capture(&self.rng_collect),
            rng_train: RngState::capture(&self.rng_train),
            metrics: self.metrics.clone(),
        }
    }

    /// Rebuilds a run from a checkpoint.
    pub fn from_checkpoint(ck: Checkpoint, path: &Path) -> Result<Self, TrainError> {
        let bad = |why: String| TrainError::Checkpoint {
            path: path.to_path_buf(),
            why,
        };
        if ck.format != CHECKPOINT_FORMAT {
            return Err(bad(format!(
                "format {} (this build reads {CHECKPOINT_FORMAT})",
                ck.format
            )));
        }
        let cfg = RunConfig::from_toml(&ck.config)?;
        let mut t = Self::new(cfg)?;
        match (&mut t.sac, &ck.sac) {
            (Some(s), Some(state)) => s.load_state(state)?,
            (None, None) => {}
            _ => return Err(bad("critic state does not match the policy kind".into())),
        }
        t.policy.restore(&ck.policy)?;
        t.policy.load_extra_state(&ck.policy_extra)?;
        t.rl_buffer = ck.rl_buffer;
        t.enc_buffer = ck.enc_buffer;
        t.rng_collect = ck.rng_collect.restore();
        t.rng_train = ck.rng_train.restore();
        t.iteration = ck.iteration;
        t.env_steps = ck.env_steps;
        t.wall_before = ck.wall_seconds;
        t.metrics = ck.metrics;
        Ok(t)
    }

    /// Reads `DIR/checkpoint.bin`.
    pub fn load(dir: &Path) -> Result<Self, TrainError> {
        let path = dir.join(CHECKPOINT_FILE);
        let bytes = std::fs::read(&path).map_err(io_err(&path))?;
        let ck: Checkpoint = postcard::from_bytes(&bytes).map_err(|e| TrainError::Checkpoint {
            path: path.clone(),
            why: e.to_string(),
        })?;
        Self::from_checkpoint(ck, &path)
    }

    /// Continues the run in `dir` after a stop or a crash: from `checkpoint.bin` when there is
    /// one, otherwise (killed before its first checkpoint) from the start with the run's
    /// `config.toml`. Temporary files a killed writer left behind are deleted first, and
    /// `metrics.csv` is rewritten to the checkpoint's rows, so every file agrees with the state
    /// the run continues from.
    pub fn resume(dir: &Path) -> Result<Self, TrainError> {
        crate::io::remove_stale_temporaries(dir).map_err(io_err(dir))?;
        let trainer = if dir.join(CHECKPOINT_FILE).exists() {
            Self::load(dir)?
        } else {
            let path = dir.join(CONFIG_FILE);
            let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
            Self::new(RunConfig::from_toml(&text)?)?
        };
        let path = dir.join(METRICS_FILE);
        crate::io::write_atomic(&path, trainer.metrics_csv().as_bytes()).map_err(io_err(&path))?;
        Ok(trainer)
    }

    fn save(&self, dir: &Path, wall: f64) -> Result<(), TrainError> {
        let path = dir.join(CHECKPOINT_FILE);
        let bytes =
            postcard::to_allocvec(&self.checkpoint(wall)).map_err(|e| TrainError::Checkpoint {
                path: path.clone(),
                why: e.to_string(),
            })?;
        crate::io::write_atomic(&path, &bytes).map_err(io_err(&path))
    }

    /// `metrics.csv` text.
    pub fn metrics_csv(&self) -> String {
        let mut s = String::from("iteration,env_steps,wall_seconds,test_return,train_return");
        for n in self.loss_names() {
            s.push(',');
            s.push_str(&n);
        }
        s.push('\n');
        let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        for r in &self.metrics {
            s.push_str(&format!(
                "{},{},{:.3},{},{}",
                r.iteration,
                r.env_steps,
                r.wall_seconds,
                opt(r.test_return),
                opt(r.train_return)
            ));
            for l in &r.losses {
                s.push_str(&format!(",{l}"));
            }
            s.push('\n');
        }
        s
    }

    fn write_outputs(&self, dir: &Path) -> Result<(), TrainError> {
        let path = dir.join(METRICS_FILE);
        crate::io::write_atomic(&path, self.metrics_csv().as_bytes()).map_err(io_err(&path))?;
        let formulas: String = self
            .metrics
            .iter()
            .filter_map(|r| {
                r.formula
                    .as_ref()
                    .map(|f| format!("{}\t{}\t{f}\n", r.iteration, r.env_steps))
            })
            .collect();
        if !formulas.is_empty() {
            let path = dir.join(FORMULAS_FILE);
            let text = format!(
                "iteration\tenv_steps\tformula of the last evaluated test task\n{formulas}"
            );
            crate::io::write_atomic(&path, text.as_bytes()).map_err(io_err(&path))?;
        }
        let pts = |f: fn(&MetricsRow) -> Option<f64>| -> Vec<(f64, f64)> {
            self.metrics
                .iter()
                .filter_map(|r| f(r).map(|y| (r.env_steps as f64, y)))
                .collect()
        };
        let mut series = vec![crate::plot::Series {
            label: "test tasks".into(),
            points: pts(|r| r.test_return),
            ..Default::default()
        }];
        let train = pts(|r| r.train_return);
        if !train.is_empty() {
            series.push(crate::plot::Series {
                label: "train tasks".into(),
                points: train,
                ..Default::default()
            });
        }
        let title = format!(
            "{} / {} (seed {})",
            self.cfg.env, self.cfg.policy, self.cfg.seed
        );
        crate::plot::write_curve(dir, CURVE_STEM, &title, &series)?;
        Ok(())
    }

    /// Runs the remaining iterations, writing metrics every iteration and a checkpoint every
    /// `checkpoint_every` iterations and at the end. `stop_after` ends early after that many
    /// iterations of this call (tests of resuming).
    pub fn run(
        &mut self,
        dir: &Path,
        stop_after: Option<usize>,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<(), TrainError> {
        let started = Instant::now();
        let total = self.total_iterations();
        let mut done_here = 0;
        while self.iteration < total {
            let row = self.run_iteration(started)?;
            done_here += 1;
            let last = self.iteration == total || stop_after == Some(done_here);
            let path = dir.join(METRICS_FILE);
            crate::io::write_atomic(&path, self.metrics_csv().as_bytes()).map_err(io_err(&path))?;
            if self
                .iteration
                .is_multiple_of(self.cfg.train.checkpoint_every)
                || last
            {
                self.save(dir, row.wall_seconds)?;
                self.write_outputs(dir)?;
            }
            let last_test = self.metrics.iter().rev().find_map(|r| r.test_return);
            progress(&Progress {
                done: self.iteration,
                total,
                env_steps: self.env_steps,
                last_test_return: last_test,
                last_formula: row.formula.clone(),
            });
            if last {
                break;
            }
        }
        if done_here == 0 {
            // Resumed after the end (a kill between the final checkpoint and the plots): the
            // outputs are rewritten from the checkpoint so they match it.
            self.write_outputs(dir)?;
        }
        Ok(())
    }
}

/// Prepares the run folder of `opts` (refusing to overwrite without `force`), writes
/// `config.toml` and returns the fresh run.
pub fn start(opts: &TrainOptions) -> Result<Trainer, TrainError> {
    let train = TrainConfig::resolve(&opts.env, &opts.preset, &opts.overrides)?;
    let cfg = RunConfig {
        env: opts.env.clone(),
        policy: opts.policy.clone(),
        preset: opts.preset.clone(),
        seed: opts.seed,
        overrides: opts.overrides.clone(),
        train,
    };
    let trainer = Trainer::new(cfg)?;
    let dir = &opts.out;
    if dir.exists() {
        let non_empty = std::fs::read_dir(dir)
            .map_err(io_err(dir))?
            .next()
            .is_some();
        if non_empty && !opts.force {
            return Err(TrainError::Exists(dir.clone()));
        }
        for f in [
            CONFIG_FILE,
            METRICS_FILE,
            CHECKPOINT_FILE,
            "curve.png",
            "curve.svg",
        ] {
            let p = dir.join(f);
            if p.exists() {
                std::fs::remove_file(&p).map_err(io_err(&p))?;
            }
        }
    }
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let path = dir.join(CONFIG_FILE);
    crate::io::write_atomic(&path, trainer.cfg.to_toml().as_bytes()).map_err(io_err(&path))?;
    Ok(trainer)
}
