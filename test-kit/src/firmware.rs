//! The firmware's fixtures and golden vectors (what `csp-tools`' `make-firmware-bank` writes), and
//! the CartPole closed loop they record, for the workspace's end-to-end tests.
//!
//! Two kinds of firmware fixtures are made here:
//!
//! - [`generate`]: the committed default fixtures of `csp-embedded`, a bank of CartPole policies
//!   made in code (`banks/handmade.bin`) and its golden vectors (`banks/handmade.golden.rs`). Every
//!   policy has the form `tanh(c1*theta + c2*theta_dot + b)` inside the full arch-0 network for
//!   CartPole (n = 4: 535 masked weights, 39 biases), plus an inert dead branch (a layer-1
//!   product of `x` and `x_dot` that nothing downstream reads), so compilation has something to
//!   drop. One policy per `cartpole-fl-ood` context (force_mag, pole half-length); the
//!   coefficients below were found by [`search`] with csp-core's own plant and are checked here:
//!   each policy keeps the pole up for [`STEPS`] steps in its context from every one of
//!   [`CHECK_STARTS`] initial states. Their golden vectors carry the dense networks and the
//!   coefficients, and `must_balance: true`.
//! - [`golden_for`]: golden vectors for any CartPole-shaped bank file (4 observations, 1 action),
//!   for example one `csp export` wrote from a trained agent: the same observations, the
//!   expressions and actions csp-core computes on the host, and each context's closed-loop
//!   trajectory up to [`STEPS`] steps or the first terminal state. They carry no dense network and
//!   no coefficients (the on-target dense and floor tests skip), and `must_balance: false`: a
//!   trained policy may let the pole fall, and the device must then fall at the same step.
//!
//! The golden format is `csp-embedded/src/golden.rs`; the firmware includes the file at build
//! time (`CSP_GOLDEN`) and compares bit for bit.

use crate::{Net, SplitMix};
use csp_core::EvalError;
use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, HostBank, PolicyBank, PolicyRef};
use csp_core::dense::evaluate;
use csp_core::ops::Op;
use csp_core::plants::cartpole::{CartPoleParams, CartPoleState, is_terminal, observe, step};
use std::fmt::Write as _;
use std::path::Path;

/// Steps of one closed-loop episode (the `cartpole-fl-ood` horizon).
pub const STEPS: usize = 200;
/// Initial states every policy must balance from, on the host, for the bank to be written.
pub const CHECK_STARTS: usize = 16;
/// The hand-made bank's capacity, and the least the firmware's `csp_embedded::Bank` has
/// (`PolicyBank<8, 64>`; its build script raises the capacity for a bank that needs more).
pub type Bank = PolicyBank<8, 64>;

/// One context of the bank and the coefficients of its policy.
#[derive(Clone, Copy, Debug)]
pub struct Task {
    /// Context id the firmware selects the policy by.
    pub id: u32,
    /// Force for an action of 1 (N); stored as the first context value.
    pub force_mag: f32,
    /// Pole half-length (m); stored as the second context value.
    pub length: f32,
    /// Coefficient of theta.
    pub c1: f32,
    /// Coefficient of theta_dot.
    pub c2: f32,
    /// Bias of the output unit.
    pub b: f32,
}

/// The bank's contexts: the Gymnasium default, the two corners of the training box, and two
/// out-of-distribution tasks. Context values are exact in `f32`, so `f64::from` gives the host and
/// the device the same plant parameters.
pub const TASKS: [Task; 5] = [
    Task {
        id: 1,
        force_mag: 10.0,
        length: 0.5,
        c1: 4.0,
        c2: 0.1,
        b: 0.005,
    },
    Task {
        id: 2,
        force_mag: 5.0,
        length: 0.25,
        c1: 5.5,
        c2: 0.3,
        b: -0.005,
    },
    Task {
        id: 3,
        force_mag: 15.0,
        length: 0.75,
        c1: 3.5,
        c2: 0.1,
        b: 0.005,
    },
    Task {
        id: 4,
        force_mag: 3.0,
        length: 0.875,
        c1: 7.0,
        c2: 0.3,
        b: -0.005,
    },
    Task {
        id: 7,
        force_mag: 18.0,
        length: 0.125,
        c1: 2.0,
        c2: 0.1,
        b: 0.005,
    },
];

/// The plant of a context, as the firmware builds it: `CartPoleParams::with_task` of the first
/// two context values widened to `f64`.
pub fn plant(values: &[f32]) -> CartPoleParams {
    CartPoleParams::with_task(f64::from(values[0]), f64::from(values[1]))
}

/// The arch-0 network of CartPole (n = 4).
pub fn arch() -> Arch {
    Arch::new(ArchKind::Arranged0, 4).expect("arch 0 takes 4 inputs")
}

