//! The vehicle side of the wire, whatever drives the vehicle (the native simulator's node,
//! the ROS 2 adapter): the heartbeats it announces itself with, what it hears on its
//! heartbeat key (lockstep pacing, an actor's presence), and which ActionCommands it may
//! execute.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hdsac_schemas::{Topic, VehicleId, v1};
use prost::Message;

use crate::convert::{self, ROLE_ACTOR, ROLE_LEARNER, VehicleCounters};
use crate::error::OnlineError;
use crate::net::{ProtoPublisher, Received, now_ns, subscribe};

/// How often waits look at the stop flag.
pub(crate) const STOP_POLL: Duration = Duration::from_millis(20);

/// What the vehicle hears on its heartbeat key: the learner's progress (lockstep pacing) and
/// whether an actor is there.
#[derive(Debug)]
pub(crate) struct Control {
    rx: mpsc::Receiver<Received>,
    _sub: zenoh::pubsub::Subscriber<()>,
    /// Lockstep pacing: slack in steps, `None` without pacing.
    slack: Option<u64>,
    timeout: Duration,
    heard: Heard,
}

/// What the heartbeats on the vehicle's key told it so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct Heard {
    trained_through: u64,
    /// The learner was not heard within the timeout: drive on until it is.
    suspended: bool,
    actor_heard: bool,
}

impl Heard {
    /// Takes one heartbeat's bytes (anything else is ignored).
    pub(crate) fn take(&mut self, payload: &[u8]) {
        let Ok(hb) = v1::Heartbeat::decode(payload) else {
            return;
        };
        if hb.role == ROLE_LEARNER {
            self.trained_through = self.trained_through.max(hb.trained_through);
            self.suspended = false;
        } else if hb.role == ROLE_ACTOR {
            self.actor_heard = true;
        }
    }

    /// Whether a paced vehicle at `steps` is ahead of the learner by more than `slack`.
    /// Saturating: a forged `trained_through` near `u64::MAX` overflowed here (a panic in
    /// debug, a wrapped sum and a stall on every step in release); now it only unpaces.
    pub(crate) fn ahead(&self, steps: u64, slack: u64) -> bool {
        steps > self.trained_through.saturating_add(slack)
    }
}

impl Control {
    /// Listens on `vehicle`'s heartbeat key; `slack` is the lockstep pacing (`None`: none).
    pub(crate) fn new(
        session: &zenoh::Session,
        vehicle: &VehicleId,
        slack: Option<u64>,
        timeout: Duration,
    ) -> Result<Self, OnlineError> {
        let (sub, rx) = subscribe(session, Topic::Heartbeat.key_expr(vehicle))?;
        Ok(Self {
            rx,
            _sub: sub,
            slack,
            timeout,
            heard: Heard::default(),
        })
    }

    pub(crate) fn take(&mut self, r: &Received) {
        self.heard.take(&r.payload);
    }

    pub(crate) fn drain(&mut self) {
        while let Ok(r) = self.rx.try_recv() {
            self.take(&r);
        }
    }

    /// Waits until the learner is within `slack` of `steps`; returns whether it timed out.
    pub(crate) fn wait(&mut self, steps: u64, stop: &AtomicBool) -> bool {
        self.drain();
        let Some(slack) = self.slack else {
            return false;
        };
        let until = Instant::now() + self.timeout;
        while !self.heard.suspended && self.heard.ahead(steps, slack) {
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                self.heard.suspended = true;
                return true;
            }
            if let Ok(r) = self.rx.recv_timeout(left.min(STOP_POLL)) {
                self.take(&r);
            }
        }
        false
    }

    /// Whether an actor's heartbeat was heard, waiting up to `wait` for one (for a caller that
    /// has other things to attend to while it waits).
    pub(crate) fn actor_heard_within(&mut self, wait: Duration) -> bool {
        self.drain();
        if !self.heard.actor_heard
            && let Ok(r) = self.rx.recv_timeout(wait)
        {
            self.take(&r);
            self.drain();
        }
        self.heard.actor_heard
    }

    /// Waits for an actor's heartbeat; `false` when told to stop first.
    pub(crate) fn wait_actor(&mut self, stop: &AtomicBool) -> bool {
        loop {
            self.drain();
            if self.heard.actor_heard {
                return true;
            }
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            if let Ok(r) = self.rx.recv_timeout(STOP_POLL) {
                self.take(&r);
            }
        }
    }
}

