use super::*;
use crate::nn::rng::seeded;
use crate::nn::{infer_device, tensor2, to_scalar, train_device};
use csp_core::dense::evaluate_trace;
use csp_core::ops::Op;

fn sizes(obs_dim: usize, action_dim: usize) -> PolicySizes {
    PolicySizes {
        obs_dim,
        action_dim,
        latent_dim: 5,
    }
}

fn small(arch: ArchKind) -> CspPolicy {
    let cfg = CspConfig {
        arch,
        context_hidden: 16,
        std_hidden: 8,
        ..Default::default()
    };
    cfg.init(sizes(4, 2), &mut seeded(0, 0), &train_device())
}

#[test]
fn schedules_match_the_reference() {
    assert_eq!(temperature(0, 25, 0.03), 1.0);
    assert!((temperature(25, 25, 0.03) - 0.03).abs() < 1e-7);
    assert!((temperature(100, 25, 0.03) - 0.03).abs() < 1e-7);
    assert!((temperature(10, 20, 0.03) - (0.97 * 0.5 + 0.03)).abs() < 1e-6);
    assert_eq!(target_ratio(0, 25, 0.002), 1.0);
    assert!((target_ratio(25, 25, 0.002) - 0.002).abs() < 1e-7);
    // Parabolic: at half way the ratio has fallen by a quarter of its range.
    let half = target_ratio(10, 20, 0.0);
    assert!((half - 0.75).abs() < 1e-6);
}

/// The autograd forward with a hard mask equals csp-core's masked dense evaluation, and the
/// penalty equals the mean over rows of csp-core's reference penalty.
#[test]
fn autograd_forward_equals_csp_core() {
    let device = infer_device();
    let mut rng = seeded(5, 1);
    for kind in ArchKind::ALL {
        for n in [4usize, 11] {
            let arch = Arch::new(kind, n).unwrap();
            let (w, b) = (arch.num_weights(), arch.num_biases());
            let nets = 3;
            let rows = 7;
            let weights: Vec<f32> = (0..nets * w).map(|_| rng.random_range(-1.5..1.5)).collect();
            let mask: Vec<bool> = (0..nets * w).map(|_| rng.random::<f32>() < 0.05).collect();
            let biases: Vec<f32> = (0..nets * b).map(|_| rng.random_range(-1.0..1.0)).collect();
            let obs: Vec<f32> = (0..nets * rows * n)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let w_eff: Vec<f32> = weights
                .iter()
                .zip(&mask)
                .map(|(&v, &m)| if m { v } else { 0.0 })
                .collect();
            let out = symbolic::forward(
                &arch,
                tensor3(obs.clone(), [nets, rows, n], &device),
                tensor2(w_eff, nets, w, &device),
                tensor2(biases.clone(), nets, b, &device),
                true,
            );
            let got = to_vec(out.output);
            let mut pen = 0.0f64;
            for k in 0..nets {
                let p = NetworkParams {
                    weights: &weights[k * w..(k + 1) * w],
                    mask: &mask[k * w..(k + 1) * w],
                    biases: &biases[k * b..(k + 1) * b],
                };
                for r in 0..rows {
                    let o = &obs[(k * rows + r) * n..(k * rows + r + 1) * n];
                    let t = evaluate_trace(&arch, &p, o).unwrap();
                    pen += t.penalty as f64;
                    let g = got[k * rows + r];
                    // Matrix products sum in another order than csp-core's input-order sum; the
                    // stacked mul/div/exp layers amplify that rounding (docs/design.md section 17).
                    let tol = 1e-3 * t.output.abs().max(1.0);
                    assert!(
                        (g - t.output).abs() <= tol,
                        "{kind:?} n={n} net {k} row {r}: autograd {g} vs csp-core {}",
                        t.output
                    );
                }
            }
            let pen = pen / (nets * rows) as f64;
            let got_pen = to_scalar(out.penalty) as f64;
            assert!(
                (got_pen - pen).abs() <= 1e-4 * pen.abs().max(1.0),
                "{kind:?}: penalty {got_pen} vs {pen}"
            );
        }
    }
}

