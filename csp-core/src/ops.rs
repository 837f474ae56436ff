//! The operator library with the regularised ("safe") forms of the authors' code.
//!
//! Every operator is evaluated in `f32` with `libm`, so the host and a microcontroller compute the
//! same bits. The bounds are `f32` constants, as in the authors' PyTorch code: `b >= 0.01` means
//! `b >= 0.01f32` (0.0099999998), so a denominator of exactly `0.01f32` divides.
//!
//! | op | safe forward | penalty (training only) |
//! |---|---|---|
//! | `mul(a, b)` | `clip(a, ±100) * clip(b, ±100)` | `relu(-100-a) + relu(a-100) + relu(-100-b) + relu(b-100)` |
//! | `div(a, b)` | `a / b` if `b >= 0.01`, else `0` (negative denominators too) | `relu(0.01 - b)` |
//! | `log(x)` | `ln(max(x, 0.001))` | `relu(0.001 - x)` |
//! | `exp(x)` | `exp(clip(x, -10, 4))` | `relu(-10 - x) + relu(x - 4)` |
//! | `sin`, `cos`, `identity`, `tanh`, `relu` | plain | 0 |
//! | `ifelse(c, a, b)` | `sigmoid(c) * a + (1 - sigmoid(c)) * b` | 0 |
//!
//! NaN inputs: `clip` and `max` follow PyTorch's propagation (NaN stays NaN), so a NaN reaching an
//! operator yields NaN; `div` with a NaN denominator yields 0 (the comparison `b >= 0.01` is false).

use serde::{Deserialize, Serialize};

/// Clip bound of each factor of `mul`.
pub const MUL_BOUND: f32 = 100.0;
/// Smallest denominator `div` divides by; below it the output is 0.
pub const DIV_BOUND: f32 = 0.01;
/// Smallest argument `log` takes; below it the argument is raised to this.
pub const LOG_BOUND: f32 = 0.001;
/// Lower clip of the argument of `exp`.
pub const EXP_MIN: f32 = -10.0;
/// Upper clip of the argument of `exp`.
pub const EXP_MAX: f32 = 4.0;

/// One operator of a symbolic layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Op {
    /// Safe product of two clipped factors.
    Mul = 0,
    /// Safe quotient: 0 below the denominator bound.
    Div = 1,
    /// Safe natural logarithm.
    Log = 2,
    /// Safe exponential.
    Exp = 3,
    /// Sine.
    Sin = 4,
    /// Cosine.
    Cos = 5,
    /// Identity (carries a value forward in the plain structure).
    Identity = 6,
    /// Soft conditional `sigmoid(c) * a + (1 - sigmoid(c)) * b`.
    IfElse = 7,
    /// Hyperbolic tangent (the paper's CSP_TANH ablation).
    Tanh = 8,
    /// Rectified linear unit (the paper's CSP_RELU ablation).
    Relu = 9,
}

/// Every operator, in index order.
pub const ALL_OPS: [Op; 10] = [
    Op::Mul,
    Op::Div,
    Op::Log,
    Op::Exp,
    Op::Sin,
    Op::Cos,
    Op::Identity,
    Op::IfElse,
    Op::Tanh,
    Op::Relu,
];

