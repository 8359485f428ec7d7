//! A whole live session in one process: recorder, learner, actor and vehicle on one zenoh
//! session (peer mode, loopback, no scouting), talking only through `hdsac/v1/...` keys.

use std::path::Path;
use std::time::Instant;

use hdsac_dataset::Dims;
use hdsac_schemas::VehicleId;
use hdsac_sim::OBS_DIM;
use hdsac_train::{AlgoKind, Algorithm, registry};
use zenoh::Wait;

use crate::actor::{ActorHandle, ActorReport};
use crate::config::SessionConfig;
use crate::convert::ACTION_DIM;
use crate::error::OnlineError;
use crate::learner::{LearnerHandle, LearnerResult, Resume};
use crate::net;
use crate::recorder::{RecorderHandle, RecorderReport};
use crate::vehicle::{VehicleNode, VehicleReport, VehicleSettings};

/// Sizes of the native simulator's vectors.
pub const SIM_DIMS: Dims = Dims {
    obs: OBS_DIM,
    action: ACTION_DIM,
};

/// Everything a finished session produced.
#[derive(Debug)]
pub struct SessionResult {
    pub vehicle: VehicleReport,
    pub actor: ActorReport,
    pub learner: LearnerResult,
    pub recorder: RecorderReport,
    /// Where the zenoh session listened.
    pub locators: Vec<String>,
    pub wall_seconds: f64,
}

/// What a live session from scratch changes in H-DSAC's defaults (the paper's simulation
/// values assume 30k offline warm-start steps): the temperature's learning rate of the
/// authors' real-vehicle setup, 5e-3, where training starts live. With the simulation value
/// 3e-4 alpha stays above 0.7 for 12k steps and the sampled actions, too wide for the human,
/// keep the takeover rate near 0.8 (docs/ARCHITECTURE.md has the measurements).
pub const LIVE_ALGO_DEFAULTS: [(&str, f64); 1] = [("lr_alpha", 5e-3)];

/// A fresh H-DSAC for the simulator: [`LIVE_ALGO_DEFAULTS`], then the session's `[algo]`
/// overrides.
///
/// # Errors
/// Unknown override keys or values of the wrong type.
pub fn build_algorithm(cfg: &SessionConfig) -> Result<Box<dyn Algorithm + Send>, OnlineError> {
    let mut merged: serde_json::Map<String, serde_json::Value> = LIVE_ALGO_DEFAULTS
        .iter()
        .map(|&(k, v)| (k.to_owned(), serde_json::json!(v)))
        .collect();
    merged.extend(cfg.algo.clone());
    let overrides = serde_json::Value::Object(merged);
    let config = registry::resolve_config(AlgoKind::Hdsac, Some(&overrides))?;
    Ok(registry::build(AlgoKind::Hdsac, SIM_DIMS, &config)?)
}

/// A second instance with the same config and weights (the actor's own copy).
///
/// # Errors
/// When the algorithm's name or state does not rebuild.
pub fn clone_algorithm(
    algo: &(dyn Algorithm + Send),
) -> Result<Box<dyn Algorithm + Send>, OnlineError> {
    let kind: AlgoKind = algo.name().parse()?;
    let state = algo.state();
    let mut copy = registry::build(kind, algo.dims(), &state.config)?;
    copy.load_state(&state)?;
    Ok(copy)
}

/// Episode ids of this session start here (milliseconds since the epoch times 1000), so
/// sessions recorded into one table do not collide.
fn run_id() -> u64 {
    u64::try_from(net::now_ns() / 1_000_000).unwrap_or(0) * 1_000
}

/// Runs a session: drives `cfg.steps` steps, recording to `recording`, learning with `algo`
/// (after the transitions and updates of `resume`, when continuing a session).
/// `on_step` sees the vehicle's figures after every step (progress bars).
///
/// # Errors
/// Config, zenoh, simulator, recording or learner failures. Every node is stopped and the
/// recording closed before an error is returned.
pub fn run_session(
    cfg: &SessionConfig,
    recording: &Path,
    algo: Box<dyn Algorithm + Send>,
    resume: Option<Resume>,
    on_step: &mut dyn FnMut(&VehicleReport),
) -> Result<SessionResult, OnlineError> {
    let started = Instant::now();
    let vehicle = VehicleId::new(cfg.vehicle_id.as_str())?;
    if algo.dims() != SIM_DIMS {
        return Err(OnlineError::Config(format!(
            "the algorithm has dims {:?}, the simulator {SIM_DIMS:?}",
            algo.dims()
        )));
    }
    let source = recording
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let net = net::with_free_ports(&cfg.net);
    let session = net::open(&net)?;
    let locators = net.listen;
    let recorder = RecorderHandle::spawn(&session, recording)?;
    let actor_algo = clone_algorithm(algo.as_ref())?;
    let learner = LearnerHandle::spawn(
        &session,
        &vehicle,
        algo,
        cfg.learner.clone(),
        &source,
        resume,
    )?;
    let actor = ActorHandle::spawn(&session, &vehicle, actor_algo, cfg.actor.deterministic)?;
    let driven = VehicleNode::new(
        &session,
        VehicleSettings {
            vehicle,
            steps: cfg.steps,
            scenarios: cfg.scenarios,
            clock: cfg.clock.clone(),
            heartbeat_every: cfg.heartbeat_every,
            curve_every: cfg.curve_every,
            env: cfg.env.clone(),
            human: cfg.human.clone(),
            run_id: run_id(),
        },
    )
    .and_then(|node| node.run(on_step));
    // Stop in this order whatever happened: the recorder last, so it has everything.
    let actor = actor.stop();
    let learner = learner.stop();
    let recorder = recorder.stop();
    // Closing only fails on a session already closed; nothing is lost then.
    let _ = session.close().wait();
    Ok(SessionResult {
        vehicle: driven?,
        actor: actor?,
        learner: learner?,
        recorder: recorder?,
        locators,
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}
