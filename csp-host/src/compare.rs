//! `csp compare`: learning curves of several runs in one plot (mean and min-max band over the
//! seeds of each policy and setting), with reference lines, and a table of final returns and
//! wall times.

use crate::config::RunConfig;
use crate::plot::{PlotError, Series, write_curve};
use crate::train::{CONFIG_FILE, METRICS_FILE};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Errors of a comparison.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CompareError {
    /// A run folder could not be read.
    #[error("{path}: {why}")]
    Run {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// Plotting failed.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// Writing a table failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// One run's evaluated points.
#[derive(Clone, Debug)]
struct Run {
    policy: String,
    /// The resolved training configuration, `section.key` and value.
    settings: Vec<(String, String)>,
    seed: u64,
    /// `(iteration, env steps, test return)` of the evaluated iterations.
    points: Vec<(usize, f64, f64)>,
    wall_seconds: f64,
}

fn read_run(dir: &Path) -> Result<Run, CompareError> {
    let err = |path: PathBuf, why: String| CompareError::Run { path, why };
    let cfg_path = dir.join(CONFIG_FILE);
    let text =
        std::fs::read_to_string(&cfg_path).map_err(|e| err(cfg_path.clone(), e.to_string()))?;
    let cfg = RunConfig::from_toml(&text).map_err(|e| err(cfg_path.clone(), e.to_string()))?;
    let m_path = dir.join(METRICS_FILE);
    let text = std::fs::read_to_string(&m_path).map_err(|e| err(m_path.clone(), e.to_string()))?;
    let mut points = Vec::new();
    let mut wall = 0.0;
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || err(m_path.clone(), format!("malformed row `{line}`"));
        if f.len() < 4 {
            return Err(bad());
        }
        let it: usize = f[0].parse().map_err(|_| bad())?;
        let steps: f64 = f[1].parse().map_err(|_| bad())?;
        wall = f[2].parse().map_err(|_| bad())?;
        if !f[3].is_empty() {
            points.push((it, steps, f[3].parse().map_err(|_| bad())?));
        }
    }
    // The context-free control is its own group: it is the ablation a comparison sets beside
    // the contextual runs of the same policy.
    let policy = if cfg.train.encoder.context_free {
        format!("{}-context-free", cfg.policy)
    } else {
        cfg.policy.to_string()
    };
    Ok(Run {
        policy,
        settings: cfg.train.flat_values(),
        seed: cfg.seed,
        points,
        wall_seconds: wall,
    })
}

/// The summary of one policy over its seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySummary {
    /// Policy kind.
    pub policy: String,
    /// Seeds compared.
    pub seeds: Vec<u64>,
    /// Final test return of each seed (its last evaluation).
    pub finals: Vec<f64>,
    /// Mean of `finals`.
    pub mean: f64,
    /// Standard deviation of `finals` (population).
    pub std: f64,
    /// Mean wall seconds of a run.
    pub wall_seconds: f64,
}

/// Compares `runs`; writes `<stem>.png`, `<stem>.svg`, `<stem>.csv` and `<stem>.md` into `out`.
/// `references` are horizontal lines (label, value), such as the LQR optimum.
pub fn compare(
    runs: &[PathBuf],
    references: &[(String, f64)],
    title: &str,
    out: &Path,
    stem: &str,
) -> Result<Vec<PolicySummary>, CompareError> {
    let mut by_policy: BTreeMap<String, Vec<Run>> = BTreeMap::new();
    for dir in runs {
        let r = read_run(dir)?;
        by_policy.entry(r.policy.clone()).or_default().push(r);
    }
    compare_runs(&by_setting(by_policy), references, title, out, stem)
}

/// Splits each policy's runs by their resolved configurations: runs of one policy that differ
/// in some keys (`sac.reward_scale` 1 against 5, say) become one group per setting, labelled
/// `policy (key=value, ...)` with the keys that differ. Runs that differ only in their seed
/// keep the policy's name. The context-free control is told apart by its name already.
fn by_setting(by_policy: BTreeMap<String, Vec<Run>>) -> BTreeMap<String, Vec<Run>> {
    const NAMED: &str = "encoder.context_free";
    let mut out: BTreeMap<String, Vec<Run>> = BTreeMap::new();
    for (policy, runs) in by_policy {
        let differing: Vec<&str> = runs[0]
            .settings
            .iter()
            .filter(|(k, v)| {
                k != NAMED
                    && runs.iter().any(|r| {
                        r.settings.iter().find(|(k2, _)| k2 == k).map(|(_, v2)| v2) != Some(v)
                    })
            })
            .map(|(k, _)| k.as_str())
            .collect();
        if differing.is_empty() {
            out.insert(policy, runs);
            continue;
        }
        let differing: Vec<String> = differing.into_iter().map(str::to_string).collect();
        for mut r in runs {
            let values: Vec<String> = differing
                .iter()
                .filter_map(|k| r.settings.iter().find(|(k2, _)| k2 == k))
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            let label = format!("{policy} ({})", values.join(", "));
            r.policy = label.clone();
            out.entry(label).or_default().push(r);
        }
    }
    out
}

