//! Metric log files: [`MetricLog`] as CSV (re-read on resume) and Parquet (for pyarrow/DuckDB
//! users).

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use arrow_array::{ArrayRef, Float32Array, RecordBatch, UInt64Array};
use hdsac_train::UpdateMetrics;
pub use hdsac_train::metric_log::{MetricLog, MetricRow};

const N: usize = UpdateMetrics::NAMES.len();

/// Reading and writing metric logs.
pub trait MetricLogIo: Sized {
    /// Writes `step,<metric names>` CSV; empty cells where a metric is absent.
    ///
    /// # Errors
    /// IO failures.
    fn write_csv(&self, path: &Path) -> Result<()>;
    /// Reads a CSV written by [`MetricLogIo::write_csv`]; a missing file is an empty log.
    ///
    /// # Errors
    /// A header or cell that does not parse.
    fn read_csv(path: &Path) -> Result<Self>;
    /// Writes the log as a Parquet file (nullable f32 columns beside a u64 `step`).
    ///
    /// # Errors
    /// Arrow/Parquet or IO failures.
    fn write_parquet(&self, path: &Path) -> Result<()>;
}

impl MetricLogIo for MetricLog {
    fn write_csv(&self, path: &Path) -> Result<()> {
        let mut text = String::from("step");
        for n in UpdateMetrics::NAMES {
            text.push(',');
            text.push_str(n);
        }
        text.push('\n');
        for r in self.rows() {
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

    fn read_csv(path: &Path) -> Result<MetricLog> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(MetricLog::new()),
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
        let mut rows = Vec::new();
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
            rows.push(MetricRow { step, values });
        }
        Ok(MetricLog::from_rows(rows))
    }

    fn write_parquet(&self, path: &Path) -> Result<()> {
        let mut columns: Vec<(&str, ArrayRef)> = vec![(
            "step",
            Arc::new(UInt64Array::from_iter_values(
                self.rows().iter().map(|r| r.step),
            )),
        )];
        for (k, n) in UpdateMetrics::NAMES.iter().enumerate() {
            let col: Float32Array = self.rows().iter().map(|r| r.values[k]).collect();
            columns.push((n, Arc::new(col)));
        }
        write_parquet_atomic(path, &RecordBatch::try_from_iter(columns)?)
    }
}

/// Writes `batch` as a Parquet file at `path`: beside it first, then renamed over it, so a
/// reader never sees half a file.
///
/// # Errors
/// Parquet or IO failures.
pub fn write_parquet_atomic(path: &Path, batch: &RecordBatch) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let file =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let mut writer = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None)?;
    writer.write(batch)?;
    writer.close()?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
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
