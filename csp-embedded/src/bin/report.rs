//! Cost report: instructions per action on the target's core, under QEMU with `-icount shift=0`.
//!
//! Time comes from a counter of the core, calibrated here with a loop of known length: on Arm,
//! SysTick (QEMU's DWT cycle counter reads 0; with `-icount shift=0` each instruction is one
//! nanosecond of virtual time, and SysTick on the core clock advances once every 40 instructions
//! on the 25 MHz MPS2 boards, every 62.5 on the 16 MHz micro:bit); on RISC-V, `minstret`, which
//! QEMU counts in instructions under icount. Each candidate runs many actions on the same
//! observations so the counter's resolution averages out; the cost of the measuring loop itself
//! is measured and subtracted.
//!
//! Candidates, each producing the deployed action in `[-1, 1]`:
//! - (a) the compiled CSP policy of the bank (`policy.act`), context selected once;
//! - (b) the masked dense evaluation of the full arch-0 network for CartPole (n = 4: 535
//!   weights, 39 biases) with the same policy's mask, and with a fully-on mask;
//! - (c) a PEARL-sized MLP policy: [observation, 5-d z] = 9 inputs, three hidden layers of 300,
//!   ReLU, f32, mean head only, tanh; its 183,601 parameters (734 KB) are generated
//!   deterministically into RAM at start-up, which is why this binary links with the board's
//!   whole memory (feature `mps2-full`): no microcontroller of the CSP class holds it. Where the
//!   board has less than 1 MiB of RAM (the micro:bit), (c) is left out;
//! - (d) the floor: a hand-written Rust function of the same formula as (a).
//!
//! Run: `cargo run --profile bench-report --features mps2-full --bin report` (with `--target`
//! for another core).
#![no_std]
#![no_main]

use core::hint::black_box;
use csp_core::ActionMap;
use csp_core::dense::{NetworkParams, evaluate};
use csp_core::plants::cartpole::observe;
use csp_embedded::golden::GOLDEN;
use csp_embedded::{BANK_BLOB, app, empty_bank, entry, floor, host, hprintln};

csp_embedded::fault_handler!();
csp_embedded::panic_handler!();

/// The counter: SysTick on the core clock, its wraps counted by its interrupt.
#[cfg(target_arch = "arm")]
mod counter {
    use core::sync::atomic::{AtomicU32, Ordering};
    use cortex_m::peripheral::SYST;
    use cortex_m::peripheral::syst::SystClkSource;
    use cortex_m_rt::exception;

    /// What one count is.
    pub const UNIT: &str = "SysTick ticks";

    /// SysTick wraps (every 2^24 ticks).
    static WRAPS: AtomicU32 = AtomicU32::new(0);

    #[exception]
    fn SysTick() {
        // A load and a store: thumbv6m has no atomic read-modify-write, and nothing else
        // writes WRAPS.
        WRAPS.store(WRAPS.load(Ordering::Relaxed) + 1, Ordering::Relaxed);
    }

    /// Starts SysTick free-running from 2^24 - 1 on the core clock; false when the core
    /// peripherals were already taken.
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

    /// Ticks since [`start`] (SysTick counts down; wraps counted).
    pub fn now() -> u64 {
        loop {
            let w = WRAPS.load(Ordering::Relaxed);
            let v = SYST::get_current();
            if WRAPS.load(Ordering::Relaxed) == w {
                return (u64::from(w) << 24) + u64::from(0x00FF_FFFF - v);
            }
        }
    }

    /// Exactly `2 * n` instructions (`subs`, `bne`) for `n >= 1`.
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
}

/// The counter: `minstret`, instructions retired (machine mode reads it directly).
#[cfg(target_arch = "riscv32")]
mod counter {
    /// What one count is.
    pub const UNIT: &str = "minstret counts";

    /// Nothing to start: the counter always runs.
    pub fn start() -> bool {
        true
    }

    /// `minstret` as 64 bits (high half read twice, so a carry between the reads is seen).
    pub fn now() -> u64 {
        loop {
            let (hi, lo, hi2): (u32, u32, u32);
            // SAFETY: reads of machine-mode counters.
            unsafe {
                core::arch::asm!(
                    "csrr {0}, minstreth",
                    "csrr {1}, minstret",
                    "csrr {2}, minstreth",
                    out(reg) hi,
                    out(reg) lo,
                    out(reg) hi2,
                    options(nomem, nostack)
                );
            }
            if hi == hi2 {
                return (u64::from(hi) << 32) | u64::from(lo);
            }
        }
    }

