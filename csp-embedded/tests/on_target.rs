//! On-target tests, run on every target's core under QEMU by `cargo test` (a `harness = false` test
//! with its own entry point). Each test prints one line; the last line is `N passed, M failed`
//! and the exit status is non-zero when any test failed.
//!
//! The golden vectors were computed by csp-core on the host (x86); here the device recomputes
//! them and compares bit for bit (`f32::to_bits`, `f64::to_bits`). They come with any bank: the
//! hand-made bank (`banks/handmade.bin`) (with its dense networks and coefficients, and `must_balance: true`) or
//! an exported one (`make-firmware-bank --golden-for`: no dense networks, so the dense and floor
//! tests skip; `must_balance: false`, so the closed-loop tests check the trajectory up to the step
//! the pole fell and report how long it stayed up).
#![no_std]
#![no_main]

use core::hint::black_box;
use csp_core::blob::{FRAME_LEN, crc32};
use csp_core::dense::{NetworkParams, evaluate};
use csp_core::plants::cartpole::CartPoleState;
use csp_core::{BlobError, CapacityError, EvalError, PolicyBank};
use csp_embedded::golden::{DenseGolden, Expect, GOLDEN, PolicyGolden};
use csp_embedded::{
    BANK_BLOB, BANK_LEN, Bank, MAX_POLICIES, POOL, app, empty_bank, entry, floor, host, hprintln,
};

csp_embedded::fault_handler!();
csp_embedded::panic_handler!();

// The tests need about three banks of RAM, as statics: the bank they all decode into
// (`bank_slot`) and the bad-update test's double buffer; and a few KB of stack, blob copies
// included. The micro:bit's 16 KiB is too little for the larger banks; its 32 KiB variant
// (`--features mps2-full` on thumbv6m-none-eabi) holds every bank's tests.
const _: () = assert!(
    3 * core::mem::size_of::<Bank>() + 2 * BANK_LEN + 4096 <= csp_embedded::RAM_BYTES,
    "the on-target tests need more RAM than this layout has: build them with `--features mps2-full`"
);

/// Why a test failed: what, and up to three values (printed in hexadecimal).
struct Fail {
    what: &'static str,
    vals: [u64; 3],
}

enum Outcome {
    Pass,
    Skip(&'static str),
}

type TestResult = Result<Outcome, Fail>;

fn fail(what: &'static str, a: u64, b: u64, c: u64) -> Fail {
    Fail {
        what,
        vals: [a, b, c],
    }
}

macro_rules! ensure {
    ($cond:expr, $what:expr) => {
        ensure!($cond, $what, 0, 0, 0)
    };
    ($cond:expr, $what:expr, $a:expr, $b:expr, $c:expr) => {
        if !$cond {
            return Err(fail($what, $a as u64, $b as u64, $c as u64));
        }
    };
}

/// The embedded bank, decoded afresh for each test into [`bank_slot`].
fn bank() -> Result<&'static mut Bank, Fail> {
    let bank = bank_slot();
    bank.decode_into(BANK_BLOB)
        .map_err(|_| fail("the embedded bank does not decode", 0, 0, 0))?;
    Ok(bank)
}

/// The one bank that the tests decode into, a static: a bank is several KB (6.3 KB for the
/// every-operator bank), and banks held by value on the stack were copied by every move, four
/// at the peak, more than the Cortex-M0's RAM.
fn bank_slot() -> &'static mut Bank {
    static mut SLOT: Option<Bank> = None;
    // SAFETY: the tests run one after another on one core, and each lets go of the reference it
    // got before the next call.
    let slot = unsafe { &mut *core::ptr::addr_of_mut!(SLOT) };
    slot.get_or_insert_with(empty_bank)
}

/// The golden policies, or a skip when the bank came without golden vectors.
fn golden() -> Result<Result<&'static [PolicyGolden], Outcome>, Fail> {
    if GOLDEN.policies.is_empty() {
        return Ok(Err(Outcome::Skip("no golden vectors for this bank")));
    }
    let crc = u32::from_le_bytes([BANK_BLOB[12], BANK_BLOB[13], BANK_BLOB[14], BANK_BLOB[15]]);
    ensure!(
        crc == GOLDEN.bank_crc,
        "the golden vectors belong to another bank",
        crc,
        GOLDEN.bank_crc,
        0
    );
    Ok(Ok(GOLDEN.policies))
}

