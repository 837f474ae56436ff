//! The LQR oracle as a [`Actor`]: per task, it reads the true CartPole physics and applies
//! [`crate::lqr::LqrPolicy`]. It is not trained; evaluation runs it with the same protocol as the
//! learned policies (its latent is ignored).

use super::{Actor, PolicyError, PolicyKind};
use crate::envs::Task;
use crate::lqr::LqrPolicy;
use crate::nn::rng::Rng;

/// LQR on the current task's physics (`cartpole-fl-ood` only).
#[derive(Clone, Debug, Default)]
pub struct LqrOracle {
    current: Option<LqrPolicy>,
}

impl LqrOracle {
    /// An oracle that designs its controller whenever a rollout task is set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether the oracle exists for env `env_id`.
    pub fn supports(env_id: &str) -> bool {
        env_id == "cartpole-fl-ood"
    }
}

impl Actor for LqrOracle {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Lqr
    }

    fn set_rollout_z(&mut self, _z: &[f32], _rng: &mut Rng) {}

    fn set_rollout_task(&mut self, task: &Task) -> Result<(), PolicyError> {
        let params =
            crate::envs::cartpole::params_of(task).map_err(|e| PolicyError::Unsupported {
                policy: "lqr",
                what: format!("{task}: {e}"),
            })?;
        self.current = Some(LqrPolicy::new(&params));
        Ok(())
    }

    /// # Panics
    /// If no task was set.
    fn act(&mut self, obs: &[f32], _deterministic: bool, _rng: &mut Rng) -> Vec<f32> {
        self.current
            .as_ref()
            .expect("set_rollout_task before act")
            .act(obs)
    }
}
