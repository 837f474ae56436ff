//! Property tests: compiled == dense, the decoder never panics, operators stay finite.

use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::blob::crc32;
use csp_core::dense::evaluate;
use csp_core::ops::{ALL_OPS, Op};
use csp_test_kit::{SplitMix, random_net};
use proptest::prelude::*;

// Kept small: the bank lives on the test thread's stack.
type Bank = PolicyBank<8, 1024>;

fn bank_bytes(seed: u64, density: f32) -> Vec<u8> {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut rng = SplitMix(seed);
    let mut bank = Bank::new(arch, 1).unwrap();
    for id in 0..3 {
        let net = random_net(&arch, &mut rng, density, 1.5);
        bank.push_compiled(
            &arch,
            Context {
                id,
                values: heapless::Vec::new(),
            },
            &[net.params()],
            &[ActionMap::UNIT],
        )
        .unwrap();
    }
    let mut buf = vec![0u8; bank.encoded_len_bound()];
    let n = bank.encode(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

fn kind() -> impl Strategy<Value = ArchKind> {
    (0u8..6).prop_map(|i| ArchKind::from_index(i).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn compiled_equals_dense(kind in kind(), n in 1usize..=20, seed: u64,
                             density in 0.0f32..0.4, scale in 0.1f32..4.0,
                             obs_scale in 0.01f32..10.0) {
        let arch = Arch::new(kind, n).unwrap();
        let mut rng = SplitMix(seed);
        let net = random_net(&arch, &mut rng, density, scale);
        let mut bank = Bank::new(arch, 1).unwrap();
        bank.push_compiled(&arch, Context { id: 0, values: heapless::Vec::new() },
                           &[net.params()], &[ActionMap::UNIT]).unwrap();
        let p = bank.policy(0).unwrap();
        for _ in 0..8 {
            let obs: Vec<f32> = (0..n).map(|_| rng.uniform_f32(-obs_scale, obs_scale)).collect();
            let dense = evaluate(&arch, &net.params(), &obs).unwrap();
            let mut e = [0.0f32];
            p.expressions(&obs, &mut e).unwrap();
            // Bit-identical, NaN included (a NaN can arise from inf - inf in deep products).
            prop_assert_eq!(e[0].to_bits(), dense.to_bits());
        }
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = Bank::decode(&bytes);
    }

    #[test]
    fn random_payload_with_valid_frame_never_panics(payload in proptest::collection::vec(any::<u8>(), 0..512)) {
        let mut bytes = Vec::from(*b"CSPB");
        bytes.extend_from_slice(&1u16.to_le_bytes());
        bytes.extend_from_slice(&[0, 0]);
        bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&crc32(&payload).to_le_bytes());
        bytes.extend_from_slice(&payload);
        let _ = Bank::decode(&bytes);
    }

    #[test]
    fn mutated_banks_never_panic_and_decoded_ones_evaluate(seed: u64, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
                                                           cut in any::<usize>(), reseal: bool) {
        let mut bytes = bank_bytes(seed % 16, 0.03);
        for (pos, val) in flips {
            let i = pos % bytes.len();
            bytes[i] ^= val;
        }
        if cut % 4 == 0 {
            let keep = cut % bytes.len();
            bytes.truncate(keep);
        }
        if reseal && bytes.len() >= 16 {
            let crc = crc32(&bytes[16..]);
            bytes[12..16].copy_from_slice(&crc.to_le_bytes());
        }
        if let Ok(bank) = Bank::decode(&bytes) {
            // Whatever decodes is safe to evaluate.
            for p in bank.iter() {
                let obs = vec![0.5f32; bank.n_obs()];
                let mut out = vec![0.0f32; bank.n_actions()];
                p.act(&obs, &mut out).unwrap();
                let _ = p.total_cost();
                let _ = format!("{}", p.expression(0, &[]).unwrap());
            }
        }
    }

    #[test]
    fn operators_are_finite_on_finite_inputs(a in -1e30f32..1e30, b in -1e30f32..1e30, c in -1e30f32..1e30) {
        for op in ALL_OPS {
            // div's numerator is unbounded as in the authors' code: a / 0.01 overflows past
            // |a| > 3.4e36, so its numerator is kept below that.
            let args = if op == Op::Div { [a / 1e4, b, c] } else { [a, b, c] };
            let v = op.apply(&args);
            // sin/cos of huge finite arguments are finite; everything else is bounded or linear.
            prop_assert!(v.is_finite(), "{:?}({:?}) = {}", op, args, v);
            prop_assert!(op.penalty(&args).is_finite());
        }
    }
}
