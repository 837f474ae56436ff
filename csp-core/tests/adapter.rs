//! The adapter blob and on-device adaptation: the format's validation, the online posterior
//! against its closed form, the serving bank's atomic swap, and the fuzzer's property
//! (`common/adapter_check.rs`) over every finding in `fuzz/regressions/adapter/`, systematic
//! mutations of real adapters and proptest's random bytes.

mod common;

use common::adapter_check::{
    FuzzWorkspace, check, check_payload, framed, tiny_adapter, tiny_adapter_in,
};
use csp_core::adapt::{AdaptError, Keep, Posterior, Transition, adapt_into};
use csp_core::adapter::WeightFormat;
use csp_core::adapter::{ADAPTER_FRAME_LEN, Adapter, AdapterError};
use csp_core::bank::{Context, PolicyBank};
use csp_core::blob::{ServingBank, crc32};
use proptest::prelude::*;
use std::path::Path;

fn ctx(id: u32) -> Context {
    Context {
        id,
        values: heapless::Vec::new(),
    }
}

/// Rewrites the checksum after a payload edit, so the edit reaches the header checks.
fn fix_crc(b: &mut [u8]) {
    let crc = crc32(&b[ADAPTER_FRAME_LEN..]);
    b[12..16].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn a_tiny_adapter_decodes_with_its_sizes() {
    let bytes = tiny_adapter(1, 4, 2);
    let a = Adapter::decode(&bytes).unwrap();
    assert_eq!((a.n_obs(), a.n_actions(), a.latent_dim()), (4, 2, 2));
    assert_eq!(a.context_dim(), 2 * 4 + 2 + 1);
    assert_eq!(
        (a.encoder_hidden(), a.generator_hidden()),
        (&[4u16][..], &[3u16][..])
    );
    assert!(a.use_next_obs());
    assert_eq!(
        a.weight_bytes(),
        bytes.len() - ADAPTER_FRAME_LEN - 8 - 4 - 16
    );
    assert_eq!(tiny_adapter(1, 4, 2), bytes, "encoding is deterministic");
}

#[test]
fn every_bad_frame_and_header_is_its_error() {
    let good = tiny_adapter(2, 4, 1);
    let edit = |f: &dyn Fn(&mut Vec<u8>), crc: bool| {
        let mut b = good.clone();
        f(&mut b);
        if crc {
            fix_crc(&mut b);
        }
        Adapter::decode(&b).map(|_| ()).unwrap_err()
    };
    use AdapterError as E;
    assert_eq!(Adapter::decode(&[]).unwrap_err(), E::Truncated);
    assert_eq!(Adapter::decode(&good[..10]).unwrap_err(), E::Truncated);
    assert_eq!(edit(&|b| b[0] = b'X', false), E::BadMagic);
    assert_eq!(edit(&|b| b[3] = b'B', false), E::PolicyBank);
    assert_eq!(
        edit(&|b| b[4] = 2, false),
        E::UnsupportedVersion { found: 2 }
    );
    assert_eq!(edit(&|b| b[7] = 1, false), E::InvalidHeader);
    assert_eq!(edit(&|b| b.truncate(b.len() - 1), false), E::Truncated);
    assert_eq!(edit(&|b| b.push(0), false), E::TrailingBytes);
    assert_eq!(edit(&|b| b[40] ^= 1, false), E::Checksum);
    let p = ADAPTER_FRAME_LEN;
    assert_eq!(edit(&|b| b[p] = 9, true), E::InvalidHeader, "arch kind");
    assert_eq!(edit(&|b| b[p + 1] = 0, true), E::InvalidHeader, "no inputs");
    assert_eq!(edit(&|b| b[p + 2] = 9, true), E::InvalidHeader, "actions");
    assert_eq!(edit(&|b| b[p + 3] = 17, true), E::InvalidHeader, "latent");
    assert_eq!(edit(&|b| b[p + 4] = 2, true), E::InvalidHeader, "format");
    assert_eq!(edit(&|b| b[p + 4] = 1, true), E::Length, "int8 sizes");
    assert_eq!(edit(&|b| b[p + 5] = 2, true), E::InvalidHeader, "flags");
    assert_eq!(edit(&|b| b[p + 6] = 5, true), E::InvalidHeader, "layers");
    assert_eq!(edit(&|b| b[p + 8] = 0, true), E::InvalidHeader, "width 0");
    assert_eq!(edit(&|b| b[p + 8] = 5, true), E::Length, "width 5");
    assert_eq!(edit(&|b| b[p + 5] = 0, true), E::Length, "no s' in rows");
    // The first action map's low bound, then the last weight, made NaN.
    let nan = f32::NAN.to_le_bytes();
    assert_eq!(
        edit(&|b| b[p + 12..p + 16].copy_from_slice(&nan), true),
        E::NonFinite
    );
    let n = good.len();
    assert_eq!(
        edit(&|b| b[n - 4..].copy_from_slice(&nan), true),
        E::NonFinite
    );
    // An empty box.
    assert_eq!(
        edit(
            &|b| b[p + 12..p + 16].copy_from_slice(&1.0f32.to_le_bytes()),
            true
        ),
        E::NonFinite
    );
}

#[test]
fn the_online_posterior_is_the_product_of_its_factors() {
    // Factors N(1, 1) and N(3, 0.5) in dim 0; N(0, 2) and N(2, 2) in dim 1.
    let mut p = Posterior::new(2);
    let (mut mu, mut var) = ([0.0f32; 2], [0.0f32; 2]);
    p.mean(&mut mu);
    p.variance(&mut var);
    assert_eq!((mu, var), ([0.0; 2], [1.0; 2]), "the unit prior");
    p.push_factor(&[1.0, 0.0], &[1.0, 2.0]).unwrap();
    p.push_factor(&[3.0, 2.0], &[0.5, 2.0]).unwrap();
    p.mean(&mut mu);
    p.variance(&mut var);
    assert_eq!(var[0], 1.0 / (1.0f32 + 2.0));
    assert_eq!(mu[0], var[0] * (1.0f32 + 6.0));
    assert_eq!((mu[1], var[1]), (1.0, 1.0));
    assert_eq!(p.count(), 2);
    assert_eq!(p.push_factor(&[1.0], &[1.0]), Err(AdaptError::LatentLength));
    let before = p;
    assert_eq!(
        p.push_factor(&[f32::MAX, 0.0], &[1e-7, 1.0]),
        Err(AdaptError::NonFinite)
    );
    assert_eq!(p, before, "a refused factor changes nothing");
    p.reset();
    assert_eq!(p, Posterior::new(2));
}

#[test]
fn transitions_are_checked_and_too_few_is_an_error() {
    let bytes = tiny_adapter(3, 4, 1);
    let a = Adapter::decode(&bytes).unwrap();
    let mut p = Posterior::for_adapter(&a);
    let (obs, next) = ([0.1f32, -0.2, 0.03, 0.4], [0.11f32, -0.1, 0.02, 0.3]);
    let t = |action: &'static [f32], reward: f32| Transition {
        obs: &[],
        action,
        reward,
        next_obs: &[],
    };
    let good = Transition {
        obs: &obs,
        next_obs: &next,
        ..t(&[0.5], 1.0)
    };
    let mut ws = Box::new(FuzzWorkspace::new());
    let mut bank = PolicyBank::<2, 256>::new(*a.arch(), 1).unwrap();
    assert_eq!(
        adapt_into(&a, &p, 1, &mut ws, &mut bank, ctx(0)),
        Err(AdaptError::TooFewTransitions { have: 0, need: 1 })
    );
    assert!(bank.is_empty());
    assert_eq!(
        a.observe(&mut p, &t(&[0.5], 1.0)),
        Err(AdaptError::ObservationLength)
    );
    let bad = |action: &'static [f32], reward| Transition {
        obs: &obs,
        next_obs: &next,
        ..t(action, reward)
    };
    assert_eq!(
        a.observe(&mut p, &bad(&[0.5, 0.1], 1.0)),
        Err(AdaptError::ActionLength)
    );
    assert_eq!(
        a.observe(&mut p, &bad(&[1.01], 1.0)),
        Err(AdaptError::ActionOutOfRange)
    );
    assert_eq!(
        a.observe(&mut p, &bad(&[0.5], f32::INFINITY)),
        Err(AdaptError::NonFinite)
    );
    assert_eq!(p.count(), 0, "refused transitions are not counted");
    a.observe(&mut p, &good).unwrap();
    assert_eq!(p.count(), 1);
    assert_eq!(adapt_into(&a, &p, 1, &mut ws, &mut bank, ctx(5)), Ok(0));
    assert_eq!(bank.select(5).unwrap().index(), 0);
    let mut z = [0.0f32; 2];
    p.mean(&mut z);
    assert_eq!(ws.z(), z, "z is the posterior mean");
    // The mask is the 0.5 threshold of the probabilities.
    assert!(
        ws.mask()
            .iter()
            .zip(ws.probs())
            .all(|(m, p)| *m == (*p > 0.5))
    );
    assert!(ws.mask().iter().any(|m| *m) && ws.mask().iter().any(|m| !*m));
}

