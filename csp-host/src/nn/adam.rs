//! Adam with PyTorch's update rule, on the plain values of [`Param`]s.

use super::{Gradients, NnError, Param};
use rayon::prelude::*;

/// Adam's hyper-parameters (PyTorch defaults apart from the learning rate).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Added to the bias-corrected root of the second moment.
    pub eps: f32,
}

impl AdamConfig {
    /// `lr` with `beta1 = 0.9`, `beta2 = 0.999`, `eps = 1e-8` (PyTorch's defaults).
    pub fn new(lr: f32) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// The moments of one parameter.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamSlot {
    /// Number of updates this parameter has had (PyTorch counts per parameter).
    pub step: u64,
    /// First moment.
    pub m: Vec<f32>,
    /// Second moment.
    pub v: Vec<f32>,
}

/// The optimiser state, for checkpoints.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamState {
    /// One slot per parameter, in the network's parameter order.
    pub slots: Vec<AdamSlot>,
}

/// Adam over a fixed list of parameters.
///
/// The update is PyTorch's: `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
/// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`. A parameter that the last
/// backward did not reach is skipped (its step count does not advance), as in PyTorch.
#[derive(Clone, Debug)]
pub struct Adam {
    config: AdamConfig,
    state: AdamState,
}

impl Adam {
    /// A fresh optimiser for parameters of the given sizes.
    pub fn new(config: AdamConfig, sizes: &[usize]) -> Self {
        let slots = sizes.iter().map(|&n| AdamSlot::new(n)).collect();
        Self {
            config,
            state: AdamState { slots },
        }
    }

    /// A fresh optimiser for these parameters.
    pub fn for_params(config: AdamConfig, params: &[&Param]) -> Self {
        let sizes: Vec<usize> = params.iter().map(|p| p.len()).collect();
        Self::new(config, &sizes)
    }

    /// The hyper-parameters.
    pub fn config(&self) -> AdamConfig {
        self.config
    }

    /// The state, for checkpoints.
    pub fn state(&self) -> &AdamState {
        &self.state
    }

    /// Restores a checkpointed state.
    pub fn load_state(&mut self, state: AdamState) -> Result<(), NnError> {
        let same = state.slots.len() == self.state.slots.len()
            && state
                .slots
                .iter()
                .zip(&self.state.slots)
                .all(|(a, b)| a.m.len() == b.m.len() && a.v.len() == b.v.len());
        if !same {
            return Err(NnError::Mismatch(
                "optimiser state has a different parameter layout".into(),
            ));
        }
        self.state = state;
        Ok(())
    }

    /// Reads the gradients of `params` from `grads`, optionally clips their global L2 norm to
    /// `max_norm` (PyTorch's `clip_grad_norm_`) and applies one Adam update. Returns the global
    /// gradient norm before clipping when `max_norm` is given (it is not computed otherwise).
    ///
    /// # Panics
    /// If `params` does not match the layout the optimiser was built for.
    pub fn step(
        &mut self,
        params: Vec<&mut Param>,
        grads: &Gradients,
        max_norm: Option<f32>,
    ) -> Option<f32> {
        let g: Vec<Option<Vec<f32>>> = params.iter().map(|p| p.grad(grads)).collect();
        self.step_with(params, g, max_norm)
    }

    /// [`Adam::step`] with gradients already read out (`None` = not reached).
    pub fn step_with(
        &mut self,
        params: Vec<&mut Param>,
        mut grads: Vec<Option<Vec<f32>>>,
        max_norm: Option<f32>,
    ) -> Option<f32> {
        assert_eq!(
            params.len(),
            self.state.slots.len(),
            "optimiser built for another network"
        );
        // Each parameter's sum of squares on its own task, then their sum in parameter order:
        // the bits of one sequential pass, at any thread count. A sequential sum waits on each
        // addition, so it is left out when nothing is clipped.
        let norm = max_norm.map(|_| {
            let per_param: Vec<f64> = grads
                .par_iter()
                .flatten()
                .map(|g| g.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>())
                .collect();
            per_param.iter().sum::<f64>().sqrt() as f32
        });
        let coef = max_norm
            .zip(norm)
            .map(|(max, norm)| max / (norm + 1e-6))
            .filter(|&coef| coef < 1.0);
        let c = self.config;
        // Every parameter's update is independent of the others'.
        params
            .into_par_iter()
            .zip(grads.par_iter_mut())
            .zip(self.state.slots.par_iter_mut())
            .for_each(|((p, g), slot)| {
                let Some(g) = g else { return };
                assert_eq!(g.len(), slot.m.len(), "gradient size of `{}`", p.name());
                if let Some(coef) = coef {
                    g.iter_mut().for_each(|x| *x *= coef);
                }
                slot.update(c, p.data_mut(), g);
            });
        norm
    }
}

impl AdamSlot {
    /// Fresh moments for a parameter of `len` values.
    pub fn new(len: usize) -> Self {
        Self {
            step: 0,
            m: vec![0.0; len],
            v: vec![0.0; len],
        }
    }

    /// One Adam update of `data` by the gradient `g` (PyTorch's rule, [`Adam`]).
    pub fn update(&mut self, c: AdamConfig, data: &mut [f32], g: &[f32]) {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2_sqrt = (1.0 - c.beta2.powi(t)).sqrt();
        let step_size = c.lr / bc1;
        // Zipped slices, no indices: the loop compiles to vector code (same IEEE results).
        let moments = self.m.iter_mut().zip(self.v.iter_mut());
        for ((x, &gi), (m, v)) in data.iter_mut().zip(g.iter()).zip(moments) {
            *m = c.beta1 * *m + (1.0 - c.beta1) * gi;
            *v = c.beta2 * *v + (1.0 - c.beta2) * gi * gi;
            *x -= step_size * *m / (v.sqrt() / bc2_sqrt + c.eps);
        }
    }
}