/// PyTorch-style clamp: NaN propagates, bounds apply otherwise.
#[inline]
fn clip(x: f32, lo: f32, hi: f32) -> f32 {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

#[inline]
fn relu(x: f32) -> f32 {
    if x > 0.0 { x } else { 0.0 }
}

/// `max(x, bound)` that keeps NaN, as `torch.clamp(x, min=bound)` does.
#[inline]
fn floor_at(x: f32, bound: f32) -> f32 {
    if x < bound { bound } else { x }
}

/// Logistic sigmoid `1 / (1 + exp(-x))`.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// Safe product.
#[inline]
pub fn safe_mul(a: f32, b: f32) -> f32 {
    clip(a, -MUL_BOUND, MUL_BOUND) * clip(b, -MUL_BOUND, MUL_BOUND)
}

/// Safe quotient: `a / b` where `b >= 0.01`, else 0.
#[inline]
pub fn safe_div(a: f32, b: f32) -> f32 {
    if b >= DIV_BOUND { a / b } else { 0.0 }
}

/// Safe logarithm `ln(max(x, 0.001))`.
#[inline]
pub fn safe_log(x: f32) -> f32 {
    libm::logf(floor_at(x, LOG_BOUND))
}

/// Safe exponential `exp(clip(x, -10, 4))`.
#[inline]
pub fn safe_exp(x: f32) -> f32 {
    libm::expf(clip(x, EXP_MIN, EXP_MAX))
}

/// Soft conditional.
#[inline]
pub fn ifelse(c: f32, a: f32, b: f32) -> f32 {
    let s = sigmoid(c);
    s * a + (1.0 - s) * b
}

impl Op {
    /// Number of linear units the operator consumes.
    pub const fn arity(self) -> usize {
        match self {
            Op::Mul | Op::Div => 2,
            Op::IfElse => 3,
            _ => 1,
        }
    }

    /// Short lower-case name, as the expression printer writes it.
    pub const fn name(self) -> &'static str {
        match self {
            Op::Mul => "mul",
            Op::Div => "div",
            Op::Log => "log",
            Op::Exp => "exp",
            Op::Sin => "sin",
            Op::Cos => "cos",
            Op::Identity => "id",
            Op::IfElse => "ifelse",
            Op::Tanh => "tanh",
            Op::Relu => "relu",
        }
    }

    /// The operator with index `i` (its `repr(u8)` value), if any.
    pub const fn from_index(i: u8) -> Option<Op> {
        if (i as usize) < ALL_OPS.len() {
            Some(ALL_OPS[i as usize])
        } else {
            None
        }
    }

    /// Applies the safe forward to `units` (the first `arity()` values are used).
    ///
    /// # Panics
    /// Never for slices of at least `arity()` values; shorter slices are a caller bug caught by
    /// the architecture description, and give NaN instead of panicking.
    #[inline]
    pub fn apply(self, units: &[f32]) -> f32 {
        let u = |i: usize| units.get(i).copied().unwrap_or(f32::NAN);
        match self {
            Op::Mul => safe_mul(u(0), u(1)),
            Op::Div => safe_div(u(0), u(1)),
            Op::Log => safe_log(u(0)),
            Op::Exp => safe_exp(u(0)),
            Op::Sin => libm::sinf(u(0)),
            Op::Cos => libm::cosf(u(0)),
            Op::Identity => u(0),
            Op::IfElse => ifelse(u(0), u(1), u(2)),
            Op::Tanh => crate::softfloat::tanh(u(0)),
            Op::Relu => relu(u(0)),
        }
    }

    /// The penalty term of one evaluation (before the mean over rows the trainer takes): how far
    /// the inputs lie outside the operator's safe region.
    #[inline]
    pub fn penalty(self, units: &[f32]) -> f32 {
        let u = |i: usize| units.get(i).copied().unwrap_or(f32::NAN);
        match self {
            Op::Mul => {
                let (a, b) = (u(0), u(1));
                (relu(-MUL_BOUND - a) + relu(a - MUL_BOUND))
                    + (relu(-MUL_BOUND - b) + relu(b - MUL_BOUND))
            }
            Op::Div => relu(DIV_BOUND - u(1)),
            Op::Log => relu(LOG_BOUND - u(0)),
            Op::Exp => {
                let x = u(0);
                relu(EXP_MIN - x) + relu(x - EXP_MAX)
            }
            Op::Sin | Op::Cos | Op::Identity | Op::IfElse | Op::Tanh | Op::Relu => 0.0,
        }
    }

    /// The partial derivatives of [`Op::apply`] with respect to its units, the first `arity()`
    /// entries used (the trainer's backward pass). Where the safe forward clips or zeroes its
    /// output, the derivative is zero, as automatic differentiation of the clipped form gives.
    #[inline]
    pub fn apply_grad(self, units: &[f32]) -> [f32; 3] {
        let u = |i: usize| units.get(i).copied().unwrap_or(f32::NAN);
        let inside = |x: f32, lo: f32, hi: f32| if (lo..=hi).contains(&x) { 1.0 } else { 0.0 };
        match self {
            Op::Mul => {
                let (a, b) = (u(0), u(1));
                let m = MUL_BOUND;
                [
                    clip(b, -m, m) * inside(a, -m, m),
                    clip(a, -m, m) * inside(b, -m, m),
                    0.0,
                ]
            }
            Op::Div => {
                let (a, b) = (u(0), u(1));
                if b >= DIV_BOUND {
                    [1.0 / b, -a / (b * b), 0.0]
                } else {
                    [0.0; 3]
                }
            }
            Op::Log => {
                let x = u(0);
                [if x >= LOG_BOUND { 1.0 / x } else { 0.0 }, 0.0, 0.0]
            }
            Op::Exp => {
                let x = u(0);
                let d = if (EXP_MIN..=EXP_MAX).contains(&x) {
                    libm::expf(x)
                } else {
                    0.0
                };
                [d, 0.0, 0.0]
            }
            Op::Sin => [libm::cosf(u(0)), 0.0, 0.0],
            Op::Cos => [-libm::sinf(u(0)), 0.0, 0.0],
            Op::Identity => [1.0, 0.0, 0.0],
            Op::IfElse => {
                let (c, a, b) = (u(0), u(1), u(2));
                let s = sigmoid(c);
                [s * (1.0 - s) * (a - b), s, 1.0 - s]
            }
            Op::Tanh => {
                let t = libm::tanhf(u(0));
                [1.0 - t * t, 0.0, 0.0]
            }
            Op::Relu => [if u(0) > 0.0 { 1.0 } else { 0.0 }, 0.0, 0.0],
        }
    }

    /// The partial derivatives of [`Op::penalty`] with respect to its units (first `arity()`
    /// entries used): +1 or -1 for each input past a bound, pushing it back inside.
    #[inline]
    pub fn penalty_grad(self, units: &[f32]) -> [f32; 3] {
        let u = |i: usize| units.get(i).copied().unwrap_or(f32::NAN);
        let past = |x: f32, lo: f32, hi: f32| {
            if x > hi {
                1.0
            } else if x < lo {
                -1.0
            } else {
                0.0
            }
        };
        match self {
            Op::Mul => {
                let m = MUL_BOUND;
                [past(u(0), -m, m), past(u(1), -m, m), 0.0]
            }
            Op::Div => [0.0, past(u(1), DIV_BOUND, f32::INFINITY), 0.0],
            Op::Log => [past(u(0), LOG_BOUND, f32::INFINITY), 0.0, 0.0],
            Op::Exp => [past(u(0), EXP_MIN, EXP_MAX), 0.0, 0.0],
            Op::Sin | Op::Cos | Op::Identity | Op::IfElse | Op::Tanh | Op::Relu => [0.0; 3],
        }
    }

    /// Everything a training step needs of one evaluation at once: [`Op::apply`],
    /// [`Op::apply_grad`], [`Op::penalty`] and [`Op::penalty_grad`], with each transcendental
    /// computed once (`sin` and `cos` share one `sincosf`, `exp` and `ifelse` one `expf`). The
    /// bits are those of the four separate calls.
    #[inline]
    pub fn eval_train(self, units: &[f32]) -> OpTrain {
        let u = |i: usize| units.get(i).copied().unwrap_or(f32::NAN);
        let (value, grad) = match self {
            Op::Exp => {
                let x = u(0);
                let e = libm::expf(clip(x, EXP_MIN, EXP_MAX));
                // Inside the clip the clipped argument is `x` itself, so `e` is `expf(x)`.
                let d = if (EXP_MIN..=EXP_MAX).contains(&x) {
                    e
                } else {
                    0.0
                };
                (e, [d, 0.0, 0.0])
            }
            Op::Sin => {
                let (s, c) = libm::sincosf(u(0));
                (s, [c, 0.0, 0.0])
            }
            Op::Cos => {
                let (s, c) = libm::sincosf(u(0));
                (c, [-s, 0.0, 0.0])
            }
            Op::IfElse => {
                let (c, a, b) = (u(0), u(1), u(2));
                let s = sigmoid(c);
                (s * a + (1.0 - s) * b, [s * (1.0 - s) * (a - b), s, 1.0 - s])
            }
            Op::Tanh => {
                let t = crate::softfloat::tanh(u(0));
                // The derivative is libm's everywhere; the forward equals it where soft floats
                // are not in use.
                let tl = if crate::softfloat::IN_USE {
                    libm::tanhf(u(0))
                } else {
                    t
                };
                (t, [1.0 - tl * tl, 0.0, 0.0])
            }
            _ => (self.apply(units), self.apply_grad(units)),
        };
        OpTrain {
            value,
            grad,
            penalty: self.penalty(units),
            penalty_grad: self.penalty_grad(units),
        }
    }

    /// Whether the operator is a transcendental call in the cost convention (sin, cos, exp, log,
    /// tanh; `ifelse` counts its sigmoid's `exp`).
    pub const fn transcendental_calls(self) -> u32 {
        match self {
            Op::Log | Op::Exp | Op::Sin | Op::Cos | Op::Tanh | Op::IfElse => 1,
            _ => 0,
        }
    }
}

