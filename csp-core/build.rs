//! Sets `cfg(csp_hard_float)` for targets whose floats are in hardware: every target but the Arm
//! cores of the soft-float `eabi` ABI (Cortex-M0, M3) and RISC-V without the F extension. The
//! bank's dense rows (`bank::Form`) exist only there, and one name reads better than the
//! predicate repeated at every item.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(csp_hard_float)");
    let var = |k: &str| std::env::var(k).unwrap_or_default();
    let arch = var("CARGO_CFG_TARGET_ARCH");
    let abi = var("CARGO_CFG_TARGET_ABI");
    let features = var("CARGO_CFG_TARGET_FEATURE");
    let soft = (arch == "arm" && abi == "eabi")
        || (arch == "riscv32" && !features.split(',').any(|f| f == "f"));
    if !soft {
        println!("cargo::rustc-cfg=csp_hard_float");
    }
}
