//! The symbolic network in batch form with autograd, built from csp-core's architecture
//! description (one definition of each layout for host and device).
//!
//! Every action dimension's network has the same structure, so the batch axis carries
//! `samples x tasks x action dims` networks at once: layer `l` is one batched product
//! `x_l [N, B, D_l] @ W_l^T [N, D_l, U_l] + b_l [N, 1, U_l]`, followed by the safe operators on
//! column slices. The operators and penalties are the forms of `csp_core::ops`.
//!
//! The operators of a layer run as one fused step (`layer_ops`): their values, their
//! derivatives and their penalties' derivatives are computed row by row in plain Rust from
//! csp-core's definitions, and enter the graph as `o + ((h - h') * D) S`, where `h'` is `h`
//! detached, `D` holds each unit's derivative and `S` sends each unit to its operator. The
//! correction is exactly zero in value, and its gradient is the chain rule through every
//! operator, so the graph has a handful of nodes per layer instead of several per unit. The
//! graph form built from burn's element-wise ops (`forward_graph`, tests only) is the
//! reference it is checked against.

#[cfg(test)]
use crate::nn::{BoolTensor, activation};
use crate::nn::{Tensor, tensor1, tensor3, to_vec};
use csp_core::arch::{Arch, Connectivity, Layer};
#[cfg(test)]
use csp_core::ops::{self, Op};

/// Output of one batched forward.
pub struct SymbolicOutput {
    /// The network output (pre-squash mean), `[N, B, 1]`.
    pub output: Tensor<3>,
    /// Sum over all operators of the mean over all `N x B` rows of their penalty terms
    /// (docs/design.md section 3), a one-element tensor.
    pub penalty: Tensor<1>,
}

#[cfg(test)]
fn relu(x: Tensor<3>) -> Tensor<3> {
    activation::relu(x)
}

#[cfg(test)]
fn below(x: &Tensor<3>, bound: f32) -> BoolTensor<3> {
    x.clone().lower_elem(bound)
}

/// Applies `op` to its unit columns `args` (each `[N, B, 1]`) with burn's element-wise ops;
/// returns the output and, when asked, the penalty's per-row values.
#[cfg(test)]
fn apply(op: Op, args: &[Tensor<3>], with_penalty: bool) -> (Tensor<3>, Option<Tensor<3>>) {
    let a = || args[0].clone();
    let b = || args[1].clone();
    let m = ops::MUL_BOUND;
    match op {
        Op::Mul => {
            let out = a().clamp(-m, m) * b().clamp(-m, m);
            let pen = with_penalty.then(|| {
                relu(a().neg().sub_scalar(m))
                    + relu(a().sub_scalar(m))
                    + relu(b().neg().sub_scalar(m))
                    + relu(b().sub_scalar(m))
            });
            (out, pen)
        }
        Op::Div => {
            // The denominator is raised to the bound first so that gradients stay finite, then the
            // output is zeroed there (as the authors do).
            let small = below(&b(), ops::DIV_BOUND);
            let safe_b = b().mask_fill(small.clone(), ops::DIV_BOUND);
            let out = (a() / safe_b).mask_fill(small, 0.0);
            let pen = with_penalty.then(|| relu(b().neg().add_scalar(ops::DIV_BOUND)));
            (out, pen)
        }
        Op::Log => {
            let out = a().clamp_min(ops::LOG_BOUND).log();
            let pen = with_penalty.then(|| relu(a().neg().add_scalar(ops::LOG_BOUND)));
            (out, pen)
        }
        Op::Exp => {
            let out = a().clamp(ops::EXP_MIN, ops::EXP_MAX).exp();
            let pen = with_penalty.then(|| {
                relu(a().neg().add_scalar(ops::EXP_MIN)) + relu(a().sub_scalar(ops::EXP_MAX))
            });
            (out, pen)
        }
        Op::Sin => (a().sin(), None),
        Op::Cos => (a().cos(), None),
        Op::Identity => (a(), None),
        Op::Tanh => (a().tanh(), None),
        Op::Relu => (relu(a()), None),
        Op::IfElse => {
            let s = activation::sigmoid(a());
            let out = s.clone() * b() + s.neg().add_scalar(1.0) * args[2].clone();
            (out, None)
        }
    }
}

