//! The real MetaDrive behind the same protocol: the bridge (`bridges/metadrive`, Python, its venv
//! from `scripts/setup-metadrive.sh`) started as a session's worker process, and a policy
//! evaluated on it. The bridge is one more vehicle: everything else is the session's own code.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use hdsac_dataset::Dims;
use hdsac_schemas::VehicleId;
use hdsac_sim::ScenarioSet;
use hdsac_sim::rollout::RunSummary;
use hdsac_train::Algorithm;

use crate::actor::{ActorHandle, ActorSettings};
use crate::config::{ActorPlacement, ClockMode, NetConfig};
use crate::error::{Context, RunError};
use crate::fleet::WorkerSpec;
use crate::policy::INITIAL_POLICY_FILE;
use crate::workers::{WORKERS_DIR, log_pointer, log_worker_output};
use crate::{SessionConfig, net};

/// Seeds of the bridge's `train` set (MetaDrive's 100..=119).
pub const TRAIN_SEEDS: u64 = 20;
/// Seeds of the bridge's `test` set (MetaDrive's held-out 1000..=1049).
pub const TEST_SEEDS: u64 = 50;

/// The bridge's episode horizon where `[env] horizon` leaves it unset (SafeMetaDriveEnv's).
pub const DEFAULT_HORIZON: u32 = 1000;

/// The episode horizon the bridge is told for `env`.
#[must_use]
pub fn horizon(env: &hdsac_sim::EnvConfig) -> u32 {
    env.horizon.unwrap_or(DEFAULT_HORIZON)
}

/// Observation layout the bridge announces.
pub const METADRIVE_LAYOUT: &str = "metadrive-259";

/// Where the bridge and its Python are.
#[derive(Clone, Debug)]
pub struct Bridge {
    python: PathBuf,
    script: PathBuf,
}

impl Bridge {
    /// The venv of `scripts/setup-metadrive.sh` (`$HDSAC_METADRIVE_VENV`, default
    /// `~/.cache/hdsac-metadrive-venv`) and the bridge script (`$HDSAC_METADRIVE_BRIDGE`, else
    /// `bridges/metadrive/` under the working directory or this source tree).
    ///
    /// # Errors
    /// When the venv or the script is missing (with what to run).
    pub fn locate() -> Result<Self, RunError> {
        let venv = std::env::var_os("HDSAC_METADRIVE_VENV").map_or_else(
            || {
                let home = std::env::var_os("HOME").unwrap_or_default();
                PathBuf::from(home).join(".cache/hdsac-metadrive-venv")
            },
            PathBuf::from,
        );
        let python = venv.join("bin/python");
        if !python.is_file() {
            return Err(RunError::refused(format!(
                "no MetaDrive venv at {}: run scripts/setup-metadrive.sh (or set HDSAC_METADRIVE_VENV)",
                venv.display()
            )));
        }
        let rel = Path::new("bridges/metadrive/hdsac_metadrive_bridge.py");
        let candidates: Vec<PathBuf> = match std::env::var_os("HDSAC_METADRIVE_BRIDGE") {
            Some(p) => vec![PathBuf::from(p)],
            None => vec![
                rel.to_path_buf(),
                // This source tree (the online crate sits one below the workspace root).
                Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel),
            ],
        };
        let Some(script) = candidates.iter().find(|p| p.is_file()).cloned() else {
            return Err(RunError::refused(format!(
                "the MetaDrive bridge is not at {} (set HDSAC_METADRIVE_BRIDGE)",
                candidates
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" or ")
            )));
        };
        Ok(Self { python, script })
    }

    /// `python bridge.py --hdsac EXE` (the bridge asks this binary for the schemas).
    fn command(&self, exe: &Path) -> Command {
        let mut c = Command::new(&self.python);
        c.arg(&self.script).arg("--hdsac").arg(exe);
        c.stdin(Stdio::null());
        c
    }
}

/// The bridge's name for a scenario set (its `train`/`test` are MetaDrive's own seeds).
fn bridge_scenarios(set: ScenarioSet) -> String {
    if set == ScenarioSet::TRAIN {
        "train".into()
    } else if set == ScenarioSet::TEST {
        "test".into()
    } else {
        format!("{}..{}", set.first, set.last)
    }
}

/// Sizes of MetaDrive's vectors (the bridge announces them; a session with onboard actors
/// builds its algorithm for them before the bridges start).
pub const METADRIVE_DIMS: Dims = Dims {
    obs: 259,
    action: 2,
};

