//! Replays the traces that `tools/record_mujoco_traces.py` recorded from Gymnasium 1.4.0's own
//! InvertedDoublePendulum-v5, Hopper-v5, Walker2d-v5 and HalfCheetah-v5 on the PyPI
//! `mujoco==3.17.0` package (`tests/fixtures/mujoco/*.json`) through the Rust envs and compares
//! every step. Needs the `mujoco` feature (`bash scripts/setup-mujoco.sh` first):
//!
//! ```text
//! cargo test -p csp-host --features mujoco --test mujoco_parity -- --nocapture
//! ```
//!
//! Both sides run the same `libmujoco.so.3.17.0` on the same model files with the same calls
//! (`mj_resetData`, set qpos/qvel, `mj_forward`; per step `ctrl`, `frame_skip` x `mj_step`,
//! `mj_rnePostConstraint`), so the physics agrees to the bit; the only differences expected are
//! in what is computed outside MuJoCo.
//!
//! Tolerances:
//! - observations: the Rust env returns Gymnasium's float64 observation rounded to f32, so
//!   `|rust - gym| <= OBS_TOL * max(1, |gym|)` with `OBS_TOL = 1e-6` (f32 rounding is at most
//!   6e-8 relative; the rest is room for NumPy's SIMD `sin`/`cos` in InvertedDoublePendulum's
//!   observation, which may differ from glibc's by an ulp).
//! - rewards: `|rust - gym| <= REWARD_TOL * max(1, |gym|)` with `REWARD_TOL = 1e-12` (both
//!   compute the same f64 and f32 terms in the same order; the measured difference is 0).
//! - `terminated` and `truncated`: exactly.
//!
//! The test prints the worst differences per env.

#![cfg(feature = "mujoco")]

use csp_host::envs;
use serde_json::Value;
use std::collections::BTreeMap;
#[path = "common/traces.rs"]
mod traces;
use traces::{f32s, f64s};

const OBS_TOL: f64 = 1e-6;
const REWARD_TOL: f64 = 1e-12;

/// The largest differences seen for one env.
#[derive(Default, Debug)]
struct Worst {
    steps: usize,
    /// Largest `|rust - gym|` of an observation value (rust's f32 widened).
    obs_abs: f64,
    /// Largest `|rust - gym| / max(1, |gym|)`.
    obs_rel: f64,
    /// Observation values whose f32 differs from Gymnasium's value rounded to f32.
    obs_f32_mismatches: usize,
    obs_values: usize,
    reward_abs: f64,
}

fn replay(name: &str, trace: &Value, worst: &mut BTreeMap<String, Worst>) {
    let id = trace["env"].as_str().unwrap();
    let spec = envs::env_spec(id).unwrap();
    let mut env = envs::make_env(id, 0).unwrap();
    env.set_task_params(&spec.task_from_json(&trace["task"]).unwrap())
        .unwrap();
    let w = worst.entry(id.to_string()).or_default();

    let mut compare_obs = |got: &[f32], want: &[f64], at: &str| {
        assert_eq!(got.len(), want.len(), "{name} {at}: obs length");
        for (k, (&g, &x)) in got.iter().zip(want).enumerate() {
            let d = (f64::from(g) - x).abs();
            let rel = d / x.abs().max(1.0);
            w.obs_abs = w.obs_abs.max(d);
            w.obs_rel = w.obs_rel.max(rel);
            w.obs_values += 1;
            if g != x as f32 {
                w.obs_f32_mismatches += 1;
            }
            assert!(rel <= OBS_TOL, "{name} {at}: obs[{k}] {g} vs Gymnasium {x}");
        }
    };

    let obs = env.reset_to_state(&trace["state"]).unwrap();
    compare_obs(&obs, &f64s(&trace["initial_obs"]), "initial");

    let actions = trace["actions"].as_array().unwrap();
    let steps = trace["steps"].as_array().unwrap();
    assert_eq!(actions.len(), steps.len(), "{name}");
    assert!(!steps.is_empty(), "{name}");
    for (t, (a, want)) in actions.iter().zip(steps).enumerate() {
        let at = format!("step {t}");
        let step = env.step(&f32s(a)).unwrap();
        compare_obs(&step.obs, &f64s(&want["obs"]), &at);
        let r = want["reward"].as_f64().unwrap();
        let d = (step.reward - r).abs();
        w.reward_abs = w.reward_abs.max(d);
        assert!(
            d <= REWARD_TOL * r.abs().max(1.0),
            "{name} {at}: reward {} vs Gymnasium {r}",
            step.reward
        );
        assert_eq!(
            step.terminated,
            want["terminated"].as_bool().unwrap(),
            "{name} {at}: terminated"
        );
        assert_eq!(
            step.truncated,
            want["truncated"].as_bool().unwrap(),
            "{name} {at}: truncated"
        );
    }
    w.steps += steps.len();
}

#[test]
fn mujoco_envs_reproduce_gymnasium_traces() {
    let files = traces::load("mujoco", 4);
    let mut worst = BTreeMap::new();
    for (name, trace) in &files {
        replay(name, trace, &mut worst);
    }
    println!("replayed {} traces", files.len());
    for (id, w) in &worst {
        println!("{id}: {w:?}");
    }
    // Every MuJoCo env has traces.
    for id in envs::MUJOCO_ENV_IDS {
        assert!(
            worst.get(id).is_some_and(|w| w.steps >= 20),
            "too few steps for {id}: {worst:?}"
        );
    }
}
