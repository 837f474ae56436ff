//! The agent: what acts and what a deployment needs (policy, context encoder, critics), saved on
//! its own in `agent.bin` so that export, evaluation and sweeps never load replay buffers.

use super::run_dir::{AGENT_FILE, CHECKPOINT_FILE, RunDir};
use super::{STREAM_INIT, TrainError};
use crate::config::{RunConfig, TrainConfig};
use crate::envs::{MetaEnv, make_env};
use crate::nn::rng::{Rng, seeded};
use crate::nn::{Device, NamedValues};
use crate::policies::csp::CspPolicy;
use crate::policies::lqr::LqrOracle;
use crate::policies::{AnyPolicy, PolicyKind, PolicySizes};
use crate::sac::{ValueNets, ValueNetsState};

/// Format version of `agent.bin`.
pub const AGENT_FORMAT: u32 = 1;

/// Builds the policy of `kind` for env `env_id` from its config section.
pub fn build_policy(
    kind: PolicyKind,
    env_id: &str,
    t: &TrainConfig,
    sizes: PolicySizes,
    rng: &mut Rng,
    device: &Device,
) -> Result<AnyPolicy, TrainError> {
    Ok(match kind {
        PolicyKind::Pearl => AnyPolicy::Pearl(t.pearl.init(sizes, rng, device)),
        PolicyKind::Csp => AnyPolicy::Csp(t.csp.init(sizes, rng, device)),
        PolicyKind::Hyper => AnyPolicy::Hyper(t.hyper.init(sizes, rng, device)),
        PolicyKind::Lqr if LqrOracle::supports(env_id) => AnyPolicy::Lqr(LqrOracle::new()),
        PolicyKind::Lqr => {
            return Err(TrainError::Unsupported {
                policy: kind.name().into(),
                env: env_id.into(),
            });
        }
    })
}

/// Policy, encoder and critics.
#[derive(Clone, Debug)]
pub struct Agent {
    /// The policy.
    pub policy: AnyPolicy,
    /// Encoder and critics (`None` for untrained policies).
    pub nets: Option<ValueNets>,
}

/// The parameters of an [`Agent`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentState {
    /// Policy parameters.
    pub policy: Vec<NamedValues>,
    /// The policy's extra state (CSP: its iteration, which sets the temperature).
    pub policy_extra: Vec<u8>,
    /// Encoder and critics.
    pub nets: Option<ValueNetsState>,
}

impl Agent {
    /// A freshly initialised agent of `cfg` for an env of the given sizes: the policy first,
    /// then the critics and the encoder, all from the run seed's initialisation stream.
    pub fn new(
        cfg: &RunConfig,
        obs_dim: usize,
        action_dim: usize,
        device: &Device,
    ) -> Result<Self, TrainError> {
        let t = &cfg.train;
        let sizes = PolicySizes {
            obs_dim,
            action_dim,
            latent_dim: t.encoder.latent_dim,
        };
        let mut init = seeded(cfg.seed, STREAM_INIT);
        let policy = build_policy(cfg.policy, &cfg.env, t, sizes, &mut init, device)?;
        let nets = policy
            .trainable()
            .is_some()
            .then(|| ValueNets::new(sizes, &t.sac, &t.encoder, &mut init, device));
        Ok(Self { policy, nets })
    }

    /// A snapshot of every parameter.
    pub fn state(&self) -> AgentState {
        let p = self.policy.trainable();
        AgentState {
            policy: p.map(|p| p.snapshot()).unwrap_or_default(),
            policy_extra: p.map(|p| p.extra_state()).unwrap_or_default(),
            nets: self.nets.as_ref().map(ValueNets::state),
        }
    }

