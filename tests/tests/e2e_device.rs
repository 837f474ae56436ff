//! From a trained agent to the device, end to end: the real `csp` binary trains a tiny CSP run
//! on `cartpole-fl-ood` and exports its test tasks as a policy bank; the bank is decoded here with
//! csp-core; `make-firmware-bank`'s logic (`csp_test_kit::firmware::golden_for`) computes its
//! golden vectors on the host; then the firmware (`csp-embedded`) embeds the bank and runs its
//! on-target tests and its inference app under QEMU. The device must reproduce the host's actions
//! and closed-loop trajectories bit for bit.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (`bash scripts/setup.sh`
//! installs both; CI does). A barely trained bank is dense (about 500 paths per policy), so the
//! firmware links with `--features mps2-full` (QEMU mps2-an386 with its whole memory).
//!
//! The CLI runs as this crate's `csp-e2e` binary, which is `csp_host::cli::run` exactly as the
//! `csp` binary is, and `make-firmware-bank` as `make-firmware-bank-e2e` (csp-tools' function);
//! cargo builds them with this test's own features and profile.

mod common;

use common::TINY;
use csp_core::plants::cartpole::CartPoleState;
use csp_test_kit::firmware;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

/// The inference app's start state (`csp_embedded::app::START`).
const APP_START: CartPoleState = [0.0, 0.0, 0.03, 0.0];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

fn cargo() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".into())
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Runs `cmd`, failing the test with its output when it does not succeed.
fn run(what: &str, cmd: &mut Command) -> Output {
    let t = Instant::now();
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}",
        out.status,
        text(&out)
    );
    eprintln!("e2e_device: {what}: {:.1} s", t.elapsed().as_secs_f64());
    out
}

/// The `csp` CLI as this crate's `csp-e2e` binary (the same `csp_host::cli::run`), which cargo
/// builds with this test and its features: no second build of the host crates.
fn build_csp() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_csp-e2e"))
}

/// Runs `f` on a thread with a large stack (a boxed 430 KB bank is built on the stack first).
fn big_stack<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(f)
        .expect("spawn")
        .join()
        .expect("no panic")
}

/// A bank as csp-core decodes it on the host.
struct Decoded {
    n_obs: usize,
    n_actions: usize,
    /// Per policy, the steps it balanced from the inference app's start state on the host.
    policies: Vec<firmware::PolicySummary>,
}

fn decode(blob: Vec<u8>) -> Decoded {
    big_stack(move || {
        let mut bank = Box::new(csp_core::bank::HostBank::empty());
        bank.decode_into(&blob)
            .expect("the exported bank decodes in csp-core");
        let policies = bank
            .iter()
            .map(|p| {
                let params = firmware::plant(&p.context().values);
                let ep = firmware::rollout(&params, APP_START, |o| {
                    let mut a = [0.0f32];
                    p.act(o, &mut a).expect("finite observation");
                    a[0]
                });
                firmware::PolicySummary {
                    id: p.context().id,
                    values: p.context().values.to_vec(),
                    balanced: Some(ep.balanced),
                    ran: ep.actions.len(),
                    error: None,
                }
            })
            .collect();
        Decoded {
            n_obs: bank.n_obs(),
            n_actions: bank.n_actions(),
            policies,
        }
    })
}

/// The values of lines `prefix<id><middle><n>...` of `out`, as (id, n).
fn pairs(out: &str, prefix: &str, middle: &str) -> Vec<(u32, usize)> {
    out.lines()
        .filter_map(|l| {
            let rest = l.strip_prefix(prefix)?;
            let (id, rest) = rest.split_once(middle)?;
            let n = rest.split(' ').next()?;
            Some((id.parse().ok()?, n.parse().ok()?))
        })
        .collect()
}

/// The firmware crate's build embeds one bank at a time: tests that build and run it take turns.
fn firmware_lock() -> std::sync::MutexGuard<'static, ()> {
    static FIRMWARE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    FIRMWARE.lock().unwrap_or_else(|e| e.into_inner())
}

fn require_qemu() {
    if Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_err()
    {
        panic!(
            "qemu-system-arm is not installed: run `bash scripts/setup.sh` (it installs QEMU and \
             the thumbv7em-none-eabihf target; CI does the same)"
        );
    }
}

