//! Every subcommand that prints ends quietly when its standard output is closed (`csp show BANK |
//! head -2`): exit 0, no panic, no error line, as `ls | head` ends. The reading end of the pipe is
//! closed before the command starts, so its first write always meets the closed pipe.

mod common;

use common::TINY;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

fn csp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csp"))
}

fn trained_bank() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../csp-embedded/banks/trained-cartpole.bin")
}

/// Runs `csp ARGS` with its standard output a pipe nobody reads; checks it ended quietly.
fn with_closed_stdout(args: &[OsString]) {
    let (reader, writer) = std::io::pipe().expect("a pipe");
    drop(reader);
    let out = csp().args(args).stdout(writer).output().expect("csp runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "csp {args:?} with a closed stdout: {}\n{stderr}",
        out.status
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("error"),
        "csp {args:?} with a closed stdout:\n{stderr}"
    );
}

fn os(args: &[&str]) -> Vec<OsString> {
    args.iter().map(OsString::from).collect()
}

fn with(args: &[&str], paths: &[&Path]) -> Vec<OsString> {
    let mut v = os(args);
    v.extend(paths.iter().map(|p| p.as_os_str().to_owned()));
    v
}

#[test]
fn every_printing_subcommand_ends_quietly_on_a_closed_stdout() {
    let dir = std::env::temp_dir().join(format!("csp-closed-stdout-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bank = trained_bank();
    let run = dir.join("run");

    // Commands that need nothing but the committed bank.
    with_closed_stdout(&os(&["envs"]));
    with_closed_stdout(&os(&["envs", "--json"]));
    with_closed_stdout(&os(&[
        "env",
        "random",
        "--env",
        "cartpole-fl-ood",
        "--episodes",
        "1",
    ]));
    let acts = dir.join("acts.json");
    std::fs::write(&acts, "[0.5, -1, 1, 0.25]").unwrap();
    with_closed_stdout(&with(
        &[
            "env",
            "rollout",
            "--env",
            "cartpole-fl-ood",
            "--task-index",
            "0",
            "--actions",
        ],
        &[&acts],
    ));
    with_closed_stdout(&with(&["show", "--env", "cartpole-fl-ood"], &[&bank]));
    with_closed_stdout(&with(&["show"], &[&bank]));
    with_closed_stdout(&with(
        &["codegen", "--lang", "c", "--out"],
        &[&dir.join("p.c"), &bank],
    ));
    let bank_arg = format!("cartpole-fl-ood={}", bank.display());
    with_closed_stdout(&with(
        &[
            "bench",
            "--env",
            "cartpole-fl-ood",
            "--robots",
            "10",
            "--reps",
            "1",
            "--bank",
            &bank_arg,
            "--out",
        ],
        &[&dir.join("bench")],
    ));

    // A tiny CSP run: `train` prints its summary after the run is saved.
    let mut train = os(&[
        "train",
        "--env",
        "cartpole-fl-ood",
        "--policy",
        "csp",
        "--preset",
        "quick",
        "--seed",
        "0",
        "--quiet",
    ]);
    for s in TINY {
        train.extend(os(&["--set", s]));
    }
    train.extend(with(&["--out"], &[&run]));
    with_closed_stdout(&train);
    assert!(run.join("checkpoint.bin").is_file(), "the run was saved");
    with_closed_stdout(&with(&["eval", "--num-evals", "1"], &[&run]));
    with_closed_stdout(
        &with(&["export"], &[&run])
            .into_iter()
            .chain(with(
                &["--tasks", "test", "--episodes", "1", "--out"],
                &[&dir.join("bank.bin")],
            ))
            .collect::<Vec<_>>(),
    );
    with_closed_stdout(
        &with(&["sweep"], &[&run])
            .into_iter()
            .chain(with(
                &["--grid", "force_mag=5:15:2,length=0.3:0.7:2", "--out"],
                &[&dir.join("sweep")],
            ))
            .collect::<Vec<_>>(),
    );
    with_closed_stdout(
        &with(&["compare"], &[&run])
            .into_iter()
            .chain(with(&["--out"], &[&dir.join("compare")]))
            .collect::<Vec<_>>(),
    );
    let _ = std::fs::remove_dir_all(&dir);
}
