//! `csp export`, `csp show` and `csp codegen`: from a trained CSP run to a policy bank, and from
//! a bank to what a person reads or a toolchain compiles.

use super::CliResult;
use crate::bank::{Lang, codegen, describe, read_bank, selected_path_table, write_bank};
use crate::envs::env_spec;
use crate::export::{MaskChoice, TaskSet, export_run};
use crate::io::write_atomic;
use clap::{Args, ValueEnum};
use std::path::PathBuf;

const EXPORT_EXAMPLES: &str = "\
Examples:
  csp export runs/csp-s0 --tasks test --out bank.bin
  csp export runs/csp-s0 --mask best-of-8 --compare threshold,rollout-best-of-8 --out bank.bin
  csp export runs/csp-s0 --out bank.bin --cross results/cross
  csp export runs/csp-s0 --context protocol --episodes 10 --out bank.bin
  csp export runs/csp-s0 --adapter adapter.bin

For each task the agent collects context as the evaluation protocol does, infers z, and the
generator and selector give the coefficients and the mask; csp-core compiles them to the live
paths. Each compiled policy then runs on its own task beside the full agent, and the table shows
both returns. Every task is also run with every other task's exported policy: the `gain` column
is the own policy's return minus the mean of the others' on that task (the adaptation gain; near
zero means the context changes nothing that matters). With `--context protocol` the context
goes on past the exploration with trajectories on posterior samples (the posterior inferred again
after each) until `eval.num_steps_per_eval` steps, as `csp eval` and the trainer's evaluation
collect it. The bank file is written atomically; an existing file is only replaced on success.

--adapter writes the agent's context encoder, parameter generator and path selector instead (or
as well, with --out): what a device needs to infer a new task from its own transitions and build
its own policy (`csp adapt --help`). It runs nothing, so it takes a second.";

/// Which tasks `csp export` takes.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum TasksArg {
    /// The test tasks.
    Test,
    /// The train tasks.
    Train,
    /// All tasks.
    All,
}

/// Which online context `--context` infers each task's posterior from.
#[derive(Clone, Copy, Debug, Default, ValueEnum)]
pub enum ContextArg {
    /// The protocol's exploration trajectories alone (`eval.num_exp_traj_eval`, each on a fresh
    /// prior sample of z).
    #[default]
    Exploration,
    /// The protocol's whole online context: the exploration, then trajectories on posterior
    /// samples (inferred again after each) until `eval.num_steps_per_eval` steps, as `csp eval`
    /// scores a run.
    Protocol,
}

impl From<ContextArg> for crate::export::ContextSource {
    fn from(c: ContextArg) -> Self {
        match c {
            ContextArg::Exploration => Self::Exploration,
            ContextArg::Protocol => Self::Protocol,
        }
    }
}

/// How `csp export --adapter` stores the weights.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum AdapterFormat {
    /// f32 weights.
    F32,
    /// int8 weights with one f32 scale per layer.
    Int8,
}

/// Arguments of `csp export`.
#[derive(Args)]
#[command(after_help = EXPORT_EXAMPLES)]
#[command(group(clap::ArgGroup::new("output").required(true).multiple(true).args(["out", "adapter"])))]
pub struct ExportArgs {
    /// A CSP run folder (made by `csp train --policy csp`).
    run: PathBuf,
    /// Which tasks to export.
    #[arg(long, value_enum, default_value = "test")]
    tasks: TasksArg,
    /// How the exported mask is chosen: `bernoulli` (one sample, as the authors' rollouts),
    /// `threshold` (probability > 0.5: deterministic, and what the device's own adaptation
    /// uses), `best-of-K` (K samples judged by the critics on the collected context) or
    /// `rollout-best-of-K` (K samples, each compiled and run for one episode on the task; the
    /// best return wins, and the reported returns come from other episodes).
    #[arg(long, default_value = "threshold")]
    mask: String,
    /// Other mask choices to measure beside it (comma separated), for the report only; `none`
    /// measures the chosen mask alone.
    #[arg(long, value_delimiter = ',', default_value = "bernoulli,best-of-8")]
    compare: Vec<String>,
    /// Episodes per return (agent and each compiled policy).
    #[arg(long, default_value_t = 3)]
    episodes: usize,
    /// Seed of the export's context collection, mask samples and episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which online context each task's posterior is inferred from.
    #[arg(long, value_enum, default_value = "exploration")]
    context: ContextArg,
    /// Output bank file.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Write the adapter (encoder, generator and selector weights, for `csp adapt` and the
    /// device) to this file.
    #[arg(long, value_name = "FILE")]
    adapter: Option<PathBuf>,
    /// How the adapter stores its weights: `f32`, or `int8` (one f32 scale per layer, about a
    /// quarter of the size; biases stay f32).
    #[arg(long, value_enum, default_value = "f32", requires = "adapter")]
    adapter_format: AdapterFormat,
    /// Also write the per-task returns as CSV.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Write the cross-context matrices into this folder: `cross.csv` and a heatmap
    /// (`cross.png`, `cross.svg`) of every exported task run with every exported policy, and
    /// `cross-agent.*`, the full agent on every task with every task's inferred z, and
    /// `posteriors.csv`, each task's posterior mean and variance.
    #[arg(long, value_name = "DIR")]
    cross: Option<PathBuf>,
}

