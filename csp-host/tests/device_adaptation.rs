//! The trainer (csp-host: burn's batched encoder, the plain-Rust generator) and csp-core's
//! on-device adaptation agree on the same transitions: z, coefficients, biases, selection
//! probabilities and the mask; and the adapter blob round-trips what it was given.

use csp_core::adapter::{Adapter, WeightFormat};
use csp_host::adapter::{
    LoggedTransition, adapt_transitions, adapter_bytes, parse_json, trainer_reference,
};
use csp_host::nn::rng::{normals, seeded};
use csp_host::nn::{Parameters, train_device};
use csp_host::pearl::encoder::ContextEncoder;
use csp_host::policies::PolicySizes;
use csp_host::policies::csp::{CspConfig, CspPolicy};

/// A randomly initialised agent, its weights spread wider than at initialisation so that the
/// selection probabilities fall on both sides of 0.5 and the posterior moves.
fn agent(seed: u64, obs: usize, act: usize, next_obs: bool) -> (CspPolicy, ContextEncoder) {
    let dev = train_device();
    let mut rng = seeded(seed, 0);
    let sizes = PolicySizes {
        obs_dim: obs,
        action_dim: act,
        latent_dim: 5,
    };
    let cfg = CspConfig {
        context_hidden: 16,
        ..CspConfig::default()
    };
    let mut policy = CspPolicy::new(cfg, sizes, &mut rng, &dev);
    let c = if next_obs {
        2 * obs + act + 1
    } else {
        obs + act + 1
    };
    let mut encoder = ContextEncoder::new(c, &[32, 32], 5, &mut rng, &dev);
    for p in policy.params_mut().into_iter().chain(encoder.params_mut()) {
        let noise = normals(&mut rng, p.len());
        let spread: Vec<f32> = p
            .data()
            .iter()
            .zip(noise)
            .map(|(v, e)| v + 0.3 * e)
            .collect();
        p.set_data(spread);
    }
    (policy, encoder)
}

fn transitions(seed: u64, n: usize, obs: usize, act: usize) -> Vec<LoggedTransition> {
    let mut rng = seeded(seed, 7);
    (0..n)
        .map(|_| {
            let o = normals(&mut rng, obs);
            let a = normals(&mut rng, act).iter().map(|x| x.tanh()).collect();
            let next = o
                .iter()
                .zip(normals(&mut rng, obs))
                .map(|(x, e)| x + 0.1 * e)
                .collect();
            LoggedTransition {
                obs: o,
                action: a,
                reward: normals(&mut rng, 1)[0],
                next_obs: next,
            }
        })
        .collect()
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn trainer_and_device_adaptation_agree() {
    for (seed, obs, act, next_obs, rows) in [
        (1, 4, 1, true, 200),
        (2, 3, 2, false, 37),
        (3, 6, 3, true, 1),
    ] {
        let (policy, encoder) = agent(seed, obs, act, next_obs);
        let bytes = adapter_bytes(&policy, &encoder, WeightFormat::F32).unwrap();
        let adapter = Adapter::decode(&bytes).unwrap();
        assert_eq!(adapter.use_next_obs(), next_obs);
        let ts = transitions(seed, rows, obs, act);
        let dev = adapt_transitions(&bytes, &ts, 1, 3, &[]).unwrap();
        let (belief, g, mask) = trainer_reference(&policy, &encoder, &ts);
        assert_eq!(dev.transitions as usize, rows);
        // z and the spread: the host's gemm products against csp-core's scalar loops.
        for d in 0..5 {
            assert!(
                close(dev.z[d], belief.mu[d], 1e-4),
                "seed {seed} z[{d}]: {} vs {}",
                dev.z[d],
                belief.mu[d]
            );
            assert!(
                close(dev.variance[d], belief.var[d], 1e-4),
                "seed {seed} var[{d}]: {} vs {}",
                dev.variance[d],
                belief.var[d]
            );
        }
        if rows > 1 {
            // One factor may be wider than the prior (the trainer multiplies no prior in); many
            // narrow it.
            assert!(
                belief.var.iter().all(|v| *v < 1.0),
                "seed {seed}: the transitions narrow the posterior"
            );
        }
        // At the same z the generator is the same arithmetic in the same order: the same bits.
        let same = policy.generate(&dev.z);
        assert_eq!(dev.weights, same.weights, "seed {seed}: coefficients");
        assert_eq!(dev.biases, same.biases, "seed {seed}: biases");
        for (p, q) in dev.probs.iter().zip(&same.probs) {
            assert!((p - q).abs() <= 1e-6, "seed {seed}: probability {p} vs {q}");
        }
        // At the trainer's z (within 1e-4 of the device's): close coefficients and the same mask
        // except for probabilities within a hair of 0.5.
        let w_tol = g.weights.iter().map(|w| w.abs()).fold(0.0f32, f32::max) * 1e-3;
        for (a, b) in dev.weights.iter().zip(&g.weights) {
            assert!((a - b).abs() <= w_tol.max(1e-4), "seed {seed}: {a} vs {b}");
        }
        let mut differ = 0;
        for ((m, q), p) in dev.mask.iter().zip(&mask).zip(&g.probs) {
            if m != q {
                assert!(
                    (p - 0.5).abs() < 1e-3,
                    "seed {seed}: mask differs at p = {p}"
                );
                differ += 1;
            }
        }
        assert!(differ <= 2, "seed {seed}: {differ} mask flags differ");
        let on = mask.iter().filter(|m| **m).count();
        assert!(
            on > 0 && on < mask.len(),
            "seed {seed}: the mask selects some paths"
        );
        // The bank holds the compiled policy of exactly that mask.
        let policy_ref = dev.bank.policy(0).unwrap();
        assert_eq!(policy_ref.context().id, 3);
        let w = policy.arch().num_weights();
        for d in 0..act {
            let paths =
                csp_core::compile::selected_paths(policy.arch(), &dev.mask[d * w..(d + 1) * w])
                    .unwrap();
            assert_eq!(policy_ref.selected_paths(d), Some(paths));
        }
    }
}

#[test]
fn the_prior_policy_and_bad_transitions() {
    let (policy, encoder) = agent(4, 4, 1, true);
    let bytes = adapter_bytes(&policy, &encoder, WeightFormat::F32).unwrap();
    let prior = adapt_transitions(&bytes, &[], 0, 0, &[]).unwrap();
    assert_eq!(prior.z, vec![0.0; 5]);
    assert_eq!(prior.variance, vec![1.0; 5]);
    assert_eq!(prior.weights, policy.generate(&[0.0; 5]).weights);
    let e = adapt_transitions(&bytes, &[], 1, 0, &[]).unwrap_err();
    assert!(e.to_string().contains("too few transitions"), "{e}");
    let bad = parse_json(
        r#"[{"obs": [0, 0, 0, 0], "action": [2], "reward": 1, "next_obs": [0, 0, 0, 0]}]"#,
        4,
        1,
    )
    .unwrap();
    let e = adapt_transitions(&bytes, &bad, 1, 0, &[]).unwrap_err();
    assert!(
        e.to_string()
            .contains("transition 0: transition action outside [-1, 1]"),
        "{e}"
    );
}
