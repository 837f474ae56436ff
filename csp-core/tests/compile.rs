//! Compilation, formulas and cost counts against hand-computed values.

use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::compile::selected_paths;
use csp_core::cost::Cost;
use csp_core::dense::evaluate;
use csp_test_kit::{Net, SplitMix, random_net};

const NAMES: [&str; 4] = ["x", "x_dot", "theta", "theta_dot"];

fn ctx(id: u32) -> Context {
    Context {
        id,
        values: heapless::Vec::new(),
    }
}

fn cartpole_net(arch: &Arch, c1: f32, c2: f32, b: f32) -> Net {
    let mut net = Net::zeros(arch);
    net.set(arch, 6, 0, 2, c1);
    net.set(arch, 6, 0, 3, c2);
    net.b[38] = b;
    net
}

#[test]
fn cartpole_form_compiles_to_exactly_that_formula() {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut net = cartpole_net(&arch, 1.25, 0.375, -0.0625);
    // Dead branches: a mul with no live input (bias only) and a weight from it to the output.
    net.b[0] = 2.0;
    net.b[1] = 3.0;
    net.set(&arch, 1, 0, 4, 5.0); // layer-2 mul reads the constant layer-1 mul; never reaches output
    let mut bank = PolicyBank::<4, 64>::new(arch, 1).unwrap();
    bank.push_compiled(&arch, ctx(1), &[net.params()], &[ActionMap::UNIT])
        .unwrap();
    let p = bank.select(1).unwrap();
    assert_eq!(
        p.expression(0, &NAMES).unwrap().to_string(),
        "tanh(1.250*theta + 0.3750*theta_dot - 0.06250)"
    );
    assert_eq!(
        p.raw_expression(0, &NAMES).unwrap().to_string(),
        "1.250*theta + 0.3750*theta_dot - 0.06250"
    );
    assert_eq!(
        p.cost(0).unwrap(),
        Cost {
            adds: 2,
            muls: 2,
            divs: 0,
            transcendental: 0,
            squash: 1
        }
    );
    assert_eq!(p.cost(0).unwrap().flops(), 4);
    assert_eq!(p.selected_paths(0), Some(2));
    assert_eq!(selected_paths(&arch, &net.m).unwrap(), 2);
    assert_eq!(bank.pool_usage(), (1, 0, 1, 2));
    for obs in [[0.1f32, -0.3, 0.05, 0.2], [0.0, 0.0, -0.2, 1.5]] {
        let expr = (0.0 + 1.25 * obs[2] + 0.375 * obs[3]) + -0.0625;
        let mut e = [0.0f32];
        p.expressions(&obs, &mut e).unwrap();
        assert_eq!(e[0], expr);
        assert_eq!(evaluate(&arch, &net.params(), &obs).unwrap(), expr);
        let mut a = [0.0f32];
        p.act(&obs, &mut a).unwrap();
        assert_eq!(a[0], ActionMap::UNIT.apply(libm::tanhf(expr)));
    }
}

#[test]
fn constant_branch_folds_and_keeps_bits() {
    // out = 2*theta + 3*cos(b4) + 0.5*x  where cos(b4) depends on no input: a constant term
    // between two live terms keeps its place in the sum.
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut net = Net::zeros(&arch);
    net.set(&arch, 6, 0, 0, 0.5); // x
    net.set(&arch, 6, 0, 2, 2.0); // theta
    let cos_slot = 4 + 9 + 5; // layer 4's first cos
    net.set(&arch, 6, 0, cos_slot, 3.0);
    net.b[18 + 5] = 0.7; // cos unit bias
    let mut bank = PolicyBank::<4, 64>::new(arch, 1).unwrap();
    bank.push_compiled(&arch, ctx(0), &[net.params()], &[ActionMap::UNIT])
        .unwrap();
    let p = bank.policy(0).unwrap();
    let c = 3.0 * libm::cosf(0.7);
    assert_eq!(
        p.raw_expression(0, &NAMES).unwrap().to_string(),
        "0.5000*x + 2.000*theta + 2.295"
    );
    assert_eq!(p.selected_paths(0), Some(2));
    // The folded constant is one summand of the printed formula: 2 multiplications, 2 additions.
    let cost = p.cost(0).unwrap();
    assert_eq!(
        (cost.adds, cost.muls, cost.divs, cost.flops()),
        (2, 2, 0, 4)
    );
    let obs = [0.3f32, 0.0, -0.1, 0.0];
    let mut e = [0.0f32];
    p.expressions(&obs, &mut e).unwrap();
    assert_eq!(e[0], evaluate(&arch, &net.params(), &obs).unwrap());
    assert_eq!(e[0], ((0.0 + 0.5 * obs[0]) + 2.0 * obs[2]) + c);
}

