//! Masked networks in csp-core's flat layout, random ones, and banks of random policies.

use crate::SplitMix;
use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, HostBank};
use csp_core::dense::NetworkParams;

/// The parameters of one action dimension, owned: weights and mask (`arch.num_weights()` each)
/// and biases (`arch.num_biases()`).
#[derive(Clone, Debug)]
pub struct Net {
    /// Weights.
    pub w: Vec<f32>,
    /// Mask: which weights are on.
    pub m: Vec<bool>,
    /// Biases.
    pub b: Vec<f32>,
}

impl Net {
    /// All weights and biases zero, every weight off.
    pub fn zeros(arch: &Arch) -> Self {
        Self {
            w: vec![0.0; arch.num_weights()],
            m: vec![false; arch.num_weights()],
            b: vec![0.0; arch.num_biases()],
        }
    }

    /// Turns on the weight of input `input` of unit `unit` of layer `l` (the output layer is
    /// `l == arch.num_layers()`) with value `w`.
    pub fn set(&mut self, arch: &Arch, l: usize, unit: usize, input: usize, w: f32) {
        let i = arch.weight_offset(l) + unit * arch.layer_input_dim(l) + input;
        self.w[i] = w;
        self.m[i] = true;
    }

    /// Borrowed parameters for csp-core.
    pub fn params(&self) -> NetworkParams<'_> {
        NetworkParams {
            weights: &self.w,
            mask: &self.m,
            biases: &self.b,
        }
    }
}

/// A random network: weights U(-scale, scale), each on with probability `density`, biases
/// U(-1, 1), drawn weight by weight (value, then mask), then the biases.
pub fn random_net(arch: &Arch, rng: &mut SplitMix, density: f32, scale: f32) -> Net {
    let mut net = Net::zeros(arch);
    for i in 0..arch.num_weights() {
        net.w[i] = rng.uniform_f32(-scale, scale);
        net.m[i] = rng.bernoulli(density);
    }
    for b in net.b.iter_mut() {
        *b = rng.uniform_f32(-1.0, 1.0);
    }
    net
}

/// A bank of `policies` random sparse policies with context ids 10, 11, ...: per policy, from one
/// [`SplitMix`] of `seed`, the weights U(-1.5, 1.5) of every action dimension, then their mask
/// (each path on with probability `density`), then the biases U(-1, 1); action boxes [-1, 1] and
/// [0, 3] alternating. The committed codegen fixture (`tests/fixtures/generated_bank.rs`) is made
/// from one, so the order of the draws is fixed.
pub fn random_bank(
    kind: ArchKind,
    n_obs: usize,
    n_actions: usize,
    policies: usize,
    density: f32,
    seed: u64,
) -> Box<HostBank> {
    let arch = Arch::new(kind, n_obs).expect("n_obs within csp-core's capacity");
    let (w, b) = (arch.num_weights(), arch.num_biases());
    let maps: Vec<ActionMap> = (0..n_actions)
        .map(|d| {
            if d % 2 == 0 {
                ActionMap::UNIT
            } else {
                ActionMap {
                    low: 0.0,
                    high: 3.0,
                }
            }
        })
        .collect();
    let mut bank = Box::new(HostBank::new(arch, n_actions).expect("1 to 8 action dimensions"));
    let mut rng = SplitMix(seed);
    for i in 0..policies {
        let weights: Vec<f32> = (0..n_actions * w)
            .map(|_| rng.unit_f32() * 3.0 - 1.5)
            .collect();
        let mask: Vec<bool> = (0..n_actions * w)
            .map(|_| rng.unit_f32() < density)
            .collect();
        let biases: Vec<f32> = (0..n_actions * b)
            .map(|_| rng.unit_f32() * 2.0 - 1.0)
            .collect();
        let nets: Vec<NetworkParams<'_>> = (0..n_actions)
            .map(|d| NetworkParams {
                weights: &weights[d * w..(d + 1) * w],
                mask: &mask[d * w..(d + 1) * w],
                biases: &biases[d * b..(d + 1) * b],
            })
            .collect();
        let ctx = Context {
            id: 10 + i as u32,
            values: Default::default(),
        };
        bank.push_compiled(&arch, ctx, &nets, &maps)
            .expect("random banks fit the host capacity");
    }
    bank
}
