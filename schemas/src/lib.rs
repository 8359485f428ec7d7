//! Protobuf messages, zenoh keys, MCAP topics and the replay-table Arrow schema of hdsac.
//!
//! Everything two crates must agree on about bytes and names lives here, once.

pub mod keys;
pub mod limits;
pub mod table;

pub use keys::{Topic, VehicleId, VehicleIdError};
pub use table::{FormatVersion, TABLE_FORMAT_VERSION, replay_table_schema};

/// Generated prost types of package `hdsac.v1`.
#[allow(clippy::all, clippy::pedantic, missing_debug_implementations)]
pub mod v1 {
    include!(concat!(env!("OUT_DIR"), "/hdsac.v1.rs"));
}

/// Generated prost types of the foxglove subset (package `foxglove`).
#[allow(clippy::all, clippy::pedantic, missing_debug_implementations)]
pub mod foxglove {
    include!(concat!(env!("OUT_DIR"), "/foxglove.rs"));
}

/// Well-known types the foxglove schemas use.
#[allow(clippy::all, clippy::pedantic, missing_debug_implementations)]
pub mod google {
    pub mod protobuf {
        include!(concat!(env!("OUT_DIR"), "/google.protobuf.rs"));
    }
}

/// Serialized `FileDescriptorSet` of `hdsac/v1/hdsac.proto`: the MCAP schema data of every
/// hdsac message.
pub const HDSAC_V1_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/hdsac_v1.fds"));

/// Serialized `FileDescriptorSet` of the foxglove subset and its google.protobuf imports.
pub const FOXGLOVE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/foxglove.fds"));

/// MCAP schema encoding of our schemas (a FileDescriptorSet).
pub const SCHEMA_ENCODING_PROTOBUF: &str = "protobuf";
/// MCAP message encoding of our messages.
pub const MESSAGE_ENCODING_PROTOBUF: &str = "protobuf";
/// Zenoh payload encoding; the schema is the full message name.
pub const ZENOH_ENCODING_PROTOBUF: &str = "application/protobuf";

/// Protobuf package of the wire protocol.
pub const PACKAGE: &str = "hdsac.v1";

/// Full protobuf names (the MCAP schema names).
pub mod names {
    pub const HEADER: &str = "hdsac.v1.Header";
    pub const OBSERVATION: &str = "hdsac.v1.Observation";
    pub const ACTION_COMMAND: &str = "hdsac.v1.ActionCommand";
    pub const HUMAN_INPUT: &str = "hdsac.v1.HumanInput";
    pub const STEP_REPORT: &str = "hdsac.v1.StepReport";
    pub const EPISODE_EVENT: &str = "hdsac.v1.EpisodeEvent";
    pub const POLICY_UPDATE: &str = "hdsac.v1.PolicyUpdate";
    pub const HEARTBEAT: &str = "hdsac.v1.Heartbeat";
    pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
}

/// A message type with a known full protobuf name and descriptor set.
pub trait NamedMessage: prost::Message + Default {
    /// Full protobuf name, e.g. `hdsac.v1.StepReport`.
    const FULL_NAME: &'static str;
    /// The FileDescriptorSet that defines it.
    const DESCRIPTOR_SET: &'static [u8];
}

macro_rules! named {
    ($ty:ty, $name:expr, $set:expr) => {
        impl NamedMessage for $ty {
            const FULL_NAME: &'static str = $name;
            const DESCRIPTOR_SET: &'static [u8] = $set;
        }
    };
}

named!(v1::Observation, names::OBSERVATION, HDSAC_V1_DESCRIPTOR_SET);
named!(
    v1::ActionCommand,
    names::ACTION_COMMAND,
    HDSAC_V1_DESCRIPTOR_SET
);
named!(v1::HumanInput, names::HUMAN_INPUT, HDSAC_V1_DESCRIPTOR_SET);
named!(v1::StepReport, names::STEP_REPORT, HDSAC_V1_DESCRIPTOR_SET);
named!(
    v1::EpisodeEvent,
    names::EPISODE_EVENT,
    HDSAC_V1_DESCRIPTOR_SET
);
named!(
    v1::PolicyUpdate,
    names::POLICY_UPDATE,
    HDSAC_V1_DESCRIPTOR_SET
);
named!(v1::Heartbeat, names::HEARTBEAT, HDSAC_V1_DESCRIPTOR_SET);
named!(
    foxglove::SceneUpdate,
    names::SCENE_UPDATE,
    FOXGLOVE_DESCRIPTOR_SET
);

#[cfg(test)]
mod tests {
    use prost::Message as _;

    use super::*;

    #[test]
    fn descriptor_sets_define_every_named_message() {
        // A FileDescriptorSet is `repeated FileDescriptorProto file = 1`; decode just enough to
        // find the package and message names without pulling prost-reflect in.
        #[derive(Clone, PartialEq, prost::Message)]
        struct Fds {
            #[prost(message, repeated, tag = "1")]
            file: Vec<Fdp>,
        }
        #[derive(Clone, PartialEq, prost::Message)]
        struct Fdp {
            #[prost(string, optional, tag = "2")]
            package: Option<String>,
            #[prost(message, repeated, tag = "4")]
            message_type: Vec<Dp>,
        }
        #[derive(Clone, PartialEq, prost::Message)]
        struct Dp {
            #[prost(string, optional, tag = "1")]
            name: Option<String>,
        }
        let full_names = |bytes: &[u8]| -> Vec<String> {
            let fds = Fds::decode(bytes).expect("descriptor set decodes");
            fds.file
                .iter()
                .flat_map(|f| {
                    let package = f.package.clone().unwrap_or_default();
                    f.message_type
                        .iter()
                        .map(move |m| format!("{package}.{}", m.name.clone().unwrap_or_default()))
                })
                .collect()
        };
        let hdsac = full_names(HDSAC_V1_DESCRIPTOR_SET);
        for name in [
            names::OBSERVATION,
            names::ACTION_COMMAND,
            names::HUMAN_INPUT,
            names::STEP_REPORT,
            names::EPISODE_EVENT,
            names::POLICY_UPDATE,
            names::HEARTBEAT,
        ] {
            assert!(
                hdsac.iter().any(|n| n == name),
                "{name} missing from {hdsac:?}"
            );
        }
        let fox = full_names(FOXGLOVE_DESCRIPTOR_SET);
        for name in [
            "foxglove.SceneUpdate",
            "foxglove.SceneEntity",
            "foxglove.CubePrimitive",
            "foxglove.LinePrimitive",
            "google.protobuf.Timestamp",
            "google.protobuf.Duration",
        ] {
            assert!(fox.iter().any(|n| n == name), "{name} missing from {fox:?}");
        }
    }

    #[test]
    fn step_report_round_trips() {
        let report = v1::StepReport {
            header: Some(v1::Header {
                vehicle_id: "ego".into(),
                sequence: 7,
                stamp_ns: 1,
                episode_id: 3,
                step: 2,
            }),
            next_obs: vec![1.0, 2.0],
            a_n: vec![0.5, -0.5],
            takeover: true,
            ..Default::default()
        };
        let bytes = report.encode_to_vec();
        assert_eq!(v1::StepReport::decode(bytes.as_slice()).ok(), Some(report));
    }
}