/// The operators of `layer` on its units `h: [N, B, U]`: their outputs `[N, B, V]` and, when
/// `train`, the sum over operators of the mean over rows of their penalties, both with the
/// gradients of csp-core's forms (see the module docs).
pub(super) fn layer_ops(
    layer: &Layer,
    h: Tensor<3>,
    train: bool,
) -> (Tensor<3>, Option<Tensor<1>>) {
    let [nets, rows, units] = h.dims();
    let device = h.device();
    let nodes: Vec<_> = layer.nodes().collect();
    let v = nodes.len();
    let values = to_vec(h.clone().detach());
    let n = nets * rows;
    let mut out = vec![0.0f32; n * v];
    let (mut d, mut p) = if train {
        (vec![0.0f32; n * units], vec![0.0f32; n * units])
    } else {
        (Vec::new(), Vec::new())
    };
    // Per-row penalty sums, added up in row order afterwards (one summation order always).
    let mut row_penalty = vec![0.0f64; if train { n } else { 0 }];
    for r in 0..n {
        let x = &values[r * units..(r + 1) * units];
        for (j, node) in nodes.iter().enumerate() {
            let args = &x[node.units()];
            out[r * v + j] = node.op.apply(args);
            if train {
                let (g, pg) = (node.op.apply_grad(args), node.op.penalty_grad(args));
                for (i, u) in node.units().enumerate() {
                    d[r * units + u] = g[i];
                    p[r * units + u] = pg[i];
                }
                row_penalty[r] += f64::from(node.op.penalty(args));
            }
        }
    }
    let out = tensor3(out, [nets, rows, v], &device);
    if !train {
        return (out, None);
    }
    // `S [1, U, V]`: unit u feeds operator j.
    let mut assign = vec![0.0f32; units * v];
    for (j, node) in nodes.iter().enumerate() {
        for u in node.units() {
            assign[u * v + j] = 1.0;
        }
    }
    let assign = tensor3(assign, [1, units, v], &device);
    // The penalty's mean is over all rows; its derivative carries the same 1 / n.
    let scale = 1.0 / n as f32;
    p.iter_mut().for_each(|x| *x *= scale);
    let penalty_value = (row_penalty.iter().sum::<f64>() / n as f64) as f32;
    let delta = h.clone() - h.detach();
    let d = tensor3(d, [nets, rows, units], &device);
    let p = tensor3(p, [nets, rows, units], &device);
    let out = out + (delta.clone() * d).matmul(assign);
    let penalty = tensor1(vec![penalty_value], &device) + (delta * p).sum();
    (out, Some(penalty))
}

/// `x [N, B, D_l] @ W_l^T + b_l` for `layer`, its weights and biases read from the flat `w: [N, W]`
/// and `b: [N, Bn]`.
fn linear(layer: &Layer, x: Tensor<3>, w: &Tensor<2>, b: &Tensor<2>) -> Tensor<3> {
    let [nets, _, _] = x.dims();
    let (d, u) = (layer.input_dim, layer.units);
    let wl: Tensor<3> = w
        .clone()
        .narrow(1, layer.weight_offset, u * d)
        .reshape([nets, u, d])
        .swap_dims(1, 2);
    let bl: Tensor<3> = b
        .clone()
        .narrow(1, layer.bias_offset, u)
        .reshape([nets, 1, u]);
    x.matmul(wl) + bl
}

/// The input of the next layer: every earlier value (dense) or the last layer's (plain).
fn layer_input(arch: &Arch, parts: &[Tensor<3>]) -> Tensor<3> {
    match arch.kind().connectivity() {
        Connectivity::Dense => Tensor::cat(parts.to_vec(), 2),
        Connectivity::Plain => parts[parts.len() - 1].clone(),
    }
}

/// Batched forward of `N` networks of `arch` on `obs: [N, B, n]`, with effective (already
/// masked) weights `w: [N, W]` and biases `b: [N, Bn]` in csp-core's flat layout. `train`
/// gives the penalty and the gradients (the training forward); without it the output is a
/// value only.
pub fn forward(
    arch: &Arch,
    obs: Tensor<3>,
    w: Tensor<2>,
    b: Tensor<2>,
    train: bool,
) -> SymbolicOutput {
    forward_with(arch, obs, w, b, train, layer_ops)
}

/// [`forward`] with the operators applied as a graph of burn's element-wise ops, one node per
/// operation and unit: the reference the fused layers are tested against.
#[cfg(test)]
pub fn forward_graph(
    arch: &Arch,
    obs: Tensor<3>,
    w: Tensor<2>,
    b: Tensor<2>,
    train: bool,
) -> SymbolicOutput {
    forward_with(arch, obs, w, b, train, graph_layer_ops)
}

/// The operators of `layer` on `h: [N, B, U]` as burn's element-wise ops (see [`forward_graph`]).
#[cfg(test)]
pub(super) fn graph_layer_ops(
    layer: &Layer,
    h: Tensor<3>,
    train: bool,
) -> (Tensor<3>, Option<Tensor<1>>) {
    let mut outs = Vec::new();
    let mut penalty: Option<Tensor<1>> = None;
    for node in layer.nodes() {
        let args: Vec<Tensor<3>> = node.units().map(|k| h.clone().narrow(2, k, 1)).collect();
        let (o, pen) = apply(node.op, &args, train);
        if let Some(p) = pen {
            let p = p.mean();
            penalty = Some(match penalty {
                Some(acc) => acc + p,
                None => p,
            });
        }
        outs.push(o);
    }
    let penalty = train.then(|| penalty.unwrap_or_else(|| Tensor::zeros([1], &h.device())));
    (Tensor::cat(outs, 2), penalty)
}

/// The layer-by-layer forward with `ops` applying each layer's operators.
fn forward_with(
    arch: &Arch,
    obs: Tensor<3>,
    w: Tensor<2>,
    b: Tensor<2>,
    train: bool,
    ops: fn(&Layer, Tensor<3>, bool) -> (Tensor<3>, Option<Tensor<1>>),
) -> SymbolicOutput {
    let device = obs.device();
    let mut parts: Vec<Tensor<3>> = vec![obs];
    let mut penalty: Option<Tensor<1>> = None;
    for layer in arch.layers() {
        let h = linear(&layer, layer_input(arch, &parts), &w, &b);
        let (o, pen) = ops(&layer, h, train);
        if let Some(p) = pen {
            penalty = Some(match penalty {
                Some(acc) => acc + p,
                None => p,
            });
        }
        parts.push(o);
    }
    let output = linear(&arch.output_layer(), layer_input(arch, &parts), &w, &b);
    let penalty = penalty.unwrap_or_else(|| Tensor::zeros([1], &device));
    SymbolicOutput { output, penalty }
}
