//! The vector width of the step's element-wise loops, chosen at run time.
//!
//! The crate is built for the baseline x86-64 target, so one binary runs on any x86-64 CPU, and
//! gemm picks its own AVX2 or AVX-512 kernels at run time. The loops around the products (the
//! bias and ReLU passes, column sums, Adam's update, CSP's symbolic columns) would stay at SSE2's
//! four lanes. [`avx2_dispatch!`] compiles such a function a second time with AVX2 enabled and
//! calls that copy when the CPU has AVX2.
//!
//! The two copies give the same bits. Only the width of the vectors changes: FMA is not enabled,
//! and Rust neither contracts `a * b + c` into one rounding nor reorders float sums, so every lane
//! computes what the narrower lane did, in the same order (a test compares both copies over a
//! CSP training step).

use std::sync::atomic::{AtomicU8, Ordering};

/// 0: not decided yet; 1: the AVX2 copies; 2: the baseline copies.
static CHOICE: AtomicU8 = AtomicU8::new(0);

fn detected() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether the dispatching functions run their AVX2 copies: the CPU has AVX2 and neither
/// [`set_avx2`] nor the environment variable `CSP_NO_AVX2` (any value) turned them off.
#[inline]
pub fn avx2_enabled() -> bool {
    match CHOICE.load(Ordering::Relaxed) {
        1 => true,
        2 => false,
        _ => {
            let on = detected() && std::env::var_os("CSP_NO_AVX2").is_none();
            CHOICE.store(if on { 1 } else { 2 }, Ordering::Relaxed);
            on
        }
    }
}

/// Turns the AVX2 copies on or off for the whole process (for comparisons: both give the same
/// bits), and returns whether they are on now: asking for them on a CPU without AVX2 leaves
/// them off.
pub fn set_avx2(enabled: bool) -> bool {
    let on = enabled && detected();
    CHOICE.store(if on { 1 } else { 2 }, Ordering::Relaxed);
    on
}

/// Defines a function whose body is compiled twice, for the baseline target and with AVX2, and
/// which runs the AVX2 copy when [`avx2_enabled`]. The arguments must be plain names. The body
/// is inlined into both copies, and so are the helpers it calls that are `#[inline(always)]`;
/// a helper that is not inlined runs its baseline code in both.
macro_rules! avx2_dispatch {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident $(<$($lt:lifetime),+>)? ($($arg:ident: $ty:ty),* $(,)?)
        $(-> $ret:ty)? $body:block
    ) => {
        $(#[$meta])*
        $vis fn $name $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2 $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                if $crate::nn::simd::avx2_enabled() {
                    // SAFETY: `avx2_enabled` is true only where the CPU reports AVX2.
                    #[allow(unsafe_code)]
                    return unsafe { avx2($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}
pub(crate) use avx2_dispatch;

avx2_dispatch! {
    /// `y += x`, element by element.
    pub(crate) fn add_into(y: &mut [f32], x: &[f32]) {
        y.iter_mut().zip(x).for_each(|(y, &x)| *y += x);
    }
}
