//! Build script of the firmware: picks the memory layout (by target and cargo feature) and embeds
//! the policy bank and its golden vectors (by file path, from the environment).
//!
//! - `CSP_BANK=path`: the policy-bank blob to embed (default `banks/trained-cartpole.bin`,
//!   an exported, trained bank; `banks/handmade.bin` is the hand-made one); a relative path
//!   is taken from this crate's directory.
//! - `CSP_GOLDEN=path`: the golden vectors of that bank for the on-target tests (default: the bank
//!   path with `.bin` replaced by `.golden.rs`; without one the golden tests are skipped).
//!
//! The blob is embedded as it is: the firmware decodes and validates it at run time, so a corrupt
//! or incompatible file gives a reported error and a non-zero exit, not a failed build.
//!
//! The firmware's bank capacity (`csp_embedded::Bank`) is sized here for the embedded bank: at
//! least `PolicyBank<8, 64>` (the hand-made bank's), more when a bank that decodes needs more (a
//! trained, barely pruned bank needs thousands of pool entries). Whether that fits the chosen
//! layout's RAM is checked when the crate compiles (`csp_embedded::Bank`'s docs); a bank that does
//! not fit the capped part needs `--features mps2-full`.

use std::env;
use std::fs;
use std::path::{Path, PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let root = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));

    // Memory layout: by target (the core's QEMU board) and by feature.
    let target = env::var("TARGET").expect("cargo sets TARGET");
    let stm32 = env::var_os("CARGO_FEATURE_STM32F405").is_some();
    let full = env::var_os("CARGO_FEATURE_MPS2_FULL").is_some();
    if stm32 && full {
        panic!("features `stm32f405` and `mps2-full` pick different memory layouts: enable one");
    }
    let layout = layout(&target, stm32, full);
    let layout_path = root.join("memory").join(layout.file);
    fs::copy(&layout_path, out.join("memory.x")).expect("copy the memory layout");
    println!("cargo:rerun-if-changed={}", layout_path.display());
    if target.starts_with("riscv") {
        // The RISC-V layouts include riscv-rt's region aliases from a file of their own.
        let regions = root.join("memory/riscv-regions.x");
        fs::copy(&regions, out.join("riscv-regions.x")).expect("copy riscv-regions.x");
        println!("cargo:rerun-if-changed={}", regions.display());
    }
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg=--nmagic");
    println!("cargo:rustc-link-arg=-Tlink.x");
    let (layout_name, ram_bytes) = (layout.name, layout.ram_bytes);

    // Policy bank.
    println!("cargo:rerun-if-env-changed=CSP_BANK");
    println!("cargo:rerun-if-env-changed=CSP_GOLDEN");
    let bank = resolve(&root, env::var_os("CSP_BANK").map(PathBuf::from))
        .unwrap_or_else(|| root.join("banks/trained-cartpole.bin"));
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
    let (generated, needs) = decode_and_generate(blob.clone());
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
        "Golden { bank_crc: 0, steps: 0, must_balance: false, policies: &[] }\n".to_string()
    };
    fs::write(out.join("golden.rs"), text).expect("write golden.rs");

    // The firmware's configuration for this bank and layout.
    let (policies, pool) = needs.unwrap_or((0, 0));
    let config = format!(
        "/// Policies the firmware's bank holds at most: 8, or what the embedded bank needs.\n\
         pub const MAX_POLICIES: usize = {};\n\
         /// Entries of each of the bank's pools: 64, or what the embedded bank needs.\n\
         pub const POOL: usize = {};\n\
         /// Bytes of the embedded blob.\n\
         pub const BANK_LEN: usize = {};\n\
         /// The memory layout the firmware links with.\n\
         pub const LAYOUT: &str = {:?};\n\
         /// RAM of that layout, in bytes.\n\
         pub const RAM_BYTES: usize = {};\n\
         /// The Rust target the firmware is built for.\n\
         pub const TARGET: &str = {:?};\n\
",
        policies.max(8),
        pool.max(64),
        blob.len(),
        layout_name,
        ram_bytes,
        target
    );
    fs::write(out.join("config.rs"), config).expect("write config.rs");
    adapter(&root, &out);
}

