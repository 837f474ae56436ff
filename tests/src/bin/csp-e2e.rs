//! The `csp` command-line tool, built inside the `csp-tests` crate so the end-to-end tests run it
//! with their own build (cargo gives tests the path of their own crate's binaries only).

fn main() -> std::process::ExitCode {
    csp_host::cli::run()
}
