//! Helpers shared by the csp-core integration tests.
#![allow(dead_code)]

use csp_core::arch::Arch;

/// Flat parameters of one action dimension, owned.
pub struct OwnedNet {
    pub w: Vec<f32>,
    pub m: Vec<bool>,
    pub b: Vec<f32>,
}

impl OwnedNet {
    pub fn zeros(arch: &Arch) -> Self {
        Self {
            w: vec![0.0; arch.num_weights()],
            m: vec![false; arch.num_weights()],
            b: vec![0.0; arch.num_biases()],
        }
    }

    /// Activates weight (layer, unit, input) with value `w`.
    pub fn set(&mut self, arch: &Arch, l: usize, unit: usize, input: usize, w: f32) {
        let i = arch.weight_offset(l) + unit * arch.layer_input_dim(l) + input;
        self.w[i] = w;
        self.m[i] = true;
    }

    pub fn params(&self) -> csp_core::dense::NetworkParams<'_> {
        csp_core::dense::NetworkParams {
            weights: &self.w,
            mask: &self.m,
            biases: &self.b,
        }
    }
}

/// Small deterministic generator (SplitMix64) so tests need no RNG crate.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        let u = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        lo + (hi - lo) * u
    }
    pub fn bernoulli(&mut self, p: f32) -> bool {
        self.uniform(0.0, 1.0) < p
    }
}

/// A random network: weights U(-scale, scale), mask Bernoulli(density), biases U(-1, 1).
pub fn random_net(arch: &Arch, rng: &mut Rng, density: f32, scale: f32) -> OwnedNet {
    let mut net = OwnedNet::zeros(arch);
    for i in 0..arch.num_weights() {
        net.w[i] = rng.uniform(-scale, scale);
        net.m[i] = rng.bernoulli(density);
    }
    for b in net.b.iter_mut() {
        *b = rng.uniform(-1.0, 1.0);
    }
    net
}
pub mod blob_check;
