//! Zenoh plumbing: the session config of the embedded default, protobuf publishers and
//! subscribers that hand samples to a plain channel.

use std::sync::mpsc;

use hdsac_schemas::NamedMessage;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;

use crate::config::NetConfig;
use crate::error::OnlineError;
use crate::security;

/// Zenoh config: listening and connecting only where `net` says, no multicast or gossip
/// scouting (a session on loopback must not discover or be discovered by anything else on the
/// network).
///
/// Mode: a session that only connects (no listen endpoint) is a zenoh *client* of what it
/// connects to, so a router (`zenohd`) routes everything between its clients (zenoh routers
/// do not forward between peers, which are expected to mesh directly, and gossip is off
/// here); a session that listens is a *peer* (clients cannot accept connections).
///
/// With `net.tls` mutual TLS, with `net.acl` access control ([`security`]).
///
/// # Errors
/// [`OnlineError::Zenoh`] when an endpoint is not valid JSON5 for zenoh;
/// [`OnlineError::Security`] when endpoints and TLS settings disagree or a TLS or
/// access-control file is unreadable or invalid (the error names it).
pub fn zenoh_config(net: &NetConfig) -> Result<zenoh::Config, OnlineError> {
    security::check_endpoints(net)?;
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| OnlineError::zenoh(format!("config {key} = {value}"), e))
    };
    let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let mode = if net.listen.is_empty() && !net.connect.is_empty() {
        "\"client\""
    } else {
        "\"peer\""
    };
    set(&mut c, "mode", mode.into())?;
    set(&mut c, "listen/endpoints", list(&net.listen))?;
    set(&mut c, "connect/endpoints", list(&net.connect))?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "scouting/gossip/enabled", "false".into())?;
    if let Some(tls) = &net.tls {
        security::apply_tls(&mut c, tls)?;
    }
    if let Some(acl) = &net.acl {
        security::apply_acl(&mut c, acl)?;
    }
    Ok(c)
}

/// `net` with every `tcp/HOST:0` or `tls/HOST:0` listen endpoint given a free port, so the
/// endpoints a session listens on are known (and can be printed for peers to connect to).
#[must_use]
pub fn with_free_ports(net: &NetConfig) -> NetConfig {
    let listen = net
        .listen
        .iter()
        .map(|e| {
            let Some((proto, host)) = ["tcp/", "tls/"].iter().find_map(|p| {
                let host = e.strip_prefix(p)?.strip_suffix(":0")?;
                Some((p, host))
            }) else {
                return e.clone();
            };
            // Bind and release: the port stays free for zenoh unless another process takes
            // it in between, which then fails the open loudly.
            match std::net::TcpListener::bind((host, 0)).and_then(|l| l.local_addr()) {
                Ok(addr) => format!("{proto}{host}:{}", addr.port()),
                Err(_) => e.clone(),
            }
        })
        .collect();
    NetConfig {
        listen,
        ..net.clone()
    }
}

/// Opens a zenoh session for `net` (see [`with_free_ports`] to know its ports first).
///
/// # Errors
/// [`OnlineError::Zenoh`] when the config is invalid or an endpoint cannot be bound.
pub fn open(net: &NetConfig) -> Result<zenoh::Session, OnlineError> {
    zenoh::open(zenoh_config(net)?).wait().map_err(|e| {
        // zenoh checks the access-control rules (ids, references) only here.
        let what = net.acl.as_ref().map_or_else(
            || "open session".to_owned(),
            |acl| format!("open session (access control from {})", acl.display()),
        );
        OnlineError::zenoh(what, e)
    })
}

