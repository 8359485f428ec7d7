//! The vehicle node: the native simulator and the simulated human behind the wire protocol.
//! With `human.source = "input"` the human is a real one, heard through HumanInput messages
//! ([`crate::human_input`]); with `human.scene` it publishes the top-down scene for the live
//! view.
//!
//! Per step: publish the Observation, wait for the ActionCommand answering it, let the human
//! judge the action, execute `a_b`, publish the StepReport (and episode events, heartbeats).
//! The vehicle is the authority on what was executed:
//! - an action answering any other observation (stale) is never executed, only counted;
//! - an action with NaN, infinities, a wrong length or a component outside [-1, 1] is refused
//!   and counted;
//! - no valid action within the deadline: the watchdog brakes (`[0, -1]`) for this step and
//!   says so in the StepReport (`watchdog_stop`); it keeps braking until actions come back.

use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Instant;

use hdsac_schemas::{Topic, VehicleId, v1};
use hdsac_sim::rollout::{DEFAULT_STEP_CAP, EpisodeStats, SimulatedHuman, StepRecord, mix_human};
use hdsac_sim::{Env, EnvConfig, ScenarioSet};
use prost::Message;

use crate::config::{ClockConfig, ClockMode, HumanConfig};
use crate::convert::{self, Headers};
use crate::error::OnlineError;
use crate::human_input::{HumanSource, InputHuman};
use crate::net::{ProtoPublisher, Received, now_ns, subscribe};
use crate::scene::LiveScene;

/// The action the watchdog executes: no steering, full brake.
pub const BRAKE: [f32; 2] = [0.0, -1.0];

/// What the vehicle node needs.
#[derive(Clone, Debug)]
pub struct VehicleSettings {
    pub vehicle: VehicleId,
    pub steps: u64,
    pub scenarios: ScenarioSet,
    pub clock: ClockConfig,
    pub heartbeat_every: u64,
    pub env: EnvConfig,
    pub human: HumanConfig,
    /// Added to the episode index to make episode ids (distinct across sessions).
    pub run_id: u64,
}

/// Lockstep pacing on the learner's `trained_through` heartbeats.
#[derive(Debug)]
struct Pacing {
    rx: mpsc::Receiver<Received>,
    _sub: zenoh::pubsub::Subscriber<()>,
    slack: u64,
    timeout: std::time::Duration,
    trained_through: u64,
    /// The learner was not heard within the timeout: drive on until it is.
    suspended: bool,
}

impl Pacing {
    fn take(&mut self, r: &Received) {
        if let Ok(hb) = v1::Heartbeat::decode(r.payload.as_slice())
            && hb.role == LEARNER_ROLE
        {
            self.trained_through = self.trained_through.max(hb.trained_through);
            self.suspended = false;
        }
    }

    /// Waits until the learner is within `slack` of `steps`; returns whether it timed out.
    fn wait(&mut self, steps: u64) -> bool {
        while let Ok(r) = self.rx.try_recv() {
            self.take(&r);
        }
        let until = Instant::now() + self.timeout;
        while !self.suspended && steps > self.trained_through + self.slack {
            match self
                .rx
                .recv_timeout(until.saturating_duration_since(Instant::now()))
            {
                Ok(r) => self.take(&r),
                Err(_) => {
                    self.suspended = true;
                    return true;
                }
            }
        }
        false
    }
}

/// Heartbeat role of the learner.
pub const LEARNER_ROLE: &str = "learner";