/// `tanh(c1*theta + c2*theta_dot + b)` inside the full arch-0 network, with an inert dead branch.
pub fn cartpole_net(arch: &Arch, c1: f32, c2: f32, b: f32) -> Net {
    let mut net = Net::zeros(arch);
    let out = arch.num_layers();
    net.set(arch, out, 0, 2, c1);
    net.set(arch, out, 0, 3, c2);
    // Dead branch: layer-1 product #0 of x and x_dot; nothing reads it, so it compiles away.
    net.set(arch, 0, 0, 0, 0.75);
    net.set(arch, 0, 1, 1, -1.25);
    net.b[arch.bias_offset(out)] = b;
    net
}

/// Gymnasium's reset distribution: every state value uniform in [-0.05, 0.05).
pub fn initial_state(rng: &mut SplitMix) -> CartPoleState {
    core::array::from_fn(|_| rng.uniform(-0.05, 0.05))
}

/// One closed-loop episode, exactly as the firmware runs it: observe (f32), act, step (f64).
pub struct Episode {
    /// Action of each step.
    pub actions: Vec<f32>,
    /// The initial state, then the state after each step.
    pub states: Vec<CartPoleState>,
    /// Steps before the first terminal state (`STEPS` when the pole stayed up).
    pub balanced: usize,
}

/// Runs `act` in the plant `params` from `s0` for up to [`STEPS`] steps, stopping at a terminal
/// state.
pub fn rollout(
    params: &CartPoleParams,
    s0: CartPoleState,
    mut act: impl FnMut(&[f32; 4]) -> f32,
) -> Episode {
    let (ep, never) =
        rollout_fallible(params, s0, |o| Ok::<f32, core::convert::Infallible>(act(o)));
    match never {
        Some(e) => match e {},
        None => ep,
    }
}

/// [`rollout`] for an `act` that can fail, exactly as the firmware's `app::run_episode` runs a
/// policy: an error ends the episode at the step that gave it, without acting, and is returned
/// beside the episode.
pub fn rollout_fallible<E>(
    params: &CartPoleParams,
    s0: CartPoleState,
    mut act: impl FnMut(&[f32; 4]) -> Result<f32, E>,
) -> (Episode, Option<E>) {
    let mut ep = Episode {
        actions: Vec::new(),
        states: vec![s0],
        balanced: 0,
    };
    let mut s = s0;
    for _ in 0..STEPS {
        let a = match act(&observe(&s)) {
            Ok(a) => a,
            Err(e) => return (ep, Some(e)),
        };
        s = step(params, &s, f64::from(a));
        ep.actions.push(a);
        ep.states.push(s);
        if is_terminal(&s) {
            return (ep, None);
        }
        ep.balanced += 1;
    }
    (ep, None)
}

/// Worst fraction of the cart or pole limit reached over `starts` episodes of `act` in the
/// context of `task` (below 1: the pole stayed up in all of them; infinite: it fell once).
pub fn margin(task: &Task, starts: usize, mut act: impl FnMut(&[f32; 4]) -> f32) -> f64 {
    let params = plant(&[task.force_mag, task.length]);
    let mut rng = SplitMix(0xC5B0_0000 + u64::from(task.id));
    let mut worst = 0.0f64;
    for _ in 0..starts {
        let ep = rollout(&params, initial_state(&mut rng), &mut act);
        if ep.balanced < STEPS {
            return f64::INFINITY;
        }
        for s in &ep.states {
            let m = (s[0].abs() / 2.4).max(s[2].abs() / (12.0f64.to_radians()));
            worst = worst.max(m);
        }
    }
    worst
}

/// Grid search for the coefficients of one context: the pair (c1, c2) with the smallest worst
/// excursion over [`CHECK_STARTS`] starts (`make-firmware-bank --search` prints them).
pub fn search(task: &Task) -> (f32, f32, f64) {
    let mut best = (0.0, 0.0, f64::INFINITY);
    for i in 1..=40 {
        for j in 1..=30 {
            let (c1, c2) = (i as f32 * 0.5, j as f32 * 0.1);
            let m = margin(task, CHECK_STARTS, |o| {
                Op::Tanh.apply(&[((0.0 + c1 * o[2]) + c2 * o[3]) + task.b])
            });
            if m < best.2 {
                best = (c1, c2, m);
            }
        }
    }
    best
}

/// The fixtures: the blob and the golden vectors as Rust source.
pub struct Fixtures {
    /// The policy-bank blob (`csp-embedded/banks/handmade.bin`).
    pub blob: Vec<u8>,
    /// The golden vectors (`csp-embedded/banks/handmade.golden.rs`).
    pub golden: String,
}