fn parse_choice(s: &str) -> Result<MaskChoice, String> {
    MaskChoice::parse(s).ok_or_else(|| {
        format!(
            "unknown mask choice `{s}`; valid: bernoulli, threshold, best-of-K, rollout-best-of-K (K >= 1)"
        )
    })
}

/// Runs `csp export`.
pub fn export(args: ExportArgs) -> CliResult {
    if let Some(path) = &args.adapter {
        let agent = crate::train::CspAgent::load(&crate::train::RunDir::open(&args.run))?;
        let format = match args.adapter_format {
            AdapterFormat::F32 => csp_core::adapter::WeightFormat::F32,
            AdapterFormat::Int8 => csp_core::adapter::WeightFormat::Int8,
        };
        let bytes = crate::adapter::adapter_bytes(&agent.policy, &agent.nets.encoder, format)?;
        crate::adapter::write_adapter(path, &bytes)?;
        let a = csp_core::adapter::Adapter::decode(&bytes)?;
        outln!(
            "wrote {} ({} bytes: encoder {:?}, generator {:?} per network, latent {}, {} action dim(s), {:?})",
            path.display(),
            bytes.len(),
            a.encoder_hidden(),
            a.generator_hidden(),
            a.latent_dim(),
            a.n_actions(),
            a.format()
        )?;
    }
    let Some(out) = args.out.clone() else {
        return Ok(());
    };
    let mut choices = vec![parse_choice(&args.mask)?];
    for c in args
        .compare
        .iter()
        .filter(|c| !c.is_empty() && c.as_str() != "none")
    {
        let c = parse_choice(c)?;
        if !choices.contains(&c) {
            choices.push(c);
        }
    }
    let tasks = match args.tasks {
        TasksArg::Test => TaskSet::Test,
        TasksArg::Train => TaskSet::Train,
        TasksArg::All => TaskSet::All,
    };
    let (bank, report) = export_run(
        &args.run,
        tasks,
        &choices,
        args.episodes,
        args.seed,
        args.cross.is_some(),
        args.context.into(),
    )?;
    write_bank(&out, &bank)?;
    let names: Vec<String> = choices.iter().map(MaskChoice::name).collect();
    outln!(
        "{:<6} {:<36} {:>8} {} {:>8}",
        "task",
        "parameters",
        "agent",
        names.iter().map(|n| format!("{n:>12}")).collect::<String>(),
        "gain"
    )?;
    let mut csv = format!("task,parameters,agent_return,{},gain\n", names.join(","));
    let gain = |i: usize| report.cross.gain(i);
    let show = |g: Option<f64>| g.map_or_else(|| "-".to_string(), |g| format!("{g:.1}"));
    for (i, r) in report.rows.iter().enumerate() {
        outln!(
            "{:<6} {:<36} {:>8.1} {} {:>8}   paths {:?}",
            r.task,
            r.task_name,
            r.agent_return,
            r.exported_returns
                .iter()
                .map(|v| format!("{v:>12.1}"))
                .collect::<String>(),
            show(gain(i)),
            r.selected_paths
        )?;
        csv.push_str(&format!(
            "{},\"{}\",{},{},{}\n",
            r.task,
            r.task_name,
            r.agent_return,
            r.exported_returns
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(","),
            gain(i).map_or(String::new(), |g| g.to_string())
        ));
    }
    let agent = report.agent_mean();
    out!("{:<6} {:<36} {:>8.1} ", "mean", "", agent)?;
    for i in 0..choices.len() {
        out!("{:>12.1}", report.exported_mean(i))?;
    }
    outln!(" {:>8}", show(report.cross.mean_gain()))?;
    for (i, n) in names.iter().enumerate() {
        let exported = report.exported_mean(i);
        if agent > 0.0 {
            let frac = 100.0 * exported / agent;
            outln!("{n}: {frac:.1}% of the full agent's return")?;
        } else {
            // Costs (negative returns, e.g. Pendulum): a ratio would read backwards.
            let diff = exported - agent;
            let how = if diff >= 0.0 { "better" } else { "worse" };
            outln!(
                "{n}: {exported:.1} against the full agent's {agent:.1} ({:.1} {how}, {:.1}% of its magnitude)",
                diff.abs(),
                100.0 * diff.abs() / agent.abs().max(f64::MIN_POSITIVE)
            )?;
        }
    }
    outln!(
        "selected paths per action dim {:.2}, mostly selected (>= 90% of tasks) {:.2}",
        report.selected_paths,
        report.mostly_selected
    )?;
    let noise = &report.mask_noise;
    outln!(
        "one Bernoulli mask (the agent's, per trajectory) against the threshold, per action dim: \
         {:.3} selected weights dropped, {:.2} unselected switched on (unselected generated \
         values up to {:.3}; csp.logit_bound sets both)",
        noise.dropped,
        noise.switched_on,
        noise.largest_unselected
    )?;
    outln!(
        "wrote {} ({} policies, mask {}, {} episodes per return)",
        out.display(),
        bank.len(),
        names[0],
        report.episodes
    )?;
    outln!(
        "adaptation gain of the exported policies (own return minus the others' mean, per task): {}",
        show(report.cross.mean_gain())
    )?;
    match report.posteriors.separation() {
        Some(sep) => outln!(
            "posterior separation (spread of the tasks' posterior means over the posteriors' own width): {sep:.3}"
        )?,
        None => outln!("posterior separation: - (one task, or the context-free control)")?,
    }
    if let Some(dir) = &args.cross {
        std::fs::create_dir_all(dir)?;
        report.posteriors.write(dir, "posteriors")?;
        report
            .cross
            .write(dir, "cross", "exported policies: return")?;
        if let Some(m) = &report.agent_cross {
            m.write(dir, "cross-agent", "full agent, z of the task: return")?;
            outln!(
                "adaptation gain of the full agent (its own z against other tasks'): {}",
                show(m.mean_gain())
            )?;
        }
        outln!(
            "wrote {}/cross{{,-agent}}.{{csv,png,svg}} and posteriors.csv",
            dir.display()
        )?;
    }
    if let Some(path) = args.csv {
        write_atomic(&path, csv.as_bytes())?;
    }
    Ok(())
}