/// What happened on the vehicle side.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct VehicleReport {
    pub steps: u64,
    /// Finished episodes (the last, cut by the step budget, is not among them).
    pub episodes: Vec<EpisodeStats>,
    /// Steps the human drove (takeover).
    pub human_steps: u64,
    pub takeovers: u64,
    /// Safety cost over all steps.
    pub total_cost: f64,
    pub total_reward: f64,
    /// Actions that answered another observation than the current one.
    pub stale_actions: u64,
    /// Actions refused: undecodable, wrong length, NaN/infinite, outside [-1, 1].
    pub invalid_actions: u64,
    /// Steps braked by the watchdog.
    pub watchdog_stops: u64,
    /// `human.source = "input"`: HumanInput messages received, refused (see
    /// [`crate::human_input`]), and steps without a fresh one.
    pub human_inputs: u64,
    pub invalid_human_inputs: u64,
    pub stale_human_steps: u64,
    /// Lockstep pacing: time spent waiting for the learner, and waits that timed out.
    pub learner_wait_seconds: f64,
    pub learner_timeouts: u64,
    /// Observation published -> valid action received, per step that got one (ns).
    #[serde(skip)]
    pub action_latency_ns: Vec<u64>,
    pub wall_seconds: f64,
}

impl VehicleReport {
    /// Latency quantile `q` in [0, 1] (microseconds), `None` without samples.
    #[must_use]
    pub fn latency_quantile_us(&self, q: f64) -> Option<f64> {
        let mut v = self.action_latency_ns.clone();
        if v.is_empty() {
            return None;
        }
        v.sort_unstable();
        let i = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
        v.get(i).map(|&ns| ns as f64 / 1e3)
    }
}

/// The action, if it may be executed: two finite components in [-1, 1].
fn check_action(cmd: &v1::ActionCommand) -> Option<[f32; 2]> {
    match cmd.action.as_slice() {
        &[a, b] if [a, b].iter().all(|x| x.is_finite() && x.abs() <= 1.0) => Some([a, b]),
        _ => None,
    }
}

/// The vehicle node on a zenoh session.
#[derive(Debug)]
pub struct VehicleNode {
    settings: VehicleSettings,
    obs_pub: ProtoPublisher<v1::Observation>,
    step_pub: ProtoPublisher<v1::StepReport>,
    episode_pub: ProtoPublisher<v1::EpisodeEvent>,
    heartbeat_pub: ProtoPublisher<v1::Heartbeat>,
    _act_sub: zenoh::pubsub::Subscriber<()>,
    act_rx: mpsc::Receiver<Received>,
    pacing: Option<Pacing>,
    /// `human.source = "input"`: the human behind HumanInput messages.
    input_human: Option<InputHuman>,
    scene: Option<LiveScene>,
    headers: Headers,
    report: VehicleReport,
}

