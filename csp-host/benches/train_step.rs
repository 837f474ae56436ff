//! One full meta-training gradient step (encoder, twin critics, policy, target update), with
//! PEARL's policy and with CSP's (arch 0, generators 64x2 per action dim, two relaxed masks), at
//! CartPole's (n = 4, A = 1) and Hopper's (n = 11, A = 3) observation and action sizes, and at
//! two network sizes:
//! - the paper's (`*_paper_sizes`): meta-batch 10, 256 RL rows and 100 context rows per task,
//!   critics 300x3, encoder 200x3, PEARL's policy 300x3, latent 5;
//! - the quick presets' (`*_quick_sizes`): meta-batch 8, 128 RL rows and 64 context rows,
//!   critics 128x2, encoder 64x2, PEARL's policy 64x2.
//!
//! Run with `cargo bench -p csp-host --bench train_step`; pin to one core with
//! `taskset -c 0 cargo bench ...` (the products use every thread the process may use, so
//! `taskset -c 0,1` measures 2 threads). Throughput is reported as steps per second. The steps
//! run on a worker of a rayon pool of that many threads, as `csp train` runs its iterations.

// criterion_group! generates undocumented functions.
#![allow(missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use csp_host::nn::rng::seeded;
use csp_host::nn::train_device;
use csp_host::pearl::encoder::EncoderConfig;
use csp_host::policies::csp::CspConfig;
use csp_host::policies::pearl_mlp::PearlMlpConfig;
use csp_host::policies::{PolicySizes, TrainPolicy as _};
use csp_host::sac::{Sac, SacConfig, StepBatch, ValueNets};
use std::time::{Duration, Instant};

// The allocator the `csp` binary runs with (csp-host/src/main.rs).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The step's sizes: meta-batch, RL rows and context rows per task, and the hidden sizes of
/// the critics, the encoder and PEARL's policy.
struct StepSizes {
    name: &'static str,
    tasks: usize,
    rows: usize,
    context_rows: usize,
    q_hidden: Vec<usize>,
    encoder_hidden: Vec<usize>,
    policy_hidden: Vec<usize>,
}

/// Runs `step` `iters` times on a worker of `pool` and returns the time they took. `csp train`
/// runs each iteration inside its pool ([`rayon::ThreadPool::install`]); called from outside a
/// pool instead, every parallel region of the step would first have to wake a sleeping worker
/// (about 0.13 ms each on a 2-vCPU cloud VM, against 0.01 ms from inside the pool).
fn in_pool<T>(
    pool: &rayon::ThreadPool,
    mut step: impl FnMut() -> T + Send,
    iters: u64,
) -> Duration {
    pool.install(|| {
        let start = Instant::now();
        for _ in 0..iters {
            std::hint::black_box(step());
        }
        start.elapsed()
    })
}

fn bench(c: &mut Criterion) {
    let dev = train_device();
    // As many threads as the process may use (`taskset -c 0` gives 1), like `csp train`'s
    // default.
    let pool = rayon::ThreadPoolBuilder::new()
        .build()
        .expect("a thread pool");
    let mut rng = seeded(0, 0);
    let mut g = c.benchmark_group("train_step");
    g.throughput(Throughput::Elements(1));
    g.sample_size(10);
    g.warm_up_time(Duration::from_secs(3));
    g.measurement_time(Duration::from_secs(20));
    let step_sizes = [
        StepSizes {
            name: "paper_sizes",
            tasks: 10,
            rows: 256,
            context_rows: 100,
            q_hidden: vec![300; 3],
            encoder_hidden: vec![200; 3],
            policy_hidden: vec![300; 3],
        },
        StepSizes {
            name: "quick_sizes",
            tasks: 8,
            rows: 128,
            context_rows: 64,
            q_hidden: vec![128; 2],
            encoder_hidden: vec![64; 2],
            policy_hidden: vec![64; 2],
        },
    ];
    for sz in &step_sizes {
        let sac_cfg = SacConfig {
            q_hidden: sz.q_hidden.clone(),
            ..Default::default()
        };
        let enc_cfg = EncoderConfig {
            hidden: sz.encoder_hidden.clone(),
            embedding_batch_size: sz.context_rows,
            ..Default::default()
        };
        for (env, n, a) in [("cartpole", 4, 1), ("hopper", 11, 3)] {
            let sizes = PolicySizes {
                obs_dim: n,
                action_dim: a,
                latent_dim: 5,
            };
            let batch = StepBatch::synthetic(sz.tasks, sz.rows, sz.context_rows, n, a, 1);
            // The historical name of the first case (PEARL at CartPole's paper sizes) is kept so
            // that earlier reports compare.
            let pearl_name = if env == "cartpole" && sz.name == "paper_sizes" {
                "cartpole_paper_sizes".to_string()
            } else {
                format!("pearl_{env}_{}", sz.name)
            };
            let pearl_cfg = PearlMlpConfig {
                hidden: sz.policy_hidden.clone(),
                ..Default::default()
            };
            let mut policy = pearl_cfg.init(sizes, &mut rng, &dev);
            let mut nets = ValueNets::new(sizes, &sac_cfg, &enc_cfg, &mut rng, &dev);
            let mut sac = Sac::new(&sac_cfg, &enc_cfg, &nets, &policy);
            g.bench_function(pearl_name, |bch| {
                bch.iter_custom(|iters| {
                    in_pool(
                        &pool,
                        || sac.step(&mut policy, &mut nets, &batch, &mut rng, &dev),
                        iters,
                    )
                });
            });
            let mut csp = CspConfig::default().init(sizes, &mut rng, &dev);
            csp.begin_iteration(10);
            let mut nets = ValueNets::new(sizes, &sac_cfg, &enc_cfg, &mut rng, &dev);
            let mut sac = Sac::new(&sac_cfg, &enc_cfg, &nets, &csp);
            g.bench_function(format!("csp_{env}_{}", sz.name), |bch| {
                bch.iter_custom(|iters| {
                    in_pool(
                        &pool,
                        || sac.step(&mut csp, &mut nets, &batch, &mut rng, &dev),
                        iters,
                    )
                });
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
