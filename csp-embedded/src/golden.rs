//! Golden vectors of the embedded bank, computed by csp-core on the host (x86) by
//! `cargo run -p csp-tools --bin make-firmware-bank` (the committed hand-made banks) or
//! `make-firmware-bank --golden-for BANK.bin` (any CartPole bank, for example an exported one),
//! and included at build time (`CSP_GOLDEN`, default: the bank's path with `.golden.rs`). Every
//! float is stored as its raw bits; every documented error is stored as the error the device must
//! give, so a bank whose formula overflows on an extreme observation has golden vectors too.

use csp_core::EvalError;

/// What the device must compute for one golden observation: a value bit for bit, or an error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Expect {
    /// This `f32`, bit for bit (`f32::to_bits`).
    Bits(u32),
    /// A NaN, any NaN: NaN bits are not portable (x86 and Arm make different default NaNs). Only
    /// a pre-squash expression can be NaN; `act` turns it into [`Expect::NonFiniteAction`].
    Nan,
    /// `EvalError::NonFiniteObservation { index }`: a NaN or infinite observation value.
    NonFiniteObservation(u16),
    /// `EvalError::NonFiniteAction { dim }`: the formula overflowed into NaN.
    NonFiniteAction(u16),
}

impl Expect {
    /// What a computation gave, in the golden vectors' terms (`None` for an error that golden
    /// vectors never hold, such as a wrong observation length).
    pub fn of(result: Result<f32, EvalError>) -> Option<Expect> {
        match result {
            Ok(v) if v.is_nan() => Some(Expect::Nan),
            Ok(v) => Some(Expect::Bits(v.to_bits())),
            Err(EvalError::NonFiniteObservation { index }) => {
                Some(Expect::NonFiniteObservation(index))
            }
            Err(EvalError::NonFiniteAction { dim }) => Some(Expect::NonFiniteAction(dim)),
            Err(_) => None,
        }
    }

    /// Whether `result` is what this entry expects.
    pub fn matches(self, result: Result<f32, EvalError>) -> bool {
        Expect::of(result) == Some(self)
    }

    /// The expected value's bits, if a value (not NaN, not an error) is expected.
    pub fn bits(self) -> Option<u32> {
        match self {
            Expect::Bits(b) => Some(b),
            _ => None,
        }
    }

    /// A number for failure reports: the bits of a value, else `0xE000_0000` plus a code
    /// (1 NaN, 2 non-finite observation, 3 non-finite action) in the high half and the index.
    pub fn code(self) -> u64 {
        match self {
            Expect::Bits(b) => u64::from(b),
            Expect::Nan => 0xE001_0000,
            Expect::NonFiniteObservation(i) => 0xE002_0000 | u64::from(i),
            Expect::NonFiniteAction(d) => 0xE003_0000 | u64::from(d),
        }
    }
}

// The golden file names the variants bare; which of them a bank's file uses depends on the bank.
#[allow(unused_imports)]
use Expect::{Bits, Nan, NonFiniteAction, NonFiniteObservation};

/// The golden vectors of one bank.
pub struct Golden {
    /// CRC-32 of the bank's payload (blob bytes 12..16): which bank these vectors belong to.
    pub bank_crc: u32,
    /// Steps of each closed-loop episode at most (the episode ends earlier at a terminal state).
    pub steps: usize,
    /// Whether every policy must keep the pole up for all `steps` steps, from its golden start
    /// and from the application's start (`app::START`). True for the hand-made bank
    /// (`banks/handmade.bin`); false for a trained bank, whose policies may let the pole fall:
    /// the device must then fall at the same step as the host, bit for bit on the way.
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
    /// policies of the hand-made bank (`None` otherwise; the floor test then skips).
    pub coefs: Option<[u32; 3]>,
    /// The network the policy was compiled from: only for the hand-made banks' policies (`None`
    /// for an exported bank; the dense test then skips).
    pub dense: Option<DenseGolden>,
    /// Observations (`f32` bits), ordinary and extreme ones (huge, NaN, infinite).
    pub observations: &'static [[u32; 4]],
    /// `expressions` (the pre-squash value) of each observation: its bits, NaN, or the error.
    pub expressions: &'static [Expect],
    /// `act` (the deployed action) of each observation: its bits or the error.
    pub actions: &'static [Expect],
    /// The closed-loop episode from the golden start; `None` when the context values are not a
    /// CartPole plant `(force_mag > 0, length > 0)`, so there is nothing to run.
    pub episode: Option<EpisodeGolden>,
}

/// One closed-loop CartPole episode as the host ran it.
pub struct EpisodeGolden {
    /// Steps before the first terminal state or evaluation error (`steps` when the pole stayed
    /// up and every step acted).
    pub balanced: usize,
    /// Action of each step that acted (`f32` bits): `steps` of them when the pole stayed up,
    /// `balanced + 1` when the pole fell (the last one is the step that reached the terminal
    /// state), `balanced` when the policy gave an error.
    pub actions: &'static [u32],
    /// The initial state, then the state after each step that acted (`f64` bits): one more than
    /// the actions.
    pub states: &'static [[u64; 4]],
    /// The error `act` gave at step `actions.len()`, which ended the episode; `None` when every
    /// step acted.
    pub error: Option<Expect>,
}

/// The golden vectors of the embedded bank (no policies when the bank came without them).
pub static GOLDEN: Golden = include!(concat!(env!("OUT_DIR"), "/golden.rs"));

/// Whether the golden vectors require every policy to keep the pole up for the whole episode
/// (`must_balance: true`: the hand-made bank, `banks/handmade.bin`).
pub const MUST_BALANCE: bool = GOLDEN.must_balance;
