//! The `csp` command-line tool: a thin layer that parses arguments and reports; the work lives in
//! the `csp_host` library.

mod cli;

fn main() -> std::process::ExitCode {
    cli::run()
}
