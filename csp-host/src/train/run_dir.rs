//! The run folder: its file names, atomic writes, the metrics CSV, the formulas, the learning
//! curve and the `--force` cleanup, in one place.

use super::TrainError;
use super::metrics::MetricsRow;
use std::path::{Path, PathBuf};

/// The resolved configuration.
pub const CONFIG_FILE: &str = "config.toml";
/// Per-iteration metrics.
pub const METRICS_FILE: &str = "metrics.csv";
/// Everything a resumed run needs (agent, optimisers, buffers, RNGs, metrics).
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";
/// The agent alone (encoder, policy, critics), for export, evaluation and sweeps.
pub const AGENT_FILE: &str = "agent.bin";
/// CSP's formula of the last evaluated test task, one line per evaluation (tab separated).
pub const FORMULAS_FILE: &str = "formulas.tsv";
/// Learning-curve file stem (`.png` and `.svg`).
pub const CURVE_STEM: &str = "curve";
/// Every file a run writes: what `--force` removes.
pub const RUN_FILES: &[&str] = &[
    CONFIG_FILE,
    METRICS_FILE,
    CHECKPOINT_FILE,
    AGENT_FILE,
    FORMULAS_FILE,
    "curve.png",
    "curve.svg",
];

/// A run folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// An existing run folder (nothing is checked until a file is read).
    pub fn open(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    /// Makes the folder for a new run. A non-empty folder is refused unless `force`, which
    /// removes the files of [`RUN_FILES`] (and nothing else the user keeps there).
    pub fn create(path: impl Into<PathBuf>, force: bool) -> Result<Self, TrainError> {
        let dir = Self::open(path);
        if dir.path.exists() {
            let non_empty = std::fs::read_dir(&dir.path)
                .map_err(dir.io_err(&dir.path))?
                .next()
                .is_some();
            if non_empty && !force {
                return Err(TrainError::Exists(dir.path.clone()));
            }
            for f in RUN_FILES {
                let p = dir.file(f);
                if p.exists() {
                    std::fs::remove_file(&p).map_err(dir.io_err(&p))?;
                }
            }
        }
        std::fs::create_dir_all(&dir.path).map_err(dir.io_err(&dir.path))?;
        Ok(dir)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path of `name` inside the folder.
    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Whether `name` exists.
    pub fn has(&self, name: &str) -> bool {
        self.file(name).exists()
    }

    fn io_err<'a>(&self, path: &'a Path) -> impl FnOnce(std::io::Error) -> TrainError + 'a {
        move |source| TrainError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// Writes `name` atomically (a temporary file, then a rename).
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<(), TrainError> {
        let p = self.file(name);
        crate::io::write_atomic(&p, bytes).map_err(self.io_err(&p))
    }

    /// Reads `name`.
    pub fn read(&self, name: &str) -> Result<Vec<u8>, TrainError> {
        let p = self.file(name);
        std::fs::read(&p).map_err(self.io_err(&p))
    }

    /// Reads `name` as text.
    pub fn read_text(&self, name: &str) -> Result<String, TrainError> {
        let p = self.file(name);
        std::fs::read_to_string(&p).map_err(self.io_err(&p))
    }

    /// Deletes the temporary files a killed writer left behind.
    pub fn remove_stale_temporaries(&self) -> Result<(), TrainError> {
        crate::io::remove_stale_temporaries(&self.path)
            .map(drop)
            .map_err(self.io_err(&self.path))
    }

    /// Writes `metrics.csv`.
    pub fn write_metrics(&self, rows: &[MetricsRow]) -> Result<(), TrainError> {
        self.write(METRICS_FILE, super::metrics::csv(rows).as_bytes())
    }

    /// Writes `formulas.tsv` (when the policy has formulas) and the learning curve; the
    /// metrics are [`RunDir::write_metrics`]'s.
    pub fn write_outputs(&self, rows: &[MetricsRow], title: &str) -> Result<(), TrainError> {
        let formulas: String = rows
            .iter()
            .filter_map(|r| {
                r.formula
                    .as_ref()
                    .map(|f| format!("{}\t{}\t{f}\n", r.iteration, r.env_steps))
            })
            .collect();
        if !formulas.is_empty() {
            let text = format!(
                "iteration\tenv_steps\tformula of the last evaluated test task\n{formulas}"
            );
            self.write(FORMULAS_FILE, text.as_bytes())?;
        }
        let pts = |f: fn(&MetricsRow) -> Option<f64>| -> Vec<(f64, f64)> {
            rows.iter()
                .filter_map(|r| f(r).map(|y| (r.env_steps as f64, y)))
                .collect()
        };
        let mut series = vec![crate::plot::Series {
            label: "test tasks".into(),
            points: pts(|r| r.test_return),
            ..Default::default()
        }];
        let train = pts(|r| r.train_return);
        if !train.is_empty() {
            series.push(crate::plot::Series {
                label: "train tasks".into(),
                points: train,
                ..Default::default()
            });
        }
        crate::plot::write_curve(&self.path, CURVE_STEM, title, &series)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_removes_every_run_file_and_nothing_else() {
        let d = std::env::temp_dir().join(format!("csp-run-dir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for f in RUN_FILES.iter().chain(&["notes.txt"]) {
            std::fs::write(d.join(f), b"x").unwrap();
        }
        let e = RunDir::create(&d, false).unwrap_err();
        assert!(matches!(e, TrainError::Exists(_)), "{e}");
        assert!(
            RUN_FILES.iter().all(|f| d.join(f).exists()),
            "refusal changes nothing"
        );
        let dir = RunDir::create(&d, true).unwrap();
        for f in RUN_FILES {
            assert!(!dir.has(f), "{f} survived --force");
        }
        assert!(dir.has("notes.txt"), "a file the run did not write stays");
        let _ = std::fs::remove_dir_all(&d);
    }
}
