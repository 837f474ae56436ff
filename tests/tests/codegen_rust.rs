//! `csp codegen --lang rust` output compiles as `no_std`-style plain functions (the committed
//! fixture below is included into this test) and computes csp-core's actions bit for bit.
//!
//! The fixture is the codegen of `random_bank(Arranged0, 5, 2, 4, 0.04, 1)`; the first test fails
//! if codegen output changes, and `CSP_UPDATE_FIXTURES=1 cargo test -p csp-tests --test
//! codegen_rust` rewrites it.

use csp_core::arch::ArchKind;
use csp_host::bank::{Lang, codegen};
use csp_test_kit::{SplitMix, random_bank};

#[allow(clippy::all, unused_parens, unused_mut, unused_variables, dead_code)]
mod generated {
    include!("../fixtures/generated_bank.rs");
}

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/generated_bank.rs");

#[test]
fn committed_codegen_is_current() {
    let bank = random_bank(ArchKind::Arranged0, 5, 2, 4, 0.04, 1);
    let fresh = codegen(&bank, Lang::Rust);
    if std::env::var_os("CSP_UPDATE_FIXTURES").is_some() {
        std::fs::write(FIXTURE, &fresh).unwrap();
    }
    let committed = std::fs::read_to_string(FIXTURE).unwrap();
    assert!(
        committed == fresh,
        "codegen output changed: run CSP_UPDATE_FIXTURES=1 cargo test -p csp-tests --test codegen_rust"
    );
}

#[test]
fn generated_rust_is_bit_identical_to_csp_core() {
    let bank = random_bank(ArchKind::Arranged0, 5, 2, 4, 0.04, 1);
    let mut rng = SplitMix(7);
    let mut checked = 0;
    for i in 0..5000u32 {
        let id = 10 + i % 5;
        let obs: [f32; 5] = core::array::from_fn(|_| rng.unit_f32() * 6.0 - 3.0);
        let mut got = [0.0f32; 2];
        let result = generated::csp_act(id, &obs, &mut got);
        match bank.select(id) {
            Err(_) => assert_eq!(result, Err(generated::CspActError::UnknownContext)),
            Ok(p) => {
                assert_eq!(result, Ok(()));
                let mut want = [0.0f32; 2];
                p.act(&obs, &mut want).unwrap();
                assert_eq!(
                    got.map(f32::to_bits),
                    want.map(f32::to_bits),
                    "context {id} obs {obs:?}"
                );
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 4000);
}

#[test]
fn generated_rust_checks_hostile_observations_like_csp_core() {
    use csp_core::EvalError;
    use generated::CspActError;
    let bank = random_bank(ArchKind::Arranged0, 5, 2, 4, 0.04, 1);
    let hostile = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        3e38,
        -3e38,
        1e20,
        f32::MIN_POSITIVE,
    ];
    let mut cases = 0;
    for p in bank.iter() {
        let id = p.context().id;
        for (k, &h) in hostile.iter().enumerate() {
            for slot in 0..5 {
                let mut obs = [0.25f32; 5];
                obs[slot] = h;
                obs[(slot + k) % 5] = h;
                let mut got = [7.0f32; 2];
                let mut want = [7.0f32; 2];
                let g = generated::csp_act(id, &obs, &mut got);
                let c = p.act(&obs, &mut want);
                match c {
                    Ok(()) => {
                        assert_eq!(g, Ok(()));
                        assert!(want.iter().all(|a| a.is_finite()), "{want:?}");
                    }
                    Err(EvalError::NonFiniteObservation { .. }) => {
                        assert_eq!(g, Err(CspActError::NonFiniteObservation))
                    }
                    Err(EvalError::NonFiniteAction { .. }) => {
                        assert_eq!(g, Err(CspActError::NonFiniteAction))
                    }
                    Err(e) => panic!("unexpected {e:?}"),
                }
                // Same bits either way, and `out` untouched on an error.
                assert_eq!(got.map(f32::to_bits), want.map(f32::to_bits));
                if c.is_err() {
                    assert_eq!(got, [7.0; 2]);
                }
                cases += 1;
            }
        }
    }
    assert_eq!(cases, 4 * 7 * 5);
}
