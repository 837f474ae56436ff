//! PEARL's context encoder with the product-of-Gaussians posterior (docs/design.md section 10).
//!
//! Each context transition `c_i` gives a Gaussian factor `N(mu_i, var_i)` with
//! `var_i = max(softplus(raw_i), 1e-7)`; the posterior over the latent `z` is their product,
//! `var = 1 / sum(1 / var_i)` and `mu = var * sum(mu_i / var_i)`, and is pulled towards the prior
//! `N(0, I)` by `KL(q(z|c) || N(0, I))`.

use crate::nn::rng::{Rng, normals};
use crate::nn::{
    Device, Mlp, MlpInit, Param, Parameters, Tensor, activation, tensor2, tensor3, to_vec,
};

/// Lower clamp of each factor's variance.
pub const MIN_VAR: f32 = 1e-7;

/// Section `[encoder]`: PEARL's context encoder, its KL term and its context minibatch.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    /// Latent size L.
    pub latent_dim: usize,
    /// Hidden sizes of the encoder.
    pub hidden: Vec<usize>,
    /// Learning rate of the encoder.
    pub lr: f32,
    /// Weight of the KL term of the encoder loss.
    pub kl_lambda: f32,
    /// Context transitions per task per posterior.
    pub embedding_batch_size: usize,
    /// Context rows include the next observation.
    pub use_next_obs_in_context: bool,
    /// The context-free control: z is held at the prior mean (zero) in every rollout, training
    /// step and evaluation, and the encoder is never trained. The same agent at the same budget
    /// without its context, to measure what the context is worth.
    pub context_free: bool,
}

impl Default for EncoderConfig {
    /// PEARL's: L = 5, 200 x 3, lr 3e-4, KL weight 0.1, 100 context rows with `s'`.
    fn default() -> Self {
        Self {
            latent_dim: 5,
            hidden: vec![200, 200, 200],
            lr: 3e-4,
            kl_lambda: 0.1,
            embedding_batch_size: 100,
            use_next_obs_in_context: true,
            context_free: false,
        }
    }
}

impl EncoderConfig {
    /// The encoder's input size for an env of `obs_dim` and `action_dim`: `[s, a, r]` or
    /// `[s, a, r, s']`.
    pub fn context_dim(&self, obs_dim: usize, action_dim: usize) -> usize {
        if self.use_next_obs_in_context {
            2 * obs_dim + action_dim + 1
        } else {
            obs_dim + action_dim + 1
        }
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), crate::config::ConfigError> {
        use crate::config::check;
        check::positive("encoder.latent_dim", self.latent_dim)?;
        check::sizes("encoder.hidden", &self.hidden)?;
        check::real("encoder.lr", self.lr, "> 0", self.lr > 0.0)?;
        let k = self.kl_lambda;
        check::real("encoder.kl_lambda", k, ">= 0", k >= 0.0)?;
        check::positive("encoder.embedding_batch_size", self.embedding_batch_size)
    }
}

/// The encoder network and its latent size.
#[derive(Clone, Debug)]
pub struct ContextEncoder {
    mlp: Mlp,
    input_dim: usize,
    latent_dim: usize,
    context_free: bool,
}

/// A batch of posteriors as tensors (training): `mu`, `var` of shape `[T, L]`.
#[derive(Clone, Debug)]
pub struct Posterior {
    /// Means.
    pub mu: Tensor<2>,
    /// Variances.
    pub var: Tensor<2>,
}

impl Posterior {
    /// Reparameterised sample `z = mu + sqrt(var) * eps` with `eps ~ N(0, I)` from `rng`.
    pub fn rsample(&self, rng: &mut Rng) -> Tensor<2> {
        let [t, l] = self.mu.dims();
        let eps = tensor2(normals(rng, t * l), t, l, &self.mu.device());
        self.mu.clone() + self.var.clone().sqrt() * eps
    }

    /// `sum_tasks sum_dims KL(N(mu, var) || N(0, 1))` as a one-element tensor.
    pub fn kl_to_prior(&self) -> Tensor<1> {
        let v = self.var.clone();
        (v.clone() + self.mu.clone().powi_scalar(2) - v.log())
            .sub_scalar(1.0)
            .sum()
            .mul_scalar(0.5)
    }
}

