//! The real MetaDrive as a session's vehicle (`hdsac online --vehicle metadrive`): the bridge
//! started by the session, killed mid-episode, detected, its episode closed as truncated,
//! started again, and the session goes on to its step budget. Needs the bridge's venv, so it is
//! ignored in the plain suite and run by `scripts/metadrive-check.sh` (in `.ci/run`) with
//! `--ignored`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::process::Command;

use hdsac::cmd::metadrive::{Bridge, worker_command};
use hdsac_online::fleet::WorkerSpec;
use hdsac_online::{SessionAlgo, SessionConfig, run_session};

const TINY: &str = r#"
[env]
horizon = 300

[fleet]
workers = 1
heartbeat_ms = 100
lost_after_ms = 1500

[clock]
learner_timeout_ms = 3000

[learner]
warmup = 40
updates_per_step = 0.25
publish_every = 25

[algo]
hidden = [32, 32]
batch = { human = 16, novice = 16 }
"#;

/// The pid of this test's bridge child.
fn bridge_pid() -> Option<u32> {
    let o = Command::new("pgrep")
        .args([
            "-P",
            &std::process::id().to_string(),
            "-f",
            "hdsac_metadrive_bridge",
        ])
        .output()
        .ok()?;
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .next()?
        .trim()
        .parse()
        .ok()
}

#[test]
#[ignore = "needs the MetaDrive venv (scripts/setup-metadrive.sh); run by scripts/metadrive-check.sh"]
fn a_killed_metadrive_bridge_is_detected_closed_and_restarted() {
    let bridge = Bridge::locate().expect("run scripts/setup-metadrive.sh first");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_path_buf();
    let mut cfg: SessionConfig = toml::from_str(TINY).unwrap();
    cfg.steps = 400;
    std::fs::write(out.join("config.toml"), toml::to_string(&cfg).unwrap()).unwrap();
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_hdsac"));
    let launcher = |spec: &WorkerSpec| worker_command(&bridge, &exe, &out, &cfg, spec);
    let mut killed = None;
    let r = run_session(
        &cfg,
        &out.join("session.mcap"),
        SessionAlgo::Fresh,
        None,
        &mut |v| {
            // Mid-episode: episodes last up to 300 steps and the first starts at 0.
            if killed.is_none() && v.steps >= 120 {
                let pid = bridge_pid().expect("no bridge process");
                let ok = Command::new("kill")
                    .args(["-KILL", &pid.to_string()])
                    .status()
                    .unwrap();
                assert!(ok.success());
                killed = Some(v.steps);
            }
        },
        Some(&launcher),
    )
    .unwrap();
    assert!(killed.is_some(), "never got to kill the bridge");
    let w1 = &r.fleet.vehicles[0];
    assert_eq!(w1.obs_layout, "metadrive-259");
    assert_eq!(w1.losses.len(), 1, "{:?}", r.fleet);
    assert!(w1.losses[0].restarted && w1.restarts == 1, "{:?}", r.fleet);
    assert!(w1.losses[0].closed_episode.is_some(), "{:?}", r.fleet);
    assert_eq!(w1.steps, 400, "{:?}", r.fleet);
    let l = &r.learner;
    assert_eq!(l.report.transitions, 400, "{:?}", l.assembly);
    assert_eq!(l.assembly.restarts, 1);
    let lost = l
        .assembly
        .episodes
        .values()
        .filter(|e| e.end_reason == "vehicle_lost")
        .count();
    assert_eq!(lost, 1, "{:?}", l.assembly.episodes.keys());
    // The recording holds what the learner trained on, row for row.
    let table = out.join("replay");
    hdsac_ingest::ingest_files(&[out.join("session.mcap")], &table, false).unwrap();
    let (_, cols) = hdsac_dataset::read_table(&table).unwrap();
    assert_eq!(cols.len(), l.live.len());
}

/// `hdsac online --vehicle metadrive` and `hdsac eval --vehicle metadrive` from the command
/// line: the session's JSON, its table, and an evaluation of its checkpoint on MetaDrive.
#[test]
#[ignore = "needs the MetaDrive venv (scripts/setup-metadrive.sh); run by scripts/metadrive-check.sh"]
fn online_and_eval_drive_the_real_metadrive() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("session.toml");
    std::fs::write(&cfg, TINY.replace("horizon = 300", "horizon = 120")).unwrap();
    let out = dir.path().join("run");
    let o = Command::new(env!("CARGO_BIN_EXE_hdsac"))
        .args(["online", "--vehicle", "metadrive", "--steps", "250"])
        .args(["--eval-episodes", "1", "--json", "--config"])
        .arg(&cfg)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["total_steps"], 250);
    let (_, cols) = hdsac_dataset::read_table(&out.join("replay")).unwrap();
    assert_eq!(cols.len(), 250);
    let e = Command::new(env!("CARGO_BIN_EXE_hdsac"))
        .args(["eval", "--vehicle", "metadrive", "--scenarios", "test"])
        .args(["--episodes", "1", "--horizon", "60", "--json", "--ckpt"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let s: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    assert_eq!(s["episode_length"], 60.0, "{s}");
    assert_eq!(
        s["takeover_rate"], 0.0,
        "nobody takes over in an evaluation: {s}"
    );
}
