//! Ensembles of independent MLPs of one shape, evaluated together as one batched product per
//! layer: SAC's twin critics are a two-member ensemble on a shared input; CSP's parameter
//! generator, bias generator and path selector are ensembles with one member per action
//! dimension (the authors' `EnsembleMLP`), and its log-std net is an ensemble of one member.

mod rows;

pub use rows::{Dense, LayerGrads, RowsGrads, RowsTape, Wanted, chain_backward, chain_forward};

use super::mlp::{MlpInit, layer_init};
use super::rng::Rng;
use super::{Device, Param, Parameters, Tensor, activation};
use rand::Rng as _;

/// `M` independent MLPs `in -> hidden... -> out` with ReLU between layers, evaluated together as
/// batched matrix products: layer `l` holds weights `[M, in, out]` and biases `[M, 1, out]`.
#[derive(Clone, Debug)]
pub struct Ensemble {
    members: usize,
    sizes: Vec<usize>,
    weights: Vec<Param>,
    biases: Vec<Param>,
}

impl Ensemble {
    /// A new ensemble initialised as the authors' `EnsembleMLP`: every layer `U(±1/sqrt(in))`
    /// for weights and biases (PyTorch's default `Linear` init), drawn layer by layer for all
    /// members; `last_bias` sets every last-layer bias to a constant (the selector's starts
    /// at 3).
    pub fn new(
        name: &str,
        members: usize,
        sizes: &[usize],
        last_bias: Option<f32>,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let layers = sizes.len() - 1;
        let values = (0..layers)
            .map(|l| {
                let (fan_in, fan_out) = (sizes[l], sizes[l + 1]);
                let bound = 1.0 / (fan_in as f32).sqrt();
                let w: Vec<f32> = (0..members * fan_in * fan_out)
                    .map(|_| rng.random_range(-bound..bound))
                    .collect();
                let b: Vec<f32> = match (l + 1 == layers, last_bias) {
                    (true, Some(v)) => vec![v; members * fan_out],
                    _ => (0..members * fan_out)
                        .map(|_| rng.random_range(-bound..bound))
                        .collect(),
                };
                (w, b)
            })
            .collect();
        Self::from_values(name, members, sizes, values, device)
    }

    /// A new ensemble whose member `k` gets the values an [`super::Mlp`] with `init` would get
    /// from the same random stream, member 0 drawn completely first (rlkit's critics).
    pub fn rlkit(
        name: &str,
        members: usize,
        sizes: &[usize],
        init: MlpInit,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let layers = sizes.len() - 1;
        let drawn: Vec<Vec<(Vec<f32>, Vec<f32>)>> = (0..members)
            .map(|_| {
                (0..layers)
                    .map(|l| layer_init(rng, sizes[l], sizes[l + 1], l + 1 == layers, init))
                    .collect()
            })
            .collect();
        let values = (0..layers)
            .map(|l| {
                let w = drawn.iter().flat_map(|m| m[l].0.iter().copied()).collect();
                let b = drawn.iter().flat_map(|m| m[l].1.iter().copied()).collect();
                (w, b)
            })
            .collect();
        Self::from_values(name, members, sizes, values, device)
    }

    /// The ensemble of per-layer `(weights, biases)`, every member's values one after another.
    fn from_values(
        name: &str,
        members: usize,
        sizes: &[usize],
        values: Vec<(Vec<f32>, Vec<f32>)>,
        device: &Device,
    ) -> Self {
        let (mut weights, mut biases) = (Vec::new(), Vec::new());
        for (l, (w, b)) in values.into_iter().enumerate() {
            let (fan_in, fan_out) = (sizes[l], sizes[l + 1]);
            let shape = vec![members, fan_in, fan_out];
            weights.push(Param::new(format!("{name}.w{l}"), shape, w, device));
            let shape = vec![members, 1, fan_out];
            biases.push(Param::new(format!("{name}.b{l}"), shape, b, device));
        }
        Self {
            members,
            sizes: sizes.to_vec(),
            weights,
            biases,
        }
    }

    /// Layer sizes, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Every member on the same input `x: [N, in]`: output `[M, N, out]` (the input broadcasts
    /// over the members, so it is not copied).
    pub fn forward_shared(&self, x: Tensor<2>, constant: bool) -> Tensor<3> {
        let [rows, cols] = x.dims();
        self.forward(x.reshape([1, rows, cols]), constant)
    }

    /// Output size of each member.
    pub fn out_dim(&self) -> usize {
        *self.sizes.last().unwrap_or(&0)
    }

    /// Batched forward: `x: [M, R, in]` (or `[1, R, in]`, shared) `-> [M, R, out]`; `constant`
    /// holds the weights fixed (frozen critics, targets).
    pub fn forward(&self, mut x: Tensor<3>, constant: bool) -> Tensor<3> {
        let n = self.weights.len();
        for l in 0..n {
            let (w, b) = if constant {
                (
                    self.weights[l].val_const::<3>(),
                    self.biases[l].val_const::<3>(),
                )
            } else {
                (self.weights[l].val::<3>(), self.biases[l].val::<3>())
            };
            x = x.matmul(w) + b;
            if l + 1 < n {
                x = activation::relu(x);
            }
        }
        x
    }

    /// Plain-Rust forward of member `m` on one input row.
    pub fn forward_row(&self, m: usize, x: &[f32]) -> Vec<f32> {
        let mut cur = x.to_vec();
        let n = self.weights.len();
        for l in 0..n {
            let (fi, fo) = (self.sizes[l], self.sizes[l + 1]);
            let w = &self.weights[l].data()[m * fi * fo..(m + 1) * fi * fo];
            let mut next = self.biases[l].data()[m * fo..(m + 1) * fo].to_vec();
            for (i, &xi) in cur.iter().enumerate() {
                for (o, &wv) in next.iter_mut().zip(&w[i * fo..(i + 1) * fo]) {
                    *o += xi * wv;
                }
            }
            if l + 1 < n {
                next.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            cur = next;
        }
        cur
    }

    /// Layer `l` of member `m`: its `[in, out]` weights (input-major) and `out` biases.
    pub fn member_layer(&self, m: usize, l: usize) -> (&[f32], &[f32]) {
        let (fi, fo) = (self.sizes[l], self.sizes[l + 1]);
        (
            &self.weights[l].data()[m * fi * fo..(m + 1) * fi * fo],
            &self.biases[l].data()[m * fo..(m + 1) * fo],
        )
    }

    /// Number of members.
    pub fn members(&self) -> usize {
        self.members
    }
}

impl Parameters for Ensemble {
    fn params(&self) -> Vec<&Param> {
        self.weights.iter().chain(&self.biases).collect()
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        self.weights
            .iter_mut()
            .chain(self.biases.iter_mut())
            .collect()
    }
}
