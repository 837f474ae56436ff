//! Determinism across worker threads: SAC steps at sizes where work is split across the pool's
//! threads (the two critics run side by side, the critic update beside the policy's forward,
//! and 1024 rows x 128 x 128 is above burn's threshold for a parallel product) give the same
//! bytes on every repetition with 2 threads, and the same bytes as with 1 thread: work is split
//! by output, never inside the sum of one element.

use csp_host::nn::rng::seeded;
use csp_host::nn::{NamedValues, Parameters, train_device};
use csp_host::pearl::encoder::EncoderConfig;
use csp_host::policies::csp::CspConfig;
use csp_host::policies::pearl_mlp::PearlMlpConfig;
use csp_host::policies::{PolicySizes, TrainPolicy};
use csp_host::sac::{Sac, SacConfig, StepBatch, ValueNets};

const SIZES: PolicySizes = PolicySizes {
    obs_dim: 4,
    action_dim: 1,
    latent_dim: 5,
};

fn batch() -> StepBatch {
    StepBatch::synthetic(8, 128, 64, SIZES.obs_dim, SIZES.action_dim, 1)
}

/// Every parameter after three steps of `policy` (`pearl` or `csp`) in a pool of `threads`.
fn three_steps(policy: &str, threads: usize) -> (Vec<NamedValues>, Vec<NamedValues>, Vec<f32>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        assert_eq!(rayon::current_num_threads(), threads);
        let dev = train_device();
        let mut rng = seeded(3, 0);
        let sac_cfg = SacConfig {
            q_hidden: vec![128, 128],
            ..Default::default()
        };
        let enc_cfg = EncoderConfig {
            hidden: vec![64, 64],
            embedding_batch_size: 64,
            ..Default::default()
        };
        let mut policy: Box<dyn TrainPolicy> = match policy {
            "pearl" => Box::new(
                PearlMlpConfig {
                    hidden: vec![192, 192],
                    ..Default::default()
                }
                .init(SIZES, &mut rng, &dev),
            ),
            _ => Box::new(CspConfig::default().init(SIZES, &mut rng, &dev)),
        };
        policy.begin_iteration(10);
        let mut nets = ValueNets::new(SIZES, &sac_cfg, &enc_cfg, &mut rng, &dev);
        let mut sac = Sac::new(&sac_cfg, &enc_cfg, &nets, policy.as_ref());
        let b = batch();
        let mut losses = Vec::new();
        for _ in 0..3 {
            let stats = sac.step(policy.as_mut(), &mut nets, &b, &mut rng, &dev);
            losses.extend(stats.terms.iter().map(|(_, v)| *v));
        }
        let mut critics = nets.qf.snapshot();
        critics.extend(nets.encoder.snapshot());
        (policy.snapshot(), critics, losses)
    })
}

fn bits(v: &[NamedValues]) -> Vec<u32> {
    v.iter()
        .flat_map(|p| p.values.iter().map(|x| x.to_bits()))
        .collect()
}

#[test]
fn two_threads_repeat_bit_for_bit_and_match_one_thread() {
    for policy in ["pearl", "csp"] {
        let (p2, q2, l2) = three_steps(policy, 2);
        let (p2b, q2b, l2b) = three_steps(policy, 2);
        assert_eq!(bits(&p2), bits(&p2b), "{policy}: policy, 2 threads twice");
        assert_eq!(bits(&q2), bits(&q2b), "{policy}: critics, 2 threads twice");
        assert_eq!(l2, l2b);
        let (p1, q1, l1) = three_steps(policy, 1);
        assert_eq!(bits(&p1), bits(&p2), "{policy}: policy, 1 vs 2 threads");
        assert_eq!(bits(&q1), bits(&q2), "{policy}: critics, 1 vs 2 threads");
        assert_eq!(l1, l2);
        assert!(l1.iter().all(|v| v.is_finite()));
    }
}
