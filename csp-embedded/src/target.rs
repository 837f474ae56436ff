//! What differs between the cores the firmware runs on: the runtime crate that provides the
//! entry point (cortex-m-rt on Arm, riscv-rt on RISC-V), the fault handler, stack painting and
//! the idle instruction. Everything else in the crate is the same code on every target.

/// The entry point attribute of the target's runtime crate (`#[entry] fn main() -> !`).
#[cfg(target_arch = "arm")]
pub use cortex_m_rt::entry;
/// The entry point attribute of the target's runtime crate (`#[entry] fn main() -> !`).
#[cfg(target_arch = "riscv32")]
pub use riscv_rt::entry;

/// The register frame riscv-rt passes to the exception handler ([`fault_handler!`]).
#[cfg(target_arch = "riscv32")]
pub use riscv_rt::TrapFrame;

/// Waits for interrupts forever: where the program ends when no host ends it.
pub fn idle() -> ! {
    loop {
        // SAFETY: `wfi` only waits; both architectures spell it the same.
        unsafe { core::arch::asm!("wfi", options(nomem, nostack)) };
    }
}

// Stack painting on RISC-V: cortex-m-rt's `paint-stack` fills the stack with
// `stack::PAINT` before `main`; riscv-rt does not, so its `__pre_init` hook (feature `pre-init`,
// called with the stack pointer set and before RAM is initialised) does the same here, from the
// bottom of the stack (`_stack_end`, memory/riscv-regions.x) up to the stack pointer. It uses no
// stack itself.
#[cfg(target_arch = "riscv32")]
core::arch::global_asm!(
    ".section .text.__pre_init, \"ax\"",
    ".global __pre_init",
    ".type __pre_init, @function",
    "__pre_init:",
    "la t0, _stack_end",
    "li t1, 0xCCCCCCCC",
    "1:",
    "bgeu t0, sp, 2f",
    "sw t1, 0(t0)",
    "addi t0, t0, 4",
    "j 1b",
    "2:",
    "ret",
);

/// Defines the fault handler of a firmware binary (HardFault on Arm, the exception handler on
/// RISC-V): report and exit with [`EXIT_FAULT`](crate::host::EXIT_FAULT) instead of hanging.
/// Invoke once at the top level of each binary.
#[macro_export]
macro_rules! fault_handler {
    () => {
        #[cfg(target_arch = "arm")]
        #[cortex_m_rt::exception]
        unsafe fn HardFault(_frame: &cortex_m_rt::ExceptionFrame) -> ! {
            $crate::host::Out::stdout().str("hard fault").nl();
            $crate::host::exit($crate::host::EXIT_FAULT)
        }

        /// Any RISC-V exception (an illegal instruction, a bad access): the firmware raises none.
        #[cfg(target_arch = "riscv32")]
        #[unsafe(export_name = "ExceptionHandler")]
        fn csp_exception_handler(_frame: &$crate::target::TrapFrame) -> ! {
            $crate::host::Out::stdout().str("exception").nl();
            $crate::host::exit($crate::host::EXIT_FAULT)
        }
    };
}

/// Defines a panic handler that prints the panic (with `core::fmt`) and exits with
/// [`EXIT_PANIC`](crate::host::EXIT_PANIC): for the on-target tests and the cost report. The
/// inference firmware has its own, which formats nothing.
#[macro_export]
macro_rules! panic_handler {
    () => {
        #[panic_handler]
        fn panic(info: &core::panic::PanicInfo) -> ! {
            $crate::hprintln!("panic: {}", info);
            $crate::host::exit($crate::host::EXIT_PANIC)
        }
    };
}
