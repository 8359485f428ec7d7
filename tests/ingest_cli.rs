//! End-to-end: `hdsac sim --record`, `hdsac ingest`, `hdsac inspect` through the binary, and a
//! recorder killed with SIGKILL.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

// Test helpers: failing to start the binary or parse its output is a test failure.
#[allow(clippy::expect_used)]
fn hdsac(dir: &Path, args: &[&str]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_hdsac"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run hdsac");
    assert!(
        o.status.success(),
        "hdsac {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

#[allow(clippy::expect_used)]
fn json(o: &Output) -> Value {
    serde_json::from_slice(&o.stdout).expect("one JSON object on stdout")
}

fn u(v: &Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or(u64::MAX)
}

#[test]
fn record_ingest_inspect_agree_and_reingest_adds_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let sim = json(&hdsac(
        d,
        &[
            "sim",
            "--episodes",
            "2",
            "--driver",
            "zero",
            "--takeover",
            "--record",
            "x.mcap",
            "--json",
        ],
    ));
    let rec = json(&hdsac(d, &["inspect", "x.mcap", "--json"]));
    assert_eq!(rec["kind"], "recording");
    assert_eq!(u(&rec, "episodes"), 2);
    assert_eq!(u(&rec, "issues"), 0);
    assert_eq!(rec["vehicles"], serde_json::json!(["sim-0"]));
    // One transition per simulated step, the takeover rate the simulator reported.
    let steps = (sim["episode_length"].as_f64().unwrap() * 2.0).round() as u64;
    assert_eq!(u(&rec, "transitions"), steps);
    let rate = rec["takeover_rate"].as_f64().unwrap();
    assert!((rate - sim["takeover_rate"].as_f64().unwrap()).abs() < 1e-9);
    assert!(u(&rec, "human_transitions") > 0);

    let first = json(&hdsac(d, &["ingest", "x.mcap", "-o", "replay", "--json"]));
    assert_eq!(u(&first, "transitions_added"), steps);
    let tab = json(&hdsac(d, &["inspect", "replay", "--json"]));
    assert_eq!(tab["kind"], "table");
    for key in [
        "episodes",
        "transitions",
        "human_transitions",
        "takeover_starts",
        "successes",
    ] {
        assert_eq!(rec[key], tab[key], "{key}");
    }
    assert_eq!(rec["time_span_ns"], tab["time_span_ns"]);

    let again = json(&hdsac(
        d,
        &["ingest", "x.mcap", "-o", "replay", "--append", "--json"],
    ));
    assert_eq!(u(&again, "transitions_added"), 0);
    assert_eq!(again["files"][0]["skipped_duplicate"], true);
    let tab2 = json(&hdsac(d, &["inspect", "replay", "--json"]));
    assert_eq!(tab2["transitions"], tab["transitions"]);

    // A table is never replaced silently.
    let o = Command::new(env!("CARGO_BIN_EXE_hdsac"))
        .current_dir(d)
        .args(["ingest", "x.mcap", "-o", "replay"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--append"));
}

#[test]
fn sigkilled_recorder_leaves_every_complete_chunk() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let path = d.join("killed.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hdsac"))
        .current_dir(d)
        .args([
            "sim",
            "--episodes",
            "100000",
            "--driver",
            "zero",
            "--record",
            "killed.mcap",
            "--json",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until several chunks (each well under 1 MB) are on disk, then kill mid-write.
    let deadline = Instant::now() + Duration::from_secs(120);
    while std::fs::metadata(&path).map_or(0, |m| m.len()) < 2_000_000 {
        assert!(Instant::now() < deadline, "recorder wrote too little");
        assert!(child.try_wait().unwrap().is_none(), "recorder exited early");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();

    let bytes = std::fs::read(&path).unwrap();
    let read = hdsac_ingest::read_recording(
        &bytes,
        "killed.mcap",
        &hdsac_ingest::DecoderRegistry::hdsac(),
        hdsac_ingest::AssemblerConfig::default(),
        &hdsac_ingest::ReadLimits::default(),
    );
    assert!(
        !read.scan.complete && read.scan.truncated,
        "no footer after SIGKILL"
    );
    assert_eq!(read.scan.chunks_skipped, 0, "a complete chunk was lost");
    assert!(read.scan.chunks_read > 5);
    // At most the partly written last chunk is damage, and it lies after every chunk read.
    let last_end = read.scan.chunks.last().map_or(0, |c| c.end);
    assert!(read.scan.issues.iter().all(|i| matches!(
        i,
        hdsac_ingest::mcap_read::ReadIssue::Truncated { offset, .. } if *offset >= last_end
    )));
    assert!(read.columns.len() > 1_000);

    let rep = json(&hdsac(
        d,
        &["ingest", "killed.mcap", "-o", "replay", "--json"],
    ));
    let file = &rep["files"][0];
    assert_eq!(file["scan"]["complete"], false);
    assert_eq!(file["scan"]["truncated"], true);
    assert_eq!(u(&rep, "transitions_added"), read.columns.len() as u64);
}
