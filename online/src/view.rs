//! The live view: every message under `hdsac/v1/**` (or one vehicle's keys) served live over
//! the Foxglove WebSocket protocol, on the same topics, with the same schemas (the protobuf
//! FileDescriptorSets) and encoding as the recorder writes to MCAP, so a Foxglove layout made
//! for a recording works live: the top-down `scene`, `step.a_n` vs `step.a_h`, `step.takeover`,
//! `step.outcome.speed`.
//!
//! The road lines of a scene are sent once per episode; the view keeps the last ones of each
//! vehicle and sends them to every client that subscribes later, so a viewer opened mid-episode
//! sees the road at once.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelId, Context, RawChannel, Schema, SinkId, WebSocketServer};
use hdsac_schemas::keys::KEY_PREFIX;
use hdsac_schemas::{
    FOXGLOVE_DESCRIPTOR_SET, HDSAC_V1_DESCRIPTOR_SET, MESSAGE_ENCODING_PROTOBUF,
    SCHEMA_ENCODING_PROTOBUF, Topic, VehicleId, foxglove as fox,
};
use prost::Message;

use crate::actor::POLL;
use crate::error::OnlineError;
use crate::net::{Received, subscribe};
use crate::scene::MAP_ENTITY_ID;

/// Where the view listens and what it shows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ViewSettings {
    /// Interface to bind (`127.0.0.1`: this machine only; `0.0.0.0`: the network).
    pub host: String,
    /// WebSocket port (Foxglove's default is 8765; 0 picks a free one).
    pub port: u16,
    /// Only this vehicle's keys, with its channels advertised before its first message;
    /// `None`: every vehicle, each channel advertised when its first message arrives.
    pub vehicle: Option<VehicleId>,
}

impl Default for ViewSettings {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            port: 8765,
            vehicle: None,
        }
    }
}

/// What the view forwarded.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ViewReport {
    pub messages: u64,
    /// Messages on keys that are not hdsac topics (not served: their schema is unknown).
    pub foreign: u64,
    pub channels: usize,
    /// Road lines sent to a client that subscribed after they were published.
    pub map_resends: u64,
}

/// Tells the forwarding thread that a client subscribed to a channel.
struct Subscriptions {
    tx: Mutex<Sender<(SinkId, ChannelId)>>,
}

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if let Some(sink) = client.sink_id() {
            // A closed receiver means the view is stopping: nothing left to send.
            let _ = self
                .tx
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .send((sink, channel.id()));
        }
    }
}

/// The channels of the view: one per key, created on first use.
struct Channels {
    ctx: Arc<Context>,
    by_key: HashMap<String, Arc<RawChannel>>,
    /// Channel of a scene key -> its last road lines (a SceneUpdate with only them).
    maps: HashMap<ChannelId, Vec<u8>>,
}

impl Channels {
    fn get(&mut self, key: &str, topic: Topic) -> Result<Arc<RawChannel>, OnlineError> {
        if let Some(c) = self.by_key.get(key) {
            return Ok(Arc::clone(c));
        }
        let set = if topic == Topic::Scene {
            FOXGLOVE_DESCRIPTOR_SET
        } else {
            HDSAC_V1_DESCRIPTOR_SET
        };
        let channel = self
            .ctx
            .channel_builder(key)
            .message_encoding(MESSAGE_ENCODING_PROTOBUF)
            .schema(Schema::new(
                topic.message_name(),
                SCHEMA_ENCODING_PROTOBUF,
                set.to_vec(),
            ))
            .build_raw()
            .map_err(|e| OnlineError::View(format!("channel {key}: {e}")))?;
        self.by_key.insert(key.to_owned(), Arc::clone(&channel));
        Ok(channel)
    }