/// Where a session in `out` writes the initial policy of its onboard actors.
#[must_use]
pub fn initial_policy_path(out: &Path) -> PathBuf {
    out.join(WORKERS_DIR).join(INITIAL_POLICY_FILE)
}

/// Refuses an `[env]` with values [`worker_command`] does not pass to the bridge (all but the
/// horizon, traffic density and accident probability), which would otherwise silently apply to
/// nothing.
///
/// # Errors
/// When `env` differs from the defaults elsewhere.
pub fn refuse_env_it_is_not_told(env: &hdsac_sim::EnvConfig) -> Result<(), RunError> {
    let told = hdsac_sim::EnvConfig {
        horizon: env.horizon,
        traffic_density: env.traffic_density,
        map: hdsac_sim::map::MapConfig {
            accident_prob: env.map.accident_prob,
            ..hdsac_sim::map::MapConfig::default()
        },
        ..hdsac_sim::EnvConfig::default()
    };
    if *env != told {
        return Err(RunError::refused(
            "--vehicle metadrive: the bridge takes only `horizon`, `traffic_density` and \
             `map.accident_prob` of [env]; the other [env] keys set the native simulator \
             (remove them, or drive the native vehicle)",
        ));
    }
    Ok(())
}

/// The command line of one bridge worker of a session: the session's clock, watchdog, pacing,
/// horizon, traffic density, accident probability and takeover level, output to
/// `<out>/workers/<id>.log`. With onboard actors
/// (`[actor] placement = "onboard"`) the bridge evaluates the policy itself, starting from
/// [`initial_policy_path`] (written by [`crate::session::prepare_onboard`]).
#[must_use]
pub fn worker_command(
    bridge: &Bridge,
    exe: &Path,
    out: &Path,
    cfg: &SessionConfig,
    spec: &WorkerSpec,
) -> Command {
    let mut c = bridge.command(exe);
    let deadline = u64::try_from(cfg.clock.deadline().as_millis()).unwrap_or(u64::MAX);
    c.args(["--vehicle-id", spec.vehicle.as_str()])
        .args(["--steps", &spec.steps.to_string()])
        .args(["--scenarios", &bridge_scenarios(cfg.scenarios)])
        .args(["--horizon", &horizon(&cfg.env).to_string()])
        .args(["--traffic-density", &cfg.env.traffic_density.to_string()])
        .args(["--accident-prob", &cfg.env.map.accident_prob.to_string()])
        .args(["--action-deadline-ms", &deadline.to_string()])
        .args([
            "--learner-timeout-ms",
            &cfg.clock.learner_timeout_ms.to_string(),
        ])
        .args(["--free-level", &cfg.human.takeover.free_level.to_string()])
        // A session killed without stopping its bridges leaves none behind.
        .args(["--stop-with-parent", &std::process::id().to_string()]);
    match cfg.clock.mode {
        ClockMode::Lockstep => c.args(["--clock", "lockstep"]),
        ClockMode::Realtime => c.args(["--clock", "realtime", "--hz", &cfg.clock.hz.to_string()]),
    };
    match cfg.clock.learner_slack_steps {
        Some(s) => c.args(["--learner-slack-steps", &s.to_string()]),
        None => c.arg("--no-learner-pacing"),
    };
    c.args([
        "--human",
        if cfg.human.disabled { "none" } else { "expert" },
    ]);
    if !cfg.human.disabled {
        // The native simulated human with the session's own knobs (the bridge runs the same
        // `sim` code through its hdsac_native module).
        let knobs = serde_json::json!({
            "expert": cfg.human.expert,
            "takeover": cfg.human.takeover,
        });
        c.args(["--human-knobs", &knobs.to_string()]);
    }
    if cfg.actor.placement == ActorPlacement::Onboard {
        c.args(["--actor", "onboard", "--policy"])
            .arg(initial_policy_path(out));
        if cfg.actor.deterministic {
            c.arg("--deterministic");
        }
        // A first bridge waits for the learner's first heartbeat (sent once at its start) so
        // the learner sees its first step report; a restarted one finds the learner running.
        if spec.incarnation > 0 {
            c.arg("--no-wait-for-learner");
        }
    }
    for e in &spec.connect {
        c.args(["--connect", e]);
    }
    log_worker_output(&mut c, out, spec.vehicle.as_str());
    c
}

