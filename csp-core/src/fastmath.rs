//! Vectorisable `f32` kernels of the transcendental operators, for the batch API's fast mode
//! ([`crate::batch::Mode::Fast`]).
//!
//! Each kernel is straight-line arithmetic, bit manipulation and selects (no calls, no
//! data-dependent branches on the common path), so a loop over a block of lanes compiles to SIMD
//! code. Polynomials run in fused multiply-adds ([`fma`]): one instruction each in the batch
//! API's AVX2 + FMA build, and the same bits from `fmaf` anywhere else. They are not bit-identical to `libm`; exact mode uses `libm` per lane instead and is the
//! only mode the device uses by default.
//!
//! Error against `libm`, measured as `|fast - libm| / max(1, |libm|)` (absolute where the result
//! is at most 1 in size, relative beyond) over every 257th `f32` bit pattern of the whole input
//! range, NaN and infinities included (`fast_mode_error_is_within_the_documented_bounds` checks
//! these bounds in every test run; `CSP_SWEEP_STEP=K cargo test --release -p csp-core --lib
//! fast_mode_error_report -- --ignored --nocapture` sweeps every K-th of the 2^32 patterns, all of
//! them by default, and prints the worst case of each kernel):
//!
//! | kernel | bound | how |
//! |---|---:|---|
//! | [`exp`] | 1e-6 | `2^k * p(r)`, `r = x - k ln 2` in two parts, degree-7 polynomial |
//! | [`tanh`] | 1e-6 | rational function of degree 13 over 6 (Eigen's form) in fused multiply-adds ([`fma`]), `+-1` beyond 7.9 |
//! | [`safe_log`] | 1e-6 | exponent and mantissa, `2 atanh(s)` series of degree 9 |
//! | [`sin`], [`cos`] | 1e-6 | reduction by `pi/2` in three parts, degree-9 and degree-10 polynomials; `libm` per lane beyond `|x| > 8192` |
//!
//! NaN gives NaN, and infinities give what `libm` gives (`exp(-inf) = 0`, `tanh(+-inf) = +-1`,
//! `sin(inf) = NaN`), so the batch API's finiteness checks see the same errors in both modes.

// Clamps are written out because they must keep NaN and compile to selects; the constants carry
// the digits of their derivation; `!(a <= b)` is the NaN-inclusive test on purpose.
#![allow(
    clippy::manual_clamp,
    clippy::excessive_precision,
    clippy::neg_cmp_op_on_partial_ord
)]

use crate::ops::{EXP_MAX, EXP_MIN, LOG_BOUND};

/// The documented bound of every kernel's error, `|fast - libm| / max(1, |libm|)`.
pub const MAX_ERROR: f32 = 1e-6;

/// Round-to-nearest-integer by the 1.5 * 2^23 trick (exact for |v| < 2^22); returns the rounded
/// value and its bits, whose low bits hold the integer in two's complement.
#[inline(always)]
fn round_magic(v: f32) -> (f32, u32) {
    const MAGIC: f32 = 12_582_912.0;
    let t = v + MAGIC;
    (t - MAGIC, t.to_bits())
}

/// `a * b + c` rounded once: the CPU's fused multiply-add where the caller was compiled with it
/// (the batch API's AVX2 + FMA build), the correctly rounded `fmaf` otherwise. Both give the same
/// bits, so fast mode's results do not depend on the CPU, only its speed does.
#[inline(always)]
pub fn fma(a: f32, b: f32, c: f32) -> f32 {
    #[cfg(feature = "std")]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(feature = "std"))]
    {
        libm::fmaf(a, b, c)
    }
}

/// `2^k` for `-126 <= k <= 127` from its exponent bits.
#[inline(always)]
fn pow2i(k: i32) -> f32 {
    f32::from_bits(((k + 127) as u32) << 23)
}

