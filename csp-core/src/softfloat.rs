//! `f32` arithmetic and `tanh` for cores without a floating-point unit (Cortex-M0/M0+ and M3,
//! RV32IMAC), with the same bits as the FPU and `libm`.
//!
//! Without an FPU every `f32` operation is a call into the compiler's soft-float library, which
//! handles every input class (zero, subnormal, infinity, NaN) on every call and, on a Cortex-M0,
//! builds its 48-bit products from 64-bit library multiplies: about 100 instructions per add or
//! multiply and several hundred per divide. `libm::tanhf` makes about twenty such calls, two of
//! them divisions, and was 79 % of a CartPole action on the Cortex-M0.
//!
//! Here each operation takes a short integer path when both operands and the result are normal
//! numbers (the only case inside a policy's arithmetic and inside `tanh`), and hands every other
//! case to the compiler's own operation. The integer path rounds to nearest, ties to even, as
//! IEEE 754 binary32 does, so [`add`], [`sub`] and [`mul`] return the bits of `a + b`, `a - b` and
//! `a * b` for every input; the tests compare them with the host's hardware
//! operations on random and edge-case operands.
//!
//! [`tanhf`] is `libm::tanhf`'s algorithm (its `expm1f` for the arguments `tanhf` passes,
//! operation for operation, as in [`crate::batch::exact_tanh`]) on these operations, so it
//! returns `libm::tanhf`'s bits for every `f32`: the tests check a stride of all 2^32 inputs in
//! every run and all of them in an ignored test. [`crate::ops`] and the bank's squash use it
//! where it is faster ([`IN_USE`]); elsewhere they call `libm` and the hardware.

/// Whether csp-core evaluates with this module's operations in this build: on Arm cores without
/// an FPU (the `eabi` targets: Cortex-M0/M0+, M3, M4 without FPU), where they are measured
/// faster than the compiler's soft float. Elsewhere it uses `libm` and the hardware's operations;
/// on RV32IMAC, whose compiler soft float has a 32 x 32 -> 64 multiply to build on, the kernel
/// measured no faster (1,673 against 1,672 instructions per CartPole action).
pub const IN_USE: bool = cfg!(all(target_arch = "arm", target_abi = "eabi"));

/// `tanh(x)` with `libm::tanhf`'s bits: [`tanhf`] where [`IN_USE`], `libm::tanhf` elsewhere.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    if IN_USE { tanhf(x) } else { libm::tanhf(x) }
}

/// `a + b`: [`add`] where [`IN_USE`], the hardware's addition elsewhere.
#[inline(always)]
pub(crate) fn fadd(a: f32, b: f32) -> f32 {
    if IN_USE { add(a, b) } else { a + b }
}

/// `a * b`: [`mul`] where [`IN_USE`], the hardware's multiply elsewhere.
#[inline(always)]
pub(crate) fn fmul(a: f32, b: f32) -> f32 {
    if IN_USE { mul(a, b) } else { a * b }
}

const SIGN: u32 = 0x8000_0000;
const IMPLICIT: u32 = 0x0080_0000;
const FRACTION: u32 = 0x007F_FFFF;

/// The biased exponent of `bits` if the number is normal (not zero, subnormal, infinite or NaN).
#[inline(always)]
fn normal_exponent(bits: u32) -> Option<i32> {
    let e = (bits >> 23) & 0xFF;
    if e.wrapping_sub(1) < 254 {
        Some(e as i32)
    } else {
        None
    }
}

/// Packs sign, biased exponent and a 24-bit significand (leading bit set) if the exponent is a
/// normal one.
#[inline(always)]
fn pack(sign: u32, e: i32, sig: u32) -> Option<f32> {
    if (1..=254).contains(&e) {
        Some(f32::from_bits(sign | ((e as u32) << 23) | (sig & FRACTION)))
    } else {
        None
    }
}

