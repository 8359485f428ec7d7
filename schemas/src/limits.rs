//! The wire's limits: what a peer may announce or send before the receiver refuses it.
//!
//! Every size, sequence and version a peer sends is checked against these before it is used
//! (to size an allocation or a network, to move a stream, to take weights on). What falls
//! outside is refused and counted per vehicle ([`Refusals`]): it never allocates, panics or
//! moves a stream forward. One check per message type lives here; the decoders of
//! `hdsac-ingest` (shared by the live learner, the session and `hdsac ingest`) call the
//! stateless ones, the assembler the sequence window, the actor the version window.
//! `docs/PROTOCOL.md` ("Limits") states the same numbers for vehicle teams.

use crate::v1;

/// Largest observation a vehicle may announce (`StreamDescriptor.obs_dim`) or send, in floats.
/// MetaDrive's lidar layout is 259; 4096 leaves room for richer layouts while the networks
/// built for it stay small (a 4096 x 256 first layer is 4 MiB), where an unchecked `u32` asked
/// for terabytes.
pub const MAX_OBS_DIM: u32 = 4096;

/// Largest action, in floats. Driving is 2 (steering, throttle/brake); 16 covers any actuator
/// set hdsac drives.
pub const MAX_ACTION_DIM: u32 = 16;

/// How far a step report's sequence number may be from its stream's next one (either way)
/// and still belong to the stream. Further is no lost message but a forged or broken counter:
/// 10 000 reports are over 16 minutes at 10 Hz, and a vehicle silent that long is lost and
/// restarted (sequence 0, a new stream) long before. A genuine stream that did jump that far
/// comes back through [`RESYNC_RUN`].
pub const SEQUENCE_WINDOW: u64 = 10_000;

/// A stream re-synchronises on this many consecutive out-of-window reports numbered one after
/// the other: a vehicle back after a long outage continues its own numbering, where a forged
/// report is one number. Every report before the run's last is refused and counted; the last
/// starts the stream again (a gap). A restart (sequence 0) settles after this many reports of
/// the new stream: until then the numbering before it takes the stream back. Equal to the
/// assembler's default reorder window: about as many reports as a gap inside it costs.
pub const RESYNC_RUN: u64 = 64;

/// An actor takes a PolicyUpdate only if its version is above its own by at most this much.
/// The learner numbers its updates 1, 2, 3, ... and its actors hear every one (reliable
/// delivery, drained before each answer), so a larger jump is forged; one forged update inside
/// the window holds an actor back by at most this many genuine ones.
pub const VERSION_WINDOW: u64 = 16;

/// What a message broke.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LimitError {
    #[error("obs_dim {got} is outside 1..={MAX_OBS_DIM}")]
    ObsDim { got: u32 },
    #[error("action_dim {got} is outside 1..={MAX_ACTION_DIM}")]
    ActionDim { got: u32 },
    #[error("{field} has {got} values, more than the {max} allowed")]
    TooLong {
        field: &'static str,
        got: u64,
        max: u32,
    },
    #[error("sequence {got} is more than {SEQUENCE_WINDOW} away from the stream's next ({next})")]
    Sequence { got: u64, next: u64 },
    #[error("version {got} is not above the current {current} by 1..={VERSION_WINDOW}")]
    Version { got: u64, current: u64 },
    #[error("tensor {tensor} holds a NaN or infinite value")]
    NotFinite { tensor: String },
    /// A message on one vehicle's key whose header names another: the key is what access
    /// control authorised, the header is the peer's to write.
    #[error("the header names vehicle {header:?} on the keys of {key:?}")]
    ForeignVehicle { header: String, key: String },
}

/// The counter a [`LimitError`] goes to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RefusalKind {
    InvalidDescriptor,
    OversizedMessage,
    OutOfWindowSequence,
    OutOfWindowVersion,
    NonFiniteUpdate,
    ForeignVehicleHeader,
}

