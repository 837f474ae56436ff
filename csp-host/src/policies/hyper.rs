//! The Hyper baseline: a hypernetwork policy in the manner of Sarafian et al. 2021 ("Recomposing
//! the Reinforcement Learning Building Blocks with Hypernetworks", code keynans/HypeRL).
//!
//! A residual network of z generates every weight of a small primary policy network on the
//! observation, `n -> H -> 2A` (ReLU; mean and log std heads), which is the only thing that runs
//! at inference; its weights are regenerated only when z changes ([`Actor::set_rollout_z`]).
//!
//! Hypernetwork: `z -> Linear(L, R) -> ReLU -> K residual blocks (Linear-ReLU-Linear + skip,
//! ReLU) -> one linear head per primary tensor`. Each head's output is scaled by
//! `1 / sqrt(fan_in)` of the primary layer it feeds (a hyperfan-style init), so the generated
//! layers start with the variance of an ordinary fan-in initialisation.

use super::{Actor, PolicyKind, PolicyOutput, PolicySizes, TrainPolicy, tanh_gaussian_log_prob};
use crate::config::{ConfigError, check};
use crate::nn::rng::{Rng, normals};
use crate::nn::{Device, Param, Parameters, Tensor, activation, tensor3};
use rand::Rng as _;

pub use super::{LOG_STD_MAX, LOG_STD_MIN};

/// Section `[hyper]`: the sizes of [`HyperPolicy`] (the project's own; the paper gives none).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HyperConfig {
    /// Width of the primary network's hidden layer H.
    pub primary_hidden: usize,
    /// Width of the hypernetwork's residual trunk R.
    pub hidden: usize,
    /// Residual blocks K.
    pub blocks: usize,
}

impl Default for HyperConfig {
    fn default() -> Self {
        Self {
            primary_hidden: 256,
            hidden: 256,
            blocks: 2,
        }
    }
}

impl HyperConfig {
    /// A freshly initialised policy of `sizes` (see [`HyperPolicy::new`]).
    pub fn init(&self, sizes: PolicySizes, rng: &mut Rng, device: &Device) -> HyperPolicy {
        HyperPolicy::new(self.clone(), sizes, rng, device)
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::positive("hyper.primary_hidden", self.primary_hidden)?;
        check::positive("hyper.hidden", self.hidden)
    }
}

#[derive(Clone, Debug)]
struct Linear {
    w: Param,
    b: Param,
}

impl Linear {
    fn new(name: &str, fan_in: usize, fan_out: usize, rng: &mut Rng, device: &Device) -> Self {
        let bound = 1.0 / (fan_in as f32).sqrt();
        let w = (0..fan_in * fan_out)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        let b = (0..fan_out)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        Self {
            w: Param::new(format!("{name}.w"), vec![fan_in, fan_out], w, device),
            b: Param::new(format!("{name}.b"), vec![1, fan_out], b, device),
        }
    }

    fn forward(&self, x: Tensor<2>, constant: bool) -> Tensor<2> {
        if constant {
            x.matmul(self.w.val_const()) + self.b.val_const()
        } else {
            x.matmul(self.w.val()) + self.b.val()
        }
    }

    fn forward_row(&self, x: &[f32]) -> Vec<f32> {
        let out = self.b.len();
        let mut y = self.b.data().to_vec();
        let w = self.w.data();
        for (i, &xi) in x.iter().enumerate() {
            for (o, &wv) in y.iter_mut().zip(&w[i * out..(i + 1) * out]) {
                *o += xi * wv;
            }
        }
        y
    }
}

/// The generated primary network of one latent.
#[derive(Clone, Debug, PartialEq)]
pub struct PrimaryNet {
    /// `[n, H]`, row-major.
    pub w1: Vec<f32>,
    /// `[H]`.
    pub b1: Vec<f32>,
    /// `[H, 2A]`, row-major.
    pub w2: Vec<f32>,
    /// `[2A]`.
    pub b2: Vec<f32>,
}

/// The hypernetwork policy.
#[derive(Clone, Debug)]
pub struct HyperPolicy {
    cfg: HyperConfig,
    sizes: PolicySizes,
    input: Linear,
    blocks: Vec<(Linear, Linear)>,
    heads: [Linear; 4],
    rollout_z: Vec<f32>,
    primary: PrimaryNet,
}

