//! A hand-written forward and backward of chains of `relu(x W + b)` layers on plain row-major
//! buffers ([`chain_forward`], [`chain_backward`]), and of an [`Ensemble`] built on them: SAC's
//! twin critics, CSP's generators and log-std net, PEARL's policy.
//!
//! The critics hold most of a training step's arithmetic, and burn's graph runs them as one
//! batched product per layer on one thread (a two-member batch is below its batch-parallel
//! threshold). Here each member runs its whole forward and backward as plain `gemm` calls, one
//! member per task of the rayon pool the step runs in: with two threads the twin critics run
//! side by side, and a large product also splits by output blocks, so an idle worker takes a
//! share. Every member's arithmetic is the same whatever the thread count (a split product keeps
//! each element's sum in one order, and the members' input gradients are summed in member order
//! afterwards), so a run's numbers do not depend on `--threads`.
//!
//! The derivatives are the textbook ones of `relu(x W + b)` layers; `rows_match_burns_autodiff`
//! checks them against burn's autodiff on random inputs.

use super::Ensemble;
use rayon::prelude::*;

/// What a forward keeps for its backward: the shared input and every member's layer outputs
/// (after ReLU for the hidden layers, raw for the last).
#[derive(Clone, Debug)]
pub struct RowsTape {
    rows: usize,
    input: Vec<f32>,
    /// `[member][layer]`, each `[rows, size of that layer]`; only the last layer when the
    /// forward kept nothing for a backward.
    outputs: Vec<Vec<Vec<f32>>>,
}

impl RowsTape {
    /// Number of input rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of members.
    pub fn members(&self) -> usize {
        self.outputs.len()
    }

    /// Member `m`'s output, `[rows, out]`.
    pub fn output(&self, m: usize) -> &[f32] {
        self.outputs[m].last().map_or(&[], Vec::as_slice)
    }
}

/// The gradients a backward returns.
#[derive(Clone, Debug)]
pub struct RowsGrads {
    /// One gradient per parameter in [`crate::nn::Parameters::params`] order (every layer's
    /// weights, then every layer's biases), when asked for.
    pub params: Option<Vec<Vec<f32>>>,
    /// The gradient of the shared input, `[rows, in]`, summed over the members (empty when not
    /// asked for).
    pub input: Vec<f32>,
}

/// Which gradients a backward computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wanted {
    /// Every layer's weight and bias gradients.
    pub params: bool,
    /// The input's gradient (a detached input needs none, and skips the first layer's input
    /// product).
    pub input: bool,
}

impl Wanted {
    /// The parameters' and the input's gradients.
    pub const ALL: Self = Self {
        params: true,
        input: true,
    };
    /// The parameters' gradients only (a detached input).
    pub const PARAMS: Self = Self {
        params: true,
        input: false,
    };
    /// The input's gradient only (frozen layers).
    pub const INPUT: Self = Self {
        params: false,
        input: true,
    };
}

/// One layer's parameter gradients: weights `[in, out]` and biases `[out]`.
pub type LayerGrads = (Vec<f32>, Vec<f32>);

/// How one product may split: over the pool's threads when there are several. gemm splits a
/// product by output blocks and keeps each element's sum over `k` in the same order (its depth
/// blocking depends on the sizes, never on the thread count), so the bits are the same either
/// way (`products_are_the_same_at_one_and_two_threads`). A thread that is busy with its own
/// branch of a `join` takes no share; an idle one steals one, which is what balances a step's
/// unequal branches on two threads.
fn parallelism() -> gemm::Parallelism {
    if rayon::current_num_threads() > 1 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    }
}

/// `dst [m, n] (row stride n) = (dst if accumulate, else 0) + lhs [m, k] @ rhs [k, n]`, where
/// `lhs` and `rhs` are strided views `(values, row stride, column stride)`, split over the pool
/// when it has several threads ([`parallelism`]). The tests' reference for [`product_new`] and
/// for the bias added after the product.
#[cfg(test)]
fn product(
    dims: (usize, usize, usize),
    dst: &mut [f32],
    accumulate: bool,
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
) {
    let (m, n, k) = dims;
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    assert!(dst.len() >= m * n, "product: destination too small");
    // SAFETY: `dst` holds at least `m * n` initialised values and, borrowed mutably, aliases
    // neither input.
    #[allow(unsafe_code)]
    unsafe {
        gemm_into(dims, dst.as_mut_ptr(), accumulate, lhs, rhs);
    }
}

