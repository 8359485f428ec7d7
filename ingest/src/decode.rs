//! Decoders keyed by (schema encoding, schema name), so other encodings (ROS 2 CDR from a
//! vehicle's own logs) are one more entry that yields the same [`StreamMessage`]s.

use std::collections::HashMap;
use std::sync::Arc;

use hdsac_schemas::limits::{self, LimitError};
use hdsac_schemas::{SCHEMA_ENCODING_PROTOBUF, names, v1};

/// The messages the assembler and inspect use, whatever encoding they came in.
#[derive(Clone, Debug, PartialEq)]
pub enum StreamMessage {
    Observation(v1::Observation),
    Step(v1::StepReport),
    Episode(v1::EpisodeEvent),
    Heartbeat(v1::Heartbeat),
}

impl StreamMessage {
    /// The message's header (whose vehicle id streams are assembled by).
    #[must_use]
    pub fn header(&self) -> Option<&v1::Header> {
        match self {
            Self::Observation(o) => o.header.as_ref(),
            Self::Step(r) => r.header.as_ref(),
            Self::Episode(e) => e.header.as_ref(),
            Self::Heartbeat(h) => h.header.as_ref(),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    #[error("{schema}: {message}")]
    Malformed {
        schema: &'static str,
        message: String,
    },
    /// Well-formed, but outside the wire's limits ([`hdsac_schemas::limits`]); `vehicle_id` is
    /// the header's, for counting per vehicle.
    #[error("{schema} of {vehicle_id:?} refused: {error}")]
    Refused {
        schema: &'static str,
        vehicle_id: String,
        error: LimitError,
    },
}

/// Turns one message's bytes into a [`StreamMessage`].
pub trait Decoder: Send + Sync + std::fmt::Debug {
    /// # Errors
    /// [`DecodeError`] when the bytes are not a valid message of this schema.
    fn decode(&self, data: &[u8]) -> Result<StreamMessage, DecodeError>;
}

/// The `repeated float` field of a message with this tag, if it has one.
type FloatField<M> = fn(&mut M, u32) -> Option<&mut Vec<f32>>;

/// A message's limits check ([`hdsac_schemas::limits`]), and its header (whose vehicle a
/// refusal is counted for).
type Check<M> = fn(&M) -> Result<(), LimitError>;
type HeaderOf<M> = fn(&M) -> Option<&v1::Header>;

#[derive(Debug)]
struct Protobuf<M> {
    schema: &'static str,
    wrap: fn(M) -> StreamMessage,
    floats: FloatField<M>,
    check: Check<M>,
    header: HeaderOf<M>,
}

impl<M: prost::Message + Default + Send + Sync + std::fmt::Debug> Decoder for Protobuf<M> {
    fn decode(&self, data: &[u8]) -> Result<StreamMessage, DecodeError> {
        let msg = decode_with_packed_floats(data, self.floats).map_err(|message| {
            DecodeError::Malformed {
                schema: self.schema,
                message,
            }
        })?;
        // The one place every reader (learner, session, ingest) bounds what a peer sent.
        (self.check)(&msg).map_err(|error| DecodeError::Refused {
            schema: self.schema,
            vehicle_id: (self.header)(&msg).map_or_else(String::new, |h| h.vehicle_id.clone()),
            error,
        })?;
        Ok((self.wrap)(msg))
    }
}

/// Decodes `M`, reading packed `repeated float` fields with one bounds check per field: prost's
/// element-by-element loop (and the reallocations of its growing Vec) dominated ingest time.
/// Every other field, unpacked floats included, goes through prost's own `merge_field`.
fn decode_with_packed_floats<M: prost::Message + Default>(
    mut buf: &[u8],
    floats: FloatField<M>,
) -> Result<M, String> {
    use prost::encoding::{DecodeContext, WireType, decode_key, decode_varint};
    let mut msg = M::default();
    while !buf.is_empty() {
        let (tag, wire_type) = decode_key(&mut buf).map_err(|e| e.to_string())?;
        if wire_type == WireType::LengthDelimited
            && let Some(values) = floats(&mut msg, tag)
        {
            let len = decode_varint(&mut buf).map_err(|e| e.to_string())?;
            let len = usize::try_from(len).unwrap_or(usize::MAX);
            if len > buf.len() || len % 4 != 0 {
                return Err(format!("packed float field {tag}: bad length {len}"));
            }
            let (packed, rest) = buf.split_at(len);
            values.reserve(len / 4);
            values.extend(
                packed
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0; 4]))),
            );
            buf = rest;
            continue;
        }
        msg.merge_field(tag, wire_type, &mut buf, DecodeContext::default())
            .map_err(|e| e.to_string())?;
    }
    Ok(msg)
}

