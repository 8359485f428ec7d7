//! The session's view of its vehicles: who announced what (the descriptor handshake), who is
//! alive (heartbeats), what each reported (figures from the wire), and the worker processes it
//! starts, watches and restarts.
//!
//! A vehicle is *lost* when nothing at all was heard from it for `lost_after_ms`, or when its
//! worker process exited before its step quota was done. The session then closes the lost
//! vehicle's open episode on its behalf (an EpisodeEvent END on the vehicle's `episode` key,
//! `truncated = true`, `reason = "vehicle_lost"`, after its process is reaped, so nothing of
//! the vehicle can follow it on the wire), and a worker is started again with the steps it
//! still owes; it numbers its messages from 0 again, which the assembler takes as a new stream.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use hdsac_dataset::Dims;
use hdsac_ingest::decode::DecodeError;
use hdsac_ingest::{DecoderRegistry, StreamMessage};
use hdsac_schemas::limits::Refusals;
use hdsac_schemas::{SCHEMA_ENCODING_PROTOBUF, Topic, VehicleId, v1};
use hdsac_sim::rollout::EpisodeStats;

use crate::config::FleetConfig;
use crate::convert::{self, ROLE_VEHICLE, VehicleCounters};
use crate::error::OnlineError;
use crate::net::{ProtoPublisher, Received, now_ns, subscribe_into};
use crate::vehicle::VehicleReport;

/// What a worker process is started with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WorkerSpec {
    pub vehicle: VehicleId,
    /// Steps it still owes (its quota less what it reported before a restart).
    pub steps: u64,
    /// Scenario index of its first episode (where it left the cycle).
    pub first_episode: u64,
    /// Endpoints of the session to connect to.
    pub connect: Vec<String>,
    /// 0 for the first start, then 1, 2, ... for restarts.
    pub incarnation: u32,
}

/// Starts worker processes: the command of one (the binary knows its own command line), and
/// where its output goes. Any `Fn(&WorkerSpec) -> Command + Sync` is one (its output unknown);
/// [`crate::workers::LoggedLauncher`] names each worker's log.
pub trait Launch: Sync {
    /// The command of the worker `spec` describes.
    fn command(&self, spec: &WorkerSpec) -> Command;
    /// The file the worker's stdout and stderr go to, for errors and reports to point at.
    fn log(&self, _vehicle: &VehicleId) -> Option<PathBuf> {
        None
    }
}

impl<F: Fn(&WorkerSpec) -> Command + Sync> Launch for F {
    fn command(&self, spec: &WorkerSpec) -> Command {
        self(spec)
    }
}

/// Builds the command of one worker process (see [`Launch`]).
pub type WorkerLauncher<'a> = dyn Launch + 'a;

/// Sizes a vehicle announced, as dims (a descriptor the decoders let through is within
/// [`hdsac_schemas::limits`]).
#[must_use]
pub fn descriptor_dims(d: &v1::StreamDescriptor) -> Dims {
    Dims {
        obs: usize::try_from(d.obs_dim).unwrap_or(usize::MAX),
        action: usize::try_from(d.action_dim).unwrap_or(usize::MAX),
    }
}

/// One time a vehicle was lost.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Loss {
    /// Seconds into the session.
    pub at_seconds: f64,
    /// Steps it had reported by then (all its runs).
    pub at_steps: u64,
    /// `heartbeat timeout` or `process exited (...)`.
    pub reason: String,
    /// The episode the session closed as truncated, if one was open.
    pub closed_episode: Option<u64>,
    /// A worker was started again.
    pub restarted: bool,
}

/// A vehicle's part of the session.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct VehicleSummary {
    pub vehicle_id: String,
    pub obs_layout: String,
    /// Step reports received (all its runs).
    pub steps: u64,
    pub human_steps: u64,
    pub watchdog_stops: u64,
    /// Refused actions, from its heartbeats' counters (all its runs).
    pub stale_actions: u64,
    pub invalid_actions: u64,
    /// Messages from or for it refused at the wire's limits (`hdsac_schemas::limits`): its
    /// heartbeats by the session, its step reports by the learner, its PolicyUpdates by its
    /// actor.
    pub refused: Refusals,
    pub episodes_finished: u64,
    pub restarts: u32,
    pub losses: Vec<Loss>,
    /// The session stopped trying (restarts used up, or a wrong descriptor after a restart).
    pub given_up: Option<String>,
    /// Where a worker's output went (workers of a launcher that says so).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log: Option<PathBuf>,
}

