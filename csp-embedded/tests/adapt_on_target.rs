//! On-target tests of adaptation on the device (`--features adapter`): the firmware holds an
//! adapter (`CSP_ADAPTER`, default `banks/adapter-cartpole.bin`), starts on an unseen
//! `cartpole-fl-ood` test task with the prior policy (z at the prior mean), logs N transitions
//! from csp-core's CartPole plant, adapts, and balances with its own policy for 200 steps. The
//! host played the same scenario with csp-core (`make-adapter-golden`, golden file beside the
//! adapter) and the tests compare bit for bit:
//! - the prior and the adapted banks, as blob bytes, and z;
//! - the closed loop after adaptation: its length and the hash of every state's bits;
//! - a corrupt adapter is refused at decode and the serving bank goes on serving;
//! - too few transitions and a non-finite transition give their documented errors
//!   (`TooFewTransitions`, `NonFinite`), and the serving bank is unchanged.
//!
//! It also measures, in instructions (SysTick calibrated against a loop of known length), the
//! encoder and posterior per transition and the generation plus compilation, and prints the
//! RAM the adaptation state takes. It prints `N passed, M failed` and exits non-zero on a
//! failure.
#![no_std]
#![no_main]

use csp_core::adapt::{AdaptError, Keep, Posterior, Transition, Workspace};
use csp_core::adapter::{Adapter, AdapterError};
use csp_core::bank::{Context, PolicyBank, PolicyRef};
use csp_core::blob::ServingBank;
use csp_core::plants::cartpole::{CartPoleParams, CartPoleState, is_terminal, observe, step};
use csp_embedded::{entry, host, hprintln};

csp_embedded::fault_handler!();
csp_embedded::panic_handler!();

/// The host's side of the scenario (`make-adapter-golden`).
#[allow(dead_code)]
mod golden {
    include!(concat!(env!("OUT_DIR"), "/adapter_golden.rs"));
}

/// The embedded adapter: it stays in flash, and the forward passes read it there.
static ADAPTER: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/adapter.bin"));

/// The scenario's bank capacity (the host's `ScenarioBank`): two policies, pools of 256.
type Bank = PolicyBank<2, 256>;
type Serving = ServingBank<2, 256>;
/// Room for one action dimension of arch 0 up to 16 observations.
type Ws = Workspace<1024, 64>;

const STEPS: usize = 200;
const EPISODE: usize = 200;
const FNV_START: u64 = 0xCBF2_9CE4_8422_2325;

/// Logging episode `k`'s start (as the host's `make_adapter_golden::start`).
fn start(k: usize) -> CartPoleState {
    let theta = if k.is_multiple_of(2) { 0.03 } else { -0.03 };
    [0.0, 0.0, theta, 0.0]
}

