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
  csp train --resume runs/pearl-s0 --iterations 120   # continue a finished run to 120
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
    /// Preset: `quick` (the project's own values, minutes per run on a 2-core laptop), `standard`
    /// (the project's comparison budget: up to four times quick's gradient steps, under an hour
    /// per run on one core) or `paper` (the authors').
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
    /// With --resume: change the run's total to N iterations, e.g. to continue a finished run
    /// that was still improving. The iterations done are kept; config.toml records the new total.
    #[arg(long, value_name = "N", requires = "resume", value_parser = clap::value_parser!(u64).range(1..))]
    iterations: Option<u64>,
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
    /// Preset: `quick`, `standard` or `paper`.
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
#[command(after_help = EVAL_HELP)]
pub struct EvalArgs {
    /// A run folder written by `csp train`.
    #[arg(required_unless_present = "bank", conflicts_with = "bank")]
    dir: Option<PathBuf>,
    /// Runs per task (default: the run's num_evals).
    #[arg(long)]
    num_evals: Option<usize>,
    /// Also cross the run's contexts: every test task with the full agent on every test task's
    /// inferred z. Writes `cross-agent.csv` and a heatmap (`.png`, `.svg`) into this folder and
    /// prints the adaptation gain (own z against the others').
    #[arg(long, value_name = "DIR", conflicts_with = "bank")]
    cross: Option<PathBuf>,
    /// Evaluate an exported policy bank instead of a run: each context on the task its stored
    /// parameters describe. Needs --env.
    #[arg(long, value_name = "FILE", requires = "env")]
    bank: Option<PathBuf>,
    /// The env the bank was made for (with --bank).
    #[arg(long, value_name = "ID", requires = "bank")]
    env: Option<String>,
    /// Episodes per context (with --bank) or per cell of the cross matrix (with --cross).
    #[arg(long, default_value_t = 3)]
    episodes: usize,
    /// Seed of the episodes' resets (with --bank or --cross). With --bank on an env whose task
    /// list is drawn from the seed and has more parameters than a bank keeps (the MuJoCo envs):
    /// the seed of the run that made the bank, so that its contexts find their tasks.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// With --cross: which online context each task's z is inferred from (as `csp export
    /// --context`).
    #[arg(long, value_enum, default_value = "exploration", requires = "cross")]
    context: crate::cli::bank::ContextArg,
    /// Print the result as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

const EVAL_HELP: &str = "\
Examples:
  csp eval runs/pearl-s0
  csp eval runs/pearl-s0 --num-evals 5
  csp eval runs/csp-s0 --cross results/cross
  csp eval --bank csp-embedded/banks/trained-cartpole.bin --env cartpole-fl-ood --json

A run is scored with the authors' protocol on its test tasks (exploration trajectories on the
prior, then the posterior; the score is the last trajectory's return). A bank needs no run
folder: each policy runs deterministic episodes on the task rebuilt from its context's stored
parameter values. JSON: {\"env\", \"mean_return\", \"episodes\", \"per_task\": [{\"context\",
\"params\", \"mean_return\", \"returns\"}]} for a bank; for a run {\"env\", \"policy\", \"seed\",
\"iteration\", \"mean_return\", \"lqr_mean_return\", \"per_task\": [{\"task\", \"parameters\",
\"mean_return\", \"lqr_mean_return\"}]}, and \"adaptation_gain\" and \"posterior_separation\" with
--cross.";

/// Runs `csp train`.
pub fn train(args: TrainArgs) -> CliResult {
    let (mut trainer, dir) = match &args.resume {
        Some(dir) => {
            let dir = RunDir::open(dir);
            let mut trainer = Trainer::resume(&dir)?;
            if let Some(n) = args.iterations {
                trainer.extend(&dir, n as usize)?;
            }
            (trainer, dir)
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
    if args.episodes == 0 {
        return Err("--episodes 0: at least 1 episode is needed".into());
    }
    if let (Some(bank), Some(env)) = (&args.bank, &args.env) {
        return eval_bank(bank, env, args.episodes, args.seed, args.json);
    }
    let dir = args
        .dir
        .as_deref()
        .expect("clap requires a run folder without --bank");
    let r = evaluate_run(dir, args.num_evals)?;
    let cross = match &args.cross {
        Some(out) => {
            let (m, posteriors) =
                crate::eval::cross_run(dir, args.episodes, args.seed, args.context.into())?;
            std::fs::create_dir_all(out)?;
            m.write(out, "cross-agent", "full agent, z of the task: return")?;
            if let Some(p) = &posteriors {
                p.write(out, "posteriors")?;
            }
            Some((m, out, posteriors))
        }
        None => None,
    };
    if args.json {
        let per_task: Vec<serde_json::Value> = r
            .tasks
            .iter()
            .zip(&r.task_names)
            .enumerate()
            .map(|(i, (e, name))| {
                serde_json::json!({
                    "task": e.task,
                    "parameters": name,
                    "mean_return": e.mean(),
                    "lqr_mean_return": r.lqr.as_ref().map(|l| l[i].mean()),
                })
            })
            .collect();
        let v = serde_json::json!({
            "env": r.config.env,
            "policy": r.config.policy.to_string(),
            "seed": r.config.seed,
            "iteration": r.iteration,
            "mean_return": r.mean(),
            "lqr_mean_return": r.lqr_mean(),
            "per_task": per_task,
            "adaptation_gain": cross.as_ref().and_then(|(m, _, _)| m.mean_gain()),
            "posterior_separation": cross
                .as_ref()
                .and_then(|(_, _, p)| p.as_ref().and_then(|p| p.separation())),
        });
        outln!("{v}")?;
        return Ok(());
    }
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
    if let Some((m, out, posteriors)) = &cross {
        outln!(
            "cross-context ({} episodes per cell): own z {:.2}, other tasks' z {:.2}, adaptation gain {}",
            args.episodes,
            m.own_mean(),
            m.own_mean() - m.mean_gain().unwrap_or(0.0),
            m.mean_gain()
                .map_or_else(|| "- (one task)".to_string(), |g| format!("{g:.2}"))
        )?;
        if let Some(sep) = posteriors.as_ref().and_then(|p| p.separation()) {
            outln!(
                "posterior separation (spread of the tasks' posterior means over the posteriors' own width): {sep:.3}"
            )?;
        }
        outln!(
            "wrote {}/cross-agent.{{csv,png,svg}}{}",
            out.display(),
            if posteriors.is_some() {
                " and posteriors.csv"
            } else {
                ""
            }
        )?;
    }
    Ok(())
}

/// `csp eval --bank FILE --env ID`.
fn eval_bank(
    bank: &std::path::Path,
    env: &str,
    episodes: usize,
    seed: u64,
    json: bool,
) -> CliResult {
    let bank = crate::bank::read_bank(bank)?;
    let r = crate::eval::evaluate_bank(&bank, env, episodes, seed)?;
    if json {
        outln!("{}", serde_json::to_string(&r)?)?;
        return Ok(());
    }
    outln!(
        "{}: {} contexts, {} deterministic episodes each on the task of the context's parameters",
        r.env,
        r.per_task.len(),
        r.episodes
    )?;
    outln!("{:>8}  {:>10}  parameters", "context", "return")?;
    for t in &r.per_task {
        let params = t
            .params
            .iter()
            .map(|(n, v)| format!("{n}={v:.4}"))
            .collect::<Vec<_>>()
            .join(" ");
        outln!("{:>8}  {:>10.2}  {params}", t.context, t.mean_return)?;
    }
    outln!("{:>8}  {:>10.2}", "mean", r.mean_return)?;
    Ok(())
}