impl RefusalKind {
    /// The counter's name in [`Refusals`] (and in summaries).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::InvalidDescriptor => "invalid_descriptors",
            Self::OversizedMessage => "oversized_messages",
            Self::OutOfWindowSequence => "out_of_window_sequences",
            Self::OutOfWindowVersion => "out_of_window_versions",
            Self::NonFiniteUpdate => "non_finite_updates",
            Self::ForeignVehicleHeader => "foreign_vehicle_headers",
        }
    }
}

impl LimitError {
    #[must_use]
    pub fn kind(&self) -> RefusalKind {
        match self {
            Self::ObsDim { .. } | Self::ActionDim { .. } => RefusalKind::InvalidDescriptor,
            Self::TooLong { .. } => RefusalKind::OversizedMessage,
            Self::Sequence { .. } => RefusalKind::OutOfWindowSequence,
            Self::Version { .. } => RefusalKind::OutOfWindowVersion,
            Self::NotFinite { .. } => RefusalKind::NonFiniteUpdate,
            Self::ForeignVehicle { .. } => RefusalKind::ForeignVehicleHeader,
        }
    }
}

/// Messages refused at the limits, by kind: one vehicle's in a session's summary, per vehicle
/// in an assembly report.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Refusals {
    /// Heartbeats whose descriptor announces sizes outside [`MAX_OBS_DIM`] or
    /// [`MAX_ACTION_DIM`] (0 included).
    pub invalid_descriptors: u64,
    /// Observations and step reports with more values than those limits.
    pub oversized_messages: u64,
    /// Step reports whose sequence is outside their stream's [`SEQUENCE_WINDOW`].
    pub out_of_window_sequences: u64,
    /// PolicyUpdates whose version is not within [`VERSION_WINDOW`] above the actor's.
    pub out_of_window_versions: u64,
    /// PolicyUpdates with a NaN or infinite weight.
    pub non_finite_updates: u64,
    /// Messages on a vehicle's keys whose header names another vehicle.
    pub foreign_vehicle_headers: u64,
}

impl Refusals {
    fn counter(&mut self, kind: RefusalKind) -> &mut u64 {
        match kind {
            RefusalKind::InvalidDescriptor => &mut self.invalid_descriptors,
            RefusalKind::OversizedMessage => &mut self.oversized_messages,
            RefusalKind::OutOfWindowSequence => &mut self.out_of_window_sequences,
            RefusalKind::OutOfWindowVersion => &mut self.out_of_window_versions,
            RefusalKind::NonFiniteUpdate => &mut self.non_finite_updates,
            RefusalKind::ForeignVehicleHeader => &mut self.foreign_vehicle_headers,
        }
    }

    /// Counts `e`; `true` when it is the first of its kind here, the one worth a log line (the
    /// rest are in the counts: a flood of forged messages must not flood the log too).
    pub fn count(&mut self, e: &LimitError) -> bool {
        let c = self.counter(e.kind());
        *c = c.saturating_add(1);
        *c == 1
    }

    /// Adds `other`'s counts.
    pub fn add(&mut self, other: &Self) {
        self.invalid_descriptors += other.invalid_descriptors;
        self.oversized_messages += other.oversized_messages;
        self.out_of_window_sequences += other.out_of_window_sequences;
        self.out_of_window_versions += other.out_of_window_versions;
        self.non_finite_updates += other.non_finite_updates;
        self.foreign_vehicle_headers += other.foreign_vehicle_headers;
    }

    #[must_use]
    pub fn total(&self) -> u64 {
        self.invalid_descriptors
            + self.oversized_messages
            + self.out_of_window_sequences
            + self.out_of_window_versions
            + self.non_finite_updates
            + self.foreign_vehicle_headers
    }

    /// The non-zero counts as `name n` pairs, for a summary line.
    #[must_use]
    pub fn describe(&self) -> String {
        [
            (RefusalKind::InvalidDescriptor, self.invalid_descriptors),
            (RefusalKind::OversizedMessage, self.oversized_messages),
            (
                RefusalKind::OutOfWindowSequence,
                self.out_of_window_sequences,
            ),
            (RefusalKind::OutOfWindowVersion, self.out_of_window_versions),
            (RefusalKind::NonFiniteUpdate, self.non_finite_updates),
            (
                RefusalKind::ForeignVehicleHeader,
                self.foreign_vehicle_headers,
            ),
        ]
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(k, n)| format!("{} {n}", k.name()))
        .collect::<Vec<_>>()
        .join(", ")
    }
}