/// One evaluation of an operator with what its training backward needs ([`Op::eval_train`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpTrain {
    /// The safe forward, [`Op::apply`].
    pub value: f32,
    /// Its partial derivatives, [`Op::apply_grad`].
    pub grad: [f32; 3],
    /// The penalty term, [`Op::penalty`].
    pub penalty: f32,
    /// The penalty's partial derivatives, [`Op::penalty_grad`].
    pub penalty_grad: [f32; 3],
}

#[cfg(test)]
mod tests {
    use super::*;

    const INF: f32 = f32::INFINITY;

    /// Central differences of `f` in `f64` around `x` (argument `i`), in the f32 forms' units.
    fn numeric(f: impl Fn(&[f32]) -> f32, x: &[f32], i: usize) -> f64 {
        let h = 1e-2f32;
        let (mut lo, mut hi) = (x.to_vec(), x.to_vec());
        lo[i] -= h;
        hi[i] += h;
        (f64::from(f(&hi)) - f64::from(f(&lo))) / (2.0 * f64::from(h))
    }

    #[test]
    fn gradients_match_central_differences() {
        // Points away from every clip, bound and kink, inside and outside the safe regions.
        let points: &[[f32; 3]] = &[
            [0.7, -1.3, 0.4],
            [-2.1, 0.9, -0.6],
            [150.0, 2.5, 1.0],
            [1.5, -120.0, 3.0],
            [-3.0, -0.02, 0.2],
            [3.5, 0.3, -2.0],
            [-12.0, 6.0, 0.5],
            [-0.5, -0.5, -0.5],
        ];
        for op in ALL_OPS {
            for x in points {
                let g = op.apply_grad(x);
                let p = op.penalty_grad(x);
                for i in 0..op.arity() {
                    let want = numeric(|u| op.apply(u), x, i);
                    let tol = 2e-3 * (1.0 + want.abs());
                    assert!(
                        (f64::from(g[i]) - want).abs() < tol,
                        "{op:?} d/du{i} at {x:?}: {} vs {want}",
                        g[i]
                    );
                    let want = numeric(|u| op.penalty(u), x, i);
                    assert!(
                        (f64::from(p[i]) - want).abs() < 1e-3,
                        "{op:?} penalty d/du{i} at {x:?}: {} vs {want}",
                        p[i]
                    );
                }
                for i in op.arity()..3 {
                    assert_eq!((g[i], p[i]), (0.0, 0.0), "{op:?}: unused slot {i}");
                }
            }
        }
    }

