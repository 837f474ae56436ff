//! One row of `metrics.csv` per iteration. Every loss and rollout metric travels with its column
//! name, so the header and the values cannot drift apart.

/// One named value of a row.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Metric {
    /// Column name.
    pub name: String,
    /// Value.
    pub value: f32,
}

/// One row of `metrics.csv`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricsRow {
    /// Iteration (0-based).
    pub iteration: usize,
    /// Environment steps of data collection so far (evaluation excluded, as rlkit counts).
    pub env_steps: u64,
    /// Wall-clock seconds of training so far (across resumes).
    pub wall_seconds: f64,
    /// Mean protocol score on the test tasks, if evaluated this iteration.
    pub test_return: Option<f64>,
    /// Mean protocol score on `eval.train_tasks` random train tasks, if evaluated.
    pub train_return: Option<f64>,
    /// The loss terms averaged over the iteration's gradient steps, then the policy's rollout
    /// metrics (CSP: selected paths per action dimension of the policy of the last evaluated
    /// test task, or of the last collected train trajectory).
    pub metrics: Vec<Metric>,
    /// The readable formula of that rollout policy, when the policy has one (CSP) and the
    /// iteration was evaluated.
    pub formula: Option<String>,
}

impl MetricsRow {
    /// The value of column `name`.
    pub fn get(&self, name: &str) -> Option<f32> {
        self.metrics
            .iter()
            .find(|m| m.name == name)
            .map(|m| m.value)
    }
}

/// The columns before the named metrics.
pub const FIXED_COLUMNS: &str = "iteration,env_steps,wall_seconds,test_return,train_return";

/// `metrics.csv` text. The named columns are those of the first row; every row of a run has the
/// same ones.
pub fn csv(rows: &[MetricsRow]) -> String {
    let mut s = String::from(FIXED_COLUMNS);
    let names: Vec<&str> = rows
        .first()
        .map(|r| r.metrics.iter().map(|m| m.name.as_str()).collect())
        .unwrap_or_default();
    for n in &names {
        s.push(',');
        s.push_str(n);
    }
    s.push('\n');
    let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    for r in rows {
        debug_assert!(
            r.metrics
                .iter()
                .map(|m| m.name.as_str())
                .eq(names.iter().copied()),
            "every row has the columns of the first"
        );
        s.push_str(&format!(
            "{},{},{:.3},{},{}",
            r.iteration,
            r.env_steps,
            r.wall_seconds,
            opt(r.test_return),
            opt(r.train_return)
        ));
        for m in &r.metrics {
            s.push_str(&format!(",{}", m.value));
        }
        s.push('\n');
    }
    s
}
