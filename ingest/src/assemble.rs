//! The transition assembler: a stream of hdsac messages in, transitions out.
//!
//! Shared by ingest (messages from MCAP) and the live session (messages from zenoh): push
//! messages as they come, pop the transitions completed so far.
//!
//! Transition t of a (vehicle, episode) is built from StepReport t: `obs` is the previous
//! report's next observation (or the episode's Observation message at that step), `next_obs`
//! is this report's. Step reports of each vehicle are put back in `header.sequence` order
//! within a bounded window; a missing sequence number ends the chain and is reported, never
//! bridged with a guessed observation.
//!
//! A vehicle that restarts (a new process) numbers its messages from 0 again: a step report
//! with sequence 0 of an episode not seen before, from a vehicle already heard, starts a new
//! stream of that vehicle (what was held for reordering is released first, the open chain is
//! dropped, the restart is counted). An episode's End event closes its chain too, so a lost
//! vehicle's episode closed by the session (`reason = "vehicle_lost"`) never joins anything
//! that comes later.
//!
//! Nothing a peer sends moves a stream further than the wire's limits allow
//! ([`hdsac_schemas::limits`]): a report more than [`limits::SEQUENCE_WINDOW`] from its
//! stream's next sequence number is refused and counted for its vehicle
//! ([`AssemblyReport::refused`]), never held, and the stream stays where it was; only
//! [`RESYNC_RUN`] such reports numbered one after the other (a vehicle back from a long outage)
//! start the stream again there, as a gap. Until a restarted stream has [`RESYNC_RUN`] reports,
//! a report of the numbering before the restart takes the stream back, so a forged restart
//! costs a gap, not the vehicle. Sizes are bounded the same way before dims are learned.

use std::collections::{BTreeMap, HashMap};

use hdsac_dataset::{Dims, TransitionColumns, TransitionRow};
use hdsac_schemas::limits::{self, LimitError, RESYNC_RUN, Refusals};
use hdsac_schemas::{VehicleId, v1};

use crate::decode::StreamMessage;

/// Assembler settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AssemblerConfig {
    /// Expected vector sizes; `None` learns them from the first Heartbeat or StepReport.
    pub dims: Option<Dims>,
    /// Step reports held back per vehicle while waiting for a missing sequence number.
    pub reorder_window: usize,
}

impl Default for AssemblerConfig {
    fn default() -> Self {
        Self {
            dims: None,
            reorder_window: 64,
        }
    }
}

/// A hole in a vehicle's step-report sequence.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Gap {
    pub vehicle_id: String,
    pub expected_sequence: u64,
    pub resumed_sequence: u64,
}

/// Per-episode figures, for inspect and provenance.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct EpisodeStat {
    pub vehicle_id: String,
    pub episode_id: u64,
    pub transitions: u64,
    pub human_transitions: u64,
    pub takeover_starts: u64,
    pub total_reward: f64,
    pub total_cost: f64,
    /// Known once the episode ended (terminal report or end event).
    pub success: Option<bool>,
    pub crashed: Option<bool>,
    pub out_of_road: Option<bool>,
    /// From the End event: the episode was cut rather than ended by a terminal state.
    pub truncated: Option<bool>,
    /// From the End event, when it says why the episode was cut (`stopped`, `vehicle_lost`,
    /// `session_end`).
    #[serde(skip_serializing_if = "String::is_empty")]
    pub end_reason: String,
    pub first_stamp_ns: i64,
    pub last_stamp_ns: i64,
}

/// At most this many gaps are listed; all are counted.
pub const MAX_LISTED_GAPS: usize = 200;

/// What the assembler did with what it was given.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct AssemblyReport {
    pub transitions: u64,
    pub observations: u64,
    pub step_reports: u64,
    /// Messages refused at the boundary, by reason.
    pub rejected: BTreeMap<String, u64>,
    pub gap_count: u64,
    pub gaps: Vec<Gap>,
    /// Step reports older than the chain (after a gap was declared) or repeated.
    pub late_or_duplicate: u64,
    /// Step reports whose observation was never seen (episode start without Observation, or
    /// the first report after a gap): used only for their next observation.
    pub missing_obs: u64,
    /// Episodes, keyed "vehicle/episode".
    pub episodes: BTreeMap<String, EpisodeStat>,
    /// Vehicles heard starting again at sequence 0 (a restarted process).
    pub restarts: u64,
    /// Messages refused at the wire's limits, by vehicle (also in `rejected`, by kind): here
    /// and by the decoders in front ([`Assembler::refuse`]).
    pub refused: BTreeMap<String, Refusals>,
}

impl AssemblyReport {
    fn reject(&mut self, reason: &str) {
        *self.rejected.entry(reason.to_owned()).or_insert(0) += 1;
    }

    /// Total of all rejected messages.
    #[must_use]
    pub fn rejected_total(&self) -> u64 {
        self.rejected.values().sum()
    }
}

struct Chain {
    episode_id: u64,
    /// Step at which `obs` was observed.
    obs_step: u32,
    obs: Vec<f32>,
}

