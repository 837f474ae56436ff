//! `csp adapt`: from an adapter and logged transitions to a policy bank, with csp-core's
//! on-device adaptation.

use super::CliResult;
use crate::adapter::{adapt_transitions, read_adapter, read_transitions};
use crate::bank::write_bank;
use clap::Args;
use csp_core::adapter::Adapter;
use std::path::PathBuf;

const ADAPT_HELP: &str = "\
Examples:
  csp export runs/csp-s0 --adapter adapter.bin
  csp adapt adapter.bin --prior --out prior.bin
  csp env rollout --env cartpole-fl-ood --task-index 45 --bank prior.bin --steps 200 \\
      --transitions-out log.json > /dev/null
  csp adapt adapter.bin --transitions log.json --out bank.bin --env cartpole-fl-ood --task-index 45
  csp eval --bank bank.bin --env cartpole-fl-ood

What it does, in the order a device does it (the same csp-core code): each transition's context
row [s, a, r, s'] goes through the encoder, whose Gaussian factor is multiplied into the
posterior (a running sum of precisions and precision-weighted means); z is the posterior mean;
the generator and selector give the coefficients and the selection probabilities for z; the
mask keeps the paths with probability above 0.5; the network is compiled to its live paths and
written as a one-policy bank. No simulator and no critic is needed.

Transitions file: a JSON array of {\"obs\": [...], \"action\": [...], \"reward\": r,
\"next_obs\": [...]} (a one-dimensional action may be a plain number), or a CSV file whose header
names obs_0.., action_0.. (or action), reward and next_obs_0.. in any order. Actions are the
policy's, in [-1, 1], as `csp env rollout` takes them. `csp env rollout --transitions-out`
writes such a file.

The posterior's spread is printed: its standard deviation per latent dimension, where the prior's
is 1. A dimension still near 1 means the data told the encoder little about it; log more
transitions before trusting the policy. The bank is written atomically: an existing file is only
replaced when adaptation succeeded.";

/// Arguments of `csp adapt`.
#[derive(Args)]
#[command(after_help = ADAPT_HELP)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["transitions", "prior"])))]
pub struct AdaptArgs {
    /// An adapter file (written by `csp export RUN --adapter FILE`).
    adapter: PathBuf,
    /// The logged transitions (JSON or CSV, see below).
    #[arg(long, value_name = "FILE")]
    transitions: Option<PathBuf>,
    /// No transitions: the prior policy (z at the prior mean, 0), what a device serves before it
    /// has adapted.
    #[arg(long)]
    prior: bool,
    /// Output bank file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Use only the first N transitions of the file.
    #[arg(long, value_name = "N")]
    max_transitions: Option<usize>,
    /// Refuse to adapt on fewer transitions than this.
    #[arg(long, value_name = "N", default_value_t = 1)]
    min_transitions: u32,
    /// Context id of the policy in the bank.
    #[arg(long, value_name = "ID", conflicts_with = "task_index")]
    context_id: Option<u32>,
    /// Task values stored with the policy (comma separated, in the env's parameter order), so
    /// that `csp eval --bank` can rebuild the task.
    #[arg(
        long,
        value_name = "V,..",
        value_delimiter = ',',
        conflicts_with = "task_index"
    )]
    context_values: Vec<f32>,
    /// The env the adapter was trained on: checks the sizes and names the formula's inputs.
    #[arg(long, value_name = "ID")]
    env: Option<String>,
    /// With --env: the context id and values of task N of the env's task list for --seed (train
    /// tasks first, test tasks last).
    #[arg(long, value_name = "N", requires = "env")]
    task_index: Option<usize>,
    /// Seed of the env's task list (with --task-index; use the run's seed).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the result as one JSON object: {"transitions", "z", "std", "selected_paths",
    /// "formulas", "out"}.
    #[arg(long)]
    json: bool,
}

/// Runs `csp adapt`.
pub fn adapt(args: AdaptArgs) -> CliResult {
    let bytes = read_adapter(&args.adapter)?;
    let adapter = Adapter::decode(&bytes)?;
    let (n, a) = (adapter.n_obs(), adapter.n_actions());
    let mut names: &[&str] = &[];
    let (mut id, mut values) = (args.context_id.unwrap_or(0), args.context_values.clone());
    if let Some(env_id) = &args.env {
        let spec = crate::envs::env_spec(env_id)?;
        if (spec.obs_dim, spec.action_dim) != (n, a) {
            return Err(format!(
                "{}: the adapter reads {n} observation values and gives {a} actions, {} has {} and {}",
                args.adapter.display(),
                spec.id,
                spec.obs_dim,
                spec.action_dim
            )
            .into());
        }
        names = crate::envs::input_names(spec.id);
        if let Some(i) = args.task_index {
            let env = crate::envs::make_env(spec.id, args.seed)?;
            let task = env.tasks().get(i).ok_or_else(|| {
                format!(
                    "{} has {} tasks for seed {} (0..{}), not {i}",
                    spec.id,
                    env.tasks().len(),
                    args.seed,
                    env.tasks().len()
                )
            })?;
            id = i as u32;
            values = task.params.iter().map(|(_, v)| *v as f32).collect();
        }
    }
    let mut transitions = match &args.transitions {
        Some(path) => read_transitions(path, n, a)?,
        None => Vec::new(),
    };
    if let Some(m) = args.max_transitions {
        transitions.truncate(m);
    }
    let min = if args.prior { 0 } else { args.min_transitions };
    let r = adapt_transitions(&bytes, &transitions, min, id, &values)?;
    write_bank(&args.out, &r.bank)?;
    let std: Vec<f32> = r.variance.iter().map(|v| v.sqrt()).collect();
    let policy = r.bank.policy(0).expect("one policy");
    let paths: Vec<usize> = (0..a).filter_map(|d| policy.selected_paths(d)).collect();
    let formulas: Vec<String> = (0..a)
        .filter_map(|d| policy.expression(d, names).map(|e| format!("a{d} = {e}")))
        .collect();
    if args.json {
        let v = serde_json::json!({
            "transitions": r.transitions,
            "z": r.z,
            "std": std,
            "selected_paths": paths,
            "formulas": formulas,
            "out": args.out.display().to_string(),
        });
        outln!("{v}")?;
        return Ok(());
    }
    let list = |v: &[f32]| {
        v.iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    outln!(
        "posterior from {} transitions: z (its mean) = [{}]",
        r.transitions,
        list(&r.z)
    )?;
    let widest = std.iter().copied().fold(0.0f32, f32::max);
    outln!(
        "posterior std per latent dimension = [{}] (the prior's is 1; widest {widest:.4})",
        list(&std)
    )?;
    if r.transitions > 0 && widest > 0.5 {
        outln!(
            "warning: the posterior is still wide (std above 0.5 of the prior's): the transitions \
             say little about the task; more of them would make the policy more trustworthy"
        )?;
    }
    for (d, (f, p)) in formulas.iter().zip(&paths).enumerate() {
        // A policy of hundreds of paths (an untrained selector) is no formula to read here.
        if f.len() <= 400 {
            outln!("{f}   ({p} selected paths)")?;
        } else {
            outln!("a{d}: {p} selected paths (`csp show` prints the formula)")?;
        }
    }
    outln!(
        "wrote {} (context {id}, {} task values)",
        args.out.display(),
        values.len()
    )?;
    Ok(())
}