/// Observations the golden vectors are computed for: edge cases, then pseudo-random ones.
pub fn golden_observations() -> Vec<[f32; 4]> {
    let mut obs = vec![
        [0.0, 0.0, 0.0, 0.0],
        [-0.0, -0.0, -0.0, -0.0],
        [0.0, 0.0, 0.05, 0.1],
        [0.0, 0.0, -0.05, -0.1],
        [0.1, -0.2, 0.2, 3.0],
        [-0.1, 0.2, -0.2, -3.5],
        [2.4, 1.0, 0.0, 0.0],
        [1e-40, -1e-40, 1e-40, -1e-40],
        [0.0, 0.0, 1e30, -1e30],
        [f32::MAX, f32::MIN, f32::MAX, f32::MAX],
        [0.0, 0.0, 0.013, -0.0371],
        // Not finite: every policy must reject these with `NonFiniteObservation`.
        [0.0, 0.0, f32::NAN, 0.0],
        [f32::INFINITY, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, f32::NEG_INFINITY],
    ];
    let mut rng = SplitMix(0x0B5E_4A71_0000_0001);
    for _ in 0..21 {
        obs.push([
            rng.uniform(-2.4, 2.4) as f32,
            rng.uniform(-2.0, 2.0) as f32,
            rng.uniform(-0.21, 0.21) as f32,
            rng.uniform(-3.0, 3.0) as f32,
        ]);
    }
    obs
}

fn hex_list<T>(out: &mut String, indent: &str, items: &[T], f: impl Fn(&T) -> String) {
    for chunk in items.chunks(4) {
        let line: Vec<String> = chunk.iter().map(&f).collect();
        let _ = writeln!(out, "{indent}{},", line.join(", "));
    }
}

fn state_hex(s: &CartPoleState) -> String {
    let v: Vec<String> = s
        .iter()
        .map(|x| format!("0x{:016x}", x.to_bits()))
        .collect();
    format!("[{}]", v.join(", "))
}

/// Formulas longer than this are cut in the golden file's comments (a trained policy's formula
/// runs to tens of kilobytes; the file is for the device, `csp show` prints formulas in full).
const FORMULA_COMMENT_CHARS: usize = 160;

/// The CRC-32 of a blob's payload, as its frame stores it (bytes 12..16).
pub fn blob_crc(blob: &[u8]) -> Result<u32, String> {
    match blob.get(12..16) {
        Some(b) => Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        None => Err("the blob is shorter than its frame".into()),
    }
}

/// What a policy's golden vectors carry beyond the bank itself: only the hand-made policies of
/// the hand-made bank have coefficients and the dense network they were compiled from.
#[derive(Clone, Copy)]
struct Origin<'a> {
    coefs: Option<[f32; 3]>,
    dense: Option<(&'a Arch, &'a Net)>,
}

/// One closed-loop episode of a bank policy ([`rollout_fallible`]); `None` when the context
/// values are not a CartPole plant.
fn policy_episode<const P: usize, const N: usize>(
    policy: &PolicyRef<'_, P, N>,
    s0: CartPoleState,
) -> Option<(Episode, Option<EvalError>)> {
    let ctx = policy.context();
    if ctx.values.len() < 2 || !(ctx.values[0] > 0.0 && ctx.values[1] > 0.0) {
        return None;
    }
    Some(rollout_fallible(&plant(&ctx.values), s0, |o| {
        let mut a = [0.0f32];
        policy.act(o, &mut a).map(|()| a[0])
    }))
}

/// How the golden file writes a computed value or error (`csp-embedded/src/golden.rs`'s
/// `Expect`): its bits, `Nan` (NaN bits are not portable), or the error the device must give.
pub fn expect_text(r: Result<f32, EvalError>) -> Result<String, String> {
    Ok(match r {
        Ok(v) if v.is_nan() => "Nan".to_string(),
        Ok(v) => format!("Bits(0x{:08x})", v.to_bits()),
        Err(EvalError::NonFiniteObservation { index }) => format!("NonFiniteObservation({index})"),
        Err(EvalError::NonFiniteAction { dim }) => format!("NonFiniteAction({dim})"),
        Err(e) => return Err(format!("an error golden vectors do not hold: {e}")),
    })
}

/// The start state of a context's golden trajectory.
pub fn golden_start(context_id: u32) -> CartPoleState {
    initial_state(&mut SplitMix(0x1A17_0000 + u64::from(context_id)))
}

