//! Fuzz target: decode arbitrary bytes as an adapter blob, then adapt with whatever decodes
//! (transitions, generation, compilation into a bank and a serving bank). The property lives in
//! csp-core's test helpers so the stable regression test (`csp-core/tests/adapter.rs`) checks
//! exactly the same thing.
#![no_main]

#[path = "../../csp-core/tests/common/adapter_check.rs"]
#[allow(dead_code)] // each target uses one of its two entry points
mod adapter_check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| adapter_check::check(data));
