//! The vehicle side of a real human: `HumanInput` messages (from `hdsac human`, a wheel, a
//! gamepad or a keyboard) decide the takeover instead of the simulated expert.
//!
//! At each step the newest valid HumanInput decides:
//! - younger than the staleness limit and `engaged`: the human drives, `a_b = a_h` (the
//!   message's action), `takeover_start` on the step where it begins;
//! - not engaged, or older than the limit (the human station went quiet), or none yet: the
//!   policy drives and the step has no human action;
//! - a message that does not decode, or whose action is not two finite values in [-1, 1], is
//!   refused and counted; it does not replace the last valid one.
//!
//! A watchdog stop is the vehicle's own (as with the simulated human): on such a step the
//! human is not consulted.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use hdsac_schemas::{Topic, VehicleId, v1};
use hdsac_sim::rollout::behavior_action;
use hdsac_sim::takeover::TakeoverDecision;
use prost::Message;
use zenoh::Wait;

use crate::error::OnlineError;

/// Where the vehicle's human comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HumanSource {
    /// The simulator's privileged expert with the takeover model (`expert`, `takeover`).
    #[default]
    Simulated,
    /// `HumanInput` messages on `hdsac/v1/<vehicle>/human` (`hdsac human`).
    Input,
}

/// Staleness limit when the session file gives none.
pub const DEFAULT_STALE_MS: u64 = 300;

/// The action of a HumanInput, if it may be executed: two finite components in [-1, 1].
#[must_use]
pub fn check_human_input(msg: &v1::HumanInput) -> Option<[f32; 2]> {
    match msg.action.as_slice() {
        &[a, b] if [a, b].iter().all(|x| x.is_finite() && x.abs() <= 1.0) => Some([a, b]),
        _ => None,
    }
}

/// The newest valid input and when it arrived (on the vehicle's clock: the human station's
/// clock may be another machine's).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Latest {
    action: [f32; 2],
    engaged: bool,
    at: Instant,
}

#[derive(Debug, Default)]
struct Shared {
    latest: Option<Latest>,
    received: u64,
    invalid: u64,
}

impl Shared {
    fn take(&mut self, payload: &[u8], at: Instant) {
        self.received += 1;
        let msg = v1::HumanInput::decode(payload).ok();
        match msg
            .as_ref()
            .and_then(|m| check_human_input(m).map(|a| (a, m)))
        {
            Some((action, m)) => {
                self.latest = Some(Latest {
                    action,
                    engaged: m.engaged,
                    at,
                });
            }
            None => self.invalid += 1,
        }
    }
}

/// What one step's input says: the human's action when it drives.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Verdict {
    Drives([f32; 2]),
    /// Heard, not engaged.
    Idle,
    /// Nothing heard within the limit (or ever).
    Stale,
}

fn verdict(latest: Option<&Latest>, now: Instant, stale: Duration) -> Verdict {
    match latest {
        Some(l) if now.saturating_duration_since(l.at) <= stale => {
            if l.engaged {
                Verdict::Drives(l.action)
            } else {
                Verdict::Idle
            }
        }
        _ => Verdict::Stale,
    }
}

/// Counts of the input human, for the vehicle's report.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InputCounts {
    /// HumanInput messages received (valid or not).
    pub received: u64,
    /// Refused: undecodable, wrong length, NaN/infinite, outside [-1, 1].
    pub invalid: u64,
    /// Steps on which the newest input was older than the limit, or none had come.
    pub stale_steps: u64,
}

/// The human as the vehicle sees it through `HumanInput` messages.
#[derive(Debug)]
pub struct InputHuman {
    shared: Arc<Mutex<Shared>>,
    _sub: zenoh::pubsub::Subscriber<()>,
    stale: Duration,
    /// The human drove the previous step.
    driving: bool,
    stale_steps: u64,
}