/// `lhs [m, k] @ rhs [k, n]` as a new `[m, n]` buffer. The buffer is not zeroed first: gemm
/// writes every element without reading it (zeroing it cost 2% of PEARL's quick Hopper step).
fn product_new(
    dims: (usize, usize, usize),
    lhs: (&[f32], usize, usize),
    rhs: (&[f32], usize, usize),
) -> Vec<f32> {
    let (m, n, k) = dims;
    if m == 0 || n == 0 || k == 0 {
        return vec![0.0; m * n];
    }
    let mut dst: Vec<f32> = Vec::with_capacity(m * n);
    // SAFETY: the capacity holds `m * n` values, a fresh allocation aliases neither input, and
    // with `accumulate` false gemm writes all `m * n` elements of the `[m, n]` destination
    // (row stride `n`) without reading any, so every element is initialised before `set_len`.
    #[allow(unsafe_code)]
    unsafe {
        gemm_into(dims, dst.as_mut_ptr(), false, lhs, rhs);
        dst.set_len(m * n);
    }
    dst
}

/// The one gemm call: `dst [m, n] (row stride n) = (dst if accumulate, else nothing read) + lhs
/// @ rhs`, with `m, n, k > 0`.
///
/// # Safety
/// `dst` must be valid for writes of `m * n` values, not alias `lhs` or `rhs`, and hold
/// initialised values when `accumulate`.
#[allow(unsafe_code)]
unsafe fn gemm_into(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (&[f32], usize, usize),
    (rhs, rhs_rs, rhs_cs): (&[f32], usize, usize),
) {
    // The last element each view reaches must lie inside it: what makes the call below sound.
    assert!(
        (m - 1) * lhs_rs + (k - 1) * lhs_cs < lhs.len(),
        "product: left view out of bounds"
    );
    assert!(
        (k - 1) * rhs_rs + (n - 1) * rhs_cs < rhs.len(),
        "product: right view out of bounds"
    );
    let s = |x: usize| x as isize;
    // SAFETY: the asserts above keep every element the two strided views address inside its
    // slice; the caller vouches for `dst`, which gemm reads only when `accumulate`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            s(n),
            accumulate,
            lhs.as_ptr(),
            s(lhs_cs),
            s(lhs_rs),
            rhs.as_ptr(),
            s(rhs_cs),
            s(rhs_rs),
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism(),
        );
    }
}

/// One dense layer's values: weights `[fan_in, fan_out]` (input-major) and biases `[fan_out]`.
#[derive(Clone, Copy, Debug)]
pub struct Dense<'a> {
    /// Weights, input-major.
    pub w: &'a [f32],
    /// Biases.
    pub b: &'a [f32],
    /// Input size.
    pub fan_in: usize,
    /// Output size.
    pub fan_out: usize,
}

/// The forward of `relu(x W + b)` layers (no ReLU after the last) on `x: [rows, in]`: every
/// layer's output when `keep`, else the last.
pub fn chain_forward(layers: &[Dense], x: &[f32], rows: usize, keep: bool) -> Vec<Vec<f32>> {
    let n = layers.len();
    let mut outputs: Vec<Vec<f32>> = Vec::with_capacity(if keep { n } else { 1 });
    let mut prev: Option<Vec<f32>> = None;
    for (l, layer) in layers.iter().enumerate() {
        let (fi, fo) = (layer.fan_in, layer.fan_out);
        let input = prev.as_deref().unwrap_or(x);
        let mut h = product_new((rows, fo, fi), (input, fi, 1), (layer.w, fo, 1));
        // The bias is added after the product, in the ReLU's pass: `x W + b` is one rounding
        // either way (gemm sums the `k <= 512` inner terms in one block, then adds them to
        // what `dst` held), so this gives the bits of starting `dst` from the biases.
        let relu = l + 1 < n;
        for row in h.chunks_exact_mut(fo) {
            for (v, &b) in row.iter_mut().zip(layer.b) {
                let z = *v + b;
                *v = if relu { z.max(0.0) } else { z };
            }
        }
        if keep && let Some(p) = prev.take() {
            outputs.push(p);
        }
        prev = Some(h);
    }
    outputs.extend(prev);
    outputs
}

