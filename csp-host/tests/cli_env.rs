//! `csp envs` and `csp env rollout` through the real binary, including their error messages.

use csp_host::envs;
use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Output};

fn csp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_csp"))
        .args(args)
        .output()
        .expect("run csp")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A per-test temporary folder, removed when the test ends.
struct Scratch(PathBuf);

impl Scratch {
    fn new(test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("csp-cli-env-{}-{test}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    /// A file in the folder.
    fn file(&self, name: &str, contents: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, contents).unwrap();
        p
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs csp, expects failure and returns stderr.
fn fails(args: &[&str]) -> String {
    let o = csp(args);
    assert!(
        !o.status.success(),
        "csp {args:?} should fail; stdout {}",
        stdout(&o)
    );
    let e = stderr(&o);
    assert!(e.starts_with("error: "), "{e}");
    e
}

fn rollout_json(args: &[&str]) -> Vec<Value> {
    let o = csp(args);
    assert!(o.status.success(), "csp {args:?}: {}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).expect("stdout is JSON");
    v.as_array().expect("a JSON array").clone()
}

#[test]
fn envs_lists_ids_and_parameters() {
    let o = csp(&["envs"]);
    assert!(o.status.success());
    let text = stdout(&o);
    for word in [
        "cartpole-fl-ood",
        "pendulum-params",
        "force_mag",
        "length",
        "CartPole-v1",
    ] {
        assert!(text.contains(word), "{word} missing from:\n{text}");
    }
    assert!(text.contains("[1, 5) or [15, 20)"), "{text}");

    let o = csp(&["envs", "--json"]);
    assert!(o.status.success());
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let list = v.as_array().unwrap();
    assert_eq!(list.len(), envs::env_specs().len());
    let cp = list.iter().find(|e| e["id"] == "cartpole-fl-ood").unwrap();
    assert_eq!(cp["obs_dim"], 4);
    assert_eq!(cp["num_train_tasks"], 40);
    assert_eq!(cp["params"][0]["name"], "force_mag");
    assert_eq!(
        cp["params"][0]["test"],
        serde_json::json!([[1.0, 5.0], [15.0, 20.0]])
    );
    let pe = list.iter().find(|e| e["id"] == "pendulum-params").unwrap();
    assert_eq!(pe["state_doc"], "[theta, theta_dot]");
}

#[test]
fn cartpole_rollout_matches_the_library() {
    let scratch = Scratch::new("cartpole");
    let acts = scratch.file("acts.json", "[0.5, [-1], 1, 0.25, 3.0]");
    let out = rollout_json(&[
        "env",
        "rollout",
        "--env",
        "cartpole-fl-ood",
        "--task",
        r#"{"force_mag": 12.0, "length": 0.6}"#,
        "--state",
        "[0.01, 0, 0.02, 0]",
        "--actions",
        acts.to_str().unwrap(),
    ]);
    assert_eq!(out.len(), 5);
    let mut env = envs::make_env("cartpole-fl-ood", 0).unwrap();
    let spec = envs::env_spec("cartpole-fl-ood").unwrap();
    env.set_task_params(
        &spec
            .task_from_json(&serde_json::json!({"force_mag": 12.0, "length": 0.6}))
            .unwrap(),
    )
    .unwrap();
    env.reset_to_state(&serde_json::json!([0.01, 0, 0.02, 0]))
        .unwrap();
    for (got, a) in out.iter().zip([0.5f32, -1.0, 1.0, 0.25, 3.0]) {
        let want = env.step(&[a]).unwrap();
        let obs: Vec<f32> = got["obs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(obs, want.obs);
        assert_eq!(got["reward"].as_f64().unwrap(), want.reward);
        assert_eq!(got["terminated"].as_bool().unwrap(), want.terminated);
        assert_eq!(got["truncated"].as_bool().unwrap(), want.truncated);
    }
}

#[test]
fn rollout_reproduces_a_gymnasium_trace() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/gym/pendulum_light_spin.json"
    );
    let trace: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let scratch = Scratch::new("trace");
    let acts = scratch.file("acts.json", &trace["actions"].to_string());
    let out = rollout_json(&[
        "env",
        "rollout",
        "--env",
        "pendulum-params",
        "--task",
        &trace["task"].to_string(),
        "--state",
        &trace["state"].to_string(),
        "--actions",
        acts.to_str().unwrap(),
    ]);
    let steps = trace["steps"].as_array().unwrap();
    assert_eq!(out.len(), steps.len());
    for (got, want) in out.iter().zip(steps) {
        assert_eq!(got, want, "CLI output and Gymnasium trace differ");
    }
}

#[test]
fn rollout_defaults_and_options() {
    // No --task and no --state: Gymnasium's parameters, a seeded reset; deterministic.
    let scratch = Scratch::new("defaults");
    let acts = scratch.file("acts.json", "[0, 0, 0]");
    let a = acts.to_str().unwrap();
    let one = rollout_json(&["env", "rollout", "--env", "pendulum-params", "--actions", a]);
    let two = rollout_json(&["env", "rollout", "--env", "pendulum-params", "--actions", a]);
    assert_eq!(one, two);
    assert_eq!(one.len(), 3);
    let other = rollout_json(&[
        "env",
        "rollout",
        "--env",
        "pendulum-params",
        "--seed",
        "5",
        "--actions",
        a,
    ]);
    assert_ne!(one, other);
    // A task of the list.
    let listed = rollout_json(&[
        "env",
        "rollout",
        "--env",
        "cartpole-fl-ood",
        "--task-index",
        "45",
        "--actions",
        a,
    ]);
    assert_eq!(listed.len(), 3);
    // --stop-on-done stops at the terminating step.
    let acts = scratch.file("many.json", &serde_json::json!(vec![1.0; 50]).to_string());
    let many = [
        "env",
        "rollout",
        "--env",
        "cartpole-fl-ood",
        "--state",
        "[0, 0, 0.2, 2.0]",
        "--actions",
        acts.to_str().unwrap(),
    ];
    let all = rollout_json(&many);
    assert_eq!(all.len(), 50);
    let mut stop = many.to_vec();
    stop.push("--stop-on-done");
    let stopped = rollout_json(&stop);
    assert_eq!(stopped.len(), 1);
    assert_eq!(stopped[0]["terminated"], true);
    assert_eq!(stopped[0]["reward"], 1.0);
    assert_eq!(all[1]["reward"], 0.0, "Gymnasium pays 0 after termination");
}

#[test]
fn rollout_errors_are_clear() {
    let scratch = Scratch::new("errors");
    let acts = scratch.file("acts.json", "[0.1, 0.2]");
    let a = acts.to_str().unwrap();
    let base = |extra: &[&'static str]| {
        let mut v = vec!["env", "rollout", "--actions", a];
        v.extend_from_slice(extra);
        fails(&v)
    };

    let e = base(&["--env", "cartpole"]);
    assert!(e.contains("unknown environment `cartpole`"), "{e}");
    assert!(
        e.contains("cartpole-fl-ood") && e.contains("pendulum-params"),
        "{e}"
    );

    let e = base(&["--env", "cartpole-fl-ood", "--task", r#"{"force": 3}"#]);
    assert!(e.contains("unknown parameter `force`"), "{e}");
    assert!(e.contains("valid keys: force_mag, length"), "{e}");

    let e = base(&[
        "--env",
        "pendulum-params",
        "--task",
        r#"{"g": 9.8, "mass": 2}"#,
    ]);
    assert!(e.contains("valid keys: g, m, l"), "{e}");

    let e = base(&["--env", "cartpole-fl-ood", "--task", "{force_mag: 3}"]);
    assert!(e.contains("--task is not valid JSON"), "{e}");

    let e = base(&["--env", "cartpole-fl-ood", "--task", r#"{"length": 0}"#]);
    assert!(e.contains("`length` must be a finite number > 0"), "{e}");

    let e = base(&["--env", "cartpole-fl-ood", "--state", "[0.1, 0.2]"]);
    assert!(
        e.contains("expected 4 values [x, x_dot, theta, theta_dot], got 2"),
        "{e}"
    );

    let e = base(&[
        "--env",
        "pendulum-params",
        "--state",
        "[0.1, 0.2, 0.3, 0.4]",
    ]);
    assert!(
        e.contains("expected 2 values [theta, theta_dot], got 4"),
        "{e}"
    );

    let e = base(&["--env", "cartpole-fl-ood", "--task-index", "50"]);
    assert!(
        e.contains("task index 50 is out of range (the env has 50 tasks)"),
        "{e}"
    );

    let missing = std::env::temp_dir().join("csp-cli-env-no-such-dir/acts.json");
    let e = fails(&[
        "env",
        "rollout",
        "--env",
        "cartpole-fl-ood",
        "--actions",
        missing.to_str().unwrap(),
    ]);
    assert!(
        e.contains("cannot read actions file") && e.contains("acts.json"),
        "{e}"
    );

    // 1e300 is a finite JSON number but not a finite f32.
    let inf = scratch.file("inf.json", "[0.1, [1e300]]");
    let e = fails(&[
        "env",
        "rollout",
        "--env",
        "cartpole-fl-ood",
        "--actions",
        inf.to_str().unwrap(),
    ]);
    assert!(
        e.contains("step 1: action value 0 is not finite (inf)"),
        "{e}"
    );

    let wide = scratch.file("wide.json", "[[0.1, 0.2]]");
    let e = fails(&[
        "env",
        "rollout",
        "--env",
        "pendulum-params",
        "--actions",
        wide.to_str().unwrap(),
    ]);
    assert!(e.contains("has 2 values, the environment takes 1"), "{e}");

    let text = scratch.file("text.json", r#"["left"]"#);
    let e = fails(&[
        "env",
        "rollout",
        "--env",
        "pendulum-params",
        "--actions",
        text.to_str().unwrap(),
    ]);
    assert!(e.contains("`\"left\"` is not a number"), "{e}");

    let bad = scratch.file("bad.json", "[0.1,");
    let e = fails(&[
        "env",
        "rollout",
        "--env",
        "pendulum-params",
        "--actions",
        bad.to_str().unwrap(),
    ]);
    assert!(e.contains("is not valid JSON"), "{e}");
}

#[test]
fn help_has_an_example() {
    let o = csp(&["env", "rollout", "--help"]);
    assert!(o.status.success());
    let h = stdout(&o);
    assert!(h.contains("csp env rollout --env cartpole-fl-ood"), "{h}");
    assert!(
        h.contains("--task") && h.contains("--state") && h.contains("--actions"),
        "{h}"
    );
}

#[test]
fn random_baseline_matches_the_library_and_is_reproducible() {
    let o = csp(&[
        "env",
        "random",
        "--env",
        "cartpole-fl-ood",
        "--seed",
        "4",
        "--episodes",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let per_task: Vec<f64> = v["per_task"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let mut env = envs::make_env("cartpole-fl-ood", 4).unwrap();
    let test: Vec<usize> = (env.num_train_tasks()..env.tasks().len()).collect();
    let expected = envs::random_policy_returns(env.as_mut(), &test, 2, 4).unwrap();
    assert_eq!(per_task, expected);
    let mean = expected.iter().sum::<f64>() / expected.len() as f64;
    assert_eq!(v["mean"].as_f64().unwrap(), mean);
    assert_eq!(v["tasks"], "test");

    let text = stdout(&csp(&[
        "env",
        "random",
        "--env",
        "cartpole-fl-ood",
        "--seed",
        "4",
        "--episodes",
        "2",
    ]));
    assert!(text.contains("10 test tasks x 2 episodes"), "{text}");
    let e = fails(&["env", "random", "--env", "nope"]);
    assert!(e.contains("unknown environment `nope`"), "{e}");
}

/// HalfCheetah's committed bank runs toward its out-of-distribution goals on its own: a random
/// policy scores about -582 on these tasks and a standing cheetah about -550.
#[cfg(feature = "mujoco")]
#[test]
fn eval_runs_the_committed_cheetah_bank_alone() {
    let (_, v) = eval_committed_bank("cheetah-vel-ood");
    assert_eq!(v["per_task"].as_array().unwrap().len(), 15);
    // docs/results/README.md section 13.5: -237.0 over 10 episodes.
    assert!(v["mean_return"].as_f64().unwrap() > -400.0, "{v}");
}

/// `csp eval --bank docs/results/banks/ENV.bin --env ENV --episodes 1 --json` must succeed:
/// the bank's path and its parsed report.
#[cfg(feature = "mujoco")]
fn eval_committed_bank(env: &str) -> (String, Value) {
    let bank = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../docs/results/banks/{env}.bin"))
        .to_str()
        .unwrap()
        .to_string();
    let args = [
        "eval",
        "--bank",
        &bank,
        "--env",
        env,
        "--episodes",
        "1",
        "--json",
    ];
    let o = csp(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = serde_json::from_str(&stdout(&o)).unwrap();
    (bank, v)
}

/// A bank keeps at most eight task values per context, and Hopper's tasks have 37: `eval --bank`
/// finds each context's task in the env's fixed task list and checks it against the kept values.
#[cfg(feature = "mujoco")]
#[test]
fn eval_runs_a_committed_mujoco_bank_alone() {
    let (bank, v) = eval_committed_bank("hopper-params");
    let bank = bank.as_str();
    let per_task = v["per_task"].as_array().unwrap();
    assert_eq!(per_task.len(), 10);
    for t in per_task {
        assert_eq!(t["params"].as_object().map(|p| p.len()), Some(37), "{t}");
    }
    // A random policy scores about 21 on these tasks; the exported bank hops (section 13 of
    // docs/results/README.md: about 460 over 10 episodes).
    assert!(v["mean_return"].as_f64().unwrap() > 250.0, "{v}");
    // Another env's bank is refused in one line.
    let e = fails(&["eval", "--bank", bank, "--env", "walker2d-params"]);
    assert!(
        e.starts_with("error: the bank does not fit env walker2d-params"),
        "{e}"
    );
}

/// Every grid file in `examples/` plans: its envs, policies, presets and settings exist, so the
/// commands that docs/results/README.md gives with them work.
#[cfg(feature = "mujoco")]
#[test]
fn every_example_grid_plans() {
    let scratch = Scratch::new("example-grids");
    let examples = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples");
    let mut planned = Vec::new();
    for entry in std::fs::read_dir(&examples).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if !(name.starts_with("grid-") && name.ends_with(".toml")) {
            continue;
        }
        let out = scratch.0.join(&name);
        let o = csp(&[
            "grid",
            "plan",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(stdout(&o).contains("next: csp grid run"), "{name}");
        planned.push(name);
    }
    assert!(
        planned.iter().any(|n| n == "grid-figure3-cheetah.toml") && planned.len() >= 5,
        "{planned:?}"
    );
}
