//! Firmware library of the CSP policy bank on a microcontroller: Cortex-M0, M3, M4F, M7 and M33,
//! and RV32IMAC (the README's table of targets).
//!
//! The bank the host exported (a csp-core blob) is embedded at build time (`CSP_BANK`, see
//! `build.rs`), decoded at start-up into fixed-capacity pools ([`Bank`]), and used for
//! context-switched inference: the application selects the policy of the current context id and
//! acts on each observation. Nothing here allocates and nothing on the inference path formats a
//! float; output goes through semihosting ([`host`]) as text and integers only.
//!
//! Modules:
//! - [`app`]: the closed loop of the CartPole plant of csp-core with a bank policy;
//! - [`golden`]: the golden vectors the host computed for the embedded bank;
//! - [`floor`]: a hand-written function of the first policy's formula (the cost floor);
//! - [`host`]: semihosting output without `core::fmt`, and exit codes;
//! - [`stack`]: peak stack use measured by stack painting;
//! - [`target`]: what differs between the cores (entry point, fault handler, stack painting).
#![no_std]

pub mod app;
pub mod floor;
/// The embedded bank as generated code (`csp codegen --lang rust`, run by the build script):
/// `csp_act(context_id, obs, out)` with no interpreter, bit-identical to csp-core.
#[allow(
    clippy::all,
    unused_parens,
    unused_mut,
    unused_variables,
    dead_code,
    missing_docs
)]
pub mod generated {
    include!(concat!(env!("OUT_DIR"), "/generated_bank.rs"));
}
pub mod golden;
pub mod host;
pub mod stack;
pub mod target;

pub use csp_core;
pub use target::entry;

use csp_core::bank::PolicyBank;

/// The build's configuration, written by the build script for the embedded bank and the chosen
/// memory layout: [`MAX_POLICIES`], [`POOL`], [`BANK_LEN`], [`LAYOUT`], [`RAM_BYTES`] and
/// [`TARGET`]. Whether every policy must balance ([`MUST_BALANCE`]) is read from the golden
/// vectors themselves.
mod config {
    include!(concat!(env!("OUT_DIR"), "/config.rs"));
}
pub use config::{BANK_LEN, LAYOUT, MAX_POLICIES, POOL, RAM_BYTES, TARGET};
pub use golden::MUST_BALANCE;

/// The firmware's policy bank: [`MAX_POLICIES`] policies sharing pools of [`POOL`] entries. For
/// the hand-made bank that is `PolicyBank<8, 64>` (about 3.7 KB of RAM); the build script raises
/// both for an embedded bank that needs more. A blob that needs more than this is rejected with
/// `BlobError::Capacity`.
///
/// The bank lives on the stack (decoded in place with `decode_into`). The crate does not compile
/// when twice the bank, plus the blob, plus an eighth of the RAM (at most 8 KiB) for everything
/// else, exceeds the layout's RAM (the firmware's measured peak is one bank plus about 1 KB):
/// a bank that large needs a larger part, or `--features mps2-full` under QEMU.
pub type Bank = PolicyBank<MAX_POLICIES, POOL>;

/// RAM left for everything but the bank in the check below: 8 KiB, or an eighth of a smaller
/// part's RAM (2 KiB of the micro:bit's 16 KiB).
const MARGIN: usize = if RAM_BYTES / 8 < 8 * 1024 {
    RAM_BYTES / 8
} else {
    8 * 1024
};

const _: () = assert!(
    2 * core::mem::size_of::<Bank>() + BANK_LEN + MARGIN <= RAM_BYTES,
    "the embedded bank does not fit this memory layout's RAM when decoded: build with `--features mps2-full` (the QEMU board's whole memory) or embed a smaller bank"
);

/// The policy-bank blob embedded at build time (`CSP_BANK`, default `banks/trained-cartpole.bin`).
pub static BANK_BLOB: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/bank.bin"));

/// The file the blob was read from at build time.
pub const BANK_FILE: &str = env!("CSP_BANK_FILE");

/// An empty [`Bank`], to decode a blob into in place with `decode_into` (decoding by value with
/// `Bank::decode` moves the whole bank, several KB, through the stack more than once).
pub fn empty_bank() -> Bank {
    // Arch 0 with one input and one action always exists; decode_into replaces the header.
    let arch = csp_core::Arch::new(csp_core::ArchKind::Arranged0, 1);
    match arch.map(|a| Bank::new(a, 1)) {
        Ok(Ok(bank)) => bank,
        _ => unreachable!("arch 0 with one input and one action is valid"),
    }
}
