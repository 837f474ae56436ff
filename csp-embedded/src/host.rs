//! Semihosting output without `core::fmt`, and the exit codes of the firmware.
//!
//! Only text, decimal integers and hexadecimal bits are written: no float formatting, so the
//! inference firmware carries none of that code. The semihosting calls are this crate's own, the
//! same on every core: `bkpt 0xab` on Arm, the `slli`/`ebreak`/`srai` sequence on RISC-V, each
//! with the operation in the first argument register and its parameter block in the second.
//! QEMU serves them with `-semihosting-config enable=on`.

use core::sync::atomic::{AtomicUsize, Ordering};

/// Exit code: everything ran and every policy kept the pole up.
pub const EXIT_OK: u8 = 0;
/// Exit code: a test failed or a policy let the pole fall.
pub const EXIT_FAILED: u8 = 1;
/// Exit code: the embedded bank was rejected (corrupt or incompatible blob).
pub const EXIT_BAD_BANK: u8 = 2;
/// Exit code: the bank decoded but is not a CartPole bank (observation or action size, context).
pub const EXIT_NOT_CARTPOLE: u8 = 3;
/// Exit code: a context of the bank has no policy to select.
pub const EXIT_EVAL: u8 = 4;
/// Exit code: a panic.
pub const EXIT_PANIC: u8 = 101;
/// Exit code: a hard fault.
pub const EXIT_FAULT: u8 = 102;

/// Semihosting operation numbers (the Arm semihosting specification, which RISC-V adopts).
const SYS_OPEN: usize = 0x01;
const SYS_WRITE: usize = 0x05;
const SYS_EXIT: usize = 0x18;
const SYS_EXIT_EXTENDED: usize = 0x20;
/// `SYS_EXIT` reasons: the application exited, or a run-time error.
const ADP_STOPPED_APPLICATION_EXIT: usize = 0x2_0026;
const ADP_STOPPED_RUN_TIME_ERROR: usize = 0x2_0023;

/// One semihosting call: operation `op`, parameter `arg` (a value, or the address of a block).
///
/// # Safety
///
/// `arg` must be what `op` expects; a block it points to must stay valid during the call.
#[cfg(target_arch = "arm")]
unsafe fn semihost(op: usize, arg: usize) -> usize {
    let r;
    // SAFETY: the caller passes a valid parameter; the host may read or write the block.
    unsafe {
        core::arch::asm!("bkpt #0xab", inout("r0") op => r, in("r1") arg, options(nostack));
    }
    r
}

/// One semihosting call: operation `op`, parameter `arg` (a value, or the address of a block).
///
/// # Safety
///
/// `arg` must be what `op` expects; a block it points to must stay valid during the call.
#[cfg(target_arch = "riscv32")]
unsafe fn semihost(op: usize, arg: usize) -> usize {
    let r;
    // The host recognises the three uncompressed instructions only within one page, hence the
    // alignment; `norvc` keeps them 32-bit.
    // SAFETY: the caller passes a valid parameter; the host may read or write the block.
    unsafe {
        core::arch::asm!(
            ".option push",
            ".option norvc",
            ".balign 16",
            "slli x0, x0, 0x1f",
            "ebreak",
            "srai x0, x0, 7",
            ".option pop",
            inout("a0") op => r,
            in("a1") arg,
            options(nostack)
        );
    }
    r
}

/// The host's standard output handle once opened (`usize::MAX`: not yet, or no host).
static STDOUT: AtomicUsize = AtomicUsize::new(usize::MAX);

/// A semihosting writer of text and integers. Writes are dropped when no host listens.
#[derive(Clone, Copy)]
pub struct Out(Option<usize>);

impl Out {
    /// The host's standard output (opened once, on first use, as the special file `:tt`).
    pub fn stdout() -> Self {
        let h = STDOUT.load(Ordering::Relaxed);
        if h != usize::MAX {
            return Out(Some(h));
        }
        // Mode 4 is "w": `:tt` opened for writing is the host's standard output.
        let block = [c":tt".as_ptr() as usize, 4, 3];
        // SAFETY: SYS_OPEN with a three-word block naming a NUL-terminated string.
        let h = unsafe { semihost(SYS_OPEN, block.as_ptr() as usize) };
        if h == usize::MAX {
            return Out(None);
        }
        STDOUT.store(h, Ordering::Relaxed);
        Out(Some(h))
    }

    /// Writes `s`.
    pub fn str(&mut self, s: &str) -> &mut Self {
        self.bytes(s.as_bytes())
    }

    /// Writes `v` in decimal.
    pub fn u64(&mut self, v: u64) -> &mut Self {
        if let Ok(v) = u32::try_from(v) {
            return self.u32(v);
        }
        let mut buf = [0u8; 20];
        let mut i = buf.len();
        let mut v = v;
        while v != 0 {
            i -= 1;
            buf[i] = b'0' + (v % 10) as u8;
            v /= 10;
        }
        self.bytes(&buf[i..])
    }

    /// Writes `v` in decimal. A firmware that prints only `u32`s links no 64-bit division (a
    /// library routine of about 1 KB on cores without one, RV32IMAC among them).
    pub fn u32(&mut self, mut v: u32) -> &mut Self {
        let mut buf = [0u8; 10];
        let mut i = buf.len();
        loop {
            i -= 1;
            buf[i] = b'0' + (v % 10) as u8;
            v /= 10;
            if v == 0 {
                break;
            }
        }
        self.bytes(&buf[i..])
    }

