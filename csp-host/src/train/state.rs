//! What only training needs: optimisers, replay buffers, RNG positions, counters and metrics;
//! and the checkpoint that holds it beside the agent.

use super::agent::{Agent, AgentState};
use super::metrics::{Metric, MetricsRow};
use crate::nn::rng::{Rng, RngState, seeded};
use crate::nn::{AdamState, NamedValues};
use crate::pearl::buffer::MultiTaskBuffer;
use crate::sac::{Sac, SacState, ValueNetsState};

/// Format version of `checkpoint.bin`: 3 adds the learned entropy weight to the optimiser
/// state; 2 (without it) and 1 (one flat record) still load.
pub const CHECKPOINT_FORMAT: u32 = 3;

/// The ChaCha stream of data collection.
pub const STREAM_COLLECT: u64 = 1;
/// The ChaCha stream of minibatches and the SAC step's noise.
pub const STREAM_TRAIN: u64 = 2;

/// Training's own state.
pub struct TrainState {
    /// The optimisers (`None` for untrained policies).
    pub sac: Option<Sac>,
    /// RL replay buffers, one per train task.
    pub rl_buffer: MultiTaskBuffer,
    /// Encoder replay buffers, one per train task.
    pub enc_buffer: MultiTaskBuffer,
    /// Collection RNG.
    pub rng_collect: Rng,
    /// Training RNG.
    pub rng_train: Rng,
    /// Next iteration to run.
    pub iteration: usize,
    /// Env steps so far.
    pub env_steps: u64,
    /// Wall seconds of earlier invocations (before a resume).
    pub wall_before: f64,
    /// Metrics so far.
    pub metrics: Vec<MetricsRow>,
}

/// The serialisable part of [`TrainState`]. `S` is the optimiser state's record: the current
/// [`SacState`], or an older format's (format 2 is `TrainStateFile<v2::SacStateV2>`), so that
/// every format with this layout shares one definition.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TrainStateFile<S = SacState> {
    /// Optimisers.
    pub sac: Option<S>,
    /// RL replay buffers.
    pub rl_buffer: MultiTaskBuffer,
    /// Encoder replay buffers.
    pub enc_buffer: MultiTaskBuffer,
    /// Collection RNG.
    pub rng_collect: RngState,
    /// Training RNG.
    pub rng_train: RngState,
    /// Next iteration to run.
    pub iteration: usize,
    /// Env steps so far.
    pub env_steps: u64,
    /// Wall seconds so far.
    pub wall_seconds: f64,
    /// Metrics so far.
    pub metrics: Vec<MetricsRow>,
}

/// `checkpoint.bin`'s content; `S` as in [`TrainStateFile`].
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Checkpoint<S = SacState> {
    /// Format version ([`CHECKPOINT_FORMAT`]).
    pub format: u32,
    /// The run configuration (TOML).
    pub config: String,
    /// The agent.
    pub agent: AgentState,
    /// Training's state.
    pub train: TrainStateFile<S>,
}

impl<S> TrainStateFile<S> {
    /// The same state with the optimiser record converted by `f`.
    pub fn map_sac<T>(self, f: impl FnOnce(S) -> T) -> TrainStateFile<T> {
        TrainStateFile {
            sac: self.sac.map(f),
            rl_buffer: self.rl_buffer,
            enc_buffer: self.enc_buffer,
            rng_collect: self.rng_collect,
            rng_train: self.rng_train,
            iteration: self.iteration,
            env_steps: self.env_steps,
            wall_seconds: self.wall_seconds,
            metrics: self.metrics,
        }
    }
}

