//! The tanh-squashed diagonal Gaussian that every learned policy samples from (rlkit's
//! `TanhNormal`): its rollout sample and its log-density, on tensors and on plain slices.

use crate::nn::Tensor;
use crate::nn::rng::Rng;

/// Lower clamp of a policy's log standard deviation (rlkit's).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of a policy's log standard deviation (rlkit's).
pub const LOG_STD_MAX: f32 = 2.0;

/// A rollout action of a tanh-Gaussian policy: `tanh(mean + exp(clamp(log_std)) * eps)` per
/// dimension, with `eps` standard normal from `rng` (one draw per dimension, in order).
pub fn sample_tanh_gaussian(mean: &[f32], log_std: &[f32], rng: &mut Rng) -> Vec<f32> {
    let eps = crate::nn::rng::normals(rng, mean.len());
    mean.iter()
        .zip(log_std)
        .zip(&eps)
        .map(|((m, ls), e)| (m + ls.clamp(LOG_STD_MIN, LOG_STD_MAX).exp() * e).tanh())
        .collect()
}

/// The log-density of a tanh-squashed diagonal Gaussian at pre-tanh `u`, summed over the last
/// axis: `sum[log N(u; mean, std) - log(1 - tanh(u)^2 + 1e-6)]`, shape `[.., .., 1]`.
pub fn tanh_gaussian_log_prob(
    u: Tensor<3>,
    mean: Tensor<3>,
    log_std: Tensor<3>,
    action: Tensor<3>,
) -> Tensor<3> {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    let z = (u - mean) * log_std.clone().neg().exp();
    let log_n = z.powi_scalar(2).mul_scalar(-0.5) - log_std - half_log_2pi;
    let corr = action.powi_scalar(2).neg().add_scalar(1.0 + 1e-6).log();
    (log_n - corr).sum_dim(2)
}

/// `log N(u; mean, std) - log(1 - tanh(u)^2 + 1e-6)` summed, for plain slices (tests, rollouts).
pub fn tanh_gaussian_log_prob_row(u: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    u.iter()
        .zip(mean)
        .zip(log_std)
        .map(|((&u, &m), &ls)| {
            let z = (u - m) / ls.exp();
            let a = u.tanh();
            -0.5 * z * z - ls - half_log_2pi - (1.0 - a * a + 1e-6).ln()
        })
        .sum()
}

/// The tanh-Gaussian sample on plain rows: `tanh(mean + exp(log_std) eps)` per element and the
/// log-density per row of `a_dim` values, in the tensor form's arithmetic. `log_std` covers a
/// whole number of `mean`'s rows and repeats over the rest (mask samples that share one log std).
pub fn tanh_gaussian_rows(
    mean: &[f32],
    log_std: &[f32],
    eps: &[f32],
    a_dim: usize,
) -> (Vec<f32>, Vec<f32>) {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    let block = log_std.len().max(1);
    let mut action = Vec::with_capacity(mean.len());
    let mut log_prob = Vec::with_capacity(mean.len() / a_dim.max(1));
    for (row, (m_row, e_row)) in mean
        .chunks_exact(a_dim)
        .zip(eps.chunks_exact(a_dim))
        .enumerate()
    {
        let ls_row = &log_std[(row * a_dim) % block..][..a_dim];
        let mut lp = 0.0f32;
        for ((&m, &e), &ls) in m_row.iter().zip(e_row).zip(ls_row) {
            let u = m + ls.exp() * e;
            let act = u.tanh();
            let q = (u - m) * (-ls).exp();
            lp += (-0.5 * (q * q) - ls - half_log_2pi) - (1.0 + 1e-6 - act * act).ln();
            action.push(act);
        }
        log_prob.push(lp);
    }
    (action, log_prob)
}

/// The backward of [`tanh_gaussian_rows`] for the loss
/// `sum(action * d_action) + d_log_prob * sum(log_prob)`: the gradients of `mean` and of
/// `log_std` (summed over the rows that share each log std).
pub fn tanh_gaussian_rows_backward(
    (mean, log_std, eps): (&[f32], &[f32], &[f32]),
    action: &[f32],
    d_action: &[f32],
    d_log_prob: f32,
) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(d_action.len(), action.len(), "tanh-Gaussian backward: size");
    let block = log_std.len().max(1);
    let mut d_mean = vec![0.0f32; mean.len()];
    let mut d_log_std = vec![0.0f32; log_std.len()];
    for i in 0..mean.len() {
        let (m, e, act, ls) = (mean[i], eps[i], action[i], log_std[i % block]);
        let std = ls.exp();
        let inv_std = (-ls).exp();
        let q = (m + std * e - m) * inv_std;
        // Through the squash's correction and tanh, then the Gaussian term in u, mean, log std.
        let d_a = d_action[i] + d_log_prob * 2.0 * act / (1.0 + 1e-6 - act * act);
        let d_u = d_a * (1.0 - act * act) - d_log_prob * q * inv_std;
        d_mean[i] = d_u + d_log_prob * q * inv_std;
        d_log_std[i % block] += d_u * std * e + d_log_prob * (q * q - 1.0);
    }
    (d_mean, d_log_std)
}