/// Drives `episodes` episodes of `scenarios` on MetaDrive with `algo`'s policy (its mean
/// unless `stochastic`), nobody taking over; the bridge's summary has the keys of
/// `hdsac sim --json`. The bridge's output goes to `log`.
///
/// # Errors
/// No venv or bridge, zenoh failures, the bridge failing (its log's last lines in the
/// message), or a report without a summary.
pub fn evaluate(
    algo: Box<dyn Algorithm + Send>,
    scenarios: ScenarioSet,
    episodes: u64,
    horizon: u32,
    stochastic: bool,
    log: &Path,
) -> Result<RunSummary, RunError> {
    let bridge = Bridge::locate()?;
    let exe = std::env::current_exe().context(|| "finding this program for the bridge")?;
    let net = net::with_free_ports(&NetConfig::default());
    let session = net::open(&net)?;
    let vehicle = VehicleId::new("metadrive-eval")?;
    let actor = ActorHandle::spawn(
        &session,
        &vehicle,
        algo,
        ActorSettings {
            deterministic: !stochastic,
            obs_layout: METADRIVE_LAYOUT.into(),
            ..ActorSettings::default()
        },
    )?;
    let dir = tempfile::tempdir().context(|| "creating a folder for the bridge's report")?;
    let report = dir.path().join("report.json");
    let mut c = bridge.command(&exe);
    c.args(["--vehicle-id", vehicle.as_str()])
        .args(["--scenarios", &bridge_scenarios(scenarios)])
        .args(["--episodes", &episodes.to_string()])
        .args(["--horizon", &horizon.to_string()])
        .args(["--human", "none", "--no-learner-pacing"])
        .arg("--report")
        .arg(&report);
    for e in &net.listen {
        c.args(["--connect", e]);
    }
    let file = std::fs::File::create(log).context(|| format!("creating {}", log.display()))?;
    let copy = file
        .try_clone()
        .context(|| format!("opening {} twice", log.display()))?;
    c.stdout(copy).stderr(file);
    let status = c
        .status()
        .context(|| "starting the MetaDrive bridge (scripts/setup-metadrive.sh)")?;
    let actor = actor.stop();
    drop(session);
    if !status.success() {
        return Err(RunError::Failed(format!(
            "the MetaDrive bridge failed ({status}); {}",
            log_pointer(log)
        )));
    }
    actor?;
    let text = std::fs::read_to_string(&report)
        .context(|| format!("the bridge wrote no report; see {}", log.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .context(|| format!("parsing the bridge's {}", report.display()))?;
    serde_json::from_value(v["summary"].clone()).context(|| "the bridge's report has no summary")
}

/// Who drives MetaDrive alone in [`drive_expert`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetaDriveExpert {
    /// hdsac's privileged expert (the `sim` crate's, through the bridge's `hdsac_native`
    /// module) on MetaDrive's ground truth: the simulated human's driver.
    Native,
    /// MetaDrive's shipped PPO expert (`metadrive.examples.expert`).
    Ppo,
}

/// What [`drive_expert`] drives.
#[derive(Clone, Debug)]
pub struct ExpertDrive {
    pub expert: MetaDriveExpert,
    /// One episode per seed, from the first.
    pub scenarios: ScenarioSet,
    pub episodes: u64,
    pub horizon: u32,
    pub traffic_density: f64,
    pub accident_prob: f64,
    /// Draws from the expert's Gaussian instead of its mean.
    pub stochastic: bool,
    /// `{"expert": {...}}` overrides of the native expert's knobs.
    pub knobs: Option<serde_json::Value>,
}

/// An expert driving the real MetaDrive alone (`bridges/metadrive/hdsac_metadrive/expert_eval.py`),
/// one episode per seed; its report has the keys of `hdsac sim --json` plus per-episode rows and
/// what the scenario export could not express. The evaluation's stderr goes to `log`;
/// `on_episode` is called as each episode ends (a progress bar).
///
/// # Errors
/// No venv or bridge, more episodes than seeds, the evaluation failing (its log named), or a
/// report that is not JSON.
pub fn drive_expert(
    drive: &ExpertDrive,
    log: &Path,
    on_episode: &mut dyn FnMut(),
) -> Result<serde_json::Value, RunError> {
    use std::io::{BufRead, Read, Write};
    if drive.episodes == 0 || drive.episodes > drive.scenarios.len() {
        return Err(RunError::refused(format!(
            "--vehicle metadrive drives one episode per seed: --episodes {} with scenarios {} \
             (at most {})",
            drive.episodes,
            drive.scenarios,
            drive.scenarios.len()
        )));
    }
    let bridge = Bridge::locate()?;
    let exe = std::env::current_exe().context(|| "finding this program for the bridge")?;
    let script = bridge.script.with_file_name("expert_eval.py");
    let mut c = Command::new(&bridge.python);
    c.arg(&script)
        .args([
            "--expert",
            match drive.expert {
                MetaDriveExpert::Native => "native",
                MetaDriveExpert::Ppo => "ppo",
            },
        ])
        .args(["--first-seed", &drive.scenarios.first.to_string()])
        .args(["--episodes", &drive.episodes.to_string()])
        .args(["--horizon", &drive.horizon.to_string()])
        .args(["--traffic-density", &drive.traffic_density.to_string()])
        .args(["--accident-prob", &drive.accident_prob.to_string()])
        .args(["--mode", if drive.stochastic { "sample" } else { "mean" }])
        .arg("--hdsac")
        .arg(&exe)
        .arg("--json")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(knobs) = &drive.knobs {
        c.args(["--human-knobs", &knobs.to_string()]);
    }
    let mut file = std::fs::File::create(log).context(|| format!("creating {}", log.display()))?;
    let mut child = c
        .spawn()
        .context(|| "starting the MetaDrive expert evaluation (scripts/setup-metadrive.sh)")?;
    // stdout is read on its own thread so that neither pipe can fill while the other is read.
    let stdout = child.stdout.take().map(|mut out| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            out.read_to_end(&mut bytes).map(|_| bytes)
        })
    });
    if let Some(err) = child.stderr.take() {
        for line in std::io::BufReader::new(err).lines() {
            let line = line.context(|| "reading the expert evaluation's log")?;
            writeln!(file, "{line}").context(|| format!("writing {}", log.display()))?;
            // expert_eval's per-episode line: "  seed S: success|fail ...".
            if line.trim_start().starts_with("seed ") {
                on_episode();
            }
        }
    }
    let status = child
        .wait()
        .context(|| "waiting for the MetaDrive expert evaluation")?;
    let out = match stdout.map(std::thread::JoinHandle::join) {
        Some(Ok(Ok(bytes))) => bytes,
        _ => Vec::new(),
    };
    if !status.success() {
        return Err(RunError::Failed(format!(
            "the MetaDrive expert evaluation failed ({status}); {}",
            log_pointer(log)
        )));
    }
    serde_json::from_slice(&out).context(|| {
        format!(
            "parsing the expert evaluation's report; {}",
            log_pointer(log)
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bridge_is_told_the_sessions_traffic_and_accidents() {
        let bridge = Bridge {
            python: "python3".into(),
            script: "bridge.py".into(),
        };
        let mut cfg = SessionConfig::default();
        cfg.env.traffic_density = 0.08;
        cfg.env.map.accident_prob = 0.5;
        cfg.env.horizon = Some(300);
        let spec = WorkerSpec {
            vehicle: VehicleId::new("w1").unwrap(),
            steps: 10,
            first_episode: 0,
            connect: Vec::new(),
            incarnation: 0,
        };
        let out = tempfile::tempdir().unwrap();
        let c = worker_command(&bridge, Path::new("hdsac"), out.path(), &cfg, &spec);
        let args: Vec<String> = c
            .get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        let value = |flag: &str| {
            let i = args.iter().position(|a| a == flag).unwrap();
            args[i + 1].clone()
        };
        assert_eq!(value("--traffic-density"), "0.08", "{args:?}");
        assert_eq!(value("--accident-prob"), "0.5", "{args:?}");
        assert_eq!(value("--horizon"), "300", "{args:?}");
        assert_eq!(value("--stop-with-parent"), std::process::id().to_string());
        let knobs: serde_json::Value = serde_json::from_str(&value("--human-knobs")).unwrap();
        assert_eq!(
            knobs["takeover"]["obstacle_horizon_steps"], cfg.human.takeover.obstacle_horizon_steps,
            "{knobs}"
        );
        assert_eq!(knobs["expert"]["cruise_kmh"], cfg.human.expert.cruise_kmh);
    }

    #[test]
    fn scenario_sets_keep_the_bridges_names() {
        assert_eq!(bridge_scenarios(ScenarioSet::TRAIN), "train");
        assert_eq!(bridge_scenarios(ScenarioSet::TEST), "test");
        assert_eq!(bridge_scenarios(ScenarioSet { first: 5, last: 9 }), "5..9");
    }
}