impl TrainState {
    /// Fresh buffers, optimisers for `agent`, and the RNG streams of `seed`.
    pub fn new(
        cfg: &crate::config::TrainConfig,
        seed: u64,
        agent: &Agent,
        num_train_tasks: usize,
        obs_dim: usize,
        action_dim: usize,
    ) -> Self {
        let sac = match (&agent.nets, agent.policy.trainable()) {
            (Some(nets), Some(p)) => Some(Sac::new(&cfg.sac, &cfg.encoder, nets, p)),
            _ => None,
        };
        let cap = cfg.schedule.replay_buffer_size;
        Self {
            sac,
            rl_buffer: MultiTaskBuffer::new(num_train_tasks, obs_dim, action_dim, cap),
            enc_buffer: MultiTaskBuffer::new(num_train_tasks, obs_dim, action_dim, cap),
            rng_collect: seeded(seed, STREAM_COLLECT),
            rng_train: seeded(seed, STREAM_TRAIN),
            iteration: 0,
            env_steps: 0,
            wall_before: 0.0,
            metrics: Vec::new(),
        }
    }

    /// The serialisable state, with `wall_seconds` so far.
    pub fn to_file(&self, wall_seconds: f64) -> TrainStateFile {
        TrainStateFile {
            sac: self.sac.as_ref().map(Sac::state),
            rl_buffer: self.rl_buffer.clone(),
            enc_buffer: self.enc_buffer.clone(),
            rng_collect: RngState::capture(&self.rng_collect),
            rng_train: RngState::capture(&self.rng_train),
            iteration: self.iteration,
            env_steps: self.env_steps,
            wall_seconds,
            metrics: self.metrics.clone(),
        }
    }

    /// Restores [`TrainState::to_file`]; `Err` says why the state does not fit.
    pub fn load_file(&mut self, f: TrainStateFile) -> Result<(), String> {
        match (&mut self.sac, &f.sac) {
            (Some(s), Some(state)) => s.load_state(state).map_err(|e| e.to_string())?,
            (None, None) => {}
            _ => return Err("optimiser state does not match the policy kind".into()),
        }
        self.rl_buffer = f.rl_buffer;
        self.enc_buffer = f.enc_buffer;
        self.rng_collect = f.rng_collect.restore();
        self.rng_train = f.rng_train.restore();
        self.iteration = f.iteration;
        self.env_steps = f.env_steps;
        self.wall_before = f.wall_seconds;
        self.metrics = f.metrics;
        Ok(())
    }
}

/// Format 1: one flat record, loss columns as bare values.
pub mod v1 {
    use super::*;

    /// Critics, encoder and optimisers, together.
    #[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
    pub struct SacStateV1 {
        /// Critic values.
        pub qf: Vec<NamedValues>,
        /// Target critic values.
        pub qf_target: Vec<NamedValues>,
        /// Encoder values.
        pub encoder: Vec<NamedValues>,
        /// Critic optimiser.
        pub q_opt: AdamState,
        /// Encoder optimiser.
        pub enc_opt: AdamState,
        /// Policy optimiser.
        pub policy_opt: AdamState,
    }

    /// A metrics row with the values of the loss columns only.
    #[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
    pub struct MetricsRowV1 {
        /// Iteration.
        pub iteration: usize,
        /// Env steps.
        pub env_steps: u64,
        /// Wall seconds.
        pub wall_seconds: f64,
        /// Test return.
        pub test_return: Option<f64>,
        /// Train return.
        pub train_return: Option<f64>,
        /// Loss and rollout-metric values, in column order.
        pub losses: Vec<f32>,
        /// Formula.
        pub formula: Option<String>,
    }

    /// The format-1 checkpoint.
    #[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
    pub struct CheckpointV1 {
        /// 1.
        pub format: u32,
        /// Run configuration (flat TOML).
        pub config: String,
        /// Next iteration.
        pub iteration: usize,
        /// Env steps.
        pub env_steps: u64,
        /// Wall seconds.
        pub wall_seconds: f64,
        /// Critics, encoder, optimisers.
        pub sac: Option<SacStateV1>,
        /// Policy parameters.
        pub policy: Vec<NamedValues>,
        /// Policy extra state.
        pub policy_extra: Vec<u8>,
        /// RL buffers.
        pub rl_buffer: MultiTaskBuffer,
        /// Encoder buffers.
        pub enc_buffer: MultiTaskBuffer,
        /// Collection RNG.
        pub rng_collect: RngState,
        /// Training RNG.
        pub rng_train: RngState,
        /// Metrics.
        pub metrics: Vec<MetricsRowV1>,
    }

