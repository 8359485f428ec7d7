//! Training metric logs: window means of [`UpdateMetrics`], kept in memory (the offline
//! trainer logs them per algorithm step, the live learner per environment step). Files are
//! the binary's business.

use crate::UpdateMetrics;

const N: usize = UpdateMetrics::NAMES.len();

/// One logged row: the step count at the end of the window and the window means.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricRow {
    pub step: u64,
    pub values: [Option<f32>; N],
}

/// Window means of training metrics.
#[derive(Clone, Debug, Default)]
pub struct MetricLog {
    rows: Vec<MetricRow>,
    sums: [f64; N],
    counts: [u32; N],
}

impl MetricLog {
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    #[must_use]
    pub fn rows(&self) -> &[MetricRow] {
        &self.rows
    }

    /// A log of rows read back from a file.
    #[must_use]
    pub fn from_rows(rows: Vec<MetricRow>) -> Self {
        Self {
            rows,
            ..Self::default()
        }
    }

    /// Adds one step's metrics to the open window (non-finite values are left out).
    pub fn accumulate(&mut self, m: &UpdateMetrics) {
        for (k, v) in m.values().iter().enumerate() {
            if let Some(v) = v.filter(|v| v.is_finite()) {
                self.sums[k] += f64::from(v);
                self.counts[k] += 1;
            }
        }
    }

    /// Adds the metrics of algorithm step `step` (0-based); closes a window after every
    /// `every` steps.
    pub fn add(&mut self, step: u64, m: &UpdateMetrics, every: u64) {
        self.accumulate(m);
        if (step + 1).is_multiple_of(every.max(1)) {
            self.close_window(step + 1);
        }
    }

    /// Closes the open window as a row at `steps` (a run ending between two log points still
    /// logs its last steps); nothing when the window is empty.
    pub fn close_window(&mut self, steps: u64) {
        if self.counts.iter().all(|&c| c == 0) {
            return;
        }
        let mut values = [None; N];
        for ((v, sum), count) in values.iter_mut().zip(self.sums).zip(self.counts) {
            if count > 0 {
                // Means of f32 metrics fit f32.
                #[allow(clippy::cast_possible_truncation)]
                let mean = (sum / f64::from(count)) as f32;
                *v = Some(mean);
            }
        }
        self.rows.push(MetricRow {
            step: steps,
            values,
        });
        self.sums = [0.0; N];
        self.counts = [0; N];
    }

    /// Drops rows past `steps` (a run killed after its last checkpoint logged steps that the
    /// resumed run will take again).
    #[must_use]
    pub fn truncated_to(mut self, steps: u64) -> Self {
        self.rows.retain(|r| r.step <= steps);
        self
    }

    /// `(step, value)` points of one metric.
    #[must_use]
    pub fn series(&self, name: &str) -> Vec<(f64, f64)> {
        let Some(k) = UpdateMetrics::NAMES.iter().position(|n| *n == name) else {
            return Vec::new();
        };
        self.rows
            .iter()
            .filter_map(|r| r.values[k].map(|v| (r.step as f64, f64::from(v))))
            .collect()
    }

    /// A short line for the progress bar.
    #[must_use]
    pub fn last_message(&self) -> String {
        let Some(r) = self.rows.last() else {
            return String::new();
        };
        let pick = ["critic_loss", "q_human", "q_novice", "alpha", "bc_loss"];
        UpdateMetrics::NAMES
            .iter()
            .zip(r.values)
            .filter(|(n, v)| pick.contains(n) && v.is_some())
            .map(|(n, v)| format!("{n} {:.3}", v.unwrap_or_default()))
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// The last row as a JSON object of the metrics it has.
    #[must_use]
    pub fn last_json(&self) -> serde_json::Value {
        let mut obj = serde_json::Map::new();
        if let Some(r) = self.rows.last() {
            obj.insert("step".into(), serde_json::json!(r.step));
            for (n, v) in UpdateMetrics::NAMES.iter().zip(r.values) {
                if let Some(v) = v {
                    obj.insert((*n).into(), serde_json::json!(v));
                }
            }
        }
        serde_json::Value::Object(obj)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics(step: u64) -> UpdateMetrics {
        UpdateMetrics {
            critic_loss: Some(step as f32),
            policy_loss: (step % 2 == 1).then_some(1.0),
            ..Default::default()
        }
    }

    #[test]
    fn windows_average_what_was_measured() {
        let mut log = MetricLog::new();
        for t in 0..10 {
            log.add(t, &metrics(t), 5);
        }
        assert_eq!(log.rows().len(), 2);
        // steps 0..5 have critic losses 0..4 (mean 2); policy loss only on odd steps
        assert_eq!(log.rows()[0].step, 5);
        assert_eq!(log.series("critic_loss"), vec![(5.0, 2.0), (10.0, 7.0)]);
        assert_eq!(log.series("policy_loss"), vec![(5.0, 1.0), (10.0, 1.0)]);
        assert!(log.series("alpha").is_empty());
    }

    #[test]
    fn windows_close_where_the_caller_says() {
        let mut log = MetricLog::new();
        log.close_window(3);
        assert!(log.rows().is_empty(), "an empty window logs nothing");
        log.accumulate(&metrics(2));
        log.accumulate(&metrics(4));
        log.close_window(700);
        assert_eq!(log.series("critic_loss"), vec![(700.0, 3.0)]);
    }
}
