//! How much an agent uses its context: cross-context return matrices and the adaptation gain.
//!
//! A contextual policy earns its context when the policy made for a task does better on that task
//! than the policies made for the other tasks. The matrix runs every task `i` with the policy
//! made for every task `j` (`returns[i][j]`); the adaptation gain of task `i` is its own
//! policy's return minus the mean return of the others' policies on it. A gain near zero says
//! the context changes nothing that matters; a clearly positive gain says it does.
//!
//! Episodes of one row share their reset seeds across policies (common random numbers), so a
//! row's differences come from the policies, not from the starts.

use crate::bank::HostBank;
use crate::envs::{EnvError, MetaEnv};
use crate::export::run_compiled;
use crate::nn::rng::seeded;
use crate::pearl::encoder::Belief;
use crate::pearl::sampler::rollout;
use crate::plot::{PlotError, write_heatmap};
use crate::policies::Actor;
use rand::RngCore;
use std::path::Path;

/// Mean returns of each task under the policy made for each task.
#[derive(Clone, Debug, PartialEq)]
pub struct CrossMatrix {
    /// The env's task indices, in row (and column) order.
    pub tasks: Vec<usize>,
    /// Task parameters, for display, per row.
    pub names: Vec<String>,
    /// `returns[i][j]`: mean return on task `tasks[i]` of the policy made for task `tasks[j]`.
    pub returns: Vec<Vec<f64>>,
    /// Where the tasks form a one-parameter family (HalfCheetah's goal velocity, LunarLander's
    /// gravity): the parameter's name and each row's value. The heatmap orders its rows and
    /// columns by it, so that a policy that adapts shows as a band along the diagonal.
    pub axis: Option<(String, Vec<f64>)>,
}

impl CrossMatrix {
    /// Return of task `i` under its own policy.
    pub fn own(&self, i: usize) -> f64 {
        self.returns[i][i]
    }

    /// Mean return of task `i` under the other tasks' policies (`None` with a single task).
    pub fn others(&self, i: usize) -> Option<f64> {
        let n = self.tasks.len();
        (n > 1).then(|| {
            let s: f64 = (0..n).filter(|&j| j != i).map(|j| self.returns[i][j]).sum();
            s / (n - 1) as f64
        })
    }

    /// Adaptation gain of task `i`: own return minus the others' mean.
    pub fn gain(&self, i: usize) -> Option<f64> {
        self.others(i).map(|o| self.own(i) - o)
    }

    /// Mean adaptation gain over tasks.
    pub fn mean_gain(&self) -> Option<f64> {
        let n = self.tasks.len();
        (n > 1).then(|| (0..n).filter_map(|i| self.gain(i)).sum::<f64>() / n as f64)
    }

    /// Mean own-policy return over tasks.
    pub fn own_mean(&self) -> f64 {
        let n = self.tasks.len().max(1);
        (0..self.tasks.len()).map(|i| self.own(i)).sum::<f64>() / n as f64
    }

    /// The matrix as CSV: one row per task run, one `policy_<task>` column per policy, then the
    /// own return, the others' mean and the gain.
    pub fn csv(&self) -> String {
        let mut s = String::from("task,parameters");
        for t in &self.tasks {
            s.push_str(&format!(",policy_{t}"));
        }
        s.push_str(",own,others_mean,gain\n");
        for (i, t) in self.tasks.iter().enumerate() {
            s.push_str(&format!("{t},\"{}\"", self.names[i]));
            for v in &self.returns[i] {
                s.push_str(&format!(",{v}"));
            }
            let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
            s.push_str(&format!(
                ",{},{},{}\n",
                self.own(i),
                opt(self.others(i)),
                opt(self.gain(i))
            ));
        }
        s
    }

