//! `csp bench`: the paper's Table 1 for every env the project has: FLOPs per step and wall time
//! per step for a batch of simulated robots, for CSP (the compiled bank), PEARL (an MLP on
//! `[s, z]` at the paper's size) and Hyper (the generated primary network only).
//!
//! FLOP conventions (docs/design.md section 14): CSP counts the additions, multiplications and
//! divisions of the compiled formula (transcendental calls reported apart); PEARL counts
//! `300(n+5) + 2*300^2 + 300*A + 900` (the fit of the paper's numbers: the mean head's
//! multiply-adds as one FLOP each, plus 900 element-wise operations); Hyper counts the generated
//! `n -> H -> A` mean path the same way, `H(n + A) + 2H + A`. Times are the median of repeated
//! passes over all robots, each robot with its own observation. CSP runs four ways: per robot
//! through `PolicyRef::act` (exactly what the device runs), and through csp-core's batch API
//! ([`csp_core::batch`]) in exact mode (bit-identical to `act`), in fast mode (vectorised
//! kernels), and in fast mode for a fleet whose robots are spread over all of the bank's
//! contexts. Hyper runs per robot in plain Rust, PEARL as batched matrix products on burn's CPU
//! backend.

use crate::bank::HostBank;
use crate::envs::env_specs;
use crate::nn::rng::{normals, seeded};
use crate::nn::{Mlp, MlpInit, infer_device, tensor2, to_vec};
use crate::policies::PolicySizes;
use crate::policies::hyper::HyperConfig;
use csp_core::EvalError;
use csp_core::batch::{BatchBank, Mode};
use std::time::Instant;

/// The paper's Table 1 ratios (PEARL / CSP, Hyper / CSP FLOPs) for its six tasks, by env name.
pub const PAPER_FLOPS_K: &[(&str, f64, f64, f64)] = &[
    ("Walker2d", 3.11, 189.31, 5.64),
    ("Hopper", 0.51, 186.90, 4.10),
    ("InvDoublePend", 0.039, 186.00, 3.59),
    ("Cartpole", 0.004, 183.90, 1.79),
    ("Lunarlander-g", 0.015, 185.4, 3.08),
    ("Cheetah-vel-ood", 0.53, 190.21, 7.18),
];

/// One row of the table.
#[derive(Clone, Debug)]
pub struct BenchRow {
    /// Env id.
    pub env: String,
    /// CSP FLOPs per step (all action dims), if a bank was given.
    pub csp_flops: Option<f64>,
    /// CSP transcendental calls per step (formula plus the output tanh).
    pub csp_transcendental: Option<f64>,
    /// PEARL FLOPs per step.
    pub pearl_flops: f64,
    /// Hyper FLOPs per step.
    pub hyper_flops: f64,
    /// Milliseconds per step for all robots: CSP (per robot through `act`), PEARL, Hyper.
    pub ms: (Option<f64>, f64, f64),
    /// Milliseconds per step for all robots through the batch API: exact mode, fast mode, and
    /// fast mode with the robots spread over every context of the bank.
    pub batch_ms: Option<BatchMs>,
}

/// CSP through the batch API ([`csp_core::batch`]), milliseconds per step for all robots.
#[derive(Clone, Copy, Debug)]
pub struct BatchMs {
    /// One context, exact mode (bit-identical to `act`).
    pub exact: f64,
    /// One context, fast mode.
    pub fast: f64,
    /// Every context of the bank in turn (robot `i` in context `i mod len`), fast mode.
    pub mixed: f64,
}

/// The batch API's capacity on the host: every program of any bank the host exports (a
/// `HostBank`'s pools of 8192 give at most 8192 terms, two instructions per unit and one per
/// node: 32,768 instructions). A bank made elsewhere whose programs share pool entries can need
/// more; `csp bench` then reports the capacity error.
pub type HostBatch = BatchBank<128, { 1 << 15 }>;

/// Bytes `csp bench` holds for `robots` robots of an env with `n` observations and `a` actions:
/// per robot its observation, latent and MLP input, the PEARL-sized MLP's activations
/// (3 x 300, before and after ReLU), the batch API's transposed copies, contexts and scratch.
pub fn bench_bytes(robots: usize, n: usize, a: usize) -> f64 {
    let per_robot = 4.0 * (3.0 * n as f64 + 2.0 * 5.0 + 2.0 * 900.0 + 2.0 * a as f64) + 24.0;
    robots as f64 * per_robot
}

/// Times the batch API over `robots` robots with observations `obs` (robot-major, as `act`
/// takes them).
fn bench_batch(
    bank: &HostBank,
    obs: &[f32],
    robots: usize,
    reps: usize,
) -> Result<BatchMs, String> {
    // The batch bank (about 700 KB) is built on the stack before it is boxed, more than once in
    // a debug build: give it a thread with room.
    std::thread::scope(|scope| {
        std::thread::Builder::new()
            .name("bench-batch".into())
            .stack_size(64 << 20)
            .spawn_scoped(scope, || bench_batch_on(bank, obs, robots, reps))
            .map_err(|e| format!("spawn: {e}"))?
            .join()
            .map_err(|_| "the batch benchmark panicked".to_string())?
    })
}