impl HyperPolicy {
    /// A freshly initialised policy.
    pub fn new(cfg: HyperConfig, sizes: PolicySizes, rng: &mut Rng, device: &Device) -> Self {
        let (n, h, a2, r) = (
            sizes.obs_dim,
            cfg.primary_hidden,
            2 * sizes.action_dim,
            cfg.hidden,
        );
        let input = Linear::new("hyper.in", sizes.latent_dim, r, rng, device);
        let blocks = (0..cfg.blocks)
            .map(|k| {
                (
                    Linear::new(&format!("hyper.block{k}.a"), r, r, rng, device),
                    Linear::new(&format!("hyper.block{k}.b"), r, r, rng, device),
                )
            })
            .collect();
        let heads = [
            Linear::new("hyper.head_w1", r, n * h, rng, device),
            Linear::new("hyper.head_b1", r, h, rng, device),
            Linear::new("hyper.head_w2", r, h * a2, rng, device),
            Linear::new("hyper.head_b2", r, a2, rng, device),
        ];
        let mut p = Self {
            primary: PrimaryNet {
                w1: Vec::new(),
                b1: Vec::new(),
                w2: Vec::new(),
                b2: Vec::new(),
            },
            rollout_z: vec![0.0; sizes.latent_dim],
            cfg,
            sizes,
            input,
            blocks,
            heads,
        };
        p.primary = p.generate(&p.rollout_z.clone());
        p
    }

    /// Output scale of each head: `1 / sqrt(fan_in)` of the primary layer it feeds.
    fn head_scales(&self) -> [f32; 4] {
        let s1 = 1.0 / (self.sizes.obs_dim as f32).sqrt();
        let s2 = 1.0 / (self.cfg.primary_hidden as f32).sqrt();
        [s1, s1, s2 * 0.1, s2 * 0.1]
    }

    fn trunk(&self, z: Tensor<2>, constant: bool) -> Tensor<2> {
        let mut h = activation::relu(self.input.forward(z, constant));
        for (a, b) in &self.blocks {
            let y = b.forward(activation::relu(a.forward(h.clone(), constant)), constant);
            h = activation::relu(h + y);
        }
        h
    }

    /// The primary network for latent `z` (plain Rust).
    pub fn generate(&self, z: &[f32]) -> PrimaryNet {
        let relu = |v: Vec<f32>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<_>>();
        let mut h = relu(self.input.forward_row(z));
        for (a, b) in &self.blocks {
            let y = b.forward_row(&relu(a.forward_row(&h)));
            h = relu(h.iter().zip(&y).map(|(x, y)| x + y).collect());
        }
        let s = self.head_scales();
        let head = |i: usize| -> Vec<f32> {
            self.heads[i]
                .forward_row(&h)
                .into_iter()
                .map(|v| v * s[i])
                .collect()
        };
        PrimaryNet {
            w1: head(0),
            b1: head(1),
            w2: head(2),
            b2: head(3),
        }
    }

    /// Runs the generated primary network on one observation: `(mean, log_std)`.
    pub fn primary_forward(&self, net: &PrimaryNet, obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let h_dim = self.cfg.primary_hidden;
        let a = self.sizes.action_dim;
        let mut h = net.b1.clone();
        for (i, &x) in obs.iter().enumerate() {
            for (o, &w) in h.iter_mut().zip(&net.w1[i * h_dim..(i + 1) * h_dim]) {
                *o += x * w;
            }
        }
        let mut out = net.b2.clone();
        for (j, &hv) in h.iter().enumerate() {
            let hv = hv.max(0.0);
            for (o, &w) in out.iter_mut().zip(&net.w2[j * 2 * a..(j + 1) * 2 * a]) {
                *o += hv * w;
            }
        }
        let log_std = out[a..]
            .iter()
            .map(|v| v.clamp(LOG_STD_MIN, LOG_STD_MAX))
            .collect();
        out.truncate(a);
        (out, log_std)
    }

