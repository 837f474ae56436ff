//! The batch API against `PolicyRef::act`: exact mode bit for bit and error for error on random
//! banks of every architecture, fast mode within the kernels' bound, fleets in mixed contexts.

use csp_core::EvalError;
use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::batch::{BatchBank, LANES, Mode};
use csp_test_kit::{SplitMix, random_net};

type Bank = PolicyBank<8, 8192>;
type Batch = BatchBank<8, 65536>;

fn ctx(id: u32) -> Context {
    Context {
        id,
        values: heapless::Vec::new(),
    }
}

/// A bank of `policies` random policies of `kind` with `n` observations and `a` actions (boxes
/// [-1, 1] and [0, 3] alternating).
fn random_bank(
    kind: ArchKind,
    n: usize,
    a: usize,
    policies: usize,
    density: f32,
    rng: &mut SplitMix,
) -> Box<Bank> {
    let arch = Arch::new(kind, n).unwrap();
    let mut bank = Box::new(Bank::new(arch, a).unwrap());
    let maps = alternating_maps(a);
    for p in 0..policies {
        let nets: Vec<_> = (0..a)
            .map(|_| random_net(&arch, rng, density, 2.0))
            .collect();
        let params: Vec<_> = nets.iter().map(|n| n.params()).collect();
        bank.push_compiled(&arch, ctx(100 + p as u32 * 3), &params, &maps)
            .unwrap();
    }
    bank
}

/// The action boxes of `a` dimensions: [-1, 1] and [0, 3] alternating.
fn alternating_maps(a: usize) -> Vec<ActionMap> {
    (0..a)
        .map(|d| {
            if d % 2 == 0 {
                ActionMap::UNIT
            } else {
                ActionMap {
                    low: 0.0,
                    high: 3.0,
                }
            }
        })
        .collect()
}

/// Observations of `robots` robots (row `i` is robot `i`): ordinary values with, every few
/// robots, a huge, NaN or infinite one.
fn observations(n: usize, robots: usize, rng: &mut SplitMix) -> Vec<Vec<f32>> {
    (0..robots)
        .map(|i| {
            let mut o: Vec<f32> = (0..n).map(|_| rng.uniform_f32(-3.0, 3.0)).collect();
            let j = i % n;
            match i % 11 {
                3 => o[j] = 3e38,
                5 => o[j] = -1e30,
                7 => o[j] = f32::NAN,
                9 => o[j] = f32::INFINITY,
                _ => {}
            }
            o
        })
        .collect()
}

fn soa(rows: &[Vec<f32>]) -> Vec<f32> {
    let (robots, n) = (rows.len(), rows[0].len());
    let mut v = vec![0.0; robots * n];
    for (i, r) in rows.iter().enumerate() {
        for (j, &x) in r.iter().enumerate() {
            v[j * robots + i] = x;
        }
    }
    v
}

/// What `act` gives robot by robot: the action bits (out untouched on error) and the status.
fn per_robot(
    bank: &Bank,
    index: usize,
    rows: &[Vec<f32>],
    fill: f32,
) -> (Vec<Vec<u32>>, Vec<Result<(), EvalError>>) {
    let p = bank.policy(index).unwrap();
    let a = bank.n_actions();
    rows.iter()
        .map(|o| {
            let mut out = vec![fill; a];
            let r = p.act(o, &mut out);
            (out.iter().map(|v| v.to_bits()).collect(), r)
        })
        .unzip()
}

fn batch_result(out: &[f32], robots: usize, a: usize) -> Vec<Vec<u32>> {
    (0..robots)
        .map(|i| (0..a).map(|d| out[d * robots + i].to_bits()).collect())
        .collect()
}

#[test]
fn exact_mode_is_act_bit_for_bit_on_every_architecture() {
    let mut rng = SplitMix(2024);
    let mut robots_checked = 0;
    let mut errors_seen = 0;
    for kind in ArchKind::ALL {
        for (n, a) in [(4, 1), (11, 3), (17, 6)] {
            for density in [0.01f32, 0.05, 0.3] {
                let bank = random_bank(kind, n, a, 2, density, &mut rng);
                let batch = Batch::new(&*bank).unwrap();
                // Not a multiple of the block: the last block is partial.
                let robots = 3 * LANES + 5;
                let rows = observations(n, robots, &mut rng);
                let obs = soa(&rows);
                for index in 0..bank.len() {
                    let (want, want_status) = per_robot(&bank, index, &rows, 7.0);
                    let mut out = vec![7.0f32; a * robots];
                    let mut status = vec![Ok(()); robots];
                    batch
                        .act(index, &obs, &mut out, &mut status, Mode::Exact)
                        .unwrap();
                    assert_eq!(status, want_status, "{kind:?} n={n} a={a} d={density}");
                    assert_eq!(
                        batch_result(&out, robots, a),
                        want,
                        "{kind:?} n={n} a={a} d={density}"
                    );
                    robots_checked += robots;
                    errors_seen += status.iter().filter(|s| s.is_err()).count();
                }
            }
        }
    }
    assert_eq!(robots_checked, 6 * 3 * 3 * 2 * (3 * LANES + 5));
    assert!(errors_seen > robots_checked / 10, "errors were exercised");
}

