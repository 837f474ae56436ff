//! PEARL's policy: a tanh-Gaussian MLP on `[s, z]` (rlkit `TanhGaussianPolicy`,
//! docs/design.md section 15).
//!
//! Trunk `[n + L] -> 300 -> 300 -> 300` with ReLU (rlkit init), a mean head and a log-std head
//! (weights and biases `U(±1e-3)`), `log std` clamped to `[-20, 2]`, action `tanh(u)` with
//! `u = mean + std * eps`. The policy loss adds PEARL's regularisers
//! `mean_reg * mean(mean^2) + std_reg * mean(log_std^2)` (PEARL's defaults 1e-3 each).

use super::{
    Actor, PolicyKind, PolicyOutput, PolicySizes, RowsForward, TrainPolicy, state_latent_rows,
    tanh_gaussian_log_prob, tanh_gaussian_rows, tanh_gaussian_rows_backward,
};
use crate::config::{ConfigError, check};
use crate::nn::rng::{Rng, normals};
use crate::nn::{Dense, Wanted, chain_backward, chain_forward};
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

/// What [`PearlMlpPolicy`]'s forward on plain buffers keeps for its backward.
struct PearlRowsTape {
    /// The net's input `[s, z]` rows and every layer's output.
    input: Vec<f32>,
    outputs: Vec<Vec<f32>>,
    /// Per action element: the noise, the mean and the clamped log std.
    eps: Vec<f32>,
    mean: Vec<f32>,
    log_std: Vec<f32>,
}