/// Renders the golden vectors of one policy; returns how its golden episode went (`None`: its
/// context is no CartPole plant, so it has no episode).
fn render_policy<const P: usize, const N: usize>(
    g: &mut String,
    policy: &PolicyRef<'_, P, N>,
    origin: Origin<'_>,
    must_balance: bool,
) -> Result<Option<EpisodeEnd>, String> {
    let ctx = policy.context();
    let id = ctx.id;
    let names = ["x", "x_dot", "theta", "theta_dot"];
    let mut formula = format!("{}", policy.expression(0, &names).ok_or("expression")?);
    if let Some((cut, _)) = formula.char_indices().nth(FORMULA_COMMENT_CHARS) {
        formula.truncate(cut);
        formula.push_str(" ...");
    }
    let (force, length) = (
        ctx.values.first().copied().unwrap_or(f32::NAN),
        ctx.values.get(1).copied().unwrap_or(f32::NAN),
    );
    let _ = writeln!(
        g,
        "        // context {id}: force_mag {force} N, length {length} m: {formula}"
    );
    let _ = writeln!(g, "        PolicyGolden {{");
    let _ = writeln!(g, "            context_id: {id},");
    let values: Vec<String> = ctx
        .values
        .iter()
        .map(|v| format!("0x{:08x}", v.to_bits()))
        .collect();
    let _ = writeln!(g, "            context_values: &[{}],", values.join(", "));
    match origin.coefs {
        Some([c1, c2, b]) => {
            let _ = writeln!(
                g,
                "            coefs: Some([0x{:08x}, 0x{:08x}, 0x{:08x}]),",
                c1.to_bits(),
                c2.to_bits(),
                b.to_bits()
            );
        }
        None => {
            let _ = writeln!(g, "            coefs: None,");
        }
    }
    match origin.dense {
        Some((_, net)) => {
            let active: Vec<(usize, f32)> = (0..net.w.len())
                .filter(|&k| net.m[k])
                .map(|k| (k, net.w[k]))
                .collect();
            let _ = writeln!(g, "            dense: Some(DenseGolden {{");
            let _ = writeln!(g, "                weights: &[");
            hex_list(g, "                    ", &active, |(k, w)| {
                format!("({k}, 0x{:08x})", w.to_bits())
            });
            let _ = writeln!(g, "                ],");
            let biases: Vec<(usize, f32)> = (0..net.b.len())
                .filter(|&k| net.b[k] != 0.0)
                .map(|k| (k, net.b[k]))
                .collect();
            let _ = writeln!(g, "                biases: &[");
            hex_list(g, "                    ", &biases, |(k, b)| {
                format!("({k}, 0x{:08x})", b.to_bits())
            });
            let _ = writeln!(g, "                ],");
            let _ = writeln!(g, "            }}),");
        }
        None => {
            let _ = writeln!(g, "            dense: None,");
        }
    }

    let obs = golden_observations();
    let (mut exprs, mut acts) = (Vec::new(), Vec::new());
    for o in &obs {
        let (mut e, mut a) = ([0.0f32], [0.0f32]);
        let expression = policy.expressions(o, &mut e).map(|()| e[0]);
        let action = policy.act(o, &mut a).map(|()| a[0]);
        if let Some((arch, net)) = origin.dense {
            let dense = evaluate(arch, &net.params(), o);
            if expect_text(dense) != expect_text(expression) {
                return Err(format!(
                    "context {id}: compiled and dense evaluation differ for observation {o:?}"
                ));
            }
        }
        exprs.push(expect_text(expression).map_err(|e| format!("context {id}: {e}"))?);
        acts.push(expect_text(action).map_err(|e| format!("context {id}: {e}"))?);
    }
    let _ = writeln!(g, "            observations: &[");
    for o in &obs {
        let _ = writeln!(
            g,
            "                [0x{:08x}, 0x{:08x}, 0x{:08x}, 0x{:08x}],",
            o[0].to_bits(),
            o[1].to_bits(),
            o[2].to_bits(),
            o[3].to_bits()
        );
    }
    let _ = writeln!(g, "            ],");
    let _ = writeln!(g, "            expressions: &[");
    hex_list(g, "                ", &exprs, String::clone);
    let _ = writeln!(g, "            ],");
    let _ = writeln!(g, "            actions: &[");
    hex_list(g, "                ", &acts, String::clone);
    let _ = writeln!(g, "            ],");

    let Some((ep, error)) = policy_episode(policy, golden_start(id)) else {
        if must_balance {
            return Err(format!(
                "context {id}: the context values are not (force_mag, length)"
            ));
        }
        let _ = writeln!(g, "            episode: None,");
        let _ = writeln!(g, "        }},");
        return Ok(None);
    };
    if must_balance && (ep.balanced != STEPS || error.is_some()) {
        return Err(format!(
            "context {id}: golden episode fell after {} steps",
            ep.balanced
        ));
    }
    let _ = writeln!(g, "            episode: Some(EpisodeGolden {{");
    let _ = writeln!(g, "                balanced: {},", ep.balanced);
    let _ = writeln!(g, "                actions: &[");
    hex_list(g, "                    ", &ep.actions, |v| {
        format!("0x{:08x}", v.to_bits())
    });
    let _ = writeln!(g, "                ],");
    let _ = writeln!(g, "                states: &[");
    for s in &ep.states {
        let _ = writeln!(g, "                    {},", state_hex(s));
    }
    let _ = writeln!(g, "                ],");
    let end = EpisodeEnd {
        balanced: ep.balanced,
        ran: ep.actions.len(),
        error,
    };
    let error = match error {
        Some(e) => format!(
            "Some({})",
            expect_text(Err(e)).map_err(|e| format!("context {id}: {e}"))?
        ),
        None => "None".to_string(),
    };
    let _ = writeln!(g, "                error: {error},");
    let _ = writeln!(g, "            }}),");
    let _ = writeln!(g, "        }},");
    Ok(Some(end))
}