/// What every heartbeat of the vehicle says, shared by the loop and the liveness thread.
#[derive(Debug)]
pub(crate) struct Beat {
    publisher: ProtoPublisher<v1::Heartbeat>,
    vehicle: VehicleId,
    /// The observation and action sizes (and layout name) the vehicle streams.
    descriptor: v1::StreamDescriptor,
    state: Mutex<BeatState>,
}

#[derive(Debug, Default)]
pub(crate) struct BeatState {
    pub(crate) sequence: u64,
    pub(crate) episode_id: u64,
    pub(crate) step: u32,
    pub(crate) counters: VehicleCounters,
}

impl Beat {
    pub(crate) fn new(
        session: &zenoh::Session,
        vehicle: &VehicleId,
        descriptor: v1::StreamDescriptor,
    ) -> Result<Self, OnlineError> {
        Ok(Self {
            publisher: ProtoPublisher::new(session, Topic::Heartbeat.key_expr(vehicle))?,
            vehicle: vehicle.clone(),
            descriptor,
            state: Mutex::new(BeatState::default()),
        })
    }

    /// Where the heartbeats stand: the episode, step and counters they report.
    pub(crate) fn mark(&self, episode_id: u64, step: u32, counters: VehicleCounters) {
        self.update(|st| {
            st.episode_id = episode_id;
            st.step = step;
            st.counters = counters;
        });
    }

    fn update(&self, f: impl FnOnce(&mut BeatState)) {
        // A poisoned lock means a heartbeat thread panicked mid-update; the counters are
        // plain numbers, still usable.
        let mut st = self
            .state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        f(&mut st);
    }

    pub(crate) fn send(&self) -> Result<(), OnlineError> {
        let mut st = self
            .state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let header = v1::Header {
            vehicle_id: self.vehicle.to_string(),
            sequence: st.sequence,
            stamp_ns: now_ns(),
            episode_id: st.episode_id,
            step: st.step,
        };
        st.sequence += 1;
        let msg = convert::vehicle_heartbeat(Some(header), st.counters, self.descriptor.clone());
        // Published under the lock so heartbeat sequences go out in order.
        self.publisher.put(&msg)
    }
}

/// The liveness thread: a heartbeat every period until dropped.
#[derive(Debug)]
pub(crate) struct Liveness {
    stop: Option<mpsc::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Liveness {
    pub(crate) fn start(beat: &Arc<Beat>, period: Duration) -> Result<Self, OnlineError> {
        if period.is_zero() {
            return Ok(Self {
                stop: None,
                thread: None,
            });
        }
        let (tx, rx) = mpsc::channel::<()>();
        let beat = Arc::clone(beat);
        let thread = std::thread::Builder::new()
            .name("hdsac-vehicle-heartbeat".into())
            .spawn(move || {
                loop {
                    // A failed put means the session is closing; the next try says so again.
                    let _ = beat.send();
                    match rx.recv_timeout(period) {
                        Err(RecvTimeoutError::Timeout) => {}
                        Ok(()) | Err(RecvTimeoutError::Disconnected) => break,
                    }
                }
            })
            .map_err(|source| OnlineError::Io {
                path: "vehicle heartbeat thread".into(),
                source,
            })?;
        Ok(Self {
            stop: Some(tx),
            thread: Some(thread),
        })
    }
}

impl Drop for Liveness {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(t) = self.thread.take() {
            // The thread only sleeps and publishes; a panic there has nothing left to clean.
            let _ = t.join();
        }
    }
}

/// The action, if it may be executed: two finite components in [-1, 1].
pub(crate) fn check_action(cmd: &v1::ActionCommand) -> Option<[f32; 2]> {
    match cmd.action.as_slice() {
        &[a, b] if [a, b].iter().all(|x| x.is_finite() && x.abs() <= 1.0) => Some([a, b]),
        _ => None,
    }
}

