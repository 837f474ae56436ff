//! Host side of the firmware crate (`csp-embedded`): its committed fixtures are what
//! `make-firmware-bank` makes now, the bank decodes on the host, and the host and the firmware
//! build csp-core against the same `libm` (the golden vectors are compared bit for bit on the
//! device, so both sides must run the same floating-point code).
//!
//! The on-target half runs under QEMU: `csp-embedded/run-qemu-tests.sh`.

use csp_test_kit::firmware as bank;

use std::path::PathBuf;

fn embedded() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../csp-embedded")
}

#[test]
fn committed_fixtures_are_up_to_date() {
    let fx = bank::generate().expect("the generator runs");
    let dir = embedded().join("banks");
    let blob = std::fs::read(dir.join("handmade.bin")).expect("banks/handmade.bin is committed");
    let golden =
        std::fs::read_to_string(dir.join("handmade.golden.rs")).expect("golden file is committed");
    let hint = "stale firmware fixtures: run `cargo run -p csp-tools --bin make-firmware-bank`";
    assert!(blob == fx.blob, "{hint} (handmade.bin)");
    assert!(golden == fx.golden, "{hint} (handmade.golden.rs)");
}

#[test]
fn committed_operators_fixtures_are_up_to_date() {
    let fx = bank::generate_operators().expect("the generator runs");
    let dir = embedded().join("banks");
    let blob = std::fs::read(dir.join("operators.bin")).expect("banks/operators.bin is committed");
    let golden = std::fs::read_to_string(dir.join("operators.golden.rs"))
        .expect("operators.golden.rs is committed");
    let hint = "stale firmware fixtures: run `cargo run -p csp-tools --bin make-firmware-bank`";
    assert!(blob == fx.blob, "{hint} (operators.bin)");
    assert!(golden == fx.golden, "{hint} (operators.golden.rs)");
}

#[test]
fn operators_bank_uses_every_operator_and_its_golden_vectors_hold_errors() {
    let blob = std::fs::read(embedded().join("banks/operators.bin")).expect("committed bank");
    let b = bank::FixtureBank::decode(&blob).expect("the operators bank decodes");
    let names = ["x", "x_dot", "theta", "theta_dot"];
    assert_eq!(b.len(), bank::TASKS.len() + 1);
    for p in b.iter().take(bank::TASKS.len()) {
        let f = p.expression(0, &names).expect("one action").to_string();
        for op in ["sin(", "cos(", "sexp(", "slog(", "sdiv(", "smul("] {
            assert!(f.contains(op), "context {}: no {op} in {f}", p.context().id);
        }
    }
    let g = bank::golden_for(&blob, "operators.bin").expect("golden vectors of the bank");
    // Per policy: the three non-finite observations, and at least one extreme one whose formula
    // overflows into NaN.
    let n = b.len();
    assert_eq!(
        g.golden.matches("NonFiniteObservation(").count(),
        2 * 3 * n,
        "expressions and actions of the NaN and infinite observations"
    );
    assert!(g.golden.matches("NonFiniteAction(0)").count() >= n);
    assert!(g.golden.matches("Nan").count() >= n, "NaN expressions");
    assert!(g.golden.contains("Bits(0x"));
    // The last policy's closed loop ends in an evaluation error, which the device must repeat.
    let last = g.policies.last().expect("policies");
    assert_eq!(last.id, bank::OVERFLOW_TASK.id);
    assert!(
        matches!(
            last.error,
            Some(csp_core::EvalError::NonFiniteAction { dim: 0 })
        ),
        "{:?}",
        last.error
    );
    assert!(last.balanced.is_some_and(|n| n > 0 && n < bank::STEPS));
    assert_eq!(last.ran, last.balanced.unwrap_or(0));
    // The committed fixture holds the same vectors (and the dense networks besides).
    let fx = bank::generate_operators().expect("the generator runs");
    assert!(portable_part(&g.golden) == portable_part(&fx.golden));
}

/// The payload of a correctly framed blob with one byte changed and its CRC recomputed, as the
/// `payload` fuzz target mutates banks.
fn mutated(blob: &[u8], at: usize, byte: u8) -> Vec<u8> {
    const FRAME: usize = csp_core::blob::FRAME_LEN;
    let mut b = blob.to_vec();
    let payload = b.len() - FRAME;
    b[FRAME + at % payload] = byte;
    let crc = csp_core::blob::crc32(&b[FRAME..]);
    b[12..16].copy_from_slice(&crc.to_le_bytes());
    b
}

