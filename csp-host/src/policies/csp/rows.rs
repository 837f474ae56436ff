//! CSP's training forward and its hand-written backward on plain buffers, outside burn's graph.
//!
//! At the quick presets' sizes the graph form costs CSP's step about as much as the critics'
//! arithmetic: a few hundred small tensor operations per step, each with its allocation and its
//! backward node. Here the same computation runs as plain loops:
//! - the generator, selector and log-std nets on the row kernel of [`crate::nn::ensemble`];
//! - the relaxed masks element by element;
//! - each of the `samples x tasks x action dims` symbolic networks row by row over csp-core's
//!   value slots (the layout [`csp_core::dense::evaluate`] runs on a device), one network per
//!   task of the rayon pool, with each operator's value, derivatives and penalty from one
//!   call of csp-core's [`Op::eval_train`] (the bits of [`Op::apply_grad`] and
//!   [`Op::penalty_grad`], each transcendental computed once) in a row loop per operator;
//! - the tanh-Gaussian sample and its log-density with their textbook derivatives.
//!
//! Every reduction runs in a fixed order (rows, then networks, then samples), so a run's numbers
//! do not depend on the thread count. The graph form ([`crate::policies::TrainPolicy::forward_train`] and
//! [`crate::policies::TrainPolicy::forward_target`]) stays as the reference: the tests check values and every
//! parameter's gradient against burn's autodiff of it, for both selectors, both mask estimators
//! and every architecture.
//!
//! [`Op::eval_train`]: csp_core::ops::Op::eval_train
//! [`Op::apply_grad`]: csp_core::ops::Op::apply_grad
//! [`Op::penalty_grad`]: csp_core::ops::Op::penalty_grad

use super::{
    CspPolicy, GUMBEL_EPS, LOG_STD_MAX, LOG_STD_MIN, Selector, relaxed_log_odds,
    relaxed_log_odds_slope, sigmoid, target_ratio, temperature,
};
use crate::nn::Parameters;
use crate::nn::rng::{Rng, normals, uniforms};
use crate::nn::{RowsTape, Wanted};
use crate::policies::{
    RowsForward, state_latent_rows, tanh_gaussian_rows, tanh_gaussian_rows_backward,
};
use csp_core::arch::{Arch, Layer};
use csp_core::ops::Op;
use rayon::prelude::*;

/// What one symbolic network's forward keeps, column-major (one column of `rows` values each):
/// every value slot, and per linear unit the derivative of its operator's output and of the
/// operator's penalty.
#[derive(Debug, Default)]
struct NetTape {
    slots: Vec<f32>,
    deriv: Vec<f32>,
    penalty_grad: Vec<f32>,
}

/// The layers of an architecture, operator layers first and the output layer last, with each
/// operator layer's offset into the per-unit records.
struct Layout {
    layers: Vec<Layer>,
    unit_offsets: Vec<usize>,
    units: usize,
    slots: usize,
    inputs: usize,
}

impl Layout {
    fn new(arch: &Arch) -> Self {
        let mut layers: Vec<Layer> = arch.layers().collect();
        let mut unit_offsets = Vec::with_capacity(layers.len());
        let mut units = 0;
        for l in &layers {
            unit_offsets.push(units);
            units += l.units;
        }
        layers.push(arch.output_layer());
        Self {
            layers,
            unit_offsets,
            units,
            slots: arch.num_slots(),
            inputs: arch.n_inputs(),
        }
    }

    /// The operator layers with their unit offsets, and the output layer.
    fn split(&self) -> (impl DoubleEndedIterator<Item = (&Layer, usize)>, &Layer) {
        let (out, ops) = self.layers.split_last().expect("an output layer");
        (ops.iter().zip(self.unit_offsets.iter().copied()), out)
    }
}

/// `y += a x`, element-wise (vectorises: no reduction).
fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    y.iter_mut().zip(x).for_each(|(y, x)| *y += a * x);
}

/// `sum x y` in eight interleaved partial sums (vectorises; a fixed order, whatever the thread).
fn dot(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for i in 0..8 {
            acc[i] += a[i] * b[i];
        }
    }
    let tail: f32 = xr.iter().zip(yr).map(|(a, b)| a * b).sum();
    acc.iter().sum::<f32>() + tail
}