    /// The rows (and columns) in the heatmap's order: by the family's parameter where
    /// [`CrossMatrix::axis`] has one, else as run.
    pub fn display_order(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.tasks.len()).collect();
        if let Some((_, values)) = &self.axis {
            order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
        }
        order
    }

    /// Writes `<stem>.csv` and a heatmap `<stem>.png` / `<stem>.svg` (columns: the policy's
    /// task, rows: the task run; positions in [`CrossMatrix::tasks`]) into `dir`.
    pub fn write(&self, dir: &Path, stem: &str, title: &str) -> Result<(), AdaptError> {
        let csv_path = dir.join(format!("{stem}.csv"));
        crate::io::write_atomic(&csv_path, self.csv().as_bytes()).map_err(|source| {
            AdaptError::Io {
                path: csv_path.display().to_string(),
                source,
            }
        })?;
        let n = self.tasks.len();
        let positions: Vec<f64> = (0..n).map(|i| i as f64).collect();
        let gain = self
            .mean_gain()
            .map_or(String::new(), |g| format!(", gain {g:.1}"));
        let order = self.display_order();
        let (axes, by) = match &self.axis {
            Some((name, values)) if n > 0 => (
                (
                    format!("policy made for task, ranked by {name}"),
                    format!("task run, ranked by {name}"),
                ),
                format!(
                    ", {name} {:.2} to {:.2}",
                    values[order[0]],
                    values[order[n - 1]]
                ),
            ),
            _ => (
                ("policy made for task #".into(), "task run #".into()),
                String::new(),
            ),
        };
        let cells: Vec<Vec<f64>> = order
            .iter()
            .map(|&i| order.iter().map(|&j| self.returns[i][j]).collect())
            .collect();
        write_heatmap(
            dir,
            stem,
            &format!("{title}{gain}{by}"),
            (&axes.0, &axes.1),
            &positions,
            &positions,
            &cells,
        )?;
        Ok(())
    }
}

/// The posterior the encoder inferred for each task: whether it tells the tasks apart at all.
#[derive(Clone, Debug, PartialEq)]
pub struct Posteriors {
    /// The env's task indices.
    pub tasks: Vec<usize>,
    /// Task parameters, for display.
    pub names: Vec<String>,
    /// The posterior of each task.
    pub beliefs: Vec<Belief>,
}

impl Posteriors {
    /// How far apart the tasks' posteriors are against their own width:
    /// `sqrt(sum_d Var_tasks(mu_d) / sum_d mean_tasks(var_d))`. Well below 1, z is mostly the
    /// sampling noise of one shared posterior and cannot carry the task; above 1 the tasks'
    /// latents separate. `None` with fewer than two tasks or zero widths (the context-free
    /// control).
    pub fn separation(&self) -> Option<f64> {
        let n = self.beliefs.len();
        let l = self.beliefs.first().map_or(0, |b| b.mu.len());
        if n < 2 {
            return None;
        }
        let (mut between, mut within) = (0.0f64, 0.0f64);
        for d in 0..l {
            let mean = self.beliefs.iter().map(|b| f64::from(b.mu[d])).sum::<f64>() / n as f64;
            between += self
                .beliefs
                .iter()
                .map(|b| (f64::from(b.mu[d]) - mean).powi(2))
                .sum::<f64>()
                / n as f64;
            within += self
                .beliefs
                .iter()
                .map(|b| f64::from(b.var[d]))
                .sum::<f64>()
                / n as f64;
        }
        (within > 0.0).then(|| (between / within).sqrt())
    }

    /// One row per task: its parameters, the posterior means `mu_d` and variances `var_d`.
    pub fn csv(&self) -> String {
        let l = self.beliefs.first().map_or(0, |b| b.mu.len());
        let mut s = String::from("task,parameters");
        (0..l).for_each(|d| s.push_str(&format!(",mu_{d}")));
        (0..l).for_each(|d| s.push_str(&format!(",var_{d}")));
        s.push('\n');
        for ((t, name), b) in self.tasks.iter().zip(&self.names).zip(&self.beliefs) {
            s.push_str(&format!("{t},\"{name}\""));
            b.mu.iter().for_each(|v| s.push_str(&format!(",{v}")));
            b.var.iter().for_each(|v| s.push_str(&format!(",{v}")));
            s.push('\n');
        }
        s
    }

    /// Writes `<stem>.csv` into `dir`.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<(), AdaptError> {
        let path = dir.join(format!("{stem}.csv"));
        crate::io::write_atomic(&path, self.csv().as_bytes()).map_err(|source| AdaptError::Io {
            path: path.display().to_string(),
            source,
        })
    }
}

