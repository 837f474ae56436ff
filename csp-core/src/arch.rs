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
//! Flat layout (docs/design.md section 2): the weight vector is `[W_1, ..., W_L, w_out]`, each
//! block row-major as (unit, input); the bias vector is `[b_1, ..., b_L, b_out]`. Input order is
//! `[s_0..s_{n-1}, layer-1 outputs, layer-2 outputs, ...]`.
//!
//! [`Arch::layers`], [`Arch::output_layer`] and [`Layer::nodes`] walk this layout: every
//! evaluator, the compiler and the trainer take from them which units feed which operator, which
//! slot each operator writes and where each layer's weights and biases lie, so the layout is
//! derived in one place.

use crate::ops::Op;
use core::iter::FusedIterator;
use core::ops::Range;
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

    /// Layer `l` with its offsets: an operator layer for `l < num_layers()`, the output layer for
    /// `l == num_layers()`, `None` beyond.
    pub fn layer(&self, l: usize) -> Option<Layer> {
        (l <= self.num_layers()).then(|| self.layer_at(l))
    }

    /// The operator layers in order (the output layer not included; see [`Arch::output_layer`]).
    pub fn layers(&self) -> Layers {
        Layers {
            arch: *self,
            next: 0..self.num_layers(),
        }
    }

    /// The output layer: one unit, no operators, after every operator layer.
    pub fn output_layer(&self) -> Layer {
        self.layer_at(self.num_layers())
    }

    // `l <= num_layers()`: built from the per-layer functions above, so both views agree.
    fn layer_at(&self, l: usize) -> Layer {
        let first_op = self.outputs_before(l);
        Layer {
            index: l,
            // The output layer has no operators: its one unit is the network output.
            ops: self.kind.layers().get(l).copied().unwrap_or(&[]),
            units: self.layer_units(l),
            input_dim: self.layer_input_dim(l),
            first_input_slot: self.input_slot(l, 0),
            weight_offset: self.weight_offset(l),
            bias_offset: self.bias_offset(l),
            first_op,
            first_output_slot: self.n_inputs() + first_op,
        }
    }
}

/// One layer of an [`Arch`] with where its parameters and values lie.
///
/// Unit `k` of the layer is `h_k = Σ_j W[weight_row(k)][j] · v[input_slot(j)] + b[bias_index(k)]`
/// over the value slots `v` of one evaluation; its operators ([`Layer::nodes`]) consume the units
/// in order and write consecutive slots from `first_output_slot`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    /// Layer number: `0..num_layers()` for operator layers, `num_layers()` for the output layer.
    pub index: usize,
    /// The operators in order; empty for the output layer.
    pub ops: &'static [Op],
    /// Linear units `U_l`: the operators' arities summed, 1 for the output layer.
    pub units: usize,
    /// Input size `D_l`.
    pub input_dim: usize,
    /// Value slot of input 0; the inputs are the `input_dim` consecutive slots from here.
    pub first_input_slot: usize,
    /// Offset of the layer's weight block (row-major as (unit, input)) in the flat weight vector.
    pub weight_offset: usize,
    /// Offset of the layer's biases in the flat bias vector.
    pub bias_offset: usize,
    /// Global index (over all layers) of the layer's first operator.
    pub first_op: usize,
    /// Value slot the first operator writes (`n_inputs() + first_op`).
    pub first_output_slot: usize,
}

impl Layer {
    /// Whether this is the output layer.
    pub const fn is_output(&self) -> bool {
        self.ops.is_empty()
    }

    /// The value slots of the layer's inputs, input 0 first.
    pub const fn input_slots(&self) -> Range<usize> {
        self.first_input_slot..self.first_input_slot + self.input_dim
    }

    /// Value slot of input `j`.
    pub const fn input_slot(&self, j: usize) -> usize {
        self.first_input_slot + j
    }

    /// Indices in the flat weight vector of unit `k`'s weights, input 0 first.
    pub const fn weight_row(&self, k: usize) -> Range<usize> {
        let start = self.weight_offset + k * self.input_dim;
        start..start + self.input_dim
    }

    /// Index in the flat bias vector of unit `k`'s bias.
    pub const fn bias_index(&self, k: usize) -> usize {
        self.bias_offset + k
    }

    /// The layer's operators in order, each with its units and output slot.
    pub fn nodes(&self) -> Nodes {
        Nodes {
            ops: self.ops,
            next: 0,
            unit: 0,
            first_op: self.first_op,
            first_output_slot: self.first_output_slot,
        }
    }
}

/// One operator of a [`Layer`]: which of the layer's units it consumes and where its value goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Node {
    /// The operator.
    pub op: Op,
    /// Global operator index over all layers, layer order (the value slot less `n_inputs()`).
    pub index: usize,
    /// The layer's unit holding the first argument; the `op.arity()` arguments are consecutive.
    pub first_unit: usize,
    /// Value slot the operator writes.
    pub output_slot: usize,
}

impl Node {
    /// The layer's units holding the arguments, in argument order.
    pub const fn units(&self) -> Range<usize> {
        self.first_unit..self.first_unit + self.op.arity()
    }
}

/// Iterator over an architecture's operator layers ([`Arch::layers`]), either way round.
#[derive(Clone, Debug)]
pub struct Layers {
    arch: Arch,
    next: Range<usize>,
}

impl Iterator for Layers {
    type Item = Layer;

