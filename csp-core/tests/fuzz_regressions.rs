//! The blob fuzzer's property (`common/blob_check.rs`) on stable Rust, in every test run: over the
//! real banks the repository holds, every input the fuzzers ever found (`fuzz/regressions/{blob,payload}/`),
//! and systematic mutations of the real banks (every truncation, every single-bit flip, and
//! payload flips with the checksum recomputed so that the record decoder itself is exercised).
//! `scripts/fuzz.sh` runs the libFuzzer target on the same property for millions of inputs.

mod common;

use common::blob_check::{check, check_payload};
use csp_core::blob::{FRAME_LEN, crc32};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn files_in(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.is_file() && !p.ends_with(".gitkeep"));
    v.sort();
    v
}

/// The real exported banks the repository holds (the fuzzer's seeds too).
fn real_banks() -> Vec<Vec<u8>> {
    let banks: Vec<Vec<u8>> = files_in(&root().join("csp-embedded/banks"))
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "bin"))
        .map(|p| std::fs::read(p).unwrap())
        // Banks only: the folder also holds the adapter fixture (`CSPA`), which
        // `tests/adapter.rs` covers.
        .filter(|b| b.starts_with(b"CSPB"))
        .collect();
    assert!(banks.len() >= 2, "the committed firmware banks are missing");
    banks
}

#[test]
fn real_banks_and_recorded_findings_pass() {
    for bank in real_banks() {
        check(&bank);
    }
    for p in files_in(&root().join("fuzz/regressions/blob")) {
        check(&std::fs::read(&p).unwrap());
    }
    for p in files_in(&root().join("fuzz/regressions/payload")) {
        check_payload(&std::fs::read(&p).unwrap());
    }
}

#[test]
fn every_truncation_and_extension() {
    for bank in real_banks() {
        for len in 0..bank.len() {
            check(&bank[..len]);
        }
        let mut longer = bank.clone();
        for extra in [0u8, 0xFF, 0x01] {
            longer.push(extra);
            check(&longer);
        }
    }
}

#[test]
fn every_bit_flip_with_and_without_a_fixed_checksum() {
    for bank in real_banks() {
        for i in 0..bank.len() * 8 {
            let mut b = bank.clone();
            b[i / 8] ^= 1 << (i % 8);
            check(&b);
            if i / 8 >= FRAME_LEN {
                let crc = crc32(&b[FRAME_LEN..]);
                b[12..16].copy_from_slice(&crc.to_le_bytes());
                check(&b);
            }
        }
    }
}
