//! Masked dense evaluation of the full symbolic network, with fixed-size buffers.
//!
//! This is the network the trainer optimises, evaluated exactly as the authors' rollout forward
//! does: each linear unit sums `w_j * x_j` over its inputs in input order, starting from 0, and
//! adds its bias afterwards (no fused multiply-add). A masked-out weight contributes nothing (it is
//! skipped, not multiplied by zero, so an infinite input behind a dead weight stays harmless).

use crate::arch::{Arch, Layer, MAX_LAYER_UNITS, MAX_SLOTS};
use crate::error::EvalError;

/// The generated parameters of one action dimension's network.
#[derive(Clone, Copy, Debug)]
pub struct NetworkParams<'a> {
    /// Generated weights, `arch.num_weights()` values in the flat layout.
    pub weights: &'a [f32],
    /// Path mask, one flag per weight; `false` removes the weight.
    pub mask: &'a [bool],
    /// Biases, `arch.num_biases()` values in the flat layout.
    pub biases: &'a [f32],
}

/// The value of every slot after one evaluation, and the summed operator penalties.
#[derive(Clone, Debug)]
pub struct Trace {
    /// Inputs, then every operator output in layer order; `arch.num_slots()` are meaningful.
    pub slots: [f32; MAX_SLOTS],
    /// The network output (pre-squash mean).
    pub output: f32,
    /// Sum over all operators of their penalty term for this input (docs/design.md section 3).
    pub penalty: f32,
}

impl NetworkParams<'_> {
    fn check(&self, arch: &Arch) -> Result<(), EvalError> {
        let w = arch.num_weights();
        if self.weights.len() != w {
            return Err(EvalError::ParamLength);
        }
        if self.mask.len() != w {
            return Err(EvalError::ParamLength);
        }
        if self.biases.len() != arch.num_biases() {
            return Err(EvalError::ParamLength);
        }
        Ok(())
    }
}

/// Evaluates one action dimension's masked network for observation `obs`, returning every slot.
///
/// Errors: a wrong observation or parameter length, or a non-finite observation.
pub fn evaluate_trace(
    arch: &Arch,
    params: &NetworkParams<'_>,
    obs: &[f32],
) -> Result<Trace, EvalError> {
    params.check(arch)?;
    if obs.len() != arch.n_inputs() {
        return Err(EvalError::ObservationLength);
    }
    if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
        return Err(EvalError::NonFiniteObservation { index: i as u16 });
    }
    let n = arch.n_inputs();
    let mut slots = [0.0f32; MAX_SLOTS];
    slots[..n].copy_from_slice(obs);
    let mut penalty = 0.0f32;
    let mut units = [0.0f32; MAX_LAYER_UNITS];
    for layer in arch.layers() {
        linear(&layer, params, &slots, &mut units);
        for node in layer.nodes() {
            // `get`, not indexing, so no panic path: the layer always holds the node's units.
            let args = units.get(node.units()).unwrap_or(&[]);
            slots[node.output_slot] = node.op.apply(args);
            penalty += node.op.penalty(args);
        }
    }
    linear(&arch.output_layer(), params, &slots, &mut units);
    Ok(Trace {
        slots,
        output: units[0],
        penalty,
    })
}

/// The linear units of `layer` into `units[..layer.units]`: the masked products summed in input
/// order from 0, then the bias.
fn linear(
    layer: &Layer,
    params: &NetworkParams<'_>,
    slots: &[f32; MAX_SLOTS],
    units: &mut [f32; MAX_LAYER_UNITS],
) {
    for (k, unit) in units.iter_mut().enumerate().take(layer.units) {
        let mut acc = 0.0f32;
        for (i, s) in layer.weight_row(k).zip(layer.input_slots()) {
            if params.mask[i] {
                acc += params.weights[i] * slots[s];
            }
        }
        *unit = acc + params.biases[layer.bias_index(k)];
    }
}

/// Evaluates one action dimension's masked network: the pre-squash output.
pub fn evaluate(arch: &Arch, params: &NetworkParams<'_>, obs: &[f32]) -> Result<f32, EvalError> {
    evaluate_trace(arch, params, obs).map(|t| t.output)
}

