//! An LQR controller for `cartpole-fl-ood` that knows each task's true physics: the oracle
//! baseline the learned policies are compared with.
//!
//! The CartPole dynamics of `csp_core::plants::cartpole` are linearised about the upright rest
//! state, discretised with the same Euler step the env takes (`A_d = I + tau A`, `B_d = tau B`,
//! which is the exact Jacobian of one env step), and the discrete algebraic Riccati equation is
//! solved by fixed-point iteration. The design works on the env's normalised action `a` (force
//! `force_mag * a`, `a` in `[-1, 1]`), so a weak actuator is penalised per newton more than a
//! strong one; the gain is reported in newtons per state unit, and the policy applies
//! `a = clip(-K s / force_mag, -1, 1)`.

use csp_core::plants::cartpole::CartPoleParams;

/// State weights of the design, for `[x, x_dot, theta, theta_dot]`.
pub const Q_DIAG: [f64; 4] = [1.0, 1.0, 10.0, 1.0];
/// Weight of the normalised action `a` in the design.
pub const R_ACTION: f64 = 1.0;

/// A 4 x 4 matrix, row major.
pub type M4 = [[f64; 4]; 4];

/// The Euler-discretised linearisation `(A_d, B_d)` of one env step about upright rest, with the
/// input in newtons.
pub fn cartpole_linearisation(p: &CartPoleParams) -> (M4, [f64; 4]) {
    let m = p.masspole;
    let total = p.total_mass();
    let ml = p.polemass_length();
    // Denominator of the pole's angular acceleration at theta = 0.
    let d = p.length * (4.0 / 3.0 - m / total);
    // thetaacc = (g theta - F / M) / d, xacc = F / M - ml thetaacc / M.
    let th_theta = p.gravity / d;
    let th_force = -1.0 / (total * d);
    let x_theta = -ml * th_theta / total;
    let x_force = 1.0 / total - ml * th_force / total;
    let t = p.tau;
    let a = [
        [1.0, t, 0.0, 0.0],
        [0.0, 1.0, t * x_theta, 0.0],
        [0.0, 0.0, 1.0, t],
        [0.0, 0.0, t * th_theta, 1.0],
    ];
    let b = [0.0, t * x_force, 0.0, t * th_force];
    (a, b)
}

/// Solves the discrete Riccati equation for a single input by iteration and returns the gain `k`
/// with `u = -k s` (in the units of `b`'s input).
///
/// # Panics
/// If the iteration does not converge (the pair is not stabilisable), which cannot happen for a
/// CartPole with positive masses and length.
pub fn dlqr_single_input(a: &M4, b: &[f64; 4], q_diag: &[f64; 4], r: f64) -> [f64; 4] {
    let mut p: M4 = [[0.0; 4]; 4];
    for (i, row) in p.iter_mut().enumerate() {
        row[i] = q_diag[i];
    }
    for _ in 0..200_000 {
        let k = gain(a, b, &p, r);
        // P' = Q + A^T P (A - B K): the Riccati update written with the current gain.
        let closed: M4 = core::array::from_fn(|i| core::array::from_fn(|j| a[i][j] - b[i] * k[j]));
        let apc = mat_mul(&transpose(a), &mat_mul(&p, &closed));
        // Q added on the diagonal, and P kept exactly symmetric.
        let next: M4 = core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                0.5 * (apc[i][j] + apc[j][i]) + if i == j { q_diag[i] } else { 0.0 }
            })
        });
        let diff = (0..16)
            .map(|n| (next[n / 4][n % 4] - p[n / 4][n % 4]).abs())
            .fold(0.0, f64::max);
        let scale = (0..16)
            .map(|n| next[n / 4][n % 4].abs())
            .fold(1.0, f64::max);
        p = next;
        if diff <= 1e-13 * scale {
            return gain(a, b, &p, r);
        }
    }
    panic!("discrete Riccati iteration did not converge");
}

/// `K = (r + b^T P b)^-1 b^T P A`.
fn gain(a: &M4, b: &[f64; 4], p: &M4, r: f64) -> [f64; 4] {
    let pb: [f64; 4] = core::array::from_fn(|i| (0..4).map(|j| p[i][j] * b[j]).sum());
    let denom = r + (0..4).map(|i| b[i] * pb[i]).sum::<f64>();
    core::array::from_fn(|j| (0..4).map(|i| pb[i] * a[i][j]).sum::<f64>() / denom)
}

fn transpose(x: &M4) -> M4 {
    core::array::from_fn(|i| core::array::from_fn(|j| x[j][i]))
}

fn mat_mul(x: &M4, y: &M4) -> M4 {
    core::array::from_fn(|i| core::array::from_fn(|j| (0..4).map(|l| x[i][l] * y[l][j]).sum()))
}

/// The LQR gain for task `params`, in newtons per state unit: the force is `-K s`.
pub fn cartpole_lqr_gain(params: &CartPoleParams) -> [f64; 4] {
    let (a, b) = cartpole_linearisation(params);
    // Design on the normalised action: its input column is force_mag times the force column.
    let b_action = b.map(|v| v * params.force_mag);
    let k_action = dlqr_single_input(&a, &b_action, &Q_DIAG, R_ACTION);
    k_action.map(|v| v * params.force_mag)
}