/// The vehicles of a session.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct FleetReport {
    /// `embedded`, `workers` or `external`.
    pub mode: String,
    pub vehicles: Vec<VehicleSummary>,
}

impl FleetReport {
    /// Every loss of every vehicle.
    #[must_use]
    pub fn losses(&self) -> usize {
        self.vehicles.iter().map(|v| v.losses.len()).sum()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Started (or restarted), no descriptor heard yet.
    Waiting,
    Alive,
    /// Lost and not coming back by our doing (outside vehicle; may reappear).
    Lost,
    /// Quota done and process exited, or given up.
    Done,
}

/// What the session knows of one vehicle.
struct Tracked {
    id: VehicleId,
    phase: Phase,
    since: Instant,
    last_heard: Option<Instant>,
    descriptor: Option<v1::StreamDescriptor>,
    /// Episode open on the wire: (episode id, next step, last episode-topic sequence).
    open: Option<(u64, u32, u64)>,
    episode_seq: Option<u64>,
    episodes_started: u64,
    first_episode: u64,
    quota: Option<u64>,
    child: Option<Child>,
    counters_before: VehicleCounters,
    counters: VehicleCounters,
    summary: VehicleSummary,
}

/// The session's watch over its vehicles.
pub(crate) struct Fleet {
    cfg: FleetConfig,
    mode: &'static str,
    vehicles: Vec<Tracked>,
    index: BTreeMap<VehicleId, usize>,
    rx: Receiver<Received>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    /// The decoders the learner and ingest use: one bound on what a vehicle sends.
    registry: DecoderRegistry,
    episode_pubs: Vec<ProtoPublisher<v1::EpisodeEvent>>,
    connect: Vec<String>,
    started: Instant,
    /// First and last step report heard: the drive's wall time.
    drive: Option<(Instant, Instant)>,
    /// The aggregate the session reports for vehicles that are not in this process.
    pub(crate) report: VehicleReport,
}

impl Fleet {
    /// Watches `ids` on `session`; `quotas` (workers only) split the session's steps.
    pub(crate) fn new(
        session: &zenoh::Session,
        cfg: &FleetConfig,
        mode: &'static str,
        ids: &[VehicleId],
        quotas: Option<Vec<u64>>,
        connect: Vec<String>,
    ) -> Result<Self, OnlineError> {
        let (tx, rx) = mpsc::channel();
        let mut subs = Vec::new();
        let mut episode_pubs = Vec::new();
        for v in ids {
            for t in [Topic::Heartbeat, Topic::Step, Topic::Episode, Topic::Obs] {
                subs.push(subscribe_into(session, t.key_expr(v), tx.clone())?);
            }
            episode_pubs.push(ProtoPublisher::new(session, Topic::Episode.key_expr(v))?);
        }
        let now = Instant::now();
        let vehicles = ids
            .iter()
            .enumerate()
            .map(|(i, id)| Tracked {
                id: id.clone(),
                phase: Phase::Waiting,
                since: now,
                last_heard: None,
                descriptor: None,
                open: None,
                episode_seq: None,
                episodes_started: 0,
                first_episode: i as u64,
                quota: quotas.as_ref().and_then(|q| q.get(i).copied()),
                child: None,
                counters_before: VehicleCounters::default(),
                counters: VehicleCounters::default(),
                summary: VehicleSummary {
                    vehicle_id: id.to_string(),
                    ..VehicleSummary::default()
                },
            })
            .collect();
        Ok(Self {
            cfg: cfg.clone(),
            mode,
            index: ids
                .iter()
                .enumerate()
                .map(|(i, v)| (v.clone(), i))
                .collect(),
            vehicles,
            rx,
            _subs: subs,
            registry: DecoderRegistry::hdsac(),
            episode_pubs,
            connect,
            started: now,
            drive: None,
            report: VehicleReport::default(),
        })
    }

    /// Starts each worker's scenario cycle `before(id)` episodes further on (a resumed session:
    /// the episodes it drove earlier).
    pub(crate) fn continue_scenario_cycles(&mut self, before: impl Fn(&VehicleId) -> u64) {
        for t in &mut self.vehicles {
            t.first_episode += before(&t.id);
        }
    }

    /// Steps reported by all vehicles.
    pub(crate) fn steps(&self) -> u64 {
        self.vehicles.iter().map(|t| t.summary.steps).sum()
    }

