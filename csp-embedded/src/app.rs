//! The application: context-switched CartPole control with the bank's policies, on the plant
//! dynamics of csp-core (`csp_core::plants::cartpole`, the very code the host trains and checks
//! with).
//!
//! Each step observes the `f64` state as `f32`, selects nothing new (the policy of the current
//! context stays selected), acts (`map(tanh(expr))` in `[-1, 1]`), and steps the plant under
//! `force_mag * action`. The host generator (`make-firmware-bank`) runs the same loop.

use csp_core::EvalError;
use csp_core::bank::PolicyRef;
use csp_core::plants::cartpole::{CartPoleParams, CartPoleState, is_terminal, observe, step};

/// Steps of one episode (the `cartpole-fl-ood` horizon).
pub const STEPS: usize = 200;

/// Where the application's episodes start: the pole 0.03 rad off upright, at rest.
pub const START: CartPoleState = [0.0, 0.0, 0.03, 0.0];

/// The plant of a context: context values `(force_mag, length)` widened to `f64`, the rest of
/// Gymnasium CartPole-v1's physics. `None` when the context does not carry two positive values.
pub fn plant(values: &[f32]) -> Option<CartPoleParams> {
    match values {
        [force, length, ..] if *force > 0.0 && *length > 0.0 => Some(CartPoleParams::with_task(
            f64::from(*force),
            f64::from(*length),
        )),
        _ => None,
    }
}

/// Whether a bank's policies fit CartPole: 4 observations, 1 action.
pub fn is_cartpole<const P: usize, const N: usize>(bank: &csp_core::PolicyBank<P, N>) -> bool {
    bank.n_obs() == 4 && bank.n_actions() == 1
}

/// Runs `policy` in `params` from `s0` for up to `steps` steps, calling `visit(step, action,
/// state_after)` after each step. Returns the steps before the first terminal state (`steps`
/// when the pole stayed up); the step that reaches a terminal state is still visited.
pub fn run_episode<const P: usize, const N: usize>(
    policy: &PolicyRef<'_, P, N>,
    params: &CartPoleParams,
    s0: CartPoleState,
    steps: usize,
    mut visit: impl FnMut(usize, f32, &CartPoleState),
) -> Result<usize, EvalError> {
    let mut s = s0;
    let mut action = [0.0f32];
    for t in 0..steps {
        policy.act(&observe(&s), &mut action)?;
        s = step(params, &s, f64::from(action[0]));
        visit(t, action[0], &s);
        if is_terminal(&s) {
            return Ok(t);
        }
    }
    Ok(steps)
}
