//! Golden vectors of the embedded bank, computed by csp-core on the host (x86) by
//! `cargo run -p csp-tests --bin make-firmware-bank` and included at build time (`CSP_GOLDEN`,
//! default `banks/default.golden.rs`). Every float is stored as its raw bits.

/// The golden vectors of one bank.
pub struct Golden {
    /// CRC-32 of the bank's payload (blob bytes 12..16): which bank these vectors belong to.
    pub bank_crc: u32,
    /// Steps of each closed-loop trajectory.
    pub steps: usize,
    /// One entry per policy, in bank order.
    pub policies: &'static [PolicyGolden],
}

/// The golden vectors of one policy.
pub struct PolicyGolden {
    /// Context id.
    pub context_id: u32,
    /// Context values `(force_mag, length)` as `f32` bits.
    pub context_values: &'static [u32],
    /// `(c1, c2, b)` of `tanh(c1*theta + c2*theta_dot + b)` as `f32` bits.
    pub coefs: [u32; 3],
    /// The network the policy was compiled from: every active weight as (flat index, `f32` bits).
    /// The mask is exactly these indices; all other weights are 0.
    pub weights: &'static [(u16, u32)],
    /// Its non-zero biases as (flat index, `f32` bits).
    pub biases: &'static [(u16, u32)],
    /// Observations (`f32` bits).
    pub observations: &'static [[u32; 4]],
    /// Pre-squash expression of each observation (`f32` bits).
    pub expressions: &'static [u32],
    /// Deployed action of each observation (`f32` bits).
    pub actions: &'static [u32],
    /// Action of each closed-loop step (`f32` bits).
    pub trajectory_actions: &'static [u32],
    /// The initial state, then the state after each step (`f64` bits).
    pub trajectory_states: &'static [[u64; 4]],
}

/// The golden vectors of the embedded bank (no policies when the bank came without them).
pub static GOLDEN: Golden = include!(concat!(env!("OUT_DIR"), "/golden.rs"));