/// What an ActionCommand's bytes are to a vehicle waiting on observation `obs_seq`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Answer {
    /// May be executed: the action and its policy version.
    Valid([f32; 2], u64),
    /// Answers another observation: never executed.
    Stale,
    /// Undecodable, or an action that may not be executed.
    Invalid,
}

pub(crate) fn answer_of(payload: &[u8], obs_seq: u64) -> Answer {
    let Ok(cmd) = v1::ActionCommand::decode(payload) else {
        return Answer::Invalid;
    };
    if cmd.answers_sequence != obs_seq {
        return Answer::Stale;
    }
    check_action(&cmd).map_or(Answer::Invalid, |a| Answer::Valid(a, cmd.policy_version))
}

/// Waits on `actions` until `until` for a valid ActionCommand answering observation
/// `obs_seq`: the action and its policy version, or `None` (the watchdog's case). Stale and
/// invalid commands on the way are counted, never executed.
pub(crate) fn wait_action(
    actions: &mpsc::Receiver<Received>,
    obs_seq: u64,
    until: Instant,
    stale: &mut u64,
    invalid: &mut u64,
) -> Option<([f32; 2], u64)> {
    loop {
        let left = until.saturating_duration_since(Instant::now());
        let r = match actions.recv_timeout(left) {
            Ok(r) => r,
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return None,
        };
        match answer_of(&r.payload, obs_seq) {
            Answer::Valid(a, version) => return Some((a, version)),
            Answer::Stale => *stale += 1,
            Answer::Invalid => *invalid += 1,
        }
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

    /// Fuzzing the vehicle's entry points: whatever bytes or field values arrive as an
    /// ActionCommand or on its heartbeat key, nothing panics, only a finite action in [-1, 1]
    /// answering the very observation is executed, and the learner's progress only grows.
    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        fn action_command() -> impl Strategy<Value = Vec<u8>> {
            prop_oneof![
                prop::collection::vec(any::<u8>(), 0..64),
                (
                    prop::collection::vec(prop_oneof![-1.5f32..1.5, any::<f32>()], 0..4),
                    prop_oneof![0..4u64, any::<u64>()],
                    any::<u64>(),
                )
                    .prop_map(|(action, answers_sequence, policy_version)| {
                        v1::ActionCommand {
                            header: None,
                            action,
                            policy_version,
                            answers_sequence,
                        }
                        .encode_to_vec()
                    }),
            ]
        }

        fn heartbeat() -> impl Strategy<Value = Vec<u8>> {
            prop_oneof![
                prop::collection::vec(any::<u8>(), 0..64),
                (
                    prop_oneof![Just(ROLE_LEARNER), Just(ROLE_ACTOR), Just("vehicle")],
                    prop_oneof![0..100u64, any::<u64>(), Just(u64::MAX)],
                )
                    .prop_map(|(role, trained_through)| {
                        v1::Heartbeat {
                            role: role.into(),
                            trained_through,
                            ..Default::default()
                        }
                        .encode_to_vec()
                    }),
            ]
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

            #[test]
            fn only_a_valid_answer_is_executed(payload in action_command(), obs_seq in 0..4u64) {
                if let Answer::Valid(a, _) = answer_of(&payload, obs_seq) {
                    prop_assert!(a.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
                    let cmd = v1::ActionCommand::decode(payload.as_slice()).unwrap();
                    prop_assert_eq!(cmd.answers_sequence, obs_seq);
                }
            }

            #[test]
            fn heartbeats_never_panic_the_pacing(
                beats in prop::collection::vec(heartbeat(), 0..16),
                steps in any::<u64>(),
                slack in prop_oneof![0..20u64, any::<u64>()],
            ) {
                let mut heard = Heard::default();
                for b in &beats {
                    let before = heard;
                    heard.take(b);
                    prop_assert!(heard.trained_through >= before.trained_through);
                    prop_assert!(heard.actor_heard >= before.actor_heard);
                    let _ = heard.ahead(steps, slack);
                }
            }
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
