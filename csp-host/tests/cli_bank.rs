//! `csp show`, `csp codegen`, `csp bench` and `csp compare` through the real binary, on the
//! committed trained CartPole bank, and their errors on bad input.

use std::path::PathBuf;
use std::process::Command;

fn csp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csp"))
}

fn trained_bank() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../csp-embedded/banks/trained-cartpole.bin")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("csp-cli-bank-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn show_prints_formulas_paths_and_costs() {
    let o = csp()
        .args(["show", "--env", "cartpole-fl-ood"])
        .arg(trained_bank())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("policy bank: 10 policies, arch arch0 (n = 4), 1 action dim(s)"),
        "{s}"
    );
    assert!(s.contains("context 40 force_mag="), "{s}");
    assert!(s.contains("a0 = tanh(") && s.contains("theta_dot"), "{s}");
    assert!(s.contains("selected paths") && s.contains("FLOPs"), "{s}");
    // The count is that of the printed formula: context 43's folded constant is one summand,
    // `tanh(c1*theta + c2*theta_dot + c)` is 2 multiplications and 2 additions.
    let ctx43 = s.split("context 43 ").nth(1).expect("context 43");
    assert!(
        ctx43.contains("a0 = tanh(13.39*theta + 1.503*theta_dot + 0.06130)"),
        "{ctx43}"
    );
    assert!(ctx43.contains("4 FLOPs (2 add, 2 mul, 0 div)"), "{ctx43}");
}

#[test]
fn codegen_writes_both_languages() {
    let d = tmp("codegen");
    for (lang, file, needle) in [
        ("rust", "p.rs", "pub fn csp_act(context: u32"),
        ("c", "p.c", "int csp_act(uint32_t context"),
    ] {
        let out = d.join(file);
        let o = csp()
            .arg("codegen")
            .arg(trained_bank())
            .args(["--lang", lang, "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = std::fs::read_to_string(&out).unwrap();
        assert!(text.contains(needle), "{lang}");
        assert!(text.contains("csp_ctx40"), "{lang}");
    }
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn bench_reports_table1_with_the_paper_pearl_count() {
    let d = tmp("bench");
    let o = csp()
        .args([
            "bench",
            "--env",
            "cartpole-fl-ood",
            "--robots",
            "200",
            "--reps",
            "3",
            "--bank",
        ])
        .arg(format!("cartpole-fl-ood={}", trained_bank().display()))
        .arg("--out")
        .arg(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("| cartpole-fl-ood |") && s.contains("| 183900 | 1793 |"),
        "{s}"
    );
    assert!(d.join("table1.csv").is_file() && d.join("table1.md").is_file());
    // The CSV keeps its columns and adds the batch API's, filled for an env with a bank.
    let csv = std::fs::read_to_string(d.join("table1.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        header,
        [
            "env",
            "csp_flops",
            "csp_transcendental",
            "pearl_flops",
            "hyper_flops",
            "csp_ms",
            "pearl_ms",
            "hyper_ms",
            "csp_exact_ms",
            "csp_fast_ms",
            "csp_mixed_ms"
        ]
    );
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(row.len(), header.len());
    for v in &row[8..] {
        assert!(v.parse::<f64>().is_ok_and(|ms| ms > 0.0), "{csv}");
    }
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn bad_files_are_named_and_nothing_is_written() {
    let d = tmp("bad");
    let json = d.join("x.json");
    std::fs::write(&json, "{\"not\": \"a bank\"}").unwrap();
    let mut bytes = std::fs::read(trained_bank()).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    let corrupt = d.join("corrupt.bin");
    std::fs::write(&corrupt, &bytes).unwrap();
    let mut future = std::fs::read(trained_bank()).unwrap();
    future[4] = 9;
    let fut = d.join("future.bin");
    std::fs::write(&fut, &future).unwrap();
    for (file, needle) in [
        (json.clone(), "not a CSP policy bank"),
        (corrupt.clone(), "checksum"),
        (fut.clone(), "unsupported bank format version 9"),
        (d.join("missing.bin"), "missing.bin"),
    ] {
        let o = csp().arg("show").arg(&file).output().unwrap();
        assert!(!o.status.success());
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(needle), "{}: {e}", file.display());
        let out = d.join("out.c");
        let o = csp()
            .arg("codegen")
            .arg(&file)
            .args(["--lang", "c", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(!o.status.success());
        assert!(!out.exists(), "a failed codegen writes nothing");
    }
    let o = csp()
        .args(["compare", "--out"])
        .arg(&d)
        .arg(d.join("no-such-run"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no-such-run"));
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn eval_runs_a_bank_alone_and_refuses_the_wrong_env() {
    let o = csp()
        .args(["eval", "--env", "cartpole-fl-ood", "--json", "--bank"])
        .arg(trained_bank())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["env"], "cartpole-fl-ood");
    let per_task = v["per_task"].as_array().unwrap();
    assert_eq!(per_task.len(), 10);
    // The committed bank balances every test task for the whole episode (200 steps), from every
    // start: the firmware's bank is a working controller, not only a bit-exact one.
    for t in per_task {
        assert_eq!(t["mean_return"], 200.0, "{t}");
        assert_eq!(
            t["returns"].as_array().unwrap().len(),
            3,
            "the default episodes"
        );
    }
    assert_eq!(v["mean_return"], 200.0);
    let o = csp()
        .args(["eval", "--env", "cartpole-fl-ood", "--bank"])
        .arg(trained_bank())
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("context") && s.contains("force_mag=3.2035"),
        "{s}"
    );

    let o = csp()
        .args(["eval", "--env", "pendulum-params", "--bank"])
        .arg(trained_bank())
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.starts_with("error: the bank does not fit env pendulum-params") && e.lines().count() == 1,
        "{e}"
    );
    let o = csp()
        .args(["eval", "--bank"])
        .arg(trained_bank())
        .output()
        .unwrap();
    assert!(!o.status.success(), "--bank needs --env");
}
