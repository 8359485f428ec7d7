//! Replay tables on disk.
//!
//! ```text
//! <table>/meta/info.json          format version, dims, counts, provenance of every recording
//! <table>/data/part-00000.parquet one part per write, zstd, one row per transition
//! ```
//!
//! Every change builds the new version in a temporary directory beside the table and renames
//! it into place, so a writer killed at any point leaves the previous version readable
//! ([`recover`] finishes or undoes an interrupted swap).
//!
//! Writers take an exclusive advisory lock ([`TableLock`], a `flock` on `.<table>.lock`
//! beside the table: the table directory itself is replaced whole by every change, so a lock
//! file inside it would not outlive one) from reading the old version to the swap, so two
//! writers at once take turns and neither's rows are lost. Readers take the lock shared, so
//! they never see a swap half done.

use std::fs::{self, File};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type, UInt32Type, UInt64Type};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch,
    StringArray, UInt32Array, UInt64Array,
};
use arrow_buffer::NullBuffer;
use arrow_schema::{DataType, Field, SchemaRef};
use hdsac_schemas::table::{LIST_ITEM, columns as col};
use hdsac_schemas::{FormatVersion, TABLE_FORMAT_VERSION, replay_table_schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::{ArrowSchemaConverter, ArrowWriter};
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;

use crate::transitions::{ColumnsError, Dims, TransitionColumns};

pub const INFO_FILE: &str = "meta/info.json";
pub const DATA_DIR: &str = "data";
/// Rows per Parquet row group.
pub const ROW_GROUP_ROWS: usize = 65_536;

/// Where one recording's rows came from.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RecordingProvenance {
    pub file_name: String,
    pub size_bytes: u64,
    /// blake3 of the whole file, hex.
    pub blake3: String,
    pub messages: u64,
    pub transitions: u64,
    pub episodes: u64,
    pub successes: u64,
    /// Problems the reader skipped (damaged chunks, rejected messages, gaps).
    pub issues: u64,
}

/// One Parquet file of the table.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PartInfo {
    pub file: String,
    pub rows: u64,
}

/// Totals over the table.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TableCounts {
    pub transitions: u64,
    pub human_transitions: u64,
    pub episodes: u64,
    pub successes: u64,
    pub recordings: u64,
}

/// `meta/info.json`.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TableInfo {
    pub format_version: FormatVersion,
    pub dims: Dims,
    pub counts: TableCounts,
    pub recordings: Vec<RecordingProvenance>,
    pub parts: Vec<PartInfo>,
}

impl TableInfo {
    #[must_use]
    pub fn has_recording(&self, blake3: &str) -> bool {
        self.recordings.iter().any(|r| r.blake3 == blake3)
    }
}

/// One recording to add: its provenance and its rows.
#[derive(Clone, Copy, Debug)]
pub struct NewRecording<'a> {
    pub provenance: &'a RecordingProvenance,
    pub columns: &'a TransitionColumns,
}