/// One posterior in plain numbers (rollouts and evaluation).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Belief {
    /// Mean.
    pub mu: Vec<f32>,
    /// Variance.
    pub var: Vec<f32>,
}

impl Belief {
    /// The prior `N(0, I)`.
    pub fn prior(latent_dim: usize) -> Self {
        Self {
            mu: vec![0.0; latent_dim],
            var: vec![1.0; latent_dim],
        }
    }

    /// The point mass at the prior mean (zero variance): every sample is zero.
    pub fn point(latent_dim: usize) -> Self {
        Self {
            mu: vec![0.0; latent_dim],
            var: vec![0.0; latent_dim],
        }
    }

    /// A sample `mu + sqrt(var) * eps`.
    pub fn sample(&self, rng: &mut Rng) -> Vec<f32> {
        let eps = normals(rng, self.mu.len());
        self.mu
            .iter()
            .zip(&self.var)
            .zip(eps)
            .map(|((m, v), e)| m + v.sqrt() * e)
            .collect()
    }
}

/// The product of the Gaussian factors `(mus[i], vars[i])` (each `latent_dim` long, row-major),
/// with each variance clamped at [`MIN_VAR`].
///
/// # Panics
/// If there are no factors.
pub fn product_of_gaussians(mus: &[f32], vars: &[f32], latent_dim: usize) -> Belief {
    assert!(
        !mus.is_empty() && mus.len() == vars.len(),
        "product of no factors"
    );
    let mut prec = vec![0.0f32; latent_dim];
    let mut wmu = vec![0.0f32; latent_dim];
    for (m, v) in mus.chunks(latent_dim).zip(vars.chunks(latent_dim)) {
        for d in 0..latent_dim {
            let v = v[d].max(MIN_VAR);
            prec[d] += 1.0 / v;
            wmu[d] += m[d] / v;
        }
    }
    let var: Vec<f32> = prec.iter().map(|p| 1.0 / p).collect();
    let mu = var.iter().zip(&wmu).map(|(v, w)| v * w).collect();
    Belief { mu, var }
}

