//! The human station node: samples a device at a fixed rate and publishes each sample as a
//! `HumanInput` on the vehicle's human key (plus a `human` heartbeat every second). The device
//! itself is a closure ([`DevicePoll`]): the wheel, gamepad and keyboard loops of `hdsac human`
//! live with the command, the mapping in [`crate::human_map`].

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use hdsac_schemas::{Topic, VehicleId, v1};

use crate::convert::Headers;
use crate::error::OnlineError;
use crate::human_map::HumanSample;
use crate::net::{ProtoPublisher, now_ns};

/// Heartbeat role of the human station.
pub const HUMAN_ROLE: &str = "human";
/// A heartbeat this often.
const HEARTBEAT_EVERY: Duration = Duration::from_secs(1);

/// What a device says at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DevicePoll {
    Sample(HumanSample),
    /// The human quit (or the device failed; the caller keeps the error).
    Quit,
}

/// Publishes HumanInput messages for one vehicle.
#[derive(Debug)]
pub struct HumanPublisher {
    input: ProtoPublisher<v1::HumanInput>,
    heartbeat: ProtoPublisher<v1::Heartbeat>,
    headers: Headers,
    device: String,
}

impl HumanPublisher {
    /// `device` names the device in every message (e.g. `wheel:G29 Driving Force Racing Wheel`).
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] when a publisher cannot be declared.
    pub fn new(
        session: &zenoh::Session,
        vehicle: &VehicleId,
        device: impl Into<String>,
    ) -> Result<Self, OnlineError> {
        Ok(Self {
            input: ProtoPublisher::new(session, Topic::Human.key_expr(vehicle))?,
            heartbeat: ProtoPublisher::new(session, Topic::Heartbeat.key_expr(vehicle))?,
            headers: Headers::new(vehicle.clone()),
            device: device.into(),
        })
    }

    /// Names the device from now on (once it is known which one was opened).
    pub fn set_device(&mut self, device: impl Into<String>) {
        self.device = device.into();
    }

    /// The message of one sample (the next sequence number, stamped now).
    pub fn message(&mut self, s: &HumanSample) -> v1::HumanInput {
        v1::HumanInput {
            header: self.headers.next(Topic::Human, now_ns(), 0),
            action: s.action.to_vec(),
            engaged: s.engaged,
            device: self.device.clone(),
        }
    }

    /// # Errors
    /// [`OnlineError::Zenoh`] when the put fails.
    pub fn publish(&mut self, s: &HumanSample) -> Result<(), OnlineError> {
        let msg = self.message(s);
        self.input.put(&msg)
    }

    /// # Errors
    /// [`OnlineError::Zenoh`] when the put fails.
    pub fn heartbeat(&mut self) -> Result<(), OnlineError> {
        let hb = v1::Heartbeat {
            header: self.headers.next(Topic::Heartbeat, now_ns(), 0),
            role: HUMAN_ROLE.into(),
            descriptor: None,
            ..v1::Heartbeat::default()
        };
        self.heartbeat.put(&hb)
    }
}

/// What the station sent.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct HumanNodeReport {
    pub messages: u64,
    /// Messages with `engaged`.
    pub engaged_messages: u64,
    /// Times the human engaged (not engaged -> engaged).
    pub engagements: u64,
    pub wall_seconds: f64,
}

/// Polls `poll` every `1 / rate_hz` seconds (its argument: the time since the start) and
/// publishes each sample, until `poll` says [`DevicePoll::Quit`] or `stop` is set. Last, it
/// publishes a released sample so the vehicle hands back to the policy at once instead of
/// waiting for the input to go stale. `on_sample` sees every sample (a status line).
///
/// # Errors
/// [`OnlineError::Zenoh`] when a put fails.
pub fn run_human_node(
    publisher: &mut HumanPublisher,
    rate_hz: f64,
    stop: &AtomicBool,
    poll: &mut dyn FnMut(Duration) -> DevicePoll,
    on_sample: &mut dyn FnMut(&HumanSample),
) -> Result<HumanNodeReport, OnlineError> {
    let started = Instant::now();
    let period = Duration::from_secs_f64(1.0 / rate_hz.clamp(0.1, 1000.0));
    let mut report = HumanNodeReport::default();
    let mut next_tick = started;
    let mut next_heartbeat = started;
    let mut engaged = false;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if next_tick > now {
            std::thread::sleep(next_tick - now);
        }
        next_tick = (next_tick + period).max(Instant::now());
        let DevicePoll::Sample(s) = poll(started.elapsed()) else {
            break;
        };
        publisher.publish(&s)?;
        report.messages += 1;
        report.engaged_messages += u64::from(s.engaged);
        report.engagements += u64::from(s.engaged && !engaged);
        engaged = s.engaged;
        on_sample(&s);
        if Instant::now() >= next_heartbeat {
            publisher.heartbeat()?;
            next_heartbeat += HEARTBEAT_EVERY;
        }
    }
    publisher.publish(&HumanSample::default())?;
    report.messages += 1;
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use prost::Message;

    use super::*;
    use crate::config::NetConfig;
    use crate::net::{open, subscribe};

    #[test]
    fn the_node_publishes_at_its_rate_and_releases_on_quit() {
        let session = open(&NetConfig::default()).unwrap();
        let v = VehicleId::new("h").unwrap();
        let (_sub, rx) = subscribe(&session, Topic::Human.key_expr(&v)).unwrap();
        let mut publisher = HumanPublisher::new(&session, &v, "test").unwrap();
        let mut n = 0;
        let mut poll = |_t: Duration| {
            n += 1;
            if n > 10 {
                DevicePoll::Quit
            } else {
                DevicePoll::Sample(HumanSample {
                    action: [0.5, -0.5],
                    engaged: (3..6).contains(&n),
                })
            }
        };
        let stop = AtomicBool::new(false);
        let r = run_human_node(&mut publisher, 100.0, &stop, &mut poll, &mut |_| {}).unwrap();
        assert_eq!((r.messages, r.engaged_messages, r.engagements), (11, 3, 1));
        assert!(
            r.wall_seconds >= 0.09,
            "10 ticks at 100 Hz: {}",
            r.wall_seconds
        );
        let msgs: Vec<v1::HumanInput> = rx
            .try_iter()
            .map(|m| v1::HumanInput::decode(m.payload.as_slice()).unwrap())
            .collect();
        assert_eq!(msgs.len(), 11);
        let seqs: Vec<u64> = msgs
            .iter()
            .map(|m| m.header.as_ref().unwrap().sequence)
            .collect();
        assert_eq!(seqs, (0..11).collect::<Vec<_>>());
        assert!(msgs.iter().all(|m| m.device == "test"));
        assert_eq!(msgs[3].action, [0.5, -0.5]);
        assert!(msgs[3].engaged && !msgs[6].engaged);
        let last = msgs.last().unwrap();
        assert!(!last.engaged, "quitting releases");
        assert_eq!(last.action, [0.0, 0.0]);
    }
}