/// Arguments of `csp show`.
#[derive(Args)]
#[command(after_help = "Example:\n  csp show bank.bin --env cartpole-fl-ood")]
pub struct ShowArgs {
    /// A policy bank file.
    bank: PathBuf,
    /// The env the bank was made for, to name the inputs (x, x_dot, theta, theta_dot for
    /// CartPole) and the context values; without it inputs print as s0, s1, ...
    #[arg(long, value_name = "ID")]
    env: Option<String>,
}

/// Input names and task-parameter names of an env.
type Names = (&'static [&'static str], Vec<String>);

/// The names of env `id` (none without an env).
fn names_of(env: Option<&str>) -> Result<Names, Box<dyn std::error::Error>> {
    let Some(id) = env else {
        return Ok((&[], Vec::new()));
    };
    let spec = env_spec(id)?;
    Ok((
        crate::envs::input_names(id),
        spec.params.iter().map(|p| p.name.to_string()).collect(),
    ))
}

/// Runs `csp show`.
pub fn show(args: ShowArgs) -> CliResult {
    let bank = read_bank(&args.bank)?;
    let (inputs, params) = names_of(args.env.as_deref())?;
    if let Some(env) = &args.env
        && inputs.len() != bank.n_obs()
    {
        return Err(format!(
            "--env {env}: the env has {} observation values, the bank's policies read {}",
            inputs.len(),
            bank.n_obs()
        )
        .into());
    }
    out!("{}", describe(&bank, inputs, &params))?;
    let table = selected_path_table(&bank);
    let a = bank.n_actions();
    if !table.is_empty() {
        outln!()?;
        for d in 0..a {
            let counts: Vec<usize> = table.iter().map(|r| r[d]).collect();
            let mean = counts.iter().sum::<usize>() as f64 / counts.len() as f64;
            outln!("action dim {d}: selected paths per context {counts:?}, mean {mean:.2}")?;
        }
        outln!("(\"mostly selected\", Table 2's second column, is printed by csp export)")?;
    }
    Ok(())
}

