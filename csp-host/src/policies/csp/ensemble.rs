//! Ensembles of small MLPs, one independent member per action dimension (the authors'
//! `EnsembleMLP`): the parameter generator, the bias generator and the path selector are each one
//! ensemble over z, and the neural log-std net is an ensemble of one member.

use crate::nn::rng::Rng;
use crate::nn::{Device, Param, Parameters, Tensor, activation};
use rand::Rng as _;

/// `M` independent MLPs `in -> hidden... -> out` with ReLU between layers, evaluated together as
/// batched matrix products. Every layer starts `U(±1/sqrt(in))` for weights and biases (the
/// authors' ensemble init and PyTorch's default `Linear` init); the last bias can be overridden
/// (the selector's starts at 3).
#[derive(Clone, Debug)]
pub struct Ensemble {
    members: usize,
    sizes: Vec<usize>,
    weights: Vec<Param>,
    biases: Vec<Param>,
}

impl Ensemble {
    /// A new ensemble; `last_bias` sets every last-layer bias to a constant.
    pub fn new(
        name: &str,
        members: usize,
        sizes: &[usize],
        last_bias: Option<f32>,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        let layers = sizes.len() - 1;
        for l in 0..layers {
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
            weights.push(Param::new(
                format!("{name}.w{l}"),
                vec![members, fan_in, fan_out],
                w,
                device,
            ));
            biases.push(Param::new(
                format!("{name}.b{l}"),
                vec![members, 1, fan_out],
                b,
                device,
            ));
        }
        Self {
            members,
            sizes: sizes.to_vec(),
            weights,
            biases,
        }
    }

    /// Output size of each member.
    pub fn out_dim(&self) -> usize {
        *self.sizes.last().unwrap_or(&0)
    }

    /// Batched forward: `x: [M, R, in] -> [M, R, out]`; `constant` holds the weights fixed.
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