/// Unit `k` of `layer` over every row: `sum_j W[row(k)][j] v[input j] + b[k]`, with `v`
/// column-major.
fn unit_column(layer: &Layer, k: usize, (w, b): (&[f32], &[f32]), v: &[f32], out: &mut [f32]) {
    let rows = out.len();
    out.fill(0.0);
    for (j, slot) in layer.input_slots().enumerate() {
        let c = w[layer.weight_row(k).start + j];
        if c != 0.0 {
            axpy(out, c, &v[slot * rows..(slot + 1) * rows]);
        }
    }
    let bias = b[layer.bias_index(k)];
    out.iter_mut().for_each(|h| *h += bias);
}

/// One node of operator `op` over every row: `args` holds its units' columns (`arity x rows`),
/// `out` gets its output column. With `records` (the units' derivative and penalty-derivative
/// columns) it also records what the backward needs and returns the sum over rows of the
/// penalty, in row order; without, 0.
fn node_rows(
    op: Op,
    args: &[f32],
    out: &mut [f32],
    records: Option<(&mut [f32], &mut [f32])>,
) -> f64 {
    // One copy of the row loop per operator, so that the operator's `match` leaves the loop.
    macro_rules! per_op {
        ($($op:ident),*) => {
            match op {
                $(Op::$op => op_rows::<{ Op::$op as u8 }>(args, out, records),)*
            }
        };
    }
    per_op!(Mul, Div, Log, Exp, Sin, Cos, Identity, IfElse, Tanh, Relu)
}

/// [`node_rows`] for the operator with index `OP`.
#[inline(always)]
fn op_rows<const OP: u8>(
    args: &[f32],
    out: &mut [f32],
    records: Option<(&mut [f32], &mut [f32])>,
) -> f64 {
    let op = Op::from_index(OP).expect("an operator index");
    let (arity, rows) = (op.arity(), out.len());
    let units = |r: usize| {
        let mut u = [0.0f32; 3];
        for (i, u) in u.iter_mut().enumerate().take(arity) {
            *u = args[i * rows + r];
        }
        u
    };
    let Some((deriv, penalty_grad)) = records else {
        for (r, o) in out.iter_mut().enumerate() {
            *o = op.apply(&units(r)[..arity]);
        }
        return 0.0;
    };
    let mut penalty = 0.0f64;
    for (r, o) in out.iter_mut().enumerate() {
        let f = op.eval_train(&units(r)[..arity]);
        *o = f.value;
        for i in 0..arity {
            deriv[i * rows + r] = f.grad[i];
            penalty_grad[i * rows + r] = f.penalty_grad[i];
        }
        penalty += f64::from(f.penalty);
    }
    penalty
}

/// One network on `obs: [rows, n]` (row-major) with effective weights `w` and biases `b`: its
/// outputs, the sum over rows and operators of the penalties, and its tape when `keep`.
fn net_forward(
    layout: &Layout,
    obs: &[f32],
    (w, b): (&[f32], &[f32]),
    keep: bool,
) -> (Vec<f32>, f64, NetTape) {
    let n = layout.inputs;
    let rows = obs.len() / n.max(1);
    let mut v = vec![0.0f32; layout.slots * rows];
    for (r, x) in obs.chunks_exact(n).enumerate() {
        for (i, &x) in x.iter().enumerate() {
            v[i * rows + r] = x;
        }
    }
    let mut tape = NetTape::default();
    if keep {
        tape.deriv = vec![0.0; layout.units * rows];
        tape.penalty_grad = vec![0.0; layout.units * rows];
    }
    let mut h = Vec::new();
    let mut penalty = 0.0f64;
    let (op_layers, output) = layout.split();
    for (layer, offset) in op_layers {
        h.resize(layer.units * rows, 0.0);
        for (k, col) in h.chunks_exact_mut(rows).enumerate() {
            unit_column(layer, k, (w, b), &v, col);
        }
        for node in layer.nodes() {
            let units = node.units();
            let args = &h[units.start * rows..units.end * rows];
            let out = &mut v[node.output_slot * rows..(node.output_slot + 1) * rows];
            let records = (offset + units.start) * rows..(offset + units.end) * rows;
            let records = keep.then(|| {
                (
                    &mut tape.deriv[records.clone()],
                    &mut tape.penalty_grad[records],
                )
            });
            penalty += node_rows(node.op, args, out, records);
        }
    }
    let mut out = vec![0.0f32; rows];
    unit_column(output, 0, (w, b), &v, &mut out);
    if keep {
        tape.slots = v;
    }
    (out, penalty, tape)
}

