//! The thin seam over `burn`: tensor and device aliases, parameters, MLPs with the rlkit
//! initialisation, Adam, and seeded random numbers.
//!
//! Every `burn::` path of the crate lives in this folder, so an upgrade of burn stays local. Other
//! modules use [`Tensor`], [`Device`], [`Gradients`] and the functions re-exported here.
//!
//! # Parameters
//! A [`Param`] keeps its values twice: as a `Vec<f32>` (the authoritative copy, which the
//! optimiser updates, checkpoints save and the plain-Rust inference path reads) and as a flat
//! rank-1 leaf tensor on the autodiff device (made on first use after each change of the values),
//! which a training forward reshapes to the shape it needs. That keeps optimiser state, soft target updates and
//! checkpoints plain Rust, exactly reproducible, and independent of burn's record formats.
//!
//! # Backend
//! burn 0.22 selects backends at run time through its `Device`; the `flex` feature provides the
//! pure-Rust CPU backend (`Device::flex()`, matrix products through the `gemm` crate) and
//! `autodiff` the gradient decorator (`Device::flex().autodiff()`), which [`train_device`] returns.
//! Tensors moved to the inner device ([`Tensor::inner`]) skip the autodiff bookkeeping: the target
//! critics, rollouts and the frozen critics of the policy loss use that.

mod adam;
mod ensemble;
mod mlp;
pub mod rng;

pub use adam::{Adam, AdamConfig, AdamSlot, AdamState};
pub use ensemble::{
    Dense, Ensemble, LayerGrads, RowsGrads, RowsTape, Wanted, chain_backward, chain_forward,
};
pub use mlp::{Mlp, MlpInit};
use std::sync::OnceLock;

/// A tensor of rank `D` (float, on whatever device it was created on).
pub type Tensor<const D: usize> = burn::tensor::Tensor<D>;
/// An integer tensor of rank `D`.
pub type IntTensor<const D: usize> = burn::tensor::Tensor<D, burn::tensor::Int>;
/// A boolean tensor of rank `D`.
pub type BoolTensor<const D: usize> = burn::tensor::Tensor<D, burn::tensor::Bool>;
/// The device handle (backend selection happens at run time in burn 0.22).
pub type Device = burn::tensor::Device;
/// Gradients returned by [`Tensor::backward`].
pub type Gradients = burn::tensor::Gradients;

/// Element-wise activations, re-exported so that model code does not import burn.
pub mod activation {
    pub use burn::tensor::activation::{log_sigmoid, relu, sigmoid, softplus};
}

/// The CPU device with autodiff used for training: burn's `flex` backend (pure Rust; large
/// products split across the threads of the rayon pool the call runs in), decorated with
/// `autodiff`.
pub fn train_device() -> Device {
    Device::flex().autodiff()
}

/// The same CPU backend without autodiff, for inference.
pub fn infer_device() -> Device {
    Device::flex()
}

/// Builds a rank-2 float tensor `[rows, cols]` from row-major values.
pub fn tensor2(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    debug_assert_eq!(values.len(), rows * cols);
    Tensor::from_data(burn::tensor::TensorData::new(values, [rows, cols]), device)
}

/// Builds a rank-3 float tensor `[a, b, c]` from row-major values.
pub fn tensor3(values: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
    debug_assert_eq!(values.len(), shape.iter().product::<usize>());
    Tensor::from_data(burn::tensor::TensorData::new(values, shape), device)
}

/// Builds a rank-1 float tensor.
pub fn tensor1(values: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = values.len();
    Tensor::from_data(burn::tensor::TensorData::new(values, [n]), device)
}

/// Reads a tensor's values back in row-major order.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("float tensors of this crate are f32")
}

/// Reads a scalar (any tensor with one element).
pub fn to_scalar<const D: usize>(t: Tensor<D>) -> f32 {
    let v = to_vec(t);
    debug_assert_eq!(v.len(), 1);
    v[0]
}