/// What [`append_table`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AppendOutcome {
    pub info: TableInfo,
    /// Hashes of the recordings added.
    pub added: Vec<String>,
    /// Hashes already in the table (or repeated in the input), left out.
    pub skipped_duplicates: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: invalid info.json: {source}")]
    Info {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error(
        "{path}: table format {found} is newer than this build reads ({supported}); \
         upgrade hdsac to read it"
    )]
    NewerMajorVersion {
        path: PathBuf,
        found: FormatVersion,
        supported: FormatVersion,
    },
    #[error("{path}: parquet: {source}")]
    Parquet {
        path: PathBuf,
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: arrow: {source}")]
    Arrow {
        path: PathBuf,
        source: arrow_schema::ArrowError,
    },
    #[error("{path}: column {column}: {what}")]
    Column {
        path: PathBuf,
        column: &'static str,
        what: String,
    },
    #[error("table dims {table:?} differ from the new rows' {rows:?}")]
    DimsMismatch { table: Dims, rows: Dims },
    #[error("rows are ragged: {0}")]
    Ragged(#[from] ColumnsError),
    #[error("simulated failure at {0:?}")]
    Injected(FailPoint),
    #[error("{path}: cannot lock the table: {source}")]
    Lock {
        path: PathBuf,
        source: std::io::Error,
    },
    /// [`WriteMode::Create`] found a table already there (another writer made it first).
    #[error("{0} already holds a replay table")]
    Exists(PathBuf),
}

/// How long a writer tries for a busy lock before it says that it waits
/// ([`TableLock::exclusive`]'s `on_wait`).
pub const LOCK_NOTICE_AFTER: std::time::Duration = std::time::Duration::from_millis(300);

/// The lock file of the table at `dir`: `.<name>.lock` beside it.
#[must_use]
pub fn lock_path(dir: &Path) -> PathBuf {
    sibling(dir, "lock")
}

/// An advisory lock on a table (see the module docs), released when dropped. Advisory: it
/// orders hdsac's own writers and readers; other programs that write into the table
/// directory are not stopped by it.
#[derive(Debug)]
pub struct TableLock {
    file: File,
    path: PathBuf,
}

impl TableLock {
    fn open(dir: &Path) -> Result<(File, PathBuf), TableError> {
        let path = lock_path(dir);
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(io_err(parent))?;
        }
        let file = fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io_err(&path))?;
        Ok((file, path))
    }

    /// Takes the table's lock exclusively (for a writer), waiting while another holds it:
    /// `on_wait(lock file)` is called once when the lock is still busy after
    /// [`LOCK_NOTICE_AFTER`], so that the caller can say what it waits for.
    ///
    /// # Errors
    /// [`TableError::Io`] when the lock file cannot be created, [`TableError::Lock`] when
    /// locking fails.
    pub fn exclusive(dir: &Path, on_wait: &mut dyn FnMut(&Path)) -> Result<Self, TableError> {
        let (file, path) = Self::open(dir)?;
        Self::take(file, path, true, on_wait)
    }

    /// Takes the table's lock shared (for a reader), waiting for a writer's commit to end
    /// (`on_wait` as in [`TableLock::exclusive`]). `None` where the lock file cannot be created
    /// (a read-only directory: nobody can write that table either).
    ///
    /// # Errors
    /// [`TableError::Lock`] when locking an open lock file fails.
    pub fn shared(dir: &Path, on_wait: &mut dyn FnMut(&Path)) -> Result<Option<Self>, TableError> {
        let Ok((file, path)) = Self::open(dir) else {
            return Ok(None);
        };
        Self::take(file, path, false, on_wait).map(Some)
    }

    fn take(
        file: File,
        path: PathBuf,
        exclusive: bool,
        on_wait: &mut dyn FnMut(&Path),
    ) -> Result<Self, TableError> {
        let lock_err = |source| TableError::Lock {
            path: path.clone(),
            source,
        };
        let started = std::time::Instant::now();
        loop {
            let tried = if exclusive {
                file.try_lock()
            } else {
                file.try_lock_shared()
            };
            match tried {
                Ok(()) => return Ok(Self { file, path }),
                Err(fs::TryLockError::WouldBlock) if started.elapsed() < LOCK_NOTICE_AFTER => {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
                Err(fs::TryLockError::WouldBlock) => break,
                Err(fs::TryLockError::Error(e)) => return Err(lock_err(e)),
            }
        }
        on_wait(&path);
        let locked = if exclusive {
            file.lock()
        } else {
            file.lock_shared()
        };
        locked.map_err(lock_err)?;
        Ok(Self { file, path })
    }

    /// The lock file.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for TableLock {
    fn drop(&mut self) {
        // Closing the file releases the lock too; unlocking first makes it immediate.
        let _ = self.file.unlock();
    }
}

/// What a write does with a table already at its path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WriteMode {
    /// Add to it (created if absent); recordings it already has are skipped.
    Append,
    /// Refuse it ([`TableError::Exists`]): only a new table is written.
    Create,
    /// Replace it with exactly the given recordings.
    Replace,
}

/// Points where tests make a write fail, to check that the old table survives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailPoint {
    /// The new part and info are written in the temporary directory.
    AfterNewVersionWritten,
    /// The old version has been moved aside, the new one not yet moved in (a kill here).
    AfterOldMovedAside,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TableError + '_ {
    move |source| TableError::Io {
        path: path.to_owned(),
        source,
    }
}

fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    let name = dir
        .file_name()
        .map_or_else(|| "table".into(), |n| n.to_string_lossy().into_owned());
    dir.with_file_name(format!(".{name}.{suffix}"))
}

/// Finishes or undoes a swap interrupted by a crash: after it, `dir` is the last complete
/// version (or absent if there never was one). Takes the table's lock while it works (a
/// writer in the middle of a swap is waited for, not undone).
///
/// # Errors
/// [`TableError::Io`] when a rename or removal fails.
pub fn recover(dir: &Path) -> Result<(), TableError> {
    if !sibling(dir, "old").exists() {
        return Ok(());
    }
    let _lock = TableLock::exclusive(dir, &mut |_| {})?;
    recover_locked(dir)
}

/// [`recover`] for a caller that holds the exclusive lock.
fn recover_locked(dir: &Path) -> Result<(), TableError> {
    let backup = sibling(dir, "old");
    if backup.exists() {
        if dir.exists() {
            fs::remove_dir_all(&backup).map_err(io_err(&backup))?;
        } else {
            fs::rename(&backup, dir).map_err(io_err(dir))?;
        }
    }
    Ok(())
}

/// The shared lock of a reader of `dir`, after finishing a swap a crash interrupted; `None`
/// when there is nothing to read (or the lock file cannot be made: read-only).
fn read_lock(dir: &Path, on_wait: &mut dyn FnMut(&Path)) -> Result<Option<TableLock>, TableError> {
    recover(dir)?;
    if !dir.exists() {
        return Ok(None);
    }
    TableLock::shared(dir, on_wait)
}

