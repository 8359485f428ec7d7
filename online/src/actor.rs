//! The actor node: answers each observation with the policy's action and swaps in new weights
//! when a PolicyUpdate arrives. It shares nothing with the learner but the wire, so a slow or
//! crashed learner only means older weights. It announces itself with a Heartbeat (role
//! `actor`, the descriptor of the vectors it takes and gives) at start and every
//! `heartbeat_ms`; a vehicle waiting for an actor starts driving on the first one.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hdsac_schemas::limits::{LimitError, Refusals};
use hdsac_schemas::{Topic, VehicleId, v1};
use hdsac_train::Algorithm;
use hdsac_train::policy_file::{self, PolicyFileError};
use prost::Message;

use crate::convert::ROLE_ACTOR;
use crate::error::OnlineError;
use crate::net::{ProtoPublisher, Received, now_ns, subscribe};

/// How an actor runs.
#[derive(Clone, Debug)]
pub struct ActorSettings {
    /// Act with the policy's mean instead of sampling (also when the algorithm does not
    /// sample live, [`Algorithm::samples_live`]).
    pub deterministic: bool,
    /// Period of its heartbeats (the first goes out at start).
    pub heartbeat_ms: u64,
    /// Observation layout it announces (the vehicle's).
    pub obs_layout: String,
}

impl Default for ActorSettings {
    fn default() -> Self {
        Self {
            deterministic: false,
            heartbeat_ms: 250,
            obs_layout: crate::convert::SIM_OBS_LAYOUT.into(),
        }
    }
}

/// How often a waiting node looks at its stop flag.
pub(crate) const POLL: Duration = Duration::from_millis(20);

/// Tensors a PolicyUpdate carries (the policy network only); the rule is the policy file's.
pub use hdsac_train::policy_file::is_policy_tensor;

/// What the actor did.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ActorReport {
    /// Observations answered.
    pub answered: u64,
    /// Observations superseded by a newer one before they were answered.
    pub superseded: u64,
    /// Observations refused (undecodable, wrong size, not finite).
    pub bad_observations: u64,
    pub policy_updates: u64,
    /// PolicyUpdates refused (undecodable, unknown tensors, wrong shapes, versions not within
    /// the window above its own, NaN or infinite weights).
    pub bad_updates: u64,
    /// Version of the weights in use at the end.
    pub policy_version: u64,
    /// Of `bad_updates`, those refused at the wire's limits, by kind (versions, finiteness).
    pub refused: Refusals,
}