/// Target language of `csp codegen`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum LangArg {
    /// `no_std` Rust with the `libm` crate: bit-identical to csp-core.
    Rust,
    /// C99 with `<math.h>`.
    C,
}

/// Arguments of `csp codegen`.
#[derive(Args)]
#[command(
    after_help = "Examples:\n  csp codegen bank.bin --lang rust --out policy.rs\n  csp codegen bank.bin --lang c --out policy.c\n\n\
The output has one function per context and action dimension, an act function per context, and a \
dispatcher csp_act(context_id, obs, out) that reports an unknown context. No interpreter, no \
allocation. Compile the C with -ffp-contract=off."
)]
pub struct CodegenArgs {
    /// A policy bank file.
    bank: PathBuf,
    /// Target language.
    #[arg(long, value_enum)]
    lang: LangArg,
    /// Output source file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

/// Runs `csp codegen`.
pub fn codegen_cmd(args: CodegenArgs) -> CliResult {
    let bank = read_bank(&args.bank)?;
    let lang = match args.lang {
        LangArg::Rust => Lang::Rust,
        LangArg::C => Lang::C,
    };
    write_atomic(&args.out, codegen(&bank, lang).as_bytes())?;
    outln!(
        "wrote {} ({} contexts, {} action dims)",
        args.out.display(),
        bank.len(),
        bank.n_actions()
    )?;
    Ok(())
}

/// Arguments of `csp compare`.
#[derive(Args)]
#[command(
    after_help = "Example:\n  csp compare runs/csp-s0 runs/csp-s1 runs/pearl-s0 runs/pearl-s1 --reference LQR=200 --out results\n\n\
Writes <stem>.png and <stem>.svg (test return against env steps: the mean over each policy's \
seeds with a min-max band, and the reference lines), <stem>.csv and <stem>.md (final test return \
per policy, mean ± std over seeds, and the mean wall time of a run)."
)]
pub struct CompareArgs {
    /// Run folders (any mix of policies; seeds of the same policy and setting are averaged, and
    /// runs of one policy whose settings differ get a curve per setting, named by the keys that
    /// differ).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// A horizontal reference line, `LABEL=VALUE` (repeatable), e.g. `LQR=200`.
    #[arg(long = "reference", value_name = "LABEL=VALUE")]
    references: Vec<String>,
    /// Output folder.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// File stem of the outputs.
    #[arg(long, default_value = "compare")]
    stem: String,
    /// Plot title.
    #[arg(long, default_value = "test return on the test tasks")]
    title: String,
}

/// `--reference LABEL=VALUE` options, as `csp compare` and `csp grid report` take them.
pub(super) fn parse_references(options: &[String]) -> Result<Vec<(String, f64)>, String> {
    options
        .iter()
        .map(|r| {
            let (label, value) = r
                .split_once('=')
                .ok_or_else(|| format!("--reference `{r}`: expected LABEL=VALUE"))?;
            let value: f64 = value
                .parse()
                .map_err(|_| format!("--reference `{r}`: `{value}` is not a number"))?;
            Ok((label.to_string(), value))
        })
        .collect()
}

/// Runs `csp compare`.
pub fn compare(args: CompareArgs) -> CliResult {
    let refs = parse_references(&args.references)?;
    std::fs::create_dir_all(&args.out)?;
    let summaries = crate::compare::compare(&args.runs, &refs, &args.title, &args.out, &args.stem)?;
    for s in &summaries {
        outln!(
            "{:<8} seeds {:?}: final test return {:.1} ± {:.1} (per seed {:?}), {:.0} s per run",
            s.policy,
            s.seeds,
            s.mean,
            s.std,
            s.finals,
            s.wall_seconds
        )?;
    }
    outln!(
        "wrote {}/{}.{{png,svg,csv,md}}",
        args.out.display(),
        args.stem
    )?;
    Ok(())
}

