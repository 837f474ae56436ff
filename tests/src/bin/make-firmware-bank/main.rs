//! Remakes the fixtures of the firmware crate: `csp-embedded/banks/default.bin` (a policy bank of
//! CartPole policies made in code) and `csp-embedded/banks/default.golden.rs` (the observations,
//! actions and 200-step closed-loop trajectories csp-core computes for it on the host).
//!
//! ```text
//! cargo run -p csp-tests --bin make-firmware-bank             # write the fixtures
//! cargo run -p csp-tests --bin make-firmware-bank -- --check  # fail if they are out of date
//! cargo run -p csp-tests --bin make-firmware-bank -- --search # print coefficients per context
//! cargo run -p csp-tests --bin make-firmware-bank -- --out DIR
//! ```

mod bank;

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let mut out = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../csp-embedded/banks");
    let (mut check, mut search) = (false, false);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--check" => check = true,
            "--search" => search = true,
            "--out" => match args.next() {
                Some(dir) => out = PathBuf::from(dir),
                None => {
                    eprintln!("--out needs a directory");
                    return ExitCode::from(2);
                }
            },
            _ => {
                eprintln!("usage: make-firmware-bank [--check] [--search] [--out DIR]");
                return ExitCode::from(2);
            }
        }
    }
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
    let fx = match bank::generate() {
        Ok(fx) => fx,
        Err(e) => {
            eprintln!("make-firmware-bank: {e}");
            return ExitCode::FAILURE;
        }
    };
    let files = [
        ("default.bin", fx.blob),
        ("default.golden.rs", fx.golden.into_bytes()),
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
            eprintln!("rerun: cargo run -p csp-tests --bin make-firmware-bank");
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
