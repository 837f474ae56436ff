//! The batch API on the committed banks and on random Hopper- and Walker2d-sized banks (3 and 6
//! action dims, about 30 paths each), 5000 robots: one context in exact and fast mode, a fleet
//! spread over every context of the bank (fast mode), the same fleet already sorted by context,
//! and `act` robot by robot.
//!
//! Run: `cargo bench -p csp-core --bench batch`.

// criterion_group! generates undocumented functions.
#![allow(missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use csp_core::EvalError;
use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::batch::{BatchBank, Mode};
use csp_core::dense::NetworkParams;
use std::hint::black_box;

const ROBOTS: usize = 5000;

type Bank = PolicyBank<16, 8192>;
type Batch = BatchBank<16, 65536>;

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

/// A bank of 10 random arch-0 policies with `n` observations and `a` action dimensions, each
/// dimension with about `paths` live paths (the sizes of a trained Hopper or Walker2d bank).
fn random_bank(n: usize, a: usize, paths: usize) -> Box<Bank> {
    let arch = Arch::new(ArchKind::Arranged0, n).expect("arch 0");
    let mut bank = Box::new(Bank::new(arch, a).expect("sizes"));
    // Its own xorshift, not csp-test-kit's SplitMix: the published figures
    // (docs/results/batch-inference.md) were measured on exactly these banks.
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let (nw, nb) = (arch.num_weights(), arch.num_biases());
    for id in 0..10 {
        // Each weight on with a probability that leaves about `paths` live after pruning.
        let density = 3.0 * paths as f32 / nw as f32;
        let nets: Vec<(Vec<f32>, Vec<bool>, Vec<f32>)> = (0..a)
            .map(|_| {
                let w = (0..nw).map(|_| next() * 2.0 - 1.0).collect();
                let m = (0..nw).map(|_| next() < density).collect();
                let b = (0..nb).map(|_| next() - 0.5).collect();
                (w, m, b)
            })
            .collect();
        let params: Vec<NetworkParams<'_>> = nets
            .iter()
            .map(|(w, m, b)| NetworkParams {
                weights: w,
                mask: m,
                biases: b,
            })
            .collect();
        let ctx = Context {
            id,
            values: heapless::Vec::new(),
        };
        bank.push_compiled(&arch, ctx, &params, &vec![ActionMap::UNIT; a])
            .expect("fits the bench bank");
    }
    bank
}

fn bench_bank(c: &mut Criterion, name: &str, blob: &[u8]) {
    let bank = Box::new(Bank::decode(blob).expect("a committed bank"));
    bench_decoded(c, name, &bank);
}

fn bench_decoded(c: &mut Criterion, name: &str, bank: &Bank) {
    let paths: usize = bank
        .iter()
        .map(|p| {
            (0..bank.n_actions())
                .filter_map(|d| p.selected_paths(d))
                .sum::<usize>()
        })
        .sum();
    eprintln!(
        "{name}: {} policies, {} action dims, {:.1} selected paths per action dim",
        bank.len(),
        bank.n_actions(),
        paths as f64 / (bank.len() * bank.n_actions()) as f64
    );
    let batch = Box::new(Batch::new(bank).expect("fits"));
    let shapes = (0..batch.len())
        .filter(|&p| batch.shape_of(p) == Some(p))
        .count();
    eprintln!("{name}: {shapes} distinct program shapes");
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
    // The same fleet with its robots already sorted by context: each context's robots (every
    // `len`-th) in a struct of arrays of their own, one `act` per context. The cost of the
    // policies themselves, to hold the mixed fleet's time against (the policies differ in size,
    // so policy 0 alone is not that baseline unless they share one shape).
    let k = ids.len();
    let groups: Vec<(usize, Vec<f32>)> = (0..k)
        .map(|p| {
            let members: Vec<usize> = (p..ROBOTS).step_by(k).collect();
            let sorted = (0..n)
                .flat_map(|j| members.iter().map(move |&i| (j, i)))
                .map(|(j, i)| obs[j * ROBOTS + i])
                .collect();
            (members.len(), sorted)
        })
        .collect();
    g.bench_function("sorted_fast", |b| {
        b.iter(|| {
            for (p, (m, sorted)) in groups.iter().enumerate() {
                batch
                    .act(
                        p,
                        black_box(sorted),
                        &mut out[..a * m],
                        &mut status[..*m],
                        Mode::Fast,
                    )
                    .expect("shapes are right");
            }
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
    bench_decoded(c, "hopper-sized", &random_bank(11, 3, 30));
    bench_decoded(c, "walker2d-sized", &random_bank(17, 6, 30));
}

criterion_group!(benches, banks);
criterion_main!(benches);