/// How a golden episode ended.
#[derive(Clone, Copy, Debug)]
struct EpisodeEnd {
    balanced: usize,
    ran: usize,
    error: Option<EvalError>,
}

/// Renders a bank's golden file: `header` (comment lines), then the `Golden` literal.
fn render_golden<const P: usize, const N: usize>(
    header: &str,
    bank: &PolicyBank<P, N>,
    crc: u32,
    must_balance: bool,
    origins: &[Origin<'_>],
) -> Result<(String, Vec<Option<EpisodeEnd>>), String> {
    let mut g = String::new();
    g.push_str(header);
    let _ = writeln!(
        g,
        "// f32 and f64 values are raw bits (to_bits), compared bit for bit on the device."
    );
    let _ = writeln!(g, "Golden {{");
    let _ = writeln!(g, "    bank_crc: 0x{crc:08x},");
    let _ = writeln!(g, "    steps: {STEPS},");
    let _ = writeln!(g, "    must_balance: {must_balance},");
    let _ = writeln!(g, "    policies: &[");
    let mut balanced = Vec::new();
    for (i, origin) in origins.iter().enumerate() {
        let policy = bank.policy(i).ok_or("policy missing")?;
        balanced.push(render_policy(&mut g, &policy, *origin, must_balance)?);
    }
    let _ = writeln!(g, "    ],");
    let _ = writeln!(g, "}}");
    Ok((g, balanced))
}

/// Builds the hand-made bank, checks every policy on the host, and renders the fixtures.
pub fn generate() -> Result<Fixtures, String> {
    let arch = arch();
    let nets = TASKS
        .iter()
        .map(|t| cartpole_net(&arch, t.c1, t.c2, t.b))
        .collect();
    let header = "// @generated by `cargo run -p csp-tools --bin make-firmware-bank`: golden vectors computed\n\
                  // by csp-core on the host for banks/handmade.bin. Do not edit; rerun the command instead.\n";
    fixtures(&arch, &TASKS, nets, Kind::HandMade, header)
}

/// The first linear unit of the `op`-th operator of layer `l` (its arguments follow it).
fn first_unit(arch: &Arch, l: usize, op: usize) -> usize {
    arch.layer_ops(l)[..op].iter().map(|o| o.arity()).sum()
}

/// The value slot (dense input index) of the `op`-th operator's output of layer `l`.
fn op_slot(arch: &Arch, l: usize, op: usize) -> usize {
    arch.n_inputs() + arch.outputs_before(l) + op
}

/// A CartPole policy that uses every operator of arch 0, for task `k` of [`TASKS`]: the task's
/// balancing formula `c1*theta + c2*theta_dot + b` plus small terms through `mul`, `div`, `log`,
/// `exp`, `sin` and `cos`, some nested (a layer-4 `div` of a `sin`, a layer-5 `exp` of a `cos`).
/// The `sin` term is the one a training on an AVX-512 machine found,
/// `-1.786*sin(-1.061*theta_dot - 0.07862)` (scaled per task). On extreme observations the
/// terms overflow (`sin(-inf)`, `inf - inf`), so its golden vectors hold `NonFiniteAction`
/// errors as well as actions.
pub fn operators_net(arch: &Arch, k: usize) -> Net {
    let t = &TASKS[k];
    let mut net = cartpole_net(arch, t.c1, t.c2, t.b);
    let out = arch.num_layers();
    let (x, x_dot, theta, theta_dot) = (0, 1, 2, 3);
    let s = 1.0 + 0.25 * k as f32;
    // Layer 0, mul #2: x * x_dot.
    let u = first_unit(arch, 0, 2);
    net.set(arch, 0, u, x, 1.0);
    net.set(arch, 0, u + 1, x_dot, 1.0);
    net.set(arch, out, 0, op_slot(arch, 0, 2), 0.01 * s);
    // Layer 2, div #0: theta / (0.2*x + 1).
    let u = first_unit(arch, 2, 0);
    net.set(arch, 2, u, theta, 1.0);
    net.set(arch, 2, u + 1, x, 0.2);
    net.b[arch.bias_offset(2) + u + 1] = 1.0;
    net.set(arch, out, 0, op_slot(arch, 2, 0), 0.5 * s);
    // Layer 3: log(0.5*x + 1), exp(0.3*theta_dot), sin(-1.061*theta_dot - 0.07862), cos(2*x).
    let (log, exp, sin, cos) = (0, 1, 2, 5);
    net.set(arch, 3, first_unit(arch, 3, log), x, 0.5);
    net.b[arch.bias_offset(3) + first_unit(arch, 3, log)] = 1.0;
    net.set(arch, out, 0, op_slot(arch, 3, log), 0.02 * s);
    net.set(arch, 3, first_unit(arch, 3, exp), theta_dot, 0.3);
    net.set(arch, out, 0, op_slot(arch, 3, exp), 0.02 * s);
    net.set(arch, 3, first_unit(arch, 3, sin), theta_dot, -1.061);
    net.b[arch.bias_offset(3) + first_unit(arch, 3, sin)] = -0.07862;
    net.set(arch, out, 0, op_slot(arch, 3, sin), -0.1786 * s);
    net.set(arch, 3, first_unit(arch, 3, cos), x, 2.0);
    net.set(arch, out, 0, op_slot(arch, 3, cos), 0.01 * s);
    // Layer 4, div #1: sin(...) / (0.5*theta + 2), nested.
    let u = first_unit(arch, 4, 1);
    net.set(arch, 4, u, op_slot(arch, 3, sin), 1.0);
    net.set(arch, 4, u + 1, theta, 0.5);
    net.b[arch.bias_offset(4) + u + 1] = 2.0;
    net.set(arch, out, 0, op_slot(arch, 4, 1), 0.05 * s);
    // Layer 5, exp #3: exp(0.5*cos(2*x)), nested.
    net.set(arch, 5, first_unit(arch, 5, 3), op_slot(arch, 3, cos), 0.5);
    net.set(arch, out, 0, op_slot(arch, 5, 3), -0.01 * s);
    net
}

/// Builds the every-operator bank (`banks/operators.bin`, [`operators_net`] for every context
/// of [`TASKS`]) and renders its fixtures. Its golden vectors carry the dense networks (the
/// device recomputes them) but no coefficients, and do not require balancing.
pub fn generate_operators() -> Result<Fixtures, String> {
    let arch = arch();
    let mut nets: Vec<Net> = (0..TASKS.len()).map(|k| operators_net(&arch, k)).collect();
    nets.push(overflow_net(&arch));
    let mut tasks = TASKS.to_vec();
    tasks.push(OVERFLOW_TASK);
    let header = "// @generated by `cargo run -p csp-tools --bin make-firmware-bank`: golden vectors computed\n\
                  // by csp-core on the host for banks/operators.bin. Do not edit; rerun the command instead.\n";
    fixtures(&arch, &tasks, nets, Kind::Operators, header)
}

/// The every-operator bank's last context: Gymnasium's plant with a policy that overflows into
/// NaN in the closed loop ([`overflow_net`]).
pub const OVERFLOW_TASK: Task = Task {
    id: 9,
    force_mag: 10.0,
    length: 0.5,
    c1: 4.0,
    c2: 0.1,
    b: 0.005,
};

/// A policy whose closed loop ends in an evaluation error: [`OVERFLOW_TASK`]'s formula plus
/// `1e37*sexp(200*q - 0.5) - 1e37*sexp(200*q - 0.5)` with `q = smul(theta_dot, theta_dot)`, the
/// same exponential in layers 4 and 5. The two huge terms cancel to 0 while they are finite (and
/// wipe out the terms summed before them, so the pole falls); once `sexp` exceeds 34
/// (`|theta_dot| > 0.14`), the first is +inf and the second -inf, and the sum is NaN: `act` gives
/// `NonFiniteAction` mid-episode.
pub fn overflow_net(arch: &Arch) -> Net {
    let t = &OVERFLOW_TASK;
    let mut net = cartpole_net(arch, t.c1, t.c2, t.b);
    let out = arch.num_layers();
    let theta_dot = 3;
    let q = first_unit(arch, 0, 1);
    net.set(arch, 0, q, theta_dot, 1.0);
    net.set(arch, 0, q + 1, theta_dot, 1.0);
    for (l, sign) in [(4, 1.0f32), (5, -1.0)] {
        let u = first_unit(arch, l, 3);
        net.set(arch, l, u, op_slot(arch, 0, 1), 200.0);
        net.b[arch.bias_offset(l) + u] = -0.5;
        net.set(arch, out, 0, op_slot(arch, l, 3), sign * 1e37);
    }
    net
}

/// The capacity [`fixtures`] builds the committed banks in (the firmware sizes its own bank for
/// the bank it embeds).
pub type FixtureBank = PolicyBank<8, 256>;

/// Which committed bank [`fixtures`] makes.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// `tanh(c1*theta + c2*theta_dot + b)` per context: coefficients, and every policy must
    /// balance its context from [`CHECK_STARTS`] starts.
    HandMade,
    /// Every operator: no coefficients, nothing required of the closed loop.
    Operators,
}