impl PearlMlpPolicy {
    /// The trunk and the head as one chain of layers (ReLU after every trunk layer, none after
    /// the head).
    fn chain(&self) -> Vec<Dense<'_>> {
        debug_assert!(self.trunk.relu_last() && !self.head.relu_last());
        [&self.trunk, &self.head]
            .into_iter()
            .flat_map(|mlp| {
                let sizes = mlp.sizes();
                (0..sizes.len() - 1).map(move |l| {
                    let (w, b) = mlp.layer(l);
                    Dense {
                        w,
                        b,
                        fan_in: sizes[l],
                        fan_out: sizes[l + 1],
                    }
                })
            })
            .collect()
    }

    /// The chain on `[s, z_task]` rows: the input, every layer's output (the last only unless
    /// `keep`), and the mean and clamped log std `[T * B, A]`.
    fn heads_rows(
        &self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        keep: bool,
    ) -> (Vec<f32>, Vec<Vec<f32>>, Vec<f32>, Vec<f32>) {
        let (n, l, a) = (
            self.sizes.obs_dim,
            self.sizes.latent_dim,
            self.sizes.action_dim,
        );
        let rows = obs.len() / n.max(1);
        let x = state_latent_rows(obs, z, (n, l), rows / tasks.max(1));
        let outputs = chain_forward(&self.chain(), &x, rows, keep);
        let out = outputs.last().map_or(&[][..], Vec::as_slice);
        let mut mean = Vec::with_capacity(rows * a);
        let mut log_std = Vec::with_capacity(rows * a);
        for row in out.chunks_exact(2 * a) {
            mean.extend_from_slice(&row[..a]);
            log_std.extend(row[a..].iter().map(|v| v.clamp(LOG_STD_MIN, LOG_STD_MAX)));
        }
        (x, outputs, mean, log_std)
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

    fn forward_train_rows(
        &mut self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> Option<RowsForward> {
        let (input, outputs, mean, log_std) = self.heads_rows(obs, z, tasks, true);
        let eps = normals(rng, mean.len());
        let (action, log_prob) = tanh_gaussian_rows(&mean, &log_std, &eps, self.sizes.action_dim);
        let count = mean.len().max(1) as f64;
        let mean_sq = mean.iter().map(|&m| f64::from(m * m)).sum::<f64>() / count;
        let std_sq = log_std.iter().map(|&s| f64::from(s * s)).sum::<f64>() / count;
        let extra = vec![
            mean_sq as f32 * self.cfg.mean_reg,
            std_sq as f32 * self.cfg.std_reg,
        ];
        let tape = PearlRowsTape {
            input,
            outputs,
            eps,
            mean,
            log_std,
        };
        Some(RowsForward::new(action, log_prob, 1, extra, tape))
    }

    fn backward_train_rows(
        &self,
        fwd: &RowsForward,
        d_action: &[f32],
        d_log_prob: f32,
    ) -> Vec<Option<Vec<f32>>> {
        let tape: &PearlRowsTape = fwd.tape().expect("a forward of this policy");
        let a = self.sizes.action_dim;
        let (d_mean, d_log_std) = tanh_gaussian_rows_backward(
            (&tape.mean, &tape.log_std, &tape.eps),
            &fwd.action,
            d_action,
            d_log_prob,
        );
        // The regularisers' gradients, then the log std's clamp, into the head's `[mean, log
        // std]` output rows.
        let count = tape.mean.len().max(1) as f32;
        let raw = tape.outputs.last().map_or(&[][..], Vec::as_slice);
        let mut d_out = vec![0.0f32; raw.len()];
        for (i, (d_row, raw_row)) in d_out
            .chunks_exact_mut(2 * a)
            .zip(raw.chunks_exact(2 * a))
            .enumerate()
        {
            for k in 0..a {
                let e = i * a + k;
                d_row[k] = d_mean[e] + 2.0 * self.cfg.mean_reg * tape.mean[e] / count;
                if (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw_row[a + k]) {
                    d_row[a + k] = d_log_std[e] + 2.0 * self.cfg.std_reg * tape.log_std[e] / count;
                }
            }
        }
        let rows = tape.input.len() / (self.sizes.obs_dim + self.sizes.latent_dim).max(1);
        let (grads, _) = chain_backward(
            &self.chain(),
            (&tape.input, &tape.outputs),
            &d_out,
            rows,
            // The state and z are detached: no input gradient.
            Wanted::PARAMS,
        );
        // The trunk's then the head's parameters, each layer's weights then biases.
        grads
            .into_iter()
            .flat_map(|(w, b)| [Some(w), Some(b)])
            .collect()
    }

    fn forward_target_rows(
        &mut self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        let (_, _, mean, log_std) = self.heads_rows(obs, z, tasks, false);
        let eps = normals(rng, mean.len());
        Some(tanh_gaussian_rows(
            &mean,
            &log_std,
            &eps,
            self.sizes.action_dim,
        ))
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

    /// The forward on plain buffers gives the graph form's values (same noise from the same
    /// seed), and its backward burn's autodiff gradient of
    /// `sum(action * c) + k sum(log_prob) + sum(extras)` for every parameter; the critic
    /// target's forward gives the graph form's values too.
    #[test]
    fn rows_forward_and_backward_match_the_graph() {
        use crate::nn::{tensor2, to_scalar};
        use rand::Rng as _;
        let dev = train_device();
        let mut p = small();
        // Large regularisers, and a log-std head past the clamp on some rows.
        p.cfg.mean_reg = 0.3;
        p.cfg.std_reg = 0.2;
        let (t, b, n, a) = (3, 4, 3, 2);
        let mut rng = seeded(4, 4);
        let obs: Vec<f32> = (0..t * b * n)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let z: Vec<f32> = (0..t * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
        for param in p.params_mut() {
            let mut r = seeded(param.len() as u64, 5);
            let v = (0..param.len())
                .map(|_| r.random_range(-0.8f32..0.8))
                .collect();
            param.set_data(v);
        }
        let fwd = p
            .forward_train_rows(&obs, &z, t, &mut seeded(6, 0))
            .expect("rows forward");
        let out = p.forward_train(
            tensor3(obs.clone(), [t, b, n], &dev),
            tensor2(z.clone(), t, 2, &dev),
            &mut seeded(6, 0),
        );
        let close = |x: f32, y: f32, tol: f32| (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs()));
        for (x, y) in fwd.action.iter().zip(&to_vec(out.action.clone())) {
            assert!(close(*x, *y, 1e-5), "action {x} vs graph {y}");
        }
        for (x, y) in fwd.log_prob.iter().zip(&to_vec(out.log_prob.clone())) {
            assert!(close(*x, *y, 1e-4), "log_prob {x} vs graph {y}");
        }
        for (x, e) in fwd.extra_losses.iter().zip(&out.extra_losses) {
            let y = to_scalar(e.clone());
            assert!(close(*x, y, 1e-5), "extra {x} vs graph {y}");
        }
        let c: Vec<f32> = (0..t * b * a)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let k = 0.41f32;
        let mut loss = (out.action * tensor3(c.clone(), [t, b, a], &dev)).sum()
            + out.log_prob.sum().mul_scalar(k);
        for e in out.extra_losses {
            loss = loss + e;
        }
        let grads = loss.backward();
        let own = p.backward_train_rows(&fwd, &c, k);
        let params = p.params();
        assert_eq!(own.len(), params.len());
        for (param, g) in params.iter().zip(&own) {
            let want = param.grad(&grads).expect("reached");
            let g = g.as_ref().expect("reached");
            let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
            for (i, (x, y)) in g.iter().zip(&want).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-4 * scale,
                    "{} [{i}]: {x} vs graph {y}",
                    param.name()
                );
            }
        }
        let inner = crate::nn::infer_device();
        let (ta, tlp) = p
            .forward_target_rows(&obs, &z, t, &mut seeded(7, 0))
            .expect("rows target");
        let (ga, glp) = p.forward_target(
            tensor3(obs, [t, b, n], &inner),
            tensor2(z, t, 2, &inner),
            &mut seeded(7, 0),
        );
        for (x, y) in ta.iter().zip(&to_vec(ga)) {
            assert!(close(*x, *y, 1e-5), "target action {x} vs graph {y}");
        }
        for (x, y) in tlp.iter().zip(&to_vec(glp)) {
            assert!(close(*x, *y, 1e-4), "target log_prob {x} vs graph {y}");
        }
    }
}
