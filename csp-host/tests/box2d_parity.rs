//! Replays the traces recorded from Gymnasium's own LunarLanderContinuous-v3
//! (`tools/record_box2d_traces.py`, fixtures in `tests/fixtures/box2d/`) through `lunarlander-g`.
//!
//! Each trace gives the env's `reset_to_state` object (terrain draws, initial force and every
//! step's dispersion draws), the actions, and Gymnasium's observation, reward, `terminated` and
//! `truncated` of every step. The test measures and prints, per trace, the largest absolute
//! observation and reward differences and the first step at which the observation difference
//! passes 1e-6, 1e-4 and 1e-2.
//!
//! Measured here (wrapped2d 0.4.2's Box2D 2.3.1 built by cmake against the `Box2D==2.3.10` wheel
//! that Gymnasium 1.4.0 installs): four of the seven traces (up to 600 steps, including the
//! 600-step hover and a landing) agree to the bit in every observation and reward; in two more
//! the largest observation difference is one f32 ulp (9.7e-8, reward 5.6e-6), and in the last
//! (`random_g11_5`) it passes 1e-6 only on step 96 of 97, just before the crash (4.8e-6, reward
//! 5.2e-5). Nothing passes 1e-4. The test holds, over whole episodes (up to 600 steps): observations within
//! [`OBS_TOLERANCE`] = 1e-5, rewards within [`REWARD_TOLERANCE`] = 1e-3, and `terminated`,
//! `truncated` and both leg-contact flags identical on every step.

use csp_host::envs::{env_spec, make_env};
#[path = "common/traces.rs"]
mod traces;

/// What one replay measured.
struct Drift {
    steps: usize,
    max_obs: f64,
    max_reward: f64,
    first_past: [Option<usize>; 3],
    flags_mismatch: Option<usize>,
}

fn replay(trace: &serde_json::Value) -> Drift {
    let spec = env_spec("lunarlander-g").unwrap();
    let mut env = make_env("lunarlander-g", 0).unwrap();
    env.set_task_params(&spec.task_from_json(&trace["task"]).unwrap())
        .unwrap();
    let first = env.reset_to_state(&trace["state"]).unwrap();
    let mut drift = Drift {
        steps: 0,
        max_obs: 0.0,
        max_reward: 0.0,
        first_past: [None; 3],
        flags_mismatch: None,
    };
    let note = |step: usize, rust: &[f32], gym: &[f64], drift: &mut Drift| {
        let d = rust
            .iter()
            .zip(gym)
            .map(|(r, g)| (f64::from(*r) - f64::from(*g as f32)).abs())
            .fold(0.0, f64::max);
        drift.max_obs = drift.max_obs.max(d);
        for (k, tol) in [1e-6, 1e-4, 1e-2].into_iter().enumerate() {
            if d > tol && drift.first_past[k].is_none() {
                drift.first_past[k] = Some(step);
            }
        }
    };
    note(0, &first, &traces::f64s(&trace["initial_obs"]), &mut drift);
    for (i, step) in trace["steps"].as_array().unwrap().iter().enumerate() {
        let action: Vec<f32> = traces::f64s(&step["action"])
            .iter()
            .map(|a| *a as f32)
            .collect();
        let s = env.step(&action).unwrap();
        drift.steps = i + 1;
        note(i + 1, &s.obs, &traces::f64s(&step["obs"]), &mut drift);
        let reward = step["reward"].as_f64().unwrap();
        drift.max_reward = drift.max_reward.max((s.reward - reward).abs());
        let flags = (s.terminated, s.truncated, s.obs[6] == 1.0, s.obs[7] == 1.0);
        let gym_obs = traces::f64s(&step["obs"]);
        let gym_flags = (
            step["terminated"].as_bool().unwrap(),
            step["truncated"].as_bool().unwrap(),
            gym_obs[6] == 1.0,
            gym_obs[7] == 1.0,
        );
        if flags != gym_flags && drift.flags_mismatch.is_none() {
            drift.flags_mismatch = Some(i + 1);
        }
    }
    drift
}

#[test]
fn lunarlander_matches_gymnasium() {
    let fmt = |s: Option<usize>| s.map_or("never".to_string(), |s| format!("step {s}"));
    let mut failures = Vec::new();
    for (name, trace) in traces::load("box2d", 5) {
        let d = replay(&trace);
        println!(
            "{name:>14}: {:>4} steps, max |obs diff| {:.3e}, max |reward diff| {:.3e}, past 1e-6: \
             {}, 1e-4: {}, 1e-2: {}, flags differ: {}",
            d.steps,
            d.max_obs,
            d.max_reward,
            fmt(d.first_past[0]),
            fmt(d.first_past[1]),
            fmt(d.first_past[2]),
            fmt(d.flags_mismatch),
        );
        if let Some(s) = d.flags_mismatch {
            failures.push(format!(
                "{name}: terminated/truncated/contact flags differ at step {s}"
            ));
        }
        if d.max_obs > OBS_TOLERANCE {
            failures.push(format!(
                "{name}: max |obs diff| {:e} > {OBS_TOLERANCE:e}",
                d.max_obs
            ));
        }
        if d.max_reward > REWARD_TOLERANCE {
            failures.push(format!(
                "{name}: max |reward diff| {:e} > {REWARD_TOLERANCE:e}",
                d.max_reward
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Largest absolute observation difference allowed on any step.
const OBS_TOLERANCE: f64 = 1e-5;
/// Largest absolute reward difference allowed on any step (the shaping is 100 x observation
/// differences, so 100 x [`OBS_TOLERANCE`]).
const REWARD_TOLERANCE: f64 = 1e-3;
