//! Symbolic-network architectures: layers of operators, how each layer is connected, and the flat
//! weight and bias layout the parameter generator fills.
//!
//! One independent network per action dimension. Layer `l` has `O_l` operators consuming
//! `U_l = Σ arity` linear units; unit `k` of layer `l` is `h = W_l[k, :] · x + b_l[k]`, where `x` is
//! the layer's input:
//! - **dense**: the observation and every earlier layer's outputs, `D_l = n + Σ_{k<l} O_k`;
//! - **plain**: the previous layer's outputs only (the observation for layer 1).
//!
//! The output is `w_out · x_out + b_out`, with `x_out` the dense input after the last layer (dense)
//! or the last layer's outputs (plain).
//!
//! Flat layout (csp-reference.md section 2.3): the weight vector is `[W_1, ..., W_L, w_out]`, each
//! block row-major as (unit, input); the bias vector is `[b_1, ..., b_L, b_out]`. Input order is
//! `[s_0..s_{n-1}, layer-1 outputs, layer-2 outputs, ...]`.

use crate::ops::Op;
use serde::{Deserialize, Serialize};

/// Largest observation size an architecture accepts.
pub const MAX_INPUTS: usize = 32;
/// Largest number of operators over all layers of one network.
pub const MAX_OPS: usize = 64;
/// Value slots of one network evaluation: the inputs and every operator output.
pub const MAX_SLOTS: usize = MAX_INPUTS + MAX_OPS;
/// Largest number of linear units in one layer.
pub const MAX_LAYER_UNITS: usize = 16;

use Op::{Cos, Div, Exp, Identity as Id, IfElse as If, Log, Mul, Relu, Sin, Tanh};

const ARCH0: &[&[Op]] = &[
    &[Mul, Mul, Mul],
    &[Mul, Mul, Mul],
    &[Div, Div, Div],
    &[Log, Exp, Sin, Sin, Sin, Cos, Cos, Cos],
    &[Mul, Div, Log, Exp],
    &[Mul, Div, Log, Exp],
];
const ARCH1: &[&[Op]] = &[
    &[Mul, Mul, Mul, If],
    &[Mul, Mul, Mul, If],
    &[Div, Div, Div, If],
    &[Log, Exp, Sin, Sin, Sin, Cos, Cos, Cos, If],
    &[Mul, Div, Log, Exp, If],
];
// Arch 0's layer widths with the library dealt out in turn, so no operator has a preferred depth.
const DENSE_UNARRANGED: &[&[Op]] = &[
    &[Mul, Div, Log],
    &[Exp, Sin, Cos],
    &[Mul, Div, Log],
    &[Exp, Sin, Cos, Mul, Div, Log, Exp, Sin],
    &[Cos, Mul, Div, Log],
    &[Exp, Sin, Cos, Mul],
];
// Arch 0's operators with four identities per layer to carry values past each layer.
const PLAIN: &[&[Op]] = &[
    &[Mul, Mul, Mul, Id, Id, Id, Id],
    &[Mul, Mul, Mul, Id, Id, Id, Id],
    &[Div, Div, Div, Id, Id, Id, Id],
    &[Log, Exp, Sin, Sin, Sin, Cos, Cos, Cos, Id, Id, Id, Id],
    &[Mul, Div, Log, Exp, Id, Id, Id, Id],
    &[Mul, Div, Log, Exp, Id, Id, Id, Id],
];
const TANH_ONLY: &[&[Op]] = &[
    &[Tanh, Tanh, Tanh],
    &[Tanh, Tanh, Tanh],
    &[Tanh, Tanh, Tanh],
    &[Tanh, Tanh, Tanh, Tanh, Tanh, Tanh, Tanh, Tanh],
    &[Tanh, Tanh, Tanh, Tanh],
    &[Tanh, Tanh, Tanh, Tanh],
];
const RELU_ONLY: &[&[Op]] = &[
    &[Relu, Relu, Relu],
    &[Relu, Relu, Relu],
    &[Relu, Relu, Relu],
    &[Relu, Relu, Relu, Relu, Relu, Relu, Relu, Relu],
    &[Relu, Relu, Relu, Relu],
    &[Relu, Relu, Relu, Relu],
];

