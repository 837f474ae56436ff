//! `csp grid report`: a grid's finished runs through `csp compare`'s machinery, one comparison
//! per env with a group per policy and setting (curves with min-max bands over the seeds, the
//! table of final returns), and beside it the runs' selected paths, for CSP runs the returns
//! of their exported policy banks, and for every run with a context the adaptation gains of its
//! cross-context matrices.

use super::state::{RunState, inspect};
use super::{GridDir, GridError, RunSpec, io_err};
use crate::adapt::CrossMatrix;
use crate::export::{MaskChoice, TaskSet, export_run};
use crate::train::METRICS_FILE;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The folder of the report inside a grid folder.
pub const REPORT_DIR: &str = "report";

/// How to report.
#[derive(Clone, Debug, PartialEq)]
pub struct ReportOptions {
    /// Horizontal reference lines, `(label, value)`, on every env's plot.
    pub references: Vec<(String, f64)>,
    /// Export every finished CSP run's test tasks to a bank and measure it (`None`: no export).
    pub export: Option<ExportOptions>,
    /// Cross every finished run's test tasks with one another's contexts, this many episodes
    /// per cell (`None`: no cross). The full agent's matrix is made for every policy with a
    /// context; an exported CSP bank's matrix comes with its export.
    pub cross_episodes: Option<usize>,
    /// Which online context each task's z is inferred from, in the exports and the crosses.
    pub context: crate::export::ContextSource,
}

/// The export of the report's CSP runs (as `csp export --tasks test`).
#[derive(Clone, Debug, PartialEq)]
pub struct ExportOptions {
    /// How the exported mask is chosen.
    pub mask: MaskChoice,
    /// Episodes per return.
    pub episodes: usize,
    /// Seed of the export.
    pub seed: u64,
}

/// One run of the report.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRow {
    /// The run.
    pub run: String,
    /// Its group within its env (policy and setting).
    pub group: String,
    /// Its seed.
    pub seed: u64,
    /// Its last evaluated test return.
    pub final_return: Option<f64>,
    /// Its best test return.
    pub best_return: Option<f64>,
    /// CSP: selected paths per action dimension (of the export where there is one, else of the
    /// last rollout policy in `metrics.csv`).
    pub selected_paths: Option<f64>,
    /// CSP with export: the full agent's mean return on the test tasks, in the export.
    pub agent_return: Option<f64>,
    /// CSP with export: the exported bank's mean return on the test tasks.
    pub exported_return: Option<f64>,
    /// CSP with export: the bank file.
    pub bank: Option<PathBuf>,
    /// CSP with export: Table 2's "mostly selected" paths (in at least 90% of the tasks' masks).
    pub mostly_selected: Option<f64>,
    /// CSP with export: the exported bank's adaptation gain (own policy minus the others').
    pub bank_gain: Option<f64>,
    /// With cross: the full agent's adaptation gain (own z minus the others' z).
    pub agent_gain: Option<f64>,
    /// With cross: how far apart the test tasks' posteriors are, in their own widths.
    pub posterior_separation: Option<f64>,
}

/// One group of an env: its runs' figures over the seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupRow {
    /// Policy and setting.
    pub group: String,
    /// Finished seeds.
    pub seeds: usize,
    /// Mean and std (population) of the final test returns.
    pub final_return: (f64, f64),
    /// Mean selected paths, where known.
    pub selected_paths: Option<f64>,
    /// Mean exported return, where measured.
    pub exported_return: Option<f64>,
    /// Mean agent return of the exports, where measured.
    pub agent_return: Option<f64>,
    /// Mean "mostly selected" paths, where measured.
    pub mostly_selected: Option<f64>,
    /// Mean adaptation gain of the exported banks, where measured.
    pub bank_gain: Option<f64>,
    /// Mean adaptation gain of the full agents, where measured.
    pub agent_gain: Option<f64>,
}

/// The report of one env.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvReport {
    /// The env.
    pub env: String,
    /// Its folder in the report.
    pub dir: PathBuf,
    /// Its groups.
    pub groups: Vec<GroupRow>,
    /// Its finished runs.
    pub runs: Vec<RunRow>,
    /// Runs of the env not finished yet (left out).
    pub unfinished: usize,
}