    /// Writes `v` in decimal, with a sign when negative.
    pub fn i64(&mut self, v: i64) -> &mut Self {
        if v < 0 {
            self.str("-");
        }
        self.u64(v.unsigned_abs())
    }

    /// Writes `v_milli / 1000` with three decimals (a fixed-point value, not a float).
    pub fn milli(&mut self, v_milli: u64) -> &mut Self {
        self.u64(v_milli / 1000).str(".");
        let frac = v_milli % 1000;
        if frac < 100 {
            self.str("0");
        }
        if frac < 10 {
            self.str("0");
        }
        self.u64(frac)
    }

    /// Writes `v` as `0x` and 8 hexadecimal digits (for example `f32::to_bits`).
    pub fn hex32(&mut self, v: u32) -> &mut Self {
        self.hex(u64::from(v), 8)
    }

    /// Writes `v` as `0x` and 16 hexadecimal digits (for example `f64::to_bits`).
    pub fn hex64(&mut self, v: u64) -> &mut Self {
        self.hex(v, 16)
    }

    fn hex(&mut self, v: u64, digits: usize) -> &mut Self {
        let mut buf = [0u8; 18];
        buf[0] = b'0';
        buf[1] = b'x';
        for i in 0..digits {
            let d = ((v >> (4 * (digits - 1 - i))) & 0xF) as u8;
            buf[2 + i] = if d < 10 { b'0' + d } else { b'a' + d - 10 };
        }
        self.bytes(&buf[..2 + digits])
    }

    fn bytes(&mut self, b: &[u8]) -> &mut Self {
        if let Some(h) = self.0 {
            let block = [h, b.as_ptr() as usize, b.len()];
            // SAFETY: SYS_WRITE with a block naming `b`, which outlives the call. It returns the
            // bytes not written; a console write is whole or lost, and nothing retries it.
            unsafe { semihost(SYS_WRITE, block.as_ptr() as usize) };
        }
        self
    }

    /// Ends the line.
    pub fn nl(&mut self) -> &mut Self {
        self.str("\n")
    }
}

/// `core::fmt` through the same writer, for [`hprintln!`](crate::hprintln) in the tests and the
/// cost report (the inference firmware formats nothing).
impl core::fmt::Write for Out {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        self.str(s);
        Ok(())
    }
}

/// Prints a formatted line to the host's standard output through semihosting.
#[macro_export]
macro_rules! hprintln {
    ($($arg:tt)*) => {{
        let mut out = $crate::host::Out::stdout();
        let _ = core::fmt::Write::write_fmt(&mut out, format_args!($($arg)*));
        out.nl();
    }};
}

/// A short description of a bank error, without `core::fmt`.
pub fn blob_error_text(e: csp_core::BlobError) -> &'static str {
    use csp_core::BlobError as E;
    use csp_core::CapacityError as C;
    match e {
        E::Truncated => "blob is truncated",
        E::TrailingBytes => "blob has bytes after its payload",
        E::BadMagic => "not a CSP policy bank (bad magic bytes)",
        E::UnsupportedVersion { .. } => "unsupported bank format version",
        E::Checksum => "bank checksum mismatch (corrupt blob)",
        E::Malformed => "malformed bank record",
        E::InvalidHeader => "invalid bank header",
        E::IndexOutOfRange => "bank record index out of range",
        E::NonFinite => "bank holds a non-finite coefficient",
        E::Capacity(C::Policies) => "bank has more policies than the firmware holds",
        E::Capacity(_) => "bank needs larger pools than the firmware holds",
        E::BufferTooSmall => "buffer too small",
        E::DuplicateContext => "two policies share a context id",
        _ => "unknown bank error",
    }
}

/// A short text for an evaluation error, without `core::fmt`.
pub fn eval_error_text(e: csp_core::EvalError) -> &'static str {
    use csp_core::EvalError as E;
    match e {
        E::NonFiniteAction { .. } => "the formula overflowed into NaN",
        E::NonFiniteObservation { .. } => "an observation value is not finite",
        E::ObservationLength => "the observation has the wrong length",
        E::OutputLength => "the action has the wrong length",
        E::NoSuchPolicy => "no policy for that context",
        E::ParamLength => "the network parameters do not fit the architecture",
        _ => "unknown evaluation error",
    }
}

/// Ends the program through semihosting with exit status `code` (QEMU exits with it).
///
/// Uses `SYS_EXIT_EXTENDED` so the host sees the code itself; where a debugger does not
/// support it, falls back to the plain success or failure report.
pub fn exit(code: u8) -> ! {
    if code == EXIT_OK {
        // SAFETY: SYS_EXIT takes the reason as its value on 32-bit cores.
        unsafe { semihost(SYS_EXIT, ADP_STOPPED_APPLICATION_EXIT) };
    } else {
        let block = [ADP_STOPPED_APPLICATION_EXIT, usize::from(code)];
        // SAFETY: a semihosting call with a two-word parameter block that outlives the call.
        unsafe { semihost(SYS_EXIT_EXTENDED, block.as_ptr() as usize) };
        // SAFETY: as above.
        unsafe { semihost(SYS_EXIT, ADP_STOPPED_RUN_TIME_ERROR) };
    }
    crate::target::idle()
}