    /// Restores [`Agent::state`]; `why` explains a state of another policy kind.
    pub fn load_state(&mut self, s: &AgentState) -> Result<(), String> {
        match (&mut self.nets, &s.nets) {
            (Some(n), Some(state)) => n.load_state(state).map_err(|e| e.to_string())?,
            (None, None) => {}
            _ => return Err("critic state does not match the policy kind".into()),
        }
        if let Some(p) = self.policy.trainable_mut() {
            p.restore(&s.policy).map_err(|e| e.to_string())?;
            p.load_extra_state(&s.policy_extra)
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    }
}

/// `agent.bin`'s content.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct AgentFile {
    /// Format version ([`AGENT_FORMAT`]).
    pub format: u32,
    /// The run configuration (TOML).
    pub config: String,
    /// Iterations trained.
    pub iteration: usize,
    /// The parameters.
    pub agent: AgentState,
}

/// An agent loaded from a run folder, with its configuration and a fresh env of the run.
pub struct LoadedAgent {
    /// The run's configuration.
    pub cfg: RunConfig,
    /// The run's env (tasks from the run seed).
    pub env: Box<dyn MetaEnv>,
    /// Iterations trained.
    pub iteration: usize,
    /// The agent.
    pub agent: Agent,
}

/// Writes `agent.bin`.
pub fn save_agent(
    dir: &RunDir,
    cfg: &RunConfig,
    iteration: usize,
    agent: &Agent,
) -> Result<(), TrainError> {
    let file = AgentFile {
        format: AGENT_FORMAT,
        config: cfg.to_toml(),
        iteration,
        agent: agent.state(),
    };
    let bytes = postcard::to_allocvec(&file).map_err(|e| TrainError::Checkpoint {
        path: dir.file(AGENT_FILE),
        why: e.to_string(),
    })?;
    dir.write(AGENT_FILE, &bytes)
}

impl LoadedAgent {
    /// The agent of the run in `dir`: from `agent.bin`, or, for runs written before agents were
    /// saved on their own, from `checkpoint.bin`.
    pub fn load(dir: &RunDir) -> Result<Self, TrainError> {
        if !dir.has(AGENT_FILE) && dir.has(CHECKPOINT_FILE) {
            let t = super::Trainer::load(dir)?;
            return Ok(Self {
                iteration: t.state.iteration,
                cfg: t.cfg,
                env: t.env,
                agent: t.agent,
            });
        }
        let path = dir.file(AGENT_FILE);
        let bad = |why: String| TrainError::Checkpoint {
            path: path.clone(),
            why,
        };
        let bytes = dir.read(AGENT_FILE)?;
        let file: AgentFile = postcard::from_bytes(&bytes).map_err(|e| bad(e.to_string()))?;
        if file.format != AGENT_FORMAT {
            return Err(bad(format!(
                "format {} (this build reads {AGENT_FORMAT})",
                file.format
            )));
        }
        let cfg = RunConfig::from_toml(&file.config)?;
        let env = make_env(&cfg.env, cfg.seed)?;
        let device = crate::nn::train_device();
        let mut agent = Agent::new(&cfg, env.obs_dim(), env.action_dim(), &device)?;
        agent.load_state(&file.agent).map_err(bad)?;
        Ok(Self {
            cfg,
            env,
            iteration: file.iteration,
            agent,
        })
    }
}

/// A trained CSP agent, by type: what export and sweeps take.
pub struct CspAgent {
    /// The run's configuration.
    pub cfg: RunConfig,
    /// The run's env.
    pub env: Box<dyn MetaEnv>,
    /// The symbolic policy.
    pub policy: CspPolicy,
    /// Its encoder and critics.
    pub nets: ValueNets,
}

impl CspAgent {
    /// The CSP agent of the run in `dir`; [`TrainError::NotCsp`] for a run of another policy.
    pub fn load(dir: &RunDir) -> Result<Self, TrainError> {
        let LoadedAgent {
            cfg, env, agent, ..
        } = LoadedAgent::load(dir)?;
        match (agent.policy, agent.nets) {
            (AnyPolicy::Csp(policy), Some(nets)) => Ok(Self {
                cfg,
                env,
                policy,
                nets,
            }),
            _ => Err(TrainError::NotCsp(cfg.policy)),
        }
    }
}