#[test]
fn fast_mode_stays_within_the_kernels_error() {
    let mut rng = SplitMix(77);
    let mut worst = 0.0f32;
    for kind in ArchKind::ALL {
        let bank = random_bank(kind, 4, 1, 1, 0.02, &mut rng);
        let batch = Batch::new(&*bank).unwrap();
        let robots = 200;
        let rows: Vec<Vec<f32>> = (0..robots)
            .map(|_| (0..4).map(|_| rng.uniform_f32(-0.5, 0.5)).collect())
            .collect();
        let obs = soa(&rows);
        let (mut exact, mut fast) = (vec![0.0f32; robots], vec![0.0f32; robots]);
        let mut status = vec![Ok(()); robots];
        batch
            .act(0, &obs, &mut exact, &mut status, Mode::Exact)
            .unwrap();
        assert!(status.iter().all(|s| s.is_ok()));
        batch
            .act(0, &obs, &mut fast, &mut status, Mode::Fast)
            .unwrap();
        assert!(status.iter().all(|s| s.is_ok()));
        for (e, f) in exact.iter().zip(&fast) {
            worst = worst.max((e - f).abs());
        }
    }
    // Small random networks compose a few kernels: the action moves by a few bounds at most.
    assert!(worst < 1e-4, "worst action difference {worst:e}");
}

#[test]
fn a_fleet_in_mixed_contexts_acts_as_each_robots_policy() {
    let mut rng = SplitMix(5);
    let bank = random_bank(ArchKind::Arranged0, 4, 2, 6, 0.05, &mut rng);
    let batch = Batch::new(&*bank).unwrap();
    let robots = 1000;
    let rows = observations(4, robots, &mut rng);
    let obs = soa(&rows);
    // Every context, an unknown one, in a scrambled order.
    let ids: Vec<u32> = bank.iter().map(|p| p.context().id).collect();
    let contexts: Vec<u32> = (0..robots)
        .map(|i| {
            if i % 97 == 13 {
                9999
            } else {
                ids[(i * 7 + i / 5) % ids.len()]
            }
        })
        .collect();
    let mut out = vec![7.0f32; 2 * robots];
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
        .unwrap();
    let got = batch_result(&out, robots, 2);
    for (i, (row, &c)) in rows.iter().zip(&contexts).enumerate() {
        match bank.select(c) {
            Ok(p) => {
                let mut a = [7.0f32; 2];
                let r = p.act(row, &mut a);
                assert_eq!(status[i], r, "robot {i}");
                assert_eq!(got[i], a.map(f32::to_bits).to_vec(), "robot {i}");
            }
            Err(e) => {
                assert_eq!(status[i], Err(e), "robot {i}");
                assert_eq!(got[i], vec![7.0f32.to_bits(); 2], "robot {i} untouched");
            }
        }
    }
    // Fast mode groups the same way.
    batch
        .act_fleet(
            &contexts,
            &obs,
            &mut out,
            &mut status,
            &mut scratch,
            Mode::Fast,
        )
        .unwrap();
    assert_eq!(status.iter().filter(|s| s.is_err()).count(), {
        let mut st = vec![Ok(()); robots];
        batch
            .act_fleet(
                &contexts,
                &obs,
                &mut out,
                &mut st,
                &mut scratch,
                Mode::Exact,
            )
            .unwrap();
        st.iter().filter(|s| s.is_err()).count()
    });
}

#[test]
fn wrong_shapes_are_errors_of_the_call() {
    let mut rng = SplitMix(1);
    let bank = random_bank(ArchKind::Arranged0, 4, 1, 1, 0.05, &mut rng);
    let batch = Batch::new(&*bank).unwrap();
    let mut out = vec![0.0f32; 10];
    let mut status = vec![Ok(()); 10];
    assert_eq!(
        batch.act(0, &[0.0; 39], &mut out, &mut status, Mode::Exact),
        Err(EvalError::ObservationLength)
    );
    assert_eq!(
        batch.act(0, &[0.0; 40], &mut out[..9], &mut status, Mode::Exact),
        Err(EvalError::OutputLength)
    );
    assert_eq!(
        batch.act(1, &[0.0; 40], &mut out, &mut status, Mode::Exact),
        Err(EvalError::NoSuchPolicy)
    );
    let mut scratch = [0u32; 19];
    assert_eq!(
        batch.act_fleet(
            &[100; 10],
            &[0.0; 40],
            &mut out,
            &mut status,
            &mut scratch,
            Mode::Exact
        ),
        Err(EvalError::OutputLength)
    );
    // Capacity: too few instructions is a capacity error, not a panic.
    assert!(BatchBank::<8, 1>::new(&*bank).is_err());
    assert!(BatchBank::<0, 4096>::new(&*bank).is_err());
}

