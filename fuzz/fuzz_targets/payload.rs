//! Fuzz target: arbitrary bytes as the payload of a correctly framed blob (valid checksum), so
//! the fuzzer explores the record decoder and the validator rather than the CRC.
#![no_main]

#[path = "../../csp-core/tests/common/blob_check.rs"]
#[allow(dead_code)] // each target uses one of its two entry points
mod blob_check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| blob_check::check_payload(data));