/// The LQR policy of one task: `a = clip(-K s / force_mag, -1, 1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LqrPolicy {
    /// Gain in newtons per state unit.
    pub gain: [f64; 4],
    /// The task's force for an action of 1.
    pub force_mag: f64,
}

impl LqrPolicy {
    /// Designs the controller for task `params`.
    pub fn new(params: &CartPoleParams) -> Self {
        Self {
            gain: cartpole_lqr_gain(params),
            force_mag: params.force_mag,
        }
    }

    /// The action for observation `[x, x_dot, theta, theta_dot]`.
    ///
    /// # Panics
    /// If `obs` does not have 4 values.
    pub fn act(&self, obs: &[f32]) -> Vec<f32> {
        assert_eq!(obs.len(), 4, "cartpole observations have 4 values");
        let u: f64 = self
            .gain
            .iter()
            .zip(obs)
            .map(|(k, &s)| -k * f64::from(s))
            .sum();
        vec![(u / self.force_mag).clamp(-1.0, 1.0) as f32]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::{MetaEnv, cartpole};
    use csp_core::plants::cartpole::step;

    #[test]
    fn linearisation_is_the_jacobian_of_one_step() {
        for p in [CartPoleParams::DEFAULT, CartPoleParams::with_task(3.0, 0.9)] {
            let (a, b) = cartpole_linearisation(&p);
            let h = 1e-6;
            for j in 0..4 {
                let mut sp = [0.0; 4];
                let mut sm = [0.0; 4];
                sp[j] = h;
                sm[j] = -h;
                let (fp, fm) = (step(&p, &sp, 0.0), step(&p, &sm, 0.0));
                for i in 0..4 {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    assert!(
                        (fd - a[i][j]).abs() < 1e-7,
                        "A[{i}][{j}] {fd} vs {}",
                        a[i][j]
                    );
                }
            }
            // The env's input is the action: force = force_mag * a.
            let (fp, fm) = (step(&p, &[0.0; 4], h), step(&p, &[0.0; 4], -h));
            for i in 0..4 {
                let fd = (fp[i] - fm[i]) / (2.0 * h) / p.force_mag;
                assert!((fd - b[i]).abs() < 1e-7, "B[{i}] {fd} vs {}", b[i]);
            }
        }
    }

    #[test]
    fn riccati_solution_is_a_fixed_point_and_stabilises() {
        let p = CartPoleParams::DEFAULT;
        let (a, b) = cartpole_linearisation(&p);
        let k = cartpole_lqr_gain(&p);
        // Closed loop A - B K (B in newtons): spectral radius < 1, checked by powering.
        let mut cl = a;
        for (i, row) in cl.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v -= b[i] * k[j];
            }
        }
        let mut s = [1.0, 1.0, 1.0, 1.0];
        for _ in 0..2000 {
            s = core::array::from_fn(|i| (0..4).map(|j| cl[i][j] * s[j]).sum());
        }
        assert!(s.iter().all(|v| v.abs() < 1e-6), "{s:?}");
        // Signs: push towards the side the pole leans to.
        assert!(k[2] < 0.0 && k[3] < 0.0, "{k:?}");
    }

    /// Runs one 200-step episode under the LQR policy of the env's current task.
    fn episode(env: &mut cartpole::CartPoleFlOod, seed: u64) -> f64 {
        let policy = LqrPolicy::new(env.params());
        let mut obs = env.reset(seed);
        let mut ret = 0.0;
        loop {
            let s = env.step(&policy.act(&obs)).unwrap();
            ret += s.reward;
            obs = s.obs;
            if s.terminated || s.truncated {
                return ret;
            }
        }
    }

    #[test]
    fn balances_the_default_pole() {
        let mut env = cartpole::CartPoleFlOod::new(0);
        let task = cartpole::SPEC
            .task_from_json(&serde_json::json!({}))
            .unwrap();
        env.set_task_params(&task).unwrap();
        for seed in 0..10 {
            assert_eq!(episode(&mut env, seed), 200.0, "reset seed {seed}");
        }
    }

    #[test]
    fn balances_the_corners_of_the_test_box() {
        let mut env = cartpole::CartPoleFlOod::new(0);
        for force_mag in [1.0, 20.0] {
            for length in [0.05, 1.0] {
                let json = serde_json::json!({"force_mag": force_mag, "length": length});
                env.set_task_params(&cartpole::SPEC.task_from_json(&json).unwrap())
                    .unwrap();
                for seed in 0..10 {
                    assert_eq!(episode(&mut env, seed), 200.0, "{json} reset seed {seed}");
                }
            }
        }
    }

    #[test]
    fn balances_most_tasks() {
        let mut env = cartpole::CartPoleFlOod::new(0);
        let n = env.tasks().len();
        let mut returns = Vec::new();
        for i in 0..n {
            env.set_task(i).unwrap();
            returns.push(episode(&mut env, 100 + i as u64));
        }
        let (train, test) = returns.split_at(cartpole::NUM_TRAIN_TASKS);
        for (t, r) in env.tasks()[cartpole::NUM_TRAIN_TASKS..].iter().zip(test) {
            println!("{t}: LQR return {r}");
        }
        assert!(train.iter().all(|&r| r == 200.0), "train returns {train:?}");
        let full = test.iter().filter(|&&r| r == 200.0).count();
        assert!(full >= 8, "test returns {test:?}");
    }
}
