//! `csp train` and `csp eval`.

use super::CliResult;
use crate::eval::evaluate_run;
use crate::train::{Progress, RunDir, TrainOptions, Trainer, start};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

const TRAIN_EXAMPLES: &str = "\
Examples:
  csp train --env cartpole-fl-ood --policy csp --preset quick --seed 0 --out runs/csp-s0
  csp train --env cartpole-fl-ood --policy pearl --preset quick --seed 0 --out runs/pearl-s0
  csp train --env cartpole-fl-ood --policy lqr --seed 0 --out runs/lqr-s0
  csp train --env cartpole-fl-ood --policy pearl --out runs/tiny \\
      --set schedule.num_iterations=3 --set schedule.num_train_steps_per_itr=20 \\
      --set sac.q_hidden=32,32
  csp train --env cartpole-fl-ood --policy csp --set csp.spls=0.05 --set sac.reward_scale=1 \\
      --out runs/csp-sparse
  csp train --resume runs/pearl-s0
  taskset -c 0 csp train --env cartpole-fl-ood --policy csp --threads 1 --out runs/csp-core0

Files written into --out: config.toml (resolved configuration), metrics.csv (one row per
iteration: iteration, env steps, wall seconds, test return, train return, each loss term),
formulas.tsv (csp: the formula of a test task at each evaluation), curve.png and curve.svg (test
return against env steps), agent.bin (policy, encoder and critics: what export, eval and sweep
read), checkpoint.bin (the agent plus everything a resumed run needs to continue to the same
result: optimisers, replay buffers, RNG positions).

Configuration: a preset (csp-host/presets/<env>/<preset>.toml) overrides the paper's defaults,
and every --set overrides one value of a section: schedule, collect, eval, encoder, sac, pearl,
csp, hyper. config.toml of a run lists every section with its resolved values, the seed and
the thread count. Two runs side by side go one per core with `taskset` and `--threads 1`. Every
file is written atomically (temporary file, then rename): a killed run loses at most
the iterations since its last checkpoint, and `--resume` continues it.";

/// Arguments of `csp train`.
#[derive(Args)]
#[command(after_help = TRAIN_EXAMPLES)]
pub struct TrainArgs {
    /// Environment id (`csp envs` lists them).
    #[arg(long, value_name = "ID", required_unless_present = "resume")]
    env: Option<String>,
    /// Policy: `csp` (the paper's contextual symbolic policy), `pearl` (tanh-Gaussian MLP on
    /// [s, z]), `hyper` (a hypernetwork of z generating a small policy network), all
    /// meta-trained with PEARL + SAC; or `lqr` (the oracle controller of cartpole-fl-ood, which
    /// knows each task's parameters, evaluated with the same protocol, not trained).
    #[arg(long, default_value = "pearl")]
    policy: String,
    /// Preset: `quick` (the project's own values, for a 2-core laptop) or `paper` (the authors').
    #[arg(long, default_value = "quick")]
    preset: String,
    /// Seed of everything: task list, initialisation, data, minibatches, evaluation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run folder.
    #[arg(long, value_name = "DIR", required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Worker threads for the matrix products (default: every core this process may use). The
    /// same seed and thread count give byte-identical runs; config.toml records the count.
    #[arg(long, value_name = "N", value_parser = parse_threads)]
    threads: Option<usize>,
    /// Override one configuration value as SECTION.KEY=VALUE, e.g. `--set schedule.meta_batch=4`,
    /// `--set sac.q_hidden=64,64` or `--set csp.arch=arch1`. Repeatable; an unknown key or an
    /// out-of-range value is an error that lists the choices.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// Overwrite an existing run folder.
    #[arg(long)]
    force: bool,
    /// Continue the run in DIR from its checkpoint (the other options are taken from it). Safe
    /// after a crash or a kill: a run killed before its first checkpoint starts over from its
    /// config.toml, and temporary files of an interrupted write are deleted.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["env", "out", "set", "force", "threads"])]
    resume: Option<PathBuf>,
    /// Stop after this many iterations of this invocation (a checkpoint is written), for
    /// splitting a run into pieces.
    #[arg(long, value_name = "N", hide = true)]
    stop_after: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Arguments of `csp config`.
#[derive(Args)]
#[command(after_help = "\
Examples:
  csp config --env cartpole-fl-ood                      # the quick preset, every value
  csp config --env hopper-params --preset paper --policy csp
  csp config --env cartpole-fl-ood --set csp.spls=0.1 --set sac.reward_scale=5

The output is the config.toml that `csp train` with the same options would write into its run
folder: the paper's defaults, the preset's values over them, then every --set in order.")]
pub struct ConfigArgs {
    /// Environment id (`csp envs` lists them).
    #[arg(long, value_name = "ID")]
    env: String,
    /// Policy (as for `csp train`).
    #[arg(long, default_value = "pearl")]
    policy: String,
    /// Preset: `quick` or `paper`.
    #[arg(long, default_value = "quick")]
    preset: String,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Override one value as SECTION.KEY=VALUE (as for `csp train`).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// Worker threads (as for `csp train`).
    #[arg(long, value_name = "N", value_parser = parse_threads)]
    threads: Option<usize>,
}

/// Every core this process may use, at most [`crate::config::MAX_THREADS`].
fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(crate::config::MAX_THREADS)
}