macro_rules! golden_or_skip {
    () => {
        match golden()? {
            Ok(g) => g,
            Err(skip) => return Ok(skip),
        }
    };
}

fn obs_of(bits: &[u32; 4]) -> [f32; 4] {
    bits.map(f32::from_bits)
}

/// What the device computed, as a number for a failure report (see [`Expect::code`]).
fn code_of(r: Result<f32, EvalError>) -> u64 {
    Expect::of(r).map_or(0xEFFF_FFFF, Expect::code)
}

/// Whether the generated dispatcher's result is the golden one (it reports the same errors as
/// csp-core's `act`, without the index).
fn generated_matches(
    want: Expect,
    r: Result<(), csp_embedded::generated::CspActError>,
    out: f32,
) -> bool {
    use csp_embedded::generated::CspActError as G;
    match (want, r) {
        (Expect::Bits(b), Ok(())) => out.to_bits() == b,
        (Expect::NonFiniteObservation(_), Err(G::NonFiniteObservation)) => true,
        (Expect::NonFiniteAction(_), Err(G::NonFiniteAction)) => true,
        _ => false,
    }
}

fn bank_decodes_with_golden_contexts() -> TestResult {
    let bank = bank()?;
    let g = golden_or_skip!();
    ensure!(
        bank.len() == g.len(),
        "policy count differs from the golden",
        bank.len(),
        g.len(),
        0
    );
    ensure!(
        bank.len() >= 3,
        "fewer than three policies",
        bank.len(),
        0,
        0
    );
    ensure!(app::is_cartpole(bank), "not a CartPole bank");
    for (i, pg) in g.iter().enumerate() {
        let p = bank
            .policy(i)
            .ok_or(fail("policy missing", i as u64, 0, 0))?;
        ensure!(
            p.context().id == pg.context_id,
            "context id",
            i,
            p.context().id,
            pg.context_id
        );
        let v = &p.context().values;
        ensure!(
            v.len() == pg.context_values.len(),
            "context value count",
            i,
            v.len(),
            0
        );
        for (k, (x, &bits)) in v.iter().zip(pg.context_values).enumerate() {
            ensure!(x.to_bits() == bits, "context value bits", i, k, x.to_bits());
        }
    }
    Ok(Outcome::Pass)
}

fn golden_actions_bit_exact() -> TestResult {
    let bank = bank()?;
    let g = golden_or_skip!();
    let (mut values, mut errors) = (0u32, 0u32);
    for (i, pg) in g.iter().enumerate() {
        let p = bank
            .policy(i)
            .ok_or(fail("policy missing", i as u64, 0, 0))?;
        for (k, o) in pg.observations.iter().enumerate() {
            let obs = obs_of(o);
            let (mut e, mut a) = ([0.0f32], [0.0f32]);
            let expression = p.expressions(&obs, &mut e).map(|()| e[0]);
            let action = p.act(&obs, &mut a).map(|()| a[0]);
            ensure!(
                pg.expressions[k].matches(expression),
                "expression (policy, obs, device bits or error code)",
                i,
                k,
                code_of(expression)
            );
            ensure!(
                pg.actions[k].matches(action),
                "action (policy, obs, device bits or error code)",
                i,
                k,
                code_of(action)
            );
            match pg.actions[k] {
                Expect::Bits(_) => values += 1,
                _ => errors += 1,
            }
        }
    }
    hprintln!(
        "  {} actions bit for bit, {} errors error for error",
        values,
        errors
    );
    Ok(Outcome::Pass)
}

/// The flat network a golden policy was compiled from.
struct Net {
    w: [f32; 535],
    m: [bool; 535],
    b: [f32; 39],
}

fn golden_net(dense: &DenseGolden) -> Net {
    let mut net = Net {
        w: [0.0; 535],
        m: [false; 535],
        b: [0.0; 39],
    };
    for &(k, bits) in dense.weights {
        net.w[k as usize] = f32::from_bits(bits);
        net.m[k as usize] = true;
    }
    for &(k, bits) in dense.biases {
        net.b[k as usize] = f32::from_bits(bits);
    }
    net
}