fn no_floats<M>(_: &mut M, _: u32) -> Option<&mut Vec<f32>> {
    None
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

    /// The hdsac protobuf decoders (Observation, StepReport, EpisodeEvent, Heartbeat), each
    /// refusing what is outside the wire's limits ([`DecodeError::Refused`]).
    #[must_use]
    pub fn hdsac() -> Self {
        let mut r = Self::empty();
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::OBSERVATION,
            Arc::new(Protobuf::<v1::Observation> {
                schema: names::OBSERVATION,
                wrap: StreamMessage::Observation,
                floats: |m, tag| (tag == 2).then_some(&mut m.values),
                check: limits::check_observation,
                header: |m| m.header.as_ref(),
            }),
        );
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::STEP_REPORT,
            Arc::new(Protobuf::<v1::StepReport> {
                schema: names::STEP_REPORT,
                wrap: StreamMessage::Step,
                floats: |m, tag| match tag {
                    2 => Some(&mut m.next_obs),
                    3 => Some(&mut m.a_n),
                    4 => Some(&mut m.a_h),
                    6 => Some(&mut m.a_b),
                    _ => None,
                },
                check: limits::check_step_report,
                header: |m| m.header.as_ref(),
            }),
        );
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::EPISODE_EVENT,
            Arc::new(Protobuf::<v1::EpisodeEvent> {
                schema: names::EPISODE_EVENT,
                wrap: StreamMessage::Episode,
                floats: no_floats,
                check: |_| Ok(()),
                header: |m| m.header.as_ref(),
            }),
        );
        r.register(
            SCHEMA_ENCODING_PROTOBUF,
            names::HEARTBEAT,
            Arc::new(Protobuf::<v1::Heartbeat> {
                schema: names::HEARTBEAT,
                wrap: StreamMessage::Heartbeat,
                floats: no_floats,
                check: limits::check_heartbeat,
                header: |m| m.header.as_ref(),
            }),
        );
        r
    }

    /// Adds or replaces the decoder for one (schema encoding, schema name).
    pub fn register(&mut self, encoding: &str, schema_name: &str, decoder: Arc<dyn Decoder>) {
        self.decoders
            .insert((encoding.to_owned(), schema_name.to_owned()), decoder);
    }

    /// Decodes one message (a live subscriber's path: zenoh gives the schema name with the
    /// payload). `Ok(None)`: no decoder for this schema.
    ///
    /// # Errors
    /// [`DecodeError`] when the decoder refuses the bytes.
    pub fn decode(
        &self,
        encoding: &str,
        schema_name: &str,
        data: &[u8],
    ) -> Result<Option<StreamMessage>, DecodeError> {
        self.decoders
            .get(&(encoding.to_owned(), schema_name.to_owned()))
            .map(|d| d.decode(data))
            .transpose()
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
        // Packed floats whose length is not a multiple of 4, or runs past the end.
        assert!(d.decode(&[0x12, 0x03, 0, 0, 0]).is_err());
        assert!(d.decode(&[0x12, 0x08, 0, 0, 0, 0]).is_err());
    }

    #[test]
    fn messages_outside_the_limits_are_refused_with_their_vehicle() {
        let r = DecoderRegistry::hdsac();
        let d = r.get("protobuf", names::HEARTBEAT).unwrap();
        let forged = |obs_dim, action_dim| v1::Heartbeat {
            header: Some(v1::Header {
                vehicle_id: "v1".into(),
                ..Default::default()
            }),
            role: "vehicle".into(),
            descriptor: Some(v1::StreamDescriptor {
                obs_dim,
                action_dim,
                obs_layout: "forged".into(),
            }),
            ..Default::default()
        };
        for (o, a) in [(4_000_000_000, 2), (0, 2), (259, 0)] {
            let e = d.decode(&forged(o, a).encode_to_vec()).unwrap_err();
            let DecodeError::Refused {
                vehicle_id, error, ..
            } = &e
            else {
                panic!("{e}");
            };
            assert_eq!(vehicle_id, "v1");
            assert_eq!(error.kind(), limits::RefusalKind::InvalidDescriptor, "{e}");
        }
        let ok = forged(259, 2);
        assert_eq!(
            d.decode(&ok.encode_to_vec()),
            Ok(StreamMessage::Heartbeat(ok))
        );
        // A heartbeat without a descriptor (the learner's, an actor's) has nothing to bound.
        let learner = v1::Heartbeat {
            role: "learner".into(),
            trained_through: u64::MAX,
            ..Default::default()
        };
        assert!(d.decode(&learner.encode_to_vec()).is_ok());
        let d = r.get("protobuf", names::STEP_REPORT).unwrap();
        let long = v1::StepReport {
            a_n: vec![0.0; 17],
            ..Default::default()
        };
        assert!(matches!(
            d.decode(&long.encode_to_vec()),
            Err(DecodeError::Refused { .. })
        ));
    }

    #[test]
    fn fast_float_path_agrees_with_prost() {
        let msg = v1::StepReport {
            header: Some(v1::Header {
                vehicle_id: "v".into(),
                sequence: 9,
                stamp_ns: -3,
                episode_id: 4,
                step: 2,
            }),
            next_obs: (0..259).map(|i| i as f32 * 0.25 - 7.0).collect(),
            a_n: vec![0.5, -1.0],
            a_h: vec![f32::MIN_POSITIVE, 1e30],
            has_human: true,
            a_b: vec![-0.0, 0.75],
            takeover: true,
            reward: 2.5,
            cost: 1.0,
            outcome: Some(v1::Outcome {
                success: true,
                speed: 3.0,
                ..Default::default()
            }),
            policy_version: 12,
            ..Default::default()
        };
        let bytes = msg.encode_to_vec();
        let r = DecoderRegistry::hdsac();
        let d = r.get("protobuf", names::STEP_REPORT).unwrap();
        assert_eq!(d.decode(&bytes), Ok(StreamMessage::Step(msg.clone())));
        // A repeated field split in two packed runs is concatenated, as protobuf requires.
        let mut split = v1::StepReport {
            a_n: vec![1.0],
            ..Default::default()
        }
        .encode_to_vec();
        split.extend(
            v1::StepReport {
                a_n: vec![2.0, 3.0],
                ..Default::default()
            }
            .encode_to_vec(),
        );
        let Ok(StreamMessage::Step(s)) = d.decode(&split) else {
            panic!("split packed field did not decode");
        };
        assert_eq!(s.a_n, vec![1.0, 2.0, 3.0]);
        // Unpacked encoding (wire type 5 per element) goes through prost and still decodes.
        let unpacked = [0x1d, 0, 0, 0x80, 0x3f, 0x1d, 0, 0, 0, 0x40];
        let Ok(StreamMessage::Step(u)) = d.decode(&unpacked) else {
            panic!("unpacked floats did not decode");
        };
        assert_eq!(u.a_n, vec![1.0, 2.0]);
        let o = v1::Observation {
            header: msg.header.clone(),
            values: msg.next_obs.clone(),
            dims: 259,
        };
        let d = r.get("protobuf", names::OBSERVATION).unwrap();
        assert_eq!(
            d.decode(&o.encode_to_vec()),
            Ok(StreamMessage::Observation(o))
        );
    }

    /// Fuzzing the decode boundary: arbitrary bytes on every decoder, and arbitrary field
    /// values encoded as a peer would send them. Case counts keep the set to about a second.
    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        fn header() -> impl Strategy<Value = Option<v1::Header>> {
            proptest::option::of(
                (any::<u64>(), any::<i64>(), any::<u64>(), any::<u32>()).prop_map(
                    |(sequence, stamp_ns, episode_id, step)| v1::Header {
                        vehicle_id: "v".into(),
                        sequence,
                        stamp_ns,
                        episode_id,
                        step,
                    },
                ),
            )
        }

        /// Mostly small vectors, sometimes past the limits.
        fn floats(max: usize) -> impl Strategy<Value = Vec<f32>> {
            prop_oneof![
                4 => prop::collection::vec(any::<f32>(), 0..8),
                1 => prop::collection::vec(Just(0.5f32), max - 2..max + 3),
            ]
        }

        fn descriptor() -> impl Strategy<Value = Option<v1::StreamDescriptor>> {
            proptest::option::of(
                (
                    prop_oneof![any::<u32>(), 0..5000u32],
                    prop_oneof![any::<u32>(), 0..20u32],
                )
                    .prop_map(|(obs_dim, action_dim)| v1::StreamDescriptor {
                        obs_dim,
                        action_dim,
                        obs_layout: "x".into(),
                    }),
            )
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

            #[test]
            fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
                let r = DecoderRegistry::hdsac();
                for name in [names::OBSERVATION, names::STEP_REPORT, names::EPISODE_EVENT, names::HEARTBEAT] {
                    let _ = r.decode("protobuf", name, &bytes);
                }
            }

            #[test]
            fn a_heartbeat_decodes_only_within_the_limits(
                header in header(),
                descriptor in descriptor(),
                role in "[a-z]{0,8}",
                counters in any::<[u64; 5]>(),
            ) {
                let hb = v1::Heartbeat {
                    header,
                    role,
                    descriptor,
                    trained_through: counters[0],
                    steps: counters[1],
                    stale_actions: counters[2],
                    invalid_actions: counters[3],
                    watchdog_stops: counters[4],
                };
                let within = limits::check_heartbeat(&hb).is_ok();
                let got = DecoderRegistry::hdsac().decode("protobuf", names::HEARTBEAT, &hb.encode_to_vec());
                match got {
                    Ok(Some(StreamMessage::Heartbeat(h))) => {
                        prop_assert!(within);
                        prop_assert_eq!(h, hb);
                    }
                    Err(DecodeError::Refused { error, .. }) => {
                        prop_assert!(!within);
                        prop_assert_eq!(error.kind(), limits::RefusalKind::InvalidDescriptor);
                    }
                    other => prop_assert!(false, "{other:?}"),
                }
            }

            #[test]
            fn a_step_report_or_observation_decodes_only_within_the_limits(
                header in header(),
                next_obs in floats(limits::MAX_OBS_DIM as usize),
                a_n in floats(limits::MAX_ACTION_DIM as usize),
                a_h in floats(limits::MAX_ACTION_DIM as usize),
                a_b in floats(limits::MAX_ACTION_DIM as usize),
                flags in any::<[bool; 5]>(),
                reward in any::<f32>(),
                cost in any::<f32>(),
                policy_version in any::<u64>(),
                dims in any::<u32>(),
            ) {
                let r = DecoderRegistry::hdsac();
                let step = v1::StepReport {
                    header: header.clone(),
                    next_obs: next_obs.clone(),
                    a_n, a_h, a_b,
                    has_human: flags[0],
                    takeover: flags[1],
                    takeover_start: flags[2],
                    reward, cost,
                    terminated: flags[3],
                    truncated: flags[4],
                    outcome: None,
                    policy_version,
                    watchdog_stop: false,
                };
                let got = r.decode("protobuf", names::STEP_REPORT, &step.encode_to_vec());
                match (limits::check_step_report(&step), got) {
                    // Compared as bytes: NaN payloads are not equal to themselves.
                    (Ok(()), Ok(Some(StreamMessage::Step(s)))) => {
                        prop_assert_eq!(s.encode_to_vec(), step.encode_to_vec());
                    }
                    (Err(_), Err(DecodeError::Refused { .. })) => {}
                    (want, got) => prop_assert!(false, "{want:?} {got:?}"),
                }
                let obs = v1::Observation { header, values: next_obs, dims };
                let got = r.decode("protobuf", names::OBSERVATION, &obs.encode_to_vec());
                prop_assert_eq!(limits::check_observation(&obs).is_ok(), got.is_ok());
            }
        }
    }
}