impl InputHuman {
    /// Subscribes to the vehicle's human key.
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] when the subscriber cannot be declared.
    pub fn new(
        session: &zenoh::Session,
        vehicle: &VehicleId,
        stale: Duration,
    ) -> Result<Self, OnlineError> {
        let shared = Arc::new(Mutex::new(Shared::default()));
        let sink = Arc::clone(&shared);
        let key = Topic::Human.key_expr(vehicle);
        let sub = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let at = Instant::now();
                let payload = sample.payload().to_bytes();
                sink.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .take(&payload, at);
            })
            .wait()
            .map_err(|e| OnlineError::zenoh(format!("declare subscriber {key}"), e))?;
        Ok(Self {
            shared,
            _sub: sub,
            stale,
            driving: false,
            stale_steps: 0,
        })
    }

    /// A new episode: a human still engaged starts a new takeover on its first step.
    pub fn reset(&mut self) {
        self.driving = false;
    }

    /// The step's mixing, as `rollout::mix_human` does for the simulated human: returns
    /// `(a_h, decision, a_b)`. On a `watchdog` step the human is not consulted.
    pub fn mix(
        &mut self,
        a_n: [f32; 2],
        watchdog: bool,
        now: Instant,
    ) -> (Option<[f32; 2]>, TakeoverDecision, [f32; 2]) {
        let latest = self
            .shared
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .latest;
        let v = verdict(latest.as_ref(), now, self.stale);
        self.stale_steps += u64::from(v == Verdict::Stale);
        let a_h = match v {
            Verdict::Drives(a) if !watchdog => Some(a),
            _ => None,
        };
        let takeover = a_h.is_some();
        let decision = TakeoverDecision {
            takeover,
            takeover_start: takeover && !self.driving,
        };
        self.driving = takeover;
        (a_h, decision, behavior_action(a_n, a_h, takeover))
    }

    #[must_use]
    pub fn counts(&self) -> InputCounts {
        let s = self.shared.lock().unwrap_or_else(PoisonError::into_inner);
        InputCounts {
            received: s.received,
            invalid: s.invalid,
            stale_steps: self.stale_steps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(action: Vec<f32>, engaged: bool) -> Vec<u8> {
        v1::HumanInput {
            header: None,
            action,
            engaged,
            device: "test".into(),
        }
        .encode_to_vec()
    }

    #[test]
    fn invalid_inputs_are_refused_and_keep_the_last_valid_one() {
        let t0 = Instant::now();
        let mut s = Shared::default();
        s.take(&input(vec![0.5, -0.25], true), t0);
        for bad in [
            input(vec![f32::NAN, 0.0], true),
            input(vec![0.0, f32::INFINITY], true),
            input(vec![1.5, 0.0], true),
            input(vec![0.0], true),
            input(vec![0.0, 0.0, 0.0], true),
            vec![0xff, 0xff, 0xff],
        ] {
            s.take(&bad, t0);
        }
        assert_eq!((s.received, s.invalid), (7, 6));
        let l = s.latest.unwrap();
        assert_eq!((l.action, l.engaged), ([0.5, -0.25], true));
    }

    #[test]
    fn only_a_fresh_engaged_input_drives() {
        let t0 = Instant::now();
        let stale = Duration::from_millis(300);
        let l = |engaged| Latest {
            action: [0.1, 0.2],
            engaged,
            at: t0,
        };
        assert_eq!(verdict(None, t0, stale), Verdict::Stale);
        assert_eq!(
            verdict(Some(&l(true)), t0 + stale, stale),
            Verdict::Drives([0.1, 0.2])
        );
        assert_eq!(verdict(Some(&l(false)), t0, stale), Verdict::Idle);
        let late = t0 + stale + Duration::from_millis(1);
        assert_eq!(verdict(Some(&l(true)), late, stale), Verdict::Stale);
    }

    /// Fuzzing the vehicle's HumanInput entry point: any bytes or field values never panic,
    /// every message is counted once, and only a finite action in [-1, 1] is ever the latest.
    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

            #[test]
            fn only_valid_inputs_are_kept(msgs in prop::collection::vec(prop_oneof![
                prop::collection::vec(any::<u8>(), 0..48),
                (prop::collection::vec(prop_oneof![-1.5f32..1.5, any::<f32>()], 0..4),
                 any::<bool>())
                    .prop_map(|(a, engaged)| input(a, engaged)),
            ], 0..16)) {
                let t0 = Instant::now();
                let mut s = Shared::default();
                for m in &msgs {
                    s.take(m, t0);
                }
                prop_assert_eq!(s.received, msgs.len() as u64);
                prop_assert!(s.invalid <= s.received);
                if let Some(l) = s.latest {
                    prop_assert!(l.action.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
                }
            }
        }
    }
}
