//! A session's worker processes and their output: `hdsac sim serve` of this same program as a
//! worker ([`worker_command`]), each worker's stdout and stderr in `<out>/workers/<id>.log`
//! (appended: a restarted worker logs after its predecessor), and what an error says about a
//! worker that failed: where its log is and its last lines ([`log_pointer`]). A worker's output
//! is never dropped: [`prepare_logs`] refuses a session whose logs cannot be written before any
//! worker starts, and a log that still cannot be opened sends the worker's output to this
//! process's stderr.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use hdsac_schemas::VehicleId;

use crate::error::{Context, RunError};
use crate::fleet::{FleetReport, Launch, WorkerSpec};

/// The folder of a run that holds its workers' logs (and an onboard actor's initial policy).
pub const WORKERS_DIR: &str = "workers";

/// Lines of a failed worker's log an error quotes.
pub const TAIL_LINES: usize = 12;

/// `<out>/workers/<id>.log`.
#[must_use]
pub fn log_path(out: &Path, vehicle: &str) -> PathBuf {
    out.join(WORKERS_DIR).join(format!("{vehicle}.log"))
}

/// Opens a worker's log for appending, creating `<out>/workers/` and the file.
///
/// # Errors
/// The folder or the file cannot be created or opened (the message names it).
pub fn open_log(out: &Path, vehicle: &str) -> Result<File, RunError> {
    let dir = out.join(WORKERS_DIR);
    std::fs::create_dir_all(&dir)
        .context(|| format!("creating {} for the workers' output", dir.display()))?;
    let path = log_path(out, vehicle);
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .context(|| format!("opening the worker log {}", path.display()))
}

/// Checks, before a session starts any worker, that every worker's log can be written.
///
/// # Errors
/// As [`open_log`], for the first log that cannot.
pub fn prepare_logs(
    out: &Path,
    vehicles: impl IntoIterator<Item = impl AsRef<str>>,
) -> Result<(), RunError> {
    for v in vehicles {
        open_log(out, v.as_ref())?;
    }
    Ok(())
}

/// Sends a worker's stdout and stderr to `<out>/workers/<id>.log`. When that file cannot be
/// opened ([`prepare_logs`] checks it before a session starts), both go to this process's
/// stderr instead (stdout stays clean for `--json`): the output is never dropped.
pub fn log_worker_output(c: &mut Command, out: &Path, id: &str) {
    let files = open_log(out, id)
        .ok()
        .and_then(|f| f.try_clone().ok().map(|g| (f, g)));
    match files {
        Some((f, g)) => {
            c.stdout(f).stderr(g);
        }
        None => {
            eprintln!(
                "cannot write {}: worker {id}'s output follows on stderr",
                log_path(out, id).display()
            );
            c.stdout(Stdio::from(std::io::stderr()))
                .stderr(Stdio::from(std::io::stderr()));
        }
    }
}

/// The command line of one worker: `hdsac sim serve` of the program `exe`, reading the
/// session's `config.toml` in `out`, logging to `<out>/workers/<id>.log`.
pub fn worker_command(exe: &Path, out: &Path, spec: &WorkerSpec) -> Command {
    let mut c = Command::new(exe);
    c.args(["sim", "serve", "--vehicle-id", spec.vehicle.as_str()])
        .arg("--config")
        .arg(out.join("config.toml"))
        .args(["--steps", &spec.steps.to_string()])
        .args(["--first-episode", &spec.first_episode.to_string()])
        .args(["--stop-with-parent", &std::process::id().to_string()]);
    for e in &spec.connect {
        c.args(["--connect", e]);
    }
    log_worker_output(&mut c, out, spec.vehicle.as_str());
    c.stdin(Stdio::null());
    c
}

/// The end of a text file (at most its last 16 KiB), as lines; empty when it cannot be read.
fn last_lines(path: &Path) -> Vec<String> {
    const MAX: u64 = 16 * 1024;
    let Ok(mut f) = File::open(path) else {
        return Vec::new();
    };
    let len = f.metadata().map_or(0, |m| m.len());
    let mut bytes = Vec::new();
    if f.seek(SeekFrom::Start(len.saturating_sub(MAX))).is_err()
        || f.read_to_end(&mut bytes).is_err()
    {
        return Vec::new();
    }
    String::from_utf8_lossy(&bytes)
        .lines()
        .map(str::to_owned)
        .collect()
}