    /// Exactly `2 * n` instructions (`addi`, `bnez`) for `n >= 1`.
    #[inline(always)]
    pub fn spin(n: u32) {
        // SAFETY: a register-only countdown loop.
        unsafe {
            core::arch::asm!(
                "2:",
                "addi {0}, {0}, -1",
                "bnez {0}, 2b",
                inout(reg) n => _,
                options(nomem, nostack)
            );
        }
    }
}

use counter::{now, spin};

/// Ticks of `iters` calls of `body`.
#[inline(never)]
fn ticks(iters: u32, mut body: impl FnMut(usize)) -> u64 {
    let t0 = now();
    for i in 0..iters {
        body(i as usize);
    }
    now() - t0
}

/// Instructions per count as a ratio: `CAL_INSTR` instructions took `cal_ticks` counts.
const CAL_INSTR: u64 = 4_000_000;

struct Clock {
    cal_ticks: u64,
}

impl Clock {
    /// Instructions per call of `body` over `iters` calls, net of the loop measured alone.
    fn per_call(&self, iters: u32, obs: &[[f32; 4]; 16], body: impl FnMut(usize)) -> u64 {
        let t = ticks(iters, body);
        let base = ticks(iters, |i| {
            black_box(&obs[i & 15]);
            black_box(0.0f32);
        });
        t.saturating_sub(base) * CAL_INSTR / self.cal_ticks / u64::from(iters)
    }
}

/// Parameters of the PEARL-sized policy.
const PEARL_IN: usize = 9;
const PEARL_H: usize = 300;
const PEARL_W: [usize; 4] = [
    PEARL_IN * PEARL_H,
    PEARL_H * PEARL_H,
    PEARL_H * PEARL_H,
    PEARL_H,
];
const PEARL_B: [usize; 4] = [PEARL_H, PEARL_H, PEARL_H, 1];
const PEARL_LEN: usize = PEARL_W[0]
    + PEARL_W[1]
    + PEARL_W[2]
    + PEARL_W[3]
    + PEARL_B[0]
    + PEARL_B[1]
    + PEARL_B[2]
    + PEARL_B[3];

/// Whether the PEARL-sized MLP fits the layout's RAM (it needs 734 KB; the boards with their
/// whole memory have 4 MiB, the micro:bit 16 KiB).
const PEARL_FITS: bool = csp_embedded::RAM_BYTES >= 1024 * 1024;

/// The MLP's parameters (734 KB of RAM), filled at start-up; empty where they do not fit.
static mut PEARL: [f32; if PEARL_FITS { PEARL_LEN } else { 0 }] =
    [0.0; if PEARL_FITS { PEARL_LEN } else { 0 }];

/// xorshift32: deterministic pseudo-random bits.
struct XorShift(u32);

impl XorShift {
    fn next(&mut self) -> u32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 17;
        self.0 ^= self.0 << 5;
        self.0
    }

    /// Uniform in `[-scale, scale)`.
    fn uniform(&mut self, scale: f32) -> f32 {
        ((self.next() >> 8) as f32 * (2.0 / 16_777_216.0) - 1.0) * scale
    }
}

/// One dense layer `y = act(W x + b)`, `W` row-major (output, input).
#[inline(always)]
fn layer(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32], relu: bool) {
    for ((yo, row), bias) in y.iter_mut().zip(w.chunks_exact(x.len())).zip(b) {
        let mut acc = *bias;
        for (wi, xi) in row.iter().zip(x) {
            acc += wi * xi;
        }
        *yo = if relu && acc < 0.0 { 0.0 } else { acc };
    }
}

/// The PEARL-sized policy's deterministic action `tanh(mean(obs, z))`.
#[inline(never)]
fn pearl_action(p: &[f32; PEARL_LEN], obs: &[f32; 4], z: &[f32; 5]) -> f32 {
    let mut x = [0.0f32; PEARL_IN];
    x[..4].copy_from_slice(obs);
    x[4..].copy_from_slice(z);
    let (w, rest) = p.split_at(PEARL_W[0] + PEARL_W[1] + PEARL_W[2] + PEARL_W[3]);
    let (w1, w) = w.split_at(PEARL_W[0]);
    let (w2, w) = w.split_at(PEARL_W[1]);
    let (w3, w4) = w.split_at(PEARL_W[2]);
    let (b1, rest) = rest.split_at(PEARL_H);
    let (b2, rest) = rest.split_at(PEARL_H);
    let (b3, b4) = rest.split_at(PEARL_H);
    let (mut h1, mut h2) = ([0.0f32; PEARL_H], [0.0f32; PEARL_H]);
    layer(w1, b1, &x, &mut h1, true);
    layer(w2, b2, &h1, &mut h2, true);
    layer(w3, b3, &h2, &mut h1, true);
    let mut out = [0.0f32];
    layer(w4, b4, &h1, &mut out, false);
    libm::tanhf(out[0])
}

