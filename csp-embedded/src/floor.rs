//! The cost floor: a hand-written Rust function of the bank's first policy,
//! `tanh(c1*theta + c2*theta_dot + b)` mapped onto `[-1, 1]`, with the coefficients as
//! compile-time constants. It computes exactly what the compiled policy computes (the same
//! additions in the same order, the same `libm::tanhf`; the unit box map is the identity), so its
//! action is bit-identical; the on-target tests check that.
//!
//! Only the hand-made policies of the hand-made bank (`banks/handmade.bin`) have such coefficients ([`HAS_COEFS`]); for
//! another bank the constants are 0 and the floor test skips.

use crate::golden::GOLDEN;

const COEFS: Option<[u32; 3]> = match GOLDEN.policies.first() {
    Some(p) => p.coefs,
    None => None,
};
/// Whether the first golden policy has coefficients (the floor means something).
pub const HAS_COEFS: bool = COEFS.is_some();
const BITS: [u32; 3] = match COEFS {
    Some(c) => c,
    None => [0; 3],
};
/// Coefficient of theta.
pub const C1: f32 = f32::from_bits(BITS[0]);
/// Coefficient of theta_dot.
pub const C2: f32 = f32::from_bits(BITS[1]);
/// Bias.
pub const B: f32 = f32::from_bits(BITS[2]);

/// The first policy's pre-squash sum `c1*theta + c2*theta_dot + b`, written by hand.
#[inline(never)]
pub fn cartpole_sum(obs: &[f32; 4]) -> f32 {
    ((0.0 + C1 * obs[2]) + C2 * obs[3]) + B
}

/// The first policy's action for `obs = [x, x_dot, theta, theta_dot]`, written by hand.
#[inline(never)]
pub fn cartpole_action(obs: &[f32; 4]) -> f32 {
    // The dense network's unit sums from 0 in input order and adds its bias last; csp-core maps
    // the unit box [-1, 1] as the identity, so the action is the squashed sum itself.
    libm::tanhf(((0.0 + C1 * obs[2]) + C2 * obs[3]) + B)
}