/// Compiles one network per context of `tasks` into a bank, checks it round-trips (and, for the
/// hand-made bank, that every policy balances), and renders the blob and its golden vectors.
fn fixtures(
    arch: &Arch,
    tasks: &[Task],
    nets: Vec<Net>,
    kind: Kind,
    header: &str,
) -> Result<Fixtures, String> {
    // The every-operator bank needs more pool entries than the hand-made one's `Bank`.
    let mut bank = FixtureBank::new(*arch, 1).map_err(|e| e.to_string())?;
    for (t, net) in tasks.iter().zip(&nets) {
        let mut ctx = Context {
            id: t.id,
            values: Default::default(),
        };
        for v in [t.force_mag, t.length] {
            ctx.values.push(v).map_err(|_| "context values")?;
        }
        let index = bank
            .push_compiled(arch, ctx, &[net.params()], &[ActionMap::UNIT])
            .map_err(|e| format!("context {}: {e}", t.id))?;
        if kind == Kind::HandMade {
            let policy = bank.policy(index).ok_or("policy missing")?;
            let m = margin(t, CHECK_STARTS, |o| {
                let mut a = [0.0f32];
                policy.act(o, &mut a).map(|()| a[0]).unwrap_or(f32::NAN)
            });
            if m >= 1.0 {
                return Err(format!(
                    "context {}: the policy does not balance for {STEPS} steps",
                    t.id
                ));
            }
        }
    }
    let mut blob = vec![0u8; bank.encoded_len_bound()];
    let len = bank.encode(&mut blob).map_err(|e| e.to_string())?;
    blob.truncate(len);
    // The blob must round-trip: the firmware decodes exactly this.
    let bank = FixtureBank::decode(&blob).map_err(|e| format!("decode: {e}"))?;
    let crc = blob_crc(&blob)?;
    let origins: Vec<Origin<'_>> = tasks
        .iter()
        .zip(&nets)
        .map(|(t, net)| Origin {
            coefs: (kind == Kind::HandMade).then_some([t.c1, t.c2, t.b]),
            dense: Some((arch, net)),
        })
        .collect();
    let (golden, _) = render_golden(header, &bank, crc, kind == Kind::HandMade, &origins)?;
    Ok(Fixtures { blob, golden })
}

