//! PEARL's context encoder with the product-of-Gaussians posterior (docs/design.md section 10).
//!
//! Each context transition `c_i` gives a Gaussian factor `N(mu_i, var_i)` with
//! `var_i = max(softplus(raw_i), 1e-7)`; the posterior over the latent `z` is their product,
//! `var = 1 / sum(1 / var_i)` and `mu = var * sum(mu_i / var_i)`, and is pulled towards the prior
//! `N(0, I)` by `KL(q(z|c) || N(0, I))`.

use crate::nn::rng::{Rng, normals};
use crate::nn::{
    Device, Mlp, MlpInit, Param, Parameters, Tensor, Wanted, activation, chain_backward,
    chain_forward, tensor2, tensor3,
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

/// A batch of posteriors as tensors (the graph form of [`PosteriorRows`]): `mu`, `var` of shape
/// `[T, L]`.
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

/// A batch of posteriors on plain buffers (the training step's form of [`Posterior`]), with
/// what [`ContextEncoder::backward_rows`] needs: the context rows and every layer's output.
#[derive(Clone, Debug)]
pub struct PosteriorRows {
    tasks: usize,
    per_task: usize,
    context: Vec<f32>,
    /// The encoder network's layer outputs (hidden ones after ReLU), the last `[T C, 2 L]`.
    outputs: Vec<Vec<f32>>,
    /// Means, `[T, L]` row-major.
    pub mu: Vec<f32>,
    /// Variances, `[T, L]` row-major.
    pub var: Vec<f32>,
}

impl PosteriorRows {
    /// Number of tasks.
    pub fn tasks(&self) -> usize {
        self.tasks
    }

    /// Reparameterised samples `z = mu + sqrt(var) * eps`, `[T, L]`, and the `eps ~ N(0, I)`
    /// drawn from `rng` (the draws of [`Posterior::rsample`]).
    pub fn rsample(&self, rng: &mut Rng) -> (Vec<f32>, Vec<f32>) {
        let eps = normals(rng, self.mu.len());
        let z = self
            .mu
            .iter()
            .zip(&self.var)
            .zip(&eps)
            .map(|((m, v), e)| m + v.sqrt() * e)
            .collect();
        (z, eps)
    }

    /// `sum_tasks sum_dims KL(N(mu, var) || N(0, 1))`.
    pub fn kl_to_prior(&self) -> f32 {
        let sum: f64 = self
            .mu
            .iter()
            .zip(&self.var)
            .map(|(&m, &v)| f64::from(v + m * m - v.ln() - 1.0))
            .sum();
        (0.5 * sum) as f32
    }

    /// The gradients with respect to `mu` and `var` of the encoder's surrogate loss
    /// `sum(z * d_z) + kl_weight * KL`, where `z` is the sample drawn with `eps` and `d_z` the
    /// critic loss's gradient with respect to it.
    pub fn surrogate_grads(&self, eps: &[f32], d_z: &[f32], kl_weight: f32) -> SurrogateGrads {
        assert!(
            eps.len() == self.mu.len() && d_z.len() == self.mu.len(),
            "surrogate_grads: one eps and one d_z per latent value"
        );
        let mut d_mu = Vec::with_capacity(self.mu.len());
        let mut d_var = Vec::with_capacity(self.mu.len());
        for (((&m, &v), &e), &g) in self.mu.iter().zip(&self.var).zip(eps).zip(d_z) {
            // z = mu + sqrt(var) eps; KL = (var + mu^2 - ln var - 1) / 2.
            d_mu.push(g + kl_weight * m);
            d_var.push(g * e * 0.5 / v.sqrt() + kl_weight * 0.5 * (1.0 - 1.0 / v));
        }
        SurrogateGrads { d_mu, d_var }
    }
}

/// The gradients of a loss with respect to a [`PosteriorRows`]' means and variances.
#[derive(Clone, Debug, PartialEq)]
pub struct SurrogateGrads {
    /// With respect to the means, `[T, L]`.
    pub d_mu: Vec<f32>,
    /// With respect to the variances, `[T, L]`.
    pub d_var: Vec<f32>,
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

    /// The training forward in burn's graph: contexts `[T, C, input]` to one posterior per
    /// task, with gradients. The step runs [`ContextEncoder::posterior_rows`]; this form is the
    /// reference its tests check values and gradients against.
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

    /// The training forward of [`ContextEncoder::posterior`] on plain buffers: `context` holds
    /// `tasks * per_task` rows (row-major, task-major) of [`ContextEncoder::input_dim`] values.
    /// Every task's posterior is the same arithmetic as [`ContextEncoder::belief`] on its rows.
    ///
    /// # Panics
    /// If `context` does not hold that many rows, or `per_task` is zero.
    pub fn posterior_rows(
        &self,
        context: Vec<f32>,
        tasks: usize,
        per_task: usize,
    ) -> PosteriorRows {
        let rows = tasks * per_task;
        assert!(
            per_task > 0 && context.len() == rows * self.input_dim,
            "context rows do not fit the encoder"
        );
        let outputs = chain_forward(&self.mlp.dense_layers(), &context, rows, true);
        let l = self.latent_dim;
        let (mut mu, mut var) = (Vec::with_capacity(tasks * l), Vec::with_capacity(tasks * l));
        let last = outputs.last().map_or(&[][..], Vec::as_slice);
        for task in last.chunks_exact(per_task * 2 * l) {
            let b = posterior_of_outputs(task, l);
            mu.extend(b.mu);
            var.extend(b.var);
        }
        PosteriorRows {
            tasks,
            per_task,
            context,
            outputs,
            mu,
            var,
        }
    }

    /// The backward of [`ContextEncoder::posterior_rows`] from the gradients of a loss with
    /// respect to the posteriors' means and variances: one gradient per parameter, in
    /// [`Parameters::params`] order.
    ///
    /// Per task and latent dimension, with factors `(m_i, v_i = max(softplus(r_i), 1e-7))`,
    /// `P = sum 1/v_i`, `var = 1/P` and `mu = var sum m_i/v_i`: `dL/dS = dL/dmu var`,
    /// `dL/dP = -var (dL/dvar var + dL/dmu mu)`, then `dL/dm_i = dL/dS / v_i`,
    /// `dL/dv_i = -(dL/dP + dL/dS m_i) / v_i^2` and `dL/dr_i = dL/dv_i sigmoid(r_i)` where the
    /// clamp does not hold.
    pub fn backward_rows(&self, post: &PosteriorRows, grads: &SurrogateGrads) -> Vec<Vec<f32>> {
        let l = self.latent_dim;
        let rows = post.tasks * post.per_task;
        let last = post.outputs.last().map_or(&[][..], Vec::as_slice);
        let mut d_out = vec![0.0f32; rows * 2 * l];
        for (t, (out, d)) in last
            .chunks_exact(post.per_task * 2 * l)
            .zip(d_out.chunks_exact_mut(post.per_task * 2 * l))
            .enumerate()
        {
            for k in 0..l {
                let (mu, var) = (post.mu[t * l + k], post.var[t * l + k]);
                let (g_mu, g_var) = (grads.d_mu[t * l + k], grads.d_var[t * l + k]);
                let g_s = g_mu * var;
                let g_p = -var * (g_var * var + g_mu * mu);
                for (row, d_row) in out.chunks_exact(2 * l).zip(d.chunks_exact_mut(2 * l)) {
                    let (m, r) = (row[k], row[l + k]);
                    let sp = softplus(r);
                    let v = sp.max(MIN_VAR);
                    let p = 1.0 / v;
                    d_row[k] = g_s * p;
                    if sp > MIN_VAR {
                        let g_v = -(g_p + g_s * m) * p * p;
                        d_row[l + k] = g_v * sigmoid(r);
                    }
                }
            }
        }
        let layers = self.mlp.dense_layers();
        let (layer_grads, _) = chain_backward(
            &layers,
            (&post.context, &post.outputs),
            &d_out,
            rows,
            Wanted::PARAMS,
        );
        layer_grads.into_iter().flat_map(|(w, b)| [w, b]).collect()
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
        let outputs = chain_forward(&self.mlp.dense_layers(), rows, n, false);
        posterior_of_outputs(
            outputs.last().map_or(&[][..], Vec::as_slice),
            self.latent_dim,
        )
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

/// The product of the factors in the encoder network's outputs `[rows, 2 L]` (each row the
/// means, then the raw variances).
fn posterior_of_outputs(out: &[f32], l: usize) -> Belief {
    let rows = out.len() / (2 * l);
    let mut mus = Vec::with_capacity(rows * l);
    let mut vars = Vec::with_capacity(rows * l);
    for r in out.chunks_exact(2 * l) {
        mus.extend_from_slice(&r[..l]);
        vars.extend(r[l..].iter().map(|&x| softplus(x)));
    }
    product_of_gaussians(&mus, &vars, l)
}

/// PyTorch's softplus (threshold 20).
fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// The softplus's derivative (1 above its threshold, as PyTorch's backward).
fn sigmoid(x: f32) -> f32 {
    if x > 20.0 {
        1.0
    } else {
        1.0 / (1.0 + (-x).exp())
    }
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

    /// The plain-buffer posterior, its sample, its KL and the encoder's gradients of the
    /// step's surrogate `sum(z * d_z) + w KL` against burn's autodiff of the graph form, for
    /// several shapes; one case has a factor whose variance sits at the clamp (no gradient).
    #[test]
    fn rows_posterior_and_backward_match_burns_autodiff() {
        let dev = train_device();
        let close = |a: f32, b: f32| (a - b).abs() <= 2e-4 * (1.0 + a.abs().max(b.abs()));
        for (seed, input, hidden, latent, tasks, per_task, clamp) in [
            (0u64, 6, vec![16, 16], 3, 2, 5, false),
            (1, 4, vec![8], 2, 3, 1, false),
            (2, 9, vec![32, 32, 32], 5, 4, 17, false),
            (3, 5, vec![12, 12], 2, 2, 3, true),
        ] {
            let mut rng = seeded(seed, 0);
            let mut enc = ContextEncoder::new(input, &hidden, latent, &mut rng, &dev);
            // Spread the factors: the rlkit init puts every output near 0 (all variances 0.69).
            let n = enc.params().len();
            let mut params = enc.params_mut();
            let (w, b) = params[n - 2..].split_at_mut(1);
            w[0].data_mut().iter_mut().for_each(|v| *v *= 300.0);
            let bias = normals(&mut rng, 2 * latent);
            b[0].set_data(if clamp {
                // Variance unit 0 at softplus(-40): clamped at MIN_VAR in every row.
                (0..2 * latent)
                    .map(|i| if i == latent { -40.0 } else { bias[i] })
                    .collect()
            } else {
                bias
            });
            drop(params);
            let rows: Vec<f32> = normals(&mut rng, tasks * per_task * input);
            let d_z = normals(&mut rng, tasks * latent);
            let kl_weight = 0.1;

            let post = enc.posterior(ContextEncoder::context_tensor(
                rows.clone(),
                tasks,
                per_task,
                input,
                &dev,
            ));
            let z = post.rsample(&mut seeded(seed, 1));
            let kl = post.kl_to_prior();
            let loss = (z.clone() * tensor2(d_z.clone(), tasks, latent, &dev)).sum()
                + kl.clone().mul_scalar(kl_weight);
            let grads = loss.backward();

            let own = enc.posterior_rows(rows, tasks, per_task);
            let (own_z, eps) = own.rsample(&mut seeded(seed, 1));
            let pairs = [
                ("mu", own.mu.clone(), to_vec(post.mu.clone())),
                ("var", own.var.clone(), to_vec(post.var.clone())),
                ("z", own_z, to_vec(z)),
                ("kl", vec![own.kl_to_prior()], to_vec(kl)),
            ];
            for (what, a, b) in pairs {
                assert_eq!(a.len(), b.len());
                for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                    assert!(close(*x, *y), "seed {seed} {what}[{i}]: {x} vs {y}");
                }
            }
            let d_post = own.surrogate_grads(&eps, &d_z, kl_weight);
            let own_grads = enc.backward_rows(&own, &d_post);
            assert_eq!(own_grads.len(), enc.params().len());
            for (p, g) in enc.params().iter().zip(&own_grads) {
                let want = p.grad(&grads).expect("parameter gradient");
                assert_eq!(want.len(), g.len(), "{}", p.name());
                let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                for (i, (a, b)) in g.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).abs() <= 2e-4 * (1.0 + scale),
                        "seed {seed} {} [{i}]: {a} vs {b}",
                        p.name()
                    );
                }
            }
            if clamp {
                // The clamped unit's raw output gets no gradient: its last-layer bias none.
                let b_last = &own_grads[own_grads.len() - 1];
                assert_eq!(b_last[latent], 0.0);
                assert!(b_last.iter().any(|&v| v != 0.0));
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
