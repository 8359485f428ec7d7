//! Decoders keyed by (schema encoding, schema name), so other encodings (ROS 2 CDR from a
//! vehicle's own logs) are one more entry that yields the same [`StreamMessage`]s.

use std::collections::HashMap;
use std::sync::Arc;

use hdsac_schemas::{SCHEMA_ENCODING_PROTOBUF, names, v1};

/// The messages the assembler and inspect use, whatever encoding they came in.
#[derive(Clone, Debug, PartialEq)]
pub enum StreamMessage {
    Observation(v1::Observation),
    Step(v1::StepReport),
    Episode(v1::EpisodeEvent),
    Heartbeat(v1::Heartbeat),
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    #[error("{schema}: {message}")]
    Malformed {
        schema: &'static str,
        message: String,
    },
}

/// Turns one message's bytes into a [`StreamMessage`].
pub trait Decoder: Send + Sync + std::fmt::Debug {
    /// # Errors
    /// [`DecodeError`] when the bytes are not a valid message of this schema.
    fn decode(&self, data: &[u8]) -> Result<StreamMessage, DecodeError>;
}

#[derive(Debug)]
struct Protobuf<M> {
    schema: &'static str,
    wrap: fn(M) -> StreamMessage,
}

impl<M: prost::Message + Default + Send + Sync + std::fmt::Debug> Decoder for Protobuf<M> {
    fn decode(&self, data: &[u8]) -> Result<StreamMessage, DecodeError> {
        M::decode(data)
            .map(self.wrap)
            .map_err(|e| DecodeError::Malformed {
                schema: self.schema,
                message: e.to_string(),
            })
    }
}

/// Decoders by (schema encoding, schema name).
#[derive(Clone, Debug, Default)]
pub struct DecoderRegistry {
    decoders: HashMap<(String, String), Arc<dyn Decoder>>,
}

impl DecoderRegistry {
    /// An empty registry.
    #[must_use]
    pub fn empty() -> Self {
        Self::default()
    }

    /// The hdsac protobuf decoders (Observation, StepReport, EpisodeEvent, Heartbeat).
    #[must_use]
    pub fn hdsac() -> Self {
        let mut r = Self::empty();
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::OBSERVATION,
            Arc::new(Protobuf::<v1::Observation> {
                schema: names::OBSERVATION,
                wrap: StreamMessage::Observation,
            }),
        );
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::STEP_REPORT,
            Arc::new(Protobuf::<v1::StepReport> {
                schema: names::STEP_REPORT,
                wrap: StreamMessage::Step,
            }),
        );
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::EPISODE_EVENT,
            Arc::new(Protobuf::<v1::EpisodeEvent> {
                schema: names::EPISODE_EVENT,
                wrap: StreamMessage::Episode,
            }),
        );
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::HEARTBEAT,
            Arc::new(Protobuf::<v1::Heartbeat> {
                schema: names::HEARTBEAT,
                wrap: StreamMessage::Heartbeat,
            }),
        );
        r
    }

    /// Adds or replaces the decoder for one (schema encoding, schema name).
    pub fn register(&mut self, encoding: &str, schema_name: &str, decoder: Arc<dyn Decoder>) {
        self.decoders
            .insert((encoding.to_owned(), schema_name.to_owned()), decoder);
    }

    #[must_use]
    pub fn get(&self, encoding: &str, schema_name: &str) -> Option<Arc<dyn Decoder>> {
        self.decoders
            .get(&(encoding.to_owned(), schema_name.to_owned()))
            .cloned()
    }
}

/// Schemas that are recorded but carry nothing the assembler needs: not "unknown".
#[must_use]
pub fn is_known_unused(encoding: &str, schema_name: &str) -> bool {
    encoding == SCHEMA_ENCODING_PROTOBUF
        && matches!(
            schema_name,
            names::ACTION_COMMAND | names::HUMAN_INPUT | names::POLICY_UPDATE | names::SCENE_UPDATE
        )
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[derive(Debug)]
    struct Fixed;
    impl Decoder for Fixed {
        fn decode(&self, _data: &[u8]) -> Result<StreamMessage, DecodeError> {
            Ok(StreamMessage::Heartbeat(v1::Heartbeat::default()))
        }
    }

    #[test]
    fn lookup_is_by_encoding_and_name() {
        let mut r = DecoderRegistry::hdsac();
        assert!(r.get("protobuf", names::STEP_REPORT).is_some());
        assert!(r.get("ros2msg", names::STEP_REPORT).is_none());
        assert!(r.get("protobuf", "hdsac.v1.Nope").is_none());
        r.register("cdr", "hdsac_msgs/msg/Step", Arc::new(Fixed));
        let d = r.get("cdr", "hdsac_msgs/msg/Step").unwrap();
        assert!(matches!(
            d.decode(&[1, 2, 3]),
            Ok(StreamMessage::Heartbeat(_))
        ));
    }

    #[test]
    fn protobuf_decoder_round_trips_and_refuses_garbage() {
        let r = DecoderRegistry::hdsac();
        let d = r.get("protobuf", names::STEP_REPORT).unwrap();
        let msg = v1::StepReport {
            reward: 1.5,
            next_obs: vec![1.0, 2.0],
            ..Default::default()
        };
        assert_eq!(d.decode(&msg.encode_to_vec()), Ok(StreamMessage::Step(msg)));
        // Field 1 as a length-delimited value running past the end.
        assert!(d.decode(&[0x0a, 0x7f, 1]).is_err());
    }
}
