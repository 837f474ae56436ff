//! PEARL's policy: a tanh-Gaussian MLP on `[s, z]` (rlkit `TanhGaussianPolicy`,
//! docs/design.md section 15).
//!
//! Trunk `[n + L] -> 300 -> 300 -> 300` with ReLU (rlkit init), a mean head and a log-std head
//! (weights and biases `U(±1e-3)`), `log std` clamped to `[-20, 2]`, action `tanh(u)` with
//! `u = mean + std * eps`. The policy loss adds PEARL's regularisers
//! `mean_reg * mean(mean^2) + std_reg * mean(log_std^2)` (PEARL's defaults 1e-3 each).

use super::{Actor, PolicyKind, PolicyOutput, PolicySizes, TrainPolicy, tanh_gaussian_log_prob};
use crate::config::{ConfigError, check};
use crate::nn::rng::{Rng, normals};
use crate::nn::{Device, Mlp, MlpInit, Param, Parameters, Tensor, tensor3};

pub use super::{LOG_STD_MAX, LOG_STD_MIN};

/// Section `[pearl]`: the trunk and regularisers of [`PearlMlpPolicy`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PearlMlpConfig {
    /// Hidden sizes of the trunk.
    pub hidden: Vec<usize>,
    /// Weight of `mean(mean^2)`.
    pub mean_reg: f32,
    /// Weight of `mean(log_std^2)`.
    pub std_reg: f32,
}

impl Default for PearlMlpConfig {
    /// PEARL's: 300 x 3, regularisers 1e-3 each.
    fn default() -> Self {
        Self {
            hidden: vec![300, 300, 300],
            mean_reg: 1e-3,
            std_reg: 1e-3,
        }
    }
}

impl PearlMlpConfig {
    /// A freshly initialised policy of `sizes` (see [`PearlMlpPolicy::new`]).
    pub fn init(&self, sizes: PolicySizes, rng: &mut Rng, device: &Device) -> PearlMlpPolicy {
        PearlMlpPolicy::new(self.clone(), sizes, rng, device)
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::sizes("pearl.hidden", &self.hidden)?;
        check::real(
            "pearl.mean_reg",
            self.mean_reg,
            ">= 0",
            self.mean_reg >= 0.0,
        )?;
        check::real("pearl.std_reg", self.std_reg, ">= 0", self.std_reg >= 0.0)
    }
}

/// The tanh-Gaussian MLP policy.
#[derive(Clone, Debug)]
pub struct PearlMlpPolicy {
    cfg: PearlMlpConfig,
    sizes: PolicySizes,
    trunk: Mlp,
    head: Mlp,
    rollout_z: Vec<f32>,
}