#[test]
fn golden_for_never_fails_on_a_cartpole_bank_that_decodes() {
    // Random banks of every architecture with every path on (every operator on every input,
    // weights up to 1.5 in size and no context plant), the committed banks, and fuzz-style
    // mutations of the every-operator bank: whatever decodes as a CartPole bank gets golden
    // vectors, errors included.
    let mut blobs: Vec<(String, Vec<u8>)> = Vec::new();
    for (k, kind) in csp_core::ArchKind::ALL.into_iter().enumerate() {
        for density in [1.0, 0.3] {
            let b = csp_test_kit::random_bank(kind, 4, 1, 3, density, 11 + k as u64);
            blobs.push((format!("{kind:?} {density}"), csp_host::bank::encode(&b)));
        }
    }
    let dir = embedded().join("banks");
    for f in [
        "handmade.bin",
        "operators.bin",
        "trained-cartpole.bin",
        "capacity.bin",
    ] {
        blobs.push((
            f.into(),
            std::fs::read(dir.join(f)).expect("committed bank"),
        ));
    }
    let ops = std::fs::read(dir.join("operators.bin")).expect("committed bank");
    let mut rng = csp_test_kit::SplitMix(0x60_1DE7);
    let mut decoded_mutants = 0;
    for i in 0..400 {
        let at = rng.next_u64() as usize;
        let b = mutated(&ops, at, rng.next_u64() as u8);
        let cartpole = csp_core::bank::HostBank::decode(&b)
            .is_ok_and(|d| d.n_obs() == 4 && d.n_actions() == 1);
        if cartpole {
            decoded_mutants += 1;
            blobs.push((format!("mutant {i} (payload byte {at})"), b));
        }
    }
    assert!(
        decoded_mutants > 20,
        "only {decoded_mutants} mutants decode"
    );
    for (name, blob) in &blobs {
        let g = bank::golden_for(blob, name).unwrap_or_else(|e| panic!("{name}: {e}"));
        let n = g.policies.len();
        assert_eq!(
            g.golden.matches("NonFiniteObservation(").count(),
            2 * 3 * n,
            "{name}: every policy rejects the three non-finite observations"
        );
    }
}

#[test]
fn committed_bank_has_three_cartpole_contexts() {
    let blob = std::fs::read(embedded().join("banks/handmade.bin")).expect("committed bank");
    let bank = bank::Bank::decode(&blob).expect("the committed bank decodes");
    assert!(bank.len() >= 3);
    assert_eq!(bank.n_obs(), 4);
    assert_eq!(bank.n_actions(), 1);
    let mut plants = Vec::new();
    for p in bank.iter() {
        let v = &p.context().values;
        assert_eq!(v.len(), 2, "context values are (force_mag, length)");
        plants.push((v[0].to_bits(), v[1].to_bits()));
        // Every policy is c1*theta + c2*theta_dot + b: 2 multiplications, 2 additions.
        let cost = p.cost(0).expect("one action");
        assert_eq!((cost.muls, cost.adds, cost.transcendental), (2, 2, 0));
    }
    plants.sort_unstable();
    plants.dedup();
    assert!(plants.len() >= 3, "at least three different plants");
}

#[test]
fn every_policy_balances_its_context_on_the_host() {
    let blob = std::fs::read(embedded().join("banks/handmade.bin")).expect("committed bank");
    let bank = bank::Bank::decode(&blob).expect("the committed bank decodes");
    for (i, p) in bank.iter().enumerate() {
        let params = bank::plant(&p.context().values);
        let s0 = bank::initial_state(&mut csp_test_kit::SplitMix(
            0x1A17_0000 + u64::from(p.context().id),
        ));
        let ep = bank::rollout(&params, s0, |o| {
            let mut a = [0.0f32];
            p.act(o, &mut a).expect("finite observation");
            a[0]
        });
        assert_eq!(ep.balanced, bank::STEPS, "policy {i} fell");
    }
}

/// A golden file without what only the committed hand-made banks carry (header comments, the
/// coefficients, the dense networks and the `must_balance` flag).
fn portable_part(golden: &str) -> String {
    let mut out = String::new();
    let mut in_dense = false;
    for l in golden.lines() {
        let t = l.trim_start();
        if in_dense {
            in_dense = t != "}),";
            continue;
        }
        if t.starts_with("dense: Some(") {
            in_dense = true;
            continue;
        }
        if l.starts_with("//")
            || t.starts_with("coefs:")
            || t.starts_with("dense: None")
            || t.starts_with("must_balance:")
        {
            continue;
        }
        out.push_str(l);
        out.push('\n');
    }
    out
}