    fn forward(&mut self, r: &Received, report: &mut ViewReport) -> Result<(), OnlineError> {
        let Some((_, topic)) = Topic::parse(&r.key) else {
            report.foreign += 1;
            return Ok(());
        };
        let channel = self.get(&r.key, topic)?;
        channel.log(&r.payload);
        report.messages += 1;
        if topic == Topic::Scene
            && let Ok(scene) = fox::SceneUpdate::decode(r.payload.as_slice())
            && let Some(map) = scene.entities.into_iter().find(|e| e.id == MAP_ENTITY_ID)
        {
            let only_map = fox::SceneUpdate {
                deletions: Vec::new(),
                entities: vec![map],
            };
            self.maps.insert(channel.id(), only_map.encode_to_vec());
        }
        Ok(())
    }

    fn subscribed(&self, sink: SinkId, channel: ChannelId, report: &mut ViewReport) {
        let Some(map) = self.maps.get(&channel) else {
            return;
        };
        if let Some(c) = self.by_key.values().find(|c| c.id() == channel) {
            c.log_to_sink(map, Some(sink));
            report.map_resends += 1;
        }
    }
}

fn forward_loop(
    mut channels: Channels,
    rx: &Receiver<Received>,
    subs: &Receiver<(SinkId, ChannelId)>,
    stop: &AtomicBool,
) -> Result<ViewReport, OnlineError> {
    let mut report = ViewReport::default();
    while !stop.load(Ordering::Relaxed) {
        while let Ok((sink, channel)) = subs.try_recv() {
            channels.subscribed(sink, channel, &mut report);
        }
        match rx.recv_timeout(POLL) {
            Ok(r) => channels.forward(&r, &mut report)?,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    report.channels = channels.by_key.len();
    Ok(report)
}

/// A running live view.
#[derive(Debug)]
pub struct ViewServer {
    server: foxglove::WebSocketServerHandle,
    port: u16,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<ViewReport, OnlineError>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl ViewServer {
    /// Starts the WebSocket server and the subscription; both exist when this returns.
    ///
    /// # Errors
    /// [`OnlineError::View`] when the port cannot be bound, [`OnlineError::Zenoh`] when the
    /// subscription fails.
    pub fn start(session: &zenoh::Session, settings: &ViewSettings) -> Result<Self, OnlineError> {
        let ctx = Context::new();
        let (sub_tx, sub_rx) = mpsc::channel();
        let server = WebSocketServer::new()
            .name("hdsac")
            .bind(settings.host.clone(), settings.port)
            .context(&ctx)
            .listener(Arc::new(Subscriptions {
                tx: Mutex::new(sub_tx),
            }))
            .start_blocking()
            .map_err(|e| {
                OnlineError::View(format!(
                    "cannot serve on {}:{}: {e}",
                    settings.host, settings.port
                ))
            })?;
        let port = server.port();
        let mut channels = Channels {
            ctx,
            by_key: HashMap::new(),
            maps: HashMap::new(),
        };
        let key_expr = match &settings.vehicle {
            Some(v) => {
                for topic in Topic::ALL {
                    channels.get(&topic.key_expr(v), topic)?;
                }
                format!("{KEY_PREFIX}/{v}/*")
            }
            None => format!("{KEY_PREFIX}/**"),
        };
        let (sub, rx) = subscribe(session, key_expr)?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("hdsac-view".into())
            .spawn(move || forward_loop(channels, &rx, &sub_rx, &flag))
            .map_err(|e| OnlineError::View(format!("cannot start the view thread: {e}")))?;
        Ok(Self {
            server,
            port,
            stop,
            thread,
            _sub: sub,
        })
    }

    /// The port the server listens on.
    #[must_use]
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Clients connected now.
    #[must_use]
    pub fn clients(&self) -> usize {
        self.server.client_count()
    }

    /// Stops forwarding and closes the server.
    ///
    /// # Errors
    /// A channel that could not be created, or [`OnlineError::Panicked`].
    pub fn stop(self) -> Result<ViewReport, OnlineError> {
        self.stop.store(true, Ordering::Relaxed);
        let report = self
            .thread
            .join()
            .map_err(|_| OnlineError::Panicked("view"))?;
        self.server.stop().wait_blocking();
        report
    }
}