fn dense_network_matches_golden() -> TestResult {
    let g = golden_or_skip!();
    if g.iter().all(|pg| pg.dense.is_none()) {
        return Ok(Outcome::Skip(
            "no dense networks in the golden vectors (an exported bank)",
        ));
    }
    let arch = csp_core::Arch::new(csp_core::ArchKind::Arranged0, 4)
        .map_err(|_| fail("arch 0 for n = 4", 0, 0, 0))?;
    ensure!(
        arch.num_weights() == 535 && arch.num_biases() == 39,
        "arch-0 sizes for n = 4"
    );
    for (i, pg) in g.iter().enumerate() {
        let Some(dense) = &pg.dense else {
            return Err(fail("policy without its dense network", i as u64, 0, 0));
        };
        let net = golden_net(dense);
        let params = NetworkParams {
            weights: &net.w,
            mask: &net.m,
            biases: &net.b,
        };
        for (k, o) in pg.observations.iter().enumerate() {
            let v = evaluate(&arch, &params, &obs_of(o));
            ensure!(
                pg.expressions[k].matches(v),
                "dense result (policy, obs, device bits or error code)",
                i,
                k,
                code_of(v)
            );
        }
    }
    Ok(Outcome::Pass)
}

fn generated_code_matches_golden() -> TestResult {
    // The build script's codegen of the same bank: plain functions, no interpreter, same bits.
    let g = golden_or_skip!();
    for pg in g {
        for (k, o) in pg.observations.iter().enumerate() {
            let mut out = [7.0f32];
            let r =
                csp_embedded::generated::csp_act(pg.context_id, black_box(&obs_of(o)), &mut out);
            ensure!(
                generated_matches(pg.actions[k], r, out[0]),
                "generated action (obs, device bits, host bits or error code)",
                k,
                out[0].to_bits(),
                pg.actions[k].code()
            );
            ensure!(
                r.is_ok() || out[0] == 7.0,
                "generated code touched out on error"
            );
        }
    }
    let mut out = [0.0f32];
    ensure!(
        csp_embedded::generated::csp_act(u32::MAX, &[0.0; 4], &mut out)
            == Err(csp_embedded::generated::CspActError::UnknownContext),
        "generated dispatcher rejects an unknown context"
    );
    Ok(Outcome::Pass)
}

fn floor_matches_first_policy() -> TestResult {
    let g = golden_or_skip!();
    if !floor::HAS_COEFS {
        return Ok(Outcome::Skip(
            "no hand-made coefficients in the golden vectors (an exported bank)",
        ));
    }
    let pg = &g[0];
    ensure!(
        pg.coefs == Some([floor::C1.to_bits(), floor::C2.to_bits(), floor::B.to_bits()]),
        "floor coefficients"
    );
    // The floor is the bare formula, without act's checks: it is compared where act gives a
    // value.
    for (k, o) in pg.observations.iter().enumerate() {
        let Some(want) = pg.actions[k].bits() else {
            continue;
        };
        let a = floor::cartpole_action(black_box(&obs_of(o)));
        ensure!(
            a.to_bits() == want,
            "floor action bits (obs, device)",
            k,
            a.to_bits(),
            0
        );
    }
    Ok(Outcome::Pass)
}

fn context_switching_across_contexts() -> TestResult {
    let bank = bank()?;
    let g = golden_or_skip!();
    let n = g.len();
    let mut seen = [false; MAX_POLICIES];
    let mut last = usize::MAX;
    let mut switches = 0;
    for k in 0..120usize {
        // A scrambled schedule that changes context on most steps and visits every one.
        let j = (k * 7 + k / 3) % n;
        let pg = &g[j];
        let p = bank
            .select(pg.context_id)
            .map_err(|_| fail("select failed", pg.context_id as u64, 0, 0))?;
        ensure!(
            p.index() == j,
            "select picked the wrong policy",
            pg.context_id,
            p.index(),
            j
        );
        let o = k % pg.observations.len();
        let mut a = [0.0f32];
        let action = p.act(&obs_of(&pg.observations[o]), &mut a).map(|()| a[0]);
        ensure!(
            pg.actions[o].matches(action),
            "action after a switch (policy, obs, device bits or error code)",
            j,
            o,
            code_of(action)
        );
        seen[j] = true;
        if j != last {
            switches += 1;
        }
        last = j;
    }
    let distinct = seen.iter().filter(|&&s| s).count();
    ensure!(
        distinct >= 3,
        "fewer than three contexts visited",
        distinct,
        0,
        0
    );
    ensure!(switches >= 60, "too few context switches", switches, 0, 0);
    Ok(Outcome::Pass)
}

