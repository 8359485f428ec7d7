//! ROS 2 topics on a zenoh session, spoken natively: a publisher of one pinned message type on
//! its key ([`KeyStyle`]: rmw_zenoh's typed keys with the per-sample attachment, or
//! zenoh-bridge-ros2dds's plain topic), and an inbox of several topics whose samples arrive in
//! order with the topic they belong to and whether their type hash matches. Shared by the UGV
//! adapter (`ugv`) and its stand-in (`ugv_standin`).

use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::mpsc;

use hdsac_ros2::cdr::Endian;
use hdsac_ros2::keys::{self, Attachment, KeyStyle};
use hdsac_ros2::msgs::RosMessage;
use zenoh::Wait;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;

use crate::error::OnlineError;
use crate::net::now_ns;

fn key_error(what: &str, e: &keys::KeyError) -> OnlineError {
    OnlineError::zenoh(what.to_owned(), e)
}

/// A publisher of `M` on one ROS 2 topic. With rmw_zenoh keys every sample carries the
/// attachment (sequence number from 1, source timestamp, GID), as rmw_zenoh's own publishers.
#[derive(Debug)]
pub struct Ros2Publisher<M> {
    publisher: Publisher<'static>,
    style: KeyStyle,
    sequence: AtomicI64,
    gid: [u8; 16],
    _message: std::marker::PhantomData<fn(&M)>,
}

impl<M: RosMessage> Ros2Publisher<M> {
    /// `gid` identifies the publisher to rmw_zenoh subscribers (any 16 bytes stable per
    /// publisher: see [`Attachment::source_gid`]).
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] for a bad topic name or a failed declaration.
    pub fn new(
        session: &zenoh::Session,
        style: KeyStyle,
        topic: &str,
        gid: [u8; 16],
    ) -> Result<Self, OnlineError> {
        let key = keys::topic_key_of::<M>(style, topic)
            .map_err(|e| key_error(&format!("topic {topic}"), &e))?;
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| OnlineError::zenoh(format!("declare publisher {key}"), e))?;
        Ok(Self {
            publisher,
            style,
            sequence: AtomicI64::new(0),
            gid,
            _message: std::marker::PhantomData,
        })
    }

    /// Publishes `msg` in little-endian CDR (what ROS 2 on x86 and ARM writes).
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] when the put fails (session closed).
    pub fn put(&self, msg: &M) -> Result<(), OnlineError> {
        let payload = msg.to_cdr(Endian::Little);
        let put = self.publisher.put(payload);
        let put = match self.style {
            KeyStyle::RmwZenoh { .. } => {
                let attachment = Attachment {
                    sequence_number: self.sequence.fetch_add(1, Ordering::Relaxed) + 1,
                    source_timestamp_ns: now_ns(),
                    source_gid: self.gid,
                };
                put.attachment(attachment.encode().to_vec())
            }
            KeyStyle::BridgeRos2Dds => put,
        };
        put.wait().map_err(|e| OnlineError::zenoh("ros2 put", e))
    }
}

/// One sample of a subscribed topic.
#[derive(Clone, Debug)]
pub struct Ros2Sample {
    /// The ROS 2 topic it was subscribed as (its index in [`Ros2Inbox::subscribe`]'s list).
    pub topic: usize,
    pub key: String,
    pub payload: Vec<u8>,
    /// Receiver's clock (ns since the epoch) when zenoh handed it over.
    pub arrived_ns: i64,
    /// rmw_zenoh: the key's type hash is the expected one (false: another version of the type,
    /// to be refused and counted). Always true for bridge keys, which carry no type.
    pub type_matches: bool,
    /// rmw_zenoh: the decoded attachment (`None` when absent or malformed).
    pub attachment: Option<Attachment>,
}

/// The subscriptions of several topics into one channel (samples in arrival order).
#[derive(Debug)]
pub struct Ros2Inbox {
    pub rx: mpsc::Receiver<Ros2Sample>,
    _subs: Vec<Subscriber<()>>,
}

/// A topic to subscribe: its name, type name and type hash.
pub type TopicSpec = (String, &'static str, &'static str);

impl Ros2Inbox {
    /// Subscribes every topic of `topics`; a sample's `topic` is its index there.
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] for a bad topic name or a failed declaration.
    pub fn subscribe(
        session: &zenoh::Session,
        style: KeyStyle,
        topics: &[TopicSpec],
    ) -> Result<Self, OnlineError> {
        let (tx, rx) = mpsc::channel();
        let mut subs = Vec::with_capacity(topics.len());
        for (index, (topic, type_name, type_hash)) in topics.iter().enumerate() {
            let key = keys::subscription_key(style, topic, type_name)
                .map_err(|e| key_error(&format!("topic {topic}"), &e))?;
            let tx = tx.clone();
            let expected = *type_hash;
            let sub = session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let key = sample.key_expr().as_str().to_owned();
                    let type_matches = match style {
                        KeyStyle::RmwZenoh { .. } => keys::check_type_hash(&key, expected).is_ok(),
                        KeyStyle::BridgeRos2Dds => true,
                    };
                    let attachment = sample
                        .attachment()
                        .and_then(|a| Attachment::decode(&a.to_bytes()).ok());
                    // A closed receiver means the node stopped: dropping the sample is correct.
                    let _ = tx.send(Ros2Sample {
                        topic: index,
                        key,
                        payload: sample.payload().to_bytes().into_owned(),
                        arrived_ns: now_ns(),
                        type_matches,
                        attachment,
                    });
                })
                .wait()
                .map_err(|e| OnlineError::zenoh(format!("declare subscriber {key}"), e))?;
            subs.push(sub);
        }
        Ok(Self { rx, _subs: subs })
    }
}

/// A GID for a publisher of this process: the first 16 bytes of the SHA-256 of its topic and
/// a per-process salt, stable for the publisher's life and distinct across publishers.
#[must_use]
pub fn publisher_gid(salt: u64, topic: &str) -> [u8; 16] {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    h.update(salt.to_le_bytes());
    h.update(topic.as_bytes());
    let d = h.finalize();
    let mut gid = [0u8; 16];
    gid.copy_from_slice(&d[..16]);
    gid
}