/// Arguments of `csp bench`.
#[derive(Args)]
#[command(
    after_help = "Example:\n  csp bench --bank cartpole-fl-ood=bank.bin --out results\n\n\
Every env the project has gets a row; CSP columns need an exported bank for that env \
(--bank ENV=FILE, repeatable). Times are medians over repeated passes on this machine: compare \
them as ratios within one run."
)]
pub struct BenchArgs {
    /// Only this env (default: every env).
    #[arg(long, value_name = "ID")]
    env: Option<String>,
    /// An exported CSP bank for an env, `ENV=FILE` (repeatable).
    #[arg(long = "bank", value_name = "ENV=FILE")]
    banks: Vec<String>,
    /// Simulated robots per step (the paper: 5000).
    #[arg(long, default_value_t = 5000)]
    robots: usize,
    /// Timed repetitions (the median is reported).
    #[arg(long, default_value_t = 21)]
    reps: usize,
    /// Output folder for table1.csv and table1.md.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// Runs `csp bench`.
pub fn bench(args: BenchArgs) -> CliResult {
    if args.robots == 0 || args.reps == 0 {
        return Err(format!(
            "--robots {} --reps {}: both must be at least 1",
            args.robots, args.reps
        )
        .into());
    }
    let mut banks = std::collections::HashMap::new();
    for b in &args.banks {
        let (env, file) = b
            .split_once('=')
            .ok_or_else(|| format!("--bank `{b}`: expected ENV=FILE"))?;
        env_spec(env)?;
        banks.insert(env.to_string(), read_bank(std::path::Path::new(file))?);
    }
    let envs: Vec<String> = match &args.env {
        Some(e) => {
            env_spec(e)?;
            vec![e.clone()]
        }
        None => crate::envs::env_specs()
            .iter()
            .map(|s| s.id.to_string())
            .collect(),
    };
    for e in &envs {
        let spec = env_spec(e)?;
        let need = crate::table1::bench_bytes(args.robots, spec.obs_dim, spec.action_dim);
        let memory = crate::train::memory::available_bytes();
        if let Some(available) = memory.filter(|&m| need > m) {
            return Err(format!(
                "--robots {}: the benchmark of {e} needs about {} of memory, and this machine has {} available",
                args.robots,
                crate::train::memory::human(need),
                crate::train::memory::human(available)
            )
            .into());
        }
    }
    let mut rows = Vec::new();
    for e in &envs {
        rows.push(crate::table1::bench_env(
            e,
            banks.get(e).map(|b| b.as_ref()),
            args.robots,
            args.reps.max(1),
        )?);
    }
    let md = crate::table1::markdown(&rows, args.robots);
    out!("{md}")?;
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir)?;
        write_atomic(&dir.join("table1.md"), md.as_bytes())?;
        write_atomic(
            &dir.join("table1.csv"),
            crate::table1::csv(&rows).as_bytes(),
        )?;
        outln!("wrote {}/table1.{{md,csv}}", dir.display())?;
    }
    Ok(())
}