/// One trainable parameter: named, shaped, and kept both as plain values and as a leaf tensor.
///
/// The leaf is made from the values when a graph first asks for it ([`Param::val`]) and dropped
/// when the values change: the networks that train on plain buffers (the critics, CSP's and
/// PEARL's policies) never pay for a tensor copy of every parameter at every update.
#[derive(Clone, Debug)]
pub struct Param {
    name: String,
    shape: Vec<usize>,
    data: Vec<f32>,
    device: Device,
    leaf: OnceLock<Tensor<1>>,
}

impl Param {
    /// A parameter with the given values on `device` (usually [`train_device`]).
    ///
    /// # Panics
    /// If `data.len()` is not the product of `shape`.
    pub fn new(
        name: impl Into<String>,
        shape: Vec<usize>,
        data: Vec<f32>,
        device: &Device,
    ) -> Self {
        assert_eq!(
            data.len(),
            shape.iter().product::<usize>(),
            "parameter size does not match its shape"
        );
        Self {
            name: name.into(),
            shape,
            data,
            device: device.clone(),
            leaf: OnceLock::new(),
        }
    }

    /// The leaf tensor of the current values, made on first use.
    fn leaf(&self) -> &Tensor<1> {
        self.leaf
            .get_or_init(|| Self::make_leaf(&self.data, &self.device))
    }

    fn make_leaf(data: &[f32], device: &Device) -> Tensor<1> {
        let t = tensor1(data.to_vec(), device);
        if device.is_autodiff() {
            t.require_grad()
        } else {
            t
        }
    }

    /// The parameter's name (unique within its network, used in checkpoints).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The logical shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the parameter holds no values.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The values, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Replaces the values (same length); the leaf tensor follows them.
    ///
    /// # Panics
    /// If the length differs.
    pub fn set_data(&mut self, data: Vec<f32>) {
        assert_eq!(
            data.len(),
            self.data.len(),
            "parameter `{}` changes size",
            self.name
        );
        self.data = data;
        self.leaf = OnceLock::new();
    }

    /// Mutable access to the values. The leaf tensor of the old values is dropped: the next
    /// graph use makes one from the new values.
    pub fn data_mut(&mut self) -> &mut [f32] {
        self.leaf = OnceLock::new();
        &mut self.data
    }

    /// The parameter as a tensor of rank `D` that records gradients (training forward).
    ///
    /// # Panics
    /// If `D` does not match the parameter's rank.
    pub fn val<const D: usize>(&self) -> Tensor<D> {
        self.leaf().clone().reshape(self.dims::<D>())
    }

    /// The parameter as a constant of rank `D`: no autodiff bookkeeping, no gradient (target
    /// networks, frozen critics, batched inference).
    pub fn val_const<const D: usize>(&self) -> Tensor<D> {
        self.leaf().clone().inner().reshape(self.dims::<D>())
    }

    fn dims<const D: usize>(&self) -> [usize; D] {
        assert_eq!(
            self.shape.len(),
            D,
            "parameter `{}` has rank {}, not {D}",
            self.name,
            self.shape.len()
        );
        let mut dims = [0; D];
        dims.copy_from_slice(&self.shape);
        dims
    }

    /// This parameter's gradient in `grads`, if the last backward reached it.
    pub fn grad(&self, grads: &Gradients) -> Option<Vec<f32>> {
        // A leaf no graph has used since the last update received no gradient.
        self.leaf.get()?.grad(grads).map(to_vec)
    }
}

/// Something that owns trainable parameters in a fixed order.
///
/// The order is part of the checkpoint format and of the optimiser state: it must not depend on
/// anything but the network's configuration.
pub trait Parameters {
    /// The parameters, in a fixed order.
    fn params(&self) -> Vec<&Param>;
    /// The same parameters, mutably, in the same order.
    fn params_mut(&mut self) -> Vec<&mut Param>;

    /// Total number of scalar parameters.
    fn num_params(&self) -> usize {
        self.params().iter().map(|p| p.len()).sum()
    }

