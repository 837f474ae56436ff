//! The LQR oracle as a [`Policy`]: per task, it reads the true CartPole physics and applies
//! [`crate::lqr::LqrPolicy`]. It is not trained; evaluation runs it with the same protocol as the
//! learned policies (its latent is ignored).

use super::{Policy, PolicyError, PolicyOutput};
use crate::envs::Task;
use crate::lqr::LqrPolicy;
use crate::nn::rng::Rng;
use crate::nn::{Param, Parameters, Tensor};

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

impl Parameters for LqrOracle {
    fn params(&self) -> Vec<&Param> {
        Vec::new()
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        Vec::new()
    }
}

impl Policy for LqrOracle {
    fn kind(&self) -> &'static str {
        "lqr"
    }

    fn trainable(&self) -> bool {
        false
    }

    /// # Panics
    /// Always: the oracle is not trained.
    fn forward_train(&mut self, _obs: Tensor<3>, _z: Tensor<2>, _rng: &mut Rng) -> PolicyOutput {
        panic!("the LQR oracle is not trained")
    }

    /// # Panics
    /// Always: the oracle is not trained.
    fn forward_target(
        &mut self,
        _obs: Tensor<3>,
        _z: Tensor<2>,
        _rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>) {
        panic!("the LQR oracle is not trained")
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