/// Rounds `q` (24 bits, leading bit set) by the bits dropped below it, to nearest, ties to even:
/// `above_half` and `half` say where the dropped part lies against half an ulp. Returns the new
/// significand and exponent.
#[inline(always)]
fn round(q: u32, e: i32, half: bool, above_half: bool) -> (u32, i32) {
    if half && (above_half || q & 1 != 0) {
        let q = q + 1;
        if q == 1 << 24 {
            return (1 << 23, e + 1);
        }
        (q, e)
    } else {
        (q, e)
    }
}

/// `a + b`, bit for bit.
// Out of line, as `sub` and `mul` are: inlined at `tanhf`'s twenty calls, they save a Cortex-M0
// about 200 instructions per `tanhf` and cost it 3.5 KB of flash (over the size budget).
#[inline(never)]
pub fn add(a: f32, b: f32) -> f32 {
    match add_normal(a.to_bits(), b.to_bits()) {
        Some(v) => v,
        // Not `unwrap_or`: where floats are soft the fallback is a library call.
        None => a + b,
    }
}

/// `a - b`, bit for bit.
#[inline(never)]
pub fn sub(a: f32, b: f32) -> f32 {
    match add_normal(a.to_bits(), b.to_bits() ^ SIGN) {
        Some(v) => v,
        // Not `unwrap_or`: where floats are soft the fallback is a library call.
        None => a - b,
    }
}

/// The sum of two normal numbers when it is a normal, non-zero number.
#[inline(always)]
fn add_normal(ab: u32, bb: u32) -> Option<f32> {
    normal_exponent(ab)?;
    normal_exponent(bb)?;
    let (big, small) = if ab & !SIGN >= bb & !SIGN {
        (ab, bb)
    } else {
        (bb, ab)
    };
    let eb = ((big >> 23) & 0xFF) as i32;
    let d = (eb - ((small >> 23) & 0xFF) as i32) as u32;
    // Significands with the leading bit at bit 30: one bit of headroom for a carry, seven below
    // for the rounding.
    let mb = ((big & FRACTION) | IMPLICIT) << 7;
    let ms_full = ((small & FRACTION) | IMPLICIT) << 7;
    // Bits shifted out are jammed into the lowest bit (sticky): the sum or difference then lies
    // on the same side of every rounding boundary as the exact one.
    let ms = if d == 0 {
        ms_full
    } else if d < 31 {
        (ms_full >> d) | u32::from(ms_full << (32 - d) != 0)
    } else {
        1
    };
    let mut e = eb;
    let mut m = if (big ^ small) & SIGN == 0 {
        let m = mb + ms;
        if m >= 1 << 31 {
            e += 1;
            (m >> 1) | (m & 1)
        } else {
            m
        }
    } else {
        let m = mb - ms;
        if m == 0 {
            // An exact zero: its sign is the compiler's to give.
            return None;
        }
        m
    };
    // The leading bit back to bit 30. Cancellation of more than one bit needs exponents within
    // one of each other; otherwise one test does (a Cortex-M0 has no count-leading-zeros
    // instruction, and `leading_zeros` is a library call there).
    if d <= 1 {
        let shift = m.leading_zeros() as i32 - 1;
        m <<= shift;
        e -= shift;
    } else if m < 1 << 30 {
        m <<= 1;
        e -= 1;
    }
    let rest = m & 0x7F;
    let (q, e) = round(m >> 7, e, rest >= 0x40, rest > 0x40);
    pack(big & SIGN, e, q)
}

/// `a * b`, bit for bit.
#[inline(never)]
pub fn mul(a: f32, b: f32) -> f32 {
    match mul_normal(a.to_bits(), b.to_bits()) {
        Some(v) => v,
        // Not `unwrap_or`: where floats are soft the fallback is a library call.
        None => a * b,
    }
}