/// Evaluates every action dimension: `weights`, `mask` and `biases` hold the action dimensions
/// one after another, and `out` receives one pre-squash output per dimension.
pub fn evaluate_all(
    arch: &Arch,
    weights: &[f32],
    mask: &[bool],
    biases: &[f32],
    obs: &[f32],
    out: &mut [f32],
) -> Result<(), EvalError> {
    let (w, b) = (arch.num_weights(), arch.num_biases());
    let a = out.len();
    if weights.len() != a * w || mask.len() != a * w || biases.len() != a * b {
        return Err(EvalError::ParamLength);
    }
    for (i, o) in out.iter_mut().enumerate() {
        let p = NetworkParams {
            weights: &weights[i * w..(i + 1) * w],
            mask: &mask[i * w..(i + 1) * w],
            biases: &biases[i * b..(i + 1) * b],
        };
        *o = evaluate(arch, &p, obs)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arch::ArchKind;
    use crate::ops::{safe_div, safe_exp, safe_log, safe_mul};

    struct Net {
        w: [f32; 535],
        m: [bool; 535],
        b: [f32; 39],
    }

    fn empty() -> Net {
        Net {
            w: [0.0; 535],
            m: [false; 535],
            b: [0.0; 39],
        }
    }

    fn set(net: &mut Net, arch: &Arch, l: usize, unit: usize, input: usize, w: f32) {
        let i = arch.weight_offset(l) + unit * arch.layer_input_dim(l) + input;
        net.w[i] = w;
        net.m[i] = true;
    }

    #[test]
    fn linear_cartpole_form() {
        let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
        let mut net = empty();
        set(&mut net, &arch, 6, 0, 2, 1.5);
        set(&mut net, &arch, 6, 0, 3, 0.25);
        net.b[38] = 0.125;
        let p = NetworkParams {
            weights: &net.w,
            mask: &net.m,
            biases: &net.b,
        };
        let obs = [0.3, -0.2, 0.05, -0.4];
        let expect = (0.0 + 1.5 * 0.05f32 + 0.25 * -0.4f32) + 0.125;
        assert_eq!(evaluate(&arch, &p, &obs).unwrap(), expect);
    }

    #[test]
    fn hand_computed_chain() {
        // out = 2 * exp(log(div(mul(x0, x1), x2)))  through layers 1, 3, 4 (log) and 5 (exp).
        let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
        let mut net = empty();
        set(&mut net, &arch, 0, 0, 0, 1.0); // mul #0 first factor = x0
        set(&mut net, &arch, 0, 1, 1, 1.0); // second factor = x1
        set(&mut net, &arch, 2, 0, 4, 1.0); // div #0 numerator = mul #0 (slot 4)
        set(&mut net, &arch, 2, 1, 2, 1.0); // denominator = x2
        set(&mut net, &arch, 3, 0, 10, 1.0); // log of div #0 (slot 4 + 3 + 3 = 10)
        set(&mut net, &arch, 4, 5, 13, 1.0); // exp unit of layer 5 (units: mul 0,1 div 2,3 log 4 exp 5) on log (slot 13)
        set(&mut net, &arch, 6, 0, 4 + 17 + 3, 2.0); // output on layer-5 exp (slot 24)
        net.b[38] = -1.0;
        let p = NetworkParams {
            weights: &net.w,
            mask: &net.m,
            biases: &net.b,
        };
        let x = [1.5f32, 2.0, 0.5, 9.0];
        let expect = 2.0 * safe_exp(safe_log(safe_div(safe_mul(x[0], x[1]), x[2]))) - 1.0;
        let got = evaluate(&arch, &p, &x).unwrap();
        assert_eq!(got, expect);
        assert!((got - 11.0).abs() < 1e-4);
        // The same network with a denominator below the bound gives div = 0 and log(0.001).
        let x = [1.5f32, 2.0, 0.001, 9.0];
        let expect = 2.0 * safe_exp(safe_log(0.0)) - 1.0;
        assert_eq!(evaluate(&arch, &p, &x).unwrap(), expect);
        let t = evaluate_trace(&arch, &p, &x).unwrap();
        // Penalties: div's denominator (0.01 - 0.001), log's argument (0.001 - 0); div #1 and #2
        // see denominator 0 (bias only): 0.01 each; layers 5 and 6 div denominators are 0 too.
        let expect_pen = (0.01 - 0.001) + 0.01 * 2.0 + 0.001 + 0.01 * 2.0 + 0.001 * 2.0;
        assert!((t.penalty - expect_pen).abs() < 1e-6, "{}", t.penalty);
    }

    #[test]
    fn bad_input_is_an_error() {
        let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
        let net = empty();
        let p = NetworkParams {
            weights: &net.w,
            mask: &net.m,
            biases: &net.b,
        };
        assert_eq!(
            evaluate(&arch, &p, &[0.0; 3]),
            Err(EvalError::ObservationLength)
        );
        assert_eq!(
            evaluate(&arch, &p, &[0.0, f32::NAN, 0.0, 0.0]),
            Err(EvalError::NonFiniteObservation { index: 1 })
        );
        let short = NetworkParams {
            weights: &net.w[..10],
            ..p
        };
        assert_eq!(
            evaluate(&arch, &short, &[0.0; 4]),
            Err(EvalError::ParamLength)
        );
    }
}