/// The backward of [`chain_forward`] (which kept every output, `outs`) from `d_out: [rows, out]`:
/// each layer's `(weights, biases)` gradient when `wanted.params`, and the input's gradient when
/// `wanted.input` (else an empty vector).
pub fn chain_backward(
    layers: &[Dense],
    (input, outs): (&[f32], &[Vec<f32>]),
    d_out: &[f32],
    rows: usize,
    wanted: Wanted,
) -> (Vec<LayerGrads>, Vec<f32>) {
    let mut grads = Vec::with_capacity(if wanted.params { layers.len() } else { 0 });
    let mut g = d_out.to_vec();
    for (l, layer) in layers.iter().enumerate().rev() {
        let (fi, fo) = (layer.fan_in, layer.fan_out);
        let x: &[f32] = if l == 0 { input } else { &outs[l - 1] };
        if wanted.params {
            // dW = x^T g, db = the column sums of g.
            let dw = product_new((fi, fo, rows), (x, 1, fi), (&g, fo, 1));
            let mut db = vec![0.0f32; fo];
            for row in g.chunks_exact(fo) {
                db.iter_mut().zip(row).for_each(|(d, &v)| *d += v);
            }
            grads.push((dw, db));
        }
        if l == 0 && !wanted.input {
            g = Vec::new();
            break;
        }
        // d x = g W^T, then through the ReLU of the layer below (its output > 0).
        let mut d_in = product_new((rows, fi, fo), (&g, fo, 1), (layer.w, 1, fo));
        if l > 0 {
            d_in.iter_mut()
                .zip(x)
                .for_each(|(d, &a)| *d = if a > 0.0 { *d } else { 0.0 });
        }
        g = d_in;
    }
    grads.reverse();
    (grads, g)
}

