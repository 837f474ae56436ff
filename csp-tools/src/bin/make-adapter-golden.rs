//! `make-adapter-golden`: the host's side of the firmware's adaptation test
//! ([`csp_tools::make_adapter_golden`]).

fn main() -> std::process::ExitCode {
    csp_tools::make_adapter_golden::main()
}
