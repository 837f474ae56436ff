//! CartPole of the `cartpole-fl-ood` task family: Gymnasium CartPole-v1 physics with a continuous
//! force `force_mag * a`, `a` in `[-1, 1]`.
//!
//! The state is kept in `f64` and stepped with `libm`, as Gymnasium steps it in Python floats; the
//! observation is the state rounded to `f32`, as Gymnasium returns it.

/// Physical parameters of one CartPole task.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CartPoleParams {
    /// Force applied for an action of 1 (Gymnasium default 10 N).
    pub force_mag: f64,
    /// Pole half-length (Gymnasium's `length`, default 0.5 m).
    pub length: f64,
    /// Cart mass (1.0 kg).
    pub masscart: f64,
    /// Pole mass (0.1 kg).
    pub masspole: f64,
    /// Gravity (9.8 m/s^2).
    pub gravity: f64,
    /// Euler time step (0.02 s).
    pub tau: f64,
}

impl CartPoleParams {
    /// Gymnasium CartPole-v1 defaults.
    pub const DEFAULT: Self = Self {
        force_mag: 10.0,
        length: 0.5,
        masscart: 1.0,
        masspole: 0.1,
        gravity: 9.8,
        tau: 0.02,
    };

    /// The default physics with the two task parameters of `cartpole-fl-ood` set.
    pub const fn with_task(force_mag: f64, length: f64) -> Self {
        Self {
            force_mag,
            length,
            ..Self::DEFAULT
        }
    }

    /// Total mass, recomputed from the masses (Gymnasium computes it once in `__init__`).
    pub fn total_mass(&self) -> f64 {
        self.masspole + self.masscart
    }

    /// Pole mass times half-length, recomputed from the task's length.
    pub fn polemass_length(&self) -> f64 {
        self.masspole * self.length
    }
}

impl Default for CartPoleParams {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Cart position limit beyond which an episode terminates (m).
pub const X_THRESHOLD: f64 = 2.4;
/// Pole angle limit beyond which an episode terminates: 12 degrees, in radians, as Gymnasium
/// computes it.
pub const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * core::f64::consts::PI / 360.0;

/// The physical state `[x, x_dot, theta, theta_dot]`.
pub type CartPoleState = [f64; 4];

/// Advances `state` by one Euler step under force `force_mag * action`.
///
/// `action` is the environment-side action in `[-1, 1]` (already mapped from the policy's box);
/// it is not clipped here. Returns the new state.
pub fn step(params: &CartPoleParams, state: &CartPoleState, action: f64) -> CartPoleState {
    let [x, x_dot, theta, theta_dot] = *state;
    let force = params.force_mag * action;
    let costheta = libm::cos(theta);
    let sintheta = libm::sin(theta);
    let total_mass = params.total_mass();
    let polemass_length = params.polemass_length();
    let temp = (force + polemass_length * (theta_dot * theta_dot) * sintheta) / total_mass;
    let thetaacc = (params.gravity * sintheta - costheta * temp)
        / (params.length * (4.0 / 3.0 - params.masspole * (costheta * costheta) / total_mass));
    let xacc = temp - polemass_length * thetaacc * costheta / total_mass;
    [
        x + params.tau * x_dot,
        x_dot + params.tau * xacc,
        theta + params.tau * theta_dot,
        theta_dot + params.tau * thetaacc,
    ]
}

/// Whether `state` lies outside the cart or pole limits (Gymnasium's `terminated`).
// Not `!range.contains()`: that would count a NaN state as terminal, which Gymnasium does not.
#[allow(clippy::manual_range_contains)]
pub fn is_terminal(state: &CartPoleState) -> bool {
    let [x, _, theta, _] = *state;
    // Written as Gymnasium writes it, so a NaN state does not count as terminal there either.
    x < -X_THRESHOLD
        || x > X_THRESHOLD
        || theta < -THETA_THRESHOLD_RADIANS
        || theta > THETA_THRESHOLD_RADIANS
}

/// The observation Gymnasium returns for `state`: the state as `f32`.
pub fn observe(state: &CartPoleState) -> [f32; 4] {
    [
        state[0] as f32,
        state[1] as f32,
        state[2] as f32,
        state[3] as f32,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upright_at_rest_stays_at_rest() {
        let s = step(&CartPoleParams::DEFAULT, &[0.0; 4], 0.0);
        assert_eq!(s, [0.0; 4]);
    }

    #[test]
    fn hand_computed_step() {
        // theta = 0, theta_dot = 0, push with +10 N: temp = 10 / 1.1, thetaacc = -temp / (0.5 *
        // (4/3 - 0.1 / 1.1)), xacc = temp - 0.05 * thetaacc / 1.1.
        let p = CartPoleParams::DEFAULT;
        let s = step(&p, &[0.0; 4], 1.0);
        let temp = 10.0 / 1.1;
        let thetaacc = -temp / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
        let xacc = temp - 0.05 * thetaacc / 1.1;
        assert_eq!(s, [0.0, 0.02 * xacc, 0.0, 0.02 * thetaacc]);
    }

    #[test]
    fn limits() {
        assert!(!is_terminal(&[2.4, 0.0, 0.0, 0.0]));
        assert!(is_terminal(&[2.400001, 0.0, 0.0, 0.0]));
        assert!(is_terminal(&[0.0, 0.0, -0.21, 0.0]));
        assert!(!is_terminal(&[0.0, 0.0, 0.2, 0.0]));
    }
}
