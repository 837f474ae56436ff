//! Build script of the firmware: picks the memory layout (by cargo feature) and embeds the policy
//! bank and its golden vectors (by file path, from the environment).
//!
//! - `CSP_BANK=path`: the policy-bank blob to embed (default `banks/default.bin`); a relative path
//!   is taken from this crate's directory.
//! - `CSP_GOLDEN=path`: the golden vectors of that bank for the on-target tests (default: the bank
//!   path with `.bin` replaced by `.golden.rs`; without one the golden tests are skipped).
//!
//! The blob is embedded as it is: the firmware decodes and validates it at run time, so a corrupt
//! or incompatible file gives a reported error and a non-zero exit, not a failed build.

use std::env;
use std::fs;
use std::path::{Path, PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let root = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));

    // Memory layout.
    let stm32 = env::var_os("CARGO_FEATURE_STM32F405").is_some();
    let full = env::var_os("CARGO_FEATURE_MPS2_FULL").is_some();
    if stm32 && full {
        panic!("features `stm32f405` and `mps2-full` pick different memory layouts: enable one");
    }
    let layout = if stm32 {
        "stm32f405.x"
    } else if full {
        "mps2-an386-full.x"
    } else {
        "mps2-an386.x"
    };
    let layout_path = root.join("memory").join(layout);
    fs::copy(&layout_path, out.join("memory.x")).expect("copy the memory layout");
    println!("cargo:rerun-if-changed={}", layout_path.display());
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg=--nmagic");
    println!("cargo:rustc-link-arg=-Tlink.x");

    // Policy bank.
    println!("cargo:rerun-if-env-changed=CSP_BANK");
    println!("cargo:rerun-if-env-changed=CSP_GOLDEN");
    let bank = resolve(&root, env::var_os("CSP_BANK").map(PathBuf::from))
        .unwrap_or_else(|| root.join("banks/default.bin"));
    println!("cargo:rerun-if-changed={}", bank.display());
    let blob = fs::read(&bank).unwrap_or_else(|e| panic!("CSP_BANK {}: {e}", bank.display()));
    if blob.get(..4) != Some(b"CSPB") {
        println!(
            "cargo:warning={} does not start with the CSPB magic: the firmware will reject it",
            bank.display()
        );
    }
    fs::write(out.join("bank.bin"), &blob).expect("write bank.bin");
    // The same bank as generated code (csp-core's codegen): plain functions, no interpreter.
    // A bank that does not decode gets a generated module without policies; the firmware
    // reports the decode error at run time.
    let mut generated = String::new();
    match csp_core::PolicyBank::<64, 2048>::decode(&blob) {
        Ok(decoded) => csp_core::codegen::write(&decoded, csp_core::codegen::Lang::Rust, &mut generated)
            .expect("writing to a String cannot fail"),
        Err(_) => generated.push_str(
            "/// The bank did not decode: no generated policies.\npub fn csp_act(_: u32, _: &[f32; 4], _: &mut [f32; 1]) -> bool { false }\n",
        ),
    }
    fs::write(out.join("generated_bank.rs"), generated).expect("write generated_bank.rs");
    println!("cargo:rustc-env=CSP_BANK_FILE={}", bank.display());

    // Golden vectors.
    let golden = resolve(&root, env::var_os("CSP_GOLDEN").map(PathBuf::from))
        .unwrap_or_else(|| bank.with_extension("golden.rs"));
    println!("cargo:rerun-if-changed={}", golden.display());
    let text = if golden.is_file() {
        fs::read_to_string(&golden).unwrap_or_else(|e| panic!("{}: {e}", golden.display()))
    } else {
        println!(
            "cargo:warning=no golden vectors at {}: the on-target golden tests are skipped",
            golden.display()
        );
        "Golden { bank_crc: 0, steps: 0, policies: &[] }\n".to_string()
    };
    fs::write(out.join("golden.rs"), text).expect("write golden.rs");
}

/// An environment path made absolute against the crate directory.
fn resolve(root: &Path, p: Option<PathBuf>) -> Option<PathBuf> {
    p.filter(|p| !p.as_os_str().is_empty())
        .map(|p| if p.is_relative() { root.join(p) } else { p })
}
