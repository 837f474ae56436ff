//! The property the blob fuzzer checks, shared by the libFuzzer target (`fuzz/`) and the
//! regression test over its corpus (`tests/fuzz_regressions.rs`), so both check the same thing.
//!
//! For any bytes: decoding never panics; a failed decode leaves the bank empty; whatever decodes
//! re-encodes to a blob that decodes again, re-encodes to the same bytes and acts bit-identically;
//! every policy that decoded evaluates on ordinary and hostile observations without a panic,
//! returning a finite action inside its box or one of the documented errors; the batch API in
//! exact mode gives every robot what `act` gives it, bit for bit and error for error (one policy
//! at a time and as a fleet in mixed contexts), and fast mode the same errors for non-finite
//! observations; its formula, cost, path count and generated code can be produced.

use csp_core::EvalError;
use csp_core::bank::PolicyBank;
use csp_core::batch::{BatchBank, Mode};
use csp_core::codegen::{self, Lang};
use std::fmt::Write as _;

/// The fuzzed bank's capacity: larger than any firmware's, so capacity errors stay rare and the
/// decoder's deeper checks get exercised.
pub type FuzzBank = PolicyBank<16, 1024>;

/// Instructions the fuzzed batch form holds.
pub const FUZZ_BATCH_INSTRS: usize = 4096;

/// The batch form of a [`FuzzBank`]: room for every instruction of a bank whose programs do not
/// share pool entries. Programs may share them (the decoder accepts overlapping ranges), and then
/// the batch form can need more: [`batch_instructions`] says how many.
pub type FuzzBatch = BatchBank<16, FUZZ_BATCH_INSTRS>;

/// The instructions `BatchBank::new` makes for `bank`, counted from the bank itself: per program,
/// each node's argument units (`Init`, the terms, `Arg`) and the node, then the output unit
/// (`Init`, the terms, `Out`).
pub fn batch_instructions(bank: &FuzzBank) -> usize {
    let unit = |u: usize| 2 + bank.units()[u].n_terms as usize;
    bank.iter()
        .map(|p| {
            (0..bank.n_actions())
                .map(|d| {
                    let prog = p.program(d).expect("program of each dimension");
                    let first = prog.first_node as usize;
                    let nodes = &bank.nodes()[first..first + prog.n_nodes as usize];
                    let args: usize = nodes
                        .iter()
                        .map(|n| {
                            let at = n.first_unit as usize;
                            1 + (at..at + n.op.arity()).map(unit).sum::<usize>()
                        })
                        .sum();
                    args + unit(prog.output_unit as usize)
                })
                .sum::<usize>()
        })
        .sum()
}

/// Observation values derived from the input bytes, plus hostile ones.
fn observations(data: &[u8], n: usize) -> Vec<Vec<f32>> {
    // Xorshift seeded from the input, not csp-test-kit's SplitMix: the fuzz crate, which
    // includes this file, depends on csp-core alone.
    let mut seed = data.iter().fold(0x9E37_79B9_7F4A_7C15u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01B3)
    });
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        ((seed >> 40) as f32 / (1u64 << 24) as f32) * 20.0 - 10.0
    };
    let mut out = vec![vec![0.0; n]];
    for _ in 0..3 {
        out.push((0..n).map(|_| next()).collect());
    }
    for hostile in [
        3e38f32,
        -3e38,
        1e20,
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
    ] {
        let mut o: Vec<f32> = (0..n).map(|_| next()).collect();
        if let Some(v) = o.first_mut() {
            *v = hostile;
        }
        if let Some(v) = o.last_mut() {
            *v = -hostile;
        }
        out.push(o);
    }
    out
}

/// Checks one input; panics (a fuzzer finding) when a property fails.
pub fn check(data: &[u8]) {
    let mut bank = Box::new(FuzzBank::empty());
    if bank.decode_into(data).is_err() {
        assert!(bank.is_empty(), "a failed decode left policies behind");
        return;
    }
    let mut first = vec![0u8; bank.encoded_len_bound()];
    let n = bank.encode(&mut first).expect("a decoded bank encodes");
    let mut again = Box::new(FuzzBank::empty());
    again
        .decode_into(&first[..n])
        .expect("a re-encoded bank decodes");
    let mut second = vec![0u8; again.encoded_len_bound()];
    let m = again.encode(&mut second).expect("it encodes again");
    assert_eq!(&first[..n], &second[..m], "encoding is not idempotent");

    let names: Vec<String> = (0..bank.n_obs()).map(|i| format!("s{i}")).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    for (p, q) in bank.iter().zip(again.iter()) {
        assert_eq!(p.context().id, q.context().id);
        let selected = bank
            .select(p.context().id)
            .expect("a decoded context is selectable");
        for obs in observations(data, bank.n_obs()) {
            let mut a = vec![0.0f32; bank.n_actions()];
            let mut b = vec![0.0f32; bank.n_actions()];
            let ra = p.act(&obs, &mut a);
            let rb = q.act(&obs, &mut b);
            assert_eq!(ra, rb, "re-decoded bank disagrees");
            let mut c = vec![0.0f32; bank.n_actions()];
            assert_eq!(selected.act(&obs, &mut c), ra);
            match ra {
                Ok(()) => {
                    for (d, (x, y)) in a.iter().zip(&b).enumerate() {
                        assert_eq!(x.to_bits(), y.to_bits(), "action {d} bits differ");
                        let map = p.program(d).expect("program of each dimension").map;
                        assert!(
                            x.is_finite() && *x >= map.low && *x <= map.high,
                            "action {x} outside [{}, {}]",
                            map.low,
                            map.high
                        );
                    }
                }
                Err(EvalError::NonFiniteObservation { .. }) => {
                    assert!(obs.iter().any(|v| !v.is_finite()))
                }
                Err(EvalError::NonFiniteAction { .. }) => {
                    assert!(obs.iter().all(|v| v.is_finite()))
                }
                Err(e) => panic!("unexpected evaluation error {e:?}"),
            }
            let mut e = vec![0.0f32; bank.n_actions()];
            let _ = p.expressions(&obs, &mut e);
        }
        let mut text = String::new();
        for d in 0..bank.n_actions() {
            let expr = p
                .expression(d, &names)
                .expect("expression of each dimension");
            write!(text, "{expr}").expect("formatting into a String");
            let cost = p.cost(d).expect("cost of each dimension");
            let _ = cost.flops();
            let _ = p.selected_paths(d);
        }
    }
    check_batch(&bank, data);
    let mut code = String::new();
    codegen::write(&*bank, Lang::Rust, &mut code).expect("codegen into a String");
    codegen::write(&*bank, Lang::C, &mut code).expect("codegen into a String");
}

