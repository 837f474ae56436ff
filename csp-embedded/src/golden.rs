//! Golden vectors of the embedded bank, computed by csp-core on the host (x86) by
//! `cargo run -p csp-tests --bin make-firmware-bank` (the hand-made bank) or
//! `make-firmware-bank --golden-for BANK.bin` (any CartPole bank, for example an exported one),
//! and included at build time (`CSP_GOLDEN`, default: the bank's path with `.golden.rs`). Every
//! float is stored as its raw bits.

/// The golden vectors of one bank.
pub struct Golden {
    /// CRC-32 of the bank's payload (blob bytes 12..16): which bank these vectors belong to.
    pub bank_crc: u32,
    /// Steps of each closed-loop episode at most (the episode ends earlier at a terminal state).
    pub steps: usize,
    /// Whether every policy must keep the pole up for all `steps` steps, from its golden start
    /// and from the application's start (`app::START`). True for the hand-made bank (`banks/handmade.bin`); false
    /// for a trained bank, whose policies may let the pole fall: the device must then fall at the
    /// same step as the host, bit for bit on the way.
    pub must_balance: bool,
    /// One entry per policy, in bank order.
    pub policies: &'static [PolicyGolden],
}

/// The dense network a hand-made policy was compiled from (the flat arch-0 layout for n = 4).
pub struct DenseGolden {
    /// Every active weight as (flat index, `f32` bits). The mask is exactly these indices; all
    /// other weights are 0.
    pub weights: &'static [(u16, u32)],
    /// Its non-zero biases as (flat index, `f32` bits).
    pub biases: &'static [(u16, u32)],
}

/// The golden vectors of one policy.
pub struct PolicyGolden {
    /// Context id.
    pub context_id: u32,
    /// Context values `(force_mag, length, ...)` as `f32` bits.
    pub context_values: &'static [u32],
    /// `(c1, c2, b)` of `tanh(c1*theta + c2*theta_dot + b)` as `f32` bits: only for the hand-made
    /// policies of the hand-made bank (`None` for an exported bank; the floor test then skips).
    pub coefs: Option<[u32; 3]>,
    /// The network the policy was compiled from: only for the hand-made policies (`None` for an
    /// exported bank; the dense test then skips).
    pub dense: Option<DenseGolden>,
    /// Observations (`f32` bits).
    pub observations: &'static [[u32; 4]],
    /// Pre-squash expression of each observation (`f32` bits).
    pub expressions: &'static [u32],
    /// Deployed action of each observation (`f32` bits).
    pub actions: &'static [u32],
    /// Steps of the golden episode before its first terminal state (`steps` when the pole
    /// stayed up).
    pub balanced: usize,
    /// Action of each closed-loop step (`f32` bits): `steps` of them when the pole stayed up,
    /// else `balanced + 1` (the last one is the step that reached the terminal state).
    pub trajectory_actions: &'static [u32],
    /// The initial state, then the state after each step (`f64` bits): one more than the
    /// actions.
    pub trajectory_states: &'static [[u64; 4]],
}

/// The golden vectors of the embedded bank (no policies when the bank came without them).
pub static GOLDEN: Golden = include!(concat!(env!("OUT_DIR"), "/golden.rs"));
