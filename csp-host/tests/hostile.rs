//! Hostile numbers into every policy kind the trainer has (PEARL's MLP, Hyper, the CSP agent),
//! untrained, in both rollout modes: NaN, +-inf and huge observations never panic, give actions
//! of the right length that are finite in [-1, 1] or NaN (the documented contract of
//! `Policy::act`), and the env rejects every NaN action with an error. The compiled CSP policies
//! (csp-core, the generated code, the firmware) have their own tests: they return errors.

use csp_host::config::TrainConfig;
use csp_host::envs::{EnvError, make_env};
use csp_host::nn::rng::seeded;
use csp_host::policies::{PolicyKind, PolicySizes};
use csp_host::train::build_policy;

#[test]
fn hostile_observations_never_panic_and_nan_actions_are_rejected_by_the_env() {
    let env_id = "cartpole-fl-ood";
    let hostile = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        3e38,
        -3e38,
        1e30,
        1e10,
    ];
    let mut nan_actions = 0;
    for policy in [PolicyKind::Pearl, PolicyKind::Hyper, PolicyKind::Csp] {
        let train = TrainConfig::resolve(env_id, "quick", &[]).unwrap();
        let mut env = make_env(env_id, 0).unwrap();
        let sizes = PolicySizes {
            obs_dim: env.obs_dim(),
            action_dim: env.action_dim(),
            latent_dim: train.encoder.latent_dim,
        };
        let (n, a) = (sizes.obs_dim, sizes.action_dim);
        let mut rng = seeded(1, 1);
        let device = csp_host::nn::infer_device();
        let mut any = build_policy(policy, env_id, &train, sizes, &mut rng, &device).unwrap();
        let p = any.actor();
        p.set_rollout_z(&[0.1, -0.2, 0.3, 0.0, 0.5], &mut rng);
        for &h in &hostile {
            for slot in 0..n {
                let mut obs = vec![0.01f32; n];
                obs[slot] = h;
                for deterministic in [true, false] {
                    let act = p.act(&obs, deterministic, &mut rng);
                    assert_eq!(act.len(), a, "{policy}");
                    for v in &act {
                        assert!(
                            v.is_nan() || (-1.0..=1.0).contains(v),
                            "{policy}: obs {obs:?} gave {v}"
                        );
                    }
                    if act.iter().any(|v| v.is_nan()) {
                        nan_actions += 1;
                        env.set_task(0).unwrap();
                        env.reset(0);
                        assert!(
                            matches!(env.step(&act), Err(EnvError::NonFiniteAction { .. })),
                            "{policy}: the env accepted a NaN action"
                        );
                    }
                }
            }
        }
    }
    assert!(nan_actions > 0, "the NaN path was exercised");
}

/// Every env of this build (the MuJoCo ones too with `--features mujoco`): NaN and infinite
/// actions and actions of the wrong length are errors that leave the episode running, and huge
/// finite actions are clipped to the box, never a panic or a non-finite observation.
#[test]
fn every_env_rejects_bad_actions_and_clips_huge_ones() {
    for spec in csp_host::envs::env_specs() {
        let mut env = make_env(spec.id, 0).unwrap();
        env.set_task(0).unwrap();
        env.reset(3);
        let a = env.action_dim();
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            for slot in 0..a {
                let mut act = vec![0.0f32; a];
                act[slot] = bad;
                assert!(
                    matches!(env.step(&act), Err(EnvError::NonFiniteAction { index, .. }) if index == slot),
                    "{}: {act:?} accepted",
                    spec.id
                );
            }
        }
        assert!(
            matches!(env.step(&vec![0.0; a + 1]), Err(EnvError::ActionDim { .. })),
            "{}",
            spec.id
        );
        for t in 0..20 {
            let huge = if t % 2 == 0 { 3e38 } else { -1e30 };
            let step = env.step(&vec![huge; a]).unwrap();
            assert!(
                step.obs.iter().all(|v| v.is_finite()) && step.reward.is_finite(),
                "{}: step {t} gave {step:?}",
                spec.id
            );
            if step.terminated || step.truncated {
                break;
            }
        }
    }
}