#[derive(Default)]
struct VehicleState {
    next_sequence: Option<u64>,
    pending: BTreeMap<u64, v1::StepReport>,
    chain: Option<Chain>,
    /// Episode of the last report and its key in `AssemblyReport::episodes`.
    stat_key: Option<(u64, String)>,
    /// Observation messages the chain may still need, by (episode, step).
    observations: BTreeMap<(u64, u32), Vec<f32>>,
    /// Reports outside the sequence window numbered one after the other so far: (the number
    /// the run continues with, its length).
    outside: Option<(u64, u64)>,
    /// After a restart, until the new stream has [`RESYNC_RUN`] reports: (the next number of
    /// the stream before it, reports of the new one so far). A report of the earlier numbering
    /// then takes the stream back at once: one forged restart must not shut the vehicle out.
    restarted_from: Option<(u64, u64)>,
}

/// Streaming transition assembler.
pub struct Assembler {
    config: AssemblerConfig,
    dims: Option<Dims>,
    source: String,
    vehicles: HashMap<String, VehicleState>,
    out: TransitionColumns,
    report: AssemblyReport,
}

impl std::fmt::Debug for Assembler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Assembler")
            .field("config", &self.config)
            .field("dims", &self.dims)
            .field("source", &self.source)
            .field("vehicles", &self.vehicles.len())
            .field("pending_rows", &self.out.len())
            .finish_non_exhaustive()
    }
}