/// The worst `|fast - exact|` action difference of every committed bank's policies on `robots`
/// random observations (uniform in +-1 per value, a closed loop's range and beyond).
fn committed_banks_worst_fast_error(robots: usize) -> Vec<(&'static str, f32)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../csp-embedded/banks/");
    let mut rng = SplitMix(0xFA57);
    let mut worst = Vec::new();
    for name in [
        "trained-cartpole.bin",
        "handmade.bin",
        "operators.bin",
        "capacity.bin",
    ] {
        let blob = std::fs::read(format!("{dir}{name}")).unwrap();
        let bank = Box::new(PolicyBank::<16, 8192>::decode(&blob).unwrap());
        let batch = Box::new(BatchBank::<16, 65536>::new(&*bank).unwrap());
        let n = bank.n_obs();
        let a = bank.n_actions();
        let chunk = 4096.min(robots);
        let (mut exact, mut fast) = (vec![0.0f32; a * chunk], vec![0.0f32; a * chunk]);
        let (mut se, mut sf) = (vec![Ok(()); chunk], vec![Ok(()); chunk]);
        let mut w = 0.0f32;
        for index in 0..bank.len() {
            let mut done = 0;
            while done < robots {
                let obs: Vec<f32> = (0..n * chunk).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
                batch
                    .act(index, &obs, &mut exact, &mut se, Mode::Exact)
                    .unwrap();
                batch
                    .act(index, &obs, &mut fast, &mut sf, Mode::Fast)
                    .unwrap();
                for i in 0..chunk {
                    if se[i].is_ok() && sf[i].is_ok() {
                        for d in 0..a {
                            w = w.max((exact[d * chunk + i] - fast[d * chunk + i]).abs());
                        }
                    }
                }
                done += chunk;
            }
        }
        worst.push((name, w));
    }
    worst
}

#[test]
fn fast_mode_moves_the_committed_banks_actions_by_little() {
    for (name, w) in committed_banks_worst_fast_error(8192) {
        assert!(w < 1e-5, "{name}: worst action difference {w:e}");
    }
}

#[test]
#[ignore = "1 million observations per policy of every committed bank: a minute in release"]
fn fast_mode_error_on_the_committed_banks_report() {
    for (name, w) in committed_banks_worst_fast_error(1 << 20) {
        println!(
            "{name}: worst |fast - exact| action difference {w:e} over 2^20 observations per policy"
        );
    }
}

#[test]
fn a_fleet_of_one_shape_reads_each_robots_own_numbers() {
    // Every policy with the same mask and different weights: one shape, so the fleet runs in
    // robot order with per-lane numbers. Unknown contexts are sprinkled in.
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut rng = SplitMix(31);
    let template = random_net(&arch, &mut rng, 0.04, 2.0);
    let mut bank = Box::new(Bank::new(arch, 1).unwrap());
    for p in 0..6u32 {
        let mut net = random_net(&arch, &mut rng, 0.04, 2.0);
        net.m.clone_from(&template.m);
        bank.push_compiled(&arch, ctx(40 + p), &[net.params()], &[ActionMap::UNIT])
            .unwrap();
    }
    let batch = Batch::new(&*bank).unwrap();
    assert!((0..6).all(|p| batch.shape_of(p) == Some(0)), "one shape");
    for robots in [1000, 3 * LANES + 7] {
        let rows = observations(4, robots, &mut rng);
        let obs = soa(&rows);
        for unknown_every in [0usize, 37] {
            let contexts: Vec<u32> = (0..robots)
                .map(|i| {
                    if unknown_every > 0 && i % unknown_every == 5 {
                        7
                    } else {
                        40 + (i % 6) as u32
                    }
                })
                .collect();
            for mode in [Mode::Exact, Mode::Fast] {
                let mut out = vec![7.0f32; robots];
                let mut status = vec![Ok(()); robots];
                let mut scratch = vec![0u32; 2 * robots];
                batch
                    .act_fleet(&contexts, &obs, &mut out, &mut status, &mut scratch, mode)
                    .unwrap();
                for (i, (row, &c)) in rows.iter().zip(&contexts).enumerate() {
                    let mut a = [7.0f32];
                    let r = bank.select(c).and_then(|p| p.act(row, &mut a));
                    assert_eq!(status[i], r, "robot {i} {mode:?}");
                    if mode == Mode::Exact {
                        assert_eq!(out[i].to_bits(), a[0].to_bits(), "robot {i}");
                    } else if r.is_ok() {
                        assert!((out[i] - a[0]).abs() < 1e-4, "robot {i}");
                    } else {
                        assert_eq!(out[i], 7.0, "robot {i} untouched");
                    }
                }
            }
        }
    }
}

