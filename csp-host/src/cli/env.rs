//! `csp envs` (the environment table) and `csp env rollout` (step an env through given actions,
//! for debugging and for comparison with Gymnasium).

use super::CliResult;
use crate::adapter::LoggedTransition;
use crate::envs::{self, EnvSpec, MetaEnv};
use clap::{Args, Subcommand};
use std::fmt::Write as _;
use std::io::Read as _;
use std::path::PathBuf;

/// Arguments of `csp envs`.
#[derive(Args)]
#[command(
    after_help = "Examples:\n  csp envs\n  csp envs --json\n\nThe MuJoCo envs \
                        (inverted-double-pendulum-params, hopper-params, walker2d-params, \
                        cheetah-vel-ood) are listed only in builds with `--features mujoco`."
)]
pub struct EnvsArgs {
    /// Print the table as JSON: one object per environment with its sizes, episode length, task
    /// counts and, per task parameter, the default and the train and test intervals ([lo, hi)).
    #[arg(long)]
    json: bool,
}

/// The `csp env` subcommands.
#[derive(Subcommand)]
pub enum EnvCommand {
    /// Step one environment through a given action sequence and print, as a JSON array, what each
    /// step returns: `{"obs": [...], "reward": r, "terminated": b, "truncated": b}`.
    ///
    /// Actions are the policy's, in [-1, 1] (values beyond are clipped, as in training), mapped
    /// onto the env's own action box. Every action in the file is played, also after a step that
    /// terminates or truncates (Gymnasium's behaviour: CartPole pays 0 after termination) unless
    /// --stop-on-done is given.
    #[command(after_help = ROLLOUT_EXAMPLES)]
    Rollout(RolloutArgs),
    /// The return of a uniformly random policy: the floor that a trained policy must beat.
    ///
    /// Plays `--episodes` episodes on each task of the chosen split with actions drawn uniformly
    /// from [-1, 1]^A and prints the mean and standard deviation over tasks (with --json, also one
    /// mean per task). Compare with the `test_return` column of a run's metrics.csv.
    #[command(after_help = "Examples:\n  csp env random --env cartpole-fl-ood\n  \
        csp env random --env lunarlander-g --episodes 5 --tasks all --json")]
    Random(RandomArgs),
}

/// Which tasks of an env's list.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum TaskSplit {
    /// The training tasks (the front of the list).
    Train,
    /// The test tasks (the back of the list), as `test_return` in metrics.csv.
    Test,
    /// Every task.
    All,
}

/// Arguments of `csp env random`.
#[derive(Args)]
pub struct RandomArgs {
    /// Environment id (`csp envs` lists them).
    #[arg(long, value_name = "ID")]
    env: String,
    /// Seed of the task list (use a run's seed to get its tasks) and of the episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episodes per task.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    episodes: u32,
    /// Which tasks to play.
    #[arg(long, value_enum, default_value_t = TaskSplit::Test)]
    tasks: TaskSplit,
    /// Print JSON: {"env", "seed", "episodes", "tasks", "mean", "std", "per_task"}.
    #[arg(long)]
    json: bool,
}

const ROLLOUT_EXAMPLES: &str = "\
Examples:
  echo '[0.5, -1, 1, 0.25]' > acts.json
  csp env rollout --env cartpole-fl-ood --task '{\"force_mag\": 12.0, \"length\": 0.6}' \\
      --state '[0.01, 0, 0.02, 0]' --actions acts.json
  csp env rollout --env pendulum-params --task '{\"g\": 9.81}' --state '[3.14, 0]' --actions acts.json
  csp env rollout --env pendulum-params --task-index 42 --seed 1 --actions - < acts.json
  echo '[[0.1, -0.2, 0.3], [0, 0, 0]]' > hop.json     # MuJoCo envs: build with --features mujoco
  csp env rollout --env hopper-params --task '{\"body_mass.torso\": 1.0}' \\
      --state '{\"qpos\": [0, 1.25, 0, 0, 0, 0], \"qvel\": [0, 0, 0, 0, 0, 0]}' --actions hop.json
  csp env rollout --env cartpole-fl-ood --task-index 45 --bank prior.bin --steps 200 \\
      --transitions-out log.json