fn unknown_context_is_an_error() -> TestResult {
    let bank = bank()?;
    let id = (0..u32::MAX)
        .find(|id| bank.iter().all(|p| p.context().id != *id))
        .unwrap_or(0);
    ensure!(
        matches!(bank.select(id), Err(EvalError::NoSuchPolicy)),
        "unknown context accepted",
        id,
        0,
        0
    );
    ensure!(
        bank.policy(bank.len()).is_none(),
        "policy index past the end accepted"
    );
    Ok(Outcome::Pass)
}

fn non_finite_observation_is_rejected() -> TestResult {
    let bank = bank()?;
    let p = bank.policy(0).ok_or(fail("empty bank", 0, 0, 0))?;
    let mut a = [7.0f32];
    let r = p.act(&[0.0, 0.0, f32::NAN, 0.0], &mut a);
    ensure!(
        r == Err(EvalError::NonFiniteObservation { index: 2 }),
        "NaN observation accepted"
    );
    let r = p.act(&[f32::INFINITY, 0.0, 0.0, 0.0], &mut a);
    ensure!(
        r == Err(EvalError::NonFiniteObservation { index: 0 }),
        "infinite observation accepted"
    );
    ensure!(a[0] == 7.0, "output touched on error");
    ensure!(
        p.act(&[0.0; 3], &mut a) == Err(EvalError::ObservationLength),
        "short observation accepted"
    );
    Ok(Outcome::Pass)
}

/// Bytes of the corruption buffer: the blob and one trailing byte.
const COPY_CAP: usize = BANK_LEN + 1;

/// A copy of the embedded blob in RAM, to corrupt.
struct Copy {
    buf: [u8; COPY_CAP],
    len: usize,
}

impl Copy {
    fn new() -> Result<Self, Fail> {
        let len = BANK_BLOB.len();
        ensure!(
            len < COPY_CAP && len > FRAME_LEN,
            "blob does not fit the test buffer",
            len,
            0,
            0
        );
        let mut buf = [0u8; COPY_CAP];
        buf[..len].copy_from_slice(BANK_BLOB);
        Ok(Copy { buf, len })
    }

    fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// Rewrites the frame's CRC so that only the payload change is seen.
    fn fix_crc(&mut self) {
        let crc = crc32(&self.buf[FRAME_LEN..self.len]);
        self.buf[12..16].copy_from_slice(&crc.to_le_bytes());
    }
}

fn expect_err(bytes: &[u8], want: BlobError) -> Result<(), Fail> {
    match bank_slot().decode_into(bytes) {
        Err(e) if e == want => Ok(()),
        Err(_) => Err(fail(
            "rejected with the wrong error",
            bytes.len() as u64,
            0,
            0,
        )),
        Ok(()) => Err(fail("corrupt blob accepted", bytes.len() as u64, 0, 0)),
    }
}

fn corrupt_checksum_is_rejected() -> TestResult {
    let mut c = Copy::new()?;
    let mid = FRAME_LEN + (c.len - FRAME_LEN) / 2;
    c.buf[mid] ^= 0x40;
    expect_err(c.bytes(), BlobError::Checksum)?;
    let mut c = Copy::new()?;
    c.buf[13] ^= 0x01;
    expect_err(c.bytes(), BlobError::Checksum)?;
    Ok(Outcome::Pass)
}

fn truncated_blob_is_rejected() -> TestResult {
    let c = Copy::new()?;
    expect_err(&c.bytes()[..c.len - 1], BlobError::Truncated)?;
    expect_err(&c.bytes()[..FRAME_LEN], BlobError::Truncated)?;
    expect_err(&c.bytes()[..10], BlobError::Truncated)?;
    expect_err(&[], BlobError::Truncated)?;
    Ok(Outcome::Pass)
}