/// `num / den` with three decimals, as integers.
fn ratio_milli(num: u64, den: u64) -> (u64, u64) {
    let m = num * 1000 / den.max(1);
    (m / 1000, m % 1000)
}

#[entry]
fn main() -> ! {
    if !counter::start() {
        host::exit(host::EXIT_FAILED)
    }

    let mut bank = empty_bank();
    if let Err(e) = bank.decode_into(BANK_BLOB) {
        hprintln!("report: bank rejected: {}", host::blob_error_text(e));
        host::exit(host::EXIT_BAD_BANK)
    }
    let Some(pg) = GOLDEN.policies.first() else {
        hprintln!(
            "report: the bank has no golden vectors (the dense network of (b) comes from them)"
        );
        host::exit(host::EXIT_FAILED)
    };
    let Some(dense) = &pg.dense else {
        hprintln!(
            "report: the golden vectors have no dense network (only the hand-made bank (`banks/handmade.bin`) has one)"
        );
        host::exit(host::EXIT_FAILED)
    };
    let Ok(policy) = bank.select(pg.context_id) else {
        host::exit(host::EXIT_EVAL)
    };

    // Observations: the first 16 steps of the policy's own episode.
    let mut obs = [[0.0f32; 4]; 16];
    let Some(params) = app::plant(&policy.context().values) else {
        host::exit(host::EXIT_NOT_CARTPOLE)
    };
    let mut s = app::START;
    obs[0] = observe(&s);
    let mut k = 1;
    let _ = app::run_episode(&policy, &params, s, 15, |_, _, st| {
        s = *st;
        if k < 16 {
            obs[k] = observe(&s);
            k += 1;
        }
    });

    // Calibration: 2n instructions for n = 2,000,001 and n = 1.
    let t_long = ticks(1, |_| spin(black_box(2_000_001)));
    let t_short = ticks(1, |_| spin(black_box(1)));
    let clock = Clock {
        cal_ticks: t_long.saturating_sub(t_short).max(1),
    };

    // (a) The compiled policy.
    let mut out = [0.0f32];
    let a = clock.per_call(4096, &obs, |i| {
        let _ = policy.act(black_box(&obs[i & 15]), &mut out);
        black_box(out[0]);
    });
    // (a') Context switch on every action: select by id, then act.
    let ids: [u32; 2] = [
        pg.context_id,
        GOLDEN
            .policies
            .get(1)
            .map_or(pg.context_id, |p| p.context_id),
    ];
    let a_switch = clock.per_call(4096, &obs, |i| {
        if let Ok(p) = bank.select(black_box(ids[i & 1])) {
            let _ = p.act(black_box(&obs[i & 15]), &mut out);
        }
        black_box(out[0]);
    });

    // (a2) The same policy as generated code (csp-core's codegen, run by the build script).
    let ctx = pg.context_id;
    let a_gen = clock.per_call(4096, &obs, |i| {
        let _ = csp_embedded::generated::csp_act(black_box(ctx), black_box(&obs[i & 15]), &mut out);
        black_box(out[0]);
    });

    // (b) The masked dense network the policy was compiled from, and a fully-on mask.
    let arch = bank.header().arch;
    let (mut w, mut m, mut b) = ([0.0f32; 535], [false; 535], [0.0f32; 39]);
    for &(k, bits) in dense.weights {
        w[k as usize] = f32::from_bits(bits);
        m[k as usize] = true;
    }
    for &(k, bits) in dense.biases {
        b[k as usize] = f32::from_bits(bits);
    }
    let map = policy.program(0).map_or(ActionMap::UNIT, |p| p.map);
    let dense_mask = clock.per_call(256, &obs, |i| {
        let net = NetworkParams {
            weights: &w,
            mask: &m,
            biases: &b,
        };
        let v = evaluate(&arch, &net, black_box(&obs[i & 15])).unwrap_or(0.0);
        black_box(map.apply(libm::tanhf(v)));
    });
    let active = m.iter().filter(|&&x| x).count();
    let mut rng = XorShift(0x2545_F491);
    let (mut wf, mf, mut bf) = ([0.0f32; 535], [true; 535], [0.0f32; 39]);
    wf.iter_mut().for_each(|x| *x = rng.uniform(0.5));
    bf.iter_mut().for_each(|x| *x = rng.uniform(0.1));
    let dense_full = clock.per_call(256, &obs, |i| {
        let net = NetworkParams {
            weights: &wf,
            mask: &mf,
            biases: &bf,
        };
        let v = evaluate(&arch, &net, black_box(&obs[i & 15])).unwrap_or(0.0);
        black_box(map.apply(libm::tanhf(v)));
    });

    // (c) The PEARL-sized MLP, weights generated into RAM, where they fit.
    // SAFETY: the only reference ever made to PEARL, made once here before any use.
    let Some(pearl) = (unsafe { (&raw mut PEARL).as_mut() }) else {
        host::exit(host::EXIT_FAILED)
    };
    let c = match <&mut [f32; PEARL_LEN]>::try_from(&mut pearl[..]) {
        Ok(pearl) => {
            let mut rng = XorShift(0x9E37_79B9);
            let mut at = 0;
            for (l, &nw) in PEARL_W.iter().enumerate() {
                // Uniform in +-1/sqrt(fan_in), PyTorch's default initialisation of a linear layer.
                let scale = if l == 0 { 0.333_333_34 } else { 0.057_735_03 };
                pearl[at..at + nw]
                    .iter_mut()
                    .for_each(|x| *x = rng.uniform(scale));
                at += nw;
            }
            for &nb in &PEARL_B {
                pearl[at..at + nb]
                    .iter_mut()
                    .for_each(|x| *x = rng.uniform(0.05));
                at += nb;
            }
            let pearl: &[f32; PEARL_LEN] = pearl;
            let z = [0.3f32, -0.1, 0.7, 0.05, -0.4];
            Some(clock.per_call(8, &obs, |i| {
                black_box(pearl_action(pearl, black_box(&obs[i & 15]), &z));
            }))
        }
        Err(_) => None,
    };

    // (d) The floor.
    let d = clock.per_call(4096, &obs, |i| {
        black_box(floor::cartpole_action(black_box(&obs[i & 15])));
    });

    // Breakdown of (a) against (d): the interpreter without the squash, the affine sum alone,
    // and the squash alone.
    let a_expr = clock.per_call(4096, &obs, |i| {
        let _ = policy.expressions(black_box(&obs[i & 15]), &mut out);
        black_box(out[0]);
    });
    let d_sum = clock.per_call(4096, &obs, |i| {
        black_box(floor::cartpole_sum(black_box(&obs[i & 15])));
    });
    let tanh = clock.per_call(4096, &obs, |i| {
        black_box(libm::tanhf(black_box(obs[i & 15][2])));
    });

    // Each transcendental operator alone (libm), csp-core's `tanh` (its soft-float kernel where
    // floats are soft, libm's elsewhere), and one add, multiply and divide: the compiler's
    // operation against csp-core's (the compiler's divide is the faster one; csp-core has none).
    let arg = |i: usize| obs[i & 15][2];
    let arg2 = |i: usize| obs[i & 15][3] + 1.5;
    let one = |f: &dyn Fn(f32) -> f32| {
        clock.per_call(1024, &obs, |i| {
            black_box(f(black_box(arg(i))));
        })
    };
    let two = |f: &dyn Fn(f32, f32) -> f32| {
        clock.per_call(1024, &obs, |i| {
            black_box(f(black_box(arg(i)), black_box(arg2(i))));
        })
    };
    let ops = [
        one(&csp_core::softfloat::tanh),
        one(&libm::sinf),
        one(&libm::cosf),
        one(&libm::expf),
        one(&|x| libm::logf(x + 2.0)),
        two(&|a, b| a + b),
        two(&csp_core::softfloat::add),
        two(&|a, b| a * b),
        two(&csp_core::softfloat::mul),
        two(&|a, b| a / b),
        two(&|a, _| a),
    ];

    let cal = clock.cal_ticks;
    let ipt = ratio_milli(CAL_INSTR, cal);
    hprintln!(
        "CSP cost report: instructions per action, target {} (layout {}, QEMU -icount shift=0)",
        csp_embedded::TARGET,
        csp_embedded::LAYOUT
    );
    hprintln!(
        "calibration: {} instructions in {} {} = {}.{:03} instructions each",
        CAL_INSTR,
        cal,
        counter::UNIT,
        ipt.0,
        ipt.1
    );
    hprintln!(
        "bank: {} policies, {} bytes; (a) is context {}",
        bank.len(),
        BANK_BLOB.len(),
        pg.context_id
    );
    hprintln!("| candidate | instructions/action | vs (d) |");
    hprintln!("|---|---:|---:|");
    let row = |name: &str, v: u64| {
        let r = ratio_milli(v, d);
        hprintln!("| {} | {} | {}.{:03}x |", name, v, r.0, r.1);
    };
    row("(a) compiled CSP policy (policy.act)", a);
    row(
        "(a') select(context id) + act, switching every action",
        a_switch,
    );
    row(
        "(a2) the same policy as generated code (csp codegen, dispatch by id)",
        a_gen,
    );
    hprintln!(
        "| (b) masked dense arch-0, n=4 (535 W, 39 B), policy's mask ({} active) | {} | {}.{:03}x |",
        active,
        dense_mask,
        ratio_milli(dense_mask, d).0,
        ratio_milli(dense_mask, d).1
    );
    row(
        "(b') masked dense arch-0, fully-on mask (535 active)",
        dense_full,
    );
    match c {
        Some(c) => hprintln!(
            "| (c) PEARL MLP 9-300-300-300-1, ReLU, f32 ({} parameters) | {} | {}.{:03}x |",
            PEARL_LEN,
            c,
            ratio_milli(c, d).0,
            ratio_milli(c, d).1
        ),
        None => hprintln!(
            "| (c) PEARL MLP 9-300-300-300-1, ReLU, f32 ({} parameters) | does not fit ({} bytes of RAM) | |",
            PEARL_LEN,
            csp_embedded::RAM_BYTES
        ),
    }
    row(
        "(d) hand-written tanh(c1*theta + c2*theta_dot + b), the floor",
        d,
    );
    hprintln!(
        "breakdown: policy.expressions (checks + program, no squash) {}, affine sum alone {}, libm::tanhf alone {}",
        a_expr,
        d_sum,
        tanh
    );
    hprintln!(
        "operators alone: csp-core tanh {} (soft-float kernel: {}), sinf {}, cosf {}, expf {}, logf {}; \
add {} (csp-core {}), mul {} ({}), div {}; each with a call of {}",
        ops[0],
        csp_core::softfloat::IN_USE,
        ops[1],
        ops[2],
        ops[3],
        ops[4],
        ops[5],
        ops[6],
        ops[7],
        ops[8],
        ops[9],
        ops[10]
    );
    let ad = ratio_milli(a, d);
    let ad_ok = 2 * a <= 3 * d;
    let gd = ratio_milli(a_gen, d);
    hprintln!(
        "(a2)/(d) = {}.{:03}x (target <= 1.5x: {})",
        gd.0,
        gd.1,
        if 2 * a_gen <= 3 * d { "met" } else { "NOT met" }
    );
    if let Some(c) = c {
        let ca = ratio_milli(c, a);
        hprintln!(
            "(c)/(a) = {}.{:03}x (target >= 1000x: {}); (c)/(a2) = {}x",
            ca.0,
            ca.1,
            if c >= 1000 * a { "met" } else { "NOT met" },
            c / a_gen.max(1)
        );
    }
    hprintln!(
        "(a)/(d) = {}.{:03}x (target <= 1.5x: {})",
        ad.0,
        ad.1,
        if ad_ok { "met" } else { "NOT met" }
    );
    // One line for scripts: the README's table of cost per target is made from these.
    let mut out = host::Out::stdout();
    out.str("summary: target=").str(csp_embedded::TARGET);
    out.str(" interpreted=")
        .u64(a)
        .str(" generated=")
        .u64(a_gen);
    out.str(" floor=")
        .u64(d)
        .str(" tanhf=")
        .u64(tanh)
        .str(" csp_tanh=")
        .u64(ops[0])
        .str(" mlp=");
    match c {
        Some(c) => out.u64(c),
        None => out.str("none"),
    };
    out.nl();
    host::exit(host::EXIT_OK)
}
