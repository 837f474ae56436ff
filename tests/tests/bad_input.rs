//! The bad-input table: every subcommand of `csp` with wrong arguments, missing files, files of
//! the wrong kind (a checkpoint where a bank is expected, a bank from a future format version,
//! a truncated checkpoint), unknown config keys and out-of-range values, and `csp grid`'s
//! (a grid file with an unknown env or key, a changed setting of a finished grid, a grid folder
//! of another manifest version, a run folder deleted by hand, no `sbatch`). Each case must fail
//! with the expected exit code (2 for a usage error clap catches, 1 for everything the command
//! itself rejects) and a message that names the problem; and no run folder or bank that existed
//! before is changed by any failed command.

mod common;

use common::{csp, run_ok, scratch, train_tiny};
use csp_test_kit::snapshot;
use std::path::{Path, PathBuf};

/// One row of the table: the arguments, the exit code, and what the message must contain.
struct Case {
    args: Vec<String>,
    code: i32,
    needles: Vec<&'static str>,
    /// `PATH` of the command, where the case is about a missing tool.
    path: Option<PathBuf>,
}

fn case(args: &[&str], code: i32, needles: &[&'static str]) -> Case {
    Case {
        args: args.iter().map(|s| s.to_string()).collect(),
        code,
        needles: needles.to_vec(),
        path: None,
    }
}

/// Copies the folder `from` to `to`.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}

#[test]
fn every_subcommand_rejects_bad_input_by_name_and_changes_nothing() {
    let d = scratch("bad-input");
    let keep = d.join("keep");
    let (csp_run, pearl_run) = (keep.join("csp-run"), keep.join("pearl-run"));
    train_tiny("csp", 0, &csp_run);
    train_tiny("pearl", 0, &pearl_run);
    let bank = keep.join("bank.bin");
    run_ok(
        "csp export",
        csp()
            .arg("export")
            .arg(&csp_run)
            .args(["--episodes", "1", "--out"])
            .arg(&bank),
    );
    // An adapter and an adapted bank among the protected files: failed `csp adapt` runs must
    // leave both as they are.
    let adapter = keep.join("adapter.bin");
    run_ok(
        "csp export --adapter",
        csp()
            .arg("export")
            .arg(&csp_run)
            .arg("--adapter")
            .arg(&adapter),
    );
    let adapted = keep.join("adapted.bin");
    run_ok(
        "csp adapt --prior",
        csp()
            .arg("adapt")
            .arg(&adapter)
            .args(["--prior", "--out"])
            .arg(&adapted),
    );
    let generated = keep.join("policy.c");
    run_ok(
        "csp codegen",
        csp()
            .arg("codegen")
            .arg(&bank)
            .args(["--lang", "c", "--out"])
            .arg(&generated),
    );

    // Hostile files, outside the protected folder.
    let bad = d.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let good_bank = std::fs::read(&bank).unwrap();
    let mut future = good_bank.clone();
    future[4..6].copy_from_slice(&2u16.to_le_bytes());
    std::fs::write(bad.join("future.bin"), &future).unwrap();
    std::fs::write(bad.join("short.bin"), &good_bank[..good_bank.len() / 2]).unwrap();
    let mut flipped = good_bank.clone();
    flipped[good_bank.len() - 2] ^= 0x04;
    std::fs::write(bad.join("flipped.bin"), &flipped).unwrap();
    std::fs::write(bad.join("empty.bin"), b"").unwrap();
    let ck = std::fs::read(csp_run.join("checkpoint.bin")).unwrap();
    let cut_run = bad.join("cut-run");
    std::fs::create_dir_all(&cut_run).unwrap();
    std::fs::copy(csp_run.join("config.toml"), cut_run.join("config.toml")).unwrap();
    std::fs::write(cut_run.join("checkpoint.bin"), &ck[..ck.len() / 3]).unwrap();
    let bad_config_run = bad.join("bad-config-run");
    std::fs::create_dir_all(&bad_config_run).unwrap();
    let cfg = std::fs::read_to_string(csp_run.join("config.toml")).unwrap();
    std::fs::write(
        bad_config_run.join("config.toml"),
        cfg.replacen("meta_batch", "meta_bacth", 1),
    )
    .unwrap();
    std::fs::write(bad.join("actions.json"), "[[0.5], [0.1, 0.2]]").unwrap();
    std::fs::write(bad.join("not-json.json"), "[[0.5], oops").unwrap();
    std::fs::write(bad.join("good-actions.json"), "[[0.5], [-0.5]]").unwrap();
    std::fs::write(bad.join("lunar-actions.json"), "[[0.5, 0.0], [-0.5, 0.9]]").unwrap();
    let good_adapter = std::fs::read(&adapter).unwrap();
    let mut flipped_adapter = good_adapter.clone();
    flipped_adapter[40] ^= 0x10;
    std::fs::write(bad.join("flipped-adapter.bin"), &flipped_adapter).unwrap();
    let mut future_adapter = good_adapter.clone();
    future_adapter[4..6].copy_from_slice(&9u16.to_le_bytes());
    std::fs::write(bad.join("future-adapter.bin"), &future_adapter).unwrap();
    let row = |a: &str| {
        format!(
            r#"{{"obs": [0, 0, 0.01, 0], "action": {a}, "reward": 1, "next_obs": [0, 0, 0.01, 0]}}"#
        )
    };
    std::fs::write(
        bad.join("far-action.json"),
        format!("[{}, {}]", row("[0.5]"), row("[1.5]")),
    )
    .unwrap();
    std::fs::write(
        bad.join("short-obs.json"),
        r#"[{"obs": [0, 0], "action": 0, "reward": 1, "next_obs": [0, 0]}]"#,
    )
    .unwrap();
    std::fs::write(
        bad.join("no-reward.csv"),
        "obs_0,obs_1,obs_2,obs_3,action_0,next_obs_0,next_obs_1,next_obs_2,next_obs_3
0,0,0,0,0,0,0,0,0
",
    )
    .unwrap();
    std::fs::write(
        bad.join("nan.csv"),
        "obs_0,obs_1,obs_2,obs_3,action_0,reward,next_obs_0,next_obs_1,next_obs_2,next_obs_3
0,0,NaN,0,0,1,0,0,0,0
",
    )
    .unwrap();
    std::fs::write(bad.join("no-transitions.json"), "[]").unwrap();
    let empty_dir = bad.join("empty-dir");
    std::fs::create_dir_all(&empty_dir).unwrap();

    // A finished grid (the committed smoke grid) among the protected files, and grid folders
    // made bad from copies of it.
    let smoke = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/grid-smoke.toml");
    let grid = keep.join("grid");
    run_ok(
        "csp grid plan",
        csp()
            .args(["grid", "plan"])
            .arg(&smoke)
            .arg("--out")
            .arg(&grid),
    );
    run_ok(
        "csp grid run",
        csp().args(["grid", "run", "--jobs", "2"]).arg(&grid),
    );
    let smoke_text = std::fs::read_to_string(&smoke).unwrap();
    let grid_file = |name: &str, text: String| {
        let f = bad.join(name);
        std::fs::write(&f, text).unwrap();
        f.display().to_string()
    };
    let unknown_env = grid_file(
        "unknown-env.toml",
        smoke_text.replace("\"cartpole-fl-ood\"]", "\"cartpole-fl-ood\", \"nope\"]"),
    );
    let unknown_key = grid_file(
        "unknown-key.toml",
        smoke_text.replace("[set]\n", "[set]\n\"metabatch\" = 2\n"),
    );
    let changed = grid_file(
        "changed.toml",
        smoke_text.replace("\"sac.q_hidden\" = [32, 32]", "\"sac.q_hidden\" = [32, 33]"),
    );
    let extended = grid_file(
        "extended.toml",
        smoke_text.replace("seeds = [0, 1]", "seeds = [0, 1, 2]"),
    );
    let future_grid = bad.join("grid-v2");
    copy_dir(&grid, &future_grid);
    let m = std::fs::read_to_string(future_grid.join("grid.json")).unwrap();
    std::fs::write(
        future_grid.join("grid.json"),
        m.replacen("\"format\": 1", "\"format\": 2", 1),
    )
    .unwrap();
    let deleted_grid = bad.join("grid-deleted");
    copy_dir(&grid, &deleted_grid);
    std::fs::remove_dir_all(deleted_grid.join("runs/cartpole-fl-ood__csp__s1")).unwrap();
    let pending_grid = bad.join("grid-pending");
    copy_dir(&grid, &pending_grid);
    run_ok(
        "csp grid plan (extended)",
        csp()
            .args(["grid", "plan", &extended, "--out"])
            .arg(&pending_grid),
    );
    let no_tools = bad.join("no-tools");
    std::fs::create_dir_all(&no_tools).unwrap();

    let p = |p: &Path| p.display().to_string();
    let (csp_s, pearl_s, bank_s) = (p(&csp_run), p(&pearl_run), p(&bank));
    let (adapter_s, adapted_s) = (p(&adapter), p(&adapted));
    let (grid_s, future_s, deleted_s) = (p(&grid), p(&future_grid), p(&deleted_grid));
    let grid_out = p(&bad.join("grid-out"));
    let ck_s = p(&csp_run.join("checkpoint.bin"));
    let bad_s = |n: &str| p(&bad.join(n));
    let missing = p(&bad.join("missing.bin"));
    let cut_s = p(&cut_run);
    let bad_cfg_s = p(&bad_config_run);
    let empty_s = p(&empty_dir);
    let out_c = bad_s("out.c");
    let out_dir = bad_s("out-dir");
    let cp = "cartpole-fl-ood";
    let state = "[0.0, 0.0, 0.02, 0.0]";
    let task = r#"{"force_mag": 10.0, "length": 0.5}"#;
    let acts = bad_s("good-actions.json");
    let lunar_acts = bad_s("lunar-actions.json");

    let mut cases = vec![
        // The top level.
        case(
            &["frobnicate"],
            2,
            &["unrecognized subcommand", "frobnicate"],
        ),
        case(&[], 2, &["Usage"]),
        // envs
        case(&["envs", "--bogus"], 2, &["--bogus"]),
        // The other tasks: LunarLander's state and gravity, a MuJoCo env in a default build.
        case(
            &[
                "env",
                "rollout",
                "--env",
                "lunarlander-g",
                "--state",
                r#"{"terrain": [1.0, 2.0], "initial_force": [0.0, 0.0]}"#,
                "--actions",
                &lunar_acts,
            ],
            1,
            &["terrain", "12"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                "lunarlander-g",
                "--task",
                r#"{"gravity": -15.0}"#,
                "--actions",
                &lunar_acts,
            ],
            1,
            &["gravity", "-12"],
        ),
        case(
            &[
                "train",
                "--env",
                "hopper-params",
                "--policy",
                "csp",
                "--out",
                &out_dir,
            ],
            1,
            &["hopper-params", "setup-mujoco.sh", "--features mujoco"],
        ),
        case(
            &["env", "random", "--env", cp, "--episodes", "0"],
            2,
            &["--episodes", "0"],
        ),
        // env rollout
        case(
            &[
                "env",
                "rollout",
                "--env",
                "cartpole",
                "--task",
                task,
                "--state",
                state,
                "--actions",
                &acts,
            ],
            1,
            &["cartpole", "cartpole-fl-ood", "pendulum-params"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                cp,
                "--task",
                r#"{"forcemag": 3.0}"#,
                "--state",
                state,
                "--actions",
                &acts,
            ],
            1,
            &["forcemag", "force_mag"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                cp,
                "--task",
                r#"{"force_mag": -3.0}"#,
                "--state",
                state,
                "--actions",
                &acts,
            ],
            1,
            &["force_mag"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                cp,
                "--task",
                "{not json",
                "--state",
                state,
                "--actions",
                &acts,
            ],
            1,
            &["--task"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                cp,
                "--task",
                task,
                "--state",
                "[0.0, 1.0]",
                "--actions",
                &acts,
            ],
            1,
            &["state", "4"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                cp,
                "--task",
                task,
                "--state",
                state,
                "--actions",
                &missing,
            ],
            1,
            &["missing.bin"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                cp,
                "--task",
                task,
                "--state",
                state,
                "--actions",
                &bad_s("not-json.json"),
            ],
            1,
            &["not-json.json"],
        ),
        case(
            &[
                "env",
                "rollout",
                "--env",
                cp,
                "--task",
                task,
                "--state",
                state,
                "--actions",
                &bad_s("actions.json"),
            ],
            1,
            &["action", "1"],
        ),
        // train
        case(
            &[
                "train",
                "--env",
                cp,
                "--out",
                &out_dir,
                "--set",
                "metabatch=2",
            ],
            1,
            &["metabatch", "meta_batch"],
        ),
        case(
            &[
                "train",
                "--env",
                cp,
                "--out",
                &out_dir,
                "--set",
                "sac.soft_target_tau=0",
            ],
            1,
            &["soft_target_tau"],
        ),
        case(
            &[
                "train",
                "--env",
                cp,
                "--out",
                &out_dir,
                "--set",
                "schedule.meta_batch=two",
            ],
            1,
            &["meta_batch", "two"],
        ),
        // Settings the machine cannot hold are refused before anything is allocated.
        case(
            &[
                "train",
                "--env",
                cp,
                "--out",
                &out_dir,
                "--set",
                "schedule.meta_batch=100000000000",
            ],
            1,
            &["schedule.meta_batch", "memory", "available"],
        ),
        case(
            &[
                "train",
                "--env",
                cp,
                "--out",
                &out_dir,
                "--set",
                "sac.q_hidden=100000,100000",
            ],
            1,
            &["sac.q_hidden", "memory", "available"],
        ),
        case(
            &["train", "--env", cp, "--out", &out_dir, "--set", "novalue"],
            1,
            &["novalue", "KEY=VALUE"],
        ),
        case(
            &[
                "train",
                "--env",
                cp,
                "--out",
                &out_dir,
                "--set",
                "csp.arch=arch9",
            ],
            1,
            &["csp.arch", "arch9"],
        ),
        case(
            &["train", "--env", "nope", "--out", &out_dir],
            1,
            &["nope", "cartpole-fl-ood"],
        ),
        case(
            &["train", "--env", cp, "--policy", "mlp", "--out", &out_dir],
            1,
            &["mlp", "valid policies:", "csp"],
        ),
        case(
            &["train", "--env", cp, "--preset", "fast", "--out", &out_dir],
            1,
            &["fast", "quick", "paper"],
        ),
        case(&["train", "--env", cp], 2, &["--out"]),
        case(
            &["train", "--env", cp, "--policy", "csp", "--out", &csp_s],
            1,
            &["already exists", "--force"],
        ),
        case(
            &["train", "--resume", &empty_s],
            1,
            &["empty-dir", "config.toml"],
        ),
        case(&["train", "--resume", &missing], 1, &["missing.bin"]),
        case(&["train", "--resume", &cut_s], 1, &["checkpoint"]),
        case(&["train", "--resume", &bad_cfg_s], 1, &["meta_bacth"]),
        case(
            &[
                "train",
                "--resume",
                &csp_s,
                "--set",
                "schedule.meta_batch=2",
            ],
            2,
            &["--set", "--resume"],
        ),
        // eval
        case(&["eval", &missing], 1, &["missing.bin"]),
        case(&["eval", &cut_s], 1, &["checkpoint"]),
        case(&["eval", &empty_s], 1, &["empty-dir"]),
        // export
        case(
            &["export", &pearl_s, "--out", &bad_s("x.bin")],
            1,
            &["pearl", "csp"],
        ),
        case(
            &["export", &missing, "--out", &bad_s("x.bin")],
            1,
            &["missing.bin"],
        ),
        case(
            &["export", &csp_s, "--out", &bank_s, "--mask", "best-of-0"],
            1,
            &["best-of-0"],
        ),
        case(
            &["export", &csp_s, "--out", &bank_s, "--mask", "sometimes"],
            1,
            &["sometimes", "bernoulli", "threshold"],
        ),
        case(
            &["export", &csp_s, "--out", &bank_s, "--tasks", "some"],
            2,
            &["some", "test", "train"],
        ),
        case(&["export", &cut_s, "--out", &bank_s], 1, &["checkpoint"]),
        case(
            &["export", &pearl_s, "--adapter", &bad_s("a.bin")],
            1,
            &["pearl", "csp"],
        ),
        case(&["export", &csp_s], 2, &["--out", "--adapter"]),
        // adapt: every failure leaves the protected adapted bank as it was.
        case(
            &["adapt", &adapter_s, "--out", &adapted_s],
            2,
            &["--transitions", "--prior"],
        ),
        case(
            &["adapt", &missing, "--prior", "--out", &adapted_s],
            1,
            &["missing.bin"],
        ),
        case(
            &["adapt", &bank_s, "--prior", "--out", &adapted_s],
            1,
            &["policy bank, not an adapter"],
        ),
        case(
            &["adapt", &ck_s, "--prior", "--out", &adapted_s],
            1,
            &["checkpoint"],
        ),
        case(
            &[
                "adapt",
                &bad_s("flipped-adapter.bin"),
                "--prior",
                "--out",
                &adapted_s,
            ],
            1,
            &["checksum"],
        ),
        case(
            &[
                "adapt",
                &bad_s("future-adapter.bin"),
                "--prior",
                "--out",
                &adapted_s,
            ],
            1,
            &["version 9"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &missing,
                "--out",
                &adapted_s,
            ],
            1,
            &["missing.bin"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &bad_s("not-json.json"),
                "--out",
                &adapted_s,
            ],
            1,
            &["not-json.json", "not valid JSON"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &bad_s("far-action.json"),
                "--out",
                &adapted_s,
            ],
            1,
            &["transition 1", "outside [-1, 1]"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &bad_s("short-obs.json"),
                "--out",
                &adapted_s,
            ],
            1,
            &["transition 0", "\"obs\" has 2 values", "takes 4"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &bad_s("no-reward.csv"),
                "--out",
                &adapted_s,
            ],
            1,
            &["no column `reward`"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &bad_s("nan.csv"),
                "--out",
                &adapted_s,
            ],
            1,
            &["transition 0", "non-finite"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &bad_s("no-transitions.json"),
                "--out",
                &adapted_s,
            ],
            1,
            &["no transitions"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--transitions",
                &bad_s("good-actions.json"),
                "--out",
                &adapted_s,
            ],
            1,
            &["transition 0", "not an object"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--prior",
                "--out",
                &adapted_s,
                "--env",
                "lunarlander-g",
            ],
            1,
            &["4 observation values", "lunarlander-g"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--prior",
                "--out",
                &adapted_s,
                "--env",
                cp,
                "--task-index",
                "500",
            ],
            1,
            &["not 500"],
        ),
        case(
            &[
                "adapt",
                &adapter_s,
                "--prior",
                "--out",
                &adapted_s,
                "--task-index",
                "1",
            ],
            2,
            &["--env"],
        ),
        // show
        case(&["show", &missing], 1, &["missing.bin"]),
        case(&["show", &ck_s], 1, &["not a CSP policy bank"]),
        case(
            &["show", &bad_s("future.bin")],
            1,
            &["unsupported bank format version 2"],
        ),
        case(&["show", &bad_s("short.bin")], 1, &["truncated"]),
        case(&["show", &bad_s("flipped.bin")], 1, &["checksum"]),
        case(&["show", &bad_s("empty.bin")], 1, &["truncated"]),
        case(
            &["show", &bank_s, "--env", "nope"],
            1,
            &["nope", "cartpole-fl-ood"],
        ),
        case(
            &["show", &bank_s, "--env", "pendulum-params"],
            1,
            &["pendulum-params", "observation"],
        ),
        // codegen
        case(
            &["codegen", &bank_s, "--lang", "go", "--out", &out_c],
            2,
            &["go", "rust", "c"],
        ),
        case(
            &["codegen", &ck_s, "--lang", "c", "--out", &out_c],
            1,
            &["not a CSP policy bank"],
        ),
        case(
            &[
                "codegen",
                &bad_s("future.bin"),
                "--lang",
                "rust",
                "--out",
                &p(&generated),
            ],
            1,
            &["version 2"],
        ),
        // compare
        case(
            &["compare", "--out", &out_dir, &missing],
            1,
            &["missing.bin"],
        ),
        case(&["compare", "--out", &out_dir, &empty_s], 1, &["empty-dir"]),
        case(
            &["compare", "--out", &out_dir, &csp_s, "--reference", "LQR"],
            1,
            &["LQR", "LABEL=VALUE"],
        ),
        case(&["compare", "--out", &out_dir], 2, &["RUNS"]),
        // bench
        case(
            &["bench", "--env", "nope", "--out", &out_dir],
            1,
            &["nope", "cartpole-fl-ood"],
        ),
        case(
            &[
                "bench",
                "--bank",
                &format!("{cp}={}", bad_s("flipped.bin")),
                "--out",
                &out_dir,
            ],
            1,
            &["flipped.bin", "checksum"],
        ),
        case(
            &["bench", "--bank", &bank_s, "--out", &out_dir],
            1,
            &["ENV=FILE"],
        ),
        case(
            &["bench", "--robots", "99999999999", "--out", &out_dir],
            1,
            &["--robots", "99999999999", "memory", "available"],
        ),
        case(
            &["bench", "--robots", "0", "--out", &out_dir],
            1,
            &["robots"],
        ),
        // sweep
        case(
            &[
                "sweep",
                &csp_s,
                "--grid",
                "force_mag=1:20",
                "--out",
                &out_dir,
            ],
            1,
            &["force_mag=1:20", "LO:HI:COUNT"],
        ),
        case(
            &[
                "sweep",
                &csp_s,
                "--grid",
                "forcemag=1:20:3,length=0.1:1:3",
                "--out",
                &out_dir,
            ],
            1,
            &["forcemag", "force_mag"],
        ),
        case(
            &[
                "sweep",
                &csp_s,
                "--grid",
                "force_mag=1:20:3,length=0.1:1:3,force_mag=1:2:2",
                "--out",
                &out_dir,
            ],
            1,
            &["one or two axes", "got 3"],
        ),
        case(
            &[
                "sweep",
                &pearl_s,
                "--grid",
                "force_mag=1:20:3,length=0.1:1:3",
                "--out",
                &out_dir,
            ],
            1,
            &["pearl", "csp"],
        ),
    ];

    cases.extend([
        // grid
        case(
            &["grid", "plan", &unknown_env, "--out", &grid_out],
            1,
            &["unknown-env.toml", "nope", "cartpole-fl-ood"],
        ),
        case(
            &["grid", "plan", &unknown_key, "--out", &grid_out],
            1,
            &["unknown-key.toml", "metabatch", "meta_batch"],
        ),
        case(
            &["grid", "plan", &missing, "--out", &grid_out],
            1,
            &["missing.bin"],
        ),
        case(
            &["grid", "plan", &changed, "--out", &grid_s],
            1,
            &["run cartpole-fl-ood__csp__s0", "sac.q_hidden", "[32, 33]"],
        ),
        case(
            &["grid", "plan", &p(&smoke), "--out", &csp_s],
            1,
            &["not a grid folder"],
        ),
        case(
            &["grid", "run", &future_s],
            1,
            &["grid-v2", "format 2", "format 1"],
        ),
        case(&["grid", "status", &future_s], 1, &["format 2"]),
        case(&["grid", "report", &future_s], 1, &["format 2"]),
        case(
            &["grid", "run", &deleted_s],
            1,
            &["cartpole-fl-ood__csp__s1", "missing", "csp grid plan"],
        ),
        case(
            &["grid", "slurm", &deleted_s],
            1,
            &["cartpole-fl-ood__csp__s1", "missing"],
        ),
        case(
            &["grid", "run", &empty_s],
            1,
            &["no grid manifest", "csp grid plan"],
        ),
        case(&["grid", "run", &grid_s, "--jobs", "0"], 2, &["--jobs"]),
        Case {
            path: Some(no_tools.clone()),
            ..case(
                &["grid", "slurm", &p(&pending_grid), "--submit"],
                1,
                &["sbatch not found", "job-1.sbatch"],
            )
        },
    ]);

    let before = snapshot(&keep);
    let mut failures = Vec::new();
    for c in &cases {
        let mut cmd = csp();
        cmd.args(&c.args);
        if let Some(path) = &c.path {
            cmd.env("PATH", path);
        }
        let o = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        let code = o.status.code();
        let missing_needles: Vec<_> = c.needles.iter().filter(|n| !err.contains(**n)).collect();
        let readable = c.code != 1 || (err.starts_with("error: ") && !err.contains("panicked"));
        if code != Some(c.code) || !missing_needles.is_empty() || !readable {
            failures.push(format!(
                "csp {}\n  exit {code:?} (want {}), message lacks {missing_needles:?}:\n  {}",
                c.args.join(" "),
                c.code,
                err.trim()
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    assert!(
        snapshot(&keep) == before,
        "a failed command changed a protected file"
    );
    assert!(
        !bad.join("out.c").exists(),
        "a failed codegen wrote its output"
    );
    assert!(
        !bad.join("x.bin").exists(),
        "a failed export wrote its output"
    );
    assert!(
        !bad.join("grid-out").exists(),
        "a refused grid plan wrote its folder"
    );
    eprintln!("{} bad-input cases, all rejected by name", cases.len());
    let _ = std::fs::remove_dir_all(d);
}
