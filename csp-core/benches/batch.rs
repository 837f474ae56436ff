//! The batch API on the committed banks, 5000 robots: one context in exact and fast mode, and a
//! fleet spread over every context of the bank (fast mode), against `act` robot by robot.
//!
//! Run: `cargo bench -p csp-core --bench batch`.

// criterion_group! generates undocumented functions.
#![allow(missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use csp_core::EvalError;
use csp_core::bank::PolicyBank;
use csp_core::batch::{BatchBank, Mode};
use std::hint::black_box;

const ROBOTS: usize = 5000;

type Bank = PolicyBank<16, 2048>;
type Batch = BatchBank<16, 16384>;

/// Observations of `ROBOTS` robots, struct of arrays, small values as in a closed loop.
fn soa(n: usize) -> Vec<f32> {
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    (0..n * ROBOTS)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.4
        })
        .collect()
}

fn bench_bank(c: &mut Criterion, name: &str, blob: &[u8]) {
    let bank = Box::new(Bank::decode(blob).expect("a committed bank"));
    let batch = Box::new(Batch::new(&*bank).expect("fits"));
    let (n, a) = (bank.n_obs(), bank.n_actions());
    let obs = soa(n);
    let mut out = vec![0.0f32; a * ROBOTS];
    let mut status: Vec<Result<(), EvalError>> = vec![Ok(()); ROBOTS];
    let ids: Vec<u32> = bank.iter().map(|p| p.context().id).collect();
    let contexts: Vec<u32> = (0..ROBOTS).map(|i| ids[i % ids.len()]).collect();
    let mut scratch = vec![0u32; 2 * ROBOTS];
    let rows: Vec<Vec<f32>> = (0..ROBOTS)
        .map(|i| (0..n).map(|j| obs[j * ROBOTS + i]).collect())
        .collect();
    let mut g = c.benchmark_group(format!("batch/{name}"));
    g.throughput(Throughput::Elements(ROBOTS as u64));
    for (label, mode) in [("exact", Mode::Exact), ("fast", Mode::Fast)] {
        g.bench_function(label, |b| {
            b.iter(|| batch.act(0, black_box(&obs), &mut out, &mut status, mode))
        });
    }
    g.bench_function("mixed_fast", |b| {
        b.iter(|| {
            batch.act_fleet(
                black_box(&contexts),
                black_box(&obs),
                &mut out,
                &mut status,
                &mut scratch,
                Mode::Fast,
            )
        })
    });
    let p = bank.policy(0).expect("a policy");
    let mut one = vec![0.0f32; a];
    g.bench_function("act_per_robot", |b| {
        b.iter(|| {
            for r in &rows {
                let _ = p.act(black_box(r), &mut one);
            }
        })
    });
    g.finish();
}

fn banks(c: &mut Criterion) {
    bench_bank(
        c,
        "trained-cartpole",
        include_bytes!("../../csp-embedded/banks/trained-cartpole.bin"),
    );
    bench_bank(
        c,
        "operators",
        include_bytes!("../../csp-embedded/banks/operators.bin"),
    );
}

criterion_group!(benches, banks);
criterion_main!(benches);