    /// The fused form gives the four separate calls' bits, across the whole f32 range (a
    /// stride through every bit pattern, both signs) and at the special values.
    #[test]
    fn eval_train_has_the_separate_calls_bits() {
        let bits = |x: f32| x.to_bits();
        let same = |a: f32, b: f32| bits(a) == bits(b) || (a.is_nan() && b.is_nan());
        let mut xs: Vec<f32> = (0..=u32::MAX).step_by(4099).map(f32::from_bits).collect();
        xs.extend([
            0.0,
            -0.0,
            INF,
            -INF,
            f32::NAN,
            1e-40,
            -1e-40,
            4.0,
            -10.0,
            100.0,
            0.01,
        ]);
        for op in ALL_OPS {
            for (i, &x) in xs.iter().enumerate() {
                let u = [x, xs[(i * 7 + 3) % xs.len()], xs[(i * 13 + 5) % xs.len()]];
                let f = op.eval_train(&u);
                let (g, pg) = (op.apply_grad(&u), op.penalty_grad(&u));
                assert!(same(f.value, op.apply(&u)), "{op:?} value at {u:?}");
                assert!(same(f.penalty, op.penalty(&u)), "{op:?} penalty at {u:?}");
                for k in 0..3 {
                    assert!(same(f.grad[k], g[k]), "{op:?} d/du{k} at {u:?}");
                    assert!(
                        same(f.penalty_grad[k], pg[k]),
                        "{op:?} penalty d/du{k} at {u:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn mul_bounds() {
        assert_eq!(safe_mul(100.0, 2.0), 200.0);
        assert_eq!(safe_mul(99.99, 1.0), 99.99);
        assert_eq!(safe_mul(100.01, 1.0), 100.0);
        assert_eq!(safe_mul(-1e30, 1e30), -10000.0);
        assert_eq!(safe_mul(INF, -INF), -10000.0);
        assert!(safe_mul(f32::NAN, 1.0).is_nan());
        assert_eq!(Op::Mul.penalty(&[101.0, -102.0]), 1.0 + 2.0);
        assert_eq!(Op::Mul.penalty(&[100.0, -100.0]), 0.0);
    }

    #[test]
    fn div_bounds() {
        assert_eq!(safe_div(1.0, 0.01), 1.0 / 0.01f32);
        assert_eq!(safe_div(1.0, 0.010001), 1.0 / 0.010001f32);
        assert_eq!(safe_div(1.0, 0.009999), 0.0);
        assert_eq!(safe_div(1.0, -5.0), 0.0, "div is one-sided");
        assert_eq!(safe_div(1.0, f32::NAN), 0.0);
        assert_eq!(safe_div(1.0, INF), 0.0);
        assert_eq!(safe_div(1.0, -INF), 0.0);
        assert!(safe_div(INF, 1.0).is_infinite());
        assert_eq!(Op::Div.penalty(&[0.0, 0.0]), 0.01);
        assert_eq!(Op::Div.penalty(&[0.0, 0.01]), 0.0);
        assert_eq!(Op::Div.penalty(&[0.0, -1.0]), 0.01 + 1.0);
    }

    #[test]
    fn log_bounds() {
        assert_eq!(safe_log(0.001), libm::logf(0.001));
        assert_eq!(safe_log(0.0011), libm::logf(0.0011));
        assert_eq!(safe_log(0.0009), libm::logf(0.001));
        assert_eq!(safe_log(-INF), libm::logf(0.001));
        assert_eq!(safe_log(INF), INF);
        assert!(safe_log(f32::NAN).is_nan());
        assert_eq!(Op::Log.penalty(&[0.001]), 0.0);
        assert!((Op::Log.penalty(&[-1.0]) - 1.001).abs() < 1e-6);
    }

    #[test]
    fn exp_bounds() {
        assert_eq!(safe_exp(4.0), libm::expf(4.0));
        assert_eq!(safe_exp(3.99), libm::expf(3.99));
        assert_eq!(safe_exp(4.01), libm::expf(4.0));
        assert_eq!(safe_exp(-10.0), libm::expf(-10.0));
        assert_eq!(safe_exp(-10.01), libm::expf(-10.0));
        assert_eq!(safe_exp(INF), libm::expf(4.0));
        assert_eq!(safe_exp(-INF), libm::expf(-10.0));
        assert!(safe_exp(f32::NAN).is_nan());
        assert_eq!(Op::Exp.penalty(&[5.0]), 1.0);
        assert_eq!(Op::Exp.penalty(&[-12.0]), 2.0);
        assert_eq!(Op::Exp.penalty(&[0.0]), 0.0);
    }

    #[test]
    fn plain_ops() {
        assert_eq!(Op::Sin.apply(&[0.5]), libm::sinf(0.5));
        assert_eq!(Op::Cos.apply(&[0.5]), libm::cosf(0.5));
        assert_eq!(Op::Identity.apply(&[-3.0]), -3.0);
        assert_eq!(Op::Relu.apply(&[-3.0]), 0.0);
        assert_eq!(Op::Relu.apply(&[3.0]), 3.0);
        assert_eq!(Op::Tanh.apply(&[INF]), 1.0);
        assert_eq!(Op::IfElse.apply(&[0.0, 2.0, 4.0]), 3.0);
        assert_eq!(Op::IfElse.apply(&[INF, 2.0, 4.0]), 2.0);
        assert_eq!(Op::IfElse.apply(&[-INF, 2.0, 4.0]), 4.0);
        assert!(Op::Sin.apply(&[INF]).is_nan());
        for op in ALL_OPS {
            assert_eq!(
                op.penalty(&[0.5, 0.5, 0.5]),
                0.0,
                "{op:?} is inside its bounds"
            );
            assert_eq!(Op::from_index(op as u8), Some(op));
        }
        assert_eq!(Op::from_index(10), None);
    }

    #[test]
    fn short_slices_do_not_panic() {
        for op in ALL_OPS {
            let _ = op.apply(&[]);
            let _ = op.penalty(&[]);
        }
    }
}
