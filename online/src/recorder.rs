//! The recorder node: every message under `hdsac/v1/**` to MCAP with the ingest
//! [`Recorder`], one channel per key, the protobuf schema of each key's message.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::thread::JoinHandle;

use hdsac_ingest::{Recorder, RecorderOptions};
use hdsac_schemas::keys::KEY_PREFIX;
use hdsac_schemas::{FOXGLOVE_DESCRIPTOR_SET, HDSAC_V1_DESCRIPTOR_SET, Topic};

use crate::actor::POLL;
use crate::error::OnlineError;
use crate::learner::QUIET;
use crate::net::{Received, now_ns, subscribe};

#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecorderReport {
    pub path: PathBuf,
    pub messages: u64,
    /// Messages on keys that are not hdsac topics (not recorded).
    pub foreign: u64,
}

fn record(
    mut rec: Recorder<BufWriter<File>>,
    rx: &Receiver<Received>,
    stop: &AtomicBool,
    mut report: RecorderReport,
) -> Result<RecorderReport, OnlineError> {
    let mut write = |rec: &mut Recorder<BufWriter<File>>, r: &Received| {
        let Some((_, topic)) = Topic::parse(&r.key) else {
            report.foreign += 1;
            return Ok(());
        };
        let set = if topic == Topic::Scene {
            FOXGLOVE_DESCRIPTOR_SET
        } else {
            HDSAC_V1_DESCRIPTOR_SET
        };
        let t = u64::try_from(now_ns()).unwrap_or(0);
        rec.write_encoded(&r.key, topic.message_name(), set, t, &r.payload)
    };
    while !stop.load(Ordering::Relaxed) {
        match rx.recv_timeout(POLL) {
            Ok(r) => write(&mut rec, &r)?,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    while let Ok(r) = rx.recv_timeout(QUIET) {
        write(&mut rec, &r)?;
    }
    report.messages = rec.messages();
    rec.finish()?;
    Ok(report)
}

/// A running recorder thread.
#[derive(Debug)]
pub struct RecorderHandle {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<RecorderReport, OnlineError>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl RecorderHandle {
    /// Creates `path` and records into it; the subscription exists when this returns.
    ///
    /// # Errors
    /// The file cannot be created, or the subscription fails.
    pub fn spawn(session: &zenoh::Session, path: &Path) -> Result<Self, OnlineError> {
        Self::spawn_keys(session, path, &format!("{KEY_PREFIX}/**"))
    }

    /// [`RecorderHandle::spawn`] for the keys matching `key_expr` only (`hdsac record --keys`).
    ///
    /// # Errors
    /// As [`RecorderHandle::spawn`], or an invalid key expression.
    pub fn spawn_keys(
        session: &zenoh::Session,
        path: &Path,
        key_expr: &str,
    ) -> Result<Self, OnlineError> {
        let rec = Recorder::create(path, RecorderOptions::default())?;
        let (sub, rx) = subscribe(session, key_expr.to_owned())?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let report = RecorderReport {
            path: path.to_owned(),
            ..RecorderReport::default()
        };
        let thread = std::thread::Builder::new()
            .name("hdsac-recorder".into())
            .spawn(move || record(rec, &rx, &flag, report))
            .map_err(|source| OnlineError::Io {
                path: path.to_owned(),
                source,
            })?;
        Ok(Self {
            stop,
            thread,
            _sub: sub,
        })
    }

    /// Stops after the messages still arriving, writes the summary and footer.
    ///
    /// # Errors
    /// A write failure, or [`OnlineError::Panicked`].
    pub fn stop(self) -> Result<RecorderReport, OnlineError> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| OnlineError::Panicked("recorder"))?
    }
}