/// Arguments of `csp sweep`.
#[derive(Args)]
#[command(
    after_help = "Examples:\n  csp sweep runs/csp-s0 --grid force_mag=1:20:20,length=0.05:1.0:20 --out sweep\n  \
csp sweep runs/cheetah-s0 --grid goal_velocity=0:3:13 --action-dim 0 --out sweep-goal\n\n\
At each grid point the task is made (parameters not on an axis keep their Gymnasium default), z \
is inferred from experience the agent collects in it (as the evaluation protocol does), and the \
generated policy is compiled and run. The coefficients of the formula's linear terms (one per \
observation input) and its constant, its selected paths and its return are written to sweep.csv. \
Two axes also give one heatmap per coefficient (PNG and SVG) against the two parameters: the \
paper's Figure 5. One axis gives line plots instead: coefficients.{png,svg} (every coefficient \
and the constant against the parameter) and return.{png,svg}."
)]
pub struct SweepArgs {
    /// A CSP run folder.
    run: PathBuf,
    /// One or two axes, `NAME=LO:HI:COUNT[,NAME=LO:HI:COUNT]` (task parameter names: `csp envs`).
    #[arg(long)]
    grid: String,
    /// Mask choice, as in `csp export` (default: the deterministic 0.5 threshold).
    #[arg(long, default_value = "threshold")]
    mask: String,
    /// The action dimension whose formula is taken apart.
    #[arg(long, default_value_t = 0)]
    action_dim: usize,
    /// Episodes of the compiled policy per point, for the return column.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Seed of the context collection, masks and episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which online context each point's posterior is inferred from (as `csp export
    /// --context`).
    #[arg(long, value_enum, default_value = "exploration")]
    context: ContextArg,
    /// Output folder.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// Runs `csp sweep`.
pub fn sweep(args: SweepArgs) -> CliResult {
    let parts: Vec<&str> = args.grid.split(',').collect();
    if !(1..=2).contains(&parts.len()) {
        return Err(format!(
            "--grid `{}`: expected one or two axes, NAME=LO:HI:COUNT[,NAME=LO:HI:COUNT], got {}",
            args.grid,
            parts.len()
        )
        .into());
    }
    let axes = parts
        .iter()
        .map(|s| {
            crate::export::SweepAxis::parse(s).ok_or_else(|| {
                format!("--grid axis `{s}`: expected NAME=LO:HI:COUNT with LO <= HI and COUNT >= 1")
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    if axes.len() == 2 && axes[0].name == axes[1].name {
        return Err(format!(
            "--grid `{}`: the two axes are the same parameter",
            args.grid
        )
        .into());
    }
    let spec = crate::export::SweepSpec {
        axes,
        choice: parse_choice(&args.mask)?,
        action_dim: args.action_dim,
        episodes: args.episodes.max(1),
        seed: args.seed,
        context: args.context.into(),
    };
    let points = crate::export::sweep(&args.run, &spec)?;
    std::fs::create_dir_all(&args.out)?;
    let run_cfg = crate::config::RunConfig::from_toml(&std::fs::read_to_string(
        args.run.join(crate::train::CONFIG_FILE),
    )?)?;
    let inputs = crate::envs::input_names(&run_cfg.env);
    let n = points.first().map_or(0, |p| p.coefs.len());
    let name = |i: usize| {
        inputs
            .get(i)
            .map_or_else(|| format!("s{i}"), |s| s.to_string())
    };
    let axes = &spec.axes;
    let mut csv = axes
        .iter()
        .map(|a| a.name.as_str())
        .collect::<Vec<_>>()
        .join(",");
    for i in 0..n {
        csv.push_str(&format!(",c_{}", name(i)));
    }
    csv.push_str(",constant,nonlinear,paths,return\n");
    for p in &points {
        csv.push_str(
            &p.at
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(","),
        );
        for c in &p.coefs {
            csv.push_str(&format!(",{c}"));
        }
        csv.push_str(&format!(
            ",{},{},{},{}\n",
            p.constant, p.nonlinear, p.paths, p.ret
        ));
    }
    write_atomic(&args.out.join("sweep.csv"), csv.as_bytes())?;
    let used: Vec<usize> = (0..n)
        .filter(|&i| points.iter().any(|p| p.coefs[i] != 0.0))
        .collect();
    let dim = spec.action_dim;
    if let [x] = axes.as_slice() {
        let line =
            |label: String, f: &dyn Fn(&crate::export::SweepPoint) -> f64| crate::plot::Series {
                label,
                points: points.iter().map(|p| (p.at[0], f(p))).collect(),
                band: Vec::new(),
            };
        let mut series: Vec<_> = used
            .iter()
            .map(|&i| line(name(i), &|p| f64::from(p.coefs[i])))
            .collect();
        series.push(line("constant".into(), &|p| f64::from(p.constant)));
        crate::plot::write_lines(
            &args.out,
            "coefficients",
            &format!("action {dim}: coefficients against {}", x.name),
            (&x.name, "coefficient"),
            &series,
        )?;
        crate::plot::write_lines(
            &args.out,
            "return",
            &format!("compiled policy's return against {}", x.name),
            (&x.name, "return"),
            &[line("return".into(), &|p| p.ret)],
        )?;
    } else {
        let (x, y) = (&axes[0], &axes[1]);
        let grid = |f: &dyn Fn(&crate::export::SweepPoint) -> f64| -> Vec<Vec<f64>> {
            points
                .chunks(x.values.len())
                .map(|row| row.iter().map(f).collect())
                .collect()
        };
        for &i in &used {
            crate::plot::write_heatmap(
                &args.out,
                &format!("coef_{}", name(i)),
                &format!("coefficient of {}", name(i)),
                (&x.name, &y.name),
                &x.values,
                &y.values,
                &grid(&|p| f64::from(p.coefs[i])),
            )?;
        }
        crate::plot::write_heatmap(
            &args.out,
            "constant",
            "constant term",
            (&x.name, &y.name),
            &x.values,
            &y.values,
            &grid(&|p| f64::from(p.constant)),
        )?;
    }
    let nonlinear = points.iter().filter(|p| p.nonlinear).count();
    let plots = if axes.len() == 1 {
        "line plots"
    } else {
        "heatmaps"
    };
    outln!(
        "{} grid points; {} with operator nodes beyond the linear terms; wrote {}/sweep.csv and {plots}",
        points.len(),
        nonlinear,
        args.out.display()
    )?;
    Ok(())
}