/// The capacity the firmware's build script gives its bank for an embedded `blob`: (policies,
/// entries per pool) = (at least 8, at least 64), more when the blob needs more
/// (`csp-embedded/build.rs` sizes it the same way).
pub fn firmware_capacity(blob: &[u8]) -> Result<(usize, usize), String> {
    let mut bank = Box::new(HostBank::empty());
    bank.decode_into(blob).map_err(|e| e.to_string())?;
    let (a, b, c, d) = bank.pool_usage();
    Ok((bank.len().max(8), a.max(b).max(c).max(d).max(64)))
}

/// The largest bank a firmware with capacity (`policies`, `pool`) accepts, for its stack budget
/// (`csp-embedded/banks/capacity.bin`, `make-firmware-bank --capacity`): every policy slot used,
/// random arch-0 CartPole networks compiled greedily so that the pools fill up (each policy as
/// dense as still fits), with the contexts of [`TASKS`] in turn. Its policies are not meant to
/// balance anything; they make evaluation as deep as the capacity allows.
pub fn capacity_bank(policies: usize, pool: usize) -> Result<Vec<u8>, String> {
    let arch = arch();
    let mut rng = SplitMix(0xCA9A_C17E);
    let mut accepted: Vec<(Context, Net)> = Vec::new();
    // Compiles `nets` into a fresh bank; `None` when they exceed the capacity.
    let build = |nets: &[(Context, Net)]| -> Result<Option<Box<HostBank>>, String> {
        let mut bank = Box::new(HostBank::new(arch, 1).map_err(|e| e.to_string())?);
        for (ctx, net) in nets {
            bank.push_compiled(&arch, ctx.clone(), &[net.params()], &[ActionMap::UNIT])
                .map_err(|e| e.to_string())?;
        }
        let (a, b, c, d) = bank.pool_usage();
        Ok((bank.len() <= policies && a.max(b).max(c).max(d) <= pool).then_some(bank))
    };
    while accepted.len() < policies {
        let t = &TASKS[accepted.len() % TASKS.len()];
        let mut ctx = Context {
            id: 100 + accepted.len() as u32,
            values: Default::default(),
        };
        for v in [t.force_mag, t.length] {
            ctx.values.push(v).map_err(|_| "context values")?;
        }
        let mut pushed = false;
        // From dense to sparse: the densest network that still fits the pools.
        for density in [
            0.6f32, 0.4, 0.3, 0.2, 0.15, 0.1, 0.07, 0.05, 0.03, 0.02, 0.01, 0.0,
        ] {
            let w = (0..arch.num_weights())
                .map(|_| rng.uniform(-1.5, 1.5) as f32)
                .collect();
            let m = (0..arch.num_weights())
                .map(|_| (rng.uniform(0.0, 1.0) as f32) < density)
                .collect();
            let b = (0..arch.num_biases())
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            accepted.push((ctx.clone(), Net { w, m, b }));
            if build(&accepted)?.is_some() {
                pushed = true;
                break;
            }
            accepted.pop();
        }
        if !pushed {
            return Err("even an empty policy does not fit".into());
        }
    }
    let bank = build(&accepted)?.ok_or("the final bank does not fit")?;
    let mut blob = vec![0u8; bank.encoded_len_bound()];
    let len = bank.encode(&mut blob).map_err(|e| e.to_string())?;
    blob.truncate(len);
    Ok(blob)
}