    /// Starts worker `i` with what it still owes.
    fn spawn(&mut self, i: usize, launcher: &WorkerLauncher<'_>) -> Result<(), OnlineError> {
        let connect = self.connect.clone();
        let Some(t) = self.vehicles.get_mut(i) else {
            return Ok(());
        };
        let spec = WorkerSpec {
            vehicle: t.id.clone(),
            steps: t.quota.unwrap_or(u64::MAX).saturating_sub(t.summary.steps),
            first_episode: t.first_episode + t.episodes_started,
            connect,
            incarnation: t.summary.restarts,
        };
        t.summary.log = launcher.log(&t.id);
        let child = launcher
            .command(&spec)
            .spawn()
            .map_err(|source| OnlineError::Io {
                path: format!("worker {}", t.id).into(),
                source,
            })?;
        t.child = Some(child);
        t.phase = Phase::Waiting;
        t.since = Instant::now();
        t.descriptor = None;
        Ok(())
    }

    /// Starts every worker.
    pub(crate) fn spawn_all(&mut self, launcher: &WorkerLauncher<'_>) -> Result<(), OnlineError> {
        for i in 0..self.vehicles.len() {
            self.spawn(i, launcher)?;
        }
        Ok(())
    }

    /// Takes in what arrived.
    pub(crate) fn drain(&mut self) {
        while let Ok(r) = self.rx.try_recv() {
            self.take(&r);
        }
    }

    /// Waits up to `d` for the next message and takes it in (and what else arrived).
    pub(crate) fn wait(&mut self, d: Duration) {
        if let Ok(r) = self.rx.recv_timeout(d) {
            self.take(&r);
        }
        self.drain();
    }

    fn take(&mut self, r: &Received) {
        let Some((id, topic)) = Topic::parse(&r.key) else {
            return;
        };
        let Some(&i) = self.index.get(&id) else {
            return;
        };
        let Some(t) = self.vehicles.get_mut(i) else {
            return;
        };
        let now = Instant::now();
        if topic == Topic::Obs {
            t.last_heard = Some(now);
            return;
        }
        let msg =
            match self
                .registry
                .decode(SCHEMA_ENCODING_PROTOBUF, topic.message_name(), &r.payload)
            {
                Ok(Some(m)) => m,
                Err(DecodeError::Refused { error, .. }) => {
                    // The session counts the heartbeats it refuses; step reports refused so are
                    // the learner's to count (it reads them too), so nothing counts twice.
                    if topic == Topic::Heartbeat && t.summary.refused.count(&error) {
                        tracing::warn!(
                            vehicle = %t.id,
                            "session refused a heartbeat: {error} (further {} of this vehicle are \
                             only counted)",
                            error.kind().name()
                        );
                    }
                    return;
                }
                Ok(None) | Err(DecodeError::Malformed { .. }) => return,
            };
        match msg {
            StreamMessage::Heartbeat(hb) => {
                if hb.role != ROLE_VEHICLE {
                    return;
                }
                t.last_heard = Some(now);
                if t.descriptor.is_none()
                    && let Some(d) = hb.descriptor
                {
                    t.summary.obs_layout.clone_from(&d.obs_layout);
                    t.descriptor = Some(d);
                }
                if t.phase == Phase::Lost && t.child.is_none() {
                    // An outside vehicle is back.
                    t.phase = Phase::Waiting;
                }
                t.counters = VehicleCounters {
                    steps: hb.steps,
                    stale_actions: hb.stale_actions,
                    invalid_actions: hb.invalid_actions,
                    watchdog_stops: hb.watchdog_stops,
                };
                t.summary.stale_actions = t.counters_before.stale_actions + hb.stale_actions;
                t.summary.invalid_actions = t.counters_before.invalid_actions + hb.invalid_actions;
            }
            StreamMessage::Step(s) => {
                t.last_heard = Some(now);
                self.drive = Some(self.drive.map_or((now, now), |(first, _)| (first, now)));
                let h = s.header.unwrap_or_default();
                let ends = s.terminated || s.truncated;
                t.open = (!ends).then_some((
                    h.episode_id,
                    h.step.saturating_add(1),
                    t.episode_seq.unwrap_or(0),
                ));
                t.summary.steps += 1;
                t.summary.human_steps += u64::from(s.takeover);
                t.summary.watchdog_stops += u64::from(s.watchdog_stop);
                let rep = &mut self.report;
                rep.steps += 1;
                rep.human_steps += u64::from(s.takeover);
                rep.takeovers += u64::from(s.takeover_start);
                rep.watchdog_stops += u64::from(s.watchdog_stop);
                rep.total_cost += f64::from(s.cost);
                rep.total_reward += f64::from(s.reward);
            }
            StreamMessage::Episode(e) => {
                let h = e.header.unwrap_or_default();
                t.episode_seq = Some(h.sequence);
                if e.kind == v1::episode_event::Kind::Start as i32 {
                    t.last_heard = Some(now);
                    t.episodes_started += 1;
                    t.open = Some((h.episode_id, 0, h.sequence));
                } else if e.kind == v1::episode_event::Kind::End as i32 {
                    if t.open.is_some_and(|(ep, _, _)| ep == h.episode_id) {
                        t.open = None;
                    }
                    if e.reason.is_empty() {
                        t.summary.episodes_finished += 1;
                        let o = e.outcome.unwrap_or_default();
                        self.report.episodes.push(EpisodeStats {
                            seed: e.seed,
                            success: o.success,
                            out_of_road: o.out_of_road,
                            truncated: e.truncated,
                            episodic_return: f64::from(e.total_reward),
                            episodic_cost: f64::from(e.total_cost),
                            episode_length: e.steps,
                            route_completion: f64::from(o.route_completion),
                            ..EpisodeStats::default()
                        });
                    }
                }
            }
            StreamMessage::Observation(_) => {}
        }
    }