fn wrong_version_is_rejected() -> TestResult {
    let mut c = Copy::new()?;
    c.buf[4..6].copy_from_slice(&2u16.to_le_bytes());
    expect_err(c.bytes(), BlobError::UnsupportedVersion { found: 2 })?;
    c.buf[4..6].copy_from_slice(&0xFFFFu16.to_le_bytes());
    expect_err(c.bytes(), BlobError::UnsupportedVersion { found: 0xFFFF })?;
    Ok(Outcome::Pass)
}

fn bad_magic_is_rejected() -> TestResult {
    let mut c = Copy::new()?;
    c.buf[0] = b'X';
    expect_err(c.bytes(), BlobError::BadMagic)?;
    Ok(Outcome::Pass)
}

fn trailing_bytes_are_rejected() -> TestResult {
    let mut c = Copy::new()?;
    c.len += 1;
    expect_err(c.bytes(), BlobError::TrailingBytes)?;
    Ok(Outcome::Pass)
}

fn malformed_record_with_valid_crc_is_rejected() -> TestResult {
    // Payload byte 0 is the architecture kind: 0x7F names none.
    let mut c = Copy::new()?;
    c.buf[FRAME_LEN] = 0x7F;
    c.fix_crc();
    expect_err(c.bytes(), BlobError::Malformed)?;
    // Drop the payload's last byte and shorten the declared length to match: a record ends early.
    let mut c = Copy::new()?;
    c.len -= 1;
    let payload = (c.len - FRAME_LEN) as u32;
    c.buf[8..12].copy_from_slice(&payload.to_le_bytes());
    c.fix_crc();
    expect_err(c.bytes(), BlobError::Truncated)?;
    Ok(Outcome::Pass)
}

fn capacity_too_small_is_rejected() -> TestResult {
    let n = bank()?.len();
    ensure!(n >= 2, "bank too small for this test", n, 0, 0);
    let r = PolicyBank::<1, 64>::decode(BANK_BLOB).map(|_| ());
    ensure!(
        r == Err(BlobError::Capacity(CapacityError::Policies)),
        "too many policies accepted"
    );
    let r = PolicyBank::<MAX_POLICIES, 1>::decode(BANK_BLOB).map(|_| ());
    ensure!(
        r == Err(BlobError::Capacity(CapacityError::Pool)),
        "too small pools accepted"
    );
    Ok(Outcome::Pass)
}

fn failed_decode_leaves_bank_empty_then_recovers() -> TestResult {
    let bank = bank()?;
    let n = bank.len();
    let mut c = Copy::new()?;
    c.buf[FRAME_LEN] ^= 0xFF;
    ensure!(
        bank.decode_into(c.bytes()) == Err(BlobError::Checksum),
        "corrupt blob accepted"
    );
    ensure!(
        bank.is_empty(),
        "a failed decode left policies behind",
        bank.len(),
        0,
        0
    );
    ensure!(bank.select(1).is_err(), "select on an empty bank succeeded");
    ensure!(
        bank.decode_into(BANK_BLOB).is_ok(),
        "good blob rejected after a bad one"
    );
    ensure!(
        bank.len() == n,
        "policy count after recovery",
        bank.len(),
        n,
        0
    );
    Ok(Outcome::Pass)
}

/// The serving bank of the update test: two banks, one serving and one to decode into.
type Serving = csp_core::ServingBank<MAX_POLICIES, POOL>;

/// What the serving bank computes for every context on a few observations (action bits, or the
/// error), hashed, to compare.
fn serving_fingerprint(s: &Serving) -> Result<u32, Fail> {
    let mut h = 0x811C_9DC5u32;
    for p in s.bank().iter() {
        for o in [[0.0f32, 0.0, 0.03, 0.0], [0.1, -0.2, -0.05, 0.3]] {
            let mut a = [0.0f32];
            let r = p.act(&o, &mut a).map(|()| a[0]);
            h = (h ^ code_of(r) as u32).wrapping_mul(0x0100_0193);
        }
        h = (h ^ p.context().id).wrapping_mul(0x0100_0193);
    }
    Ok(h)
}