/// The batch API against `act`, robot by robot: each policy over all the observations, and the
/// fleet with robot `i` in the context of policy `i mod len` plus one unknown context.
fn check_batch(bank: &FuzzBank, data: &[u8]) {
    // A bank whose programs share pool entries can need more instructions than the batch form
    // holds: then, and only then, building it is a capacity error.
    let needed = batch_instructions(bank);
    let batch = match FuzzBatch::new(bank) {
        Ok(batch) => {
            assert!(needed <= FUZZ_BATCH_INSTRS, "{needed} instructions fit?");
            assert_eq!(batch.instructions_used(), needed, "instruction count");
            Box::new(batch)
        }
        Err(e) => {
            assert_eq!(
                e,
                csp_core::CapacityError::Pool,
                "batch form of a valid bank"
            );
            assert!(
                needed > FUZZ_BATCH_INSTRS,
                "{needed} instructions did not fit"
            );
            return;
        }
    };
    let rows = observations(data, bank.n_obs());
    let (robots, n, a) = (rows.len(), bank.n_obs(), bank.n_actions());
    let mut obs = vec![0.0f32; robots * n];
    for (i, r) in rows.iter().enumerate() {
        for (j, &x) in r.iter().enumerate() {
            obs[j * robots + i] = x;
        }
    }
    let act = |p: &csp_core::PolicyRef<'_, 16, 1024>, row: &[f32]| {
        let mut out = vec![7.0f32; a];
        let r = p.act(row, &mut out);
        (r, out.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
    };
    let column = |out: &[f32], i: usize| {
        (0..a)
            .map(|d| out[d * robots + i].to_bits())
            .collect::<Vec<_>>()
    };
    for (index, p) in bank.iter().enumerate() {
        for mode in [Mode::Exact, Mode::Fast] {
            let mut out = vec![7.0f32; robots * a];
            let mut status = vec![Ok(()); robots];
            batch
                .act(index, &obs, &mut out, &mut status, mode)
                .expect("shapes are right");
            for (i, row) in rows.iter().enumerate() {
                let (r, bits) = act(&p, row);
                if mode == Mode::Exact {
                    assert_eq!(status[i], r, "batch status of robot {i}");
                    assert_eq!(column(&out, i), bits, "batch action bits of robot {i}");
                } else if matches!(r, Err(EvalError::NonFiniteObservation { .. })) {
                    assert_eq!(status[i], r, "fast-mode status of robot {i}");
                }
            }
        }
    }
    if bank.is_empty() {
        return;
    }
    let contexts: Vec<u32> = (0..robots)
        .map(|i| match bank.policy(i % bank.len()) {
            Some(p) if i != 1 => p.context().id,
            _ => u32::MAX - (bank.iter().any(|p| p.context().id == u32::MAX) as u32),
        })
        .collect();
    let mut out = vec![7.0f32; robots * a];
    let mut status = vec![Ok(()); robots];
    let mut scratch = vec![0u32; 2 * robots];
    batch
        .act_fleet(
            &contexts,
            &obs,
            &mut out,
            &mut status,
            &mut scratch,
            Mode::Exact,
        )
        .expect("shapes are right");
    for (i, (row, &c)) in rows.iter().zip(&contexts).enumerate() {
        match bank.select(c) {
            Ok(p) => {
                let (r, bits) = act(&p, row);
                assert_eq!(status[i], r, "fleet status of robot {i}");
                assert_eq!(column(&out, i), bits, "fleet action bits of robot {i}");
            }
            Err(e) => assert_eq!(status[i], Err(e), "fleet robot {i} of an unknown context"),
        }
    }
}

/// Wraps `payload` in a valid frame (magic, version, length, checksum) and checks it: the fuzzer
/// then spends its time in the record decoder and the validator instead of the checksum.
pub fn check_payload(payload: &[u8]) {
    let mut blob = Vec::with_capacity(csp_core::blob::FRAME_LEN + payload.len());
    blob.extend_from_slice(&csp_core::blob::MAGIC);
    blob.extend_from_slice(&csp_core::blob::FORMAT_VERSION.to_le_bytes());
    blob.extend_from_slice(&[0, 0]);
    blob.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    blob.extend_from_slice(&csp_core::blob::crc32(payload).to_le_bytes());
    blob.extend_from_slice(payload);
    check(&blob);
}