    /// Adds what the learner and the actors refused of each vehicle to its summary.
    pub(crate) fn add_refusals(&mut self, of: impl Fn(&str) -> Refusals) {
        for t in &mut self.vehicles {
            t.summary.refused.add(&of(t.id.as_str()));
        }
    }

    /// Waits until every vehicle not done has announced its descriptor; all must announce the
    /// same sizes, which are returned with the first one's layout.
    pub(crate) fn handshake(
        &mut self,
        stop_early: &mut dyn FnMut(&mut Self) -> Result<(), OnlineError>,
    ) -> Result<v1::StreamDescriptor, OnlineError> {
        let until = Instant::now() + Duration::from_millis(self.cfg.handshake_timeout_ms);
        loop {
            self.drain();
            stop_early(self)?;
            let missing: Vec<String> = self
                .vehicles
                .iter()
                .filter(|t| t.descriptor.is_none())
                .map(|t| t.id.to_string())
                .collect();
            if missing.is_empty() {
                break;
            }
            if Instant::now() >= until {
                let logs: String = self
                    .vehicles
                    .iter()
                    .filter(|t| t.descriptor.is_none())
                    .map(|t| crate::workers::log_suffix(t.summary.log.as_deref()))
                    .collect();
                return Err(OnlineError::Handshake(format!(
                    "no heartbeat with a stream descriptor from {} within {} ms{}",
                    missing.join(", "),
                    self.cfg.handshake_timeout_ms,
                    logs
                )));
            }
            self.wait(Duration::from_millis(20));
        }
        let mut first: Option<(String, v1::StreamDescriptor)> = None;
        for t in &mut self.vehicles {
            let Some(d) = t.descriptor.clone() else {
                continue;
            };
            t.phase = Phase::Alive;
            match &first {
                None => first = Some((t.id.to_string(), d)),
                Some((id0, d0)) if descriptor_dims(d0) != descriptor_dims(&d) => {
                    return Err(OnlineError::Handshake(format!(
                        "vehicles announce different sizes: {id0} obs {} action {}, {} obs {} \
                         action {}; one learner needs one size",
                        d0.obs_dim, d0.action_dim, t.id, d.obs_dim, d.action_dim
                    )));
                }
                Some(_) => {}
            }
        }
        first
            .map(|(_, d)| d)
            .ok_or_else(|| OnlineError::Handshake("no vehicle to drive".into()))
    }

    /// Fails when a worker exited before announcing itself (a bad command or config).
    pub(crate) fn check_workers_started(&mut self) -> Result<(), OnlineError> {
        for t in &mut self.vehicles {
            if t.descriptor.is_some() {
                continue;
            }
            if let Some(c) = t.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                let log = crate::workers::log_suffix(t.summary.log.as_deref());
                return Err(OnlineError::Handshake(format!(
                    "worker {} exited ({status}) before announcing itself{log}",
                    t.id
                )));
            }
        }
        Ok(())
    }

