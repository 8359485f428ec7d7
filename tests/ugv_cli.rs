//! A real-time session through the UGV adapter, end to end on one machine, as three
//! processes of the binary: `hdsac online --vehicles ugv-0` (the learner), `hdsac vehicle
//! ros2-standin` (the native simulator behind a UGV's ROS 2 topics on rmw_zenoh keys) and
//! `hdsac vehicle ros2` (the adapter between those topics and hdsac.v1).

// The helpers below run inside tests: a failure there is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A small real-time session: a short warmup, small networks, no evaluation.
const SESSION: &str = r#"
[clock]
mode = "realtime"

[learner]
warmup = 40
updates_per_step = 0.2
publish_every = 10

[algo]
hidden = [32, 32]
batch = { human = 16, novice = 16 }

[ugv]
vehicle = "ugv-0"
period_ms = 100
"#;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed when dropped, so that a failing assertion leaves no process behind.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_real_time_session_drives_the_ros2_stand_in_through_the_adapter() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("ugv.toml");
    std::fs::write(&config, SESSION).unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let run = dir.path().join("run");
    let steps = 150u64;
    let session = Command::new(env!("CARGO_BIN_EXE_hdsac"))
        .args(["online", "--vehicles", "ugv-0", "--json"])
        .args(["--steps", &steps.to_string(), "--listen", &endpoint])
        .arg("--config")
        .arg(&config)
        .arg("-o")
        .arg(&run)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the session never listened"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let vehicle = |what: &str, n: u64| {
        Command::new(env!("CARGO_BIN_EXE_hdsac"))
            .args(["vehicle", what, "--json", "--connect", &endpoint])
            .args(["--steps", &n.to_string()])
            .arg("--config")
            .arg(&config)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    // The stand-in outlasts the adapter's steps (it waits for commands, braking).
    let standin = KillOnDrop(vehicle("ros2-standin", steps + 100));
    let adapter = vehicle("ros2", steps);
    let a = adapter.wait_with_output().unwrap();
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let s = session.wait_with_output().unwrap();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    drop(standin);

    let report: serde_json::Value = serde_json::from_slice(&a.stdout).unwrap();
    assert_eq!(report["steps"], steps, "{report}");
    assert!(report["episodes"].as_u64().unwrap() >= 1, "{report}");
    assert_eq!(report["refused_inputs"], serde_json::json!({}), "{report}");
    assert_eq!(report["invalid_actions"], 0, "{report}");
    // The learner answered: not every step was the watchdog's.
    assert!(
        report["watchdog_stops"].as_u64().unwrap() < steps / 2,
        "{report}"
    );
    assert!(
        report["observation_latency_p99_ms"].as_f64().is_some(),
        "{report}"
    );
    assert!(
        report["command_latency_p99_ms"].as_f64().is_some(),
        "{report}"
    );

    let summary: serde_json::Value = serde_json::from_slice(&s.stdout).unwrap();
    assert_eq!(summary["total_steps"], steps, "{summary}");
    assert_eq!(summary["human_steps"], report["human_steps"], "{summary}");
    // No simulator drives a UGV's stream: no test figures, rather than wrong ones.
    assert!(summary["success_rate"].is_null(), "{summary}");
    // The table holds the adapter's transitions, with the UGV observation.
    let (_, cols) = hdsac_dataset::read_table(&run.join("replay")).unwrap();
    assert_eq!(cols.len() as u64, steps);
    assert_eq!(cols.obs_dim, hdsac_ros2::observation::UGV_OBS_DIM);
    let full: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(full["announced"]["obs_layout"], "ugv-307", "{full}");
    assert_eq!(
        full["fleet"]["vehicles"][0]["obs_layout"], "ugv-307",
        "{full}"
    );
}