#[inline(always)]
fn mul_normal(ab: u32, bb: u32) -> Option<f32> {
    let ea = normal_exponent(ab)?;
    let eb = normal_exponent(bb)?;
    let ma = (ab & FRACTION) | IMPLICIT;
    let mb = (bb & FRACTION) | IMPLICIT;
    // The 48-bit product from four 32-bit multiplies of 16-bit halves (a Cortex-M0 has no
    // 32 x 32 -> 64 multiply): p = hi * 2^32 + lo.
    let (a1, a0) = (ma >> 16, ma & 0xFFFF);
    let (b1, b0) = (mb >> 16, mb & 0xFFFF);
    let low = a0 * b0;
    let mid = a1 * b0 + a0 * b1;
    let lo = low.wrapping_add(mid << 16);
    let hi = a1 * b1 + (mid >> 16) + u32::from(lo < low);
    // p lies in [2^46, 2^48).
    let (q, rest, half, e) = if hi >= 1 << 15 {
        (
            (hi << 8) | (lo >> 24),
            lo & 0x00FF_FFFF,
            0x0080_0000,
            ea + eb - 126,
        )
    } else {
        (
            (hi << 9) | (lo >> 23),
            lo & 0x007F_FFFF,
            0x0040_0000,
            ea + eb - 127,
        )
    };
    let (q, e) = round(q, e, rest >= half, rest > half);
    pack((ab ^ bb) & SIGN, e, q)
}

/// `libm::tanhf(x)`, bit for bit, on this module's operations.
// One copy for the bank's squash and the `tanh` operator of the compiled and dense evaluations.
#[inline(never)]
pub fn tanhf(x: f32) -> f32 {
    let bits = x.to_bits();
    let w = bits & !SIGN;
    let ax = f32::from_bits(w);
    let y = if w > 0x3F0C_9F54 {
        if w > 0x4120_0000 {
            // |x| > 10, infinity or NaN: libm's own expression (1, or NaN).
            1.0 + 0.0 / ax
        } else {
            let t = expm1_tanh(twice(w));
            sub(1.0, 2.0 / add(t, 2.0))
        }
    } else if w > 0x3E82_C578 {
        let t = expm1_tanh(twice(w));
        t / add(t, 2.0)
    } else if w >= IMPLICIT {
        let t = expm1_tanh(f32::from_bits(twice(w).to_bits() | SIGN));
        neg(t) / add(t, 2.0)
    } else {
        // Zero or subnormal: tanh(x) = x.
        ax
    };
    if bits & SIGN != 0 { neg(y) } else { y }
}

/// `2|x|` for a normal `|x|` of bits `w` up to 10: exact, by the exponent.
#[inline(always)]
fn twice(w: u32) -> f32 {
    f32::from_bits(w + (1 << 23))
}

/// `2 * v`, exactly: the exponent plus one where the result stays normal.
#[inline(always)]
fn double(v: f32) -> f32 {
    let bits = v.to_bits();
    if (bits >> 23) & 0xFF > 0 && (bits >> 23) & 0xFF < 254 {
        f32::from_bits(bits + (1 << 23))
    } else {
        mul(2.0, v)
    }
}

/// `0.5 * v`, exactly: the exponent less one where the result stays normal.
#[inline(always)]
fn half(v: f32) -> f32 {
    let bits = v.to_bits();
    if (bits >> 23) & 0xFF > 1 && (bits >> 23) & 0xFF < 255 {
        f32::from_bits(bits - (1 << 23))
    } else {
        mul(0.5, v)
    }
}

#[inline(always)]
fn neg(v: f32) -> f32 {
    f32::from_bits(v.to_bits() ^ SIGN)
}

