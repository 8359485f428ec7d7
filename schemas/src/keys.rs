//! Vehicle ids, zenoh key expressions and MCAP topic names.
//!
//! A topic name is the zenoh key expression itself (`hdsac/v1/<vehicle>/<suffix>`), so a
//! recording's channels map one-to-one onto what was on the wire.

use std::fmt;
use std::str::FromStr;

use crate::names;

/// Longest accepted vehicle id.
pub const MAX_VEHICLE_ID_LEN: usize = 64;

/// A vehicle id that is safe as one zenoh key segment and one path component:
/// `[A-Za-z0-9_-]{1,64}`.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(transparent)]
pub struct VehicleId(String);

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum VehicleIdError {
    #[error("vehicle id is empty")]
    Empty,
    #[error("vehicle id is {len} bytes long, at most {max} allowed")]
    TooLong { len: usize, max: usize },
    #[error("vehicle id {id:?} has {found:?} at byte {at}; only A-Z a-z 0-9 _ - are allowed")]
    BadChar { id: String, found: char, at: usize },
}

impl VehicleId {
    /// # Errors
    /// See [`VehicleIdError`].
    pub fn new(id: impl Into<String>) -> Result<Self, VehicleIdError> {
        let id = id.into();
        if id.is_empty() {
            return Err(VehicleIdError::Empty);
        }
        if id.len() > MAX_VEHICLE_ID_LEN {
            return Err(VehicleIdError::TooLong {
                len: id.len(),
                max: MAX_VEHICLE_ID_LEN,
            });
        }
        if let Some((at, found)) = id
            .char_indices()
            .find(|(_, c)| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
        {
            return Err(VehicleIdError::BadChar { id, found, at });
        }
        Ok(Self(id))
    }

    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for VehicleId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for VehicleId {
    type Err = VehicleIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl<'de> serde::Deserialize<'de> for VehicleId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::new(s).map_err(serde::de::Error::custom)
    }
}

/// Prefix of every key expression and topic.
pub const KEY_PREFIX: &str = "hdsac/v1";

/// The per-vehicle streams.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    Obs,
    Act,
    Human,
    Step,
    Episode,
    Policy,
    Heartbeat,
    /// Top-down view (foxglove.SceneUpdate); recorded for viewers, not used for learning.
    Scene,
}

impl Topic {
    pub const ALL: [Topic; 8] = [
        Topic::Obs,
        Topic::Act,
        Topic::Human,
        Topic::Step,
        Topic::Episode,
        Topic::Policy,
        Topic::Heartbeat,
        Topic::Scene,
    ];

    /// Last key segment.
    #[must_use]
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::Obs => "obs",
            Topic::Act => "act",
            Topic::Human => "human",
            Topic::Step => "step",
            Topic::Episode => "episode",
            Topic::Policy => "policy",
            Topic::Heartbeat => "heartbeat",
            Topic::Scene => "scene",
        }
    }

    /// Full protobuf name of the payload.
    #[must_use]
    pub fn message_name(self) -> &'static str {
        match self {
            Topic::Obs => names::OBSERVATION,
            Topic::Act => names::ACTION_COMMAND,
            Topic::Human => names::HUMAN_INPUT,
            Topic::Step => names::STEP_REPORT,
            Topic::Episode => names::EPISODE_EVENT,
            Topic::Policy => names::POLICY_UPDATE,
            Topic::Heartbeat => names::HEARTBEAT,
            Topic::Scene => names::SCENE_UPDATE,
        }
    }

    /// Zenoh key expression for one vehicle, e.g. `hdsac/v1/ego/step`.
    #[must_use]
    pub fn key_expr(self, vehicle: &VehicleId) -> String {
        format!("{KEY_PREFIX}/{vehicle}/{}", self.suffix())
    }

    /// Key expression matching this topic of every vehicle, e.g. `hdsac/v1/*/step`.
    #[must_use]
    pub fn key_expr_all_vehicles(self) -> String {
        format!("{KEY_PREFIX}/*/{}", self.suffix())
    }

    /// MCAP topic name: the key expression.
    #[must_use]
    pub fn mcap_topic(self, vehicle: &VehicleId) -> String {
        self.key_expr(vehicle)
    }

    /// Splits a topic or key back into vehicle and stream; `None` for foreign names.
    #[must_use]
    pub fn parse(topic: &str) -> Option<(VehicleId, Topic)> {
        let rest = topic.strip_prefix('/').unwrap_or(topic);
        let rest = rest.strip_prefix(KEY_PREFIX)?.strip_prefix('/')?;
        let (vehicle, suffix) = rest.split_once('/')?;
        let topic = Topic::ALL.into_iter().find(|t| t.suffix() == suffix)?;
        Some((VehicleId::new(vehicle).ok()?, topic))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicle_ids_are_validated() {
        assert!(VehicleId::new("ugv-01_a").is_ok());
        assert_eq!(VehicleId::new(""), Err(VehicleIdError::Empty));
        assert!(matches!(
            VehicleId::new("a/b"),
            Err(VehicleIdError::BadChar {
                found: '/',
                at: 1,
                ..
            })
        ));
        assert!(matches!(
            VehicleId::new("x".repeat(65)),
            Err(VehicleIdError::TooLong { len: 65, .. })
        ));
        assert!(serde_json::from_str::<VehicleId>("\"a*\"").is_err());
    }

    #[test]
    fn keys_round_trip() {
        let v = VehicleId::new("ego").expect("valid");
        assert_eq!(Topic::Step.key_expr(&v), "hdsac/v1/ego/step");
        assert_eq!(
            Topic::Heartbeat.key_expr_all_vehicles(),
            "hdsac/v1/*/heartbeat"
        );
        for t in Topic::ALL {
            assert_eq!(Topic::parse(&t.mcap_topic(&v)), Some((v.clone(), t)));
        }
        assert_eq!(Topic::parse("hdsac/v1/ego/nope"), None);
        assert_eq!(Topic::parse("/other/ego/step"), None);
    }
}
