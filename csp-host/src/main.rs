//! The `csp` command-line tool: a thin layer that parses arguments and reports; the work lives in
//! the `csp_host` library.

fn main() -> std::process::ExitCode {
    csp_host::cli::run()
}