/// `e^x`.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Beyond these e^x is 0 or inf in f32; the clamp keeps k in range (NaN passes through).
    let c = if x < -104.0 {
        -104.0
    } else if x > 89.0 {
        89.0
    } else {
        x
    };
    let (k, bits) = round_magic(c * LOG2E);
    let r = (c - k * LN2_HI) - k * LN2_LO;
    // Horner's scheme in fused multiply-adds, as in every kernel here.
    let t = fma(r, 1.0 / 5040.0, 1.0 / 720.0);
    let t = fma(r, t, 1.0 / 120.0);
    let t = fma(r, t, 1.0 / 24.0);
    let t = fma(r, t, 1.0 / 6.0);
    let t = fma(r, t, 0.5);
    let t = fma(r, t, 1.0);
    let p = fma(r, t, 1.0);
    // k in [-150, 129]: scale in two halves so that each is a normal power of two and the
    // product over- or underflows as e^x does.
    let ki = (bits as i32).wrapping_sub(0x4B40_0000);
    let k1 = ki >> 1;
    let y = p * pow2i(k1) * pow2i(ki - k1);
    if x.is_nan() { x } else { y }
}

/// `tanh(x)`: a rational function of degree 13 over 6 on `[-7.9, 7.9]` (the form Eigen uses),
/// `+-1` beyond, `x` itself below `0.0004`; no `exp`, one division.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_671_5e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525_2e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    let c = if x < -CLAMP {
        -CLAMP
    } else if x > CLAMP {
        CLAMP
    } else {
        x
    };
    let x2 = c * c;
    // Horner's scheme in fused multiply-adds: ten roundings fewer, and half the instructions.
    let p = fma(x2, A13, A11);
    let p = fma(x2, p, A9);
    let p = fma(x2, p, A7);
    let p = fma(x2, p, A5);
    let p = fma(x2, p, A3);
    let p = c * fma(x2, p, A1);
    let q = fma(x2, fma(x2, fma(x2, B6, B4), B2), B0);
    let r = p / q;
    let t = if x < 0.0 { -x } else { x };
    let one = if x < 0.0 { -1.0 } else { 1.0 };
    if t < 4e-4 {
        x
    } else if t > CLAMP {
        one
    } else {
        r
    }
}

/// The safe logarithm `ln(max(x, 0.001))` of [`crate::ops::safe_log`].
#[inline(always)]
pub fn safe_log(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let y = if x < LOG_BOUND { LOG_BOUND } else { x };
    let bits = y.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > core::f32::consts::SQRT_2;
    let m = if big { m * 0.5 } else { m };
    let e = (if big { e + 1 } else { e }) as f32;
    let f = m - 1.0;
    let s = f / (2.0 + f);
    let s2 = s * s;
    let t = fma(s2, 1.0 / 9.0, 1.0 / 7.0);
    let t = fma(s2, t, 1.0 / 5.0);
    let t = fma(s2, t, 1.0 / 3.0);
    let series = 2.0 * s * fma(s2, t, 1.0);
    let r = e * LN2_HI + (series + e * LN2_LO);
    if y == f32::INFINITY || y.is_nan() {
        y
    } else {
        r
    }
}

/// The safe exponential `exp(clip(x, -10, 4))` of [`crate::ops::safe_exp`].
#[inline(always)]
pub fn safe_exp(x: f32) -> f32 {
    let c = if x < EXP_MIN {
        EXP_MIN
    } else if x > EXP_MAX {
        EXP_MAX
    } else {
        x
    };
    exp(c)
}

/// Beyond this size the three-part reduction loses accuracy: `sin` and `cos` call `libm` there.
pub const TRIG_REDUCTION_LIMIT: f32 = 8192.0;