/// [`compare`] with the groups given: each `(label, run folders)` is one curve with its band and
/// one row of the table, whatever the runs' policies (`csp grid report` groups by policy and
/// setting). [`PolicySummary::policy`] holds the label.
pub fn compare_groups(
    groups: &[(String, Vec<PathBuf>)],
    references: &[(String, f64)],
    title: &str,
    out: &Path,
    stem: &str,
) -> Result<Vec<PolicySummary>, CompareError> {
    let mut by_label: BTreeMap<String, Vec<Run>> = BTreeMap::new();
    for (label, dirs) in groups {
        for dir in dirs {
            let mut r = read_run(dir)?;
            r.policy = label.clone();
            by_label.entry(label.clone()).or_default().push(r);
        }
    }
    compare_runs(&by_label, references, title, out, stem)
}

fn compare_runs(
    by_policy: &BTreeMap<String, Vec<Run>>,
    references: &[(String, f64)],
    title: &str,
    out: &Path,
    stem: &str,
) -> Result<Vec<PolicySummary>, CompareError> {
    let mut series = Vec::new();
    let mut summaries = Vec::new();
    let (mut x_min, mut x_max) = (f64::MAX, f64::MIN);
    for (policy, runs) in by_policy {
        // Iterations evaluated by every seed.
        let mut its: Vec<usize> = runs[0].points.iter().map(|p| p.0).collect();
        its.retain(|it| runs.iter().all(|r| r.points.iter().any(|p| p.0 == *it)));
        let mut points = Vec::new();
        let mut band = Vec::new();
        for it in its {
            let vals: Vec<(f64, f64)> = runs
                .iter()
                .filter_map(|r| r.points.iter().find(|p| p.0 == it).map(|p| (p.1, p.2)))
                .collect();
            let x = vals.iter().map(|v| v.0).sum::<f64>() / vals.len() as f64;
            let ys: Vec<f64> = vals.iter().map(|v| v.1).collect();
            let mean = ys.iter().sum::<f64>() / ys.len() as f64;
            let lo = ys.iter().copied().fold(f64::MAX, f64::min);
            let hi = ys.iter().copied().fold(f64::MIN, f64::max);
            points.push((x, mean));
            band.push((x, lo, hi));
            x_min = x_min.min(x);
            x_max = x_max.max(x);
        }
        series.push(Series {
            label: match runs.len() {
                1 => format!("{policy} (1 seed)"),
                n => format!("{policy} (mean of {n} seeds, band min-max)"),
            },
            points,
            band,
        });
        let finals: Vec<f64> = runs
            .iter()
            .map(|r| r.points.last().map(|p| p.2).unwrap_or(f64::NAN))
            .collect();
        let mean = finals.iter().sum::<f64>() / finals.len() as f64;
        let std =
            (finals.iter().map(|f| (f - mean).powi(2)).sum::<f64>() / finals.len() as f64).sqrt();
        summaries.push(PolicySummary {
            policy: policy.clone(),
            seeds: runs.iter().map(|r| r.seed).collect(),
            finals,
            mean,
            std,
            wall_seconds: runs.iter().map(|r| r.wall_seconds).sum::<f64>() / runs.len() as f64,
        });
    }
    if x_min > x_max {
        (x_min, x_max) = (0.0, 1.0);
    }
    for (label, v) in references {
        series.push(Series {
            label: label.clone(),
            points: vec![(x_min, *v), (x_max, *v)],
            band: Vec::new(),
        });
    }
    write_curve(out, stem, title, &series)?;
    let mut csv = String::from("policy,seeds,final_test_returns,mean,std,mean_wall_seconds\n");
    let mut md = String::from(
        "| policy | seeds | final test return (mean ± std) | per seed | wall time per run |\n|---|---|---:|---|---:|\n",
    );
    for s in &summaries {
        let seeds: Vec<String> = s.seeds.iter().map(|x| x.to_string()).collect();
        let finals: Vec<String> = s.finals.iter().map(|x| format!("{x:.1}")).collect();
        // A group label may hold a comma (a setting such as `sac.q_hidden=32,32`).
        let label = if s.policy.contains([',', '"']) {
            format!("\"{}\"", s.policy.replace('"', "\"\""))
        } else {
            s.policy.clone()
        };
        csv.push_str(&format!(
            "{},{},{},{},{},{}\n",
            label,
            seeds.join(" "),
            finals.join(" "),
            s.mean,
            s.std,
            s.wall_seconds
        ));
        md.push_str(&format!(
            "| {} | {} | {:.1} ± {:.1} | {} | {:.0} s |\n",
            s.policy,
            seeds.join(", "),
            s.mean,
            s.std,
            finals.join(", "),
            s.wall_seconds
        ));
    }
    for (label, v) in references {
        md.push_str(&format!("| {label} (reference) | | {v:.1} | | |\n"));
    }
    for (ext, text) in [("csv", csv), ("md", md)] {
        let path = out.join(format!("{stem}.{ext}"));
        crate::io::write_atomic(&path, text.as_bytes()).map_err(|source| CompareError::Io {
            path: path.clone(),
            source,
        })?;
    }
    Ok(summaries)
}