#[test]
fn training_forward_has_the_right_shapes_and_gradients() {
    let mut p = small(ArchKind::Arranged0);
    let dev = train_device();
    let (t, b) = (3, 5);
    let mut rng = seeded(2, 2);
    let obs = tensor3(normals(&mut rng, t * b * 4), [t, b, 4], &dev);
    let z = tensor2(normals(&mut rng, t * 5), t, 5, &dev);
    let out = p.forward_train(obs.clone(), z.clone(), &mut rng);
    assert_eq!(out.samples, 2);
    assert_eq!(out.action.dims(), [2 * t, b, 2]);
    assert_eq!(out.log_prob.dims(), [2 * t, b, 1]);
    assert_eq!(out.extra_losses.len(), p.loss_terms().len());
    let mut loss = out.log_prob.mean() + out.action.sum().mul_scalar(0.1);
    for e in out.extra_losses {
        loss = loss + e;
    }
    let grads = loss.backward();
    for param in p.params() {
        let g = param.grad(&grads).expect("every parameter gets a gradient");
        assert!(g.iter().all(|v| v.is_finite()), "{}", param.name());
        assert!(
            g.iter().any(|v| *v != 0.0),
            "{} has a zero gradient",
            param.name()
        );
    }
    let (a, lp) = p.forward_target(obs, z, &mut rng);
    assert_eq!(a.dims(), [t, b, 2]);
    assert_eq!(lp.dims(), [t, b, 1]);
}

#[test]
fn rollout_acts_through_csp_core() {
    let mut p = small(ArchKind::Arranged0);
    let mut rng = seeded(3, 3);
    let z = [0.3f32, -0.2, 0.1, 0.0, 0.5];
    p.set_rollout_z(&z, &mut rng);
    let (g, mask) = p.rollout_policy();
    // The selector starts with logits near 3: about 95% of the weights are on.
    let on = mask.iter().filter(|m| **m).count() as f64 / mask.len() as f64;
    assert!((0.9..0.99).contains(&on), "{on}");
    let obs = [0.01f32, -0.02, 0.03, 0.04];
    let means = p.symbolic_means(g, mask, &obs);
    let (g, mask) = (g.clone(), mask.to_vec());
    let act = p.act(&obs, true, &mut rng);
    let w = p.arch().num_weights();
    let b = p.arch().num_biases();
    for d in 0..2 {
        let params = NetworkParams {
            weights: &g.weights[d * w..(d + 1) * w],
            mask: &mask[d * w..(d + 1) * w],
            biases: &g.biases[d * b..(d + 1) * b],
        };
        let m = evaluate(p.arch(), &params, &obs).unwrap();
        assert_eq!(means[d], m);
        assert_eq!(act[d], m.tanh());
    }
    assert!(p.rollout_selected_paths() > 100.0);
}

#[test]
fn l1_ablation_prunes_after_hard_epoch() {
    let cfg = CspConfig {
        selector: Selector::L1,
        context_hidden: 8,
        hard_epoch: 2,
        ..Default::default()
    };
    let mut p = cfg.init(sizes(4, 1), &mut seeded(0, 0), &train_device());
    let mut rng = seeded(1, 1);
    p.set_rollout_z(&[0.0; 5], &mut rng);
    assert!(p.rollout_policy().1.iter().all(|m| *m));
    p.begin_iteration(2);
    p.set_rollout_z(&[0.0; 5], &mut rng);
    let (g, mask) = p.rollout_policy();
    for (w, m) in g.weights.iter().zip(mask) {
        assert_eq!(*m, w.abs() >= 0.01);
    }
}