/// The layouts the project ships: the authors' two arranged dense layouts and the paper's
/// Figure 6 ablations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum ArchKind {
    /// The authors' `arch_index 0`, used for every task: 6 layers, W = 39n + 379, B = 39.
    Arranged0 = 0,
    /// The authors' `arch_index 1`: 5 layers with an `ifelse` each, W = 48n + 455, B = 48.
    Arranged1 = 1,
    /// Dense, with arch 0's layer widths but the operators dealt out in turn (no arrangement).
    DenseUnarranged = 2,
    /// Plain: each layer sees only the previous one; four identities per layer carry values.
    Plain = 3,
    /// Arch 0's dense layout with every operator replaced by tanh.
    TanhOnly = 4,
    /// Arch 0's dense layout with every operator replaced by relu.
    ReluOnly = 5,
}

/// How layers are wired.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Connectivity {
    /// Every layer sees the observation and all earlier outputs.
    Dense,
    /// Every layer sees only the previous layer's outputs.
    Plain,
}

impl ArchKind {
    /// Every kind, in index order.
    pub const ALL: [ArchKind; 6] = [
        ArchKind::Arranged0,
        ArchKind::Arranged1,
        ArchKind::DenseUnarranged,
        ArchKind::Plain,
        ArchKind::TanhOnly,
        ArchKind::ReluOnly,
    ];

    /// The kind with index `i`, if any.
    pub const fn from_index(i: u8) -> Option<ArchKind> {
        if (i as usize) < Self::ALL.len() {
            Some(Self::ALL[i as usize])
        } else {
            None
        }
    }

    /// The name the CLI and presets use.
    pub const fn name(self) -> &'static str {
        match self {
            ArchKind::Arranged0 => "arch0",
            ArchKind::Arranged1 => "arch1",
            ArchKind::DenseUnarranged => "dense",
            ArchKind::Plain => "plain",
            ArchKind::TanhOnly => "tanh",
            ArchKind::ReluOnly => "relu",
        }
    }

    /// The kind named `name` (see [`ArchKind::name`]).
    pub fn from_name(name: &str) -> Option<ArchKind> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The operator table, one slice per layer.
    pub const fn layers(self) -> &'static [&'static [Op]] {
        match self {
            ArchKind::Arranged0 => ARCH0,
            ArchKind::Arranged1 => ARCH1,
            ArchKind::DenseUnarranged => DENSE_UNARRANGED,
            ArchKind::Plain => PLAIN,
            ArchKind::TanhOnly => TANH_ONLY,
            ArchKind::ReluOnly => RELU_ONLY,
        }
    }

    /// How the layers are wired.
    pub const fn connectivity(self) -> Connectivity {
        match self {
            ArchKind::Plain => Connectivity::Plain,
            _ => Connectivity::Dense,
        }
    }
}

/// Why an architecture cannot be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ArchError {
    /// The observation size is 0 or above [`MAX_INPUTS`].
    InputCount,
}

impl core::fmt::Display for ArchError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ArchError::InputCount => write!(f, "observation size must be 1..={MAX_INPUTS}"),
        }
    }
}

impl core::error::Error for ArchError {}

/// An architecture for one observation size: the network of every action dimension.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Arch {
    kind: ArchKind,
    n_inputs: u8,
}

impl Arch {
    /// Arch 0 for a single input: the header of an empty bank.
    pub const EMPTY: Arch = Arch {
        kind: ArchKind::Arranged0,
        n_inputs: 1,
    };

    /// The architecture `kind` for observations of `n_inputs` values.
    pub const fn new(kind: ArchKind, n_inputs: usize) -> Result<Self, ArchError> {
        if n_inputs == 0 || n_inputs > MAX_INPUTS {
            return Err(ArchError::InputCount);
        }
        Ok(Self {
            kind,
            n_inputs: n_inputs as u8,
        })
    }

    /// The layout kind.
    pub const fn kind(&self) -> ArchKind {
        self.kind
    }

    /// Observation size n.
    pub const fn n_inputs(&self) -> usize {
        self.n_inputs as usize
    }

    /// Number of operator layers (the output layer not counted).
    pub const fn num_layers(&self) -> usize {
        self.kind.layers().len()
    }