#[test]
fn demo_device_steps_pass_on_a_bank_with_every_operator() {
    // The main job's steps after export (scripts/bank-to-device.sh: show, golden vectors, the
    // on-target tests and the app under QEMU) on csp-embedded/banks/operators.bin, whose formulas
    // use sin, cos, exp, log, div and mul, overflow into NaN on extreme observations, and (its
    // last context) in the closed loop: whatever formula a training finds, these steps pass.
    require_qemu();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("e2e-operators");
    let _ = std::fs::remove_dir_all(&dir);
    let bank = root().join("csp-embedded/banks/operators.bin");
    let _firmware = firmware_lock();
    let out = run(
        "scripts/bank-to-device.sh on banks/operators.bin",
        Command::new("bash")
            .arg(root().join("scripts/bank-to-device.sh"))
            .arg(&bank)
            .arg(&dir)
            .env("CSP_BIN", build_csp())
            .env(
                "MAKE_FIRMWARE_BANK_BIN",
                env!("CARGO_BIN_EXE_make-firmware-bank-e2e"),
            ),
    );
    let log = text(&out);
    let read =
        |f: &str| std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    // The golden vectors it wrote are make-firmware-bank's, errors included.
    let blob = std::fs::read(&bank).expect("committed bank");
    let g = firmware::golden_for(&blob, "operators.bin").expect("golden vectors");
    assert!(read("bank.golden.rs") == g.golden, "golden vectors differ");
    let formulas = read("formulas.txt");
    for op in ["sin(", "cos(", "sexp(", "slog(", "sdiv(", "smul("] {
        assert!(
            formulas.contains(op),
            "no {op} in the printed formulas:\n{formulas}"
        );
    }
    let tests = read("device-tests.txt");
    assert!(
        tests
            .lines()
            .any(|l| l.starts_with("18 passed, 0 failed, 2 skipped")),
        "on-target tests:\n{tests}"
    );
    let errors = tests
        .lines()
        .find_map(|l| {
            let (_, rest) = l.split_once(" actions bit for bit, ")?;
            rest.strip_suffix(" errors error for error")?
                .parse::<usize>()
                .ok()
        })
        .unwrap_or_else(|| panic!("no golden count line:\n{tests}"));
    assert!(
        errors >= 4 * g.policies.len(),
        "{errors} golden errors:\n{tests}"
    );
    assert!(
        tests.contains("then the same evaluation error"),
        "the closed-loop error was not reproduced:\n{tests}"
    );
    let app = read("device-app.txt");
    assert!(app.contains("then an evaluation error"), "{app}");
    assert!(
        app.contains(&format!("contexts={}", g.policies.len())),
        "{app}"
    );
    let summary = read("summary.txt");
    assert!(
        summary.contains("on-target: 18 passed, 0 failed, 2 skipped"),
        "{summary}\n{log}"
    );
}