/// With feature `adapter`: embeds `CSP_ADAPTER` (default `banks/adapter-cartpole.bin`) and its
/// golden file (`CSP_ADAPTER_GOLDEN`, default the adapter's path with `.golden.rs`), both made
/// by csp-tools' `make-adapter-golden` on the host, for `tests/adapt_on_target.rs`.
fn adapter(root: &Path, out: &Path) {
    println!("cargo:rerun-if-env-changed=CSP_ADAPTER");
    println!("cargo:rerun-if-env-changed=CSP_ADAPTER_GOLDEN");
    if env::var_os("CARGO_FEATURE_ADAPTER").is_none() {
        return;
    }
    let path = resolve(root, env::var_os("CSP_ADAPTER").map(PathBuf::from))
        .unwrap_or_else(|| root.join("banks/adapter-cartpole.bin"));
    let golden = resolve(root, env::var_os("CSP_ADAPTER_GOLDEN").map(PathBuf::from))
        .unwrap_or_else(|| path.with_extension("golden.rs"));
    for p in [&path, &golden] {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    let bytes = fs::read(&path).unwrap_or_else(|e| panic!("CSP_ADAPTER {}: {e}", path.display()));
    fs::write(out.join("adapter.bin"), bytes).expect("write adapter.bin");
    let text = fs::read_to_string(&golden)
        .unwrap_or_else(|e| panic!("adapter golden file {}: {e}", golden.display()));
    fs::write(out.join("adapter_golden.rs"), text).expect("write adapter_golden.rs");
}

/// A memory layout: a file of `memory/`, its name, and the RAM length of its MEMORY block.
struct Layout {
    file: &'static str,
    name: &'static str,
    ram_bytes: usize,
}

/// The layout of `target`: the STM32F405 (`stm32`), the board's whole memory (`full`), or by
/// default the board capped to a realistic part. One row per target the crate supports.
fn layout(target: &str, stm32: bool, full: bool) -> Layout {
    const K: usize = 1024;
    let l = |file, name, ram_bytes| Layout {
        file,
        name,
        ram_bytes,
    };
    if stm32 && target != "thumbv7em-none-eabihf" {
        panic!("feature `stm32f405` is a Cortex-M4F part: build it for thumbv7em-none-eabihf");
    }
    match (target, full) {
        ("thumbv7em-none-eabihf", _) if stm32 => l("stm32f405.x", "stm32f405", 128 * K),
        ("thumbv7em-none-eabihf", false) => l("mps2-an386.x", "mps2-an386", 64 * K),
        ("thumbv7em-none-eabihf", true) => l("mps2-an386-full.x", "mps2-full", 4096 * K),
        // The micro:bit's nRF51822 has 16 KiB of RAM; "full" is its 32 KiB variant (QFAC), the
        // RAM the runner gives QEMU's board.
        ("thumbv6m-none-eabi", false) => l("nrf51-microbit.x", "microbit", 16 * K),
        ("thumbv6m-none-eabi", true) => l("nrf51-microbit-32k.x", "microbit-32k", 32 * K),
        // mps2-an385 has mps2-an386's memory map.
        ("thumbv7m-none-eabi", false) => l("mps2-an386.x", "mps2-an385", 64 * K),
        ("thumbv7m-none-eabi", true) => l("mps2-an386-full.x", "mps2-an385-full", 4096 * K),
        ("thumbv8m.main-none-eabihf", false) => l("mps2-an505.x", "mps2-an505", 64 * K),
        ("thumbv8m.main-none-eabihf", true) => l("mps2-an505-full.x", "mps2-an505-full", 4096 * K),
        ("riscv32imac-unknown-none-elf", false) => l("riscv-virt.x", "riscv-virt", 64 * K),
        ("riscv32imac-unknown-none-elf", true) => {
            l("riscv-virt-full.x", "riscv-virt-full", 4096 * K)
        }
        _ => panic!(
            "csp-embedded has no memory layout for target {target}: use thumbv6m-none-eabi, \
             thumbv7m-none-eabi, thumbv7em-none-eabihf, thumbv8m.main-none-eabihf or \
             riscv32imac-unknown-none-elf (README, Targets)"
        ),
    }
}

/// Decodes the blob on the host; returns csp-core's generated Rust for it and, when it decodes,
/// the capacity it needs (policies, largest pool).
fn decode_and_generate(blob: Vec<u8>) -> (String, Option<(usize, usize)>) {
    // The bank (about 430 KB) is built on the stack before it is boxed: give it room.
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(move || {
            // csp-host exports with this very capacity, so any exported bank decodes here.
            let mut bank = Box::new(csp_core::bank::HostBank::empty());
            let mut generated = String::new();
            match bank.decode_into(&blob) {
                Ok(()) => {
                    csp_core::codegen::write(&*bank, csp_core::codegen::Lang::Rust, &mut generated)
                        .expect("writing to a String cannot fail");
                    let (a, b, c, d) = bank.pool_usage();
                    (generated, Some((bank.len(), a.max(b).max(c).max(d))))
                }
                Err(_) => {
                    generated.push_str(
                        "/// The bank did not decode: no generated policies.\n\
                         #[derive(Clone, Copy, Debug, PartialEq, Eq)] pub enum CspActError { UnknownContext, NonFiniteObservation, NonFiniteAction }\n\
                         pub fn csp_act(_: u32, _: &[f32; 4], _: &mut [f32; 1]) -> Result<(), CspActError> { Err(CspActError::UnknownContext) }\n",
                    );
                    (generated, None)
                }
            }
        })
        .expect("spawn the decoder thread")
        .join()
        .expect("the decoder thread panicked")
}

/// An environment path made absolute against the crate directory.
fn resolve(root: &Path, p: Option<PathBuf>) -> Option<PathBuf> {
    p.filter(|p| !p.as_os_str().is_empty())
        .map(|p| if p.is_relative() { root.join(p) } else { p })
}