/// `libm::expm1f(u)` for the arguments `tanhf` passes it: `u` in `(0.51, 20]` or in
/// `[-0.511, -2^-125]`.
fn expm1_tanh(u: f32) -> f32 {
    const LN2_HI: f32 = f32::from_bits(0x3f31_7180);
    const LN2_LO: f32 = f32::from_bits(0x3717_f7d1);
    const INV_LN2: f32 = f32::from_bits(0x3fb8_aa3b);
    const Q1: f32 = -3.333_321_2e-2;
    const Q2: f32 = 1.580_717e-3;
    let ub = u.to_bits();
    let hu = ub & !SIGN;
    let negative = ub & SIGN != 0;
    let (xr, c, k) = if hu > 0x3EB1_7218 {
        // |u| > ln(2)/2: u = k ln 2 + xr, xr in two parts.
        let (hi, lo, k) = if hu < 0x3F85_1592 {
            if negative {
                (add(u, LN2_HI), neg(LN2_LO), -1)
            } else {
                (sub(u, LN2_HI), LN2_LO, 1)
            }
        } else {
            // u is positive here (negative u stay above -0.511).
            let k = trunc_positive(add(mul(INV_LN2, u), 0.5));
            let t = small_int_to_f32(k);
            (sub(u, mul(t, LN2_HI)), mul(t, LN2_LO), k as i32)
        };
        let xr = sub(hi, lo);
        (xr, sub(sub(hi, xr), lo), k)
    } else if hu < 0x3300_0000 {
        return u;
    } else {
        (u, 0.0, 0)
    };
    let hfx = half(xr);
    let hxs = mul(xr, hfx);
    let r1 = add(1.0, mul(hxs, add(Q1, mul(hxs, Q2))));
    let tt = sub(3.0, mul(r1, hfx));
    let e = mul(hxs, sub(r1, tt) / sub(6.0, mul(xr, tt)));
    if k == 0 {
        return sub(xr, sub(mul(xr, e), hxs));
    }
    let e = sub(sub(mul(xr, sub(e, c)), c), hxs);
    if k == -1 {
        return sub(half(sub(xr, e)), 0.5);
    }
    if k == 1 {
        // xr < -0.25, by the bits (xr is finite).
        return if xr.to_bits() > 0xBE80_0000 {
            neg(double(sub(e, add(xr, 0.5))))
        } else {
            add(1.0, double(sub(xr, e)))
        };
    }
    // 2 <= k <= 29 for u <= 20.
    let twopk = f32::from_bits(((0x7F + k) as u32) << 23);
    let uf = f32::from_bits(((0x7F - k) as u32) << 23);
    if k < 23 {
        mul(add(sub(xr, e), sub(1.0, uf)), twopk)
    } else {
        mul(add(sub(xr, add(e, uf)), 1.0), twopk)
    }
}

/// `v as u32` for a positive `v` below 2^24: truncation by the bits.
#[inline(always)]
fn trunc_positive(v: f32) -> u32 {
    let bits = v.to_bits();
    let e = ((bits >> 23) & 0xFF) as i32 - 127;
    if e < 0 {
        0
    } else {
        ((bits & FRACTION) | IMPLICIT) >> (23 - e)
    }
}