#[test]
fn the_serving_bank_swaps_at_once_and_keeps_serving_on_error() {
    let bytes = tiny_adapter(4, 4, 1);
    let a = Adapter::decode(&bytes).unwrap();
    let mut ws = Box::new(FuzzWorkspace::new());
    let mut serving = Box::new(ServingBank::<4, 1024>::new());
    // The prior policy: z at the prior, before any transition.
    let prior = Posterior::for_adapter(&a);
    serving
        .adapt(&a, &prior, 0, &mut ws, ctx(0), Keep::Nothing)
        .unwrap();
    assert_eq!(serving.bank().len(), 1);
    let obs = [0.0f32, 0.1, -0.05, 0.2];
    let mut p = prior;
    for k in 0..10 {
        let s = k as f32 * 0.01;
        let t = Transition {
            obs: &obs,
            action: &[s],
            reward: 1.0,
            next_obs: &obs,
        };
        a.observe(&mut p, &t).unwrap();
    }
    let mut before = [0.0f32];
    serving
        .bank()
        .policy(0)
        .unwrap()
        .act(&obs, &mut before)
        .unwrap();
    // Too few transitions: the prior policy goes on serving.
    assert!(
        serving
            .adapt(&a, &p, 11, &mut ws, ctx(1), Keep::Nothing)
            .is_err()
    );
    let mut now = [0.0f32];
    serving
        .bank()
        .policy(0)
        .unwrap()
        .act(&obs, &mut now)
        .unwrap();
    assert_eq!(before, now);
    assert_eq!(serving.bank().policy(0).unwrap().context().id, 0);
    // A corrupt adapter is refused at decode; nothing reaches the bank.
    let mut corrupt = bytes.clone();
    corrupt[100] ^= 4;
    assert_eq!(
        Adapter::decode(&corrupt).unwrap_err(),
        AdapterError::Checksum
    );
    // Adapted, keeping the prior policy beside it.
    serving
        .adapt(&a, &p, 10, &mut ws, ctx(1), Keep::Serving)
        .unwrap();
    assert_eq!(serving.bank().len(), 2);
    let mut again = [0.0f32];
    serving
        .bank()
        .select(0)
        .unwrap()
        .act(&obs, &mut again)
        .unwrap();
    assert_eq!(again, before, "the kept policy is the same program");
    serving
        .adapt(&a, &p, 10, &mut ws, ctx(2), Keep::Nothing)
        .unwrap();
    assert_eq!(serving.bank().len(), 1);
    assert_eq!(serving.bank().policy(0).unwrap().context().id, 2);
}