/// The fused operator layers give the values, the penalty and the gradients of the graph built
/// from burn's element-wise ops. Layer by layer, on units that reach past every operator's safe
/// region (the same inputs into both forms), they agree element by element; so does the whole
/// network (gradients with respect to observations, weights and biases) on moderate inputs.
/// Whole networks on wide inputs are not compared: there the stacked mul, div and exp layers
/// turn the last-bit differences of csp-core's libm and burn's kernels into different branches.
#[test]
fn fused_layers_match_burns_autodiff() {
    let dev = train_device();
    let mut rng = seeded(9, 4);
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 * a.abs().max(b.abs()).max(1.0);
    // Element by element, or within 1e-5 of the tensor's largest entry (the whole networks'
    // gradients sum terms of very different sizes).
    let check = |what: String, f: &[f32], g: &[f32]| {
        assert_eq!(f.len(), g.len());
        let largest = g.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(largest > 0.0, "{what}: the gradient reaches");
        for (i, (a, b)) in f.iter().zip(g).enumerate() {
            assert!(
                close(*a, *b) || (a - b).abs() <= 1e-5 * largest,
                "{what}[{i}]: fused {a} vs graph {b} (largest {largest})"
            );
        }
    };
    let n = 5;
    for kind in ArchKind::ALL {
        let arch = Arch::new(kind, n).unwrap();
        // One layer at a time, on wide units.
        for layer in arch.layers() {
            let (nets, rows, u) = (3, 11, layer.units);
            let hv: Vec<f32> = (0..nets * rows * u)
                .map(|i| {
                    let x: f32 = rng.random_range(-12.0..12.0);
                    if i % 5 == 0 { 15.0 * x } else { x }
                })
                .collect();
            let weights: Vec<f32> = (0..nets * rows * layer.ops.len())
                .map(|i| 0.5 + (i % 7) as f32 * 0.1)
                .collect();
            let run = |fused: bool| {
                let h = tensor3(hv.clone(), [nets, rows, u], &dev).require_grad();
                let (o, pen) = if fused {
                    symbolic::layer_ops(&layer, h.clone(), true)
                } else {
                    symbolic::graph_layer_ops(&layer, h.clone(), true)
                };
                let pen = pen.expect("training gives a penalty");
                let wt = tensor3(weights.clone(), [nets, rows, layer.ops.len()], &dev);
                let (values, p) = (to_vec(o.clone()), to_scalar(pen.clone()));
                let g = ((o * wt).sum() + pen.mul_scalar(3.0)).backward();
                (values, p, to_vec(h.grad(&g).expect("gradient")))
            };
            let ((vf, pf, gf), (vg, pg, gg)) = (run(true), run(false));
            let what = format!("{kind:?} layer {}", layer.index);
            for (i, (a, b)) in vf.iter().zip(&vg).enumerate() {
                assert!(close(*a, *b), "{what} output {i}: fused {a} vs graph {b}");
            }
            assert!(close(pf, pg), "{what} penalty: fused {pf} vs graph {pg}");
            let penalised = layer
                .ops
                .iter()
                .any(|op| matches!(op, Op::Mul | Op::Div | Op::Log | Op::Exp));
            assert_eq!(pg > 0.0, penalised, "{what}: penalty {pg}");
            check(format!("{what} d/dh"), &gf, &gg);
            // Without training, the value alone and no penalty.
            let h = tensor3(hv.clone(), [nets, rows, u], &infer_device());
            let (o, pen) = symbolic::layer_ops(&layer, h, false);
            assert!(pen.is_none());
            assert_eq!(
                to_vec(o),
                vf,
                "{what}: the value is the same without gradients"
            );
        }
        // The whole network, on moderate inputs.
        let (w, b, nets, rows) = (arch.num_weights(), arch.num_biases(), 4, 9);
        let wv: Vec<f32> = (0..nets * w).map(|_| rng.random_range(-0.5..0.5)).collect();
        let bv: Vec<f32> = (0..nets * b).map(|_| rng.random_range(-1.0..1.0)).collect();
        let ov: Vec<f32> = (0..nets * rows * n)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let run = |fused: bool| {
            let obs = tensor3(ov.clone(), [nets, rows, n], &dev).require_grad();
            let wt = tensor2(wv.clone(), nets, w, &dev).require_grad();
            let bt = tensor2(bv.clone(), nets, b, &dev).require_grad();
            let forward = if fused {
                symbolic::forward
            } else {
                symbolic::forward_graph
            };
            let out = forward(&arch, obs.clone(), wt.clone(), bt.clone(), true);
            let weights = tensor3(
                (0..nets * rows)
                    .map(|i| 0.5 + (i % 7) as f32 * 0.1)
                    .collect(),
                [nets, rows, 1],
                &dev,
            );
            let values = to_vec(out.output.clone());
            let penalty = to_scalar(out.penalty.clone());
            let g = ((out.output * weights).sum() + out.penalty.mul_scalar(3.0)).backward();
            let grads = [
                to_vec(obs.grad(&g).expect("gradient")),
                to_vec(wt.grad(&g).expect("gradient")),
                to_vec(bt.grad(&g).expect("gradient")),
            ];
            (values, penalty, grads)
        };
        let ((vf, pf, gf), (vg, pg, gg)) = (run(true), run(false));
        for (i, (a, b)) in vf.iter().zip(&vg).enumerate() {
            assert!(close(*a, *b), "{kind:?} output {i}: fused {a} vs graph {b}");
        }
        assert!(close(pf, pg), "{kind:?} penalty: fused {pf} vs graph {pg}");
        for (what, (f, g)) in ["obs", "weights", "biases"].iter().zip(gf.iter().zip(&gg)) {
            check(format!("{kind:?} d/d{what}"), f, g);
        }
    }
}