fn fnv(hash: u64, word: u64) -> u64 {
    let mut h = hash;
    for b in word.to_le_bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// Logs `n` transitions of `policy` (the host's `collect`), handing each to `visit`.
fn collect(
    policy: &PolicyRef<'_, 2, 256>,
    params: &CartPoleParams,
    n: usize,
    mut visit: impl FnMut(&Transition<'_>),
) {
    let (mut done, mut episode) = (0, 0);
    while done < n {
        let mut s = start(episode);
        episode += 1;
        for _ in 0..EPISODE {
            if done == n {
                break;
            }
            let obs = observe(&s);
            let mut a = [0.0f32];
            if policy.act(&obs, &mut a).is_err() {
                break;
            }
            s = step(params, &s, f64::from(a[0]));
            let next = observe(&s);
            visit(&Transition {
                obs: &obs,
                action: &a,
                reward: 1.0,
                next_obs: &next,
            });
            done += 1;
            if is_terminal(&s) {
                break;
            }
        }
    }
}

/// The closed loop from `[0, 0, 0.03, 0]` (the host's `closed_loop`).
fn closed_loop(policy: &PolicyRef<'_, 2, 256>, params: &CartPoleParams) -> (usize, u64) {
    let mut s = start(0);
    let mut h = FNV_START;
    let mut a = [0.0f32];
    for t in 0..STEPS {
        if policy.act(&observe(&s), &mut a).is_err() {
            return (t, h);
        }
        s = step(params, &s, f64::from(a[0]));
        h = s.iter().fold(h, |h, v| fnv(h, v.to_bits()));
        if is_terminal(&s) {
            return (t, h);
        }
    }
    (STEPS, h)
}

/// The instruction counter: SysTick on the core clock, calibrated against a loop of known length
/// (under `-icount shift=0` each instruction is a nanosecond of virtual time, so the ratio of
/// ticks to instructions is the board's clock in GHz).
mod counter {
    use core::sync::atomic::{AtomicU32, Ordering};
    use cortex_m::peripheral::SYST;
    use cortex_m::peripheral::syst::SystClkSource;
    use cortex_m_rt::exception;

    static WRAPS: AtomicU32 = AtomicU32::new(0);

    #[exception]
    fn SysTick() {
        WRAPS.store(WRAPS.load(Ordering::Relaxed) + 1, Ordering::Relaxed);
    }

    /// Starts SysTick free-running; false when the core peripherals were taken.
    pub fn start() -> bool {
        let Some(mut cp) = cortex_m::Peripherals::take() else {
            return false;
        };
        cp.SYST.set_clock_source(SystClkSource::Core);
        cp.SYST.set_reload(0x00FF_FFFF);
        cp.SYST.clear_current();
        cp.SYST.enable_interrupt();
        cp.SYST.enable_counter();
        true
    }

    /// Ticks since [`start`].
    pub fn now() -> u64 {
        loop {
            let w = WRAPS.load(Ordering::Relaxed);
            let v = SYST::get_current();
            if WRAPS.load(Ordering::Relaxed) == w {
                return (u64::from(w) << 24) + u64::from(0x00FF_FFFF - v);
            }
        }
    }

    /// Exactly `2 * n` instructions for `n >= 1`.
    #[inline(always)]
    pub fn spin(n: u32) {
        // SAFETY: a register-only countdown loop.
        unsafe {
            core::arch::asm!(
                "2:",
                "subs {0}, {0}, #1",
                "bne 2b",
                inout(reg) n => _,
                options(nomem, nostack)
            );
        }
    }

    /// Instructions per 1000 ticks, from a loop of 2,000,000 instructions.
    pub fn milli_instructions_per_tick() -> u64 {
        let t0 = now();
        spin(1_000_000);
        let ticks = (now() - t0).max(1);
        2_000_000_000 / ticks
    }
}

struct Fail(&'static str, u64, u64);

type TestResult = Result<(), Fail>;

macro_rules! ensure {
    ($cond:expr, $what:expr) => {
        ensure!($cond, $what, 0, 0)
    };
    ($cond:expr, $what:expr, $a:expr, $b:expr) => {
        if !$cond {
            return Err(Fail($what, $a as u64, $b as u64));
        }
    };
}

/// Statics: two banks and a workspace are tens of KB.
fn state() -> (&'static mut Serving, &'static mut Ws, &'static mut Bank) {
    static mut SERVING: Serving = Serving::new();
    static mut WS: Ws = Ws::new();
    static mut SPARE: Bank = Bank::empty();
    // SAFETY: the tests run one after another on one core, each done with the references
    // before the next call.
    unsafe {
        (
            &mut *core::ptr::addr_of_mut!(SERVING),
            &mut *core::ptr::addr_of_mut!(WS),
            &mut *core::ptr::addr_of_mut!(SPARE),
        )
    }
}

fn params() -> CartPoleParams {
    CartPoleParams::with_task(
        f64::from(f32::from_bits(golden::FORCE_BITS)),
        f64::from(f32::from_bits(golden::LENGTH_BITS)),
    )
}

fn ctx(id: u32) -> Context {
    let mut c = Context {
        id,
        values: Default::default(),
    };
    let _ = c.values.push(f32::from_bits(golden::FORCE_BITS));
    let _ = c.values.push(f32::from_bits(golden::LENGTH_BITS));
    c
}

/// Encodes the serving bank and compares it with `want`.
fn same_blob(bank: &Bank, want: &[u8]) -> bool {
    let mut buf = [0u8; 4096];
    match bank.encode(&mut buf) {
        Ok(n) => &buf[..n] == want,
        Err(_) => false,
    }
}

/// Starts on the prior policy, adapts on N logged transitions, compares with the host.
fn adapts_bit_identically_to_the_host() -> TestResult {
    let adapter =
        Adapter::decode(ADAPTER).map_err(|_| Fail("the adapter does not decode", 0, 0))?;
    let (serving, ws, _) = state();
    let prior = Posterior::for_adapter(&adapter);
    let t0 = counter::now();
    serving
        .adapt(&adapter, &prior, 0, ws, ctx(0), Keep::Nothing)
        .map_err(|_| Fail("the prior policy could not be made", 0, 0))?;
    let prior_ticks = counter::now() - t0;
    ensure!(
        same_blob(serving.bank(), golden::PRIOR_BLOB),
        "the prior bank differs from the host's"
    );
    let params = params();
    let mut posterior = prior;
    let mut refused = 0u32;
    let mut encoder_ticks = 0u64;
    {
        let bank = serving.bank();
        let policy = bank.policy(0).ok_or(Fail("no prior policy", 0, 0))?;
        collect(&policy, &params, golden::TRANSITIONS, |t| {
            let t0 = counter::now();
            if adapter.observe(&mut posterior, t).is_err() {
                refused += 1;
            }
            encoder_ticks += counter::now() - t0;
        });
    }
    ensure!(refused == 0, "transitions were refused", refused, 0);
    let t0 = counter::now();
    serving
        .adapt(
            &adapter,
            &posterior,
            golden::TRANSITIONS as u32,
            ws,
            ctx(1),
            Keep::Nothing,
        )
        .map_err(|_| Fail("adaptation failed", 0, 0))?;
    let adapt_ticks = counter::now() - t0;
    let mut z = [0.0f32; 16];
    let l = posterior.latent_dim();
    posterior.mean(&mut z[..l]);
    for (d, (a, b)) in z[..l].iter().zip(golden::Z_BITS).enumerate() {
        ensure!(
            a.to_bits() == *b,
            "z differs from the host's",
            d,
            a.to_bits()
        );
    }
    ensure!(
        same_blob(serving.bank(), golden::ADAPTED_BLOB),
        "the adapted bank differs from the host's"
    );
    let policy = serving
        .bank()
        .select(1)
        .map_err(|_| Fail("no adapted policy", 0, 0))?;
    let (up, hash) = closed_loop(&policy, &params);
    ensure!(
        up == golden::STEPS_UP,
        "the closed loop's length differs",
        up,
        golden::STEPS_UP
    );
    ensure!(
        hash == golden::TRAJECTORY_HASH,
        "the closed loop's trajectory differs",
        hash,
        golden::TRAJECTORY_HASH
    );
    let per = counter::milli_instructions_per_tick();
    let instr = |ticks: u64| ticks * per / 1000;
    let n = golden::TRANSITIONS as u64;
    hprintln!(
        "  instructions: encoder + posterior {} per transition ({} for {} transitions); \
         generation + compilation {} (the prior policy: {}); adapted policy up {} of {} steps \
         (the prior policy's {})",
        instr(encoder_ticks) / n,
        instr(encoder_ticks),
        n,
        instr(adapt_ticks),
        instr(prior_ticks),
        up,
        STEPS,
        golden::PRIOR_STEPS_UP
    );
    Ok(())
}

/// Acts with the serving bank's first policy on a fixed observation.
fn serving_action(serving: &Serving) -> Option<u32> {
    let p = serving.bank().policy(0)?;
    let mut a = [0.0f32];
    p.act(&[0.01, -0.02, 0.03, 0.04], &mut a).ok()?;
    Some(a[0].to_bits() ^ p.context().id)
}

fn a_corrupt_adapter_is_refused_and_the_bank_keeps_serving() -> TestResult {
    let (serving, _, _) = state();
    let before = serving_action(serving);
    ensure!(before.is_some(), "nothing serves");
    // The adapter is larger than the RAM: the corruptions are made in a RAM copy of its first
    // 4 KiB. Cut there, it is truncated; with its length field set to the cut, its checksum
    // fails; with a flipped magic or version byte, those are named.
    let mut copy = [0u8; 4096];
    let n = ADAPTER.len().min(copy.len());
    copy[..n].copy_from_slice(&ADAPTER[..n]);
    ensure!(
        matches!(Adapter::decode(&copy[..n]), Err(AdapterError::Truncated)),
        "a cut adapter is not refused as truncated"
    );
    copy[8..12].copy_from_slice(&((n - 16) as u32).to_le_bytes());
    ensure!(
        matches!(Adapter::decode(&copy[..n]), Err(AdapterError::Checksum)),
        "a corrupt adapter is not refused by its checksum"
    );
    copy[4] ^= 0x04;
    ensure!(
        matches!(
            Adapter::decode(&copy[..n]),
            Err(AdapterError::UnsupportedVersion { .. })
        ),
        "a future adapter version is not refused"
    );
    copy[0] ^= 0x01;
    ensure!(
        matches!(Adapter::decode(&copy[..n]), Err(AdapterError::BadMagic)),
        "a bad magic is not refused"
    );
    ensure!(
        serving_action(serving) == before,
        "the serving bank changed"
    );
    Ok(())
}

fn too_few_and_non_finite_transitions_are_refused() -> TestResult {
    let adapter =
        Adapter::decode(ADAPTER).map_err(|_| Fail("the adapter does not decode", 0, 0))?;
    let (serving, ws, spare) = state();
    let before = serving_action(serving);
    let mut p = Posterior::for_adapter(&adapter);
    let obs = [0.0f32, 0.0, 0.03, 0.0];
    let good = Transition {
        obs: &obs,
        action: &[0.5],
        reward: 1.0,
        next_obs: &obs,
    };
    ensure!(
        adapter.observe(&mut p, &good).is_ok(),
        "a good transition was refused"
    );
    let nan = [0.0f32, f32::NAN, 0.0, 0.0];
    let r = adapter.observe(
        &mut p,
        &Transition {
            next_obs: &nan,
            ..good
        },
    );
    ensure!(
        r == Err(AdaptError::NonFinite),
        "a NaN transition was not refused"
    );
    let r = adapter.observe(
        &mut p,
        &Transition {
            action: &[1.5],
            ..good
        },
    );
    ensure!(
        r == Err(AdaptError::ActionOutOfRange),
        "an action beyond [-1, 1] was not refused"
    );
    ensure!(
        p.count() == 1,
        "a refused transition was counted",
        p.count(),
        1
    );
    let r = serving.adapt(&adapter, &p, 10, ws, ctx(2), Keep::Serving);
    ensure!(
        r == Err(AdaptError::TooFewTransitions { have: 1, need: 10 }),
        "too few transitions were not refused"
    );
    ensure!(
        serving_action(serving) == before,
        "the serving bank changed"
    );
    // The same into a plain bank: refused, and the bank stays empty.
    spare.clear();
    let r = csp_core::adapt::adapt_into(&adapter, &p, 10, ws, spare, ctx(2));
    ensure!(
        r.is_err() && spare.is_empty(),
        "a refused adaptation wrote the bank"
    );
    Ok(())
}

/// A test: its name and its function.
type Test = (&'static str, fn() -> TestResult);

const TESTS: &[Test] = &[
    (
        "adapts_bit_identically_to_the_host",
        adapts_bit_identically_to_the_host,
    ),
    (
        "a_corrupt_adapter_is_refused_and_the_bank_keeps_serving",
        a_corrupt_adapter_is_refused_and_the_bank_keeps_serving,
    ),
    (
        "too_few_and_non_finite_transitions_are_refused",
        too_few_and_non_finite_transitions_are_refused,
    ),
];

#[entry]
fn main() -> ! {
    let counting = counter::start();
    hprintln!(
        "running {} adaptation tests (adapter: {} bytes; RAM: serving bank {} B, workspace {} B; \
         layout {}; counter {})",
        TESTS.len(),
        ADAPTER.len(),
        core::mem::size_of::<Serving>(),
        core::mem::size_of::<Ws>(),
        csp_embedded::LAYOUT,
        if counting { "SysTick" } else { "none" }
    );
    let (mut passed, mut failed) = (0u32, 0u32);
    for (name, test) in TESTS {
        match test() {
            Ok(()) => {
                passed += 1;
                hprintln!("test {} ... ok", name);
            }
            Err(Fail(what, a, b)) => {
                failed += 1;
                hprintln!("test {} ... FAILED: {} [{:#x}, {:#x}]", name, what, a, b);
            }
        }
    }
    hprintln!(
        "{} passed, {} failed (stack peak {} B)",
        passed,
        failed,
        csp_embedded::stack::peak_bytes()
    );
    host::exit(if failed == 0 {
        host::EXIT_OK
    } else {
        host::EXIT_FAILED
    })
}