    /// Copies all parameter values into a named snapshot (for checkpoints).
    fn snapshot(&self) -> Vec<NamedValues> {
        self.params()
            .iter()
            .map(|p| NamedValues {
                name: p.name.clone(),
                values: p.data.clone(),
            })
            .collect()
    }

    /// Restores the values of [`Parameters::snapshot`].
    fn restore(&mut self, snap: &[NamedValues]) -> Result<(), NnError> {
        let mut params = self.params_mut();
        if params.len() != snap.len() {
            return Err(NnError::Mismatch(format!(
                "checkpoint has {} parameters, the network {}",
                snap.len(),
                params.len()
            )));
        }
        for (p, s) in params.iter_mut().zip(snap) {
            if p.name != s.name || p.data.len() != s.values.len() {
                return Err(NnError::Mismatch(format!(
                    "parameter `{}` ({} values) does not match checkpoint entry `{}` ({} values)",
                    p.name,
                    p.data.len(),
                    s.name,
                    s.values.len()
                )));
            }
            p.set_data(s.values.clone());
        }
        Ok(())
    }
}

/// A parameter's values with its name, as checkpoints store them.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NamedValues {
    /// Parameter name.
    pub name: String,
    /// Values, row-major.
    pub values: Vec<f32>,
}

/// Errors of the nn layer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NnError {
    /// A checkpoint or state does not fit the network.
    #[error("state does not fit the network: {0}")]
    Mismatch(String),
}

/// Polyak averaging `target = (1 - tau) target + tau source`, parameter by parameter.
///
/// # Panics
/// If the two networks have different layouts.
pub fn soft_update(target: &mut dyn Parameters, source: &dyn Parameters, tau: f32) {
    let src = source.params();
    let mut dst = target.params_mut();
    assert_eq!(
        src.len(),
        dst.len(),
        "soft update between different networks"
    );
    for (d, s) in dst.iter_mut().zip(src) {
        assert_eq!(d.len(), s.len(), "soft update between different networks");
        for (x, y) in d.data_mut().iter_mut().zip(s.data()) {
            *x = (1.0 - tau) * *x + tau * y;
        }
    }
}

/// Copies all values from `source` into `target` (same layout).
pub fn hard_update(target: &mut dyn Parameters, source: &dyn Parameters) {
    soft_update(target, source, 1.0);
}

/// Row-wise concatenation of rank-2 tensors along the feature axis.
pub fn cat_features(parts: Vec<Tensor<2>>) -> Tensor<2> {
    Tensor::cat(parts, 1)
}

/// Runs `f` on a worker of a new rayon pool of `threads` threads: the tests that compare
/// thread counts.
#[cfg(test)]
pub(crate) fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}

#[cfg(test)]
mod grad_tests {
    use super::*;

    /// Gradients reach the input through constant weights, and only the input.
    #[test]
    fn input_gradient_through_constant_weights() {
        let dev = train_device();
        let mut r = rng::seeded(0, 0);
        let m = Ensemble::rlkit(
            "q",
            2,
            &[3, 8, 1],
            MlpInit {
                last_w: 0.5,
                last_b: 0.0,
            },
            &mut r,
            &dev,
        );
        let xv = vec![0.3f32, -0.2, 0.5];
        let x = tensor2(xv.clone(), 1, 3, &dev).require_grad();
        let out = m.forward_shared(x.clone(), true).sum();
        let g = out.backward();
        let gx = to_vec(x.grad(&g).expect("input gradient"));
        assert!(m.params().iter().all(|p| p.grad(&g).is_none()));
        let f = |v: Vec<f32>| {
            to_vec(
                m.forward_shared(tensor2(v, 1, 3, &infer_device()), true)
                    .sum(),
            )[0]
        };
        for i in 0..3 {
            let (mut a, mut b) = (xv.clone(), xv.clone());
            a[i] += 1e-3;
            b[i] -= 1e-3;
            let fd = (f(a) - f(b)) / 2e-3;
            assert!((fd - gx[i]).abs() < 1e-3, "d/dx{i}: {fd} vs {}", gx[i]);
        }
    }
}