#[test]
fn int8_weights_are_a_quarter_and_adapt_close_to_f32() {
    let (f, q) = (
        tiny_adapter_in(7, 4, 2, WeightFormat::F32),
        tiny_adapter_in(7, 4, 2, WeightFormat::Int8),
    );
    let (af, aq) = (Adapter::decode(&f).unwrap(), Adapter::decode(&q).unwrap());
    assert_eq!(aq.format(), WeightFormat::Int8);
    // Biases stay f32, so this tiny adapter (hidden widths 3 and 4) saves less than a real one
    // (a quarter at CartPole's quick sizes).
    assert!(
        aq.weight_bytes() * 2 < af.weight_bytes(),
        "int8 is less than half of f32"
    );
    let obs = [0.1f32, -0.2, 0.03, 0.4];
    let t = Transition {
        obs: &obs,
        action: &[0.5, -0.25],
        reward: 1.0,
        next_obs: &obs,
    };
    let (mut pf, mut pq) = (Posterior::for_adapter(&af), Posterior::for_adapter(&aq));
    for _ in 0..5 {
        af.observe(&mut pf, &t).unwrap();
        aq.observe(&mut pq, &t).unwrap();
    }
    let (mut zf, mut zq) = ([0.0f32; 2], [0.0f32; 2]);
    pf.mean(&mut zf);
    pq.mean(&mut zq);
    for (a, b) in zf.iter().zip(&zq) {
        assert!((a - b).abs() < 0.05 * a.abs().max(1.0), "z {a} vs {b}");
    }
    let (mut wf, mut wq) = (
        Box::new(FuzzWorkspace::new()),
        Box::new(FuzzWorkspace::new()),
    );
    wf.generate(&af, &zf).unwrap();
    wq.generate(&aq, &zf).unwrap();
    let max = wf.weights().iter().fold(0.0f32, |m, w| m.max(w.abs()));
    for (a, b) in wf.weights().iter().zip(wq.weights()) {
        assert!((a - b).abs() <= 0.05 * max, "{a} vs {b}");
    }
    check(&q);
    for i in 0..(ADAPTER_FRAME_LEN + 24) * 8 {
        let mut b = q.clone();
        b[i / 8] ^= 1 << (i % 8);
        fix_crc(&mut b);
        check(&b);
    }
}

