//! The top-down view of the simulator as a `foxglove.SceneUpdate`: lane edges (sent when the map
//! changes) and the ego, traffic and static objects as boxes (every step). One place for it, so
//! `hdsac sim --record` and the live vehicle node (for `hdsac view`) draw the same scene.

use hdsac_schemas::google::protobuf::Timestamp;
use hdsac_schemas::{Topic, VehicleId, foxglove};
use hdsac_sim::Env;
use hdsac_sim::geom::{OrientedBox, Vec2};
use hdsac_sim::map::LineType;

use crate::error::OnlineError;
use crate::net::{ProtoPublisher, now_ns};

/// Sampling step along curved lane edges for the scene's road lines (m).
const LINE_STEP_M: f64 = 2.0;
/// Entity id of the road lines (replaced whenever a new map is sent).
pub const MAP_ENTITY_ID: &str = "road";
/// Entity id of the boxes (replaced every step).
pub const ACTORS_ENTITY_ID: &str = "actors";
/// Frame of every entity: the simulator's world frame (x east, y north).
pub const FRAME_ID: &str = "map";

/// The scene at `stamp_ns` (ns since the Unix epoch): the actors, and the road lines first when
/// `with_map` (after a reset).
#[must_use]
pub fn scene_update(env: &Env, stamp_ns: u64, with_map: bool) -> foxglove::SceneUpdate {
    let ts = timestamp(stamp_ns);
    let mut entities = Vec::with_capacity(2);
    if with_map {
        entities.push(map_entity(env, ts));
    }
    entities.push(actors_entity(env, ts));
    foxglove::SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// `ns` since the Unix epoch as a protobuf timestamp.
#[must_use]
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp {
        seconds: i64::try_from(ns / 1_000_000_000).unwrap_or(i64::MAX),
        nanos: i32::try_from(ns % 1_000_000_000).unwrap_or(0),
    }
}

/// The vehicle's live scene: the road lines after every reset, the boxes every step.
#[derive(Debug)]
pub struct LiveScene {
    publisher: ProtoPublisher<foxglove::SceneUpdate>,
    send_map: bool,
}

impl LiveScene {
    /// # Errors
    /// [`OnlineError::Zenoh`] when the publisher cannot be declared.
    pub fn new(session: &zenoh::Session, vehicle: &VehicleId) -> Result<Self, OnlineError> {
        Ok(Self {
            publisher: ProtoPublisher::new(session, Topic::Scene.key_expr(vehicle))?,
            send_map: true,
        })
    }

    /// A new map: the next scene carries it.
    pub fn reset(&mut self) {
        self.send_map = true;
    }

    /// Publishes the scene of `env` now.
    ///
    /// # Errors
    /// [`OnlineError::Zenoh`] when the put fails.
    pub fn publish(&mut self, env: &Env) -> Result<(), OnlineError> {
        let with_map = std::mem::take(&mut self.send_map);
        let stamp = u64::try_from(now_ns()).unwrap_or(0);
        self.publisher.put(&scene_update(env, stamp, with_map))
    }
}

fn color(r: f64, g: f64, b: f64) -> Option<foxglove::Color> {
    Some(foxglove::Color { r, g, b, a: 1.0 })
}

fn point(p: Vec2) -> foxglove::Point3 {
    foxglove::Point3 {
        x: p.x,
        y: p.y,
        z: 0.0,
    }
}

/// Lane edges as line strips: continuous lines white, broken ones grey.
fn map_entity(env: &Env, ts: Timestamp) -> foxglove::SceneEntity {
    let mut lines = Vec::new();
    for lane in env.map().network.roads.iter().flat_map(|r| r.lanes.iter()) {
        for (line, side) in [(lane.line_left, 1.0), (lane.line_right, -1.0)] {
            let c = match line {
                LineType::None => continue,
                LineType::Broken => color(0.6, 0.6, 0.6),
                LineType::Continuous | LineType::Side => color(1.0, 1.0, 1.0),
            };
            let len = lane.length();
            let steps = if lane.curvature() == 0.0 {
                1
            } else {
                (len / LINE_STEP_M).ceil().max(1.0) as usize
            };
            let lat = side * lane.width / 2.0;
            lines.push(foxglove::LinePrimitive {
                r#type: foxglove::line_primitive::Type::LineStrip as i32,
                thickness: 0.15,
                points: (0..=steps)
                    .map(|k| point(lane.position(len * k as f64 / steps as f64, lat)))
                    .collect(),
                color: c,
                ..Default::default()
            });
        }
    }
    foxglove::SceneEntity {
        timestamp: Some(ts),
        frame_id: FRAME_ID.into(),
        id: MAP_ENTITY_ID.into(),
        lines,
        ..Default::default()
    }
}

fn cube(b: &OrientedBox, height: f64, c: Option<foxglove::Color>) -> foxglove::CubePrimitive {
    let half = b.heading / 2.0;
    foxglove::CubePrimitive {
        pose: Some(foxglove::Pose {
            position: Some(foxglove::Vector3 {
                x: b.center.x,
                y: b.center.y,
                z: height / 2.0,
            }),
            orientation: Some(foxglove::Quaternion {
                x: 0.0,
                y: 0.0,
                z: half.sin(),
                w: half.cos(),
            }),
        }),
        size: Some(foxglove::Vector3 {
            x: 2.0 * b.half_length,
            y: 2.0 * b.half_width,
            z: height,
        }),
        color: c,
    }
}

/// Ego (blue), traffic (grey) and static objects (orange) as boxes.
fn actors_entity(env: &Env, ts: Timestamp) -> foxglove::SceneEntity {
    let scene = env.scene();
    let mut cubes: Vec<_> = scene
        .vehicles
        .iter()
        .map(|(b, ego)| {
            let c = if *ego {
                color(0.2, 0.5, 1.0)
            } else {
                color(0.7, 0.7, 0.7)
            };
            cube(b, 1.5, c)
        })
        .collect();
    cubes.extend(
        scene
            .objects
            .iter()
            .map(|(b, _)| cube(b, 0.8, color(1.0, 0.5, 0.0))),
    );
    foxglove::SceneEntity {
        timestamp: Some(ts),
        frame_id: FRAME_ID.into(),
        id: ACTORS_ENTITY_ID.into(),
        cubes,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use hdsac_sim::EnvConfig;

    use super::*;

    #[test]
    fn a_scene_has_the_road_only_when_asked_and_the_ego_always() {
        let mut env = Env::generated(EnvConfig::default()).unwrap();
        env.reset(1000).unwrap();
        let with = scene_update(&env, 1_500_000_000, true);
        let ids: Vec<&str> = with.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, [MAP_ENTITY_ID, ACTORS_ENTITY_ID]);
        assert!(!with.entities[0].lines.is_empty());
        assert!(!with.entities[1].cubes.is_empty(), "the ego is a box");
        let ts = with.entities[1].timestamp.unwrap();
        assert_eq!((ts.seconds, ts.nanos), (1, 500_000_000));
        let without = scene_update(&env, 0, false);
        assert_eq!(without.entities.len(), 1);
        assert_eq!(without.entities[0].id, ACTORS_ENTITY_ID);
    }
}