/// Why a PolicyUpdate was not taken.
#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    #[error("not a PolicyUpdate: {0}")]
    Decode(#[from] prost::DecodeError),
    /// Outside the wire's limits: its version, or a weight not finite.
    #[error(transparent)]
    Refused(#[from] LimitError),
    /// Weights that do not fit the policy (unknown tensors, other shapes, not safetensors).
    #[error(transparent)]
    Policy(OnlineError),
}

/// Takes the PolicyUpdate `payload` into `algo`, whose weights are version `current`, if it
/// may be: it decodes, its version is above `current` by at most
/// [`hdsac_schemas::limits::VERSION_WINDOW`], and its tensors are known, of their shapes and
/// finite (all or nothing). Returns the version taken; on an error `algo` is as it was.
///
/// # Errors
/// [`UpdateError`].
pub fn take_update(
    algo: &mut dyn Algorithm,
    current: u64,
    payload: &[u8],
) -> Result<u64, UpdateError> {
    let u = v1::PolicyUpdate::decode(payload)?;
    // The version window and the weights' rules are the policy file's, which the MetaDrive
    // bridge's onboard actor applies too.
    policy_file::take_update(algo, current, u.version, &u.safetensors).map_err(|e| match e {
        PolicyFileError::Refused(l) => UpdateError::Refused(l),
        other => UpdateError::Policy(crate::policy::online_error(other)),
    })
}

struct Actor {
    algo: Box<dyn Algorithm + Send>,
    settings: ActorSettings,
    vehicle: VehicleId,
    act_pub: ProtoPublisher<v1::ActionCommand>,
    heartbeat_pub: ProtoPublisher<v1::Heartbeat>,
    heartbeats: u64,
    obs_rx: Receiver<Received>,
    policy_rx: Receiver<Received>,
    sequence: u64,
    report: ActorReport,
    action: Vec<f32>,
}

impl Actor {
    fn apply_update(&mut self, r: &Received) {
        match take_update(self.algo.as_mut(), self.report.policy_version, &r.payload) {
            Ok(v) => {
                self.report.policy_version = v;
                self.report.policy_updates += 1;
            }
            Err(e) => {
                self.report.bad_updates += 1;
                if let UpdateError::Refused(l) = &e
                    && self.report.refused.count(l)
                {
                    tracing::warn!(
                        vehicle = %self.vehicle,
                        "actor refused a PolicyUpdate: {l} (further {} are only counted)",
                        l.kind().name()
                    );
                }
            }
        }
    }

    fn answer(&mut self, r: &Received) -> Result<(), OnlineError> {
        let dims = self.algo.dims();
        let obs = match v1::Observation::decode(r.payload.as_slice()) {
            Ok(o) if o.values.len() == dims.obs && o.values.iter().all(|x| x.is_finite()) => o,
            _ => {
                self.report.bad_observations += 1;
                return Ok(());
            }
        };
        self.action.resize(dims.action, 0.0);
        self.algo
            .act_into(&obs.values, self.settings.deterministic, &mut self.action);
        let h = obs.header.unwrap_or_default();
        let cmd = v1::ActionCommand {
            header: Some(v1::Header {
                vehicle_id: self.vehicle.to_string(),
                sequence: self.sequence,
                stamp_ns: now_ns(),
                episode_id: h.episode_id,
                step: h.step,
            }),
            action: self.action.clone(),
            policy_version: self.report.policy_version,
            answers_sequence: h.sequence,
        };
        self.sequence += 1;
        self.act_pub.put(&cmd)?;
        self.report.answered += 1;
        Ok(())
    }

    fn heartbeat(&mut self) -> Result<(), OnlineError> {
        let dims = self.algo.dims();
        let hb = v1::Heartbeat {
            header: Some(v1::Header {
                vehicle_id: self.vehicle.to_string(),
                sequence: self.heartbeats,
                stamp_ns: now_ns(),
                episode_id: 0,
                step: 0,
            }),
            role: ROLE_ACTOR.into(),
            descriptor: Some(v1::StreamDescriptor {
                obs_dim: u32::try_from(dims.obs).unwrap_or(u32::MAX),
                action_dim: u32::try_from(dims.action).unwrap_or(u32::MAX),
                obs_layout: self.settings.obs_layout.clone(),
            }),
            ..Default::default()
        };
        self.heartbeats += 1;
        self.heartbeat_pub.put(&hb)
    }

    fn run(mut self, stop: &AtomicBool) -> Result<ActorReport, OnlineError> {
        let period = Duration::from_millis(self.settings.heartbeat_ms.max(1));
        let mut last_beat: Option<Instant> = None;
        while !stop.load(Ordering::Relaxed) {
            if last_beat.is_none_or(|t| t.elapsed() >= period) {
                self.heartbeat()?;
                last_beat = Some(Instant::now());
            }
            // Newest weights before the next answer.
            while let Ok(p) = self.policy_rx.try_recv() {
                self.apply_update(&p);
            }
            let mut r = match self.obs_rx.recv_timeout(POLL) {
                Ok(r) => r,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            // Only the latest observation is worth answering: older ones would be stale.
            while let Ok(newer) = self.obs_rx.try_recv() {
                self.report.superseded += 1;
                r = newer;
            }
            self.answer(&r)?;
        }
        Ok(self.report)
    }
}

/// A running actor thread.
#[derive(Debug)]
pub struct ActorHandle {
    vehicle: VehicleId,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<ActorReport, OnlineError>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl ActorHandle {
    /// Starts the actor of `vehicle` with `algo`'s current weights as version 0. Its
    /// subscriptions exist when this returns.
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] when a declaration fails.
    pub fn spawn(
        session: &zenoh::Session,
        vehicle: &VehicleId,
        algo: Box<dyn Algorithm + Send>,
        mut settings: ActorSettings,
    ) -> Result<Self, OnlineError> {
        // A policy fitted to its mean alone (BC's MSE) drives with its mean, decided once: the
        // algorithm's kind does not change with its weights.
        settings.deterministic |= !algo.samples_live();
        let (obs_sub, obs_rx) = subscribe(session, Topic::Obs.key_expr(vehicle))?;
        let (policy_sub, policy_rx) = subscribe(session, Topic::Policy.key_expr(vehicle))?;
        let actor = Actor {
            algo,
            settings,
            vehicle: vehicle.clone(),
            act_pub: ProtoPublisher::new(session, Topic::Act.key_expr(vehicle))?,
            heartbeat_pub: ProtoPublisher::new(session, Topic::Heartbeat.key_expr(vehicle))?,
            heartbeats: 0,
            obs_rx,
            policy_rx,
            sequence: 0,
            report: ActorReport::default(),
            action: Vec::new(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("hdsac-actor".into())
            .spawn(move || actor.run(&flag))
            .map_err(|source| OnlineError::Io {
                path: "actor thread".into(),
                source,
            })?;
        Ok(Self {
            vehicle: vehicle.clone(),
            stop,
            thread,
            _subs: vec![obs_sub, policy_sub],
        })
    }

    /// The vehicle it answers.
    #[must_use]
    pub fn vehicle(&self) -> &VehicleId {
        &self.vehicle
    }

    /// Stops the actor (its subscriptions go with it) and returns its report.
    ///
    /// # Errors
    /// The actor's own error, or [`OnlineError::Panicked`].
    pub fn stop(self) -> Result<ActorReport, OnlineError> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| OnlineError::Panicked("actor"))?
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdsac_schemas::limits;
    use hdsac_train::{AlgoKind, registry};

    fn tiny(seed: u64) -> Box<dyn Algorithm + Send> {
        let mut cfg = AlgoKind::Hdsac.default_config();
        cfg["hidden"] = serde_json::json!([8, 8]);
        cfg["seed"] = serde_json::json!(seed);
        registry::build(
            AlgoKind::Hdsac,
            hdsac_dataset::Dims { obs: 5, action: 2 },
            &cfg,
        )
        .unwrap()
    }

    fn update(version: u64, weights: &dyn Algorithm) -> Vec<u8> {
        v1::PolicyUpdate {
            header: None,
            version,
            safetensors: crate::policy::update_bytes(weights).unwrap(),
        }
        .encode_to_vec()
    }

    /// Issue 22's probe: version 2^63 was taken and froze the actor (every genuine update after
    /// it looked old). Now it is refused and the genuine ones are taken.
    #[test]
    fn a_version_far_ahead_is_refused_and_genuine_updates_go_on() {
        let mut a = tiny(1);
        let before = crate::policy::update_bytes(a.as_ref()).unwrap();
        let e = take_update(a.as_mut(), 0, &update(1 << 63, tiny(2).as_ref())).unwrap_err();
        assert!(
            matches!(&e, UpdateError::Refused(LimitError::Version { .. })),
            "{e}"
        );
        assert_eq!(crate::policy::update_bytes(a.as_ref()).unwrap(), before);
        let mut v = 0;
        for (version, seed) in [(1, 3), (2, 4), (2 + limits::VERSION_WINDOW, 5)] {
            v = take_update(a.as_mut(), v, &update(version, tiny(seed).as_ref())).unwrap();
        }
        assert_eq!(v, 2 + limits::VERSION_WINDOW);
        // Not newer, or past the window from here: refused.
        for version in [v, v - 1, v + limits::VERSION_WINDOW + 1] {
            assert!(take_update(a.as_mut(), v, &update(version, tiny(6).as_ref())).is_err());
        }
        assert!(matches!(
            take_update(a.as_mut(), v, b"\xff\xff"),
            Err(UpdateError::Decode(_))
        ));
    }

    /// Fuzzing the actor's entry point: arbitrary bytes and arbitrary versions over genuine,
    /// damaged or NaN-laden weights never panic, and whatever is refused leaves the weights
    /// and the version as they were.
    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

            #[test]
            fn refused_updates_change_nothing(
                current in prop_oneof![0..40u64, any::<u64>()],
                version in prop_oneof![0..60u64, any::<u64>()],
                damage in prop_oneof![
                    Just(None),
                    (any::<usize>(), any::<u8>()).prop_map(Some),
                ],
                nan_at in proptest::option::of(any::<usize>()),
                raw in proptest::option::of(prop::collection::vec(any::<u8>(), 0..64)),
            ) {
                let mut a = tiny(1);
                let before = crate::policy::update_bytes(a.as_ref()).unwrap();
                let payload = raw.unwrap_or_else(|| {
                    let other = tiny(2);
                    let mut state = other.state();
                    state.tensors.retain(|t| is_policy_tensor(&t.name));
                    if let Some(i) = nan_at {
                        let t = i % state.tensors.len();
                        let n = state.tensors[t].data.len();
                        state.tensors[t].data[i % n] = f32::NAN;
                    }
                    let mut bytes = hdsac_train::checkpoint::weights_bytes(&state, None).unwrap();
                    if let Some((i, b)) = damage {
                        let n = bytes.len();
                        bytes[i % n] ^= b;
                    }
                    v1::PolicyUpdate { header: None, version, safetensors: bytes }.encode_to_vec()
                });
                match take_update(a.as_mut(), current, &payload) {
                    Ok(v) => {
                        prop_assert!(v > current && v - current <= limits::VERSION_WINDOW);
                        let after = crate::policy::update_bytes(a.as_ref()).unwrap();
                        let w = weights_finite(&after);
                        prop_assert!(w, "non-finite weights were taken");
                    }
                    Err(_) => {
                        prop_assert_eq!(crate::policy::update_bytes(a.as_ref()).unwrap(), before);
                    }
                }
            }
        }

        fn weights_finite(bytes: &[u8]) -> bool {
            hdsac_train::checkpoint::weights_from_bytes(bytes, None)
                .unwrap()
                .iter()
                .all(|t| t.data.iter().all(|x| x.is_finite()))
        }
    }
}