fn bad_updates_keep_the_last_good_bank_serving() -> TestResult {
    // Statics, not stack values: two banks and a blob buffer are several KB.
    static mut SERVING: Serving = Serving::new();
    // SAFETY: single-threaded test binary; this is the only reference to the static.
    let serving = unsafe { &mut *core::ptr::addr_of_mut!(SERVING) };
    ensure!(
        serving.update(BANK_BLOB).is_ok(),
        "the embedded bank does not load"
    );
    let want = serving_fingerprint(serving)?;
    let n = serving.bank().len();
    let mut rejected = 0u32;
    let mut check = |serving: &mut Serving, bytes: &[u8], want_err: Option<BlobError>| {
        let r = serving.update(bytes);
        match (r, want_err) {
            (Ok(()), _) => return Err(fail("bad update accepted", bytes.len() as u64, 0, 0)),
            (Err(e), Some(w)) if e != w => {
                return Err(fail(
                    "bad update gave the wrong error",
                    bytes.len() as u64,
                    0,
                    0,
                ));
            }
            _ => {}
        }
        rejected += 1;
        ensure!(
            serving.bank().len() == n,
            "serving bank changed size",
            n,
            0,
            0
        );
        let got = serving_fingerprint(serving)?;
        ensure!(
            got == want,
            "serving bank's actions changed",
            got,
            want,
            bytes.len()
        );
        Ok(())
    };
    let mut c = Copy::new()?;
    let len = c.len;
    // Every truncation and every single-bit flip for banks up to 512 bytes (CRC-32 catches every
    // flip: the frame's fields, the reserved bytes or the checksum). A larger bank (a barely
    // pruned export is 30 KB) is sampled with an even stride, frame bits always included, so
    // the test stays within seconds under QEMU.
    let trunc_step = (len / 512).max(1);
    let bit_step = (len * 8 / 4096).max(1);
    let mut tried = 0u32;
    for l in (0..len).step_by(trunc_step).chain([len - 1]) {
        check(serving, &c.bytes()[..l], Some(BlobError::Truncated))?;
        tried += 1;
    }
    let bits = (0..FRAME_LEN * 8).chain((FRAME_LEN * 8..len * 8).step_by(bit_step));
    for bit in bits {
        c.buf[bit / 8] ^= 1 << (bit % 8);
        check(serving, c.bytes(), None)?;
        c.buf[bit / 8] ^= 1 << (bit % 8);
        tried += 1;
    }
    // Oversized: a byte past the declared payload, and a frame declaring far more than it holds.
    c.len = len + 1;
    check(serving, c.bytes(), Some(BlobError::TrailingBytes))?;
    c.len = len;
    let declared = u32::MAX;
    c.buf[8..12].copy_from_slice(&declared.to_le_bytes());
    check(serving, c.bytes(), Some(BlobError::Truncated))?;
    let mut c = Copy::new()?;
    // A payload change behind a valid checksum: the record decoder rejects it.
    c.buf[FRAME_LEN] = 0x7F;
    c.fix_crc();
    check(serving, c.bytes(), Some(BlobError::Malformed))?;
    ensure!(
        rejected == tried + 3,
        "not every update was rejected",
        rejected,
        tried,
        0
    );
    // A good update still takes over.
    ensure!(
        serving.update(BANK_BLOB).is_ok(),
        "good update rejected after bad ones"
    );
    ensure!(
        serving_fingerprint(serving)? == want,
        "reloaded bank acts differently"
    );
    hprintln!(
        "  {} bad updates rejected, the last good bank served throughout",
        rejected
    );
    Ok(Outcome::Pass)
}

fn huge_observations_give_a_bounded_action_or_an_error() -> TestResult {
    let bank = bank()?;
    let mut cases = 0u32;
    for p in bank.iter() {
        for v in [3e38f32, -3e38, 1e30, -1e30, 1e20, f32::MAX, f32::MIN] {
            for slot in 0..4 {
                let mut o = [0.01f32, -0.02, 0.03, 0.0];
                o[slot] = v;
                o[(slot + 1) % 4] = -v;
                let mut a = [7.0f32];
                match p.act(&o, &mut a) {
                    Ok(()) => {
                        let m = p.program(0).ok_or(fail("no program", 0, 0, 0))?.map;
                        ensure!(
                            a[0].is_finite() && a[0] >= m.low && a[0] <= m.high,
                            "action outside its box",
                            a[0].to_bits(),
                            slot,
                            0
                        );
                    }
                    Err(EvalError::NonFiniteAction { .. }) => {
                        ensure!(a[0] == 7.0, "output touched on error")
                    }
                    Err(_) => return Err(fail("unexpected error on a huge observation", 0, 0, 0)),
                }
                cases += 1;
            }
        }
    }
    ensure!(cases > 0, "no policy checked");
    Ok(Outcome::Pass)
}

