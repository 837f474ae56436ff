//! One full meta-training gradient step (encoder, twin critics, policy, target update) at the
//! paper's sizes for cartpole-fl-ood: meta-batch 10, 256 RL rows and 100 context rows per task,
//! critics 300x3, encoder 200x3, latent 5; with PEARL's policy (300x3) and with CSP's (arch 0,
//! generators 64x2 per action dim, two relaxed masks), the latter also at Hopper's sizes
//! (n = 11, A = 3).
//!
//! Run with `cargo bench -p csp-host --bench train_step`; pin to one core with
//! `taskset -c 0 cargo bench ...`. Throughput is reported as steps per second.

// criterion_group! generates undocumented functions.
#![allow(missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use csp_host::nn::rng::{Rng, normals, seeded};
use csp_host::nn::{Device, train_device};
use csp_host::pearl::buffer::Batch;
use csp_host::pearl::encoder::EncoderConfig;
use csp_host::policies::csp::CspConfig;
use csp_host::policies::pearl_mlp::PearlMlpConfig;
use csp_host::policies::{PolicySizes, TrainPolicy};
use csp_host::sac::{Sac, SacConfig, StepBatch, ValueNets};
use std::time::Duration;

fn paper_batch(t: usize, b: usize, c: usize, n: usize, a: usize) -> StepBatch {
    let mut rng = seeded(1, 0);
    StepBatch {
        tasks: t,
        rows: b,
        rl: Batch {
            rows: t * b,
            obs: normals(&mut rng, t * b * n),
            actions: normals(&mut rng, t * b * a)
                .iter()
                .map(|x| x.tanh())
                .collect(),
            rewards: vec![1.0; t * b],
            next_obs: normals(&mut rng, t * b * n),
            terminals: (0..t * b)
                .map(|i| if i % 50 == 0 { 1.0 } else { 0.0 })
                .collect(),
        },
        context_rows: c,
        context: normals(&mut rng, t * c * (2 * n + a + 1)),
    }
}

/// Critics, encoder and optimisers at the paper's sizes (the defaults) for `policy`.
fn learner(
    sizes: PolicySizes,
    policy: &dyn TrainPolicy,
    rng: &mut Rng,
    dev: &Device,
) -> (ValueNets, Sac) {
    let (sac_cfg, enc_cfg) = (SacConfig::default(), EncoderConfig::default());
    let nets = ValueNets::new(sizes, &sac_cfg, &enc_cfg, rng, dev);
    let sac = Sac::new(&sac_cfg, &enc_cfg, &nets, policy);
    (nets, sac)
}

fn bench(c: &mut Criterion) {
    let dev = train_device();
    let mut rng = seeded(0, 0);
    let sizes = |obs_dim, action_dim| PolicySizes {
        obs_dim,
        action_dim,
        latent_dim: 5,
    };
    let cartpole = sizes(4, 1);
    let mut policy = PearlMlpConfig::default().init(cartpole, &mut rng, &dev);
    let (mut nets, mut sac) = learner(cartpole, &policy, &mut rng, &dev);
    let batch = paper_batch(10, 256, 100, 4, 1);
    let mut g = c.benchmark_group("train_step");
    g.throughput(Throughput::Elements(1));
    g.sample_size(10);
    g.warm_up_time(Duration::from_secs(3));
    g.measurement_time(Duration::from_secs(20));
    g.bench_function("cartpole_paper_sizes", |bch| {
        bch.iter(|| sac.step(&mut policy, &mut nets, &batch, &mut rng, &dev));
    });
    for (name, n, a) in [
        ("csp_cartpole_paper_sizes", 4, 1),
        ("csp_hopper_paper_sizes", 11, 3),
    ] {
        let mut csp = CspConfig::default().init(sizes(n, a), &mut rng, &dev);
        csp.begin_iteration(10);
        let (mut nets, mut sac) = learner(sizes(n, a), &csp, &mut rng, &dev);
        let batch = paper_batch(10, 256, 100, n, a);
        g.bench_function(name, |bch| {
            bch.iter(|| sac.step(&mut csp, &mut nets, &batch, &mut rng, &dev));
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