With --bank the actions come from a policy bank's compiled policy (--context picks it, else the
first) for --steps steps; an episode that ends is followed by a reset (seeded --seed + 1, + 2, ...)
until the steps are done. --transitions-out logs every step as {\"obs\", \"action\", \"reward\",
\"next_obs\"} (the action clipped to [-1, 1] as played), the file `csp adapt --transitions` reads.

Output of the first example (one object per action; the f32 observations are written exactly, as
the f64 numbers they convert to, so Python reads the same values Gymnasium returns):
  [
  {\"obs\":[0.009999999776482582,0.11678300052881241,0.019999999552965164,-0.14104987680912018],
   \"reward\":1.0,\"terminated\":false,\"truncated\":false},
  ...
  ]";

/// Arguments of `csp env rollout`.
#[derive(Args)]
pub struct RolloutArgs {
    /// Environment id (`csp envs` lists them).
    #[arg(long, value_name = "ID")]
    env: String,
    /// Task parameters as a JSON object, e.g. '{"force_mag": 12.0, "length": 0.6}'. Parameters
    /// left out take the Gymnasium default; without --task and --task-index every parameter does.
    #[arg(long, value_name = "JSON", conflicts_with = "task_index")]
    task: Option<String>,
    /// Use task N of the env's task list (train tasks first, test tasks last) for --seed.
    #[arg(long, value_name = "N")]
    task_index: Option<usize>,
    /// Seed of the task list (for --task-index) and of the initial state (without --state).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Initial physical state as JSON: an array [x, x_dot, theta, theta_dot] for CartPole,
    /// [theta, theta_dot] for Pendulum; for the MuJoCo envs an object
    /// {"qpos": [nq numbers], "qvel": [nv numbers]} of MuJoCo's generalized positions and
    /// velocities, set exactly and followed by mj_forward, as Gymnasium's set_state (`csp envs`
    /// shows each env's). Without it the env resets from its own initial-state distribution with
    /// --seed.
    #[arg(long, value_name = "JSON")]
    state: Option<String>,
    /// JSON file with the actions: an array with one entry per step, each an array of A numbers
    /// or, for one-dimensional actions, a plain number. `-` reads standard input.
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present = "bank",
        conflicts_with = "bank"
    )]
    actions: Option<PathBuf>,
    /// Act with a policy bank's compiled policy instead of an actions file.
    #[arg(long, value_name = "FILE")]
    bank: Option<PathBuf>,
    /// The context id of the bank's policy to act with (default: its first policy).
    #[arg(long, value_name = "ID", requires = "bank")]
    context: Option<u32>,
    /// Steps to play with --bank (default: the env's episode length).
    #[arg(long, value_name = "N", requires = "bank")]
    steps: Option<usize>,
    /// Also write the transitions as JSON (`csp adapt --transitions` reads it).
    #[arg(long, value_name = "FILE")]
    transitions_out: Option<PathBuf>,
    /// Stop after the first step that sets `terminated` or `truncated`.
    #[arg(long)]
    stop_on_done: bool,
}

/// Runs `csp envs`.
pub fn envs(args: EnvsArgs) -> CliResult {
    if args.json {
        outln!("{}", serde_json::to_string_pretty(envs::env_specs())?)?;
    } else {
        out!("{}", envs_table(envs::env_specs()))?;
        let missing = envs::unavailable_env_ids();
        if !missing.is_empty() {
            outln!(
                "not in this build: {} (MuJoCo; run `bash scripts/setup-mujoco.sh`, then build \
                 with `--features mujoco`)",
                missing.join(", ")
            )?;
        }
    }
    Ok(())
}

fn intervals(ranges: &[(f64, f64)]) -> String {
    ranges
        .iter()
        .map(|(lo, hi)| format!("[{lo}, {hi})"))
        .collect::<Vec<_>>()
        .join(" or ")
}

