//! Multi-layer perceptrons with ReLU and the rlkit initialisation (docs/design.md section 10).

use super::rng::Rng;
use super::{Dense, Device, Param, Parameters, Tensor, activation};
use rand::Rng as _;

/// How an MLP's weights start.
///
/// rlkit's `fanin_init` reads `size[0]` of PyTorch's `(out, in)` weight, so the hidden weights
/// are `U(±1/sqrt(out_features))` (not fan-in), hidden biases start at 0 and the last layer is
/// `U(±last_w)` with bias `U(±last_b)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MlpInit {
    /// Half-width of the uniform init of the last layer's weights.
    pub last_w: f32,
    /// Half-width of the uniform init of the last layer's biases (0 gives zeros).
    pub last_b: f32,
}

impl MlpInit {
    /// Critics and encoder: last layer `U(±3e-3)`, bias 0.
    pub const RLKIT: Self = Self {
        last_w: 3e-3,
        last_b: 0.0,
    };
    /// The policy heads of rlkit's `TanhGaussianPolicy`: weight and bias `U(±1e-3)`.
    pub const POLICY_HEAD: Self = Self {
        last_w: 1e-3,
        last_b: 1e-3,
    };
}

fn uniform(rng: &mut Rng, n: usize, bound: f32) -> Vec<f32> {
    if bound == 0.0 {
        return vec![0.0; n];
    }
    (0..n).map(|_| rng.random_range(-bound..bound)).collect()
}

pub(super) fn layer_init(
    rng: &mut Rng,
    fan_in: usize,
    fan_out: usize,
    last: bool,
    init: MlpInit,
) -> (Vec<f32>, Vec<f32>) {
    // Values are drawn in PyTorch's (out, in) order and stored transposed as (in, out), so the
    // sequence of draws does not depend on the storage layout.
    let (wb, bb) = if last {
        (init.last_w, init.last_b)
    } else {
        (1.0 / (fan_out as f32).sqrt(), 0.0)
    };
    let w_oi = uniform(rng, fan_in * fan_out, wb);
    let mut w = vec![0.0; fan_in * fan_out];
    for o in 0..fan_out {
        for i in 0..fan_in {
            w[i * fan_out + o] = w_oi[o * fan_in + i];
        }
    }
    (w, uniform(rng, fan_out, bb))
}

/// An MLP `sizes[0] -> sizes[1] -> ... -> sizes[L]` with ReLU between layers.
///
/// Weights are stored `(in, out)` so a batch `x: [N, in]` maps to `x @ W + b`.
#[derive(Clone, Debug)]
pub struct Mlp {
    sizes: Vec<usize>,
    relu_last: bool,
    weights: Vec<Param>,
    biases: Vec<Param>,
}

impl Mlp {
    /// A new MLP. `relu_last` puts a ReLU after the last layer too (a trunk for separate heads),
    /// in which case every layer gets the hidden initialisation.
    ///
    /// # Panics
    /// With fewer than two sizes.
    pub fn new(
        name: &str,
        sizes: &[usize],
        relu_last: bool,
        init: MlpInit,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        assert!(sizes.len() >= 2, "an MLP needs input and output sizes");
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        let n = sizes.len() - 1;
        for l in 0..n {
            let last = l + 1 == n && !relu_last;
            let (w, b) = layer_init(rng, sizes[l], sizes[l + 1], last, init);
            weights.push(Param::new(
                format!("{name}.w{l}"),
                vec![sizes[l], sizes[l + 1]],
                w,
                device,
            ));
            biases.push(Param::new(
                format!("{name}.b{l}"),
                vec![1, sizes[l + 1]],
                b,
                device,
            ));
        }
        Self {
            sizes: sizes.to_vec(),
            relu_last,
            weights,
            biases,
        }
    }

    /// Layer sizes, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Layer `l`'s `[in, out]` weights (input-major) and `out` biases, as plain values (the
    /// adapter export writes them in this order).
    pub fn layer(&self, l: usize) -> (&[f32], &[f32]) {
        (self.weights[l].data(), self.biases[l].data())
    }

    /// Every layer as a [`Dense`] view, for the plain-buffer [`super::chain_forward`] and
    /// [`super::chain_backward`] (the encoder's training pass).
    ///
    /// # Panics
    /// If a ReLU follows the last layer: the chain puts none there.
    pub fn dense_layers(&self) -> Vec<Dense<'_>> {
        assert!(
            !self.relu_last,
            "the plain-buffer chain has no ReLU after its last layer"
        );
        (0..self.weights.len())
            .map(|l| Dense {
                w: self.weights[l].data(),
                b: self.biases[l].data(),
                fan_in: self.sizes[l],
                fan_out: self.sizes[l + 1],
            })
            .collect()
    }

    /// Whether a ReLU follows the last layer too.
    pub fn relu_last(&self) -> bool {
        self.relu_last
    }

    /// Output size.
    pub fn out_dim(&self) -> usize {
        *self.sizes.last().expect("sizes has at least two entries")
    }

    /// Training forward: gradients flow to the weights and to `x`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.run(x, false)
    }

    /// Forward with the weights held constant: gradients flow only to `x` (if it is tracked).
    /// With an inner (non-autodiff) `x` this is plain batched inference.
    pub fn forward_const(&self, x: Tensor<2>) -> Tensor<2> {
        self.run(x, true)
    }

    fn run(&self, mut x: Tensor<2>, constant: bool) -> Tensor<2> {
        let n = self.weights.len();
        for l in 0..n {
            let (w, b) = if constant {
                (
                    self.weights[l].val_const::<2>(),
                    self.biases[l].val_const::<2>(),
                )
            } else {
                (self.weights[l].val::<2>(), self.biases[l].val::<2>())
            };
            x = x.matmul(w) + b;
            if l + 1 < n || self.relu_last {
                x = activation::relu(x);
            }
        }
        x
    }

    /// Plain-Rust forward of one input row (rollouts): no tensors, no allocation beyond two
    /// work vectors.
    pub fn forward_row(&self, x: &[f32]) -> Vec<f32> {
        assert_eq!(x.len(), self.sizes[0], "input size");
        let n = self.weights.len();
        let mut cur = x.to_vec();
        for l in 0..n {
            let out = self.sizes[l + 1];
            let w = self.weights[l].data();
            let mut next = self.biases[l].data().to_vec();
            for (i, &xi) in cur.iter().enumerate() {
                if xi == 0.0 {
                    continue;
                }
                let row = &w[i * out..(i + 1) * out];
                for (o, &wv) in next.iter_mut().zip(row) {
                    *o += xi * wv;
                }
            }
            if l + 1 < n || self.relu_last {
                for v in &mut next {
                    *v = v.max(0.0);
                }
            }
            cur = next;
        }
        cur
    }
}

impl Parameters for Mlp {
    fn params(&self) -> Vec<&Param> {
        self.weights
            .iter()
            .zip(&self.biases)
            .flat_map(|(w, b)| [w, b])
            .collect()
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        self.weights
            .iter_mut()
            .zip(self.biases.iter_mut())
            .flat_map(|(w, b)| [w, b])
            .collect()
    }
}
