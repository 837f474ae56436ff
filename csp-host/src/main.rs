//! The `csp` command-line tool: a thin layer that parses arguments and reports; the work lives in
//! the `csp_host` library.

// A training step frees and reallocates the same large buffers thousands of times; mimalloc keeps
// them, where glibc's malloc returns big ones to the kernel and faults them in again (+17 % on
// the quick CSP step, docs/results/README.md section 10).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    csp_host::cli::run()
}
