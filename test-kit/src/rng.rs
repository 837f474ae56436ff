//! SplitMix64, so that tests need no RNG crate and every pseudo-random value is reproducible.

/// The SplitMix64 generator; the field is its state (any seed will do).
#[derive(Clone, Debug)]
pub struct SplitMix(pub u64);

impl SplitMix {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`, from the top 53 bits.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }

    /// Uniform in `[0, 1)` as `f32`, from the top 24 bits (every value exact in `f32`).
    pub fn unit_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in `[lo, hi)` as `f32`: `lo + (hi - lo) * unit_f32()`.
    pub fn uniform_f32(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit_f32()
    }

    /// `true` with probability `p`.
    pub fn bernoulli(&mut self, p: f32) -> bool {
        self.unit_f32() < p
    }
}

#[cfg(test)]
mod tests {
    use super::SplitMix;

    #[test]
    fn known_values() {
        // The reference SplitMix64 sequence of seed 0 (Vigna's splitmix64.c).
        let mut r = SplitMix(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
    }

    #[test]
    fn floats_lie_in_their_ranges() {
        let mut r = SplitMix(7);
        for _ in 0..1000 {
            let u = r.unit_f32();
            assert!((0.0..1.0).contains(&u));
            assert!((-2.0..3.0).contains(&r.uniform(-2.0, 3.0)));
            assert!((-1.5..1.5).contains(&r.uniform_f32(-1.5, 1.5)));
        }
    }
}