#[test]
fn trained_bank_runs_bit_exact_on_the_device() {
    let t0 = Instant::now();
    require_qemu();
    let csp = build_csp();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("e2e-device");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    let runs = dir.join("csp-tiny");
    let bank_path = dir.join("bank.bin");
    let golden_path = dir.join("bank.golden.rs");

    // Train and export with the real binary.
    let mut train = Command::new(&csp);
    train.args([
        "train",
        "--env",
        "cartpole-fl-ood",
        "--policy",
        "csp",
        "--preset",
        "quick",
        "--seed",
        "0",
        "--force",
        "--quiet",
        "--out",
    ]);
    train.arg(&runs);
    for s in TINY {
        train.args(["--set", s]);
    }
    run("csp train (tiny)", &mut train);
    let mut export = Command::new(&csp);
    export
        .arg("export")
        .arg(&runs)
        .args(["--tasks", "test", "--episodes", "1", "--out"])
        .arg(&bank_path);
    run("csp export --tasks test", &mut export);

    // Decode it on the host with csp-core: one CartPole policy per test task, context id = task
    // index, context values = the task's (force_mag, length).
    let blob = std::fs::read(&bank_path).expect("csp export wrote the bank");
    let Decoded {
        n_obs,
        n_actions,
        policies,
    } = decode(blob);
    assert_eq!((n_obs, n_actions), (4, 1), "a CartPole bank");
    let tasks = csp_host::envs::cartpole::sample_tasks(0);
    let test_tasks = &tasks[csp_host::envs::cartpole::NUM_TRAIN_TASKS..];
    assert_eq!(policies.len(), test_tasks.len(), "one policy per test task");
    for (p, task) in policies.iter().zip(test_tasks) {
        let id = p.id;
        assert_eq!(id, task.id, "context id = task index");
        let want: Vec<f32> = ["force_mag", "length"]
            .iter()
            .map(|n| task.get(n).expect("cartpole task parameter") as f32)
            .collect();
        assert_eq!(
            p.values, want,
            "context {id}: values are (force_mag, length)"
        );
    }

    // Golden vectors on the host.
    let g = firmware::write_golden_for(&bank_path, &golden_path).expect("golden vectors");
    assert_eq!(g.policies.len(), policies.len());
    assert!(g.golden.contains("must_balance: false,"));

    // The on-target tests under QEMU, the exported bank embedded.
    let _firmware = firmware_lock();
    let fw = root().join("csp-embedded");
    let firmware = |what: &str, args: &[&str]| -> String {
        let mut cmd = Command::new("timeout");
        cmd.arg("600")
            .arg(cargo())
            .args(args)
            .args(["--release", "--features", "mps2-full"])
            .current_dir(&fw)
            .env("CSP_BANK", &bank_path)
            .env("CSP_GOLDEN", &golden_path);
        let out = cmd
            .output()
            .unwrap_or_else(|e| panic!("{what}: cannot start {cmd:?}: {e}"));
        let s = text(&out);
        assert!(
            out.status.success(),
            "{what} failed ({}); if the target or QEMU is missing, run `bash scripts/setup.sh`:\n{s}",
            out.status
        );
        eprintln!("e2e_device: {what}: ok");
        s
    };
    let t = Instant::now();
    let tests = firmware(
        "on-target tests under QEMU",
        &["test", "--test", "on_target"],
    );
    eprintln!(
        "e2e_device: firmware build and on-target tests: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let summary = tests
        .lines()
        .find_map(|l| {
            let (passed, rest) = l.split_once(" passed, ")?;
            Some((passed.trim().parse::<usize>().ok()?, rest.to_string()))
        })
        .unwrap_or_else(|| panic!("no `N passed, M failed` line in:\n{tests}"));
    assert!(
        summary.1.starts_with("0 failed"),
        "on-target failures:\n{tests}"
    );
    assert!(summary.0 >= 16, "too few on-target tests passed:\n{tests}");
    for name in [
        "bank_decodes_with_golden_contexts",
        "golden_actions_bit_exact",
        "generated_code_matches_golden",
        "context_switching_across_contexts",
        "corrupt_checksum_is_rejected",
        "truncated_blob_is_rejected",
        "closed_loop_matches_host_trajectory",
    ] {
        assert!(
            tests.contains(&format!("test {name} ... ok")),
            "on-target test {name} did not pass:\n{tests}"
        );
    }
    // The closed loop: every context reproduced the host's trajectory up to the same end.
    let device = pairs(&tests, "  context ", ": ");
    let host: Vec<(u32, usize)> = g.policies.iter().map(|p| (p.id, p.ran)).collect();
    assert_eq!(
        device, host,
        "steps equal to the host's trajectory, per context:\n{tests}"
    );

    // The inference app: exits 0 for a trained bank and reports the steps of every context,
    // the same as the host computes from the app's start state.
    let app = firmware(
        "inference app under QEMU",
        &["run", "-q", "--bin", "csp-embedded"],
    );
    let device = pairs(&app, "csp-embedded: context ", " balanced ");
    let host: Vec<(u32, usize)> = policies
        .iter()
        .map(|p| (p.id, p.balanced.unwrap_or(0)))
        .collect();
    assert_eq!(
        device, host,
        "steps balanced per context, device against host:\n{app}"
    );
    assert!(
        app.contains(&format!("contexts={}", policies.len())),
        "{app}"
    );

    eprintln!("{tests}{app}");
    eprintln!(
        "e2e_device: {} policies reproduced bit for bit on the device; {:.1} s in all",
        policies.len(),
        t0.elapsed().as_secs_f64()
    );
}