fn bench_batch_on(
    bank: &HostBank,
    obs: &[f32],
    robots: usize,
    reps: usize,
) -> Result<BatchMs, String> {
    let batch = Box::new(HostBatch::new(bank).map_err(|e| format!("batch: {e}"))?);
    let (n, a) = (bank.n_obs(), bank.n_actions());
    let mut soa = vec![0.0f32; robots * n];
    for (i, o) in obs.chunks(n).enumerate() {
        for (j, &x) in o.iter().enumerate() {
            soa[j * robots + i] = x;
        }
    }
    let mut out = vec![0.0f32; robots * a];
    let mut status: Vec<Result<(), EvalError>> = vec![Ok(()); robots];
    let mut single = |mode| {
        median_ms(reps, || {
            let r = batch.act(0, std::hint::black_box(&soa), &mut out, &mut status, mode);
            std::hint::black_box((&r, &out));
        })
    };
    let (exact, fast) = (single(Mode::Exact), single(Mode::Fast));
    let ids: Vec<u32> = bank.iter().map(|p| p.context().id).collect();
    let contexts: Vec<u32> = (0..robots).map(|i| ids[i % ids.len()]).collect();
    let mut scratch = vec![0u32; 2 * robots];
    let mixed = median_ms(reps, || {
        let r = batch.act_fleet(
            std::hint::black_box(&contexts),
            &soa,
            &mut out,
            &mut status,
            &mut scratch,
            Mode::Fast,
        );
        std::hint::black_box((&r, &out));
    });
    Ok(BatchMs { exact, fast, mixed })
}

/// PEARL's FLOP count for an env of sizes `n`, `a` (the paper's convention).
pub fn pearl_flops(n: usize, a: usize) -> f64 {
    (300 * (n + 5) + 2 * 300 * 300 + 300 * a + 900) as f64
}

/// Hyper's FLOP count of the generated `n -> h -> a` mean path.
pub fn hyper_flops(n: usize, a: usize, h: usize) -> f64 {
    (h * (n + a) + 2 * h + a) as f64
}

fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

/// Measures one env. `bank` is a CSP bank exported for the env (its first policy is timed and
/// its mean counts over the policies are reported).
pub fn bench_env(
    env: &str,
    bank: Option<&HostBank>,
    robots: usize,
    reps: usize,
) -> Result<BenchRow, String> {
    let spec = env_specs()
        .iter()
        .find(|s| s.id == env)
        .ok_or_else(|| format!("unknown env `{env}`"))?;
    let (n, a, l) = (spec.obs_dim, spec.action_dim, 5);
    let mut rng = seeded(7, 7);
    let obs: Vec<f32> = normals(&mut rng, robots * n)
        .iter()
        .map(|v| v * 0.1)
        .collect();
    let zs: Vec<f32> = normals(&mut rng, robots * l);

    // CSP.
    let (csp_flops, csp_transcendental, csp_ms, batch_ms) = match bank {
        Some(bank) => {
            if bank.n_obs() != n || bank.n_actions() != a {
                return Err(format!(
                    "the bank has {} observations and {} actions; {env} has {n} and {a}",
                    bank.n_obs(),
                    bank.n_actions()
                ));
            }
            let costs: Vec<_> = bank.iter().map(|p| p.total_cost()).collect();
            let k = costs.len().max(1) as f64;
            let flops = costs.iter().map(|c| c.flops() as f64).sum::<f64>() / k;
            let trans = costs
                .iter()
                .map(|c| (c.transcendental + c.squash) as f64)
                .sum::<f64>()
                / k;
            let p = bank.policy(0).ok_or("the bank is empty")?;
            let mut out = vec![0.0f32; a];
            let ms = median_ms(reps, || {
                for o in obs.chunks(n) {
                    let _ = p.act(std::hint::black_box(o), &mut out);
                    std::hint::black_box(&out);
                }
            });
            let batch = bench_batch(bank, &obs, robots, reps)?;
            (Some(flops), Some(trans), Some(ms), Some(batch))
        }
        None => (None, None, None, None),
    };

    // PEARL: the 300x3 MLP on [s, z], all robots in one batched product.
    let device = infer_device();
    let mlp = Mlp::new(
        "pearl",
        &[n + l, 300, 300, 300, 2 * a],
        false,
        MlpInit::POLICY_HEAD,
        &mut rng,
        &device,
    );
    let mut x = Vec::with_capacity(robots * (n + l));
    for (o, z) in obs.chunks(n).zip(zs.chunks(l)) {
        x.extend_from_slice(o);
        x.extend_from_slice(z);
    }
    let pearl_ms = median_ms(reps, || {
        let y = mlp.forward_const(tensor2(x.clone(), robots, n + l, &device));
        std::hint::black_box(to_vec(y));
    });

    // Hyper: each robot's generated primary network (generated once per z, not timed).
    let h = 256;
    let hyper = HyperConfig {
        primary_hidden: h,
        hidden: 256,
        blocks: 2,
    }
    .init(
        PolicySizes {
            obs_dim: n,
            action_dim: a,
            latent_dim: l,
        },
        &mut rng,
        &device,
    );
    // Generating 5000 networks is slow and not what is timed: robots share 16 generated nets.
    let nets: Vec<_> = zs.chunks(l).take(16).map(|z| hyper.generate(z)).collect();
    let hyper_ms = median_ms(reps, || {
        for (i, o) in obs.chunks(n).enumerate() {
            std::hint::black_box(hyper.primary_forward(&nets[i % nets.len()], o));
        }
    });
    Ok(BenchRow {
        env: env.to_string(),
        csp_flops,
        csp_transcendental,
        pearl_flops: pearl_flops(n, a),
        hyper_flops: hyper_flops(n, a, h),
        ms: (csp_ms, pearl_ms, hyper_ms),
        batch_ms,
    })
}