    /// Finds lost vehicles, closes their episodes, restarts workers. Returns whether the
    /// fleet is done: every worker finished (or given up), or for outside vehicles, the
    /// session's steps are reached.
    pub(crate) fn supervise(
        &mut self,
        session_dims: Dims,
        launcher: Option<&WorkerLauncher<'_>>,
        total_steps: u64,
    ) -> Result<bool, OnlineError> {
        let lost_after = Duration::from_millis(self.cfg.lost_after_ms);
        let handshake = Duration::from_millis(self.cfg.handshake_timeout_ms);
        for i in 0..self.vehicles.len() {
            let Some(t) = self.vehicles.get_mut(i) else {
                continue;
            };
            let exited = match t.child.as_mut().map(Child::try_wait) {
                Some(Ok(Some(status))) => Some(status),
                _ => None,
            };
            let owes = t.quota.is_some_and(|q| t.summary.steps < q);
            if exited.is_some() && !owes {
                t.child = None;
                t.phase = Phase::Done;
                continue;
            }
            if t.phase == Phase::Waiting
                && let Some(d) = t.descriptor.clone()
            {
                if descriptor_dims(&d) == session_dims {
                    t.phase = Phase::Alive;
                } else {
                    let why = format!(
                        "announced obs {} action {} after a restart, the session runs obs {} \
                         action {}",
                        d.obs_dim, d.action_dim, session_dims.obs, session_dims.action
                    );
                    self.give_up(i, why);
                    continue;
                }
            }
            let Some(t) = self.vehicles.get(i) else {
                continue;
            };
            let silent = match t.phase {
                Phase::Alive => t.last_heard.is_none_or(|h| h.elapsed() > lost_after),
                Phase::Waiting => t.child.is_some() && t.since.elapsed() > handshake,
                Phase::Lost | Phase::Done => false,
            };
            // A worker that did its quota is only waited for (its exit ends it).
            let silent = silent && (owes || t.quota.is_none());
            let reason = match (exited, silent) {
                (Some(status), _) => format!("process exited ({status})"),
                (None, true) => "heartbeat timeout".to_owned(),
                (None, false) => continue,
            };
            self.lose(i, reason, launcher)?;
        }
        let done = if launcher.is_some() {
            self.vehicles.iter().all(|t| t.phase == Phase::Done)
        } else {
            self.steps() >= total_steps
                || (self.vehicles.iter().all(|t| t.phase == Phase::Lost)
                    && self.vehicles.iter().all(|t| t.since.elapsed() > handshake))
        };
        Ok(done)
    }

    fn give_up(&mut self, i: usize, why: String) {
        if let Some(t) = self.vehicles.get_mut(i) {
            if let Some(mut c) = t.child.take() {
                // Already gone or killed now; either way it is reaped.
                let _ = c.kill();
                let _ = c.wait();
            }
            t.phase = Phase::Done;
            t.summary.given_up = Some(why);
        }
    }