/// The last value of column `name` in a run's `metrics.csv`.
fn last_column(run_dir: &Path, name: &str) -> Option<f64> {
    let text = std::fs::read_to_string(run_dir.join(METRICS_FILE)).ok()?;
    let mut lines = text.lines();
    let col = lines.next()?.split(',').position(|c| c == name)?;
    lines
        .rev()
        .find_map(|l| l.split(',').nth(col)?.parse::<f64>().ok())
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn show(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

/// Writes the report of `grid` into `GRID/report/`: per env `ENV/compare.{png,svg,csv,md}`
/// (the compare machinery), `ENV/runs.csv` (every finished run), `ENV/summary.md` (per group:
/// final return, selected paths, exported return) and `ENV/banks/RUN.bin` (the exported banks),
/// and `report/README.md` with every env's tables. `on_run` is called before each export.
pub fn report(
    grid: &GridDir,
    opts: &ReportOptions,
    on_run: &mut dyn FnMut(&str),
) -> Result<Vec<EnvReport>, GridError> {
    let manifest = grid.manifest()?;
    let mut by_env: BTreeMap<String, (Vec<&RunSpec>, usize)> = BTreeMap::new();
    let mut order = Vec::new();
    for spec in &manifest.runs {
        if !order.contains(&spec.env) {
            order.push(spec.env.clone());
        }
        let entry = by_env.entry(spec.env.clone()).or_default();
        let finished = grid.run_path(&spec.name).exists()
            && inspect(grid, spec, None)?.state == RunState::Done;
        if finished {
            entry.0.push(spec);
        } else {
            entry.1 += 1;
        }
    }
    if by_env.values().all(|(runs, _)| runs.is_empty()) {
        return Err(GridError::NothingFinished(grid.path().to_path_buf()));
    }
    let root = grid.path().join(REPORT_DIR);
    let mut reports = Vec::new();
    for env in order {
        let (specs, unfinished) = &by_env[&env];
        if specs.is_empty() {
            continue;
        }
        let dir = root.join(&env);
        std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let mut groups: Vec<(String, Vec<PathBuf>)> = Vec::new();
        for s in specs {
            let path = grid.run_path(&s.name);
            match groups.iter_mut().find(|(g, _)| *g == s.label()) {
                Some((_, v)) => v.push(path),
                None => groups.push((s.label(), vec![path])),
            }
        }
        let title = format!("{env}: test return on the test tasks");
        let summaries =
            crate::compare::compare_groups(&groups, &opts.references, &title, &dir, "compare")?;
        let mut rows = Vec::new();
        for s in specs {
            let run_dir = grid.run_path(&s.name);
            let info = inspect(grid, s, None)?;
            let mut row = RunRow {
                run: s.name.clone(),
                group: s.label(),
                seed: s.seed,
                final_return: info.last_return,
                best_return: info.best_return,
                selected_paths: last_column(&run_dir, "csp_selected_paths"),
                agent_return: None,
                exported_return: None,
                bank: None,
                mostly_selected: None,
                bank_gain: None,
                agent_gain: None,
                posterior_separation: None,
            };
            let cross_dir = dir.join("cross");
            let write_cross = |m: &CrossMatrix, kind: &str, title: &str| {
                std::fs::create_dir_all(&cross_dir).map_err(io_err(&cross_dir))?;
                m.write(&cross_dir, &format!("{}-{kind}", s.name), title)
                    .map_err(|source| GridError::Cross {
                        run: s.name.clone(),
                        source: Box::new(source.into()),
                    })
            };
            let exported = opts.export.as_ref().filter(|_| s.policy == "csp");
            if let Some(e) = exported {
                on_run(&s.name);
                let (bank, r) = export_run(
                    &run_dir,
                    TaskSet::Test,
                    &[e.mask],
                    e.episodes,
                    e.seed,
                    opts.cross_episodes.is_some(),
                    opts.context,
                )
                .map_err(|source| GridError::Export {
                    run: s.name.clone(),
                    source,
                })?;
                let path = dir.join("banks").join(format!("{}.bin", s.name));
                crate::bank::write_bank(&path, &bank).map_err(|source| GridError::Bank {
                    run: s.name.clone(),
                    source,
                })?;
                row.selected_paths = Some(r.selected_paths);
                row.agent_return = Some(r.agent_mean());
                row.exported_return = Some(r.exported_mean(0));
                row.bank = Some(path);
                row.mostly_selected = Some(r.mostly_selected);
                if opts.cross_episodes.is_some() {
                    row.bank_gain = r.cross.mean_gain();
                    write_cross(&r.cross, "bank", &format!("{}: exported bank", s.name))?;
                    if let Some(m) = &r.agent_cross {
                        row.agent_gain = m.mean_gain();
                        write_cross(m, "agent", &format!("{}: full agent", s.name))?;
                    }
                    row.posterior_separation = r.posteriors.separation();
                }
            }
            // The full agent's cross for the runs the export did not cross (every policy but
            // LQR has an encoder; LQR reads its task and has nothing to infer).
            if let (Some(episodes), None, false) =
                (opts.cross_episodes, exported, s.policy == "lqr")
            {
                on_run(&s.name);
                let (m, posteriors) = crate::eval::cross_run(
                    &run_dir,
                    episodes,
                    0,
                    crate::export::ContextSource::default(),
                )
                .map_err(|source| GridError::Cross {
                    run: s.name.clone(),
                    source: Box::new(source),
                })?;
                row.agent_gain = m.mean_gain();
                row.posterior_separation = posteriors.and_then(|p| p.separation());
                write_cross(&m, "agent", &format!("{}: full agent", s.name))?;
            }
            rows.push(row);
        }
        let groups: Vec<GroupRow> = summaries
            .iter()
            .map(|sum| {
                let of = |f: fn(&RunRow) -> Option<f64>| -> Option<f64> {
                    let v: Vec<f64> = rows
                        .iter()
                        .filter(|r| r.group == sum.policy)
                        .filter_map(f)
                        .collect();
                    mean(&v)
                };
                GroupRow {
                    group: sum.policy.clone(),
                    seeds: sum.seeds.len(),
                    final_return: (sum.mean, sum.std),
                    selected_paths: of(|r| r.selected_paths),
                    exported_return: of(|r| r.exported_return),
                    agent_return: of(|r| r.agent_return),
                    mostly_selected: of(|r| r.mostly_selected),
                    bank_gain: of(|r| r.bank_gain),
                    agent_gain: of(|r| r.agent_gain),
                }
            })
            .collect();
        write_env_files(&dir, &rows, &groups, opts)?;
        reports.push(EnvReport {
            env,
            dir,
            groups,
            runs: rows,
            unfinished: *unfinished,
        });
    }
    write_index(&root, &reports)?;
    Ok(reports)
}

/// The markdown table of an env's groups.
pub fn summary_table(groups: &[GroupRow]) -> String {
    let mut md = String::from(
        "| policy and setting | seeds | final test return (mean ± std) | selected / mostly selected paths | exported bank | full agent (export) | adaptation gain: bank / agent |\n|---|---:|---:|---:|---:|---:|---:|\n",
    );
    for g in groups {
        let exported = match (g.exported_return, g.agent_return) {
            (Some(e), Some(a)) if a > 0.0 => format!("{e:.1} ({:.1}%)", 100.0 * e / a),
            // Costs (negative returns, e.g. HalfCheetah's): a ratio would read backwards, as
            // `csp export` says too.
            (Some(e), Some(a)) => {
                let how = if e >= a { "better" } else { "worse" };
                format!("{e:.1} ({:.1} {how})", (e - a).abs())
            }
            (e, _) => show(e, 1),
        };
        let paths = match g.mostly_selected {
            Some(m) => format!("{} / {m:.2}", show(g.selected_paths, 2)),
            None => show(g.selected_paths, 2),
        };
        md.push_str(&format!(
            "| {} | {} | {:.1} ± {:.1} | {paths} | {exported} | {} | {} / {} |\n",
            g.group,
            g.seeds,
            g.final_return.0,
            g.final_return.1,
            show(g.agent_return, 1),
            show(g.bank_gain, 1),
            show(g.agent_gain, 1),
        ));
    }
    md
}

fn write(path: &Path, text: &str) -> Result<(), GridError> {
    crate::io::write_atomic(path, text.as_bytes()).map_err(io_err(path))
}

fn write_env_files(
    dir: &Path,
    rows: &[RunRow],
    groups: &[GroupRow],
    opts: &ReportOptions,
) -> Result<(), GridError> {
    let quote = |s: &str| {
        if s.contains([',', '"']) {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_string()
        }
    };
    let mut csv = String::from(
        "run,group,seed,final_test_return,best_test_return,selected_paths,agent_return,exported_return,bank,mostly_selected,bank_gain,agent_gain,posterior_separation\n",
    );
    for r in rows {
        let num = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            quote(&r.run),
            quote(&r.group),
            r.seed,
            num(r.final_return),
            num(r.best_return),
            num(r.selected_paths),
            num(r.agent_return),
            num(r.exported_return),
            r.bank
                .as_ref()
                .map(|b| quote(&b.display().to_string()))
                .unwrap_or_default(),
            num(r.mostly_selected),
            num(r.bank_gain),
            num(r.agent_gain),
            num(r.posterior_separation),
        ));
    }
    write(&dir.join("runs.csv"), &csv)?;
    let mut md = summary_table(groups);
    if let Some(e) = &opts.export {
        md.push_str(&format!(
            "\nExported banks: the test tasks of each CSP run, mask `{}`, {} episodes per return, seed {} (as `csp export --tasks test`); the percentage is of the full agent's return in the same export (where that return is not positive, how much better or worse than it the bank does).\n",
            e.mask.name(),
            e.episodes,
            e.seed
        ));
    }
    if let Some(episodes) = opts.cross_episodes {
        md.push_str(&format!(
            "\nAdaptation gain: each test task run with the policy made for every test task ({episodes} episodes per cell; `cross/RUN-bank.csv` for the exported bank, `cross/RUN-agent.csv` for the full agent on each task's inferred z); the gain is the own policy's return minus the mean of the others', averaged over the tasks.\n"
        ));
    }
    write(&dir.join("summary.md"), &md)
}