/// A message received on `key_vehicle`'s keys names that vehicle in its header (or has no
/// header, which the assembler refuses on its own). Streams are assembled by the header's
/// id, so without this a peer authorised for one vehicle could write into another's stream.
///
/// # Errors
/// [`LimitError::ForeignVehicle`].
pub fn check_header_vehicle(
    header: Option<&v1::Header>,
    key_vehicle: &str,
) -> Result<(), LimitError> {
    match header {
        Some(h) if h.vehicle_id != key_vehicle => Err(LimitError::ForeignVehicle {
            header: h.vehicle_id.chars().take(64).collect(),
            key: key_vehicle.to_owned(),
        }),
        _ => Ok(()),
    }
}

/// A descriptor's sizes within the limits (a network is built for them).
///
/// # Errors
/// [`LimitError::ObsDim`] or [`LimitError::ActionDim`].
pub fn check_descriptor(d: &v1::StreamDescriptor) -> Result<(), LimitError> {
    if !(1..=MAX_OBS_DIM).contains(&d.obs_dim) {
        return Err(LimitError::ObsDim { got: d.obs_dim });
    }
    if !(1..=MAX_ACTION_DIM).contains(&d.action_dim) {
        return Err(LimitError::ActionDim { got: d.action_dim });
    }
    Ok(())
}

fn check_len(field: &'static str, got: usize, max: u32) -> Result<(), LimitError> {
    let got = u64::try_from(got).unwrap_or(u64::MAX);
    if got > u64::from(max) {
        return Err(LimitError::TooLong { field, got, max });
    }
    Ok(())
}

/// A heartbeat's descriptor, when it has one, within the limits.
///
/// # Errors
/// As [`check_descriptor`].
pub fn check_heartbeat(h: &v1::Heartbeat) -> Result<(), LimitError> {
    h.descriptor.as_ref().map_or(Ok(()), check_descriptor)
}

/// An observation's announced and actual length within [`MAX_OBS_DIM`].
///
/// # Errors
/// [`LimitError::TooLong`].
pub fn check_observation(o: &v1::Observation) -> Result<(), LimitError> {
    check_len(
        "Observation.dims",
        usize::try_from(o.dims).unwrap_or(usize::MAX),
        MAX_OBS_DIM,
    )?;
    check_len("Observation.values", o.values.len(), MAX_OBS_DIM)
}

/// A step report's vectors within the limits (their exact sizes are the stream's to check).
///
/// # Errors
/// [`LimitError::TooLong`] naming the field.
pub fn check_step_report(r: &v1::StepReport) -> Result<(), LimitError> {
    check_len("StepReport.next_obs", r.next_obs.len(), MAX_OBS_DIM)?;
    check_len("StepReport.a_n", r.a_n.len(), MAX_ACTION_DIM)?;
    check_len("StepReport.a_h", r.a_h.len(), MAX_ACTION_DIM)?;
    check_len("StepReport.a_b", r.a_b.len(), MAX_ACTION_DIM)
}

/// A step report's sequence number within [`SEQUENCE_WINDOW`] of its stream's `next`.
///
/// # Errors
/// [`LimitError::Sequence`].
pub fn check_sequence(next: u64, got: u64) -> Result<(), LimitError> {
    if got.abs_diff(next) > SEQUENCE_WINDOW {
        return Err(LimitError::Sequence { got, next });
    }
    Ok(())
}

/// A PolicyUpdate's version newer than `current` by at most [`VERSION_WINDOW`]: monotone,
/// and never a jump that would make every later genuine update look old.
///
/// # Errors
/// [`LimitError::Version`].
pub fn check_version(current: u64, got: u64) -> Result<(), LimitError> {
    if got <= current || got - current > VERSION_WINDOW {
        return Err(LimitError::Version { got, current });
    }
    Ok(())
}