    /// Vehicle `i` is lost: reap its process, close its open episode, restart a worker.
    fn lose(
        &mut self,
        i: usize,
        reason: String,
        launcher: Option<&WorkerLauncher<'_>>,
    ) -> Result<(), OnlineError> {
        let at_seconds = self.started.elapsed().as_secs_f64();
        let Some(t) = self.vehicles.get_mut(i) else {
            return Ok(());
        };
        if let Some(mut c) = t.child.take() {
            // A hung process is killed; a dead one is only reaped.
            let _ = c.kill();
            let _ = c.wait();
        }
        // What was in flight from it arrives now or never.
        let quiet = Instant::now() + Duration::from_millis(200);
        while let Some(left) = quiet.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok(r) => self.take(&r),
                Err(_) => break,
            }
        }
        let Some(t) = self.vehicles.get_mut(i) else {
            return Ok(());
        };
        let closed_episode = t.open.take().map(|(episode, step, _)| (episode, step));
        if let Some((episode, step)) = closed_episode
            && let Some(publisher) = self.episode_pubs.get(i)
        {
            let sequence = t.episode_seq.map_or(0, |s| s + 1);
            t.episode_seq = Some(sequence);
            publisher.put(&v1::EpisodeEvent {
                header: Some(v1::Header {
                    vehicle_id: t.id.to_string(),
                    sequence,
                    stamp_ns: now_ns(),
                    episode_id: episode,
                    step,
                }),
                kind: v1::episode_event::Kind::End as i32,
                steps: step,
                truncated: true,
                reason: convert::REASON_VEHICLE_LOST.into(),
                ..Default::default()
            })?;
        }
        // Its counters start again with its next run.
        let c = t.counters;
        t.counters_before.stale_actions += c.stale_actions;
        t.counters_before.invalid_actions += c.invalid_actions;
        t.counters = VehicleCounters::default();
        t.descriptor = None;
        t.last_heard = None;
        t.since = Instant::now();
        let restart = launcher.is_some() && t.summary.restarts < self.cfg.max_restarts;
        t.summary.losses.push(Loss {
            at_seconds,
            at_steps: t.summary.steps,
            reason,
            closed_episode: closed_episode.map(|(e, _)| e),
            restarted: restart,
        });
        match launcher {
            Some(l) if restart => {
                t.summary.restarts += 1;
                self.spawn(i, l)?;
            }
            Some(_) => {
                let why = format!("lost {} times", t.summary.losses.len());
                self.give_up(i, why);
            }
            None => t.phase = Phase::Lost,
        }
        Ok(())
    }

    /// Ends what is still running (on an error or at the end): workers are asked to stop
    /// (SIGTERM: they close their episode), and killed when they do not within `grace`.
    pub(crate) fn shutdown(&mut self, grace: Duration) {
        for t in &mut self.vehicles {
            if let Some(c) = t.child.as_mut() {
                terminate(c);
            }
        }
        let until = Instant::now() + grace;
        for t in &mut self.vehicles {
            if let Some(mut c) = t.child.take() {
                while Instant::now() < until && matches!(c.try_wait(), Ok(None)) {
                    std::thread::sleep(Duration::from_millis(20));
                }
                // Gone already, or killed now; reaped either way.
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        self.drain();
    }

    /// The per-vehicle figures.
    pub(crate) fn summary(&self) -> FleetReport {
        FleetReport {
            mode: self.mode.to_owned(),
            vehicles: self.vehicles.iter().map(|t| t.summary.clone()).collect(),
        }
    }

    /// The aggregate report, with the refusal counters of the heartbeats folded in.
    pub(crate) fn aggregate(&self) -> VehicleReport {
        let mut r = self.report.clone();
        r.stale_actions = self.vehicles.iter().map(|t| t.summary.stale_actions).sum();
        r.invalid_actions = self
            .vehicles
            .iter()
            .map(|t| t.summary.invalid_actions)
            .sum();
        r.wall_seconds = self
            .drive
            .map_or(0.0, |(first, last)| (last - first).as_secs_f64());
        r
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        // Never leave a worker behind.
        for t in &mut self.vehicles {
            if let Some(mut c) = t.child.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// Asks a child process to stop (SIGTERM on Unix; killed elsewhere).
pub fn terminate(child: &mut Child) {
    #[cfg(unix)]
    {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        if let Ok(pid) = i32::try_from(child.id()) {
            // It may have exited already: nothing to stop then.
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
        }
    }
    #[cfg(not(unix))]
    {
        let _ = child.kill();
    }
}

/// Makes this process receive SIGTERM when the process that started it dies (Linux), so a
/// worker never outlives its session; returns whether that is in place.
#[must_use]
pub fn stop_with_parent(parent: u32) -> bool {
    #[cfg(target_os = "linux")]
    {
        use nix::sys::signal::Signal;
        if nix::sys::prctl::set_pdeathsig(Signal::SIGTERM).is_err() {
            return false;
        }
        // The parent may have died before the call: then nobody would send the signal.
        u32::try_from(nix::unistd::getppid().as_raw()).is_ok_and(|p| p == parent)
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = parent;
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::NetConfig;
    use prost::Message;

    fn fleet(session: &zenoh::Session) -> Fleet {
        let ids = [VehicleId::new("v1").unwrap()];
        Fleet::new(
            session,
            &FleetConfig::default(),
            "external",
            &ids,
            None,
            Vec::new(),
        )
        .unwrap()
    }

    fn heartbeat(obs_dim: u32, action_dim: u32) -> Received {
        let hb = v1::Heartbeat {
            header: Some(v1::Header {
                vehicle_id: "v1".into(),
                ..Default::default()
            }),
            role: ROLE_VEHICLE.into(),
            descriptor: Some(v1::StreamDescriptor {
                obs_dim,
                action_dim,
                obs_layout: "x".into(),
            }),
            ..Default::default()
        };
        Received {
            key: "hdsac/v1/v1/heartbeat".into(),
            payload: hb.encode_to_vec(),
        }
    }

    /// Issue 22's probes at the session's end of the wire: a descriptor of 4e9, 0 or an
    /// action of 0 was taken as the vehicle's and the networks built for it (an abort, a
    /// panic, a session that learned nothing). Now each is refused and counted, and the
    /// vehicle's genuine descriptor is the one taken.
    #[test]
    fn descriptors_outside_the_limits_are_refused_and_counted() {
        let session = crate::net::open(&NetConfig {
            listen: Vec::new(),
            ..NetConfig::default()
        })
        .unwrap();
        let mut f = fleet(&session);
        for (o, a) in [(4_000_000_000, 2), (0, 2), (259, 0), (259, 17)] {
            f.take(&heartbeat(o, a));
        }
        let t = &f.vehicles[0];
        assert_eq!(t.descriptor, None);
        assert_eq!(t.last_heard, None, "a refused heartbeat is no sign of life");
        assert_eq!(t.summary.refused.invalid_descriptors, 4);
        f.take(&heartbeat(259, 2));
        let d = f.vehicles[0].descriptor.clone().unwrap();
        assert_eq!(
            descriptor_dims(&d),
            Dims {
                obs: 259,
                action: 2
            }
        );
        assert_eq!(f.summary().vehicles[0].refused.total(), 4);
    }

    /// Fuzzing the session's entry point: arbitrary bytes and field values on each key it
    /// reads never panic, and a descriptor it takes is always within the limits.
    mod fuzz {
        use super::*;
        use hdsac_schemas::limits::{MAX_ACTION_DIM, MAX_OBS_DIM};
        use proptest::prelude::*;

        fn session() -> &'static zenoh::Session {
            static SESSION: std::sync::OnceLock<zenoh::Session> = std::sync::OnceLock::new();
            SESSION.get_or_init(|| {
                crate::net::open(&NetConfig {
                    listen: Vec::new(),
                    ..NetConfig::default()
                })
                .unwrap()
            })
        }

        fn received() -> impl Strategy<Value = Received> {
            let key = prop_oneof![
                Just("hdsac/v1/v1/heartbeat"),
                Just("hdsac/v1/v1/step"),
                Just("hdsac/v1/v1/episode"),
                Just("hdsac/v1/v1/obs"),
                Just("hdsac/v1/v2/step"),
            ];
            let payload = prop_oneof![
                prop::collection::vec(any::<u8>(), 0..96),
                (any::<u32>(), any::<u32>()).prop_map(|(o, a)| heartbeat(o, a).payload),
                (0..5000u32, 0..20u32).prop_map(|(o, a)| heartbeat(o, a).payload),
                (any::<u64>(), any::<u32>(), any::<f32>(), any::<bool>()).prop_map(
                    |(sequence, step, cost, terminated)| {
                        v1::StepReport {
                            header: Some(v1::Header {
                                vehicle_id: "v1".into(),
                                sequence,
                                step,
                                ..Default::default()
                            }),
                            cost,
                            terminated,
                            ..Default::default()
                        }
                        .encode_to_vec()
                    }
                ),
                (any::<u64>(), 0..4i32).prop_map(|(episode_id, kind)| {
                    v1::EpisodeEvent {
                        header: Some(v1::Header {
                            vehicle_id: "v1".into(),
                            episode_id,
                            ..Default::default()
                        }),
                        kind,
                        ..Default::default()
                    }
                    .encode_to_vec()
                }),
            ];
            (key, payload).prop_map(|(key, payload)| Received {
                key: key.into(),
                payload,
            })
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

            #[test]
            fn a_taken_descriptor_is_within_the_limits(
                msgs in prop::collection::vec(received(), 0..24),
            ) {
                let mut f = fleet(session());
                for r in &msgs {
                    f.take(r);
                    if let Some(d) = &f.vehicles[0].descriptor {
                        prop_assert!((1..=MAX_OBS_DIM).contains(&d.obs_dim));
                        prop_assert!((1..=MAX_ACTION_DIM).contains(&d.action_dim));
                    }
                }
                prop_assert!(f.steps() <= msgs.len() as u64);
            }
        }
    }
}