fn write_index(root: &Path, reports: &[EnvReport]) -> Result<(), GridError> {
    let mut md = String::from("# Grid report\n\nWritten by `csp grid report`.\n");
    for r in reports {
        md.push_str(&format!(
            "\n## {}\n\n![{}]({}/compare.svg)\n\n{}",
            r.env,
            r.env,
            r.env,
            summary_table(&r.groups)
        ));
        if r.unfinished > 0 {
            md.push_str(&format!(
                "\n{} run(s) of this env are not finished and are left out.\n",
                r.unfinished
            ));
        }
        md.push_str(&format!(
            "\nPer run: [`{0}/runs.csv`]({0}/runs.csv); curves and final returns: [`{0}/compare.md`]({0}/compare.md).\n",
            r.env
        ));
    }
    write(&root.join("README.md"), &md)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(exported: f64, agent: f64) -> GroupRow {
        GroupRow {
            group: "csp".into(),
            seeds: 1,
            final_return: (agent, 0.0),
            selected_paths: Some(17.5),
            exported_return: Some(exported),
            agent_return: Some(agent),
            mostly_selected: Some(17.5),
            bank_gain: Some(0.8),
            agent_gain: Some(-0.4),
        }
    }

    #[test]
    fn summary_shows_the_bank_as_a_share_of_a_positive_return() {
        let md = summary_table(&[group(333.9, 331.8)]);
        assert!(md.contains("| 333.9 (100.6%) | 331.8 |"), "{md}");
    }

    #[test]
    fn summary_shows_the_bank_against_a_negative_return_as_better_or_worse() {
        // HalfCheetah's standard run: the bank scores 5.5 more than its agent. A ratio of the
        // two negative numbers (97.8%) would read as a loss.
        let md = summary_table(&[group(-240.2, -245.7)]);
        assert!(md.contains("| -240.2 (5.5 better) | -245.7 |"), "{md}");
        let md = summary_table(&[group(-250.0, -245.7)]);
        assert!(md.contains("| -250.0 (4.3 worse) | -245.7 |"), "{md}");
    }
}
