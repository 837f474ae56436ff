//! `make-firmware-bank`: the firmware's banks and golden vectors ([`csp_tools::make_firmware_bank`]).

fn main() -> std::process::ExitCode {
    csp_tools::make_firmware_bank::main()
}