impl ContextEncoder {
    /// An encoder `input_dim -> hidden... -> 2 latent_dim` (ReLU, rlkit init).
    pub fn new(
        input_dim: usize,
        hidden: &[usize],
        latent_dim: usize,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let mut sizes = vec![input_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(2 * latent_dim);
        Self {
            mlp: Mlp::new("encoder", &sizes, false, MlpInit::RLKIT, rng, device),
            input_dim,
            latent_dim,
            context_free: false,
        }
    }

    /// The same encoder as the context-free control ([`EncoderConfig::context_free`]): every
    /// belief it gives is the point mass at the prior mean.
    pub fn with_context_free(mut self, context_free: bool) -> Self {
        self.context_free = context_free;
        self
    }

    /// Whether this is the context-free control.
    pub fn is_context_free(&self) -> bool {
        self.context_free
    }

    /// The belief before any context: the prior `N(0, I)`, or for the context-free control the
    /// point mass at its mean.
    pub fn prior(&self) -> Belief {
        if self.context_free {
            Belief::point(self.latent_dim)
        } else {
            Belief::prior(self.latent_dim)
        }
    }

    /// The encoder network (`input -> hidden... -> 2 latent`).
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// Size of one context row.
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// Latent size.
    pub fn latent_dim(&self) -> usize {
        self.latent_dim
    }

    /// Training forward: contexts `[T, C, input]` to one posterior per task, with gradients.
    pub fn posterior(&self, context: Tensor<3>) -> Posterior {
        let [t, c, d] = context.dims();
        let out = self.mlp.forward(context.reshape([t * c, d]));
        Self::combine(out, t, c, self.latent_dim)
    }

    fn combine(out: Tensor<2>, t: usize, c: usize, l: usize) -> Posterior {
        let out: Tensor<3> = out.reshape([t, c, 2 * l]);
        let mus = out.clone().narrow(2, 0, l);
        let vars = activation::softplus(out.narrow(2, l, l), 1.0).clamp_min(MIN_VAR);
        let prec = vars.recip();
        let var = prec.clone().sum_dim(1).recip();
        let mu = var.clone() * (mus * prec).sum_dim(1);
        Posterior {
            mu: mu.reshape([t, l]),
            var: var.reshape([t, l]),
        }
    }

    /// Inference on one task's context rows (row-major, `rows * input_dim` values) without
    /// gradients (the point mass at zero for the context-free control).
    pub fn belief(&self, rows: &[f32]) -> Belief {
        if self.context_free {
            return Belief::point(self.latent_dim);
        }
        let n = rows.len() / self.input_dim;
        assert!(
            n > 0 && n * self.input_dim == rows.len(),
            "context rows do not fit the encoder"
        );
        let device = crate::nn::infer_device();
        let x = tensor2(rows.to_vec(), n, self.input_dim, &device);
        let out = to_vec(self.mlp.forward_const(x));
        let l = self.latent_dim;
        let mut mus = Vec::with_capacity(n * l);
        let mut vars = Vec::with_capacity(n * l);
        for r in out.chunks(2 * l) {
            mus.extend_from_slice(&r[..l]);
            vars.extend(r[l..].iter().map(|&x| softplus(x)));
        }
        product_of_gaussians(&mus, &vars, l)
    }

    /// Builds the training context tensor `[T, C, input]` from per-task rows.
    pub fn context_tensor(
        rows: Vec<f32>,
        tasks: usize,
        per_task: usize,
        input_dim: usize,
        device: &Device,
    ) -> Tensor<3> {
        tensor3(rows, [tasks, per_task, input_dim], device)
    }
}

/// PyTorch's softplus (threshold 20).
fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

impl Parameters for ContextEncoder {
    fn params(&self) -> Vec<&Param> {
        self.mlp.params()
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        self.mlp.params_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{rng::seeded, tensor2, to_vec, train_device};

    #[test]
    fn product_of_two_gaussians_by_hand() {
        // Factors N(1, 1) and N(3, 0.5) in dim 0; N(0, 2) and N(2, 2) in dim 1.
        // dim 0: var = 1 / (1 + 2) = 1/3, mu = 1/3 * (1 + 6) = 7/3.
        // dim 1: var = 1 / (0.5 + 0.5) = 1, mu = 1 * (0 + 1) = 1.
        let b = product_of_gaussians(&[1.0, 0.0, 3.0, 2.0], &[1.0, 2.0, 0.5, 2.0], 2);
        assert!((b.var[0] - 1.0 / 3.0).abs() < 1e-6);
        assert!((b.mu[0] - 7.0 / 3.0).abs() < 1e-6);
        assert!((b.var[1] - 1.0).abs() < 1e-6);
        assert!((b.mu[1] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn variance_is_clamped() {
        let b = product_of_gaussians(&[5.0], &[0.0], 1);
        assert!((b.var[0] - MIN_VAR).abs() < 1e-12);
        assert!((b.mu[0] - 5.0).abs() < 1e-4);
    }

    #[test]
    fn tensor_and_plain_paths_agree() {
        let dev = train_device();
        let mut rng = seeded(3, 0);
        let enc = ContextEncoder::new(6, &[16, 16], 3, &mut rng, &dev);
        let rows: Vec<f32> = normals(&mut rng, 2 * 5 * 6);
        let post = enc.posterior(ContextEncoder::context_tensor(rows.clone(), 2, 5, 6, &dev));
        let mu = to_vec(post.mu.clone());
        let var = to_vec(post.var.clone());
        for t in 0..2 {
            let b = enc.belief(&rows[t * 30..(t + 1) * 30]);
            for d in 0..3 {
                assert!((b.mu[d] - mu[t * 3 + d]).abs() < 1e-5);
                assert!((b.var[d] - var[t * 3 + d]).abs() < 1e-5 * var[t * 3 + d].max(1.0));
            }
        }
    }

    #[test]
    fn kl_matches_closed_form() {
        let dev = train_device();
        let post = Posterior {
            mu: tensor2(vec![0.5, -1.0], 1, 2, &dev),
            var: tensor2(vec![0.25, 2.0], 1, 2, &dev),
        };
        let kl = to_vec(post.kl_to_prior())[0];
        let expect = 0.5 * ((0.25 + 0.25 - 1.0 - 0.25f32.ln()) + (2.0 + 1.0 - 1.0 - 2.0f32.ln()));
        assert!((kl - expect).abs() < 1e-6, "{kl} vs {expect}");
    }
}
