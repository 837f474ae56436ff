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