fn closed_loop_matches_host_trajectory() -> TestResult {
    let bank = bank()?;
    let g = golden_or_skip!();
    ensure!(
        GOLDEN.steps == app::STEPS,
        "golden episode length",
        GOLDEN.steps,
        app::STEPS,
        0
    );
    for (i, pg) in g.iter().enumerate() {
        let p = bank
            .select(pg.context_id)
            .map_err(|_| fail("select failed", i as u64, 0, 0))?;
        let plant = app::plant(&p.context().values);
        let (Some(params), Some(ep)) = (plant, &pg.episode) else {
            // The host had no plant for these context values either: nothing to run.
            ensure!(
                plant.is_none() && pg.episode.is_none(),
                "the host and the device disagree on the context's plant",
                i,
                0,
                0
            );
            hprintln!("  context {}: no CartPole plant, no episode", pg.context_id);
            continue;
        };
        // The host ran every step up to and including the one that reached a terminal state;
        // a step whose action was an error ended the episode without acting.
        let ran = match (ep.error, ep.balanced == app::STEPS) {
            (Some(_), _) => ep.balanced,
            (None, true) => app::STEPS,
            (None, false) => ep.balanced + 1,
        };
        ensure!(
            ep.balanced <= app::STEPS && ep.actions.len() == ran && ep.states.len() == ran + 1,
            "golden trajectory length (policy, balanced, actions)",
            i,
            ep.balanced,
            ep.actions.len()
        );
        let s0: CartPoleState = ep.states[0].map(f64::from_bits);
        let mut first_bad: Option<(usize, u64)> = None;
        let mut visited = 0usize;
        let result = app::run_episode(&p, &params, s0, app::STEPS, |t, a, s| {
            visited += 1;
            if first_bad.is_some() {
                return;
            }
            match (ep.actions.get(t), ep.states.get(t + 1)) {
                (Some(&ga), _) if a.to_bits() != ga => {
                    first_bad = Some((t, u64::from(a.to_bits())))
                }
                (Some(_), Some(gs)) if s.map(f64::to_bits) == *gs => {}
                (Some(_), _) => first_bad = Some((t, s[2].to_bits())),
                // The device goes on after the host's episode ended.
                (None, _) => first_bad = Some((t, u64::MAX)),
            }
        });
        if let Some((t, got)) = first_bad {
            return Err(fail(
                "trajectory differs from the host (policy, step, device bits)",
                i as u64,
                t as u64,
                got,
            ));
        }
        let (balanced, error) = match result {
            Ok(n) => (n, None),
            Err(e) => (visited, Some(e)),
        };
        ensure!(
            visited == ran && balanced == ep.balanced,
            "the device's episode ended at another step than the host's (policy, device, host)",
            i,
            balanced,
            ep.balanced
        );
        match (ep.error, error) {
            (None, None) => {}
            (Some(want), Some(e)) if want.matches(Err(e)) => {}
            _ => {
                return Err(fail(
                    "the episode's evaluation error differs from the host's (policy, step, device)",
                    i as u64,
                    visited as u64,
                    error.map_or(0, |e| code_of(Err(e))),
                ));
            }
        }
        hprintln!(
            "  context {}: {} steps equal to the host's bit for bit; the pole stayed up {} of {} steps{}",
            pg.context_id,
            visited,
            balanced,
            app::STEPS,
            if error.is_some() {
                ", then the same evaluation error"
            } else {
                ""
            }
        );
        if GOLDEN.must_balance {
            ensure!(
                balanced == app::STEPS,
                "the pole fell (policy, steps)",
                i,
                balanced,
                0
            );
        }
    }
    Ok(Outcome::Pass)
}