/// The table as Markdown, with the ratios against PEARL and Hyper and the paper's CartPole row.
pub fn markdown(rows: &[BenchRow], robots: usize) -> String {
    let mut s = format!(
        "| env | CSP FLOPs | CSP transc. | PEARL FLOPs | Hyper FLOPs | PEARL/CSP | Hyper/CSP | CSP ms (act) | CSP exact ms | CSP fast ms | CSP mixed ms | ns/robot (fast) | PEARL ms | Hyper ms | PEARL / CSP fast time ({robots} robots) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    );
    let opt =
        |v: Option<f64>, p: usize| v.map(|x| format!("{x:.p$}")).unwrap_or_else(|| "-".into());
    for r in rows {
        let ratio = |x: f64| {
            r.csp_flops
                .filter(|c| *c > 0.0)
                .map(|c| format!("{:.0}x", x / c))
                .unwrap_or_else(|| "-".into())
        };
        let b = |f: fn(&BatchMs) -> f64, p: usize| opt(r.batch_ms.as_ref().map(f), p);
        let ns = r
            .batch_ms
            .map(|b| format!("{:.1}", b.fast * 1e6 / robots as f64))
            .unwrap_or_else(|| "-".into());
        let speedup = r
            .batch_ms
            .filter(|b| b.fast > 0.0)
            .map(|b| format!("{:.0}x", r.ms.1 / b.fast))
            .unwrap_or_else(|| "-".into());
        s.push_str(&format!(
            "| {} | {} | {} | {:.0} | {:.0} | {} | {} | {} | {} | {} | {} | {ns} | {:.3} | {:.3} | {speedup} |\n",
            r.env,
            opt(r.csp_flops, 1),
            opt(r.csp_transcendental, 1),
            r.pearl_flops,
            r.hyper_flops,
            ratio(r.pearl_flops),
            ratio(r.hyper_flops),
            opt(r.ms.0, 4),
            b(|b| b.exact, 4),
            b(|b| b.fast, 4),
            b(|b| b.mixed, 4),
            r.ms.1,
            r.ms.2
        ));
    }
    s.push_str("\nThe paper's Table 1 (FLOPs in thousands, CSP | PEARL | Hyper; ratios PEARL/CSP, Hyper/CSP):\n\n| task | CSP | PEARL | Hyper | PEARL/CSP | Hyper/CSP |\n|---|---:|---:|---:|---:|---:|\n");
    for (name, c, p, h) in PAPER_FLOPS_K {
        s.push_str(&format!(
            "| {name} | {c} | {p} | {h} | {:.0}x | {:.0}x |\n",
            p / c,
            h / c
        ));
    }
    s
}

/// The table as CSV.
pub fn csv(rows: &[BenchRow]) -> String {
    let mut s = String::from(
        "env,csp_flops,csp_transcendental,pearl_flops,hyper_flops,csp_ms,pearl_ms,hyper_ms,csp_exact_ms,csp_fast_ms,csp_mixed_ms\n",
    );
    let o = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
    for r in rows {
        let b = |f: fn(&BatchMs) -> f64| o(r.batch_ms.as_ref().map(f));
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            r.env,
            o(r.csp_flops),
            o(r.csp_transcendental),
            r.pearl_flops,
            r.hyper_flops,
            o(r.ms.0),
            r.ms.1,
            r.ms.2,
            b(|b| b.exact),
            b(|b| b.fast),
            b(|b| b.mixed)
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pearl_flops_match_the_paper() {
        // Cartpole 183.90k (n 4, A 1), Lunar 185.4k (8, 2), IDP 186.00k (11, 1).
        assert_eq!(pearl_flops(4, 1), 183_900.0);
        assert_eq!(pearl_flops(8, 2), 185_400.0);
        assert_eq!(pearl_flops(11, 1), 186_000.0);
    }
}