    fn next(&mut self) -> Option<Layer> {
        self.next.next().map(|l| self.arch.layer_at(l))
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.next.size_hint()
    }
}

impl DoubleEndedIterator for Layers {
    fn next_back(&mut self) -> Option<Layer> {
        self.next.next_back().map(|l| self.arch.layer_at(l))
    }
}

impl ExactSizeIterator for Layers {}
impl FusedIterator for Layers {}

/// Iterator over a layer's operators ([`Layer::nodes`]).
#[derive(Clone, Debug)]
pub struct Nodes {
    ops: &'static [Op],
    next: usize,
    unit: usize,
    first_op: usize,
    first_output_slot: usize,
}

impl Iterator for Nodes {
    type Item = Node;

    fn next(&mut self) -> Option<Node> {
        let op = *self.ops.get(self.next)?;
        let node = Node {
            op,
            index: self.first_op + self.next,
            first_unit: self.unit,
            output_slot: self.first_output_slot + self.next,
        };
        self.next += 1;
        self.unit += op.arity();
        Some(node)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.ops.len().saturating_sub(self.next);
        (left, Some(left))
    }
}

impl ExactSizeIterator for Nodes {}
impl FusedIterator for Nodes {}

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
        // docs/design.md section 2, n = 11.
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

    fn all_layers(a: &Arch) -> impl Iterator<Item = Layer> {
        a.layers().chain(core::iter::once(a.output_layer()))
    }

    #[test]
    fn layers_agree_with_the_offset_functions() {
        for kind in ArchKind::ALL {
            for n in [1usize, 2, 4, 11, 17, MAX_INPUTS] {
                let a = Arch::new(kind, n).unwrap();
                assert_eq!(a.layers().len(), a.num_layers());
                for (l, layer) in all_layers(&a).enumerate() {
                    assert_eq!(a.layer(l), Some(layer));
                    assert_eq!(layer.index, l);
                    assert_eq!(layer.is_output(), l == a.num_layers());
                    let ops: &[Op] = if l == a.num_layers() {
                        &[]
                    } else {
                        a.layer_ops(l)
                    };
                    assert_eq!(layer.ops, ops);
                    assert_eq!(layer.units, a.layer_units(l));
                    assert_eq!(layer.input_dim, a.layer_input_dim(l));
                    assert_eq!(layer.weight_offset, a.weight_offset(l));
                    assert_eq!(layer.bias_offset, a.bias_offset(l));
                    assert_eq!(layer.first_op, a.outputs_before(l));
                    assert_eq!(layer.first_output_slot, n + a.outputs_before(l));
                    assert_eq!(layer.input_slots().len(), layer.input_dim);
                    for (j, s) in layer.input_slots().enumerate() {
                        assert_eq!(s, a.input_slot(l, j));
                        assert_eq!(layer.input_slot(j), s);
                    }
                    for k in 0..layer.units {
                        let row = layer.weight_row(k);
                        assert_eq!(row.start, a.weight_offset(l) + k * a.layer_input_dim(l));
                        assert_eq!(row.len(), layer.input_dim);
                        assert_eq!(layer.bias_index(k), a.bias_offset(l) + k);
                    }
                }
                assert_eq!(a.layer(a.num_layers()), Some(a.output_layer()));
                assert_eq!(a.layer(a.num_layers() + 1), None);
            }
        }
    }

    #[test]
    fn layers_tile_the_flat_vectors_and_nodes_the_slots() {
        for kind in ArchKind::ALL {
            for n in [1usize, 3, 8, MAX_INPUTS] {
                let a = Arch::new(kind, n).unwrap();
                let (mut w, mut b, mut slot, mut op) = (0, 0, n, 0);
                for layer in all_layers(&a) {
                    // Inputs are slots already written: observations or earlier outputs.
                    assert!(layer.input_slots().end <= layer.first_output_slot);
                    for k in 0..layer.units {
                        assert_eq!(layer.weight_row(k).start, w);
                        w = layer.weight_row(k).end;
                        assert_eq!(layer.bias_index(k), b);
                        b += 1;
                    }
                    let mut unit = 0;
                    assert_eq!(layer.nodes().len(), layer.ops.len());
                    for (i, node) in layer.nodes().enumerate() {
                        assert_eq!(node.op, layer.ops[i]);
                        assert_eq!(node.output_slot, slot, "output slots are consecutive");
                        assert_eq!(node.index, op);
                        assert_eq!(node.output_slot - n, node.index);
                        assert_eq!(node.first_unit, unit, "units are consumed in order");
                        assert_eq!(node.units().len(), node.op.arity());
                        unit = node.units().end;
                        slot += 1;
                        op += 1;
                    }
                    if !layer.is_output() {
                        assert_eq!(unit, layer.units, "the operators use every unit");
                    }
                    assert!(layer.units <= MAX_LAYER_UNITS);
                }
                assert_eq!(
                    (w, b, slot, op),
                    (a.num_weights(), a.num_biases(), a.num_slots(), a.num_ops())
                );
            }
        }
    }

    #[test]
    fn layers_run_backwards() {
        for kind in ArchKind::ALL {
            let a = Arch::new(kind, 5).unwrap();
            let mut back = a.layers().rev();
            for layer in (0..a.num_layers()).rev() {
                assert_eq!(back.next(), a.layer(layer));
            }
            assert_eq!(back.next(), None);
            assert_eq!(a.output_layer().nodes().next(), None);
        }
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
