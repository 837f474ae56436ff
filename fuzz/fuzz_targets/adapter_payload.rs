//! Fuzz target: arbitrary bytes as the payload of a correctly framed adapter (valid checksum), so
//! the fuzzer explores the header and size validation rather than the CRC.
#![no_main]

#[path = "../../csp-core/tests/common/adapter_check.rs"]
#[allow(dead_code)] // each target uses one of its two entry points
mod adapter_check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| adapter_check::check_payload(data));