/// Every value of a tensor finite.
///
/// # Errors
/// [`LimitError::NotFinite`] naming it.
pub fn check_finite(tensor: &str, data: &[f32]) -> Result<(), LimitError> {
    if data.iter().all(|x| x.is_finite()) {
        return Ok(());
    }
    Err(LimitError::NotFinite {
        tensor: tensor.to_owned(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn descriptor(obs_dim: u32, action_dim: u32) -> v1::StreamDescriptor {
        v1::StreamDescriptor {
            obs_dim,
            action_dim,
            obs_layout: String::new(),
        }
    }

    #[test]
    fn descriptors_outside_the_limits_are_refused() {
        assert_eq!(check_descriptor(&descriptor(259, 2)), Ok(()));
        assert_eq!(
            check_descriptor(&descriptor(MAX_OBS_DIM, MAX_ACTION_DIM)),
            Ok(())
        );
        for (o, a) in [(4_000_000_000, 2), (0, 2), (MAX_OBS_DIM + 1, 2)] {
            let e = check_descriptor(&descriptor(o, a)).unwrap_err();
            assert_eq!(e, LimitError::ObsDim { got: o });
            assert!(e.to_string().contains("1..=4096"), "{e}");
        }
        for a in [0, MAX_ACTION_DIM + 1, u32::MAX] {
            let e = check_descriptor(&descriptor(259, a)).unwrap_err();
            assert_eq!(e.kind(), RefusalKind::InvalidDescriptor);
        }
    }

    #[test]
    fn windows_bound_sequences_and_versions() {
        assert!(check_sequence(100, 100 + SEQUENCE_WINDOW).is_ok());
        assert!(check_sequence(100, 101 + SEQUENCE_WINDOW).is_err());
        assert!(check_sequence(SEQUENCE_WINDOW + 5, 5).is_ok());
        assert!(check_sequence(SEQUENCE_WINDOW + 5, 4).is_err());
        assert!(check_sequence(0, 1_000_000_000_000_000).is_err());
        assert!(check_sequence(u64::MAX, 0).is_err());
        assert!(check_version(0, 1).is_ok());
        assert!(check_version(0, VERSION_WINDOW).is_ok());
        assert!(check_version(0, VERSION_WINDOW + 1).is_err());
        assert!(check_version(0, 1 << 63).is_err());
        assert!(check_version(5, 5).is_err(), "not newer");
        assert!(check_version(5, 4).is_err(), "older");
        assert!(check_version(u64::MAX, 0).is_err());
    }

    #[test]
    fn refusals_count_by_kind_and_say_which_is_first() {
        let mut r = Refusals::default();
        let seq = LimitError::Sequence { got: 9, next: 0 };
        assert!(r.count(&seq));
        assert!(!r.count(&seq));
        assert!(r.count(&LimitError::NotFinite { tensor: "t".into() }));
        assert_eq!((r.out_of_window_sequences, r.non_finite_updates), (2, 1));
        assert_eq!(r.total(), 3);
        assert_eq!(
            r.describe(),
            "out_of_window_sequences 2, non_finite_updates 1"
        );
        let mut sum = Refusals::default();
        sum.add(&r);
        sum.add(&r);
        assert_eq!(sum.total(), 6);
        assert_eq!(Refusals::default().describe(), "");
    }

    #[test]
    fn vector_lengths_are_bounded() {
        let mut r = v1::StepReport {
            next_obs: vec![0.0; MAX_OBS_DIM as usize],
            a_n: vec![0.0; 2],
            ..Default::default()
        };
        assert_eq!(check_step_report(&r), Ok(()));
        r.a_b = vec![0.0; MAX_ACTION_DIM as usize + 1];
        let e = check_step_report(&r).unwrap_err();
        assert!(
            e.to_string().starts_with("StepReport.a_b has 17 values"),
            "{e}"
        );
        let o = v1::Observation {
            dims: u32::MAX,
            ..Default::default()
        };
        assert_eq!(
            check_observation(&o).unwrap_err().kind(),
            RefusalKind::OversizedMessage
        );
        assert!(check_finite("w", &[0.0, 1.0]).is_ok());
        assert!(check_finite("w", &[0.0, f32::NAN]).is_err());
        assert!(check_finite("w", &[f32::NEG_INFINITY]).is_err());
    }
}
