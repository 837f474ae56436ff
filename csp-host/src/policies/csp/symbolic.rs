//! The symbolic network in batch form with autograd, built from csp-core's architecture
//! description (one definition of each layout for host and device).
//!
//! Every action dimension's network has the same structure, so the batch axis carries
//! `samples x tasks x action dims` networks at once: layer `l` is one batched product
//! `x_l [N, B, D_l] @ W_l^T [N, D_l, U_l] + b_l [N, 1, U_l]`, followed by the safe operators on
//! column slices. The operators and penalties are the forms of `csp_core::ops`.

use crate::nn::{BoolTensor, Tensor, activation};
use csp_core::arch::{Arch, Connectivity, Layer};
use csp_core::ops::{self, Op};

/// Output of one batched forward.
pub struct SymbolicOutput {
    /// The network output (pre-squash mean), `[N, B, 1]`.
    pub output: Tensor<3>,
    /// Sum over all operators of the mean over all `N x B` rows of their penalty terms
    /// (docs/design.md section 3), a one-element tensor.
    pub penalty: Tensor<1>,
}

fn relu(x: Tensor<3>) -> Tensor<3> {
    activation::relu(x)
}

fn below(x: &Tensor<3>, bound: f32) -> BoolTensor<3> {
    x.clone().lower_elem(bound)
}

/// Applies `op` to its unit columns `args` (each `[N, B, 1]`); returns the output and, when asked,
/// the penalty's per-row values.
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

/// Batched forward of `N` networks of `arch` on `obs: [N, B, n]`, with effective (already
/// masked) weights `w: [N, W]` and biases `b: [N, Bn]` in csp-core's flat layout.
pub fn forward(
    arch: &Arch,
    obs: Tensor<3>,
    w: Tensor<2>,
    b: Tensor<2>,
    with_penalty: bool,
) -> SymbolicOutput {
    let [nets, _, _] = obs.dims();
    let device = obs.device();
    // `x [N, B, D_l] @ W_l^T + b_l`: the layer's units, read from its blocks of the flat vectors.
    let linear = |layer: &Layer, x: Tensor<3>| {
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
    };
    // Inputs of the dense structure: the observation, then each layer's outputs.
    let mut parts: Vec<Tensor<3>> = vec![obs];
    let mut last_out: Option<Tensor<3>> = None;
    let input = |parts: &[Tensor<3>], last_out: Option<&Tensor<3>>| match arch.kind().connectivity()
    {
        Connectivity::Dense => Tensor::cat(parts.to_vec(), 2),
        Connectivity::Plain => last_out.cloned().unwrap_or_else(|| parts[0].clone()),
    };
    let mut penalty: Option<Tensor<1>> = None;
    for layer in arch.layers() {
        let h = linear(&layer, input(&parts, last_out.as_ref()));
        let mut outs = Vec::new();
        for node in layer.nodes() {
            let args: Vec<Tensor<3>> = node.units().map(|k| h.clone().narrow(2, k, 1)).collect();
            let (o, pen) = apply(node.op, &args, with_penalty);
            if let Some(p) = pen {
                let p = p.mean();
                penalty = Some(match penalty {
                    Some(acc) => acc + p,
                    None => p,
                });
            }
            outs.push(o);
        }
        let o = Tensor::cat(outs, 2);
        parts.push(o.clone());
        last_out = Some(o);
    }
    let output = linear(&arch.output_layer(), input(&parts, last_out.as_ref()));
    let penalty = penalty.unwrap_or_else(|| Tensor::zeros([1], &device));
    SymbolicOutput { output, penalty }
}
