//! Simulator steps as the hdsac.v1 messages a vehicle publishes. One place for the mapping, so
//! the live vehicle node and `hdsac sim --record` produce the same bytes.

use hdsac_schemas::{Topic, VehicleId, v1};
use hdsac_sim::rollout::{EpisodeStats, StepRecord};
use hdsac_sim::{OBS_DIM, Observation, StepInfo};

/// Action size of the simulator (`[steering, throttle_brake]`).
pub const ACTION_DIM: usize = 2;
/// Observation layout the native simulator announces: MetaDrive's 259-value
/// `LidarStateObservation`, which the simulator reproduces index for index.
pub const SIM_OBS_LAYOUT: &str = "metadrive-259";
/// Heartbeat roles.
pub const ROLE_VEHICLE: &str = "vehicle";
pub const ROLE_ACTOR: &str = "actor";
pub const ROLE_LEARNER: &str = "learner";
/// `EpisodeEvent.reason` of an episode the vehicle cut because it was told to stop or reached
/// its step budget.
pub const REASON_STOPPED: &str = "stopped";
/// `EpisodeEvent.reason` of an episode the session closed for a vehicle it stopped hearing.
pub const REASON_VEHICLE_LOST: &str = "vehicle_lost";
/// `EpisodeEvent.reason` of an episode of an outside vehicle still open when the session ended.
pub const REASON_SESSION_END: &str = "session_end";

/// What the native simulator streams.
#[must_use]
pub fn sim_descriptor() -> v1::StreamDescriptor {
    v1::StreamDescriptor {
        obs_dim: OBS_DIM as u32,
        action_dim: ACTION_DIM as u32,
        obs_layout: SIM_OBS_LAYOUT.into(),
    }
}

/// Headers of one vehicle: a sequence counter per topic, the current episode id.
#[derive(Clone, Debug)]
pub struct Headers {
    pub vehicle: VehicleId,
    pub episode_id: u64,
    sequences: [u64; Topic::ALL.len()],
}

impl Headers {
    #[must_use]
    pub fn new(vehicle: VehicleId) -> Self {
        Self {
            vehicle,
            episode_id: 0,
            sequences: [0; Topic::ALL.len()],
        }
    }

    /// The header of the next message on `topic` (its sequence counter advances).
    pub fn next(&mut self, topic: Topic, stamp_ns: i64, step: u32) -> Option<v1::Header> {
        let k = topic as usize;
        let sequence = self.sequences.get(k).copied().unwrap_or(0);
        if let Some(s) = self.sequences.get_mut(k) {
            *s += 1;
        }
        Some(v1::Header {
            vehicle_id: self.vehicle.to_string(),
            sequence,
            stamp_ns,
            episode_id: self.episode_id,
            step,
        })
    }
}

#[must_use]
pub fn outcome(info: &StepInfo) -> v1::Outcome {
    v1::Outcome {
        success: info.arrive_dest,
        crash_vehicle: info.crash_vehicle,
        crash_object: info.crash_object,
        out_of_road: info.out_of_road,
        route_completion: info.route_completion as f32,
        speed: info.speed_ms as f32,
    }
}

#[must_use]
pub fn observation(header: Option<v1::Header>, obs: &Observation) -> v1::Observation {
    v1::Observation {
        header,
        values: obs.to_vec(),
        dims: OBS_DIM as u32,
    }
}

/// The report of one executed step (`header.step` is the step of the observation acted on).
#[must_use]
pub fn step_report(
    header: Option<v1::Header>,
    r: &StepRecord<'_>,
    policy_version: u64,
) -> v1::StepReport {
    v1::StepReport {
        header,
        next_obs: r.result.obs.to_vec(),
        a_n: r.a_n.to_vec(),
        a_h: r.a_h.map(|a| a.to_vec()).unwrap_or_default(),
        has_human: r.a_h.is_some(),
        a_b: r.a_b.to_vec(),
        takeover: r.takeover,
        takeover_start: r.takeover_start,
        reward: r.result.reward as f32,
        cost: r.result.cost as f32,
        terminated: r.result.terminated,
        truncated: r.result.truncated,
        outcome: Some(outcome(&r.result.info)),
        policy_version,
        watchdog_stop: false,
    }
}

/// A vehicle's counters as its heartbeats carry them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VehicleCounters {
    pub steps: u64,
    pub stale_actions: u64,
    pub invalid_actions: u64,
    pub watchdog_stops: u64,
}

/// The native simulator's heartbeat: its descriptor and counters.
#[must_use]
pub fn vehicle_heartbeat(
    header: Option<v1::Header>,
    c: VehicleCounters,
    descriptor: v1::StreamDescriptor,
) -> v1::Heartbeat {
    v1::Heartbeat {
        header,
        role: ROLE_VEHICLE.into(),
        descriptor: Some(descriptor),
        trained_through: 0,
        steps: c.steps,
        stale_actions: c.stale_actions,
        invalid_actions: c.invalid_actions,
        watchdog_stops: c.watchdog_stops,
    }
}

#[must_use]
pub fn scenario_name(seed: u64) -> String {
    format!("hdsac-sim/{seed}")
}

#[must_use]
pub fn episode_start(header: Option<v1::Header>, seed: u64) -> v1::EpisodeEvent {
    v1::EpisodeEvent {
        header,
        kind: v1::episode_event::Kind::Start as i32,
        seed,
        scenario: scenario_name(seed),
        ..Default::default()
    }
}

#[must_use]
pub fn episode_end(
    header: Option<v1::Header>,
    stats: &EpisodeStats,
    last: Option<v1::Outcome>,
) -> v1::EpisodeEvent {
    v1::EpisodeEvent {
        header,
        kind: v1::episode_event::Kind::End as i32,
        seed: stats.seed,
        scenario: scenario_name(stats.seed),
        outcome: last,
        steps: stats.episode_length,
        total_reward: stats.episodic_return as f32,
        total_cost: stats.episodic_cost as f32,
        truncated: stats.truncated,
        reason: String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_count_per_topic() {
        let mut h = Headers::new(VehicleId::new("v").unwrap());
        assert_eq!(h.next(Topic::Obs, 1, 0).unwrap().sequence, 0);
        assert_eq!(h.next(Topic::Obs, 2, 1).unwrap().sequence, 1);
        h.episode_id = 9;
        let s = h.next(Topic::Step, 3, 0).unwrap();
        assert_eq!(
            (s.sequence, s.episode_id, s.vehicle_id.as_str()),
            (0, 9, "v")
        );
    }
}