fn envs_table(specs: &[EnvSpec]) -> String {
    let mut out = String::new();
    for s in specs {
        let split = if s.test_out_of_distribution {
            "out of distribution"
        } else {
            "same distribution"
        };
        let _ = writeln!(out, "{} (Gymnasium {}): {}", s.id, s.gym_id, s.summary);
        let _ = writeln!(
            out,
            "  obs {} {}, action {} in [-1, 1], {} steps, {} train + {} test tasks ({split})",
            s.obs_dim,
            s.obs_doc,
            s.action_dim,
            s.max_path_length,
            s.num_train_tasks,
            s.num_test_tasks
        );
        let _ = writeln!(out, "  state {}", s.state_doc);
        for p in s.params {
            let _ = writeln!(
                out,
                "  {:<10} default {:<5} train {:<14} test {:<26} {}",
                p.name,
                p.default,
                intervals(p.train),
                intervals(p.test),
                p.doc
            );
        }
        let _ = writeln!(out, "  example --task '{}'", s.example_task());
    }
    out
}

/// Runs a `csp env` subcommand.
pub fn run(cmd: EnvCommand) -> CliResult {
    match cmd {
        EnvCommand::Rollout(args) => rollout(args),
        EnvCommand::Random(args) => random(args),
    }
}

fn parse_json(what: &str, text: &str) -> Result<serde_json::Value, String> {
    serde_json::from_str(text).map_err(|e| format!("--{what} is not valid JSON ({e}): `{text}`"))
}

fn read_actions(path: &PathBuf, action_dim: usize) -> Result<Vec<Vec<f32>>, String> {
    let name = path.display();
    let text = if path.as_os_str() == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .map_err(|e| format!("cannot read actions from standard input: {e}"))?;
        s
    } else {
        std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read actions file `{name}`: {e}"))?
    };
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("actions file `{name}` is not valid JSON: {e}"))?;
    let list = value
        .as_array()
        .ok_or_else(|| format!("actions file `{name}` must hold a JSON array of actions"))?;
    let number = |v: &serde_json::Value, t: usize| {
        v.as_f64()
            .map(|x| x as f32)
            .ok_or_else(|| format!("action {t} in `{name}`: `{v}` is not a number"))
    };
    list.iter()
        .enumerate()
        .map(|(t, entry)| match entry {
            serde_json::Value::Array(values) => {
                if values.len() != action_dim {
                    return Err(format!(
                        "action {t} in `{name}` has {} values, the environment takes {action_dim}",
                        values.len()
                    ));
                }
                values.iter().map(|v| number(v, t)).collect()
            }
            v if action_dim == 1 => Ok(vec![number(v, t)?]),
            v => Err(format!(
                "action {t} in `{name}`: expected an array of {action_dim} numbers, got `{v}`"
            )),
        })
        .collect()
}

fn rollout(args: RolloutArgs) -> CliResult {
    let spec = envs::env_spec(&args.env)?;
    let mut env = envs::make_env(spec.id, args.seed)?;
    match (&args.task, args.task_index) {
        (_, Some(i)) => env.set_task(i)?,
        (Some(text), None) => {
            env.set_task_params(&spec.task_from_json(&parse_json("task", text)?)?)?
        }
        (None, None) => env.set_task_params(&spec.task_from_json(&serde_json::json!({}))?)?,
    }
    let actions = match &args.actions {
        Some(path) => Some(read_actions(path, env.action_dim())?),
        None => None,
    };
    let obs = match &args.state {
        Some(text) => env.reset_to_state(&parse_json("state", text)?)?,
        None => env.reset(args.seed),
    };
    let mut log = Vec::new();
    let lines = match (&actions, &args.bank) {
        (Some(actions), _) => play(env.as_mut(), obs, actions, args.stop_on_done, &mut log)?,
        (None, Some(path)) => {
            let bank = crate::bank::read_bank(path)?;
            if (bank.n_obs(), bank.n_actions()) != (spec.obs_dim, spec.action_dim) {
                return Err(format!(
                    "{}: its policies read {} observation values and give {} actions, {} has {} and {}",
                    path.display(),
                    bank.n_obs(),
                    bank.n_actions(),
                    spec.id,
                    spec.obs_dim,
                    spec.action_dim
                )
                .into());
            }
            let policy = match args.context {
                Some(id) => bank
                    .select(id)
                    .map_err(|_| format!("{}: no policy for context {id}", path.display()))?,
                None => bank
                    .policy(0)
                    .ok_or_else(|| format!("{}: the bank holds no policy", path.display()))?,
            };
            let steps = args.steps.unwrap_or(spec.max_path_length);
            play_policy(
                env.as_mut(),
                obs,
                &policy,
                steps,
                args.seed,
                args.stop_on_done,
                &mut log,
            )?
        }
        (None, None) => unreachable!("clap requires --actions or --bank"),
    };
    if let Some(path) = &args.transitions_out {
        crate::adapter::write_transitions(path, &log)?;
    }
    outln!("[\n{}\n]", lines.join(",\n"))?;
    Ok(())
}

