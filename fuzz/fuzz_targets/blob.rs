//! Fuzz target: decode arbitrary bytes as a policy bank, then evaluate, print, cost and
//! generate code for whatever decodes. The property lives in csp-core's test helpers so the
//! stable regression test (`csp-core/tests/fuzz_regressions.rs`) checks exactly the same thing.
#![no_main]

#[path = "../../csp-core/tests/common/blob_check.rs"]
#[allow(dead_code)] // each target uses one of its two entry points
mod blob_check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| blob_check::check(data));