/// Reads `meta/info.json`, refusing a newer major format version before looking at the rest.
///
/// # Errors
/// [`TableError::NewerMajorVersion`], [`TableError::Info`], [`TableError::Io`].
pub fn read_info(dir: &Path) -> Result<TableInfo, TableError> {
    read_info_waiting(dir, &mut |_| {})
}

/// [`read_info`] that calls `on_wait(lock file)` when a writer holds the table for longer
/// than [`LOCK_NOTICE_AFTER`] (then waits for its commit to end).
///
/// # Errors
/// As [`read_info`].
pub fn read_info_waiting(
    dir: &Path,
    on_wait: &mut dyn FnMut(&Path),
) -> Result<TableInfo, TableError> {
    let _lock = read_lock(dir, on_wait)?;
    read_info_unlocked(dir)
}

fn read_info_unlocked(dir: &Path) -> Result<TableInfo, TableError> {
    let path = dir.join(INFO_FILE);
    let text = fs::read_to_string(&path).map_err(io_err(&path))?;
    #[derive(serde::Deserialize)]
    struct VersionOnly {
        format_version: FormatVersion,
    }
    let v: VersionOnly = serde_json::from_str(&text).map_err(|source| TableError::Info {
        path: path.clone(),
        source,
    })?;
    if v.format_version.major > TABLE_FORMAT_VERSION.major {
        return Err(TableError::NewerMajorVersion {
            path,
            found: v.format_version,
            supported: TABLE_FORMAT_VERSION,
        });
    }
    serde_json::from_str(&text).map_err(|source| TableError::Info { path, source })
}

/// Reads a whole table.
///
/// # Errors
/// See [`TableError`]; a part whose schema differs from the contract is refused.
pub fn read_table(dir: &Path) -> Result<(TableInfo, TransitionColumns), TableError> {
    let _lock = read_lock(dir, &mut |_| {})?;
    let info = read_info_unlocked(dir)?;
    let mut out = TransitionColumns::new(info.dims);
    for part in &info.parts {
        let path = dir.join(DATA_DIR).join(&part.file);
        read_part(&path, info.dims, &mut out)?;
    }
    out.validate()?;
    Ok((info, out))
}