/// What a failed process's log says about its failure: from its last `Error:` line (this
/// program's error and its causes, without a backtrace that follows), else its last lines; at
/// most [`TAIL_LINES`] lines.
#[must_use]
pub fn failure_lines(path: &Path) -> String {
    let all = last_lines(path);
    let from = all.iter().rposition(|l| l.starts_with("Error: "));
    let lines: Vec<&str> = match from {
        Some(i) => all[i..]
            .iter()
            .map(String::as_str)
            .take_while(|l| !l.starts_with("Stack backtrace:"))
            .take(TAIL_LINES)
            .collect(),
        None => all[all.len().saturating_sub(TAIL_LINES)..]
            .iter()
            .map(String::as_str)
            .collect(),
    };
    let n = lines
        .iter()
        .rposition(|l| !l.trim().is_empty())
        .map_or(0, |i| i + 1);
    lines[..n].join("\n")
}

/// What an error says about a failed process's log: `its output is in PATH; its last lines:`
/// and what [`failure_lines`] finds there, indented, or that the log is empty.
#[must_use]
pub fn log_pointer(path: &Path) -> String {
    let last = failure_lines(path);
    if last.trim().is_empty() {
        return format!("its output is in {} (empty)", path.display());
    }
    let quoted: Vec<String> = last.lines().map(|l| format!("  | {l}")).collect();
    format!(
        "its output is in {}; its last lines:\n{}",
        path.display(),
        quoted.join("\n")
    )
}

/// `; ` and the [`log_pointer`] of `log`, for an error to end with; empty without a log.
#[must_use]
pub fn log_suffix(log: Option<&Path>) -> String {
    log.map_or_else(String::new, |p| format!("; {}", log_pointer(p)))
}

/// The workers a session gave up on, each with its last loss and [`log_pointer`]; `None` when
/// it gave up on none.
#[must_use]
pub fn given_up(fleet: &FleetReport) -> Option<String> {
    let lines: Vec<String> = fleet
        .vehicles
        .iter()
        .filter_map(|v| {
            let why = v.given_up.as_ref()?;
            let last = v
                .losses
                .last()
                .map_or_else(String::new, |l| format!(", the last: {}", l.reason));
            let log = log_suffix(v.log.as_deref());
            Some(format!("{} given up ({why}{last}){log}", v.vehicle_id))
        })
        .collect();
    (!lines.is_empty()).then(|| lines.join("\n"))
}

/// A worker launcher that knows where its workers log (`<out>/workers/<id>.log`), so the
/// session's errors and fleet report can point there.
pub struct LoggedLauncher<'a> {
    pub out: &'a Path,
    pub command: &'a (dyn Fn(&WorkerSpec) -> Command + Sync),
}

impl std::fmt::Debug for LoggedLauncher<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoggedLauncher")
            .field("out", &self.out)
            .finish_non_exhaustive()
    }
}

impl Launch for LoggedLauncher<'_> {
    fn command(&self, spec: &WorkerSpec) -> Command {
        (self.command)(spec)
    }

    fn log(&self, vehicle: &VehicleId) -> Option<PathBuf> {
        Some(log_path(self.out, vehicle.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_that_cannot_be_written_is_refused_before_the_session() {
        let dir = tempfile::tempdir().unwrap();
        // `workers` is a file: no log can be created under it.
        std::fs::write(dir.path().join(WORKERS_DIR), b"").unwrap();
        let e = prepare_logs(dir.path(), ["w1"]).unwrap_err();
        let chain = format!("{e}: {}", std::error::Error::source(&e).unwrap());
        assert!(chain.contains(WORKERS_DIR), "{chain}");
        let ok = tempfile::tempdir().unwrap();
        prepare_logs(ok.path(), ["w1", "w2"]).unwrap();
        assert!(log_path(ok.path(), "w2").is_file());
    }

    #[test]
    fn the_pointer_quotes_the_last_lines_of_a_log() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("w1.log");
        assert!(log_pointer(&log).contains("(empty)"));
        let text: String = (0..40).map(|i| format!("line {i}\n")).collect();
        std::fs::write(&log, text).unwrap();
        let p = log_pointer(&log);
        assert!(p.contains("w1.log") && p.contains("  | line 39"), "{p}");
        assert!(!p.contains("line 27\n"), "{p}");
        // This program's error, without the backtrace after it.
        std::fs::write(
            &log,
            "vehicle w1: announcing\nError: starting the vehicle node\n\nCaused by:\n    bad map\n\n\
             Stack backtrace:\n   0: main\n",
        )
        .unwrap();
        assert_eq!(
            failure_lines(&log),
            "Error: starting the vehicle node\n\nCaused by:\n    bad map"
        );
    }
}