/// `sin` or `cos` of `x` for `|x| <= TRIG_REDUCTION_LIMIT` (garbage beyond it; see [`sin`]).
#[inline(always)]
fn trig_reduced(x: f32, cosine: bool) -> f32 {
    const TWO_OVER_PI: f32 = core::f32::consts::FRAC_2_PI;
    // pi/2 in three parts (Cephes' DP1..DP3 doubled): k * P1 is exact for |k| < 2^15.
    const P1: f32 = 1.570_312_5;
    const P2: f32 = 4.837_512_969_970_703e-4;
    const P3: f32 = 7.549_789_948_768_648e-8;
    let (k, bits) = round_magic(x * TWO_OVER_PI);
    let r = ((x - k * P1) - k * P2) - k * P3;
    let r2 = r * r;
    let t = fma(r2, 1.0 / 362_880.0, -1.0 / 5040.0);
    let t = fma(r2, t, 1.0 / 120.0);
    let t = fma(r2, t, -1.0 / 6.0);
    let s = fma(r * r2, t, r);
    let t = fma(r2, -1.0 / 3_628_800.0, 1.0 / 40_320.0);
    let t = fma(r2, t, -1.0 / 720.0);
    let t = fma(r2, t, 1.0 / 24.0);
    let t = fma(r2, t, -0.5);
    let c = fma(r2, t, 1.0);
    // Quadrant: sin(x) = [s, c, -s, -c][q], cos(x) = sin(x + pi/2).
    let q = bits.wrapping_add(u32::from(cosine)) & 3;
    let v = if q & 1 == 0 { s } else { c };
    if q & 2 == 0 { v } else { -v }
}

/// `sin(x)` for one value (the batch API runs it over a block and calls `libm` for the lanes
/// beyond [`TRIG_REDUCTION_LIMIT`], NaN and infinities included).
#[inline(always)]
pub fn sin(x: f32) -> f32 {
    if x.abs() <= TRIG_REDUCTION_LIMIT {
        trig_reduced(x, false)
    } else {
        libm::sinf(x)
    }
}

/// `cos(x)` for one value (see [`sin`]).
#[inline(always)]
pub fn cos(x: f32) -> f32 {
    if x.abs() <= TRIG_REDUCTION_LIMIT {
        trig_reduced(x, true)
    } else {
        libm::cosf(x)
    }
}

/// `sin` over a block: the vector kernel on every lane, then `libm` on the rare lanes beyond
/// [`TRIG_REDUCTION_LIMIT`].
#[inline(always)]
pub fn sin_block<const L: usize>(x: &[f32; L], y: &mut [f32; L]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = trig_reduced(x, false);
    }
    // One OR over the lanes first (it vectorises; the fix-up loop alone ran lane by lane).
    if x.iter()
        .fold(false, |far, &x| far | !(x.abs() <= TRIG_REDUCTION_LIMIT))
    {
        for (y, &x) in y.iter_mut().zip(x) {
            if !(x.abs() <= TRIG_REDUCTION_LIMIT) {
                *y = libm::sinf(x);
            }
        }
    }
}