impl PearlMlpPolicy {
    /// A freshly initialised policy.
    pub fn new(cfg: PearlMlpConfig, sizes: PolicySizes, rng: &mut Rng, device: &Device) -> Self {
        let mut layers = vec![sizes.obs_dim + sizes.latent_dim];
        layers.extend_from_slice(&cfg.hidden);
        let trunk = Mlp::new("policy.trunk", &layers, true, MlpInit::RLKIT, rng, device);
        let last = *layers.last().expect("layers is not empty");
        let head = Mlp::new(
            "policy.head",
            &[last, 2 * sizes.action_dim],
            false,
            MlpInit::POLICY_HEAD,
            rng,
            device,
        );
        let rollout_z = vec![0.0; sizes.latent_dim];
        Self {
            cfg,
            sizes,
            trunk,
            head,
            rollout_z,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PearlMlpConfig {
        &self.cfg
    }

    /// `(mean, log_std)` of `[T * B, A]` for `obs: [T, B, n]`, `z: [T, L]`.
    fn heads(&self, obs: Tensor<3>, z: Tensor<2>, constant: bool) -> (Tensor<2>, Tensor<2>) {
        let [t, b, n] = obs.dims();
        let l = self.sizes.latent_dim;
        let a = self.sizes.action_dim;
        let z: Tensor<3> = z.reshape([t, 1, l]).expand([t, b, l]);
        let x: Tensor<2> = Tensor::cat(vec![obs, z], 2).reshape([t * b, n + l]);
        let out = if constant {
            self.head.forward_const(self.trunk.forward_const(x))
        } else {
            self.head.forward(self.trunk.forward(x))
        };
        let mean = out.clone().narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    fn sample(
        &self,
        obs: Tensor<3>,
        z: Tensor<2>,
        constant: bool,
        rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>, Tensor<3>, Tensor<2>, Tensor<2>) {
        let [t, b, _] = obs.dims();
        let a = self.sizes.action_dim;
        let device = obs.device();
        let (mean, log_std) = self.heads(obs, z, constant);
        let mean3: Tensor<3> = mean.clone().reshape([t, b, a]);
        let log_std3: Tensor<3> = log_std.clone().reshape([t, b, a]);
        let eps = tensor3(normals(rng, t * b * a), [t, b, a], &device);
        let u = mean3.clone() + log_std3.clone().exp() * eps;
        let action = u.clone().tanh();
        let log_prob = tanh_gaussian_log_prob(u.clone(), mean3, log_std3, action.clone());
        (action, u, log_prob, mean, log_std)
    }
}

impl Parameters for PearlMlpPolicy {
    fn params(&self) -> Vec<&Param> {
        let mut p = self.trunk.params();
        p.extend(self.head.params());
        p
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = self.trunk.params_mut();
        p.extend(self.head.params_mut());
        p
    }
}

impl Actor for PearlMlpPolicy {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Pearl
    }

    fn set_rollout_z(&mut self, z: &[f32], _rng: &mut Rng) {
        assert_eq!(z.len(), self.sizes.latent_dim, "latent size");
        self.rollout_z = z.to_vec();
    }

    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Vec<f32> {
        let mut x = obs.to_vec();
        x.extend_from_slice(&self.rollout_z);
        let out = self.head.forward_row(&self.trunk.forward_row(&x));
        let a = self.sizes.action_dim;
        if deterministic {
            return out[..a].iter().map(|m| m.tanh()).collect();
        }
        super::sample_tanh_gaussian(&out[..a], &out[a..2 * a], rng)
    }
}

impl TrainPolicy for PearlMlpPolicy {
    fn forward_train(&mut self, obs: Tensor<3>, z: Tensor<2>, rng: &mut Rng) -> PolicyOutput {
        let (action, pre_tanh, log_prob, mean, log_std) = self.sample(obs, z, false, rng);
        let extra_losses = vec![
            mean.powi_scalar(2).mean().mul_scalar(self.cfg.mean_reg),
            log_std.powi_scalar(2).mean().mul_scalar(self.cfg.std_reg),
        ];
        PolicyOutput {
            action,
            pre_tanh,
            log_prob,
            samples: 1,
            extra_losses,
        }
    }

    fn forward_target(
        &mut self,
        obs: Tensor<3>,
        z: Tensor<2>,
        rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>) {
        let (action, _, log_prob, _, _) = self.sample(obs.inner(), z.inner(), true, rng);
        (action, log_prob)
    }

    fn loss_terms(&self) -> &'static [&'static str] {
        &["policy_mean_reg", "policy_std_reg"]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::seeded;
    use crate::nn::{to_vec, train_device};
    use crate::policies::tanh_gaussian_log_prob_row;

    fn small() -> PearlMlpPolicy {
        let cfg = PearlMlpConfig {
            hidden: vec![8, 8],
            ..Default::default()
        };
        let sizes = PolicySizes {
            obs_dim: 3,
            action_dim: 2,
            latent_dim: 2,
        };
        cfg.init(sizes, &mut seeded(0, 0), &train_device())
    }

    #[test]
    fn log_prob_matches_the_row_formula_and_rollout_matches_tensor_path() {
        let mut p = small();
        let dev = train_device();
        let obs: Vec<f32> = vec![0.1, -0.2, 0.3, 0.5, 0.0, -1.0];
        let z = vec![0.2, -0.4];
        let out = p.forward_train(
            tensor3(obs.clone(), [1, 2, 3], &dev),
            crate::nn::tensor2(z.clone(), 1, 2, &dev),
            &mut seeded(1, 0),
        );
        let u = to_vec(out.pre_tanh);
        let lp = to_vec(out.log_prob);
        let a = to_vec(out.action);
        // Recompute mean and log-std through the plain rollout path.
        p.set_rollout_z(&z, &mut seeded(9, 9));
        for r in 0..2 {
            let mut x = obs[r * 3..(r + 1) * 3].to_vec();
            x.extend_from_slice(&z);
            let h = p.head.forward_row(&p.trunk.forward_row(&x));
            let mean = &h[..2];
            let ls: Vec<f32> = h[2..]
                .iter()
                .map(|v| v.clamp(LOG_STD_MIN, LOG_STD_MAX))
                .collect();
            let expect = tanh_gaussian_log_prob_row(&u[r * 2..r * 2 + 2], mean, &ls);
            assert!((expect - lp[r]).abs() < 1e-4, "{expect} vs {}", lp[r]);
            for d in 0..2 {
                assert!((a[r * 2 + d] - u[r * 2 + d].tanh()).abs() < 1e-6);
            }
            let det = p.act(&obs[r * 3..(r + 1) * 3], true, &mut seeded(0, 0));
            for d in 0..2 {
                assert!((det[d] - mean[d].tanh()).abs() < 1e-5);
            }
        }
    }
}
