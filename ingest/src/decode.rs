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
