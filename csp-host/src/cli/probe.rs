//! `csp probe`.

use super::CliResult;
use crate::plot::{Series, write_lines};
use crate::policies::PolicyKind;
use crate::train::probe::{Probe, ProbeOptions, ProbeRow, csv};
use crate::train::{RunDir, Trainer};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

const PROBE_HELP: &str = "\
Examples:
  csp probe runs/pearl-s0 --policy csp --steps 20000 --out runs/probe-csp-on-pearl
  csp probe runs/csp-s1 --policy pearl --steps 20000 --out runs/probe-pearl-on-csp
  csp probe runs/pearl-s0 --policy csp --set csp.grad_norm=100 --out runs/probe-no-clip
  csp probe runs/pearl-s0 --policy pearl --set eval.train_tasks=5 --out runs/probe-control
  csp probe runs/csp-s1 --policy csp --warm --out runs/probe-continue

A run that never learns a skill leaves two questions: were its critics never shown what the
skill is worth (exploration), or could its policy not follow critics that knew (optimisation)?
The probe keeps the finished DONOR run's critics, encoder and replay buffers, frozen, and trains
a freshly initialised policy of --policy against them with SAC's policy loss alone, on the
donor's schedule (CSP's annealing moves one iteration per schedule.num_train_steps_per_itr
steps). It evaluates the policy with the donor's protocol, encoder and test tasks before the
first step and every --eval-every steps. With --warm the donor's own policy continues instead,
with its optimiser state: a policy that stopped improving in its run although its critics
would pay for better is stuck in its own state. Nothing in the donor's folder is written.

Files written into --out: probe.csv (per evaluation: step, the schedule's iteration, test
return, train return, CSP's selected paths per action dimension, then policy_loss, log_pi, q_pi
and the policy's own terms averaged since the previous row), probe-return.{png,svg} (test and
train return against policy steps), probe-q.{png,svg} (mean min Q of the policy's actions) and
probe.toml (the configuration: the donor's, with the probe's policy, seed and --set values,
under a comment line with the donor and the probe's options).
The probe runs on the donor's thread count and is deterministic for a seed.";

/// Arguments of `csp probe`.
#[derive(Args)]
#[command(after_help = PROBE_HELP)]
pub struct ProbeArgs {
    /// A finished run folder (its checkpoint.bin is read): the donor of critics, encoder, replay.
    donor: PathBuf,
    /// The fresh policy: `csp`, `pearl` or `hyper`.
    #[arg(long)]
    policy: String,
    /// Policy steps in all.
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
    steps: u64,
    /// Evaluate every N steps (and before the first).
    #[arg(long, value_name = "N", default_value_t = 2_000, value_parser = clap::value_parser!(u64).range(1..))]
    eval_every: u64,
    /// Continue the donor's own policy (its kind only) with its optimiser state, instead of a
    /// fresh one: does the trained policy still follow its frozen critics?
    #[arg(long)]
    warm: bool,
    /// Seed of the fresh policy, the minibatches and the evaluations.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Override one value of the donor's configuration as SECTION.KEY=VALUE: the fresh policy's
    /// section (`csp.grad_norm=100`), `sac.alpha`, `sac.policy_lr`, `eval.train_tasks`.
    /// Repeatable.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// Output folder (refused if it exists, unless --force).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Overwrite an existing output folder.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Runs `csp probe`.
pub fn probe(args: ProbeArgs) -> CliResult {
    let policy = PolicyKind::from_name(&args.policy).ok_or_else(|| {
        format!(
            "unknown policy {:?}; probe csp, pearl or hyper",
            args.policy
        )
    })?;
    if same_folder(&args.donor, &args.out) {
        return Err("--out is the donor's folder; the probe never writes there".into());
    }
    let donor = Trainer::load(&RunDir::open(&args.donor))?;
    let opts = ProbeOptions {
        policy,
        steps: args.steps as usize,
        eval_every: args.eval_every as usize,
        seed: args.seed,
        warm: args.warm,
        overrides: args.set.clone(),
    };
    let mut probe = Probe::new(donor, opts)?;
    let out = RunDir::create(&args.out, args.force)?;
    // The header records what the configuration alone does not: the donor and the probe's
    // own options.
    let header = format!(
        "# csp probe {} --policy {}{} --steps {} --eval-every {} --seed {}\n",
        args.donor.display(),
        args.policy,
        if args.warm { " --warm" } else { "" },
        args.steps,
        args.eval_every,
        args.seed
    );
    let toml = header + &probe.config().to_toml();
    out.write("probe.toml", toml.as_bytes())?;

    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(args.steps)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} step {pos}/{len} | {msg} | ETA {eta_precise}")
            .expect("valid template"),
    );
    let show = |v: Option<f64>| v.map_or_else(|| "-".into(), |x| format!("{x:.1}"));
    let rows = probe.run(|r: &ProbeRow| {
        bar.set_position(r.step as u64);
        let q = r.term("q_pi");
        bar.set_message(format!(
            "test return {} | q_pi {}",
            show(r.test_return),
            show(q)
        ));
        bar.println(format!(
            "step {:>7}  iteration {:>3}  test {:>9}  train {:>9}  q_pi {:>8}",
            r.step,
            r.iteration,
            show(r.test_return),
            show(r.train_return),
            show(q)
        ));
    })?;
    bar.finish_and_clear();
    out.write("probe.csv", csv(&rows).as_bytes())?;

    let line = |label: &str, pick: &dyn Fn(&ProbeRow) -> Option<f64>| Series {
        label: label.into(),
        points: rows
            .iter()
            .filter_map(|r| pick(r).map(|v| (r.step as f64, v)))
            .collect(),
        band: Vec::new(),
    };
    let mut returns = vec![line("test tasks", &|r| r.test_return)];
    if rows.iter().any(|r| r.train_return.is_some()) {
        returns.push(line("train tasks", &|r| r.train_return));
    }
    let title = format!(
        "{} policy on the critics of {}",
        args.policy,
        args.donor.display()
    );
    write_lines(
        out.path(),
        "probe-return",
        &title,
        ("policy steps", "return"),
        &returns,
    )?;
    let q = line("mean min Q of the policy's actions", &|r| r.term("q_pi"));
    write_lines(
        out.path(),
        "probe-q",
        &title,
        ("policy steps", "q_pi"),
        &[q],
    )?;
    let last = rows.last().and_then(|r| r.test_return);
    outln!(
        "{} steps: test return {} (before the first step {}); files in {}",
        args.steps,
        show(last),
        show(rows.first().and_then(|r| r.test_return)),
        args.out.display()
    )?;
    Ok(())
}

/// Do `a` and `b` name the same existing folder?
fn same_folder(a: &Path, b: &Path) -> bool {
    matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y)
}
