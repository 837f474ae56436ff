//! Argument parsing and dispatch of the `csp` subcommands.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// `print!` that returns the write's error instead of panicking on it: a closed standard output
/// (`csp show BANK | head`) then ends the command quietly (see [`run`]).
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        write!(std::io::stdout().lock(), $($arg)*)
    }};
}

/// `println!` that returns the write's error instead of panicking on it (see [`out!`]).
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)
    }};
}

mod adapt;
mod bank;
mod env;
mod grid;
mod probe;
mod train;

/// Train contextual symbolic policies (CSP) and their neural baselines with PEARL + SAC, and
/// export them as compact policy banks for microcontrollers.
#[derive(Parser)]
#[command(name = "csp", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the environments with their task parameters and ranges.
    Envs(env::EnvsArgs),
    /// Tools for one environment (rollouts for debugging and comparison with Gymnasium).
    #[command(subcommand)]
    Env(env::EnvCommand),
    /// Meta-train a policy (PEARL + SAC) on an environment's train tasks, evaluating on its test
    /// tasks; or evaluate the LQR oracle with the same protocol.
    Train(train::TrainArgs),
    /// Print the resolved configuration of a run (preset over the paper's defaults, with --set
    /// overrides): the config.toml `csp train` would write.
    Config(train::ConfigArgs),
    /// Evaluate a run's agent on its test tasks with the authors' protocol.
    Eval(train::EvalArgs),
    /// Export a trained CSP run as a policy bank: one compiled symbolic policy per task.
    Export(bank::ExportArgs),
    /// Adapt without a simulator: from an adapter (`csp export --adapter`) and logged
    /// transitions to a policy bank, with the on-device adaptation code of csp-core.
    Adapt(adapt::AdaptArgs),
    /// Print a policy bank: per context, the formulas, selected paths and operation counts.
    Show(bank::ShowArgs),
    /// Generate no_std Rust or C99 functions that compute a bank's actions.
    Codegen(bank::CodegenArgs),
    /// Plot and tabulate several runs: mean and spread over seeds per policy, with references.
    Compare(bank::CompareArgs),
    /// The paper's Table 1: FLOPs and wall time per step for 5000 robots, CSP vs PEARL vs Hyper.
    Bench(bank::BenchArgs),
    /// Train a fresh policy against a finished run's frozen critics and replay data, to tell
    /// an exploration failure (the critics never saw the skill) from an optimisation one.
    Probe(probe::ProbeArgs),
    /// Sweep a CSP run over one or two task parameters and plot the formula's coefficients and
    /// return against them (the paper's Figure 5).
    Sweep(bank::SweepArgs),
    /// Many runs as one: plan a grid of envs x policies x settings x seeds, run it on the local
    /// cores or as a Slurm job array, follow it, and report it with compare's tables and plots.
    #[command(subcommand)]
    Grid(grid::GridCommand),
}

/// Parses the command line, runs the subcommand and turns an error into a readable message and a
/// non-zero exit code.
pub fn run() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Envs(args) => env::envs(args),
        Command::Env(cmd) => env::run(cmd),
        Command::Train(args) => train::train(args),
        Command::Config(args) => train::config(args),
        Command::Eval(args) => train::eval(args),
        Command::Export(args) => bank::export(args),
        Command::Adapt(args) => adapt::adapt(args),
        Command::Show(args) => bank::show(args),
        Command::Codegen(args) => bank::codegen_cmd(args),
        Command::Compare(args) => bank::compare(args),
        Command::Bench(args) => bank::bench(args),
        Command::Probe(args) => probe::probe(args),
        Command::Sweep(args) => bank::sweep(args),
        Command::Grid(cmd) => grid::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of our standard output went away (`| head`): a normal end, as for `ls`.
        Err(e) if is_broken_pipe(&*e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Whether `e` is, or was caused by, a write to a closed pipe.
fn is_broken_pipe(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<std::io::Error>()
            && io.kind() == std::io::ErrorKind::BrokenPipe
        {
            return true;
        }
        cur = err.source();
    }
    false
}

/// The error type of the CLI layer: any library error, with its message.
pub type CliResult = Result<(), Box<dyn std::error::Error>>;