/// A policy of `arch` and sizes with the given selector settings, at iteration `iteration`.
fn rows_case(
    arch: ArchKind,
    dims: (usize, usize),
    selector: Selector,
    straight_through: bool,
    iteration: usize,
) -> CspPolicy {
    rows_case_with_logits(arch, dims, selector, straight_through, iteration, 16.0)
}

/// [`rows_case`] with the selector's last-layer bias drawn from `±logit_bias / 2`.
fn rows_case_with_logits(
    arch: ArchKind,
    (obs_dim, action_dim): (usize, usize),
    selector: Selector,
    straight_through: bool,
    iteration: usize,
    logit_bias: f32,
) -> CspPolicy {
    let cfg = CspConfig {
        arch,
        context_hidden: 16,
        std_hidden: 8,
        hard_epoch: 4,
        selector,
        straight_through,
        // Large enough that the box constraint, the hinge and the L1 term all have gradients.
        constrain_scale: 0.5,
        l1_max_scale: 0.3,
        ..Default::default()
    };
    let mut p = cfg.init(
        sizes(obs_dim, action_dim),
        &mut seeded(9, 0),
        &train_device(),
    );
    p.begin_iteration(iteration);
    // Spread the selector's logits past the box bounds and the generated weights around the
    // L1 ablation's pruning threshold.
    for param in p.params_mut() {
        // Logits around both box bounds by default.
        let scale = if param.name() == "csp.score.b2" {
            logit_bias
        } else {
            1.0
        };
        let mut rng = seeded(param.len() as u64, 3);
        let v: Vec<f32> = (0..param.len())
            .map(|_| rng.random_range(-0.5f32..0.5) * scale)
            .collect();
        param.set_data(v);
    }
    p
}

/// `policy` with its selector's logit box at `±bound` (`csp.logit_bound`).
fn with_logit_bound(mut policy: CspPolicy, bound: f32) -> CspPolicy {
    let cfg = CspConfig {
        logit_bound: bound,
        ..policy.config().clone()
    };
    policy.set_config(cfg).expect("same shapes");
    policy
}