impl VehicleNode {
    /// Declares the node's publishers and its action subscriber.
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] when a declaration fails.
    pub fn new(session: &zenoh::Session, settings: VehicleSettings) -> Result<Self, OnlineError> {
        let v = &settings.vehicle;
        let (act_sub, act_rx) = subscribe(session, Topic::Act.key_expr(v))?;
        let pacing = match (settings.clock.mode, settings.clock.learner_slack_steps) {
            (ClockMode::Lockstep, Some(slack)) => {
                let (sub, rx) = subscribe(session, Topic::Heartbeat.key_expr(v))?;
                Some(Pacing {
                    rx,
                    _sub: sub,
                    slack,
                    timeout: std::time::Duration::from_millis(settings.clock.learner_timeout_ms),
                    trained_through: 0,
                    suspended: false,
                })
            }
            _ => None,
        };
        let h = &settings.human;
        let input_human = (!h.disabled && h.source == HumanSource::Input)
            .then(|| InputHuman::new(session, v, h.stale()))
            .transpose()?;
        let scene = h
            .publishes_scene()
            .then(|| LiveScene::new(session, v))
            .transpose()?;
        Ok(Self {
            pacing,
            input_human,
            scene,
            obs_pub: ProtoPublisher::new(session, Topic::Obs.key_expr(v))?,
            step_pub: ProtoPublisher::new(session, Topic::Step.key_expr(v))?,
            episode_pub: ProtoPublisher::new(session, Topic::Episode.key_expr(v))?,
            heartbeat_pub: ProtoPublisher::new(session, Topic::Heartbeat.key_expr(v))?,
            _act_sub: act_sub,
            act_rx,
            headers: Headers::new(v.clone()),
            report: VehicleReport::default(),
            settings,
        })
    }

    /// Waits until `until` for a valid action answering observation `obs_seq`; counts what it
    /// refuses on the way.
    fn wait_action(&mut self, obs_seq: u64, until: Instant) -> Option<([f32; 2], u64)> {
        loop {
            let left = until.saturating_duration_since(Instant::now());
            let r = match self.act_rx.recv_timeout(left) {
                Ok(r) => r,
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return None,
            };
            let Ok(cmd) = v1::ActionCommand::decode(r.payload.as_slice()) else {
                self.report.invalid_actions += 1;
                continue;
            };
            if cmd.answers_sequence != obs_seq {
                self.report.stale_actions += 1;
                continue;
            }
            match check_action(&cmd) {
                Some(a) => return Some((a, cmd.policy_version)),
                None => self.report.invalid_actions += 1,
            }
        }
    }

    fn heartbeat(&mut self, step: u32) -> Result<(), OnlineError> {
        let h = self.headers.next(Topic::Heartbeat, now_ns(), step);
        self.heartbeat_pub.put(&convert::vehicle_heartbeat(h))
    }

    /// Drives `settings.steps` steps over the scenarios, calling `on_step` after each.
    ///
    /// # Errors
    /// Simulator or zenoh failures.
    pub fn run(
        mut self,
        on_step: &mut dyn FnMut(&VehicleReport),
    ) -> Result<VehicleReport, OnlineError> {
        let started = Instant::now();
        let s = self.settings.clone();
        let mut env = Env::generated(s.env.clone())?;
        let simulated = !s.human.disabled && s.human.source == HumanSource::Simulated;
        let mut human = simulated
            .then(|| SimulatedHuman::new(s.human.expert.clone(), s.human.takeover.clone()));
        let cap = env.config().horizon.unwrap_or(DEFAULT_STEP_CAP);
        let deadline = s.clock.deadline();
        let mut next_tick = Instant::now();
        let mut episode = 0u64;
        while self.report.steps < s.steps {
            let seed = s.scenarios.seed_for_episode(episode);
            env.reset(seed)?;
            if let Some(h) = human.as_mut() {
                h.reset();
            }
            if let Some(h) = self.input_human.as_mut() {
                h.reset();
            }
            if let Some(scene) = self.scene.as_mut() {
                scene.reset();
                scene.publish(&env)?;
            }
            self.headers.episode_id = s.run_id + episode;
            self.heartbeat(0)?;
            let start =
                convert::episode_start(self.headers.next(Topic::Episode, now_ns(), 0), seed);
            self.episode_pub.put(&start)?;
            let mut stats = EpisodeStats {
                seed,
                ..EpisodeStats::default()
            };
            loop {
                if s.clock.mode == ClockMode::Realtime {
                    let now = Instant::now();
                    if next_tick > now {
                        std::thread::sleep(next_tick - now);
                    }
                    // A late step moves the tick instead of bunching the next ones up.
                    next_tick = (next_tick + s.clock.period()).max(Instant::now());
                }
                if let Some(p) = self.pacing.as_mut() {
                    let t = Instant::now();
                    self.report.learner_timeouts += u64::from(p.wait(self.report.steps));
                    self.report.learner_wait_seconds += t.elapsed().as_secs_f64();
                }
                let step = env.info().episode_length;
                let obs = *env.observation();
                let header = self.headers.next(Topic::Obs, now_ns(), step);
                let obs_seq = header.as_ref().map_or(0, |h| h.sequence);
                let published = Instant::now();
                self.obs_pub.put(&convert::observation(header, &obs))?;
                let answer = self.wait_action(obs_seq, published + deadline);
                let (a_n, policy_version, watchdog) = match answer {
                    Some((a, v)) => {
                        let ns = published.elapsed().as_nanos();
                        self.report
                            .action_latency_ns
                            .push(u64::try_from(ns).unwrap_or(u64::MAX));
                        (a, v, false)
                    }
                    None => (BRAKE, 0, true),
                };
                // The human judges only a policy action; a watchdog stop is the vehicle's own.
                let judge = human.as_mut().filter(|_| !watchdog);
                let (a_h, decision, a_b) = match self.input_human.as_mut() {
                    Some(h) => h.mix(a_n, watchdog, Instant::now()),
                    None => mix_human(judge, &env, a_n),
                };
                let result = env.step(a_b)?;
                if let Some(scene) = self.scene.as_mut() {
                    scene.publish(&env)?;
                }
                let record = StepRecord {
                    episode,
                    seed,
                    obs: &obs,
                    result: &result,
                    a_n,
                    a_h,
                    a_b,
                    takeover: decision.takeover,
                    takeover_start: decision.takeover_start,
                };
                let header = self.headers.next(Topic::Step, now_ns(), step);
                let mut report = convert::step_report(header, &record, policy_version);
                report.watchdog_stop = watchdog;
                let last_outcome = report.outcome;
                self.step_pub.put(&report)?;

                let r = &mut self.report;
                r.steps += 1;
                r.human_steps += u64::from(decision.takeover);
                r.takeovers += u64::from(decision.takeover_start);
                r.watchdog_stops += u64::from(watchdog);
                if let Some(h) = self.input_human.as_ref() {
                    let c = h.counts();
                    r.human_inputs = c.received;
                    r.invalid_human_inputs = c.invalid;
                    r.stale_human_steps = c.stale_steps;
                }
                r.total_cost += result.cost;
                r.total_reward += result.reward;
                stats.episodic_return += result.reward;
                stats.episodic_cost += result.cost;
                stats.takeover_steps += u32::from(decision.takeover);
                stats.takeovers += u32::from(decision.takeover_start);
                stats.crash_vehicle_steps += u32::from(result.info.crash_vehicle);
                stats.crash_object_steps += u32::from(result.info.crash_object);
                stats.out_of_road |= result.info.out_of_road;
                stats.episode_length = result.info.episode_length;
                stats.route_completion = result.info.route_completion;
                on_step(&self.report);

                if result.terminated || result.truncated || stats.episode_length >= cap {
                    stats.success = result.info.arrive_dest;
                    stats.truncated = !result.terminated;
                    let h = self
                        .headers
                        .next(Topic::Episode, now_ns(), stats.episode_length);
                    self.episode_pub
                        .put(&convert::episode_end(h, &stats, last_outcome))?;
                    self.report.episodes.push(stats);
                    break;
                }
                if self.report.steps >= s.steps {
                    break;
                }
                if s.heartbeat_every > 0 && self.report.steps.is_multiple_of(s.heartbeat_every) {
                    self.heartbeat(stats.episode_length)?;
                }
            }
            episode += 1;
        }
        self.report.wall_seconds = started.elapsed().as_secs_f64();
        Ok(self.report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(a: Vec<f32>) -> v1::ActionCommand {
        v1::ActionCommand {
            action: a,
            ..Default::default()
        }
    }

    #[test]
    fn actions_outside_the_box_or_not_finite_are_refused() {
        assert_eq!(check_action(&cmd(vec![0.5, -1.0])), Some([0.5, -1.0]));
        assert_eq!(check_action(&cmd(vec![f32::NAN, 0.0])), None);
        assert_eq!(check_action(&cmd(vec![0.0, f32::INFINITY])), None);
        assert_eq!(check_action(&cmd(vec![1.01, 0.0])), None);
        assert_eq!(check_action(&cmd(vec![0.0])), None);
        assert_eq!(check_action(&cmd(vec![0.0, 0.0, 0.0])), None);
    }
}
