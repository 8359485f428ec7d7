//! Training metric logs: window means of [`UpdateMetrics`] every `log_every` steps, kept in
//! memory and written as CSV (re-read on resume) and Parquet (for pyarrow/DuckDB users).

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use arrow_array::{ArrayRef, Float32Array, RecordBatch, UInt64Array};
use hdsac_train::UpdateMetrics;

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

    /// Adds the metrics of algorithm step `step` (0-based); closes a window after every
    /// `every` steps.
    pub fn add(&mut self, step: u64, m: &UpdateMetrics, every: u64) {
        for (k, v) in m.values().iter().enumerate() {
            if let Some(v) = v.filter(|v| v.is_finite()) {
                self.sums[k] += f64::from(v);
                self.counts[k] += 1;
            }
        }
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

    /// Writes `step,<metric names>` CSV; empty cells where a metric is absent.
    ///
    /// # Errors
    /// IO failures.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut text = String::from("step");
        for n in UpdateMetrics::NAMES {
            text.push(',');
            text.push_str(n);
        }
        text.push('\n');
        for r in &self.rows {
            text.push_str(&r.step.to_string());
            for v in r.values {
                text.push(',');
                if let Some(v) = v {
                    text.push_str(&v.to_string());
                }
            }
            text.push('\n');
        }
        hdsac_train::checkpoint::write_atomic(path, text.as_bytes())?;
        Ok(())
    }

    /// Reads a CSV written by [`MetricLog::write_csv`]; a missing file is an empty log.
    ///
    /// # Errors
    /// A header or cell that does not parse.
    pub fn read_csv(path: &Path) -> Result<Self> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::new()),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        if header.first() != Some(&"step") || header[1..] != UpdateMetrics::NAMES {
            bail!(
                "{} does not have the metric columns of this version",
                path.display()
            );
        }
        let mut log = Self::new();
        for (i, line) in lines.enumerate() {
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != N + 1 {
                bail!(
                    "{} line {}: {} cells, expected {}",
                    path.display(),
                    i + 2,
                    cells.len(),
                    N + 1
                );
            }
            let step = cells[0]
                .parse()
                .with_context(|| format!("{} line {}: step", path.display(), i + 2))?;
            let mut values = [None; N];
            for k in 0..N {
                let c = cells[k + 1];
                if !c.is_empty() {
                    values[k] = Some(c.parse().with_context(|| {
                        format!(
                            "{} line {}: {}",
                            path.display(),
                            i + 2,
                            UpdateMetrics::NAMES[k]
                        )
                    })?);
                }
            }
            log.rows.push(MetricRow { step, values });
        }
        Ok(log)
    }

    /// Writes the log as a Parquet file (nullable f32 columns beside a u64 `step`).
    ///
    /// # Errors
    /// Arrow/Parquet or IO failures.
    pub fn write_parquet(&self, path: &Path) -> Result<()> {
        let mut columns: Vec<(&str, ArrayRef)> = vec![(
            "step",
            Arc::new(UInt64Array::from_iter_values(
                self.rows.iter().map(|r| r.step),
            )),
        )];
        for (k, n) in UpdateMetrics::NAMES.iter().enumerate() {
            let col: Float32Array = self.rows.iter().map(|r| r.values[k]).collect();
            columns.push((n, Arc::new(col)));
        }
        let batch = RecordBatch::try_from_iter(columns)?;
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = std::path::PathBuf::from(tmp);
        let file =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut writer = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None)?;
        writer.write(&batch)?;
        writer.close()?;
        std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
        Ok(())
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
    fn csv_round_trips_and_resume_truncates() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = MetricLog::new();
        for t in 0..30 {
            log.add(t, &metrics(t), 10);
        }
        let p = dir.path().join("m.csv");
        log.write_csv(&p).unwrap();
        let back = MetricLog::read_csv(&p).unwrap();
        assert_eq!(back.rows(), log.rows());
        assert_eq!(back.truncated_to(20).rows().len(), 2);
        assert!(
            MetricLog::read_csv(&dir.path().join("missing.csv"))
                .unwrap()
                .rows()
                .is_empty()
        );
        std::fs::write(&p, "step,nope\n1,2\n").unwrap();
        assert!(MetricLog::read_csv(&p).is_err());
    }

    #[test]
    fn parquet_has_one_column_per_metric() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = MetricLog::new();
        for t in 0..20 {
            log.add(t, &metrics(t), 10);
        }
        let p = dir.path().join("m.parquet");
        log.write_parquet(&p).unwrap();
        let file = std::fs::File::open(&p).unwrap();
        let reader =
            parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
        assert_eq!(reader.schema().fields().len(), N + 1);
        let rows: usize = reader.build().unwrap().map(|b| b.unwrap().num_rows()).sum();
        assert_eq!(rows, 2);
    }
}