fn near(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

/// The forward on plain buffers gives the graph form's values (same noise from the same seed),
/// and its backward gives burn's autodiff gradient of
/// `sum(action * c) + k sum(log_prob) + sum(extras)` for every parameter.
#[test]
fn rows_forward_and_backward_match_the_graph() {
    let dev = train_device();
    // The last value is `csp.logit_bound`: the logits reach about ±8, so 3 moves the box's
    // edges among them.
    let cases = [
        (ArchKind::Arranged0, (4, 1), Selector::Path, false, 1, 6.0),
        (ArchKind::Arranged0, (3, 2), Selector::Path, true, 2, 6.0),
        (ArchKind::Arranged1, (11, 3), Selector::Path, false, 6, 6.0),
        (ArchKind::Arranged0, (4, 2), Selector::Path, false, 2, 3.0),
        (ArchKind::Plain, (4, 2), Selector::Path, false, 0, 6.0),
        (
            ArchKind::DenseUnarranged,
            (3, 1),
            Selector::L1,
            false,
            1,
            6.0,
        ),
        (ArchKind::Arranged0, (4, 2), Selector::L1, false, 5, 6.0),
    ];
    for (case, (kind, dims, selector, st, iteration, bound)) in cases.into_iter().enumerate() {
        let what =
            format!("case {case} ({kind:?}, {dims:?}, {selector:?}, st {st}, bound {bound})");
        let mut policy = with_logit_bound(rows_case(kind, dims, selector, st, iteration), bound);
        let (n, a) = dims;
        let (t, b) = (3, 5);
        let mut rng = seeded(case as u64, 1);
        let obs: Vec<f32> = (0..t * b * n)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let z: Vec<f32> = (0..t * 5).map(|_| rng.random_range(-1.0..1.0)).collect();

        let fwd = policy
            .forward_train_rows(&obs, &z, t, &mut seeded(40, case as u64))
            .expect("CSP has a rows forward");
        let out = policy.forward_train(
            tensor2(obs.clone(), t * b, n, &dev).reshape([t, b, n]),
            tensor2(z.clone(), t, 5, &dev),
            &mut seeded(40, case as u64),
        );
        let s = out.samples;
        assert_eq!(fwd.samples, s);
        let graph_action = to_vec(out.action.clone());
        let graph_lp = to_vec(out.log_prob.clone());
        assert_eq!(fwd.action.len(), graph_action.len(), "{what}");
        for (i, (x, y)) in fwd.action.iter().zip(&graph_action).enumerate() {
            assert!(near(*x, *y, 1e-4), "{what} action {i}: {x} vs graph {y}");
        }
        for (i, (x, y)) in fwd.log_prob.iter().zip(&graph_lp).enumerate() {
            assert!(near(*x, *y, 1e-3), "{what} log_prob {i}: {x} vs graph {y}");
        }
        for (i, (x, e)) in fwd.extra_losses.iter().zip(&out.extra_losses).enumerate() {
            let y = to_scalar(e.clone());
            assert!(near(*x, y, 1e-4), "{what} extra {i}: {x} vs graph {y}");
        }

        let c: Vec<f32> = (0..s * t * b * a)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let k = 0.37f32;
        let mut loss = (out.action * crate::nn::tensor3(c.clone(), [s * t, b, a], &dev)).sum()
            + out.log_prob.sum().mul_scalar(k);
        for e in out.extra_losses {
            loss = loss + e;
        }
        let grads = loss.backward();
        let own = policy.backward_train_rows(&fwd, &c, k);
        let params = policy.params();
        assert_eq!(own.len(), params.len(), "{what}");
        for (p, g) in params.iter().zip(&own) {
            let want = p.grad(&grads);
            assert_eq!(want.is_some(), g.is_some(), "{what} {}: reached", p.name());
            let (Some(want), Some(g)) = (want, g) else {
                continue;
            };
            let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
            for (i, (x, y)) in g.iter().zip(&want).enumerate() {
                assert!(
                    (x - y).abs() <= 2e-3 * scale,
                    "{what} {} [{i}]: {x} vs graph {y} (largest {scale})",
                    p.name()
                );
            }
        }
    }
}

/// The box term is `constrain_scale` times the summed excess of every logit over
/// `±logit_bound`, per task: computed by hand from the generated probabilities, for the
/// authors' bound, a narrower one and one past every logit (no term at all).
#[test]
fn logit_box_follows_its_bound() {
    let (n, a, t, b) = (4, 2, 3, 5);
    let mut rng = seeded(7, 1);
    let obs: Vec<f32> = (0..t * b * n)
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();
    let z: Vec<f32> = (0..t * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut terms = Vec::new();
    for bound in [6.0f32, 3.0, 15.0] {
        let mut policy = with_logit_bound(
            rows_case(ArchKind::Arranged0, (n, a), Selector::Path, false, 1),
            bound,
        );
        let scale = policy.config().constrain_scale;
        let mut want = 0.0f64;
        for task in 0..t {
            let g = policy.generate(&z[task * 5..(task + 1) * 5]);
            for &p in &g.probs {
                let logit = f64::from(p / (1.0 - p)).ln();
                want += (logit - f64::from(bound)).max(0.0) + (-logit - f64::from(bound)).max(0.0);
            }
        }
        let want = (want / t as f64) as f32 * scale;
        let fwd = policy
            .forward_train_rows(&obs, &z, t, &mut seeded(40, 0))
            .expect("CSP has a rows forward");
        let got = fwd.extra_losses[1];
        assert!(
            near(got, want, 1e-3),
            "bound {bound}: box term {got}, by hand {want}"
        );
        terms.push(got);
    }
    assert!(
        terms[1] > terms[0] && terms[0] > 0.0,
        "a narrower box costs more: {terms:?}"
    );
    assert_eq!(terms[2], 0.0, "no logit reaches 15");
}

/// Logits far past the box bounds, where `sigmoid` rounds to exactly 0 or 1 in f32: the relaxed
/// mask's log-odds stay finite and so does every gradient, on plain buffers and in the graph.
/// (With `(1 + eps) - p` instead of `(1 - p) + eps` a logit above about 16.6 gave an infinite
/// log-odds and a NaN gradient, and a run at reward scale 5 on InvertedDoublePendulum diverged.)
#[test]
fn saturated_selector_logits_keep_every_gradient_finite() {
    for (x, want) in [
        (0.0f32, 0.0f32),
        (17.0, 46.0517),
        (40.0, 46.0517),
        (-40.0, -40.0),
    ] {
        let (log_odds, d) = (
            relaxed_log_odds(sigmoid(x)),
            relaxed_log_odds_slope(sigmoid(x)),
        );
        assert!(
            (log_odds - want).abs() <= 1e-3 * (1.0 + want.abs()) && d.is_finite(),
            "log-odds at {x}: {log_odds} (want {want}), derivative {d}"
        );
    }
    assert_eq!(
        relaxed_log_odds_slope(sigmoid(40.0)),
        0.0,
        "p is exactly 1: no gradient"
    );

    let dev = train_device();
    let (n, a, t, b) = (4, 2, 3, 5);
    let mut policy =
        rows_case_with_logits(ArchKind::Arranged0, (n, a), Selector::Path, false, 2, 80.0);
    let mut rng = seeded(11, 1);
    let obs: Vec<f32> = (0..t * b * n)
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();
    let z: Vec<f32> = (0..t * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
    let fwd = policy
        .forward_train_rows(&obs, &z, t, &mut seeded(41, 0))
        .expect("CSP has a rows forward");
    let logits = policy.generate_rows(&z, t, false).1[2].clone();
    assert!(
        logits.iter().filter(|x| x.abs() > 20.0).count() > logits.len() / 2,
        "most logits saturate"
    );
    let c: Vec<f32> = (0..fwd.action.len())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    for g in policy
        .backward_train_rows(&fwd, &c, 0.37)
        .into_iter()
        .flatten()
    {
        assert!(
            g.iter().all(|v| v.is_finite()),
            "a non-finite rows gradient"
        );
    }
    let out = policy.forward_train(
        tensor2(obs, t * b, n, &dev).reshape([t, b, n]),
        tensor2(z, t, 5, &dev),
        &mut seeded(41, 0),
    );
    let s = out.samples;
    let mut loss = (out.action * crate::nn::tensor3(c, [s * t, b, a], &dev)).sum()
        + out.log_prob.sum().mul_scalar(0.37);
    for e in out.extra_losses {
        loss = loss + e;
    }
    let grads = loss.backward();
    for p in policy.params() {
        if let Some(g) = p.grad(&grads) {
            assert!(
                g.iter().all(|v| v.is_finite()),
                "graph gradient of {}",
                p.name()
            );
        }
    }
}

/// The critic target's forward on plain buffers gives the graph form's actions and
/// log-probabilities.
#[test]
fn rows_target_matches_the_graph() {
    let inner = infer_device();
    for (case, (selector, iteration)) in [(Selector::Path, 1), (Selector::L1, 5)]
        .into_iter()
        .enumerate()
    {
        let mut policy = rows_case(ArchKind::Arranged0, (4, 2), selector, false, iteration);
        let (t, b, n) = (2, 6, 4);
        let mut rng = seeded(case as u64, 2);
        let obs: Vec<f32> = (0..t * b * n)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let z: Vec<f32> = (0..t * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (act, lp) = policy
            .forward_target_rows(&obs, &z, t, &mut seeded(41, case as u64))
            .expect("CSP has a rows target");
        let (ga, glp) = policy.forward_target(
            tensor2(obs, t * b, n, &inner).reshape([t, b, n]),
            tensor2(z, t, 5, &inner),
            &mut seeded(41, case as u64),
        );
        for (x, y) in act.iter().zip(&to_vec(ga)) {
            assert!(near(*x, *y, 1e-4), "{selector:?} action: {x} vs graph {y}");
        }
        for (x, y) in lp.iter().zip(&to_vec(glp)) {
            assert!(
                near(*x, *y, 1e-3),
                "{selector:?} log_prob: {x} vs graph {y}"
            );
        }
    }
}

/// The networks' work splits over the pool's threads without changing a bit.
#[test]
fn rows_are_the_same_at_one_and_two_threads() {
    let run = |threads: usize| {
        crate::nn::in_pool(threads, || {
            let mut policy = rows_case(ArchKind::Arranged0, (5, 3), Selector::Path, false, 1);
            let (t, b) = (4, 9);
            let mut rng = seeded(2, 2);
            let obs: Vec<f32> = (0..t * b * 5)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let z: Vec<f32> = (0..t * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
            let fwd = policy
                .forward_train_rows(&obs, &z, t, &mut seeded(3, 3))
                .expect("rows forward");
            let c = vec![0.5f32; fwd.action.len()];
            let g = policy.backward_train_rows(&fwd, &c, 0.1);
            (fwd.action, fwd.log_prob, fwd.extra_losses, g)
        })
    };
    // Compared as a whole; printing them would flood the log.
    assert!(run(1) == run(2), "one thread and two differ");
}