fn parse_threads(s: &str) -> Result<usize, String> {
    let max = crate::config::MAX_THREADS;
    match s.parse::<usize>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n),
        _ => Err(format!("expected a thread count in 1..={max}")),
    }
}

/// Runs `csp config`.
pub fn config(args: ConfigArgs) -> CliResult {
    crate::envs::env_spec(&args.env)?;
    let cfg = crate::train::run_config(&TrainOptions {
        env: args.env,
        policy: args.policy,
        preset: args.preset,
        seed: args.seed,
        overrides: args.set,
        out: PathBuf::new(),
        force: false,
        threads: args.threads.unwrap_or_else(default_threads),
    })?;
    out!("{}", cfg.to_toml())?;
    Ok(())
}

/// Arguments of `csp eval`.
#[derive(Args)]
#[command(
    after_help = "Examples:\n  csp eval runs/pearl-s0\n  csp eval runs/pearl-s0 --num-evals 5"
)]
pub struct EvalArgs {
    /// A run folder written by `csp train`.
    dir: PathBuf,
    /// Runs per task (default: the run's num_evals).
    #[arg(long)]
    num_evals: Option<usize>,
}

/// Runs `csp train`.
pub fn train(args: TrainArgs) -> CliResult {
    let (mut trainer, dir) = match &args.resume {
        Some(dir) => {
            let dir = RunDir::open(dir);
            (Trainer::resume(&dir)?, dir)
        }
        None => {
            let opts = TrainOptions {
                env: args.env.clone().expect("clap requires --env"),
                policy: args.policy.clone(),
                preset: args.preset.clone(),
                seed: args.seed,
                overrides: args.set.clone(),
                out: args.out.clone().expect("clap requires --out"),
                force: args.force,
                threads: args.threads.unwrap_or_else(default_threads),
            };
            start(&opts)?
        }
    };
    let total = trainer.total_iterations() as u64;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} it {pos}/{len} | {msg} | {elapsed_precise} ETA {eta_precise}",
        )
        .expect("valid template"),
    );
    bar.set_position(trainer.state.iteration as u64);
    let mut report = |p: &Progress| {
        bar.set_position(p.done as u64);
        let ret = p
            .last_test_return
            .map(|r| format!("{r:.1}"))
            .unwrap_or_else(|| "-".into());
        bar.set_message(format!("env steps {} | test return {ret}", p.env_steps));
        if let Some(f) = &p.last_formula {
            bar.println(format!("it {}: {f}", p.done));
        }
    };
    trainer.run(&dir, args.stop_after, &mut report)?;
    bar.finish();
    let last = trainer
        .state
        .metrics
        .iter()
        .rev()
        .find_map(|r| r.test_return);
    outln!(
        "{}: {} iterations, {} env steps, test return {}",
        dir.path().display(),
        trainer.state.iteration,
        trainer.state.env_steps,
        last.map(|r| format!("{r:.2}"))
            .unwrap_or_else(|| "-".into())
    )?;
    Ok(())
}

/// Runs `csp eval`.
pub fn eval(args: EvalArgs) -> CliResult {
    let r = evaluate_run(&args.dir, args.num_evals)?;
    outln!(
        "{} / {} (seed {}), checkpoint after {} iterations; protocol: {} runs per task, score = return of the last trajectory",
        r.config.env,
        r.config.policy,
        r.config.seed,
        r.iteration,
        r.config
            .train
            .eval
            .num_evals
            .max(args.num_evals.unwrap_or(0))
    )?;
    let has_lqr = r.lqr.is_some();
    outln!(
        "{:>5}  {:>10}{}  task",
        "task",
        "return",
        if has_lqr { "         lqr   ratio" } else { "" }
    )?;
    for (i, (e, name)) in r.tasks.iter().zip(&r.task_names).enumerate() {
        match &r.lqr {
            Some(l) => {
                let lm = l[i].mean();
                let ratio = if lm != 0.0 {
                    format!("{:6.1}%", 100.0 * e.mean() / lm)
                } else {
                    "     -".into()
                };
                outln!(
                    "{:>5}  {:>10.2}  {:>10.2}  {ratio}  {name}",
                    e.task,
                    e.mean(),
                    lm
                )?;
            }
            None => outln!("{:>5}  {:>10.2}  {name}", e.task, e.mean())?,
        }
    }
    match r.lqr_mean() {
        Some(l) => outln!(
            "mean   {:>10.2}  {:>10.2}  {:6.1}%",
            r.mean(),
            l,
            100.0 * r.mean() / l
        )?,
        None => outln!("mean   {:>10.2}", r.mean())?,
    }
    Ok(())
}