/// Creates a table at `dir` holding exactly `recordings` (replacing any table there).
///
/// # Errors
/// See [`TableError`].
pub fn write_table(
    dir: &Path,
    dims: Dims,
    recordings: &[NewRecording<'_>],
) -> Result<AppendOutcome, TableError> {
    write_table_with(dir, dims, recordings, WriteMode::Replace, &mut |_| {})
}

/// Writes `recordings` to the table at `dir` as `mode` says, under the table's exclusive lock
/// (waiting for another writer; `on_wait` as in [`TableLock::exclusive`]). The old version is
/// read under the lock, so recordings another writer committed meanwhile are kept.
///
/// # Errors
/// See [`TableError`]; [`TableError::Exists`] for [`WriteMode::Create`] over a table.
pub fn write_table_with(
    dir: &Path,
    dims: Dims,
    recordings: &[NewRecording<'_>],
    mode: WriteMode,
    on_wait: &mut dyn FnMut(&Path),
) -> Result<AppendOutcome, TableError> {
    let _lock = TableLock::exclusive(dir, on_wait)?;
    write_locked(dir, dims, recordings, mode, None)
}

fn write_locked(
    dir: &Path,
    dims: Dims,
    recordings: &[NewRecording<'_>],
    mode: WriteMode,
    fail: Option<FailPoint>,
) -> Result<AppendOutcome, TableError> {
    recover_locked(dir)?;
    let exists = dir.join(INFO_FILE).exists();
    let old = match mode {
        WriteMode::Create if exists => return Err(TableError::Exists(dir.to_owned())),
        WriteMode::Append if exists => Some(read_info_unlocked(dir)?),
        _ => None,
    };
    commit(dir, dims, old, recordings, fail)
}

/// Adds `recordings` to the table at `dir` (created if absent). Recordings whose hash the
/// table already has are skipped, so re-ingesting a file adds nothing.
///
/// # Errors
/// See [`TableError`].
pub fn append_table(
    dir: &Path,
    dims: Dims,
    recordings: &[NewRecording<'_>],
) -> Result<AppendOutcome, TableError> {
    append_table_failing_at(dir, dims, recordings, None)
}

/// [`append_table`] that fails on purpose at `fail`; for crash-safety tests.
///
/// # Errors
/// [`TableError::Injected`] at the fail point, else as [`append_table`].
#[doc(hidden)]
pub fn append_table_failing_at(
    dir: &Path,
    dims: Dims,
    recordings: &[NewRecording<'_>],
    fail: Option<FailPoint>,
) -> Result<AppendOutcome, TableError> {
    let _lock = TableLock::exclusive(dir, &mut |_| {})?;
    write_locked(dir, dims, recordings, WriteMode::Append, fail)
}

fn commit(
    dir: &Path,
    dims: Dims,
    old: Option<TableInfo>,
    recordings: &[NewRecording<'_>],
    fail: Option<FailPoint>,
) -> Result<AppendOutcome, TableError> {
    let mut info = old.clone().unwrap_or(TableInfo {
        format_version: TABLE_FORMAT_VERSION,
        dims,
        counts: TableCounts::default(),
        recordings: Vec::new(),
        parts: Vec::new(),
    });
    if info.dims != dims {
        return Err(TableError::DimsMismatch {
            table: info.dims,
            rows: dims,
        });
    }
    let mut added = Vec::new();
    let mut skipped = Vec::new();
    let mut rows = TransitionColumns::new(dims);
    for r in recordings {
        let hash = &r.provenance.blake3;
        if info.has_recording(hash) {
            skipped.push(hash.clone());
            continue;
        }
        r.columns.validate()?;
        rows.extend_from(r.columns)
            .map_err(|_| TableError::DimsMismatch {
                table: dims,
                rows: r.columns.dims(),
            })?;
        info.recordings.push(r.provenance.clone());
        info.counts.transitions += r.columns.len() as u64;
        info.counts.human_transitions += r.columns.human_rows() as u64;
        info.counts.episodes += r.provenance.episodes;
        info.counts.successes += r.provenance.successes;
        info.counts.recordings += 1;
        added.push(hash.clone());
    }
    if added.is_empty() && old.is_some() {
        return Ok(AppendOutcome {
            info,
            added,
            skipped_duplicates: skipped,
        });
    }

    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(parent) = parent {
        fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    let tmp = sibling(dir, &format!("tmp-{}", std::process::id()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    let result = build_version(dir, &tmp, &mut info, &rows, old.is_some(), fail)
        .and_then(|()| swap(dir, &tmp, fail));
    if result.is_err() && fail != Some(FailPoint::AfterOldMovedAside) {
        // Best effort: the error being returned matters more than a leftover temp dir.
        let _ = fs::remove_dir_all(&tmp);
    }
    result?;
    Ok(AppendOutcome {
        info,
        added,
        skipped_duplicates: skipped,
    })
}

fn build_version(
    dir: &Path,
    tmp: &Path,
    info: &mut TableInfo,
    rows: &TransitionColumns,
    has_old: bool,
    fail: Option<FailPoint>,
) -> Result<(), TableError> {
    let data = tmp.join(DATA_DIR);
    fs::create_dir_all(&data).map_err(io_err(&data))?;
    let meta = tmp.join("meta");
    fs::create_dir_all(&meta).map_err(io_err(&meta))?;
    if has_old {
        // Unchanged parts are shared by hard link: no copy, and the old version keeps its own
        // directory entry until the swap.
        for part in &info.parts {
            let from = dir.join(DATA_DIR).join(&part.file);
            let to = data.join(&part.file);
            if fs::hard_link(&from, &to).is_err() {
                fs::copy(&from, &to).map_err(io_err(&from))?;
            }
        }
    }
    if !rows.is_empty() {
        let file = format!("part-{:05}.parquet", info.parts.len());
        let path = data.join(&file);
        write_part(&path, rows)?;
        info.parts.push(PartInfo {
            file,
            rows: rows.len() as u64,
        });
    }
    let info_path = tmp.join(INFO_FILE);
    let json = serde_json::to_vec_pretty(info).map_err(|source| TableError::Info {
        path: info_path.clone(),
        source,
    })?;
    let mut f = File::create(&info_path).map_err(io_err(&info_path))?;
    f.write_all(&json).map_err(io_err(&info_path))?;
    f.sync_all().map_err(io_err(&info_path))?;
    if fail == Some(FailPoint::AfterNewVersionWritten) {
        return Err(TableError::Injected(FailPoint::AfterNewVersionWritten));
    }
    Ok(())
}

fn swap(dir: &Path, tmp: &Path, fail: Option<FailPoint>) -> Result<(), TableError> {
    let backup = sibling(dir, "old");
    if dir.exists() {
        fs::rename(dir, &backup).map_err(io_err(dir))?;
    }
    if fail == Some(FailPoint::AfterOldMovedAside) {
        return Err(TableError::Injected(FailPoint::AfterOldMovedAside));
    }
    if let Err(e) = fs::rename(tmp, dir) {
        let _ = fs::rename(&backup, dir);
        return Err(io_err(dir)(e));
    }
    if backup.exists() {
        fs::remove_dir_all(&backup).map_err(io_err(&backup))?;
    }
    Ok(())
}

fn writer_properties(schema: &arrow_schema::Schema) -> Result<WriterProperties, TableError> {
    let mut props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS));
    // Per-column settings need the full leaf path (obs.list.item or whatever the converter
    // names it): take it from the Parquet schema itself rather than spelling it out.
    let descr = ArrowSchemaConverter::new()
        .convert(schema)
        .map_err(|source| TableError::Parquet {
            path: PathBuf::new(),
            source,
        })?;
    for column in descr.columns() {
        let path = column.path().clone();
        let top = path.parts().first().map(String::as_str).unwrap_or_default();
        if col::FLOAT_LISTS.contains(&top) || top == col::REWARD || top == col::COST {
            props = props
                .set_column_encoding(
                    ColumnPath::new(path.parts().to_vec()),
                    Encoding::BYTE_STREAM_SPLIT,
                )
                .set_column_dictionary_enabled(path, false);
        }
    }
    Ok(props.build())
}

fn f32_list(
    values: &[f32],
    size: usize,
    nulls: Option<NullBuffer>,
) -> Result<ArrayRef, arrow_schema::ArrowError> {
    let field = Arc::new(Field::new(LIST_ITEM, DataType::Float32, false));
    let size = i32::try_from(size)
        .map_err(|_| arrow_schema::ArrowError::InvalidArgumentError("list size".into()))?;
    Ok(Arc::new(FixedSizeListArray::try_new(
        field,
        size,
        Arc::new(Float32Array::from(values.to_vec())),
        nulls,
    )?))
}

fn batch(
    schema: &SchemaRef,
    c: &TransitionColumns,
    a: usize,
    b: usize,
) -> Result<RecordBatch, arrow_schema::ArrowError> {
    let (o, k) = (c.obs_dim, c.action_dim);
    let arrays: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(c.episode_id[a..b].to_vec())),
        Arc::new(UInt32Array::from(c.step[a..b].to_vec())),
        Arc::new(Int64Array::from(c.stamp_ns[a..b].to_vec())),
        Arc::new(StringArray::from_iter_values(&c.vehicle_id[a..b])),
        Arc::new(StringArray::from_iter_values(&c.source[a..b])),
        f32_list(&c.obs[a * o..b * o], o, None)?,
        f32_list(&c.next_obs[a * o..b * o], o, None)?,
        f32_list(&c.action_novice[a * k..b * k], k, None)?,
        f32_list(
            &c.action_human[a * k..b * k],
            k,
            Some(NullBuffer::from(c.has_human[a..b].to_vec())),
        )?,
        f32_list(&c.action_behavior[a * k..b * k], k, None)?,
        Arc::new(BooleanArray::from(c.takeover[a..b].to_vec())),
        Arc::new(BooleanArray::from(c.takeover_start[a..b].to_vec())),
        Arc::new(Float32Array::from(c.reward[a..b].to_vec())),
        Arc::new(Float32Array::from(c.cost[a..b].to_vec())),
        Arc::new(BooleanArray::from(c.terminated[a..b].to_vec())),
        Arc::new(BooleanArray::from(c.truncated[a..b].to_vec())),
        Arc::new(UInt64Array::from(c.policy_version[a..b].to_vec())),
    ];
    RecordBatch::try_new(schema.clone(), arrays)
}

/// Writes `rows` as one Parquet file.
///
/// # Errors
/// [`TableError::Parquet`], [`TableError::Arrow`], [`TableError::Io`].
pub fn write_part(path: &Path, rows: &TransitionColumns) -> Result<(), TableError> {
    rows.validate()?;
    let schema = Arc::new(replay_table_schema(rows.obs_dim, rows.action_dim));
    let props = writer_properties(&schema)?;
    let pq = |source| TableError::Parquet {
        path: path.to_owned(),
        source,
    };
    let file = File::create(path).map_err(io_err(path))?;
    let mut w = ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(pq)?;
    let n = rows.len();
    let mut a = 0;
    while a < n {
        let b = (a + ROW_GROUP_ROWS).min(n);
        let rb = batch(&schema, rows, a, b).map_err(|source| TableError::Arrow {
            path: path.to_owned(),
            source,
        })?;
        w.write(&rb).map_err(pq)?;
        a = b;
    }
    let file = w.into_inner().map_err(pq)?;
    file.sync_all().map_err(io_err(path))?;
    Ok(())
}

fn read_part(path: &Path, dims: Dims, out: &mut TransitionColumns) -> Result<(), TableError> {
    let pq = |source| TableError::Parquet {
        path: path.to_owned(),
        source,
    };
    let file = File::open(path).map_err(io_err(path))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(pq)?
        .with_batch_size(ROW_GROUP_ROWS)
        .build()
        .map_err(pq)?;
    let expected = replay_table_schema(dims.obs, dims.action);
    for rb in reader {
        let rb = rb.map_err(|source| TableError::Arrow {
            path: path.to_owned(),
            source,
        })?;
        for (want, got) in expected.fields().iter().zip(rb.schema().fields().iter()) {
            if want.name() != got.name() || want.data_type() != got.data_type() {
                return Err(TableError::Column {
                    path: path.to_owned(),
                    column: col::EPISODE_ID,
                    what: format!(
                        "schema mismatch: expected {} {:?}, found {} {:?}",
                        want.name(),
                        want.data_type(),
                        got.name(),
                        got.data_type()
                    ),
                });
            }
        }
        if rb.num_columns() != expected.fields().len() {
            return Err(TableError::Column {
                path: path.to_owned(),
                column: col::EPISODE_ID,
                what: format!(
                    "{} columns, expected {}",
                    rb.num_columns(),
                    expected.fields().len()
                ),
            });
        }
        append_batch(path, &rb, dims, out)?;
    }
    Ok(())
}

fn append_batch(
    path: &Path,
    rb: &RecordBatch,
    dims: Dims,
    out: &mut TransitionColumns,
) -> Result<(), TableError> {
    let bad = |column: &'static str, what: &str| TableError::Column {
        path: path.to_owned(),
        column,
        what: what.to_owned(),
    };
    let get = |name: &'static str| rb.column_by_name(name).ok_or_else(|| bad(name, "missing"));
    macro_rules! prim {
        ($name:expr, $t:ty) => {
            get($name)?
                .as_primitive_opt::<$t>()
                .ok_or_else(|| bad($name, "wrong type"))?
                .values()
        };
    }
    macro_rules! boolean {
        ($name:expr) => {
            get($name)?
                .as_boolean_opt()
                .ok_or_else(|| bad($name, "wrong type"))?
                .values()
                .iter()
        };
    }
    let strings = |name: &'static str| -> Result<Vec<String>, TableError> {
        Ok(get(name)?
            .as_string_opt::<i32>()
            .ok_or_else(|| bad(name, "wrong type"))?
            .iter()
            .map(|s| s.unwrap_or_default().to_owned())
            .collect())
    };
    let list = |name: &'static str, size: usize| -> Result<(Vec<f32>, Vec<bool>), TableError> {
        let a = get(name)?
            .as_fixed_size_list_opt()
            .ok_or_else(|| bad(name, "wrong type"))?;
        let values = a
            .values()
            .as_primitive_opt::<Float32Type>()
            .ok_or_else(|| bad(name, "wrong item type"))?
            .values();
        if values.len() != a.len() * size {
            return Err(bad(name, "values length"));
        }
        let valid: Vec<bool> = (0..a.len()).map(|i| a.is_valid(i)).collect();
        let mut v = values.to_vec();
        for (i, ok) in valid.iter().enumerate() {
            if !ok {
                v[i * size..(i + 1) * size].fill(0.0);
            }
        }
        Ok((v, valid))
    };
    out.episode_id
        .extend_from_slice(prim!(col::EPISODE_ID, UInt64Type));
    out.step.extend_from_slice(prim!(col::STEP, UInt32Type));
    out.stamp_ns
        .extend_from_slice(prim!(col::STAMP_NS, Int64Type));
    out.vehicle_id.extend(strings(col::VEHICLE_ID)?);
    out.source.extend(strings(col::SOURCE)?);
    out.obs.extend(list(col::OBS, dims.obs)?.0);
    out.next_obs.extend(list(col::NEXT_OBS, dims.obs)?.0);
    out.action_novice
        .extend(list(col::ACTION_NOVICE, dims.action)?.0);
    let (human, has_human) = list(col::ACTION_HUMAN, dims.action)?;
    out.action_human.extend(human);
    out.has_human.extend(has_human);
    out.action_behavior
        .extend(list(col::ACTION_BEHAVIOR, dims.action)?.0);
    out.takeover.extend(boolean!(col::TAKEOVER));
    out.takeover_start.extend(boolean!(col::TAKEOVER_START));
    out.reward
        .extend_from_slice(prim!(col::REWARD, Float32Type));
    out.cost.extend_from_slice(prim!(col::COST, Float32Type));
    out.terminated.extend(boolean!(col::TERMINATED));
    out.truncated.extend(boolean!(col::TRUNCATED));
    out.policy_version
        .extend_from_slice(prim!(col::POLICY_VERSION, UInt64Type));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transitions::TransitionRow;

    fn rows(n: usize, seed: u64) -> TransitionColumns {
        let dims = Dims { obs: 5, action: 2 };
        let mut c = TransitionColumns::new(dims);
        for i in 0..n {
            let x = (seed * 1000 + i as u64) as f32;
            let obs = [x, x + 0.5, -x, 1e-3 * x, 7.0];
            let next = [x + 1.0, x + 1.5, -x - 1.0, 1e-3 * (x + 1.0), 7.0];
            let human = [0.25, -0.75];
            c.push(&TransitionRow {
                episode_id: seed,
                step: i as u32,
                stamp_ns: 1_000 * i as i64,
                vehicle_id: "ego",
                source: "r.mcap",
                obs: &obs,
                next_obs: &next,
                action_novice: &[0.1, 0.2],
                action_human: (i % 3 == 0).then_some(&human[..]),
                action_behavior: &[0.3, 0.4],
                takeover: i % 3 == 0,
                takeover_start: i % 6 == 0,
                reward: x * 0.01,
                cost: f32::from(u8::from(i % 5 == 0)),
                terminated: i + 1 == n,
                truncated: false,
                policy_version: seed,
            });
        }
        c
    }

    /// One recording to write: `provenance`'s `columns`.
    fn one<'a>(
        provenance: &'a RecordingProvenance,
        columns: &'a TransitionColumns,
    ) -> [NewRecording<'a>; 1] {
        [NewRecording {
            provenance,
            columns,
        }]
    }

    fn prov(hash: &str, c: &TransitionColumns) -> RecordingProvenance {
        RecordingProvenance {
            file_name: format!("{hash}.mcap"),
            size_bytes: 10,
            blake3: hash.into(),
            messages: 3 * c.len() as u64,
            transitions: c.len() as u64,
            episodes: 1,
            successes: 1,
            issues: 0,
        }
    }

    #[test]
    fn write_then_read_round_trips_exactly() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("table");
        let c = rows(70_000, 1);
        let p = prov("aa", &c);
        let out = write_table(&dir, c.dims(), &one(&p, &c)).expect("write");
        assert_eq!(out.info.counts.transitions, 70_000);
        let (info, back) = read_table(&dir).expect("read");
        assert_eq!(info, out.info);
        assert_eq!(back, c);
        assert_eq!(info.counts.human_transitions, c.human_rows() as u64);
    }

    #[test]
    fn float_columns_use_byte_stream_split_without_dictionary() {
        use parquet::file::reader::{FileReader, SerializedFileReader};
        let tmp = tempfile::tempdir().expect("tempdir");
        let path = tmp.path().join("p.parquet");
        write_part(&path, &rows(100, 2)).expect("write");
        let r = SerializedFileReader::new(File::open(&path).expect("open")).expect("reader");
        let rg = r.metadata().row_group(0);
        let mut checked = 0;
        for c in rg.columns() {
            let top = c.column_path().parts()[0].clone();
            if col::FLOAT_LISTS.contains(&top.as_str()) {
                let encodings: Vec<_> = c.encodings().collect();
                assert!(
                    encodings.contains(&Encoding::BYTE_STREAM_SPLIT),
                    "{top}: {encodings:?}"
                );
                assert!(
                    c.dictionary_page_offset().is_none(),
                    "{top} has a dictionary"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 5);
    }

    #[test]
    fn append_skips_recordings_already_present() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("t");
        let (a, b) = (rows(10, 1), rows(20, 2));
        let (pa, pb) = (prov("aa", &a), prov("bb", &b));
        let ra = NewRecording {
            provenance: &pa,
            columns: &a,
        };
        let rb = NewRecording {
            provenance: &pb,
            columns: &b,
        };
        append_table(&dir, a.dims(), &[ra]).expect("first");
        let again = append_table(&dir, a.dims(), &[ra, rb]).expect("second");
        assert_eq!(again.added, vec!["bb".to_owned()]);
        assert_eq!(again.skipped_duplicates, vec!["aa".to_owned()]);
        let third = append_table(&dir, a.dims(), &[ra, rb]).expect("third");
        assert!(third.added.is_empty());
        let (info, back) = read_table(&dir).expect("read");
        assert_eq!(info.counts.transitions, 30);
        assert_eq!(info.parts.len(), 2);
        let mut expected = a.clone();
        expected.extend_from(&b).expect("same dims");
        assert_eq!(back, expected);
    }

    #[test]
    fn a_failed_append_leaves_the_old_table() {
        for fail in [
            FailPoint::AfterNewVersionWritten,
            FailPoint::AfterOldMovedAside,
        ] {
            let tmp = tempfile::tempdir().expect("tempdir");
            let dir = tmp.path().join("t");
            let (a, b) = (rows(10, 1), rows(20, 2));
            let (pa, pb) = (prov("aa", &a), prov("bb", &b));
            append_table(&dir, a.dims(), &one(&pa, &a)).expect("first");
            let err = append_table_failing_at(&dir, a.dims(), &one(&pb, &b), Some(fail));
            assert!(matches!(err, Err(TableError::Injected(f)) if f == fail));
            let (info, back) = read_table(&dir).expect("old table readable");
            assert_eq!(back, a, "{fail:?}");
            assert_eq!(info.recordings.len(), 1);
            // The interrupted append can simply be run again.
            append_table(&dir, a.dims(), &one(&pb, &b)).expect("retry");
            assert_eq!(read_table(&dir).expect("read").1.len(), 30);
        }
    }

    #[test]
    fn concurrent_appends_all_end_up_in_the_table() {
        // Eight writers at once into one new path, as eight `hdsac ingest --append` would.
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("t");
        let recordings: Vec<(RecordingProvenance, TransitionColumns)> = (0..8)
            .map(|i| {
                let c = rows(50 + i, i as u64);
                (prov(&format!("h{i}"), &c), c)
            })
            .collect();
        std::thread::scope(|s| {
            for (p, c) in &recordings {
                let dir = &dir;
                s.spawn(move || append_table(dir, c.dims(), &one(p, c)).expect("append"));
            }
        });
        let (info, back) = read_table(&dir).expect("read");
        assert_eq!(info.counts.recordings, 8);
        assert_eq!(back.len(), (0..8).map(|i| 50 + i).sum::<usize>());
        for (p, _) in &recordings {
            assert!(info.has_recording(&p.blake3), "{} lost", p.blake3);
        }
    }

    #[test]
    fn a_second_writer_waits_for_the_lock_says_so_and_keeps_the_first_writers_rows() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("t");
        let (a, b) = (rows(10, 1), rows(20, 2));
        let (pa, pb) = (prov("aa", &a), prov("bb", &b));
        let held = TableLock::exclusive(&dir, &mut |_| {}).expect("lock");
        assert_eq!(held.path(), tmp.path().join(".t.lock"));
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::scope(|s| {
            let writer = s.spawn(|| {
                write_table_with(
                    &dir,
                    b.dims(),
                    &one(&pb, &b),
                    WriteMode::Append,
                    &mut |lock: &Path| {
                        let _ = tx.send(lock.to_owned());
                    },
                )
            });
            // It says it waits (after LOCK_NOTICE_AFTER), and waits.
            let said = rx
                .recv_timeout(std::time::Duration::from_secs(10))
                .expect("the writer says that it waits");
            assert_eq!(said, lock_path(&dir));
            std::thread::sleep(std::time::Duration::from_millis(100));
            assert!(!writer.is_finished());
            // The holder commits first (as another ingest would), then lets go.
            write_locked(&dir, a.dims(), &one(&pa, &a), WriteMode::Append, None)
                .expect("first writer");
            drop(held);
            let outcome = writer.join().expect("thread").expect("second writer");
            assert_eq!(outcome.info.counts.recordings, 2);
        });
        let (info, back) = read_table(&dir).expect("read");
        assert_eq!(info.counts.recordings, 2);
        assert_eq!(back.len(), 30);
        // Create refuses the table that now exists, under the lock.
        let err = write_table_with(
            &dir,
            a.dims(),
            &one(&prov("cc", &a), &a),
            WriteMode::Create,
            &mut |_| {},
        );
        assert!(matches!(err, Err(TableError::Exists(_))), "{err:?}");
    }

    #[test]
    fn a_reader_waits_for_a_writer_instead_of_undoing_its_swap() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("t");
        let a = rows(10, 1);
        let pa = prov("aa", &a);
        append_table(&dir, a.dims(), &one(&pa, &a)).expect("write");
        // A writer between its two renames (the old version aside, the new not yet in).
        let held = TableLock::exclusive(&dir, &mut |_| {}).expect("lock");
        let backup = sibling(&dir, "old");
        fs::rename(&dir, &backup).expect("aside");
        std::thread::scope(|s| {
            let reader = s.spawn(|| read_table(&dir));
            std::thread::sleep(std::time::Duration::from_millis(200));
            assert!(!reader.is_finished(), "the reader must wait for the writer");
            // The writer finishes its swap (here: puts the same version back) and lets go.
            fs::rename(&backup, &dir).expect("back");
            drop(held);
            let (_, back) = reader.join().expect("thread").expect("read");
            assert_eq!(back, a);
        });
    }

    #[test]
    fn newer_major_version_is_refused_clearly() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("t");
        let a = rows(3, 1);
        let pa = prov("aa", &a);
        write_table(&dir, a.dims(), &one(&pa, &a)).expect("write");
        let path = dir.join(INFO_FILE);
        let text = fs::read_to_string(&path).expect("info");
        let newer = text.replace(&format!("\"{TABLE_FORMAT_VERSION}\""), "\"2.0\"");
        assert_ne!(newer, text);
        fs::write(&path, newer.replace("\"dims\"", "\"renamed_in_v2\"")).expect("write");
        let err = read_table(&dir).expect_err("refused");
        assert!(matches!(err, TableError::NewerMajorVersion { found, .. } if found.major == 2));
        assert!(
            err.to_string().contains("newer than this build reads"),
            "{err}"
        );
        // A newer minor of our major is read.
        fs::write(
            &path,
            text.replace(&format!("\"{TABLE_FORMAT_VERSION}\""), "\"1.9\""),
        )
        .expect("write");
        assert_eq!(read_table(&dir).expect("minor ok").1, a);
    }

    #[test]
    fn dims_mismatch_is_refused() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("t");
        let a = rows(3, 1);
        let pa = prov("aa", &a);
        append_table(&dir, a.dims(), &one(&pa, &a)).expect("write");
        let other = Dims { obs: 4, action: 2 };
        let c = TransitionColumns::new(other);
        let pc = prov("cc", &c);
        let err = append_table(&dir, other, &one(&pc, &c));
        assert!(matches!(err, Err(TableError::DimsMismatch { .. })));
    }
}