    /// `(mean, log_std)` as `[T, B, A]` for `obs: [T, B, n]`, `z: [T, L]`.
    fn heads(&self, obs: Tensor<3>, z: Tensor<2>, constant: bool) -> (Tensor<3>, Tensor<3>) {
        let [t, _, n] = obs.dims();
        let (h, a) = (self.cfg.primary_hidden, self.sizes.action_dim);
        let trunk = self.trunk(z, constant);
        let s = self.head_scales();
        let generated = |i: usize| {
            self.heads[i]
                .forward(trunk.clone(), constant)
                .mul_scalar(s[i])
        };
        let w1: Tensor<3> = generated(0).reshape([t, n, h]);
        let b1: Tensor<3> = generated(1).reshape([t, 1, h]);
        let w2: Tensor<3> = generated(2).reshape([t, h, 2 * a]);
        let b2: Tensor<3> = generated(3).reshape([t, 1, 2 * a]);
        let hidden = activation::relu(obs.matmul(w1) + b1);
        let out = hidden.matmul(w2) + b2;
        let mean = out.clone().narrow(2, 0, a);
        let log_std = out.narrow(2, a, a).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    fn sample(
        &self,
        obs: Tensor<3>,
        z: Tensor<2>,
        constant: bool,
        rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>, Tensor<3>) {
        let [t, b, _] = obs.dims();
        let a = self.sizes.action_dim;
        let device = obs.device();
        let (mean, log_std) = self.heads(obs, z, constant);
        let eps = tensor3(normals(rng, t * b * a), [t, b, a], &device);
        let u = mean.clone() + log_std.clone().exp() * eps;
        let action = u.clone().tanh();
        let log_prob = tanh_gaussian_log_prob(u.clone(), mean, log_std, action.clone());
        (action, u, log_prob)
    }
}

impl Parameters for HyperPolicy {
    fn params(&self) -> Vec<&Param> {
        let mut p = vec![&self.input.w, &self.input.b];
        for (a, b) in &self.blocks {
            p.extend([&a.w, &a.b, &b.w, &b.b]);
        }
        for h in &self.heads {
            p.extend([&h.w, &h.b]);
        }
        p
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = vec![&mut self.input.w, &mut self.input.b];
        for (a, b) in &mut self.blocks {
            p.extend([&mut a.w, &mut a.b, &mut b.w, &mut b.b]);
        }
        for h in &mut self.heads {
            p.extend([&mut h.w, &mut h.b]);
        }
        p
    }
}

impl Actor for HyperPolicy {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Hyper
    }

    fn set_rollout_z(&mut self, z: &[f32], _rng: &mut Rng) {
        assert_eq!(z.len(), self.sizes.latent_dim, "latent size");
        // Regenerated only when z changes: inference then runs the primary network alone.
        if z != self.rollout_z.as_slice() {
            self.rollout_z = z.to_vec();
            self.primary = self.generate(z);
        }
    }

    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Vec<f32> {
        let (mean, log_std) = self.primary_forward(&self.primary, obs);
        if deterministic {
            return mean.iter().map(|m| m.tanh()).collect();
        }
        // log_std is already clamped; clamping again changes nothing.
        super::sample_tanh_gaussian(&mean, &log_std, rng)
    }
}

impl TrainPolicy for HyperPolicy {
    fn forward_train(&mut self, obs: Tensor<3>, z: Tensor<2>, rng: &mut Rng) -> PolicyOutput {
        let (action, pre_tanh, log_prob) = self.sample(obs, z.detach(), false, rng);
        PolicyOutput {
            action,
            pre_tanh,
            log_prob,
            samples: 1,
            extra_losses: Vec::new(),
        }
    }

    fn forward_target(
        &mut self,
        obs: Tensor<3>,
        z: Tensor<2>,
        rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>) {
        let (action, _, log_prob) = self.sample(obs.inner(), z.inner(), true, rng);
        (action, log_prob)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::seeded;
    use crate::nn::{tensor2, to_vec, train_device};

    #[test]
    fn tensor_path_matches_generated_primary_network() {
        let cfg = HyperConfig {
            primary_hidden: 16,
            hidden: 32,
            blocks: 2,
        };
        let sizes = PolicySizes {
            obs_dim: 4,
            action_dim: 2,
            latent_dim: 5,
        };
        let mut p = cfg.init(sizes, &mut seeded(0, 0), &train_device());
        let dev = train_device();
        let z = vec![0.1f32, -0.3, 0.2, 0.0, 0.4];
        let obs = vec![0.05f32, -0.1, 0.02, 0.3, 0.5, 0.4, -0.2, 0.1];
        let (mean, _) = p.heads(
            tensor3(obs.clone(), [1, 2, 4], &dev),
            tensor2(z.clone(), 1, 5, &dev),
            true,
        );
        let mean = to_vec(mean);
        p.set_rollout_z(&z, &mut seeded(1, 1));
        for r in 0..2 {
            let det = p.act(&obs[r * 4..(r + 1) * 4], true, &mut seeded(2, 2));
            for d in 0..2 {
                assert!((det[d] - mean[r * 2 + d].tanh()).abs() < 1e-5);
            }
        }
        // Gradients reach every hypernetwork parameter.
        let out = p.forward_train(
            tensor3(obs, [1, 2, 4], &dev),
            tensor2(z, 1, 5, &dev),
            &mut seeded(3, 3),
        );
        let grads = (out.log_prob.mean() + out.action.sum()).backward();
        for param in p.params() {
            let g = param.grad(&grads).expect("gradient");
            assert!(g.iter().any(|v| *v != 0.0), "{}", param.name());
        }
    }
}