#[test]
fn golden_for_the_default_bank_gives_the_default_vectors() {
    // `make-firmware-bank --golden-for` on the committed bank computes the very vectors of the
    // committed golden file; it leaves out the dense networks and coefficients and does not
    // require balancing.
    let blob = std::fs::read(embedded().join("banks/handmade.bin")).expect("committed bank");
    let g = bank::golden_for(&blob, "handmade.bin").expect("golden vectors of the default bank");
    let fx = bank::generate().expect("the generator runs");
    assert!(g.golden.contains("must_balance: false,"));
    assert!(!g.golden.contains("dense: Some"));
    assert_eq!(g.golden.matches("coefs: None,").count(), bank::TASKS.len());
    assert_eq!(g.golden.matches("dense: None,").count(), bank::TASKS.len());
    assert!(portable_part(&g.golden) == portable_part(&fx.golden));
    let ids: Vec<u32> = g.policies.iter().map(|p| p.id).collect();
    let want: Vec<u32> = bank::TASKS.iter().map(|t| t.id).collect();
    assert_eq!(ids, want);
    assert!(g.policies.iter().all(|p| p.balanced == Some(bank::STEPS)));
}

#[test]
fn golden_for_rejects_what_is_not_a_cartpole_bank() {
    let b = csp_test_kit::random_bank(csp_core::ArchKind::Arranged0, 3, 1, 3, 0.5, 7);
    let mut blob = vec![0u8; b.encoded_len_bound()];
    let n = b.encode(&mut blob).expect("encode");
    blob.truncate(n);
    let e = bank::golden_for(&blob, "three.bin")
        .err()
        .expect("3 observations is not CartPole");
    assert!(e.contains("not a CartPole bank"), "{e}");
    let e = bank::golden_for(&blob[..n - 1], "cut.bin")
        .err()
        .expect("a truncated blob");
    assert!(e.contains("does not decode"), "{e}");
}

fn locked_version(lock: &str, name: &str) -> Option<String> {
    let mut lines = lock.lines();
    while let Some(l) = lines.next() {
        if l == format!("name = \"{name}\"") {
            return lines
                .next()
                .map(|v| v.trim_start_matches("version = ").trim_matches('"').into());
        }
    }
    None
}

#[test]
fn host_and_firmware_lock_the_same_float_code() {
    let host =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../Cargo.lock"))
            .expect("workspace Cargo.lock");
    let fw = std::fs::read_to_string(embedded().join("Cargo.lock")).expect("firmware Cargo.lock");
    for name in ["libm", "postcard", "heapless"] {
        let (h, f) = (locked_version(&host, name), locked_version(&fw, name));
        assert!(h.is_some(), "{name} is in the workspace lock");
        assert_eq!(
            h, f,
            "{name}: the firmware must lock the host's version (cd csp-embedded && cargo update -p {name} --precise ...)"
        );
    }
}

#[test]
fn trained_bank_fixture_is_current() {
    // banks/trained-cartpole.bin is a real export: `csp train --env cartpole-fl-ood --policy csp
    // --preset quick --seed 0 --out runs/csp-s0 && csp export runs/csp-s0 --tasks test --out
    // csp-embedded/banks/trained-cartpole.bin`; its golden file must match what csp-core computes.
    let dir = embedded().join("banks");
    let blob = std::fs::read(dir.join("trained-cartpole.bin")).expect("committed trained bank");
    let g = bank::golden_for(&blob, "trained-cartpole.bin").expect("a CartPole bank");
    let committed =
        std::fs::read_to_string(dir.join("trained-cartpole.golden.rs")).expect("committed golden");
    assert!(
        committed == g.golden,
        "stale: run cargo run -p csp-tools --bin make-firmware-bank -- --golden-for \
         csp-embedded/banks/trained-cartpole.bin --out csp-embedded/banks/trained-cartpole.golden.rs"
    );
    assert_eq!(g.policies.len(), 10, "one policy per test task");
    let ids: Vec<u32> = g.policies.iter().map(|p| p.id).collect();
    assert_eq!(ids, (40..50).collect::<Vec<u32>>());
}

#[test]
fn capacity_bank_is_current_and_fills_the_firmware_bank() {
    let dir = embedded().join("banks");
    let default = std::fs::read(dir.join("trained-cartpole.bin")).expect("committed trained bank");
    let (p, n) = bank::firmware_capacity(&default).unwrap();
    let blob = std::fs::read(dir.join("capacity.bin")).expect("banks/capacity.bin is committed");
    assert!(
        blob == bank::capacity_bank(p, n).unwrap(),
        "banks/capacity.bin is out of date: cargo run -p csp-tools --bin make-firmware-bank -- --capacity csp-embedded/banks/capacity.bin"
    );
    // The firmware built with it keeps the default bank's capacity, and it uses all of it.
    assert_eq!(bank::firmware_capacity(&blob).unwrap(), (p, n));
    let b = csp_core::bank::HostBank::decode(&blob).expect("it decodes");
    assert_eq!(b.len(), p, "every policy slot used");
    let (a, bb, c, d) = b.pool_usage();
    assert!(
        a.max(bb).max(c).max(d) * 100 >= n * 90,
        "a pool is (nearly) full: {:?} of {n}",
        b.pool_usage()
    );
}
