//! The inference firmware: decodes the embedded policy bank and runs context-switched CartPole
//! control, one episode per context of the bank.
//!
//! For each context id (in bank order, as a supervisor would announce task changes) it selects
//! that context's policy and balances csp-core's CartPole plant with the context's force and pole
//! length for up to [`app::STEPS`] steps from [`app::START`]. It prints one line per context with
//! the steps the pole stayed up, then one summary line (integers only) with the peak stack
//! measured by stack painting.
//!
//! Exit status: 0 when the bank decoded and every context ran to its end (the full episode, the
//! step the pole fell, or the step whose action was an evaluation error, such as a formula that
//! overflowed into NaN). A trained policy letting the pole fall early is a result, not an error,
//! so it still exits 0 -- except for a bank whose golden vectors say `must_balance: true` (the
//! hand-made bank, `banks/handmade.bin`; [`csp_embedded::MUST_BALANCE`]), where a policy that
//! does not balance exits with [`host::EXIT_FAILED`].
//!
//! A corrupt or incompatible bank is reported (`bank rejected: <reason>`) and ends the program
//! with exit code [`host::EXIT_BAD_BANK`]; nothing panics on bad input.
#![no_std]
#![no_main]

use csp_embedded::host::{self, Out};
use csp_embedded::{BANK_BLOB, app, entry, stack};

csp_embedded::fault_handler!();

/// Reports a panic without `core::fmt` and exits with [`host::EXIT_PANIC`].
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    Out::stdout().str("csp-embedded: panic").nl();
    host::exit(host::EXIT_PANIC)
}

#[entry]
fn main() -> ! {
    let mut out = Out::stdout();
    let mut bank = csp_embedded::empty_bank();
    if let Err(e) = bank.decode_into(BANK_BLOB) {
        out.str("csp-embedded: bank rejected: ")
            .str(host::blob_error_text(e))
            .nl();
        host::exit(host::EXIT_BAD_BANK)
    }
    if !app::is_cartpole(&bank) || bank.is_empty() {
        out.str("csp-embedded: not a CartPole bank (4 observations, 1 action)")
            .nl();
        host::exit(host::EXIT_NOT_CARTPOLE)
    }
    // u32 throughout: `host::Out::u32` needs no 64-bit division.
    let (mut balanced, mut steps) = (0u32, 0u32);
    for index in 0..bank.len() {
        // The context the supervisor announces; the firmware switches by id.
        let Some(id) = bank.policy(index).map(|p| p.context().id) else {
            continue;
        };
        let Ok(policy) = bank.select(id) else {
            out.str("csp-embedded: no policy for context ").u32(id).nl();
            host::exit(host::EXIT_EVAL)
        };
        let Some(params) = app::plant(&policy.context().values) else {
            out.str("csp-embedded: context ")
                .u32(id)
                .str(" has no (force_mag, length)")
                .nl();
            host::exit(host::EXIT_NOT_CARTPOLE)
        };
        // A policy may end its episode with an evaluation error (a formula that overflows into
        // NaN): like a fall, that is the policy's result, reported with the steps it ran.
        let mut ran = 0usize;
        let result = app::run_episode(&policy, &params, app::START, app::STEPS, |_, _, _| {
            ran += 1;
        });
        let n = match result {
            Ok(n) => n,
            Err(_) => ran,
        };
        steps += n as u32;
        if n == app::STEPS {
            balanced += 1;
        }
        out.str("csp-embedded: context ").u32(id).str(" balanced ");
        out.u32(n as u32).str(" of ");
        out.u32(app::STEPS as u32).str(" steps");
        if let Err(e) = result {
            out.str(" (then an evaluation error: ")
                .str(host::eval_error_text(e))
                .str(")");
        }
        out.nl();
    }
    out.str("csp-embedded: contexts=").u32(bank.len() as u32);
    out.str(" balanced=")
        .u32(balanced)
        .str(" steps=")
        .u32(steps);
    out.str(" stack_peak=").u32(stack::peak_bytes() as u32);
    out.str(" stack_region=")
        .u32(stack::region_bytes() as u32)
        .nl();
    host::exit(
        if balanced as usize == bank.len() || !csp_embedded::MUST_BALANCE {
            host::EXIT_OK
        } else {
            host::EXIT_FAILED
        },
    )
}