/// One policy of a bank and how long it kept the pole up in a host episode.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySummary {
    /// Context id.
    pub id: u32,
    /// Context values (`force_mag, length` for CartPole).
    pub values: Vec<f32>,
    /// Steps before the episode's first terminal state or evaluation error (of [`STEPS`]);
    /// `None` when the context values are no CartPole plant, so there is no episode.
    pub balanced: Option<usize>,
    /// Steps the episode ran: the steps it balanced, plus the step that reached a terminal state
    /// (a step whose action was an error does not run).
    pub ran: usize,
    /// The evaluation error that ended the episode, if one did.
    pub error: Option<EvalError>,
}

/// The golden vectors of an arbitrary CartPole bank, and what its policies did on the host.
pub struct BankGolden {
    /// The golden file (Rust source for `csp-embedded`'s `CSP_GOLDEN`).
    pub golden: String,
    /// Per policy, in bank order, with the steps of its golden episode (from [`golden_start`]).
    pub policies: Vec<PolicySummary>,
}

/// Golden vectors for any CartPole-shaped bank blob (4 observations, 1 action, context values
/// `(force_mag, length, ...)`), for example one `csp export` wrote: per policy the golden
/// observations with the expressions and actions csp-core computes here, and the closed-loop
/// trajectory from [`golden_start`] up to [`STEPS`] steps or the first terminal state. No dense
/// network, no coefficients, `must_balance: false`. `name` is only written into the header
/// comment.
pub fn golden_for(blob: &[u8], name: &str) -> Result<BankGolden, String> {
    let (blob, name) = (blob.to_vec(), name.to_string());
    // The bank is about 430 KB and built in place on the stack before it is boxed: give it room
    // whatever thread (a test's has 2 MiB) calls this.
    std::thread::Builder::new()
        .name("golden-for".into())
        .stack_size(64 << 20)
        .spawn(move || golden_for_inner(&blob, &name))
        .map_err(|e| format!("spawn: {e}"))?
        .join()
        .map_err(|_| "the golden generator panicked".to_string())?
}

fn golden_for_inner(blob: &[u8], name: &str) -> Result<BankGolden, String> {
    let mut bank = Box::new(HostBank::empty());
    bank.decode_into(blob)
        .map_err(|e| format!("{name}: the bank does not decode: {e}"))?;
    if bank.n_obs() != 4 || bank.n_actions() != 1 {
        return Err(format!(
            "{name}: not a CartPole bank ({} observations, {} actions; want 4 and 1)",
            bank.n_obs(),
            bank.n_actions()
        ));
    }
    if bank.is_empty() {
        return Err(format!("{name}: the bank holds no policies"));
    }
    let crc = blob_crc(blob)?;
    let origins = vec![
        Origin {
            coefs: None,
            dense: None,
        };
        bank.len()
    ];
    let header = format!(
        "// @generated by `cargo run -p csp-tools --bin make-firmware-bank -- --golden-for {name}`:\n\
         // golden vectors computed by csp-core on the host for that bank. Do not edit; rerun instead.\n"
    );
    let (golden, balanced) = render_golden(&header, &*bank, crc, false, &origins)?;
    let policies = bank
        .iter()
        .zip(balanced)
        .map(|(p, end)| PolicySummary {
            id: p.context().id,
            values: p.context().values.to_vec(),
            balanced: end.map(|e| e.balanced),
            ran: end.map_or(0, |e| e.ran),
            error: end.and_then(|e| e.error),
        })
        .collect();
    Ok(BankGolden { golden, policies })
}

/// [`golden_for`] of a bank file, written to `out`; the header names the file by its file name.
pub fn write_golden_for(bank: &Path, out: &Path) -> Result<BankGolden, String> {
    let blob = std::fs::read(bank).map_err(|e| format!("{}: {e}", bank.display()))?;
    let name = bank.file_name().map_or_else(
        || bank.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let g = golden_for(&blob, &name)?;
    std::fs::write(out, &g.golden).map_err(|e| format!("{}: {e}", out.display()))?;
    Ok(g)
}