fn random(args: RandomArgs) -> CliResult {
    let spec = envs::env_spec(&args.env)?;
    let mut env = envs::make_env(spec.id, args.seed)?;
    let train = env.num_train_tasks();
    let indices: Vec<usize> = match args.tasks {
        TaskSplit::Train => (0..train).collect(),
        TaskSplit::Test => (train..env.tasks().len()).collect(),
        TaskSplit::All => (0..env.tasks().len()).collect(),
    };
    let per_task =
        envs::random_policy_returns(env.as_mut(), &indices, args.episodes as usize, args.seed)?;
    let n = per_task.len().max(1) as f64;
    let mean = per_task.iter().sum::<f64>() / n;
    let std = (per_task.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    let split = format!("{:?}", args.tasks).to_lowercase();
    if args.json {
        let value = serde_json::json!({
            "env": spec.id,
            "seed": args.seed,
            "episodes": args.episodes,
            "tasks": split,
            "mean": mean,
            "std": std,
            "per_task": per_task,
        });
        outln!("{value}")?;
    } else {
        outln!(
            "{}: random policy, {} {split} tasks x {} episodes: return {mean:.1} +- {std:.1}",
            spec.id,
            indices.len(),
            args.episodes
        )?;
    }
    Ok(())
}

/// Plays `actions` from observation `obs` and returns one JSON object (as text) per step; every
/// transition goes into `log`.
fn play(
    env: &mut dyn MetaEnv,
    mut obs: Vec<f32>,
    actions: &[Vec<f32>],
    stop_on_done: bool,
    log: &mut Vec<LoggedTransition>,
) -> Result<Vec<String>, String> {
    let mut lines = Vec::with_capacity(actions.len());
    for (t, a) in actions.iter().enumerate() {
        let step = env.step(a).map_err(|e| format!("step {t}: {e}"))?;
        lines.push(step_line(&step));
        log.push(LoggedTransition {
            obs: std::mem::replace(&mut obs, step.obs.clone()),
            // As the env plays it (and the trainer stores it): clipped to [-1, 1].
            action: a.iter().map(|x| x.clamp(-1.0, 1.0)).collect(),
            reward: step.reward as f32,
            next_obs: step.obs.clone(),
        });
        if stop_on_done && (step.terminated || step.truncated) {
            break;
        }
    }
    Ok(lines)
}

fn step_line(step: &envs::Step) -> String {
    serde_json::json!({
        "obs": step.obs,
        "reward": step.reward,
        "terminated": step.terminated,
        "truncated": step.truncated,
    })
    .to_string()
}

/// Plays a compiled policy for `steps` steps from `obs`, resetting (seeded `seed + k`) after an
/// episode ends unless `stop_on_done`; every transition goes into `log`.
fn play_policy(
    env: &mut dyn MetaEnv,
    mut obs: Vec<f32>,
    policy: &csp_core::bank::HostPolicyRef<'_>,
    steps: usize,
    seed: u64,
    stop_on_done: bool,
    log: &mut Vec<LoggedTransition>,
) -> Result<Vec<String>, String> {
    let mut lines = Vec::with_capacity(steps);
    let mut action = vec![0.0f32; env.action_dim()];
    let mut resets = 0u64;
    for t in 0..steps {
        policy
            .act(&obs, &mut action)
            .map_err(|e| format!("step {t}: the policy has no action: {e}"))?;
        let step = env.step(&action).map_err(|e| format!("step {t}: {e}"))?;
        lines.push(step_line(&step));
        let done = step.terminated || step.truncated;
        log.push(LoggedTransition {
            obs: std::mem::replace(&mut obs, step.obs.clone()),
            action: action.clone(),
            reward: step.reward as f32,
            next_obs: step.obs,
        });
        if done {
            if stop_on_done {
                break;
            }
            resets += 1;
            obs = env.reset(seed.wrapping_add(resets));
        }
    }
    Ok(lines)
}