/// Opens a zenoh *router* for `net`: what `zenohd` does, without its plugins, from the zenoh
/// library this workspace already builds (so crossing hosts needs no separate install, and the
/// router always speaks the sessions' zenoh version). Sessions that only `--connect` to it are
/// its clients and it routes everything between them; TLS and access control as [`open`].
///
/// # Errors
/// [`OnlineError::Zenoh`] when the config is invalid or an endpoint cannot be bound;
/// [`OnlineError::Security`] as [`zenoh_config`]. A router with no listen endpoint is refused
/// (nothing could reach it).
pub fn open_router(net: &NetConfig) -> Result<zenoh::Session, OnlineError> {
    if net.listen.is_empty() {
        return Err(OnlineError::zenoh(
            "open router",
            "a router needs at least one listen endpoint (e.g. tcp/0.0.0.0:7447)",
        ));
    }
    let mut c = zenoh_config(net)?;
    c.insert_json5("mode", "\"router\"")
        .map_err(|e| OnlineError::zenoh("config mode = router", e))?;
    zenoh::open(c)
        .wait()
        .map_err(|e| OnlineError::zenoh("open router", e))
}

/// Closes a session, flushing what it still has to send.
pub fn close(session: zenoh::Session) {
    // Closing only fails on a session already closed; nothing is lost then.
    let _ = session.close().wait();
}

/// A publisher of one protobuf message type on one key (encoding `application/protobuf` with
/// the message name as schema). Express and blocking: every message is a control message of
/// the loop, to be sent at once and never dropped.
#[derive(Debug)]
pub struct ProtoPublisher<M> {
    publisher: Publisher<'static>,
    _message: std::marker::PhantomData<fn(&M)>,
}

impl<M: NamedMessage> ProtoPublisher<M> {
    /// # Errors
    /// [`OnlineError::Zenoh`] when the publisher cannot be declared.
    pub fn new(session: &zenoh::Session, key: String) -> Result<Self, OnlineError> {
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(Encoding::APPLICATION_PROTOBUF.with_schema(M::FULL_NAME))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| OnlineError::zenoh(format!("declare publisher {key}"), e))?;
        Ok(Self {
            publisher,
            _message: std::marker::PhantomData,
        })
    }

    /// # Errors
    /// [`OnlineError::Zenoh`] when the put fails (session closed).
    pub fn put(&self, msg: &M) -> Result<(), OnlineError> {
        self.publisher
            .put(msg.encode_to_vec())
            .wait()
            .map_err(|e| OnlineError::zenoh("put", e))
    }
}

/// A received message: its key and payload bytes.
#[derive(Clone, Debug)]
pub struct Received {
    pub key: String,
    pub payload: Vec<u8>,
}

/// Subscribes `key_expr` into an unbounded channel: zenoh's callback never blocks on a slow
/// consumer (the learner mid-update, the recorder mid-chunk), and nothing is dropped.
///
/// # Errors
/// [`OnlineError::Zenoh`] when the subscriber cannot be declared.
pub fn subscribe(
    session: &zenoh::Session,
    key_expr: String,
) -> Result<(Subscriber<()>, mpsc::Receiver<Received>), OnlineError> {
    let (tx, rx) = mpsc::channel();
    Ok((subscribe_into(session, key_expr, tx)?, rx))
}

/// Subscribes `key_expr` into an existing channel (several keys into one channel keep the
/// order in which their messages arrive).
///
/// # Errors
/// [`OnlineError::Zenoh`] when the subscriber cannot be declared.
pub fn subscribe_into(
    session: &zenoh::Session,
    key_expr: String,
    tx: mpsc::Sender<Received>,
) -> Result<Subscriber<()>, OnlineError> {
    session
        .declare_subscriber(key_expr.clone())
        .callback(move |sample| {
            // A closed receiver means the node stopped: dropping the sample is correct.
            let _ = tx.send(Received {
                key: sample.key_expr().as_str().to_owned(),
                payload: sample.payload().to_bytes().into_owned(),
            });
        })
        .wait()
        .map_err(|e| OnlineError::zenoh(format!("declare subscriber {key_expr}"), e))
}

/// Nanoseconds since the Unix epoch.
#[must_use]
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}
