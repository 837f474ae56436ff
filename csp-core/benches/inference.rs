//! Nanoseconds per action on the host for a batch of 5000 observations (the paper's Table 1
//! scenario): (a) the masked dense arch-0 network, (b) its compiled form, (c) a hand-written Rust
//! function of the same formula, for a CartPole-sized and a Walker-sized policy.
//!
//! Run: `cargo bench -p csp-core --bench inference`.

// criterion_group! generates undocumented functions.
#![allow(missing_docs)]

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::dense::{NetworkParams, evaluate};
use csp_core::ops::{safe_exp, safe_mul};
use std::hint::black_box;

const BATCH: usize = 5000;

struct Net {
    w: Vec<f32>,
    m: Vec<bool>,
    b: Vec<f32>,
}

impl Net {
    fn zeros(arch: &Arch) -> Self {
        Net {
            w: vec![0.0; arch.num_weights()],
            m: vec![false; arch.num_weights()],
            b: vec![0.0; arch.num_biases()],
        }
    }
    fn set(&mut self, arch: &Arch, l: usize, unit: usize, input: usize, w: f32) {
        let i = arch.weight_offset(l) + unit * arch.layer_input_dim(l) + input;
        self.w[i] = w;
        self.m[i] = true;
    }
    fn params(&self) -> NetworkParams<'_> {
        NetworkParams {
            weights: &self.w,
            mask: &self.m,
            biases: &self.b,
        }
    }
}

fn observations(n: usize) -> Vec<Vec<f32>> {
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    (0..BATCH)
        .map(|_| {
            (0..n)
                .map(|_| {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.4
                })
                .collect()
        })
        .collect()
}

#[inline(never)]
fn cartpole_hand(obs: &[f32]) -> f32 {
    libm::tanhf((0.0 + 2.5 * obs[2] + 0.5 * obs[3]) + 0.01)
}

// Walker-sized: 17 observations, 6 action dims, each a = tanh(sum_i w_i s_i + 0.3 smul(s_d, s_d+1)
// + 0.2 sexp(0.5 s_d+2) + b).
fn walker_weight(d: usize, i: usize) -> f32 {
    0.05 * ((d * 17 + i) % 7) as f32 - 0.15
}

#[inline(never)]
fn walker_hand(obs: &[f32], out: &mut [f32; 6]) {
    for (d, o) in out.iter_mut().enumerate() {
        let m = safe_mul(obs[d], obs[d + 1]);
        let e = safe_exp(0.5 * obs[d + 2] + 0.0);
        let mut acc = 0.0f32;
        for (i, s) in obs.iter().enumerate() {
            acc += walker_weight(d, i) * s;
        }
        acc += 0.3 * m;
        acc += 0.2 * e;
        *o = libm::tanhf(acc + 0.1);
    }
}

fn walker_nets(arch: &Arch) -> Vec<Net> {
    (0..6)
        .map(|d| {
            let mut net = Net::zeros(arch);
            net.set(arch, 0, 0, d, 1.0);
            net.set(arch, 0, 1, d + 1, 1.0);
            // Layer 4's exp is its second operator: unit 1; input s_{d+2}.
            net.set(arch, 3, 1, d + 2, 0.5);
            for i in 0..17 {
                net.set(arch, 6, 0, i, walker_weight(d, i));
            }
            net.set(arch, 6, 0, 17, 0.3); // layer-1 mul #0 at slot 17
            net.set(arch, 6, 0, 17 + 9 + 1, 0.2); // layer-4 exp at slot 17 + 9 + 1
            net.b[38] = 0.1;
            net
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("ns_per_action_batch5000");
    g.throughput(Throughput::Elements(BATCH as u64));

    // CartPole: tanh(2.5 theta + 0.5 theta_dot + 0.01) in the full arch-0 network, n = 4.
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut net = Net::zeros(&arch);
    net.set(&arch, 6, 0, 2, 2.5);
    net.set(&arch, 6, 0, 3, 0.5);
    net.b[38] = 0.01;
    let obs = observations(4);
    let mut bank = PolicyBank::<1, 64>::new(arch, 1).unwrap();
    let ctx = Context {
        id: 0,
        values: heapless::Vec::new(),
    };
    bank.push_compiled(&arch, ctx, &[net.params()], &[ActionMap::UNIT])
        .unwrap();
    let policy = bank.policy(0).unwrap();
    // Check (b) and (c) compute the same action before timing them.
    for o in &obs {
        let mut a = [0.0f32];
        policy.act(o, &mut a).unwrap();
        assert_eq!(a[0], ActionMap::UNIT.apply(cartpole_hand(o)));
    }
    g.bench_function(BenchmarkId::new("cartpole", "a_masked_dense"), |b| {
        b.iter(|| {
            let mut s = 0.0f32;
            for o in &obs {
                s += libm::tanhf(evaluate(&arch, &net.params(), black_box(o)).unwrap());
            }
            s
        })
    });
    g.bench_function(BenchmarkId::new("cartpole", "b_compiled"), |b| {
        b.iter(|| {
            let mut s = 0.0f32;
            let mut a = [0.0f32];
            for o in &obs {
                policy.act(black_box(o), &mut a).unwrap();
                s += a[0];
            }
            s
        })
    });
    g.bench_function(BenchmarkId::new("cartpole", "c_hand_written"), |b| {
        b.iter(|| {
            let mut s = 0.0f32;
            for o in &obs {
                s += ActionMap::UNIT.apply(cartpole_hand(black_box(o)));
            }
            s
        })
    });

    // Walker-sized: n = 17, 6 action dimensions.
    let arch = Arch::new(ArchKind::Arranged0, 17).unwrap();
    let nets = walker_nets(&arch);
    let obs = observations(17);
    let mut bank = PolicyBank::<1, 256>::new(arch, 6).unwrap();
    let params: Vec<_> = nets.iter().map(|n| n.params()).collect();
    let ctx = Context {
        id: 0,
        values: heapless::Vec::new(),
    };
    bank.push_compiled(&arch, ctx, &params, &[ActionMap::UNIT; 6])
        .unwrap();
    let policy = bank.policy(0).unwrap();
    for o in &obs {
        let (mut a, mut h) = ([0.0f32; 6], [0.0f32; 6]);
        policy.act(o, &mut a).unwrap();
        walker_hand(o, &mut h);
        assert_eq!(a, h.map(|v| ActionMap::UNIT.apply(v)));
    }
    g.bench_function(BenchmarkId::new("walker", "a_masked_dense"), |b| {
        b.iter(|| {
            let mut s = 0.0f32;
            for o in &obs {
                for p in &params {
                    s += libm::tanhf(evaluate(&arch, p, black_box(o)).unwrap());
                }
            }
            s
        })
    });
    g.bench_function(BenchmarkId::new("walker", "b_compiled"), |b| {
        b.iter(|| {
            let mut s = 0.0f32;
            let mut a = [0.0f32; 6];
            for o in &obs {
                policy.act(black_box(o), &mut a).unwrap();
                s += a[0];
            }
            s
        })
    });
    g.bench_function(BenchmarkId::new("walker", "c_hand_written"), |b| {
        b.iter(|| {
            let mut s = 0.0f32;
            let mut h = [0.0f32; 6];
            for o in &obs {
                walker_hand(black_box(o), &mut h);
                s += ActionMap::UNIT.apply(h[0]);
            }
            s
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