/// `k as f32` for `0 <= k < 2^24`: exact, by the bits.
#[inline(always)]
fn small_int_to_f32(k: u32) -> f32 {
    if k == 0 {
        return 0.0;
    }
    let lz = k.leading_zeros();
    // The leading bit to bit 23, then the exponent.
    let sig = k << (lz - 8);
    f32::from_bits(((127 + 31 - lz) << 23) | (sig & FRACTION))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn same(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    /// A xorshift stream of `f32` bit patterns: every class, weighted towards normal numbers of
    /// nearby exponents (where additions cancel and round).
    struct Patterns(u64);

    impl Patterns {
        fn next_u32(&mut self) -> u32 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 16) as u32
        }

        fn pair(&mut self) -> (f32, f32) {
            let a = self.next_u32();
            let b = match self.next_u32() % 4 {
                // Any pattern.
                0 => self.next_u32(),
                // An exponent within 3 of a's, any sign and fraction.
                1 => {
                    let d = (self.next_u32() % 7) as i32 - 3;
                    let e = (((a >> 23) & 0xFF) as i32 + d).clamp(0, 255) as u32;
                    (self.next_u32() & (SIGN | FRACTION)) | (e << 23)
                }
                // a with a few low fraction bits changed (near-total cancellation).
                2 => a ^ (self.next_u32() & 0xFF) ^ (self.next_u32() & SIGN),
                // An exponent around 1 (results near underflow and overflow come from the rest).
                _ => (self.next_u32() & (SIGN | FRACTION)) | ((120 + self.next_u32() % 16) << 23),
            };
            (f32::from_bits(a), f32::from_bits(b))
        }
    }

    #[test]
    fn operations_match_the_hardware_bit_for_bit() {
        let mut p = Patterns(0x9E37_79B9_7F4A_7C15);
        let n = if cfg!(debug_assertions) {
            400_000
        } else {
            20_000_000
        };
        for _ in 0..n {
            let (a, b) = p.pair();
            for (x, y) in [(a, b), (b, a)] {
                assert!(
                    same(add(x, y), x + y),
                    "{x:e} + {y:e}: {:e} vs {:e}",
                    add(x, y),
                    x + y
                );
                assert!(
                    same(sub(x, y), x - y),
                    "{x:e} - {y:e}: {:e} vs {:e}",
                    sub(x, y),
                    x - y
                );
                assert!(
                    same(mul(x, y), x * y),
                    "{x:e} * {y:e}: {:e} vs {:e}",
                    mul(x, y),
                    x * y
                );
            }
        }
    }

    #[test]
    fn operations_match_the_hardware_at_the_edges() {
        let edges = [
            0.0f32,
            -0.0,
            f32::MIN_POSITIVE,
            f32::MIN_POSITIVE * 1.5,
            f32::from_bits(1),
            f32::from_bits(FRACTION),
            f32::MAX,
            f32::MAX * 0.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            1.0,
            1.0 + f32::EPSILON,
            1.0 - f32::EPSILON / 2.0,
            2.0,
            3.0,
            0.1,
            1e-20,
            1e20,
            16_777_216.0,
            16_777_215.0,
        ];
        for &a in &edges {
            for &b in &edges {
                for (x, y) in [(a, b), (-a, b), (a, -b), (-a, -b)] {
                    assert!(same(add(x, y), x + y), "{x:e} + {y:e}");
                    assert!(same(sub(x, y), x - y), "{x:e} - {y:e}");
                    assert!(same(mul(x, y), x * y), "{x:e} * {y:e}");
                }
            }
        }
    }

    #[test]
    fn conversions_are_exact() {
        for k in 0..(1u32 << 12) {
            assert_eq!(small_int_to_f32(k), k as f32);
        }
        for k in [1u32 << 23, (1 << 24) - 1] {
            assert_eq!(small_int_to_f32(k), k as f32);
        }
        let mut v = 0.0f32;
        while v < 40.0 {
            assert_eq!(trunc_positive(v), v as u32, "{v}");
            v += 0.0137;
        }
    }

    #[test]
    fn tanhf_is_libm_bit_for_bit() {
        let step = if cfg!(debug_assertions) { 4_099 } else { 61 };
        let mut bits = 0u64;
        while bits <= u64::from(u32::MAX) {
            let x = f32::from_bits(bits as u32);
            assert!(
                same(tanhf(x), libm::tanhf(x)),
                "x = {x:e} ({bits:#x}): {:e} vs {:e}",
                tanhf(x),
                libm::tanhf(x)
            );
            bits += step;
        }
        // Every input from -12 to 12 in steps of 1e-4: policies' arguments lie here.
        for i in -120_000..=120_000 {
            let x = i as f32 * 1e-4;
            assert!(same(tanhf(x), libm::tanhf(x)), "x = {x:e}");
        }
    }

    #[test]
    #[ignore = "all 2^32 inputs: minutes in release"]
    fn tanhf_is_libm_bit_for_bit_everywhere() {
        for bits in 0..=u32::MAX {
            let x = f32::from_bits(bits);
            assert!(same(tanhf(x), libm::tanhf(x)), "x = {x:e} ({bits:#x})");
        }
    }
}