#[test]
fn safe_forms_print_under_their_names() {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut net = Net::zeros(&arch);
    net.set(&arch, 2, 0, 0, 1.0); // div numerator x
    net.set(&arch, 2, 1, 2, 1.0); // denominator theta
    net.set(&arch, 6, 0, 4 + 6, 1.0); // output reads div #0
    let mut bank = PolicyBank::<4, 64>::new(arch, 1).unwrap();
    bank.push_compiled(
        &arch,
        ctx(0),
        &[net.params()],
        &[ActionMap {
            low: -2.0,
            high: 2.0,
        }],
    )
    .unwrap();
    let p = bank.policy(0).unwrap();
    assert_eq!(
        p.expression(0, &NAMES).unwrap().to_string(),
        "box[-2.000, 2.000](tanh(1.000*sdiv(1.000*x, 1.000*theta)))"
    );
    // As printed: three multiplications by 1.000, one division, no addition.
    let c = p.cost(0).unwrap();
    assert_eq!((c.adds, c.muls, c.divs), (0, 3, 1));
    let mut a = [0.0f32];
    p.act(&[1.0, 0.0, 0.001, 0.0], &mut a).unwrap();
    assert_eq!(a[0], 0.0, "denominator below 0.01 gives 0, tanh(0) = 0");
}

#[test]
fn compiled_equals_dense_on_random_networks() {
    // Bit-identical: the compiled program sums the same terms in the same order.
    let mut rng = SplitMix(42);
    let mut checked = 0;
    for kind in ArchKind::ALL {
        for n in [1usize, 4, 11, 20] {
            let arch = Arch::new(kind, n).unwrap();
            for density in [0.002f32, 0.01, 0.05, 0.3] {
                let net = random_net(&arch, &mut rng, density, 2.0);
                let mut bank = PolicyBank::<2, 4096>::new(arch, 1).unwrap();
                bank.push_compiled(&arch, ctx(0), &[net.params()], &[ActionMap::UNIT])
                    .unwrap();
                let p = bank.policy(0).unwrap();
                assert_eq!(
                    p.selected_paths(0).unwrap(),
                    selected_paths(&arch, &net.m).unwrap()
                );
                for _ in 0..20 {
                    let obs: Vec<f32> = (0..n).map(|_| rng.uniform_f32(-3.0, 3.0)).collect();
                    let dense = evaluate(&arch, &net.params(), &obs).unwrap();
                    let mut e = [0.0f32];
                    p.expressions(&obs, &mut e).unwrap();
                    assert_eq!(
                        e[0].to_bits(),
                        dense.to_bits(),
                        "{kind:?} n={n} density={density}: {} vs {dense}",
                        e[0]
                    );
                    checked += 1;
                }
            }
        }
    }
    assert_eq!(checked, 6 * 4 * 4 * 20);
}