#[test]
fn the_trained_banks_fleet_is_one_padded_shape_and_bit_exact() {
    // Its ten policies differ in how many folded constants they sum (0, 1 or 2): one shape,
    // the constants padded with -0.0, every robot still bit-identical to `act`.
    let blob = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../csp-embedded/banks/trained-cartpole.bin"
    ))
    .unwrap();
    let bank = Box::new(PolicyBank::<16, 8192>::decode(&blob).unwrap());
    let batch = Box::new(BatchBank::<16, 65536>::new(&*bank).unwrap());
    assert!((0..bank.len()).all(|p| batch.shape_of(p) == Some(0)));
    let mut rng = SplitMix(43);
    let robots = 2000;
    let rows = observations(4, robots, &mut rng);
    let obs = soa(&rows);
    let ids: Vec<u32> = bank.iter().map(|p| p.context().id).collect();
    let contexts: Vec<u32> = (0..robots)
        .map(|i| ids[(i * 3 + i / 7) % ids.len()])
        .collect();
    let mut out = vec![7.0f32; robots];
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
        .unwrap();
    for (i, (row, &c)) in rows.iter().zip(&contexts).enumerate() {
        let mut a = [7.0f32];
        let r = bank.select(c).unwrap().act(row, &mut a);
        assert_eq!(status[i], r, "robot {i}");
        assert_eq!(out[i].to_bits(), a[0].to_bits(), "robot {i}");
    }
}

/// Banks of affine policies (no operator nodes; the device's dense form), alone and as a
/// one-shape fleet (every policy with the same mask): bit for bit and error for error what
/// `act` gives each robot, with hostile observations in some blocks and not in others.
#[test]
fn affine_policies_alone_and_as_a_one_shape_fleet_are_act_bit_for_bit() {
    let mut rng = SplitMix(77);
    for (n, a) in [(4, 1), (11, 3), (17, 6)] {
        let arch = Arch::new(ArchKind::Arranged0, n).unwrap();
        // The output unit's first `n` inputs are the observations: paths only there.
        let obs_weights: Vec<usize> = arch.output_layer().weight_row(0).take(n).collect();
        let masks: Vec<Vec<bool>> = (0..a)
            .map(|_| {
                let mut m = vec![false; arch.num_weights()];
                for &i in &obs_weights {
                    m[i] = rng.bernoulli(0.7);
                }
                m
            })
            .collect();
        let maps = alternating_maps(a);
        let mut bank = Box::new(Bank::new(arch, a).unwrap());
        for p in 0..5u32 {
            let nets: Vec<_> = masks
                .iter()
                .map(|m| {
                    let mut net = random_net(&arch, &mut rng, 1.0, 2.0);
                    net.m.copy_from_slice(m);
                    net
                })
                .collect();
            let params: Vec<_> = nets.iter().map(|n| n.params()).collect();
            bank.push_compiled(&arch, ctx(20 + p), &params, &maps)
                .unwrap();
        }
        let batch = Batch::new(&*bank).unwrap();
        assert!(
            (0..bank.len()).all(|p| batch.shape_of(p) == Some(0)),
            "one shape, so the fleet takes the one-shape path"
        );
        let robots = 4 * LANES + 9;
        // Hostile values only in the first and last blocks: the others are all good.
        let mut rows = observations(n, robots, &mut rng);
        for r in rows.iter_mut().take(3 * LANES).skip(LANES) {
            r.iter_mut().for_each(|x| *x = x.clamp(-3.0, 3.0) * 0.5);
        }
        let obs = soa(&rows);
        for index in 0..bank.len() {
            let (want, want_status) = per_robot(&bank, index, &rows, 7.0);
            let mut out = vec![7.0f32; a * robots];
            let mut status = vec![Ok(()); robots];
            batch
                .act(index, &obs, &mut out, &mut status, Mode::Exact)
                .unwrap();
            assert_eq!(status, want_status, "n={n} policy {index}");
            assert_eq!(batch_result(&out, robots, a), want, "n={n} policy {index}");
        }
        let contexts: Vec<u32> = (0..robots).map(|i| 20 + (i * 7 % 5) as u32).collect();
        let mut out = vec![7.0f32; a * robots];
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
            .unwrap();
        let got = batch_result(&out, robots, a);
        for i in 0..robots {
            let (w, s) = per_robot(&bank, (contexts[i] - 20) as usize, &rows[i..=i], 7.0);
            assert_eq!(status[i], s[0], "n={n} robot {i}");
            assert_eq!(got[i], w[0], "n={n} robot {i}");
        }
    }
}
