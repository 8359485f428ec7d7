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

use hdsac_schemas::{Topic, VehicleId, v1};
use hdsac_train::Algorithm;
use prost::Message;

use crate::convert::ROLE_ACTOR;
use crate::error::OnlineError;
use crate::net::{ProtoPublisher, Received, now_ns, subscribe};

/// How an actor runs.
#[derive(Clone, Debug)]
pub struct ActorSettings {
    /// Act with the policy's mean instead of sampling.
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

/// Tensors a PolicyUpdate carries: the policy network only (`policy.<layer>.weight|bias`, and
/// `policy.obs_shift|obs_scale` of a policy that standardises its observations), not its target
/// or optimiser moments, which the actor never uses.
#[must_use]
pub fn is_policy_tensor(name: &str) -> bool {
    name.strip_prefix("policy.").is_some_and(|rest| {
        rest.starts_with(|c: char| c.is_ascii_digit()) || rest == "obs_shift" || rest == "obs_scale"
    })
}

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
    /// PolicyUpdates refused (undecodable, unknown tensors, wrong shapes, old versions).
    pub bad_updates: u64,
    /// Version of the weights in use at the end.
    pub policy_version: u64,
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
        let ok = v1::PolicyUpdate::decode(r.payload.as_slice())
            .ok()
            .filter(|u| u.version > self.report.policy_version)
            .and_then(|u| {
                crate::policy::apply_policy(self.algo.as_mut(), &u.safetensors).ok()?;
                Some(u.version)
            });
        match ok {
            Some(v) => {
                self.report.policy_version = v;
                self.report.policy_updates += 1;
            }
            None => self.report.bad_updates += 1,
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
        settings: ActorSettings,
    ) -> Result<Self, OnlineError> {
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
            stop,
            thread,
            _subs: vec![obs_sub, policy_sub],
        })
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

    #[test]
    fn only_policy_layers_travel() {
        assert!(is_policy_tensor("policy.0.weight"));
        assert!(is_policy_tensor("policy.3.bias"));
        assert!(is_policy_tensor("policy.obs_shift"));
        assert!(is_policy_tensor("policy.obs_scale"));
        assert!(!is_policy_tensor("policy.obs_other"));
        assert!(!is_policy_tensor("policy.adam_m"));
        assert!(!is_policy_tensor("policy_target.0.weight"));
        assert!(!is_policy_tensor("q1.0.weight"));
    }
}
