//! `make-firmware-bank` (`csp_tools::make_firmware_bank`), built inside the `csp-tests` crate so
//! the end-to-end tests run it with their own build, as `csp-e2e` is the `csp` CLI.

fn main() -> std::process::ExitCode {
    csp_tools::make_firmware_bank::main()
}