    /// Operators of layer `l` (0-based).
    pub fn layer_ops(&self, l: usize) -> &'static [Op] {
        self.kind.layers()[l]
    }

    /// Linear units of layer `l`, or 1 for the output layer `l == num_layers()`.
    pub fn layer_units(&self, l: usize) -> usize {
        if l == self.num_layers() {
            1
        } else {
            self.layer_ops(l).iter().map(|o| o.arity()).sum()
        }
    }

    /// Operator outputs of all layers before layer `l`.
    pub fn outputs_before(&self, l: usize) -> usize {
        self.kind.layers()[..l].iter().map(|ops| ops.len()).sum()
    }

    /// Total operators over all layers.
    pub fn num_ops(&self) -> usize {
        self.outputs_before(self.num_layers())
    }

    /// Value slots one evaluation uses: inputs, then every operator output in layer order.
    pub fn num_slots(&self) -> usize {
        self.n_inputs() + self.num_ops()
    }

    /// Input size of layer `l` (the output layer is `l == num_layers()`).
    pub fn layer_input_dim(&self, l: usize) -> usize {
        match self.kind.connectivity() {
            Connectivity::Dense => self.n_inputs() + self.outputs_before(l),
            Connectivity::Plain if l == 0 => self.n_inputs(),
            Connectivity::Plain => self.layer_ops(l - 1).len(),
        }
    }

    /// Global value slot of input `j` of layer `l`.
    pub fn input_slot(&self, l: usize, j: usize) -> usize {
        match self.kind.connectivity() {
            Connectivity::Dense => j,
            Connectivity::Plain if l == 0 => j,
            Connectivity::Plain => self.n_inputs() + self.outputs_before(l - 1) + j,
        }
    }

    /// Offset of layer `l`'s block in the flat weight vector.
    pub fn weight_offset(&self, l: usize) -> usize {
        (0..l)
            .map(|k| self.layer_units(k) * self.layer_input_dim(k))
            .sum()
    }

    /// Offset of layer `l`'s biases in the flat bias vector.
    pub fn bias_offset(&self, l: usize) -> usize {
        (0..l).map(|k| self.layer_units(k)).sum()
    }

    /// W: masked weights per action dimension.
    pub fn num_weights(&self) -> usize {
        self.weight_offset(self.num_layers() + 1)
    }

    /// B: biases per action dimension (never masked).
    pub fn num_biases(&self) -> usize {
        self.bias_offset(self.num_layers() + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_counts() {
        for n in [1usize, 4, 8, 11, 17, 20, 32] {
            let a0 = Arch::new(ArchKind::Arranged0, n).unwrap();
            assert_eq!(a0.num_weights(), 39 * n + 379);
            assert_eq!(a0.num_biases(), 39);
            let a1 = Arch::new(ArchKind::Arranged1, n).unwrap();
            assert_eq!(a1.num_weights(), 48 * n + 455);
            assert_eq!(a1.num_biases(), 48);
        }
        let w = |n| Arch::new(ArchKind::Arranged0, n).unwrap().num_weights();
        assert_eq!(
            [w(4), w(8), w(11), w(17), w(20)],
            [535, 691, 808, 1042, 1159]
        );
    }

    #[test]
    fn hopper_offsets() {
        // csp-reference.md 2.3, n = 11.
        let a = Arch::new(ArchKind::Arranged0, 11).unwrap();
        let offs: [usize; 7] = core::array::from_fn(|l| a.weight_offset(l));
        assert_eq!(offs, [0, 66, 150, 252, 412, 580, 772]);
        assert_eq!(a.num_weights(), 808);
        assert_eq!(a.bias_offset(6), 38);
    }

    #[test]
    fn ablations_fit_capacities() {
        for kind in ArchKind::ALL {
            let a = Arch::new(kind, MAX_INPUTS).unwrap();
            assert!(a.num_ops() <= MAX_OPS);
            for l in 0..a.num_layers() {
                assert!(a.layer_units(l) <= MAX_LAYER_UNITS);
            }
            assert_eq!(ArchKind::from_name(kind.name()), Some(kind));
            assert_eq!(ArchKind::from_index(kind as u8), Some(kind));
        }
        let p = Arch::new(ArchKind::Plain, 4).unwrap();
        assert_eq!(p.layer_input_dim(0), 4);
        assert_eq!(p.layer_input_dim(1), 7);
        assert_eq!(p.layer_input_dim(6), 8);
        assert_eq!(p.input_slot(1, 0), 4);
        assert_eq!(p.input_slot(6, 0), 4 + p.outputs_before(5));
    }

    #[test]
    fn rejects_bad_sizes() {
        assert_eq!(
            Arch::new(ArchKind::Arranged0, 0),
            Err(ArchError::InputCount)
        );
        assert_eq!(
            Arch::new(ArchKind::Arranged0, MAX_INPUTS + 1),
            Err(ArchError::InputCount)
        );
    }
}