/// `cos` over a block (see [`sin_block`]).
#[inline(always)]
pub fn cos_block<const L: usize>(x: &[f32; L], y: &mut [f32; L]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = trig_reduced(x, true);
    }
    // One OR over the lanes first (it vectorises; the fix-up loop alone ran lane by lane).
    if x.iter()
        .fold(false, |far, &x| far | !(x.abs() <= TRIG_REDUCTION_LIMIT))
    {
        for (y, &x) in y.iter_mut().zip(x) {
            if !(x.abs() <= TRIG_REDUCTION_LIMIT) {
                *y = libm::cosf(x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `|fast - exact| / max(1, |exact|)`; 0 where both are NaN, infinite where only one is.
    fn error(fast: f32, exact: f32) -> f32 {
        if fast.is_nan() || exact.is_nan() {
            return if fast.is_nan() && exact.is_nan() {
                0.0
            } else {
                f32::INFINITY
            };
        }
        if fast == exact {
            return 0.0;
        }
        let d = (f64::from(fast) - f64::from(exact)).abs();
        (d / f64::from(exact).abs().max(1.0)) as f32
    }

    type Kernel = (&'static str, fn(f32) -> f32, fn(f32) -> f32);

    const KERNELS: [Kernel; 6] = [
        ("exp", exp, libm::expf),
        ("tanh", tanh, libm::tanhf),
        ("safe_log", safe_log, crate::ops::safe_log),
        ("safe_exp", safe_exp, crate::ops::safe_exp),
        ("sin", sin, libm::sinf),
        ("cos", cos, libm::cosf),
    ];

    /// The worst error of each kernel over the bit patterns `0, step, 2 * step, ...`, and where.
    fn sweep(step: u64) -> [(f32, f32); 6] {
        let mut worst = [(0.0f32, 0.0f32); 6];
        let mut bits = 0u64;
        while bits <= u64::from(u32::MAX) {
            let x = f32::from_bits(bits as u32);
            for (k, (_, fast, exact)) in KERNELS.iter().enumerate() {
                let e = error(fast(x), exact(x));
                if !(e <= worst[k].0) {
                    worst[k] = (e, x);
                }
            }
            bits += step;
        }
        worst
    }

    /// [`fma`]'s two forms give the same bits: the CPU's (or std's) fused multiply-add and
    /// `libm::fmaf`, both rounded once, on random triples and the edges (fast mode's results
    /// must not depend on which one a build uses).
    #[test]
    fn both_forms_of_fma_agree_bit_for_bit() {
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            f32::from_bits((state >> 32) as u32)
        };
        let edges = [
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            f32::MIN_POSITIVE,
            1e-45,
            f32::MAX,
            f32::INFINITY,
            f32::NAN,
        ];
        for i in 0..2_000_000 {
            let (a, b, c) = if i < 729 {
                (edges[i % 9], edges[i / 9 % 9], edges[i / 81 % 9])
            } else {
                (next(), next(), next())
            };
            let (x, y) = (a.mul_add(b, c), libm::fmaf(a, b, c));
            assert!(
                x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()),
                "fma({a:e}, {b:e}, {c:e}): {x:e} vs {y:e}"
            );
        }
    }

    #[test]
    fn fast_mode_error_is_within_the_documented_bounds() {
        let worst = sweep(257);
        for ((name, _, _), (e, x)) in KERNELS.iter().zip(worst) {
            assert!(e <= MAX_ERROR, "{name}: error {e:e} at x = {x:e}");
        }
        // The ranges the operators meet most, densely.
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            for (name, fast, exact) in KERNELS {
                let e = error(fast(x), exact(x));
                assert!(e <= MAX_ERROR, "{name}: error {e:e} at x = {x:e}");
            }
        }
        // NaN gives NaN, and an infinity gives libm's value where that is an infinity, 0 or
        // +-1 (a finite value, `safe_exp`'s e^4 and e^-10, within the bound), so the batch
        // API's finiteness checks see the same errors in both modes.
        for x in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            for (name, fast, exact) in KERNELS {
                let (f, e) = (fast(x), exact(x));
                assert_eq!(f.is_nan(), e.is_nan(), "{name}({x})");
                assert_eq!(f.is_finite(), e.is_finite(), "{name}({x})");
                if e.is_infinite() || e == 0.0 || e.abs() == 1.0 {
                    assert_eq!(f.to_bits(), e.to_bits(), "{name}({x})");
                }
                assert!(error(f, e) <= MAX_ERROR, "{name}({x})");
            }
        }
    }

    #[test]
    #[ignore = "sweeps 2^32 / CSP_SWEEP_STEP inputs of six kernels (default: all; an hour in release)"]
    fn fast_mode_error_report() {
        let step = std::env::var("CSP_SWEEP_STEP")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1);
        println!("every {step}th f32 bit pattern");
        let worst = sweep(step);
        for ((name, _, _), (e, x)) in KERNELS.iter().zip(worst) {
            println!(
                "{name}: worst error {e:e} at x = {x:e} ({:#010x})",
                x.to_bits()
            );
        }
    }
}