/// Adds unit `k`'s gradient column `g` to its weights' and bias's gradients and to its input
/// slots' columns.
fn unit_backward(
    layer: &Layer,
    k: usize,
    g: &[f32],
    (v, w, inputs): (&[f32], &[f32], usize),
    (dw, db, dv): (&mut [f32], &mut [f32], &mut [f32]),
) {
    let rows = g.len();
    let row = layer.weight_row(k);
    for (j, slot) in layer.input_slots().enumerate() {
        let col = slot * rows..(slot + 1) * rows;
        dw[row.start + j] += dot(g, &v[col.clone()]);
        let c = w[row.start + j];
        // Observations need no gradient; a masked weight passes none.
        if slot >= inputs && c != 0.0 {
            axpy(&mut dv[col], c, g);
        }
    }
    db[layer.bias_index(k)] += g.iter().sum::<f32>();
}

/// The backward of [`net_forward`] from `d_out: [rows]`, with `penalty_weight` the gradient of
/// the loss with respect to each row's penalty sum: the gradients of the effective weights and
/// biases.
fn net_backward(
    layout: &Layout,
    tape: &NetTape,
    w: &[f32],
    d_out: &[f32],
    penalty_weight: f32,
    (n_weights, n_biases): (usize, usize),
) -> (Vec<f32>, Vec<f32>) {
    let rows = d_out.len();
    let mut dw = vec![0.0f32; n_weights];
    let mut db = vec![0.0f32; n_biases];
    let mut dv = vec![0.0f32; layout.slots * rows];
    let mut dh = vec![0.0f32; layout.units * rows];
    let (v, n) = (&tape.slots, layout.inputs);
    let (op_layers, output) = layout.split();
    unit_backward(output, 0, d_out, (v, w, n), (&mut dw, &mut db, &mut dv));
    for (layer, offset) in op_layers.rev() {
        let dh = &mut dh[..layer.units * rows];
        for node in layer.nodes() {
            let d_o = &dv[node.output_slot * rows..(node.output_slot + 1) * rows];
            for u in node.units() {
                let at = (offset + u) * rows;
                let (deriv, pg) = (
                    &tape.deriv[at..at + rows],
                    &tape.penalty_grad[at..at + rows],
                );
                for (r, d) in dh[u * rows..(u + 1) * rows].iter_mut().enumerate() {
                    *d = d_o[r] * deriv[r] + penalty_weight * pg[r];
                }
            }
        }
        for (k, g) in dh.chunks_exact(rows).enumerate() {
            unit_backward(layer, k, g, (v, w, n), (&mut dw, &mut db, &mut dv));
        }
    }
    (dw, db)
}

/// How the masks of one forward were made, and what their backward needs.
#[derive(Debug)]
enum Masks {
    /// Relaxed gumbel-sigmoid masks `[S, A, T, W]` (their soft values; the mask used is this or,
    /// straight-through, its hard 0.5 threshold) at inverse temperature `kappa`.
    Relaxed { soft: Vec<f32>, kappa: f32 },
    /// Constant 0/1 masks, no gradient (the L1 ablation).
    Fixed,
}

/// What [`crate::policies::TrainPolicy::forward_train_rows`] keeps for its backward.
#[derive(Debug)]
pub struct CspRowsTape {
    tasks: usize,
    rows: usize,
    samples: usize,
    /// Tapes of `constw`, `constb` and (path selector) `score`.
    generators: Vec<RowsTape>,
    /// Generated weights `[A, T, W]` and selection logits `[A, T, W]`.
    w_g: Vec<f32>,
    logits: Vec<f32>,
    masks: Masks,
    /// The used masks, `[S, A, T, W]`.
    mask: Vec<f32>,
    /// Per network `(s, t, a)`: its tape.
    nets: Vec<NetTape>,
    /// The log-std net's tape (its output: the raw, unclamped log std `[T * B, A]`).
    std_tape: RowsTape,
    /// Per action element `[S * T * B, A]`: the noise and the mean (the actions are the
    /// forward's own).
    eps: Vec<f32>,
    mean: Vec<f32>,
    /// Expected active paths per task (the selection hinge) and the hinge's target.
    expected: Vec<f32>,
    target: f32,
    l1_weight: f32,
}