/// Errors of the adaptation measures.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AdaptError {
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Plotting failed.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The policy cannot run on a task.
    #[error(transparent)]
    Policy(#[from] crate::policies::PolicyError),
    /// Writing a file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// Reset seeds of the episodes of row `i`: the same for every policy of the row.
pub fn row_seeds(seed: u64, i: usize, episodes: usize) -> Vec<u64> {
    let mut rng = seeded(seed, 0xC055 + i as u64);
    (0..episodes).map(|_| rng.next_u64()).collect()
}

/// One episode of a column's policy on the env's current task, from a reset seed: its return.
type Episode<'e> = dyn FnMut(&mut dyn MetaEnv, usize, u64) -> Result<f64, AdaptError> + 'e;

/// The matrix of `tasks` (rows) by `columns` policies: `episode(env, j, reset_seed)` runs one
/// episode of column `j`'s policy on the env's current task and returns its return. Each row's
/// episodes use the same reset seeds in every column.
fn cross_matrix(
    env: &mut dyn MetaEnv,
    tasks: &[usize],
    columns: usize,
    episodes: usize,
    seed: u64,
    episode: &mut Episode<'_>,
) -> Result<CrossMatrix, AdaptError> {
    let episodes = episodes.max(1);
    let mut returns = Vec::with_capacity(tasks.len());
    let mut names = Vec::with_capacity(tasks.len());
    let axis = one_parameter(env.tasks(), tasks);
    for (i, &task) in tasks.iter().enumerate() {
        env.set_task(task)?;
        names.push(env.tasks()[task].to_string());
        let seeds = row_seeds(seed, i, episodes);
        let mut row = Vec::with_capacity(columns);
        for j in 0..columns {
            let mut r = 0.0;
            for &s in &seeds {
                r += episode(env, j, s)?;
            }
            row.push(r / episodes as f64);
        }
        returns.push(row);
    }
    Ok(CrossMatrix {
        tasks: tasks.to_vec(),
        names,
        returns,
        axis,
    })
}

/// The name and the per-row values of the one parameter that `tasks` share, if each of them has
/// exactly one and it is the same.
fn one_parameter(all: &[crate::envs::Task], tasks: &[usize]) -> Option<(String, Vec<f64>)> {
    let name = match all.get(*tasks.first()?)?.params.as_slice() {
        [(name, _)] => name.clone(),
        _ => return None,
    };
    let values = tasks
        .iter()
        .map(|&t| match all.get(t)?.params.as_slice() {
            [(n, v)] if *n == name => Some(*v),
            _ => None,
        })
        .collect::<Option<Vec<f64>>>()?;
    Some((name, values))
}

/// Runs each of `tasks` with each of the bank's policies (`bank.policy(j)` was made for
/// `tasks[j]`), `episodes` deterministic episodes of at most `max_path_length` steps each.
pub fn compiled_cross(
    env: &mut dyn MetaEnv,
    bank: &HostBank,
    tasks: &[usize],
    max_path_length: usize,
    episodes: usize,
    seed: u64,
) -> Result<CrossMatrix, AdaptError> {
    cross_matrix(env, tasks, tasks.len(), episodes, seed, &mut |env, j, s| {
        let policy = bank.policy(j).expect("one policy per task");
        Ok(run_compiled(env, &policy, max_path_length, s)?)
    })
}

/// What makes the policy of column `j` of an agent's cross matrix.
#[derive(Clone, Copy, Debug)]
pub enum CrossBy<'a> {
    /// The latent inferred for each task (`[j]` for column `j`), held for the episode.
    Latent(&'a [Vec<f32>]),
    /// The task definition itself (`[j]` for column `j`): the LQR oracle designs its controller
    /// from it, so its matrix shows what a perfectly informed controller gains by adapting.
    Task(&'a [crate::envs::Task]),
}

/// Runs each of `tasks` with the full agent made for each task (by `by`), `episodes`
/// deterministic episodes each. CSP samples a new mask per episode, as its rollouts do.
pub fn agent_cross(
    env: &mut dyn MetaEnv,
    actor: &mut dyn Actor,
    by: CrossBy<'_>,
    tasks: &[usize],
    max_path_length: usize,
    episodes: usize,
    seed: u64,
) -> Result<CrossMatrix, AdaptError> {
    let columns = match by {
        CrossBy::Latent(zs) => zs.len(),
        CrossBy::Task(t) => t.len(),
    };
    cross_matrix(env, tasks, columns, episodes, seed, &mut |env, j, s| {
        // Every policy of the row gets the same streams: the episode's (whose first draw is the
        // reset seed) and the mask's.
        match by {
            CrossBy::Latent(zs) => actor.set_rollout_z(&zs[j], &mut seeded(s, 1)),
            CrossBy::Task(t) => actor.set_rollout_task(&t[j])?,
        }
        Ok(rollout(env, actor, max_path_length, true, &mut seeded(s, 0))?.ret)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matrix() -> CrossMatrix {
        CrossMatrix {
            tasks: vec![7, 8, 9],
            names: vec!["a".into(), "b".into(), "c".into()],
            // Task 7 does best with its own policy, task 8 does not, task 9 does not care.
            returns: vec![
                vec![10.0, 4.0, 2.0],
                vec![5.0, 1.0, 3.0],
                vec![6.0, 6.0, 6.0],
            ],
            axis: None,
        }
    }

    #[test]
    fn the_gain_is_own_return_minus_the_others_mean() {
        let m = matrix();
        assert_eq!(m.own(0), 10.0);
        assert_eq!(m.others(0), Some(3.0));
        assert_eq!(m.gain(0), Some(7.0));
        assert_eq!(m.gain(1), Some(-3.0));
        assert_eq!(m.gain(2), Some(0.0));
        assert_eq!(m.mean_gain(), Some(4.0 / 3.0));
        assert_eq!(m.own_mean(), 17.0 / 3.0);
        let one = CrossMatrix {
            tasks: vec![1],
            names: vec!["x".into()],
            returns: vec![vec![3.0]],
            axis: None,
        };
        assert_eq!((one.gain(0), one.mean_gain()), (None, None));
    }

    #[test]
    fn a_one_parameter_family_orders_the_heatmap_by_its_parameter() {
        let task = |id, params: &[(&str, f64)]| crate::envs::Task {
            id,
            params: params.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        };
        let goals = [
            task(0, &[("goal_velocity", 2.0)]),
            task(1, &[("goal_velocity", 0.5)]),
            task(2, &[("goal_velocity", 1.0)]),
        ];
        let axis = one_parameter(&goals, &[0, 1, 2]);
        assert_eq!(axis, Some(("goal_velocity".into(), vec![2.0, 0.5, 1.0])));
        let m = CrossMatrix { axis, ..matrix() };
        assert_eq!(m.display_order(), vec![1, 2, 0]);
        // Several parameters, or not the same one: the tasks keep their order.
        let two = [task(0, &[("force", 1.0), ("length", 0.5)])];
        assert_eq!(one_parameter(&two, &[0]), None);
        let mixed = [task(0, &[("a", 1.0)]), task(1, &[("b", 1.0)])];
        assert_eq!(one_parameter(&mixed, &[0, 1]), None);
        assert_eq!(matrix().display_order(), vec![0, 1, 2]);
        // The CSV keeps the run's order either way.
        assert_eq!(m.csv(), matrix().csv());
        let dir = std::env::temp_dir().join(format!("csp-adapt-axis-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        m.write(&dir, "cross", "sorted").unwrap();
        let svg = std::fs::read_to_string(dir.join("cross.svg")).unwrap();
        assert!(svg.contains("by goal_velocity"), "{svg}");
        assert!(svg.contains("goal_velocity 0.50 to 2.00"), "{svg}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn the_csv_has_a_column_per_policy_and_the_gain() {
        let csv = matrix().csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "task,parameters,policy_7,policy_8,policy_9,own,others_mean,gain"
        );
        assert_eq!(lines[1], "7,\"a\",10,4,2,10,3,7");
        assert_eq!(lines[2], "8,\"b\",5,1,3,1,4,-3");
        assert_eq!(lines.len(), 4);
    }

    #[test]
    fn separation_compares_the_spread_of_the_means_with_the_widths() {
        let b = |mu: f32, var: f32| Belief {
            mu: vec![mu, 0.0],
            var: vec![var, var],
        };
        let p = |beliefs| Posteriors {
            tasks: vec![0, 1],
            names: vec!["a".into(), "b".into()],
            beliefs,
        };
        // Means 1 and 3: Var = 1 on dim 0, 0 on dim 1; widths 0.25 + 0.25.
        let s = p(vec![b(1.0, 0.25), b(3.0, 0.25)]).separation().unwrap();
        assert!((s - (1.0f64 / 0.5).sqrt()).abs() < 1e-12, "{s}");
        assert_eq!(p(vec![b(1.0, 0.0), b(3.0, 0.0)]).separation(), None);
        let csv = p(vec![b(1.0, 0.25), b(3.0, 0.25)]).csv();
        assert_eq!(
            csv.lines().collect::<Vec<_>>(),
            [
                "task,parameters,mu_0,mu_1,var_0,var_1",
                "0,\"a\",1,0,0.25,0.25",
                "1,\"b\",3,0,0.25,0.25"
            ]
        );
    }

    #[test]
    fn rows_share_their_reset_seeds_and_differ_from_each_other() {
        assert_eq!(row_seeds(5, 2, 3), row_seeds(5, 2, 3));
        assert_ne!(row_seeds(5, 2, 3), row_seeds(5, 3, 3));
        assert_eq!(row_seeds(5, 2, 3)[..2], row_seeds(5, 2, 2)[..]);
    }
}
