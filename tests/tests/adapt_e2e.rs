//! Train (tiny) -> export the adapter -> the prior policy logs transitions on an unseen test task
//! -> `csp adapt` -> a bank that `csp eval --bank` runs. Checks on the way: the logged file holds
//! what was played; the CLI's bank is the library's (csp-core's adaptation) to the byte, from the
//! JSON and the CSV form of the same log; z agrees with the trainer's own posterior.

mod common;

use common::{csp, run_ok, scratch, train_tiny};
use csp_host::adapter::{adapt_transitions, read_adapter, read_transitions, trainer_reference};
use csp_host::train::{CspAgent, RunDir};

#[test]
fn a_tiny_agent_adapts_from_its_own_transitions() {
    let d = scratch("adapt-e2e");
    let run = d.join("run");
    train_tiny("csp", 0, &run);
    let adapter = d.join("adapter.bin");
    let exported = d.join("exported.bin");
    let out = run_ok(
        "csp export --adapter --out",
        csp()
            .arg("export")
            .arg(&run)
            .args(["--episodes", "1", "--adapter"])
            .arg(&adapter)
            .arg("--out")
            .arg(&exported),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("encoder [32, 32], generator [16, 16]"),
        "{text}"
    );
    assert!(exported.exists());

    let prior = d.join("prior.bin");
    run_ok(
        "csp adapt --prior",
        csp()
            .arg("adapt")
            .arg(&adapter)
            .args(["--prior", "--env", "cartpole-fl-ood", "--out"])
            .arg(&prior),
    );
    let log = d.join("log.json");
    let task = "45"; // a test task: 40 train tasks come first
    run_ok(
        "csp env rollout --bank --transitions-out",
        csp()
            .args([
                "env",
                "rollout",
                "--env",
                "cartpole-fl-ood",
                "--task-index",
                task,
            ])
            .args(["--steps", "120", "--bank"])
            .arg(&prior)
            .arg("--transitions-out")
            .arg(&log),
    );
    let ts = read_transitions(&log, 4, 1).unwrap();
    assert_eq!(ts.len(), 120);
    assert!(
        ts.iter()
            .all(|t| t.action[0].abs() <= 1.0 && t.reward == 1.0)
    );
    // Consecutive transitions chain, except where an episode ended and the env was reset.
    let chained = ts.windows(2).filter(|w| w[0].next_obs == w[1].obs).count();
    assert!(chained >= 100, "{chained} of 119 transitions chain");

    let adapted = d.join("adapted.bin");
    let out = run_ok(
        "csp adapt",
        csp()
            .arg("adapt")
            .arg(&adapter)
            .arg("--transitions")
            .arg(&log)
            .args(["--env", "cartpole-fl-ood", "--task-index", task, "--json"])
            .arg("--out")
            .arg(&adapted),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["transitions"], 120);
    let std: Vec<f64> = serde_json::from_value(v["std"].clone()).unwrap();
    assert_eq!(std.len(), 5);
    assert!(std.iter().all(|s| *s > 0.0 && *s < 1.0), "{std:?}");

    // The CLI wrote exactly what the library makes; the CSV form of the log makes the same.
    let bytes = read_adapter(&adapter).unwrap();
    let agent = CspAgent::load(&RunDir::open(&run)).unwrap();
    let values: Vec<f32> = agent.env.tasks()[45]
        .params
        .iter()
        .map(|(_, v)| *v as f32)
        .collect();
    let lib = adapt_transitions(&bytes, &ts, 1, 45, &values).unwrap();
    assert_eq!(
        std::fs::read(&adapted).unwrap(),
        csp_host::bank::encode(&lib.bank)
    );
    let csv = d.join("log.csv");
    let mut text = String::from(
        "obs_0,obs_1,obs_2,obs_3,action_0,reward,next_obs_0,next_obs_1,next_obs_2,next_obs_3\n",
    );
    for t in &ts {
        let cells: Vec<String> = t
            .obs
            .iter()
            .chain(&t.action)
            .chain([&t.reward])
            .chain(&t.next_obs)
            .map(|x| x.to_string())
            .collect();
        text.push_str(&cells.join(","));
        text.push('\n');
    }
    std::fs::write(&csv, text).unwrap();
    let from_csv = d.join("adapted-csv.bin");
    run_ok(
        "csp adapt (CSV)",
        csp()
            .arg("adapt")
            .arg(&adapter)
            .arg("--transitions")
            .arg(&csv)
            .args(["--env", "cartpole-fl-ood", "--task-index", task])
            .arg("--out")
            .arg(&from_csv),
    );
    assert_eq!(
        std::fs::read(&from_csv).unwrap(),
        std::fs::read(&adapted).unwrap()
    );

    // z agrees with the trainer's own posterior on the same rows.
    let (belief, _, _) = trainer_reference(&agent.policy, &agent.nets.encoder, &ts);
    for (a, b) in lib.z.iter().zip(&belief.mu) {
        assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{a} vs {b}");
    }

    // The adapted bank runs where any exported bank runs.
    let out = run_ok(
        "csp eval --bank",
        csp()
            .args([
                "eval",
                "--env",
                "cartpole-fl-ood",
                "--episodes",
                "2",
                "--json",
                "--bank",
            ])
            .arg(&adapted),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let r = v["mean_return"].as_f64().unwrap();
    assert!((1.0..=200.0).contains(&r), "{r}");
    assert_eq!(v["per_task"][0]["context"], 45);

    // Fewer transitions: --max-transitions takes the first N.
    let few = d.join("few.bin");
    let out = run_ok(
        "csp adapt --max-transitions",
        csp()
            .arg("adapt")
            .arg(&adapter)
            .arg("--transitions")
            .arg(&log)
            .args(["--max-transitions", "10", "--json", "--out"])
            .arg(&few),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["transitions"], 10);
}

/// Parses `pub const NAME: &[u8] = &[...];` out of a golden file.
fn golden_bytes(text: &str, name: &str) -> Vec<u8> {
    let head = format!("pub const {name}: &[u8] = &[");
    let start = text
        .find(&head)
        .unwrap_or_else(|| panic!("{name} in the golden file"));
    let rest = &text[start + head.len()..];
    let body = &rest[..rest.find("];").unwrap()];
    body.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect()
}

/// The firmware's adaptation fixtures (`csp-embedded/banks/adapter-cartpole.*`) are what
/// `make-adapter-golden` makes from the committed adapter today, and `csp adapt` on the
/// committed transitions writes the very bank the device must make.
#[test]
fn the_firmware_adaptation_fixtures_are_current_and_csp_adapt_makes_the_devices_bank() {
    let banks = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../csp-embedded/banks");
    let adapter = banks.join("adapter-cartpole.bin");
    let text = std::fs::read_to_string(banks.join("adapter-cartpole.golden.rs")).unwrap();
    let word = |name: &str| {
        let line = text
            .lines()
            .find(|l| l.starts_with(&format!("pub const {name}:")))
            .unwrap();
        let v = line.split('=').nth(1).unwrap().trim().trim_end_matches(';');
        u32::from_str_radix(v.trim_start_matches("0x"), 16).unwrap()
    };
    let (force, length) = (
        f32::from_bits(word("FORCE_BITS")),
        f32::from_bits(word("LENGTH_BITS")),
    );
    let n: usize = text
        .lines()
        .find(|l| l.starts_with("pub const TRANSITIONS:"))
        .and_then(|l| l.split('=').nth(1))
        .map(|v| v.trim().trim_end_matches(';').parse().unwrap())
        .unwrap();
    let bytes = std::fs::read(&adapter).unwrap();
    let g = csp_tools::make_adapter_golden::golden(&bytes, force, length, n).unwrap();
    assert_eq!(
        g.source, text,
        "remake the fixtures: cargo run -p csp-tools --bin make-adapter-golden -- \
         csp-embedded/banks/adapter-cartpole.bin --force {force} --length {length} --transitions {n}"
    );
    let transitions = banks.join("adapter-cartpole.transitions.json");
    assert_eq!(
        std::fs::read_to_string(&transitions).unwrap(),
        g.transitions_json
    );
    let d = scratch("adapt-fixtures");
    let out = d.join("adapted.bin");
    run_ok(
        "csp adapt (firmware fixtures)",
        csp()
            .arg("adapt")
            .arg(&adapter)
            .arg("--transitions")
            .arg(&transitions)
            .args([
                "--context-id",
                "1",
                "--context-values",
                &format!("{force},{length}"),
                "--min-transitions",
                &n.to_string(),
                "--out",
            ])
            .arg(&out),
    );
    assert_eq!(
        std::fs::read(&out).unwrap(),
        golden_bytes(&text, "ADAPTED_BLOB")
    );
    let prior = d.join("prior.bin");
    run_ok(
        "csp adapt --prior (firmware fixtures)",
        csp()
            .arg("adapt")
            .arg(&adapter)
            .args([
                "--prior",
                "--context-values",
                &format!("{force},{length}"),
                "--out",
            ])
            .arg(&prior),
    );
    assert_eq!(
        std::fs::read(&prior).unwrap(),
        golden_bytes(&text, "PRIOR_BLOB")
    );
}