impl Ensemble {
    /// Member `m`'s layers.
    fn member_layers(&self, m: usize) -> Vec<Dense<'_>> {
        (0..self.weights.len())
            .map(|l| {
                let (w, b) = self.member_layer(m, l);
                Dense {
                    w,
                    b,
                    fan_in: self.sizes[l],
                    fan_out: self.sizes[l + 1],
                }
            })
            .collect()
    }

    /// Every member on the same input `x: [rows, in]` (row-major), members in parallel on the
    /// current rayon pool; `keep` keeps what [`Ensemble::backward_rows`] needs.
    ///
    /// # Panics
    /// If `x` is not `rows` rows of the input size.
    pub fn forward_rows(&self, x: Vec<f32>, rows: usize, keep: bool) -> RowsTape {
        assert_eq!(x.len(), rows * self.sizes[0], "forward_rows: input size");
        let outputs = (0..self.members)
            .into_par_iter()
            .map(|m| chain_forward(&self.member_layers(m), &x, rows, keep))
            .collect();
        RowsTape {
            rows,
            input: if keep { x } else { Vec::new() },
            outputs,
        }
    }

    /// The backward of [`Ensemble::forward_rows`] (which must have kept its tape) from the
    /// gradient of every member's output, `d_out: [M, rows, out]`; members in parallel. It
    /// computes the gradients `wanted` asks for ([`RowsGrads::params`] is `None` and
    /// [`RowsGrads::input`] empty for the others).
    ///
    /// # Panics
    /// If the tape was made without `keep`, or `d_out` has the wrong size.
    pub fn backward_rows(&self, tape: &RowsTape, d_out: &[f32], wanted: Wanted) -> RowsGrads {
        let rows = tape.rows;
        let per_member = rows * self.out_dim();
        assert_eq!(
            d_out.len(),
            self.members * per_member,
            "backward_rows: size"
        );
        assert!(
            tape.input.len() == rows * self.sizes[0]
                && tape.outputs.iter().all(|o| o.len() == self.weights.len()),
            "backward_rows: the forward kept no tape"
        );
        let members: Vec<_> = (0..self.members)
            .into_par_iter()
            .map(|m| {
                let d = &d_out[m * per_member..(m + 1) * per_member];
                let outs = &tape.outputs[m];
                let layers = self.member_layers(m);
                chain_backward(&layers, (&tape.input, outs), d, rows, wanted)
            })
            .collect();
        // Summed in member order: one summation order at any thread count.
        let mut input = vec![
            0.0f32;
            if wanted.input {
                rows * self.sizes[0]
            } else {
                0
            }
        ];
        for (_, d_in) in &members {
            input.iter_mut().zip(d_in).for_each(|(a, &b)| *a += b);
        }
        let params = wanted.params.then(|| {
            let layers = self.weights.len();
            let (mut ws, mut bs) = (Vec::with_capacity(layers), Vec::with_capacity(layers));
            for l in 0..layers {
                ws.push(
                    members
                        .iter()
                        .flat_map(|(g, _)| g[l].0.iter().copied())
                        .collect(),
                );
                bs.push(
                    members
                        .iter()
                        .flat_map(|(g, _)| g[l].1.iter().copied())
                        .collect(),
                );
            }
            ws.into_iter().chain(bs).collect()
        });
        RowsGrads { params, input }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Ensemble, MlpInit};
    use super::Wanted;
    use crate::nn::rng::{normals, seeded};
    use crate::nn::{Parameters, tensor2, to_vec, train_device};

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()))
    }

    /// Forward values, parameter gradients and input gradients of a random loss
    /// `sum(out * c)` against burn's autodiff on the same ensemble, for several shapes.
    #[test]
    fn rows_match_burns_autodiff() {
        let dev = train_device();
        for (seed, sizes, members, rows) in [
            (0u64, vec![5, 7, 1], 2, 9),
            (1, vec![10, 16, 16, 1], 2, 33),
            (2, vec![3, 4, 6, 2], 3, 1),
            (3, vec![4, 1], 1, 5),
        ] {
            let mut rng = seeded(seed, 0);
            let ens = Ensemble::rlkit("q", members, &sizes, MlpInit::RLKIT, &mut rng, &dev);
            let x = normals(&mut rng, rows * sizes[0]);
            let out_dim = *sizes.last().unwrap();
            let c = normals(&mut rng, members * rows * out_dim);

            let xt = tensor2(x.clone(), rows, sizes[0], &dev).require_grad();
            let out = ens.forward_shared(xt.clone(), false);
            let ct = crate::nn::tensor3(c.clone(), [members, rows, out_dim], &dev);
            let graph_out = to_vec(out.clone());
            let grads = (out * ct).sum().backward();
            let graph_dx = to_vec(xt.grad(&grads).expect("input gradient"));

            let tape = ens.forward_rows(x, rows, true);
            let own_out: Vec<f32> = (0..members).flat_map(|m| tape.output(m).to_vec()).collect();
            let own = ens.backward_rows(&tape, &c, Wanted::ALL);
            for (i, (a, b)) in own_out.iter().zip(&graph_out).enumerate() {
                assert!(close(*a, *b), "{sizes:?} output {i}: {a} vs {b}");
            }
            for (i, (a, b)) in own.input.iter().zip(&graph_dx).enumerate() {
                assert!(close(*a, *b), "{sizes:?} input grad {i}: {a} vs {b}");
            }
            let params = own.params.expect("asked for");
            assert_eq!(params.len(), ens.params().len());
            for (p, g) in ens.params().iter().zip(&params) {
                let want = p.grad(&grads).expect("parameter gradient");
                assert_eq!(want.len(), g.len(), "{}", p.name());
                for (i, (a, b)) in g.iter().zip(&want).enumerate() {
                    assert!(close(*a, *b), "{sizes:?} {} [{i}]: {a} vs {b}", p.name());
                }
            }
            // Without parameter gradients, the same input gradient.
            let frozen = ens.backward_rows(&tape, &c, Wanted::INPUT);
            assert!(frozen.params.is_none());
            assert_eq!(frozen.input, own.input);
            // Without the input's gradient, the same parameter gradients.
            let detached = ens.backward_rows(&tape, &c, Wanted::PARAMS);
            assert!(detached.input.is_empty());
            assert_eq!(detached.params.as_ref(), Some(&params));
            // A forward that keeps nothing gives the same outputs.
            let lean = ens.forward_rows(tape.input.clone(), rows, false);
            for m in 0..members {
                assert_eq!(lean.output(m), tape.output(m));
            }
        }
    }

    /// The members' work splits over the pool's threads without changing a bit.
    #[test]
    fn rows_are_the_same_at_one_and_two_threads() {
        let dev = train_device();
        let mut rng = seeded(7, 0);
        let sizes = [12, 32, 32, 1];
        let ens = Ensemble::rlkit("q", 2, &sizes, MlpInit::RLKIT, &mut rng, &dev);
        let rows = 40;
        let x = normals(&mut rng, rows * sizes[0]);
        let c = normals(&mut rng, 2 * rows);
        let run = |threads: usize| {
            crate::nn::in_pool(threads, || {
                let tape = ens.forward_rows(x.clone(), rows, true);
                let g = ens.backward_rows(&tape, &c, Wanted::ALL);
                (
                    tape.output(0).to_vec(),
                    tape.output(1).to_vec(),
                    g.input,
                    g.params,
                )
            })
        };
        assert_eq!(run(1), run(2));
    }

    /// One product split over two threads gives the bits of the same product on one, at sizes
    /// below and far above gemm's threading threshold, with transposed views (the backward's
    /// `x^T d` and `d W^T`); and a fresh product plus the bias afterwards gives the bits of the
    /// product accumulated onto the bias (the forward's two forms), for inner sizes up to 512.
    #[test]
    fn products_are_the_same_at_one_and_two_threads() {
        let mut rng = seeded(11, 0);
        let shapes = [
            (40, 32, 12),
            (1024, 128, 128),
            (2560, 300, 300),
            (300, 300, 2560),
            (2560, 5, 300),
            (7, 301, 512),
            (1024, 1, 19),
        ];
        for (m, n, k) in shapes {
            let lhs = normals(&mut rng, m * k);
            let rhs = normals(&mut rng, k * n);
            let bias = normals(&mut rng, n);
            let run = |threads: usize| {
                crate::nn::in_pool(threads, || {
                    let mut onto_bias = bias.repeat(m);
                    super::product((m, n, k), &mut onto_bias, true, (&lhs, k, 1), (&rhs, n, 1));
                    let mut bias_after = super::product_new((m, n, k), (&lhs, k, 1), (&rhs, n, 1));
                    for row in bias_after.chunks_exact_mut(n) {
                        row.iter_mut().zip(&bias).for_each(|(v, &b)| *v += b);
                    }
                    // The same values read through a column-major view of `lhs`.
                    let lhs_t: Vec<f32> = (0..k * m).map(|i| lhs[(i % m) * k + i / m]).collect();
                    let strided = super::product_new((m, n, k), (&lhs_t, 1, m), (&rhs, n, 1));
                    (onto_bias, bias_after, strided)
                })
            };
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let (one, two) = (run(1), run(2));
            assert_eq!(bits(&one.0), bits(&two.0), "{m}x{n}x{k}");
            assert_eq!(bits(&one.1), bits(&two.1), "{m}x{n}x{k}, bias after");
            assert_eq!(bits(&one.2), bits(&two.2), "{m}x{n}x{k}, column-major view");
            // Above 512 gemm sums the inner terms in blocks, adding each to `dst` in turn.
            if k <= 512 {
                assert_eq!(
                    bits(&one.0),
                    bits(&one.1),
                    "{m}x{n}x{k}, bias after vs onto the bias"
                );
            }
        }
    }
}