fn app_start_closed_loop_every_context() -> TestResult {
    // The application's own start (`app::START`): every context must balance for a bank whose
    // golden vectors say so (the hand-made bank (`banks/handmade.bin`)); otherwise the steps are reported.
    let bank = bank()?;
    ensure!(
        bank.len() >= 3,
        "fewer than three contexts",
        bank.len(),
        0,
        0
    );
    for p in bank.iter() {
        let id = p.context().id;
        let Some(params) = app::plant(&p.context().values) else {
            ensure!(!GOLDEN.must_balance, "no plant for context", id, 0, 0);
            hprintln!("  context {}: no CartPole plant, no episode", id);
            continue;
        };
        let mut ran = 0usize;
        let result = app::run_episode(&p, &params, app::START, app::STEPS, |_, _, _| ran += 1);
        if GOLDEN.must_balance {
            let n = result.map_err(|_| fail("evaluation error", id as u64, ran as u64, 0))?;
            ensure!(n == app::STEPS, "the pole fell (context, steps)", id, n, 0);
        } else {
            hprintln!(
                "  context {}: the pole stayed up {} of {} steps from app::START{}",
                id,
                result.unwrap_or(ran),
                app::STEPS,
                if result.is_err() {
                    ", then an evaluation error"
                } else {
                    ""
                }
            );
        }
    }
    Ok(Outcome::Pass)
}

/// A named test.
type Test = (&'static str, fn() -> TestResult);

const TESTS: &[Test] = &[
    (
        "bank_decodes_with_golden_contexts",
        bank_decodes_with_golden_contexts,
    ),
    ("golden_actions_bit_exact", golden_actions_bit_exact),
    ("dense_network_matches_golden", dense_network_matches_golden),
    (
        "generated_code_matches_golden",
        generated_code_matches_golden,
    ),
    ("floor_matches_first_policy", floor_matches_first_policy),
    (
        "context_switching_across_contexts",
        context_switching_across_contexts,
    ),
    ("unknown_context_is_an_error", unknown_context_is_an_error),
    (
        "non_finite_observation_is_rejected",
        non_finite_observation_is_rejected,
    ),
    ("corrupt_checksum_is_rejected", corrupt_checksum_is_rejected),
    ("truncated_blob_is_rejected", truncated_blob_is_rejected),
    ("wrong_version_is_rejected", wrong_version_is_rejected),
    ("bad_magic_is_rejected", bad_magic_is_rejected),
    ("trailing_bytes_are_rejected", trailing_bytes_are_rejected),
    (
        "malformed_record_with_valid_crc_is_rejected",
        malformed_record_with_valid_crc_is_rejected,
    ),
    (
        "capacity_too_small_is_rejected",
        capacity_too_small_is_rejected,
    ),
    (
        "failed_decode_leaves_bank_empty_then_recovers",
        failed_decode_leaves_bank_empty_then_recovers,
    ),
    (
        "bad_updates_keep_the_last_good_bank_serving",
        bad_updates_keep_the_last_good_bank_serving,
    ),
    (
        "huge_observations_give_a_bounded_action_or_an_error",
        huge_observations_give_a_bounded_action_or_an_error,
    ),
    (
        "closed_loop_matches_host_trajectory",
        closed_loop_matches_host_trajectory,
    ),
    (
        "app_start_closed_loop_every_context",
        app_start_closed_loop_every_context,
    ),
];

#[entry]
fn main() -> ! {
    hprintln!(
        "running {} on-target tests (bank: {} bytes, {} golden policies, must_balance {}, target {}, layout {})",
        TESTS.len(),
        BANK_BLOB.len(),
        GOLDEN.policies.len(),
        GOLDEN.must_balance,
        csp_embedded::TARGET,
        csp_embedded::LAYOUT
    );
    let (mut passed, mut failed, mut skipped) = (0u32, 0u32, 0u32);
    for (name, test) in TESTS {
        match test() {
            Ok(Outcome::Pass) => {
                passed += 1;
                hprintln!("test {} ... ok", name);
            }
            Ok(Outcome::Skip(why)) => {
                skipped += 1;
                hprintln!("test {} ... skipped ({})", name, why);
            }
            Err(f) => {
                failed += 1;
                let [a, b, c] = f.vals;
                hprintln!(
                    "test {} ... FAILED: {} [{:#x}, {:#x}, {:#x}]",
                    name,
                    f.what,
                    a,
                    b,
                    c
                );
            }
        }
    }
    if skipped > 0 {
        hprintln!("{} passed, {} failed, {} skipped", passed, failed, skipped);
    } else {
        hprintln!("{} passed, {} failed", passed, failed);
    }
    host::exit(if failed == 0 {
        host::EXIT_OK
    } else {
        host::EXIT_FAILED
    })
}
