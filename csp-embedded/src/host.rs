//! Semihosting output without `core::fmt`, and the exit codes of the firmware.
//!
//! Only text, decimal integers and hexadecimal bits are written: no float formatting, so the
//! inference firmware carries none of that code.

use cortex_m_semihosting::debug;
use cortex_m_semihosting::hio::{self, HostStream};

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

/// A semihosting writer of text and integers. Writes are dropped when no host listens.
#[derive(Clone, Copy)]
pub struct Out(Option<HostStream>);

impl Out {
    /// The host's standard output.
    pub fn stdout() -> Self {
        Out(hio::hstdout().ok())
    }

    /// Writes `s`.
    pub fn str(&mut self, s: &str) -> &mut Self {
        if let Some(h) = self.0.as_mut() {
            let _ = h.write_all(s.as_bytes());
        }
        self
    }

    /// Writes `v` in decimal.
    pub fn u64(&mut self, mut v: u64) -> &mut Self {
        let mut buf = [0u8; 20];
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

    /// Writes `v` in decimal.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.u64(u64::from(v))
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
        if let Some(h) = self.0.as_mut() {
            let _ = h.write_all(b);
        }
        self
    }

    /// Ends the line.
    pub fn nl(&mut self) -> &mut Self {
        self.str("\n")
    }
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
        debug::exit(debug::EXIT_SUCCESS);
    } else {
        const SYS_EXIT_EXTENDED: usize = 0x20;
        let block = [
            debug::Exception::ApplicationExit as usize,
            usize::from(code),
        ];
        // SAFETY: a semihosting call with a two-word parameter block that outlives the call.
        unsafe {
            cortex_m_semihosting::syscall(SYS_EXIT_EXTENDED, &block);
        }
        debug::exit(debug::EXIT_FAILURE);
    }
    loop {
        cortex_m::asm::wfi();
    }
}

/// Defines the hard-fault handler of a firmware binary: report and exit with [`EXIT_FAULT`]
/// instead of hanging. Invoke once at the top level of each binary.
#[macro_export]
macro_rules! fault_handler {
    () => {
        #[cortex_m_rt::exception]
        unsafe fn HardFault(_frame: &cortex_m_rt::ExceptionFrame) -> ! {
            $crate::host::Out::stdout().str("hard fault").nl();
            $crate::host::exit($crate::host::EXIT_FAULT)
        }
    };
}