    /// Format 1 kept the twin critics' parameters layer by layer (`w0, b0, w1, b1, ...`); as a
    /// two-member ensemble they are all weights, then all biases.
    fn layers_grouped<T>(v: Vec<T>) -> Vec<T> {
        let (mut w, mut b) = (Vec::new(), Vec::new());
        for (i, x) in v.into_iter().enumerate() {
            if i % 2 == 0 { w.push(x) } else { b.push(x) }
        }
        w.extend(b);
        w
    }

    impl CheckpointV1 {
        /// The same state in the current format; `columns` names the loss values of a row (the
        /// metrics columns of the run's policy kind).
        pub fn upgrade(self, columns: &[&str]) -> Checkpoint {
            let (nets, sac) = match self.sac {
                Some(s) => (
                    Some(ValueNetsState {
                        qf: layers_grouped(s.qf),
                        qf_target: layers_grouped(s.qf_target),
                        encoder: s.encoder,
                    }),
                    Some(SacState {
                        q_opt: AdamState {
                            slots: layers_grouped(s.q_opt.slots),
                        },
                        enc_opt: s.enc_opt,
                        policy_opt: s.policy_opt,
                        alpha: None,
                    }),
                ),
                None => (None, None),
            };
            let metrics = self
                .metrics
                .into_iter()
                .map(|r| MetricsRow {
                    iteration: r.iteration,
                    env_steps: r.env_steps,
                    wall_seconds: r.wall_seconds,
                    test_return: r.test_return,
                    train_return: r.train_return,
                    metrics: columns
                        .iter()
                        .zip(r.losses)
                        .map(|(n, value)| Metric {
                            name: n.to_string(),
                            value,
                        })
                        .collect(),
                    formula: r.formula,
                })
                .collect();
            Checkpoint {
                format: CHECKPOINT_FORMAT,
                config: self.config,
                agent: AgentState {
                    policy: self.policy,
                    policy_extra: self.policy_extra,
                    nets,
                },
                train: TrainStateFile {
                    sac,
                    rl_buffer: self.rl_buffer,
                    enc_buffer: self.enc_buffer,
                    rng_collect: self.rng_collect,
                    rng_train: self.rng_train,
                    iteration: self.iteration,
                    env_steps: self.env_steps,
                    wall_seconds: self.wall_seconds,
                    metrics,
                },
            }
        }
    }
}

/// Format 2: the optimiser state without a learned entropy weight (alpha was always fixed).
pub mod v2 {
    use super::*;

    /// The three optimisers.
    #[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
    pub struct SacStateV2 {
        /// Critic optimiser.
        pub q_opt: AdamState,
        /// Encoder optimiser.
        pub enc_opt: AdamState,
        /// Policy optimiser.
        pub policy_opt: AdamState,
    }

    /// Training's state with [`SacStateV2`].
    pub type TrainStateFileV2 = TrainStateFile<SacStateV2>;

    /// The format-2 checkpoint: the current layout with [`SacStateV2`].
    pub type CheckpointV2 = Checkpoint<SacStateV2>;

    impl CheckpointV2 {
        /// The same state in the current format, with a fixed alpha.
        pub fn upgrade(self) -> Checkpoint {
            Checkpoint {
                format: CHECKPOINT_FORMAT,
                config: self.config,
                agent: self.agent,
                train: self.train.map_sac(|s| SacState {
                    q_opt: s.q_opt,
                    enc_opt: s.enc_opt,
                    policy_opt: s.policy_opt,
                    alpha: None,
                }),
            }
        }
    }
}