#[test]
fn cost_counts_the_operations_the_formula_prints() {
    // The counts are those of the printed formula in its definitions form (every node once):
    // each binary + or - is an addition, each * a multiplication, smul a multiplication, sdiv a
    // division, and ifelse's sigmoid blend 3 additions, 2 multiplications and 1 division.
    let mut rng = SplitMix(99);
    let mut checked = 0;
    for kind in ArchKind::ALL {
        for n in [1usize, 4, 9] {
            let arch = Arch::new(kind, n).unwrap();
            for density in [0.005f32, 0.02, 0.1, 0.4] {
                let mut net = random_net(&arch, &mut rng, density, 2.0);
                // Some zero biases, so that units without a printed constant occur too.
                for b in net.b.iter_mut().step_by(3) {
                    *b = 0.0;
                }
                let mut bank = PolicyBank::<2, 4096>::new(arch, 1).unwrap();
                bank.push_compiled(&arch, ctx(0), &[net.params()], &[ActionMap::UNIT])
                    .unwrap();
                let p = bank.policy(0).unwrap();
                let f = p.definitions(0, &NAMES).unwrap().to_string();
                let count = |s: &str| f.matches(s).count() as u32;
                let ifelse = count("ifelse(");
                let c = p.cost(0).unwrap();
                assert_eq!(
                    (c.adds, c.muls, c.divs),
                    (
                        count(" + ") + count(" - ") + 3 * ifelse,
                        count("*") + count("smul(") + 2 * ifelse,
                        count("sdiv(") + ifelse
                    ),
                    "{kind:?} n={n} density={density}: {f}"
                );
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 6 * 3 * 4);
}

#[test]
fn capacity_errors_leave_the_bank_unchanged() {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut rng = SplitMix(7);
    let big = random_net(&arch, &mut rng, 0.5, 1.0);
    let small = cartpole_net(&arch, 1.0, 1.0, 0.0);
    let mut bank = PolicyBank::<2, 16>::new(arch, 1).unwrap();
    bank.push_compiled(&arch, ctx(0), &[small.params()], &[ActionMap::UNIT])
        .unwrap();
    let before = bank.pool_usage();
    let err = bank
        .push_compiled(&arch, ctx(1), &[big.params()], &[ActionMap::UNIT])
        .unwrap_err();
    assert!(matches!(err, csp_core::CompileError::Capacity(_)));
    assert_eq!(bank.pool_usage(), before);
    assert_eq!(bank.len(), 1);
    bank.push_compiled(&arch, ctx(2), &[small.params()], &[ActionMap::UNIT])
        .unwrap();
    assert!(matches!(
        bank.push_compiled(&arch, ctx(3), &[small.params()], &[ActionMap::UNIT]),
        Err(csp_core::CompileError::Capacity(
            csp_core::CapacityError::Policies
        ))
    ));
    // A NaN weight is refused too.
    let mut nan = cartpole_net(&arch, 1.0, 1.0, 0.0);
    nan.w[0] = f32::NAN;
    let mut bank = PolicyBank::<2, 16>::new(arch, 1).unwrap();
    assert_eq!(
        bank.push_compiled(&arch, ctx(0), &[nan.params()], &[ActionMap::UNIT]),
        Err(csp_core::CompileError::NonFinite)
    );
    assert!(bank.is_empty());
}

#[test]
fn context_switching_selects_by_id() {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let mut bank = PolicyBank::<4, 64>::new(arch, 1).unwrap();
    for (id, c1) in [(10u32, 1.0f32), (20, 2.0), (30, 3.0)] {
        let net = cartpole_net(&arch, c1, 0.0, 0.0);
        bank.push_compiled(&arch, ctx(id), &[net.params()], &[ActionMap::UNIT])
            .unwrap();
    }
    let obs = [0.0, 0.0, 0.1, 0.0];
    for (id, c1) in [(20u32, 2.0f32), (10, 1.0), (30, 3.0), (20, 2.0)] {
        let mut e = [0.0f32];
        bank.select(id).unwrap().expressions(&obs, &mut e).unwrap();
        assert_eq!(e[0], (0.0 + c1 * 0.1) + 0.0);
    }
    assert_eq!(
        bank.select(99).map(|p| p.index()),
        Err(csp_core::EvalError::NoSuchPolicy)
    );
    let mut a = [0.0f32];
    assert_eq!(
        bank.select(10)
            .unwrap()
            .act(&[0.0, f32::INFINITY, 0.0, 0.0], &mut a),
        Err(csp_core::EvalError::NonFiniteObservation { index: 1 })
    );
    assert_eq!(
        bank.select(10).unwrap().act(&[0.0; 3], &mut a),
        Err(csp_core::EvalError::ObservationLength)
    );
}

#[test]
fn dense_formulas_print_as_definitions_not_exponential_inlines() {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let net = random_net(&arch, &mut SplitMix(11), 0.9, 1.0);
    let mut bank = PolicyBank::<1, 2048>::new(arch, 1).unwrap();
    bank.push_compiled(&arch, ctx(0), &[net.params()], &[ActionMap::UNIT])
        .unwrap();
    let text = bank
        .policy(0)
        .unwrap()
        .expression(0, &NAMES)
        .unwrap()
        .to_string();
    assert!(text.starts_with("n0 = "), "{}", &text[..80]);
    assert!(text.contains("; tanh("));
    // Linear in the program size: every term printed once.
    assert!(
        text.len() < 40 * bank.pool_usage().3 + 2000,
        "{} bytes",
        text.len()
    );
    // A small formula stays inline.
    let small = cartpole_net(&arch, 1.0, 2.0, 0.0);
    let mut bank = PolicyBank::<1, 64>::new(arch, 1).unwrap();
    bank.push_compiled(&arch, ctx(0), &[small.params()], &[ActionMap::UNIT])
        .unwrap();
    let text = bank
        .policy(0)
        .unwrap()
        .expression(0, &NAMES)
        .unwrap()
        .to_string();
    assert!(!text.contains("n0"), "{text}");
}

#[test]
fn valid_edges_agree_with_the_path_count_and_the_compiled_terms() {
    let mut rng = SplitMix(5);
    for kind in ArchKind::ALL {
        let arch = Arch::new(kind, 6).unwrap();
        for density in [0.01f32, 0.05, 0.2] {
            let net = random_net(&arch, &mut rng, density, 1.0);
            let mut flags = vec![false; arch.num_weights()];
            let n = csp_core::compile::valid_edges(&arch, &net.m, &mut flags).unwrap();
            assert_eq!(n, selected_paths(&arch, &net.m).unwrap());
            assert_eq!(n, flags.iter().filter(|f| **f).count());
            assert!(flags.iter().zip(&net.m).all(|(f, m)| !f || *m));
        }
    }
}

#[test]
fn hostile_observations_give_errors_and_leave_the_action_untouched() {
    use csp_core::EvalError;
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let net = cartpole_net(&arch, 2.0, 2.0, 0.0);
    let mut bank = PolicyBank::<4, 64>::new(arch, 1).unwrap();
    bank.push_compiled(&arch, ctx(1), &[net.params()], &[ActionMap::UNIT])
        .unwrap();
    let p = bank.select(1).unwrap();
    let mut a = [0.5f32];
    for (i, bad) in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY]
        .into_iter()
        .enumerate()
    {
        let mut obs = [0.0f32; 4];
        obs[i] = bad;
        assert_eq!(
            p.act(&obs, &mut a),
            Err(EvalError::NonFiniteObservation { index: i as u16 })
        );
    }
    // 2*3e38 overflows to +inf: tanh saturates, the action is the box's edge.
    p.act(&[0.0, 0.0, 3e38, 0.0], &mut a).unwrap();
    assert_eq!(a, [1.0]);
    p.act(&[0.0, 0.0, -3e38, 1.0], &mut a).unwrap();
    assert_eq!(a, [-1.0]);
    // inf + (-inf) is NaN inside the formula: an error, never a NaN action.
    a = [0.5];
    assert_eq!(
        p.act(&[0.0, 0.0, 3e38, -3e38], &mut a),
        Err(EvalError::NonFiniteAction { dim: 0 })
    );
    assert_eq!(a, [0.5], "out untouched on an error");
    assert_eq!(p.act(&[0.0; 3], &mut a), Err(EvalError::ObservationLength));
    assert_eq!(
        p.act(&[0.0; 4], &mut [0.0; 2]),
        Err(EvalError::OutputLength)
    );
}
