//! Replays the traces that `tools/record_traces.py` recorded from Gymnasium's own CartPole-v1 and
//! Pendulum-v1 (`tests/fixtures/gym/*.json`) through the Rust envs and compares every step.
//!
//! Tolerances:
//! - observations: `|rust - gym| <= OBS_TOL * max(1, |gym|)` with `OBS_TOL = 1e-6`, i.e. at most
//!   about eight f32 ulps. Both sides compute in f64 with the same operation order and round to
//!   f32, so the observations should agree exactly; the only expected source of difference is
//!   `sin`/`cos`: CartPole uses the `libm` crate (shared with the device), NumPy calls the
//!   platform's libm (glibc), and the two may differ by one f64 ulp, which reaches an
//!   observation only when it flips an f32 rounding. (On AVX-512 machines NumPy may use its own
//!   SIMD `sin`/`cos`; the tolerance leaves room for that.)
//! - rewards: relative `1e-9` (CartPole's are exactly 0 or 1).
//! - `terminated` and `truncated`: exactly.
//!
//! The test prints the largest differences it saw.

use csp_host::envs;
use serde_json::Value;
#[path = "common/traces.rs"]
mod traces;
use traces::f32s;

const OBS_TOL: f64 = 1e-6;
const REWARD_REL_TOL: f64 = 1e-9;

#[derive(Default, Debug)]
struct Worst {
    obs_abs: f64,
    obs_mismatches: usize,
    obs_values: usize,
    reward_rel: f64,
    reward_abs: f64,
}

fn replay(name: &str, trace: &Value, worst: &mut Worst) -> usize {
    let id = trace["env"].as_str().unwrap();
    let spec = envs::env_spec(id).unwrap();
    let mut env = envs::make_env(id, 0).unwrap();
    env.set_task_params(&spec.task_from_json(&trace["task"]).unwrap())
        .unwrap();

    let mut compare_obs = |got: &[f32], want: &[f32], at: &str| {
        assert_eq!(got.len(), want.len(), "{name} {at}: obs length");
        for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
            let d = (f64::from(g) - f64::from(w)).abs();
            worst.obs_abs = worst.obs_abs.max(d);
            worst.obs_values += 1;
            if g != w {
                worst.obs_mismatches += 1;
            }
            assert!(
                d <= OBS_TOL * f64::from(w).abs().max(1.0),
                "{name} {at}: obs[{k}] {g} vs Gymnasium {w}"
            );
        }
    };

    let obs = env.reset_to_state(&trace["state"]).unwrap();
    compare_obs(&obs, &f32s(&trace["initial_obs"]), "initial");

    let actions = trace["actions"].as_array().unwrap();
    let steps = trace["steps"].as_array().unwrap();
    assert_eq!(actions.len(), steps.len(), "{name}");
    assert!(!steps.is_empty(), "{name}");
    for (t, (a, want)) in actions.iter().zip(steps).enumerate() {
        let at = format!("step {t}");
        let step = env.step(&f32s(a)).unwrap();
        compare_obs(&step.obs, &f32s(&want["obs"]), &at);
        let r = want["reward"].as_f64().unwrap();
        let d = (step.reward - r).abs();
        worst.reward_abs = worst.reward_abs.max(d);
        worst.reward_rel = worst.reward_rel.max(d / r.abs().max(1e-300));
        assert!(
            d <= REWARD_REL_TOL * r.abs() || d == 0.0,
            "{name} {at}: reward {} vs Gymnasium {r}",
            step.reward
        );
        assert_eq!(
            step.terminated,
            want["terminated"].as_bool().unwrap(),
            "{name} {at}"
        );
        assert_eq!(
            step.truncated,
            want["truncated"].as_bool().unwrap(),
            "{name} {at}"
        );
    }
    steps.len()
}

#[test]
fn rust_envs_reproduce_gymnasium_traces() {
    let files = traces::load("gym", 1);
    let mut per_env = std::collections::BTreeMap::<String, usize>::new();
    let mut worst = Worst::default();
    for (stem, trace) in &files {
        let n = replay(stem, trace, &mut worst);
        *per_env
            .entry(stem.split('_').next().unwrap().to_string())
            .or_default() += n;
    }
    println!(
        "replayed {} traces, steps per env {per_env:?}; worst: {worst:?}",
        files.len()
    );
    // Every env of the registry that claims a Gymnasium original has traces.
    assert!(
        per_env.get("cartpole").is_some_and(|&n| n >= 200),
        "{per_env:?}"
    );
    assert!(
        per_env.get("pendulum").is_some_and(|&n| n >= 200),
        "{per_env:?}"
    );
}