fn files_in(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.is_file() && !p.ends_with(".gitkeep"));
    v.sort();
    v
}

#[test]
fn recorded_findings_and_systematic_mutations_pass() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions");
    for p in files_in(&root.join("adapter")) {
        check(&std::fs::read(&p).unwrap());
    }
    for p in files_in(&root.join("adapter-payload")) {
        check_payload(&std::fs::read(&p).unwrap());
    }
    let good = tiny_adapter(5, 1, 1);
    check(&good);
    let header = 80.min(good.len());
    // Every truncation of the frame and header, then every 97th; every bit of the frame and
    // header flipped, with and without the checksum fixed.
    for len in (0..header).chain((header..good.len()).step_by(97)) {
        check(&good[..len]);
    }
    for i in 0..header * 8 {
        let mut b = good.clone();
        b[i / 8] ^= 1 << (i % 8);
        check(&b);
        if i / 8 >= ADAPTER_FRAME_LEN {
            fix_crc(&mut b);
            check(&b);
        }
    }
    check_payload(&good[ADAPTER_FRAME_LEN..]);
    assert_eq!(framed(&good[ADAPTER_FRAME_LEN..]), good);
    // The committed firmware adapter (a trained CartPole agent): as it is, and every bit of its
    // frame and fixed header flipped, with the checksum fixed where the payload changed.
    let real = std::fs::read(root.join("../../csp-embedded/banks/adapter-cartpole.bin")).unwrap();
    assert!(Adapter::decode(&real).is_ok());
    check(&real);
    for i in 0..(ADAPTER_FRAME_LEN + 8) * 8 {
        let mut b = real.clone();
        b[i / 8] ^= 1 << (i % 8);
        if i / 8 >= ADAPTER_FRAME_LEN {
            fix_crc(&mut b);
        }
        check(&b);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..256)) {
        check(&data);
        check_payload(&data);
    }

    #[test]
    fn mutated_adapters_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        cut in any::<usize>(),
    ) {
        let mut b = if cut % 2 == 0 {
            tiny_adapter(6, 2, 2)
        } else {
            tiny_adapter_in(6, 2, 2, WeightFormat::Int8)
        };
        for (i, v) in edits {
            let n = b.len();
            b[i % n] = v;
        }
        fix_crc(&mut b);
        check(&b);
        let n = b.len();
        check(&b[..cut % n]);
    }
}