/// Network `net`'s sample, task and action dimension (networks run sample-major, then task,
/// then action dimension).
fn net_indices(net: usize, tasks: usize, a_dim: usize) -> (usize, usize, usize) {
    (net / (tasks * a_dim), net / a_dim % tasks, net % a_dim)
}

/// Network `net`'s effective weights: its generated weights (`w_g: [A, T, W]`) times its mask
/// (`mask: [S, A, T, W]`).
fn effective_weights(
    (w_g, mask): (&[f32], &[f32]),
    net: usize,
    (tasks, a_dim, w): (usize, usize, usize),
) -> Vec<f32> {
    let (s, t, a) = net_indices(net, tasks, a_dim);
    let gen_at = (a * tasks + t) * w;
    let mask_at = ((s * a_dim + a) * tasks + t) * w;
    w_g[gen_at..gen_at + w]
        .iter()
        .zip(&mask[mask_at..mask_at + w])
        .map(|(x, m)| x * m)
        .collect()
}

/// Every member's output of a forward, member-major.
fn stacked(tape: &RowsTape) -> Vec<f32> {
    (0..tape.members())
        .flat_map(|m| tape.output(m).iter().copied())
        .collect()
}

/// The symbolic networks' outputs and what the forward of the sample block needs.
struct NetsPass {
    /// `[S, T, B, A]`.
    mean: Vec<f32>,
    penalty: f64,
    tapes: Vec<NetTape>,
}

impl CspPolicy {
    /// Every network `(s, t, a)` of `samples` blocks on its task's rows, in parallel; `mask`
    /// `[S, A, T, W]` multiplies the generated weights.
    fn symbolic_rows(
        &self,
        layout: &Layout,
        obs: &[f32],
        (w_g, b_g, mask): (&[f32], &[f32], &[f32]),
        (tasks, rows, samples): (usize, usize, usize),
        keep: bool,
    ) -> NetsPass {
        let a_dim = self.sizes.action_dim;
        let (w, bn, n) = (
            self.arch.num_weights(),
            self.arch.num_biases(),
            self.sizes.obs_dim,
        );
        let results: Vec<(Vec<f32>, f64, NetTape)> = (0..samples * tasks * a_dim)
            .into_par_iter()
            .map(|net| {
                let (_, t, a) = net_indices(net, tasks, a_dim);
                let w_eff = effective_weights((w_g, mask), net, (tasks, a_dim, w));
                let b = &b_g[(a * tasks + t) * bn..(a * tasks + t + 1) * bn];
                let o = &obs[t * rows * n..(t + 1) * rows * n];
                let (out, pen, tape) = net_forward(layout, o, (&w_eff, b), keep);
                (out, pen, tape)
            })
            .collect();
        let mut mean = vec![0.0f32; samples * tasks * rows * a_dim];
        let mut penalty = 0.0f64;
        let mut tapes = Vec::with_capacity(results.len());
        for (net, (out, pen, tape)) in results.into_iter().enumerate() {
            let (st, a) = (net / a_dim, net % a_dim);
            for (r, &v) in out.iter().enumerate() {
                mean[(st * rows + r) * a_dim + a] = v;
            }
            penalty += pen;
            tapes.push(tape);
        }
        NetsPass {
            mean,
            penalty,
            tapes,
        }
    }

    /// Generated weights, biases and (path selector) logits for `z: [T, L]`, member-major
    /// `[A, T, ..]`, with the nets' tapes when `keep`.
    pub(super) fn generate_rows(
        &self,
        z: &[f32],
        tasks: usize,
        keep: bool,
    ) -> (Vec<RowsTape>, [Vec<f32>; 3]) {
        let with_score = self.cfg.selector == Selector::Path;
        let nets: Vec<_> = if with_score {
            vec![&self.constw, &self.constb, &self.score]
        } else {
            vec![&self.constw, &self.constb]
        };
        let tapes: Vec<RowsTape> = nets
            .iter()
            .map(|e| e.forward_rows(z.to_vec(), tasks, keep))
            .collect();
        let w_g = stacked(&tapes[0]);
        let b_g = stacked(&tapes[1]);
        let logits = tapes.get(2).map(stacked).unwrap_or_default();
        (tapes, [w_g, b_g, logits])
    }

