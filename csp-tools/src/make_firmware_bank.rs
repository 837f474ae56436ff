//! `make-firmware-bank`: makes the golden vectors of the firmware crate (`csp-embedded`).
//!
//! Without `--golden-for` it remakes the committed fixtures: `csp-embedded/banks/handmade.bin` (a
//! policy bank of CartPole policies made in code) and `csp-embedded/banks/handmade.golden.rs` (the
//! observations, actions and 200-step closed-loop trajectories csp-core computes for it on the
//! host), and `banks/operators.bin` with `banks/operators.golden.rs` (policies that use every
//! operator, whose golden vectors hold errors as well as actions;
//! `csp_test_kit::firmware::operators_net`). With `--golden-for BANK.bin` it writes the golden
//! vectors of any CartPole-shaped bank file, for example one `csp export` made from a trained
//! agent (see `csp_test_kit::firmware::golden_for`).
//!
//! ```text
//! cargo run -p csp-tools --bin make-firmware-bank             # write the fixtures
//! cargo run -p csp-tools --bin make-firmware-bank -- --check  # fail if they are out of date
//! cargo run -p csp-tools --bin make-firmware-bank -- --search # print coefficients per context
//! cargo run -p csp-tools --bin make-firmware-bank -- --out DIR
//! cargo run -p csp-tools --bin make-firmware-bank -- --golden-for BANK.bin [--out FILE.golden.rs]
//! cargo run -p csp-tools --bin make-firmware-bank -- --capacity csp-embedded/banks/capacity.bin
//! ```
//!
//! `--capacity FILE` writes the largest bank the default firmware accepts (the capacity the build
//! script gives the default bank, `banks/trained-cartpole.bin`, with every policy slot used and
//! the pools filled; `csp_test_kit::firmware::capacity_bank`), which `check-size.sh` runs for the
//! peak stack.
//!
//! `--golden-for` writes `--out` (default: the bank's path with `.bin` replaced by `.golden.rs`,
//! where the firmware's build script looks for it) and prints one line per context with the
//! steps its golden episode kept the pole up.

use csp_test_kit::firmware as bank;
use std::path::PathBuf;
use std::process::ExitCode;

const USAGE: &str = "usage: make-firmware-bank [--check] [--search] [--out DIR]\n       \
                     make-firmware-bank --golden-for BANK.bin [--out FILE.golden.rs]\n       \
                     make-firmware-bank --capacity FILE.bin";

/// Runs `make-firmware-bank` with the process's arguments.
pub fn main() -> ExitCode {
    let mut out: Option<PathBuf> = None;
    let mut golden_for: Option<PathBuf> = None;
    let (mut check, mut search) = (false, false);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--check" => check = true,
            "--capacity" => {
                let Some(p) = args.next() else {
                    eprintln!("--capacity needs a path\n{USAGE}");
                    return ExitCode::from(2);
                };
                // Sized like the firmware's bank for its default bank (the trained one).
                let default = concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/../csp-embedded/banks/trained-cartpole.bin"
                );
                return match std::fs::read(default)
                    .map_err(|e| format!("{default}: {e}"))
                    .and_then(|blob| bank::firmware_capacity(&blob))
                    .and_then(|(policies, pool)| bank::capacity_bank(policies, pool))
                    .and_then(|b| {
                        std::fs::write(&p, &b).map_err(|e| format!("{p}: {e}"))?;
                        Ok(b.len())
                    }) {
                    Ok(n) => {
                        println!("wrote {p}: {n} bytes");
                        ExitCode::SUCCESS
                    }
                    Err(e) => {
                        eprintln!("make-firmware-bank: {e}");
                        ExitCode::FAILURE
                    }
                };
            }
            "--search" => search = true,
            "--out" | "--golden-for" => match args.next() {
                Some(p) if a == "--out" => out = Some(PathBuf::from(p)),
                Some(p) => golden_for = Some(PathBuf::from(p)),
                None => {
                    eprintln!("{a} needs a path\n{USAGE}");
                    return ExitCode::from(2);
                }
            },
            _ => {
                eprintln!("{USAGE}");
                return ExitCode::from(2);
            }
        }
    }
    if let Some(bank_path) = golden_for {
        if check || search {
            eprintln!("--golden-for takes no --check or --search\n{USAGE}");
            return ExitCode::from(2);
        }
        let out = out.unwrap_or_else(|| bank_path.with_extension("golden.rs"));
        return match bank::write_golden_for(&bank_path, &out) {
            Ok(g) => {
                for p in &g.policies {
                    match (p.balanced, p.error) {
                        (None, _) => println!(
                            "context {} {:?}: no CartPole plant (force_mag, length), no episode",
                            p.id, p.values
                        ),
                        (Some(n), None) => println!(
                            "context {} {:?}: the host's golden episode balanced {n} of {} steps",
                            p.id,
                            p.values,
                            bank::STEPS
                        ),
                        (Some(n), Some(e)) => println!(
                            "context {} {:?}: the host's golden episode balanced {n} of {} steps, \
                             then an evaluation error ({e}), which the device must give too",
                            p.id,
                            p.values,
                            bank::STEPS
                        ),
                    }
                }
                println!(
                    "wrote {} ({} policies, {} bytes)",
                    out.display(),
                    g.policies.len(),
                    g.golden.len()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("make-firmware-bank: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let out = out
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../csp-embedded/banks"));
    if search {
        for t in &bank::TASKS {
            let (c1, c2, m) = bank::search(t);
            println!(
                "context {}: force_mag {} length {}: c1 {c1} c2 {c2} (worst excursion {m:.3} of the limits)",
                t.id, t.force_mag, t.length
            );
        }
        return ExitCode::SUCCESS;
    }
    let (fx, ops) = match bank::generate().and_then(|fx| Ok((fx, bank::generate_operators()?))) {
        Ok(both) => both,
        Err(e) => {
            eprintln!("make-firmware-bank: {e}");
            return ExitCode::FAILURE;
        }
    };
    let files = [
        ("handmade.bin", fx.blob),
        ("handmade.golden.rs", fx.golden.into_bytes()),
        ("operators.bin", ops.blob),
        ("operators.golden.rs", ops.golden.into_bytes()),
    ];
    if check {
        let mut stale = false;
        for (name, bytes) in &files {
            let path = out.join(name);
            if std::fs::read(&path).ok().as_deref() != Some(&bytes[..]) {
                eprintln!("{} is out of date", path.display());
                stale = true;
            }
        }
        if stale {
            eprintln!("rerun: cargo run -p csp-tools --bin make-firmware-bank");
            return ExitCode::FAILURE;
        }
        println!("firmware fixtures are up to date");
        return ExitCode::SUCCESS;
    }
    if let Err(e) = std::fs::create_dir_all(&out) {
        eprintln!("{}: {e}", out.display());
        return ExitCode::FAILURE;
    }
    for (name, bytes) in &files {
        let path = out.join(name);
        if let Err(e) = std::fs::write(&path, bytes) {
            eprintln!("{}: {e}", path.display());
            return ExitCode::FAILURE;
        }
        println!("wrote {} ({} bytes)", path.display(), bytes.len());
    }
    ExitCode::SUCCESS
}