fn finite(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn dim(n: u32) -> usize {
    usize::try_from(n).unwrap_or(usize::MAX)
}

impl Assembler {
    /// `source` fills the rows' source column (recording name, or "live").
    #[must_use]
    pub fn new(config: AssemblerConfig, source: &str) -> Self {
        Self {
            config,
            dims: config.dims,
            source: source.to_owned(),
            vehicles: HashMap::new(),
            out: TransitionColumns::new(config.dims.unwrap_or(Dims { obs: 0, action: 0 })),
            report: AssemblyReport::default(),
        }
    }

    /// Sizes in use (configured or learned).
    #[must_use]
    pub fn dims(&self) -> Option<Dims> {
        self.dims
    }

    #[must_use]
    pub fn report(&self) -> &AssemblyReport {
        &self.report
    }

    /// Transitions completed and not yet taken ([`Self::pop`]).
    #[must_use]
    pub fn pending_rows(&self) -> usize {
        self.out.len()
    }

    /// Takes the transitions completed so far.
    pub fn pop(&mut self) -> TransitionColumns {
        self.pop_reserving(0)
    }

    /// [`Self::pop`], leaving room for `rows` rows: a reader that takes batches of about
    /// that size spares the vectors their regrowth from empty every batch.
    pub fn pop_reserving(&mut self, rows: usize) -> TransitionColumns {
        let empty = TransitionColumns::with_capacity(self.out.dims(), rows);
        std::mem::replace(&mut self.out, empty)
    }

    /// [`Self::pop`] that fills `spare` (emptied first) with the next transitions: a reader
    /// that hands back the buffers it is done with allocates none in the long run.
    pub fn pop_into(&mut self, mut spare: TransitionColumns) -> TransitionColumns {
        spare.clear();
        spare.obs_dim = self.out.obs_dim;
        spare.action_dim = self.out.action_dim;
        std::mem::replace(&mut self.out, spare)
    }

    /// Feeds one message.
    pub fn push(&mut self, msg: StreamMessage) {
        // The decoders bound sizes already; these are for messages of any other source, so
        // learned dims stay within the limits whoever decoded them.
        let bounded = match &msg {
            StreamMessage::Observation(o) => limits::check_observation(o),
            StreamMessage::Step(r) => limits::check_step_report(r),
            StreamMessage::Episode(_) => Ok(()),
            StreamMessage::Heartbeat(h) => limits::check_heartbeat(h),
        };
        if let Err(e) = bounded {
            // Counted for a valid id only: a forged one must not grow the report.
            let id = msg
                .header()
                .map(|h| h.vehicle_id.as_str())
                .filter(|v| VehicleId::new(*v).is_ok())
                .unwrap_or("");
            self.refuse(id, &e);
            return;
        }
        match msg {
            StreamMessage::Observation(o) => self.observation(o),
            StreamMessage::Step(r) => self.step_report(r),
            StreamMessage::Episode(e) => self.episode_event(&e),
            StreamMessage::Heartbeat(h) => {
                if let (None, Some(d)) = (self.dims, h.descriptor) {
                    self.set_dims(Dims {
                        obs: dim(d.obs_dim),
                        action: dim(d.action_dim),
                    });
                }
            }
        }
    }

    /// Counts a message of `vehicle` refused at the wire's limits (here, or by a decoder in
    /// front), and logs the first of each kind per vehicle; the rest are only counted.
    pub fn refuse(&mut self, vehicle: &str, e: &LimitError) {
        self.report.reject(e.kind().name());
        let first = self
            .report
            .refused
            .entry(vehicle.to_owned())
            .or_default()
            .count(e);
        if first {
            tracing::warn!(
                vehicle,
                source = self.source.as_str(),
                "refused a message: {e} (further {} of this vehicle are only counted)",
                e.kind().name()
            );
        }
    }

    /// Releases everything held for reordering (end of stream), reporting the gaps.
    pub fn finish(&mut self) {
        let mut ids: Vec<String> = self.vehicles.keys().cloned().collect();
        ids.sort();
        for id in ids {
            while self.release(&id, true) {}
        }
    }

    fn set_dims(&mut self, dims: Dims) {
        self.dims = Some(dims);
        if self.out.is_empty() {
            self.out = TransitionColumns::new(dims);
        }
    }

    fn header_ok(&mut self, header: Option<&v1::Header>) -> bool {
        match header {
            None => {
                self.report.reject("missing_header");
                false
            }
            Some(h) if VehicleId::new(h.vehicle_id.as_str()).is_err() => {
                self.report.reject("bad_vehicle_id");
                false
            }
            Some(_) => true,
        }
    }

    fn observation(&mut self, o: v1::Observation) {
        if !self.header_ok(o.header.as_ref()) {
            return;
        }
        let Some(h) = o.header else { return };
        let obs_dim = match self.dims {
            Some(d) => d.obs,
            None => dim(o.dims),
        };
        if o.values.len() != dim(o.dims) || o.values.len() != obs_dim {
            self.report.reject("obs_wrong_length");
            return;
        }
        if !finite(&o.values) {
            self.report.reject("obs_not_finite");
            return;
        }
        self.report.observations += 1;
        let window = self.config.reorder_window;
        let state = self.vehicles.entry(h.vehicle_id).or_default();
        // The chain already holds this observation (previous report's next_obs).
        if let Some(c) = &state.chain
            && c.episode_id == h.episode_id
            && c.obs_step == h.step
        {
            return;
        }
        state.observations.insert((h.episode_id, h.step), o.values);
        // Bounded: a stream of observations with no reports must not grow without end.
        while state.observations.len() > window.saturating_mul(4).max(8) {
            state.observations.pop_first();
        }
    }

    fn step_report(&mut self, r: v1::StepReport) {
        if !self.header_ok(r.header.as_ref()) {
            return;
        }
        if self.dims.is_none() && !r.next_obs.is_empty() && !r.a_n.is_empty() {
            self.set_dims(Dims {
                obs: r.next_obs.len(),
                action: r.a_n.len(),
            });
        }
        let Some(dims) = self.dims else {
            self.report.reject("dims_unknown");
            return;
        };
        let reason = if r.next_obs.len() != dims.obs {
            Some("obs_wrong_length")
        } else if r.a_n.len() != dims.action
            || r.a_b.len() != dims.action
            || (r.has_human && r.a_h.len() != dims.action)
        {
            Some("action_wrong_length")
        } else if !finite(&r.next_obs) {
            Some("obs_not_finite")
        } else if !finite(&r.a_n)
            || !finite(&r.a_b)
            || (r.has_human && !finite(&r.a_h))
            || !r.reward.is_finite()
            || !r.cost.is_finite()
        {
            Some("step_not_finite")
        } else {
            None
        };
        if let Some(reason) = reason {
            // A refused report is a lost one: its sequence number becomes a gap.
            self.report.reject(reason);
            return;
        }
        let Some(h) = &r.header else { return };
        let seq = h.sequence;
        let id = h.vehicle_id.clone();
        let fresh_episode = !self
            .report
            .episodes
            .contains_key(&format!("{id}/{}", h.episode_id));
        // A restart (below) is a new stream: no window to be outside of.
        let new_stream = seq == 0 && fresh_episode;
        if !(new_stream || self.in_window(&id, seq)) {
            return;
        }
        self.report.step_reports += 1;
        let restarted = seq == 0
            && fresh_episode
            && self
                .vehicles
                .get(&id)
                .is_some_and(|s| s.next_sequence.is_some_and(|n| n > 0));
        if restarted {
            while self.release(&id, true) {}
            if let Some(s) = self.vehicles.get_mut(&id) {
                s.restarted_from = s.next_sequence.map(|n| (n, 0));
                s.next_sequence = None;
                s.chain = None;
                s.outside = None;
            }
            self.report.restarts += 1;
        }
        let state = self.vehicles.entry(id.clone()).or_default();
        let late = state.next_sequence.is_some_and(|next| seq < next);
        if late || state.pending.contains_key(&seq) {
            self.report.late_or_duplicate += 1;
            return;
        }
        state.pending.insert(seq, r);
        while self.release(&id, false) {}
    }

    /// Whether report `seq` of `id` may join the stream: within [`limits::SEQUENCE_WINDOW`] of
    /// its next number; or of the numbering before a restart not yet settled (the restart was
    /// none of the vehicle's: forged, or from a process that did not end); or the last of a
    /// [`RESYNC_RUN`] outside it (a vehicle back from a long outage). In the last two cases
    /// the stream goes on from `seq`, a gap. A refused one is counted and changes nothing but
    /// the run's count.
    fn in_window(&mut self, id: &str, seq: u64) -> bool {
        let Some(state) = self.vehicles.get_mut(id) else {
            return true;
        };
        let Some(next) = state.next_sequence else {
            return true;
        };
        let Err(e) = limits::check_sequence(next, seq) else {
            state.outside = None;
            if let Some((_, since)) = state.restarted_from.as_mut() {
                *since += 1;
                if *since >= RESYNC_RUN {
                    state.restarted_from = None;
                }
            }
            return true;
        };
        let back = state
            .restarted_from
            .filter(|&(before, _)| limits::check_sequence(before, seq).is_ok());
        if back.is_none() {
            let run = match state.outside {
                Some((continues, len)) if continues == seq => len + 1,
                _ => 1,
            };
            if run < RESYNC_RUN {
                state.outside = Some((seq.saturating_add(1), run));
                self.refuse(id, &e);
                return false;
            }
        }
        state.outside = None;
        state.restarted_from = None;
        // What was held joins first, then the stream goes on from here, its chain cut as at
        // any gap: from the numbering before the restart, or from where the stream got to.
        while self.release(id, true) {}
        let Some(state) = self.vehicles.get_mut(id) else {
            return true;
        };
        let expected = back
            .map(|(before, _)| before)
            .or(state.next_sequence)
            .unwrap_or(next);
        state.next_sequence = Some(seq);
        state.chain = None;
        self.report.gap_count += 1;
        if self.report.gaps.len() < MAX_LISTED_GAPS {
            self.report.gaps.push(Gap {
                vehicle_id: id.to_owned(),
                expected_sequence: expected,
                resumed_sequence: seq,
            });
        }
        true
    }

    /// Processes the next report of `id` if it is due; with `force` (or a full window) jumps
    /// over a missing sequence number. Returns whether it processed one.
    fn release(&mut self, id: &str, force: bool) -> bool {
        let window = self.config.reorder_window;
        let Some(state) = self.vehicles.get_mut(id) else {
            return false;
        };
        let Some((&first, head)) = state.pending.first_key_value() else {
            return false;
        };
        let next = match state.next_sequence {
            Some(n) => n,
            // The stream's first report: an episode start begins the chain at once; mid-episode
            // joins wait for the window so that earlier reports arriving late still count.
            None if force
                || state.pending.len() > window
                || head.header.as_ref().is_some_and(|h| h.step == 0) =>
            {
                first
            }
            None => return false,
        };
        if first != next {
            if !(force || state.pending.len() > window) {
                return false;
            }
            state.chain = None;
            self.report.gap_count += 1;
            if self.report.gaps.len() < MAX_LISTED_GAPS {
                self.report.gaps.push(Gap {
                    vehicle_id: id.to_owned(),
                    expected_sequence: next,
                    resumed_sequence: first,
                });
            }
        }
        let Some(r) = state.pending.remove(&first) else {
            return false;
        };
        state.next_sequence = Some(first.saturating_add(1));
        self.process(id, r);
        true
    }

    fn process(&mut self, id: &str, r: v1::StepReport) {
        let Some(state) = self.vehicles.get_mut(id) else {
            return;
        };
        let Some(h) = r.header else { return };
        let (episode, step) = (h.episode_id, h.step);
        let chain_obs = match state.chain.take() {
            Some(c) if c.episode_id == episode && c.obs_step == step => Some(c.obs),
            _ => None,
        };
        let obs = chain_obs.or_else(|| state.observations.remove(&(episode, step)));
        let ends = r.terminated || r.truncated;
        // The key string is built once per episode, not once per step.
        if state.stat_key.as_ref().is_none_or(|(e, _)| *e != episode) {
            state.stat_key = Some((episode, format!("{id}/{episode}")));
        }
        let key = state.stat_key.as_ref().map_or("", |(_, k)| k.as_str());
        if !self.report.episodes.contains_key(key) {
            self.report.episodes.insert(
                key.to_owned(),
                EpisodeStat {
                    vehicle_id: id.to_owned(),
                    episode_id: episode,
                    first_stamp_ns: h.stamp_ns,
                    ..EpisodeStat::default()
                },
            );
        }
        let Some(stat) = self.report.episodes.get_mut(key) else {
            return;
        };
        stat.last_stamp_ns = h.stamp_ns;
        if ends && let Some(o) = &r.outcome {
            stat.success = Some(o.success);
            stat.crashed = Some(o.crash_vehicle || o.crash_object);
            stat.out_of_road = Some(o.out_of_road);
        }
        match &obs {
            Some(obs) => {
                stat.transitions += 1;
                stat.total_reward += f64::from(r.reward);
                stat.total_cost += f64::from(r.cost);
                if r.takeover || r.takeover_start {
                    stat.human_transitions += 1;
                }
                if r.takeover_start {
                    stat.takeover_starts += 1;
                }
                self.out.push(&TransitionRow {
                    episode_id: episode,
                    step,
                    stamp_ns: h.stamp_ns,
                    vehicle_id: id,
                    source: &self.source,
                    obs,
                    next_obs: &r.next_obs,
                    action_novice: &r.a_n,
                    action_human: r.has_human.then_some(r.a_h.as_slice()),
                    action_behavior: &r.a_b,
                    takeover: r.takeover,
                    takeover_start: r.takeover_start,
                    reward: r.reward,
                    cost: r.cost,
                    terminated: r.terminated,
                    truncated: r.truncated,
                    policy_version: r.policy_version,
                });
                self.report.transitions += 1;
            }
            None => self.report.missing_obs += 1,
        }
        if ends {
            state.observations.retain(|&(e, _), _| e != episode);
        } else {
            let obs_step = step.saturating_add(1);
            // Arrived early and now held by the chain itself.
            state.observations.remove(&(episode, obs_step));
            state.chain = Some(Chain {
                episode_id: episode,
                obs_step,
                obs: r.next_obs,
            });
        }
    }

    fn episode_event(&mut self, e: &v1::EpisodeEvent) {
        if !self.header_ok(e.header.as_ref()) {
            return;
        }
        let Some(h) = &e.header else { return };
        if e.kind == v1::episode_event::Kind::End as i32 {
            // Everything the vehicle sent before its End joins first (reports still held for
            // reordering, e.g. after a gap), then nothing may join the episode any more.
            let id = h.vehicle_id.clone();
            while self.release(&id, true) {}
            if let Some(state) = self.vehicles.get_mut(&h.vehicle_id) {
                if state
                    .chain
                    .as_ref()
                    .is_some_and(|c| c.episode_id == h.episode_id)
                {
                    state.chain = None;
                }
                state.observations.retain(|&(ep, _), _| ep != h.episode_id);
            }
            let key = format!("{}/{}", h.vehicle_id, h.episode_id);
            let stat = self
                .report
                .episodes
                .entry(key)
                .or_insert_with(|| EpisodeStat {
                    vehicle_id: h.vehicle_id.clone(),
                    episode_id: h.episode_id,
                    first_stamp_ns: h.stamp_ns,
                    last_stamp_ns: h.stamp_ns,
                    ..EpisodeStat::default()
                });
            if let Some(o) = &e.outcome {
                stat.success = Some(o.success);
                stat.crashed = Some(o.crash_vehicle || o.crash_object);
                stat.out_of_road = Some(o.out_of_road);
            }
            stat.truncated = Some(e.truncated);
            stat.end_reason.clone_from(&e.reason);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIMS: Dims = Dims { obs: 3, action: 2 };

    fn header(v: &str, seq: u64, episode: u64, step: u32) -> Option<v1::Header> {
        Some(v1::Header {
            vehicle_id: v.into(),
            sequence: seq,
            stamp_ns: i64::from(step) * 100,
            episode_id: episode,
            step,
        })
    }

    fn obs_value(step: u32) -> Vec<f32> {
        vec![step as f32; 3]
    }

    fn observation(v: &str, seq: u64, episode: u64, step: u32) -> StreamMessage {
        StreamMessage::Observation(v1::Observation {
            header: header(v, seq, episode, step),
            values: obs_value(step),
            dims: 3,
        })
    }

    /// Report of `step` (observation `step` -> `step + 1`).
    fn report(v: &str, seq: u64, episode: u64, step: u32, last: bool) -> StreamMessage {
        let human = step % 4 == 1;
        StreamMessage::Step(v1::StepReport {
            header: header(v, seq, episode, step),
            next_obs: obs_value(step + 1),
            a_n: vec![0.1, 0.2],
            a_h: if human { vec![0.5, 0.5] } else { Vec::new() },
            has_human: human,
            a_b: vec![0.1, 0.2],
            takeover: human,
            takeover_start: human,
            reward: 1.0,
            cost: 0.5,
            terminated: last,
            ..Default::default()
        })
    }

    /// One episode of `steps` as a vehicle publishes it (sequences per topic from `seq0`).
    fn episode(v: &str, episode: u64, steps: u32, seq0: u64) -> Vec<StreamMessage> {
        let mut out = vec![observation(v, seq0, episode, 0)];
        for s in 0..steps {
            out.push(report(v, seq0 + u64::from(s), episode, s, s + 1 == steps));
        }
        out
    }

    fn assembler() -> Assembler {
        Assembler::new(
            AssemblerConfig {
                dims: Some(DIMS),
                reorder_window: 8,
            },
            "test",
        )
    }

    fn feed(a: &mut Assembler, msgs: Vec<StreamMessage>) -> TransitionColumns {
        for m in msgs {
            a.push(m);
        }
        a.finish();
        a.pop()
    }

    #[test]
    fn consecutive_reports_pair_into_transitions() {
        let mut a = assembler();
        let c = feed(&mut a, episode("car", 7, 5, 0));
        assert_eq!(c.len(), 5);
        for i in 0..5 {
            let r = c.row(i).unwrap();
            assert_eq!(r.step, i as u32);
            assert_eq!(r.obs, obs_value(i as u32).as_slice());
            assert_eq!(r.next_obs, obs_value(i as u32 + 1).as_slice());
            assert_eq!(r.action_human.is_some(), i % 4 == 1);
            assert_eq!(r.source, "test");
        }
        assert!(c.terminated[4] && !c.terminated[3]);
        let st = &a.report().episodes["car/7"];
        assert_eq!((st.transitions, st.human_transitions), (5, 1));
        assert_eq!(a.report().gap_count, 0);
    }

    #[test]
    fn interleaved_vehicles_and_episodes_are_kept_apart() {
        let mut msgs = Vec::new();
        let (a1, b1) = (episode("a", 1, 6, 0), episode("b", 1, 4, 0));
        let (mut ia, mut ib) = (a1.into_iter(), b1.into_iter());
        loop {
            let (x, y) = (ia.next(), ib.next());
            if x.is_none() && y.is_none() {
                break;
            }
            msgs.extend(x);
            msgs.extend(y);
        }
        msgs.extend(episode("a", 2, 3, 6));
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        assert_eq!(c.len(), 13);
        assert_eq!(a.report().episodes.len(), 3);
        assert_eq!(a.report().episodes["a/2"].transitions, 3);
        assert_eq!(a.report().missing_obs, 0);
    }

    #[test]
    fn out_of_order_reports_are_put_back_in_sequence() {
        let mut msgs = episode("car", 1, 12, 0);
        // Swap reports pairwise (within the window).
        for i in (1..msgs.len() - 1).step_by(2) {
            msgs.swap(i, i + 1);
        }
        let mut a = assembler();
        let shuffled = feed(&mut a, msgs);
        let mut b = assembler();
        let ordered = feed(&mut b, episode("car", 1, 12, 0));
        assert_eq!(shuffled, ordered);
        assert_eq!(a.report().gap_count, 0);
    }

    #[test]
    fn a_gap_ends_the_chain_and_is_reported() {
        let mut msgs = episode("car", 1, 10, 0);
        // Lose the report of step 4 (sequence 4).
        msgs.remove(5);
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        // Step 4 is lost and step 5 has no observation (it was step 4's next_obs): not bridged.
        assert_eq!(c.len(), 8);
        assert!(!c.step.contains(&4) && !c.step.contains(&5));
        assert_eq!(a.report().gap_count, 1);
        assert_eq!(
            a.report().gaps[0],
            Gap {
                vehicle_id: "car".into(),
                expected_sequence: 4,
                resumed_sequence: 5
            }
        );
        assert_eq!(a.report().missing_obs, 1);
    }

    #[test]
    fn a_gap_is_declared_once_the_window_is_full_without_finish() {
        let mut msgs = episode("car", 1, 30, 0);
        msgs.remove(3);
        let mut a = assembler();
        for m in msgs {
            a.push(m);
        }
        // Live use: no finish(), yet the chain resumed after the window overflowed.
        assert_eq!(a.report().gap_count, 1);
        assert!(a.pop().len() > 20);
    }

    #[test]
    fn a_gap_is_bridged_by_an_observation_message_when_one_arrived() {
        // The next observation is the vehicle's own Observation message: no guess needed.
        let mut msgs = episode("car", 1, 6, 0);
        msgs.remove(3); // report of step 2
        msgs.insert(3, observation("car", 1, 1, 3));
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        assert_eq!(c.len(), 5);
        assert_eq!(a.report().gap_count, 1);
    }

    #[test]
    fn bad_observations_are_rejected_with_a_reason() {
        let mut a = assembler();
        let mut msgs = episode("car", 1, 4, 0);
        if let StreamMessage::Step(r) = &mut msgs[2] {
            r.next_obs[1] = f32::NAN;
        }
        if let StreamMessage::Step(r) = &mut msgs[4] {
            r.next_obs.push(0.0);
        }
        msgs.push(StreamMessage::Observation(v1::Observation {
            header: header("car", 9, 2, 0),
            values: vec![1.0; 5],
            dims: 5,
        }));
        msgs.push(StreamMessage::Step(v1::StepReport::default()));
        let c = feed(&mut a, msgs);
        let rej = &a.report().rejected;
        assert_eq!(rej.get("obs_not_finite"), Some(&1));
        assert_eq!(rej.get("obs_wrong_length"), Some(&2));
        assert_eq!(rej.get("missing_header"), Some(&1));
        assert!(c.next_obs.iter().all(|x| x.is_finite()));
        // Steps 0 and 2 survive; 1 and 3 are lost, and 2 has no observation.
        assert_eq!(c.len(), 1);
    }

    /// A vehicle restarted above its predecessor's sequences (a gap) ends its episode while its
    /// last reports are still held for reordering: the End releases them first, so none is
    /// lost (ingest of a killed-and-restarted MetaDrive bridge kept one report too few).
    #[test]
    fn an_end_event_releases_the_reports_held_after_a_gap() {
        let mut msgs = episode("car", 1, 6, 0);
        msgs.truncate(4); // killed after 3 reports, no End
        msgs.extend(episode("car", 2, 3, 1000));
        msgs.push(StreamMessage::Episode(v1::EpisodeEvent {
            header: header("car", 1, 2, 3),
            kind: v1::episode_event::Kind::End as i32,
            ..Default::default()
        }));
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        assert_eq!(c.len(), 3 + 3, "{:?}", a.report());
        assert_eq!(a.report().gap_count, 1);
        assert_eq!(a.report().episodes["car/2"].transitions, 3);
    }

    #[test]
    fn a_restarted_vehicle_starts_a_new_stream_and_a_lost_episode_stays_closed() {
        // Episode 1 of "car" is cut after 5 of 8 steps (the process died), the session closes
        // it, and the restarted process numbers its messages from 0 again in episode 2.
        let mut msgs = episode("car", 1, 8, 0);
        msgs.truncate(6);
        msgs.push(StreamMessage::Episode(v1::EpisodeEvent {
            header: header("car", 1, 1, 5),
            kind: v1::episode_event::Kind::End as i32,
            truncated: true,
            reason: "vehicle_lost".into(),
            ..Default::default()
        }));
        msgs.extend(episode("car", 2, 4, 0));
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        assert_eq!(c.len(), 9, "5 of the lost episode + 4 of the new one");
        let r = a.report();
        assert_eq!((r.restarts, r.gap_count, r.late_or_duplicate), (1, 0, 0));
        assert_eq!(r.episodes["car/1"].transitions, 5);
        assert_eq!(r.episodes["car/1"].truncated, Some(true));
        assert_eq!(r.episodes["car/1"].end_reason, "vehicle_lost");
        assert_eq!(r.episodes["car/2"].transitions, 4);
        // No row of episode 2 took an observation of episode 1.
        for i in 0..c.len() {
            let row = c.row(i).unwrap();
            assert_eq!(row.obs, obs_value(row.step).as_slice());
        }
        // A repeated first report of an episode already seen is a duplicate, not a restart.
        let mut msgs = episode("car", 1, 4, 0);
        msgs.push(report("car", 0, 1, 0, false));
        let mut a = assembler();
        assert_eq!(feed(&mut a, msgs).len(), 4);
        assert_eq!((a.report().restarts, a.report().late_or_duplicate), (0, 1));
    }

    #[test]
    fn dims_are_learned_from_the_first_report() {
        let mut a = Assembler::new(AssemblerConfig::default(), "x");
        let c = feed(&mut a, episode("car", 1, 3, 0));
        assert_eq!(a.dims(), Some(DIMS));
        assert_eq!(c.len(), 3);
    }

    const FAR: u64 = 1_000_000_000_000_000;

    /// A forged report: far ahead in sequence, with the next step of the genuine chain (so it
    /// would take a genuine observation) and poisonous values.
    fn forged(seq: u64, episode: u64, step: u32) -> StreamMessage {
        let StreamMessage::Step(mut r) = report("car", seq, episode, step, false) else {
            unreachable!()
        };
        r.reward = 1e30;
        r.cost = -1e30;
        StreamMessage::Step(r)
    }

    fn end(seq: u64, episode: u64, step: u32) -> StreamMessage {
        StreamMessage::Episode(v1::EpisodeEvent {
            header: header("car", seq, episode, step),
            kind: v1::episode_event::Kind::End as i32,
            ..Default::default()
        })
    }

    /// Issue 22's probe: reports at sequence 1e15 made the stream jump there at the next End,
    /// so the forged rows entered and every genuine report after them was dropped as late.
    #[test]
    fn reports_far_ahead_are_refused_and_the_stream_stays() {
        let mut msgs = episode("car", 1, 40, 0);
        for k in 0..3 {
            msgs.insert(12 + k, forged(FAR + k as u64, 1, 11 + k as u32));
        }
        msgs.push(end(1, 1, 40));
        msgs.extend(episode("car", 2, 40, 40));
        msgs.push(end(3, 2, 40));
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        assert_eq!(c.len(), 80, "{:?}", a.report());
        assert!(c.reward.iter().all(|&r| r == 1.0), "no forged row entered");
        let r = a.report();
        assert_eq!((r.late_or_duplicate, r.gap_count), (0, 0), "{r:?}");
        assert_eq!(r.refused["car"].out_of_window_sequences, 3);
        assert_eq!(r.rejected.get("out_of_window_sequences"), Some(&3));
        assert_eq!(a.vehicles["car"].next_sequence, Some(80));
    }

    #[test]
    fn reports_far_behind_are_refused_too() {
        let mut msgs = episode("car", 1, 10, 20_000);
        msgs.insert(5, forged(3, 1, 4));
        let mut a = assembler();
        assert_eq!(feed(&mut a, msgs).len(), 10);
        assert_eq!(a.report().refused["car"].out_of_window_sequences, 1);
        assert_eq!(a.report().late_or_duplicate, 0);
    }

    /// A vehicle whose reports were lost for longer than the window comes back with its own
    /// numbering: after a run of RESYNC_RUN consecutive reports the stream resumes there.
    #[test]
    fn a_stream_back_from_a_long_outage_resumes_after_a_run() {
        let run = RESYNC_RUN as u32;
        let mut msgs = episode("car", 1, 10, 0);
        // The rest of the drive, 100 reports of episode 2 numbered from 50 000.
        msgs.extend(episode("car", 2, run + 36, 50_000));
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        let r = a.report();
        assert_eq!(r.refused["car"].out_of_window_sequences, RESYNC_RUN - 1);
        assert_eq!(r.gap_count, 1, "{r:?}");
        assert_eq!(r.gaps[0].expected_sequence, 10);
        assert_eq!(r.gaps[0].resumed_sequence, 50_000 + RESYNC_RUN - 1);
        // Episode 1 whole; of episode 2 what followed the run (its first has no observation).
        assert_eq!(c.len(), 10 + 36, "{r:?}");
        assert_eq!(r.missing_obs, 1);
    }

    /// A forged restart (sequence 0 of a new episode) resets the stream; the genuine vehicle,
    /// numbering far beyond, takes it back with its next report instead of being shut out.
    #[test]
    fn a_forged_restart_does_not_shut_the_genuine_stream_out() {
        let mut msgs = vec![observation("car", 0, 1, 0)];
        msgs.extend((0..5u32).map(|s| report("car", 30_000 + u64::from(s), 1, s, false)));
        msgs.push(report("car", 0, 99, 0, false));
        msgs.extend((0..100u32).map(|s| report("car", 30_005 + u64::from(s), 1, 5 + s, false)));
        let mut a = assembler();
        let c = feed(&mut a, msgs);
        let r = a.report();
        assert_eq!((r.restarts, r.gap_count), (1, 1), "{r:?}");
        assert!(r.refused.is_empty(), "{r:?}");
        assert_eq!(a.vehicles["car"].next_sequence, Some(30_105));
        // All but the first report after the restart (its chain was cut).
        assert_eq!(c.len(), 5 + 99, "{r:?}");
        // A genuine restart settles after RESYNC_RUN reports: the old numbering is then
        // outside the window like any other.
        let mut msgs = episode("car", 1, 5, 30_000);
        msgs.extend(episode("car", 2, RESYNC_RUN as u32 + 5, 0));
        msgs.push(forged(30_005, 2, 70));
        let mut a = assembler();
        feed(&mut a, msgs);
        assert_eq!(a.report().refused["car"].out_of_window_sequences, 1);
    }

    #[test]
    fn dims_are_never_learned_outside_the_limits() {
        let mut a = Assembler::new(AssemblerConfig::default(), "x");
        for (o, act) in [(4_000_000_000, 2), (0, 2), (259, 0)] {
            a.push(StreamMessage::Heartbeat(v1::Heartbeat {
                header: header("car", 0, 0, 0),
                descriptor: Some(v1::StreamDescriptor {
                    obs_dim: o,
                    action_dim: act,
                    obs_layout: String::new(),
                }),
                ..Default::default()
            }));
        }
        assert_eq!(a.dims(), None);
        assert_eq!(a.report().refused["car"].invalid_descriptors, 3);
        let StreamMessage::Step(mut r) = report("car", 0, 1, 0, false) else {
            unreachable!()
        };
        r.next_obs = vec![0.0; limits::MAX_OBS_DIM as usize + 1];
        a.push(StreamMessage::Step(r));
        assert_eq!(a.dims(), None);
        assert_eq!(a.report().refused["car"].oversized_messages, 1);
        // A genuine stream then sets them.
        let c = feed(&mut a, episode("car", 1, 3, 0));
        assert_eq!((a.dims(), c.len()), (Some(DIMS), 3));
    }

    /// Fuzzing the assembler: arbitrary field values in arbitrary order never panic, every
    /// row it makes is finite and of the stream's sizes, and a message it refuses at the limits
    /// moves no stream (its next number, what it holds, its rows).
    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        fn msg() -> impl Strategy<Value = StreamMessage> {
            let seq = prop_oneof![0..40u64, any::<u64>(), (0..3u64).prop_map(|k| FAR + k)];
            let vehicle = prop_oneof![Just("car"), Just("bus"), Just(""), Just("b@d")];
            let head =
                (vehicle, seq, 0..3u64, 0..6u32).prop_map(|(v, seq, e, s)| header(v, seq, e, s));
            let floats = |n: usize| {
                prop::collection::vec(
                    prop_oneof![8 => -2.0f32..2.0, 1 => any::<f32>()],
                    n.saturating_sub(1)..=n + 1,
                )
            };
            prop_oneof![
                (
                    head.clone(),
                    floats(3),
                    any::<bool>(),
                    any::<bool>(),
                    -5.0f32..5.0,
                    floats(2)
                )
                    .prop_map(|(header, next_obs, human, last, reward, a)| {
                        StreamMessage::Step(v1::StepReport {
                            header,
                            next_obs,
                            a_n: a.clone(),
                            a_h: if human { a.clone() } else { Vec::new() },
                            has_human: human,
                            a_b: a,
                            takeover: human,
                            reward,
                            terminated: last,
                            ..Default::default()
                        })
                    }),
                (head.clone(), floats(3), 0..5u32).prop_map(|(header, values, dims)| {
                    StreamMessage::Observation(v1::Observation {
                        header,
                        values,
                        dims,
                    })
                }),
                (head.clone(), 0..3i32, any::<bool>()).prop_map(|(header, kind, truncated)| {
                    StreamMessage::Episode(v1::EpisodeEvent {
                        header,
                        kind,
                        truncated,
                        ..Default::default()
                    })
                }),
                (head, any::<u32>(), any::<u32>()).prop_map(|(header, o, a)| {
                    StreamMessage::Heartbeat(v1::Heartbeat {
                        header,
                        descriptor: Some(v1::StreamDescriptor {
                            obs_dim: o,
                            action_dim: a,
                            obs_layout: String::new(),
                        }),
                        ..Default::default()
                    })
                }),
            ]
        }

        fn streams(a: &Assembler) -> Vec<(String, Option<u64>, Vec<u64>)> {
            let mut v: Vec<_> = a
                .vehicles
                .iter()
                .map(|(id, s)| {
                    (
                        id.clone(),
                        s.next_sequence,
                        s.pending.keys().copied().collect(),
                    )
                })
                .collect();
            v.sort();
            v
        }

        fn refused(a: &Assembler) -> u64 {
            a.report.refused.values().map(Refusals::total).sum()
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

            #[test]
            fn arbitrary_streams_keep_the_invariants(
                msgs in prop::collection::vec(msg(), 0..120),
                learn in any::<bool>(),
            ) {
                let config = AssemblerConfig {
                    dims: (!learn).then_some(DIMS),
                    reorder_window: 8,
                };
                let mut a = Assembler::new(config, "fuzz");
                let mut rows = 0;
                for m in msgs {
                    let (before, n) = (streams(&a), refused(&a));
                    a.push(m);
                    if refused(&a) > n {
                        prop_assert_eq!(streams(&a), before, "a refused message moved a stream");
                        prop_assert_eq!(a.out.len(), rows);
                    }
                    rows = a.out.len();
                    if let Some(d) = a.dims() {
                        prop_assert!((1..=limits::MAX_OBS_DIM as usize).contains(&d.obs));
                        prop_assert!((1..=limits::MAX_ACTION_DIM as usize).contains(&d.action));
                    }
                }
                a.finish();
                let c = a.pop();
                prop_assert!(c.obs.iter().chain(&c.next_obs).all(|x| x.is_finite()));
                prop_assert!(c.reward.iter().chain(&c.cost).all(|x| x.is_finite()));
                for st in a.vehicles.values() {
                    prop_assert!(st.pending.is_empty());
                }
            }
        }
    }
}