    /// Mean-independent parts of the sample: the clamped log std `[T * B, A]` and its net's tape.
    fn log_std_rows(
        &self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        keep: bool,
    ) -> (Vec<f32>, RowsTape) {
        let (n, l) = (self.sizes.obs_dim, self.sizes.latent_dim);
        let rows = obs.len() / n.max(1) / tasks.max(1);
        let x = state_latent_rows(obs, z, (n, l), rows);
        let tape = self.std_net.forward_rows(x, tasks * rows, keep);
        let log_std = tape
            .output(0)
            .iter()
            .map(|v| v.clamp(LOG_STD_MIN, LOG_STD_MAX))
            .collect();
        (log_std, tape)
    }

    /// The training forward of [`crate::policies::TrainPolicy::forward_train`] on plain buffers.
    pub(super) fn train_rows(
        &self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> RowsForward {
        let a_dim = self.sizes.action_dim;
        let n = self.sizes.obs_dim;
        let rows = obs.len() / n.max(1) / tasks.max(1);
        let w = self.arch.num_weights();
        let s = self.cfg.sample_num.max(1);
        let (generators, [w_g, b_g, logits]) = self.generate_rows(z, tasks, true);
        let count = a_dim * tasks * w;
        let (masks, mask) =
            match self.cfg.selector {
                Selector::Path => {
                    let kappa =
                        1.0 / temperature(self.iteration, self.cfg.hard_epoch, self.cfg.final_temp);
                    let logit_p: Vec<f32> = logits
                        .iter()
                        .map(|&x| relaxed_log_odds(sigmoid(x)))
                        .collect();
                    let mut soft = Vec::with_capacity(s * count);
                    for _ in 0..s {
                        let (u0, u1) = (uniforms(rng, count), uniforms(rng, count));
                        soft.extend(logit_p.iter().zip(u0.iter().zip(&u1)).map(
                            |(lp, (&x, &y))| {
                                let noise = -(((x + GUMBEL_EPS).ln() / (y + GUMBEL_EPS).ln())
                                    + GUMBEL_EPS)
                                    .ln();
                                sigmoid((lp + noise) * kappa)
                            },
                        ));
                    }
                    let mask = if self.cfg.straight_through {
                        soft.iter()
                            .map(|&v| (if v > 0.5 { 1.0 } else { 0.0 } - v) + v)
                            .collect()
                    } else {
                        soft.clone()
                    };
                    (Masks::Relaxed { soft, kappa }, mask)
                }
                Selector::L1 => {
                    let keep: Vec<f32> = if self.l1_pruning() {
                        w_g.iter()
                            .map(|x| if x.abs() > 0.01 { 1.0 } else { 0.0 })
                            .collect()
                    } else {
                        vec![1.0; count]
                    };
                    (Masks::Fixed, keep.repeat(s))
                }
            };
        let layout = Layout::new(&self.arch);
        let nets = self.symbolic_rows(&layout, obs, (&w_g, &b_g, &mask), (tasks, rows, s), true);
        let (log_std, std_tape) = self.log_std_rows(obs, z, tasks, true);
        let eps = normals(rng, s * tasks * rows * a_dim);
        let (action, log_prob) = tanh_gaussian_rows(&nets.mean, &log_std, &eps, a_dim);

        // The mean over every network's rows.
        let total = (s * tasks * a_dim * rows) as f64;
        let penalty = (nets.penalty / total) as f32;
        let l1 = (w_g.iter().map(|x| f64::from(x.abs())).sum::<f64>() / count.max(1) as f64) as f32;
        let target = target_ratio(self.iteration, self.cfg.hard_epoch, self.cfg.target_ratio)
            * (w * a_dim) as f32;
        let (select, constrain, expected) = match self.cfg.selector {
            Selector::Path => {
                let mut expected = vec![0.0f32; tasks];
                for a in 0..a_dim {
                    for (t, e) in expected.iter_mut().enumerate() {
                        let at = (a * tasks + t) * w;
                        *e += logits[at..at + w].iter().map(|&x| sigmoid(x)).sum::<f32>();
                    }
                }
                let hinge = expected.iter().map(|&e| (e - target).max(0.0)).sum::<f32>()
                    / tasks as f32
                    / a_dim as f32;
                let bound = self.cfg.logit_bound;
                let box_c = logits
                    .iter()
                    .map(|&x| (x - bound).max(0.0) + (-x - bound).max(0.0))
                    .sum::<f32>()
                    / tasks as f32;
                (hinge, box_c, expected)
            }
            Selector::L1 => (0.0, 0.0, Vec::new()),
        };
        let l1_weight = self.l1_weight();
        let extra = vec![
            select * self.cfg.spls,
            constrain * self.cfg.constrain_scale,
            penalty * self.cfg.penalty_scale,
            l1 * l1_weight,
        ];
        let tape = CspRowsTape {
            tasks,
            rows,
            samples: s,
            generators,
            w_g,
            logits,
            masks,
            mask,
            nets: nets.tapes,
            std_tape,
            eps,
            mean: nets.mean,
            expected,
            target,
            l1_weight,
        };
        RowsForward::new(action, log_prob, s, extra, tape)
    }

    /// The backward of [`CspPolicy::train_rows`] (its tape and actions): every parameter's
    /// gradient.
    pub(super) fn train_rows_backward(
        &self,
        (tape, action): (&CspRowsTape, &[f32]),
        d_action: &[f32],
        d_log_prob: f32,
    ) -> Vec<Option<Vec<f32>>> {
        assert_eq!(
            d_action.len(),
            action.len(),
            "backward: action gradient size"
        );

        // The sample: d mean and d log std (summed over the sample blocks that share it), then
        // through the clamp.
        let raw_log_std = tape.std_tape.output(0);
        let log_std: Vec<f32> = raw_log_std
            .iter()
            .map(|v| v.clamp(LOG_STD_MIN, LOG_STD_MAX))
            .collect();
        let (d_mean, mut d_log_std) = tanh_gaussian_rows_backward(
            (&tape.mean, &log_std, &tape.eps),
            action,
            d_action,
            d_log_prob,
        );
        for (d, raw) in d_log_std.iter_mut().zip(raw_log_std) {
            if !(LOG_STD_MIN..=LOG_STD_MAX).contains(raw) {
                *d = 0.0;
            }
        }

        // The symbolic networks and their generators beside the log-std net: they share no
        // parameter.
        let (mut grads, std_grads) = rayon::join(
            || self.generators_backward(tape, &d_mean),
            || {
                self.std_net
                    .backward_rows(&tape.std_tape, &d_log_std, Wanted::PARAMS)
                    .params
                    .expect("asked for")
            },
        );
        grads.extend(std_grads.into_iter().map(Some));
        grads
    }

    /// The part of [`CspPolicy::train_rows_backward`] from the gradient of the networks' means,
    /// `d_mean: [S * T * B, A]`: the gradients of the generators' parameters (`constw`,
    /// `constb`, then `score`; `None` for a net that got none).
    fn generators_backward(&self, tape: &CspRowsTape, d_mean: &[f32]) -> Vec<Option<Vec<f32>>> {
        let a_dim = self.sizes.action_dim;
        let (tasks, rows, s) = (tape.tasks, tape.rows, tape.samples);
        let (w, bn) = (self.arch.num_weights(), self.arch.num_biases());
        let count = a_dim * tasks * w;

        // The symbolic networks: gradients of each network's effective weights and biases.
        let layout = Layout::new(&self.arch);
        let penalty_weight = self.cfg.penalty_scale / (s * tasks * a_dim * rows) as f32;
        let net_grads: Vec<(Vec<f32>, Vec<f32>)> = (0..s * tasks * a_dim)
            .into_par_iter()
            .map(|net| {
                let (sample, t, a) = net_indices(net, tasks, a_dim);
                let w_eff = effective_weights((&tape.w_g, &tape.mask), net, (tasks, a_dim, w));
                let st = sample * tasks + t;
                let d_out: Vec<f32> = (0..rows)
                    .map(|r| d_mean[(st * rows + r) * a_dim + a])
                    .collect();
                net_backward(
                    &layout,
                    &tape.nets[net],
                    &w_eff,
                    &d_out,
                    penalty_weight,
                    (w, bn),
                )
            })
            .collect();

        // Back to the generators: weights through the masks (summed over the samples in sample
        // order), masks through the selector. Each generated `(a, t)` block is its own task.
        // The network of `sample` on generated block `at = a * T + t` (`net_indices` inverted).
        let net_of = |sample: usize, at: usize| (sample * tasks + at % tasks) * a_dim + at / tasks;
        let l1_grad = tape.l1_weight / count.max(1) as f32;
        let mut d_w_g = vec![0.0f32; count];
        d_w_g.par_chunks_mut(w).enumerate().for_each(|(at, d)| {
            let gen_at = at * w;
            for sample in 0..s {
                let dw = &net_grads[net_of(sample, at)].0;
                let mask = &tape.mask[sample * count + gen_at..sample * count + gen_at + w];
                for k in 0..w {
                    d[k] += dw[k] * mask[k];
                }
            }
            for (d, &x) in d.iter_mut().zip(&tape.w_g[gen_at..gen_at + w]) {
                *d += l1_grad * sign(x);
            }
        });
        let mut d_b_g = vec![0.0f32; a_dim * tasks * bn];
        for (at, d) in d_b_g.chunks_exact_mut(bn).enumerate() {
            for sample in 0..s {
                let db = &net_grads[net_of(sample, at)].1;
                d.iter_mut().zip(db).for_each(|(d, g)| *d += g);
            }
        }
        let d_logits = match &tape.masks {
            Masks::Relaxed { soft, kappa } => {
                let mut d = vec![0.0f32; count];
                let hinge = self.cfg.spls / tasks as f32 / a_dim as f32;
                let box_c = self.cfg.constrain_scale / tasks as f32;
                let bound = self.cfg.logit_bound;
                d.par_chunks_mut(w).enumerate().for_each(|(at, d)| {
                    let t = at % tasks;
                    for (k, d) in d.iter_mut().enumerate() {
                        let i = at * w + k;
                        let x = tape.logits[i];
                        let p = sigmoid(x);
                        let dp_dx = p * (1.0 - p);
                        let d_logit_p = relaxed_log_odds_slope(p);
                        let mut g = 0.0f32;
                        for sample in 0..s {
                            // d mask = d w_eff * w_g.
                            let d_mask = net_grads[net_of(sample, at)].0[k] * tape.w_g[i];
                            let sv = soft[sample * count + i];
                            g += d_mask * kappa * sv * (1.0 - sv);
                        }
                        *d = g * d_logit_p;
                        if tape.expected[t] - tape.target > 0.0 {
                            *d += hinge * dp_dx;
                        }
                        if x - bound > 0.0 {
                            *d += box_c;
                        }
                        if -x - bound > 0.0 {
                            *d -= box_c;
                        }
                    }
                });
                Some(d)
            }
            Masks::Fixed => None,
        };

        // The three generators side by side.
        let nets = [Some(&d_w_g), Some(&d_b_g), d_logits.as_ref()];
        let per_net: Vec<Vec<Option<Vec<f32>>>> = [&self.constw, &self.constb, &self.score]
            .into_par_iter()
            .enumerate()
            .map(|(i, ens)| match (nets[i], tape.generators.get(i)) {
                (Some(d), Some(gt)) => {
                    let g = ens.backward_rows(gt, d, Wanted::PARAMS);
                    g.params.expect("asked for").into_iter().map(Some).collect()
                }
                _ => vec![None; ens.params().len()],
            })
            .collect();
        per_net.into_iter().flatten().collect()
    }

    /// [`crate::policies::TrainPolicy::forward_target`] on plain buffers.
    pub(super) fn target_rows(
        &self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> (Vec<f32>, Vec<f32>) {
        let a_dim = self.sizes.action_dim;
        let n = self.sizes.obs_dim;
        let rows = obs.len() / n.max(1) / tasks.max(1);
        let count = a_dim * tasks * self.arch.num_weights();
        let (_, [w_g, b_g, logits]) = self.generate_rows(z, tasks, false);
        let keep: Vec<f32> = match self.cfg.selector {
            Selector::Path => uniforms(rng, count)
                .iter()
                .zip(&logits)
                .map(|(&u, &x)| if u < sigmoid(x) { 1.0 } else { 0.0 })
                .collect(),
            Selector::L1 if self.l1_pruning() => w_g
                .iter()
                .map(|x| if x.abs() > 0.01 { 1.0 } else { 0.0 })
                .collect(),
            Selector::L1 => vec![1.0; count],
        };
        let layout = Layout::new(&self.arch);
        let nets = self.symbolic_rows(&layout, obs, (&w_g, &b_g, &keep), (tasks, rows, 1), false);
        let (log_std, _) = self.log_std_rows(obs, z, tasks, false);
        let eps = normals(rng, tasks * rows * a_dim);
        tanh_gaussian_rows(&nets.mean, &log_std, &eps, a_dim)
    }
}

/// `sign(x)` with `sign(0) = 0`, the derivative of `|x|` autodiff uses.
fn sign(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}
