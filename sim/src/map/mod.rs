//! Maps: lanes, the road graph, and the procedural block generator (MetaDrive's PG maps).

pub mod lane;
pub mod network;

pub use lane::{Lane, LaneShape, LineType};
pub use network::{LaneHit, LaneId, NodeId, Road, RoadId, RoadNetwork};

use crate::geom::{OrientedBox, Vec2};

/// MetaDrive's block types (`metadrive/component/pgblock`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum BlockKind {
    First,
    Straight,
    Curve,
    InRamp,
    OutRamp,
    TIntersection,
    Intersection,
    Roundabout,
}

/// What a block contributed to the map.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BlockInfo {
    pub kind: BlockKind,
    /// Roads created by this block (both directions).
    pub roads: Vec<RoadId>,
    /// Lanes on which traffic of this block is spawned (MetaDrive's spawn lanes).
    pub traffic_spawn_lanes: Vec<LaneId>,
}

/// Kinds of static objects (MetaDrive's traffic objects and accident scenes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum ObjectKind {
    Cone,
    WarningTriangle,
    Barrier,
    /// A broken-down vehicle standing on a lane; hitting it is a vehicle crash.
    BrokenDownVehicle,
}

/// A static object with its footprint.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StaticObject {
    pub kind: ObjectKind,
    pub footprint: OrientedBox,
}

/// Map generation parameters (MetaDrive's `map_config` plus `accident_prob`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapConfig {
    /// Blocks after the first block.
    pub blocks: usize,
    pub lane_num: usize,
    pub lane_width: f64,
    /// Probability that a straight/curve/ramp block holds an accident scene.
    pub accident_prob: f64,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            blocks: 3,
            lane_num: 3,
            lane_width: 3.5,
            accident_prob: 0.8,
        }
    }
}

/// One generated map: its roads, the ego's route through them, and static objects.
#[derive(Clone, Debug)]
pub struct Map {
    pub seed: u64,
    pub config: MapConfig,
    pub network: RoadNetwork,
    pub blocks: Vec<BlockInfo>,
    /// Consecutive roads from the spawn road to the destination road.
    pub route: Vec<RoadId>,
    /// Where the ego starts: a lane on the first route road and a longitudinal position on it.
    pub spawn_lane: LaneId,
    pub spawn_longitudinal: f64,
    pub objects: Vec<StaticObject>,
}

impl Map {
    /// A single straight two-way road of `length` metres (a test map): one block, `lane_num`
    /// lanes each way, continuous centre and outer lines, broken lines between lanes; the route
    /// is the eastbound road, spawn on lane 0 at 5 m.
    #[must_use]
    pub fn straight(length: f64, config: MapConfig) -> Self {
        let mut network = RoadNetwork::new();
        let w = config.lane_width;
        let n = config.lane_num.max(1);
        let lanes_for = |dir: f64| -> Vec<Lane> {
            (0..n)
                .map(|i| {
                    let left = if i == 0 {
                        LineType::Continuous
                    } else {
                        LineType::Broken
                    };
                    let right = if i + 1 == n {
                        LineType::Side
                    } else {
                        LineType::Broken
                    };
                    // Eastbound lanes lie south of the centre line (y < 0), westbound north.
                    let y = -dir * (w / 2.0 + w * i as f64);
                    let (a, b) = if dir > 0.0 {
                        (Vec2::new(0.0, y), Vec2::new(length, y))
                    } else {
                        (Vec2::new(length, y), Vec2::new(0.0, y))
                    };
                    Lane::straight(a, b, w, [left, right])
                })
                .collect()
        };
        let east = network.add_road(Road {
            from: NodeId(0),
            to: NodeId(1),
            lanes: lanes_for(1.0),
            block: 0,
        });
        let west = network.add_road(Road {
            from: NodeId(1),
            to: NodeId(0),
            lanes: lanes_for(-1.0),
            block: 0,
        });
        let spawn_lane = LaneId {
            road: east,
            index: 0,
        };
        let traffic_spawn_lanes = (0..n)
            .flat_map(|i| {
                let i = u16::try_from(i).unwrap_or(u16::MAX);
                [
                    LaneId {
                        road: east,
                        index: i,
                    },
                    LaneId {
                        road: west,
                        index: i,
                    },
                ]
            })
            .collect();
        Self {
            seed: 0,
            config,
            network,
            blocks: vec![BlockInfo {
                kind: BlockKind::First,
                roads: vec![east, west],
                traffic_spawn_lanes,
            }],
            route: vec![east],
            spawn_lane,
            spawn_longitudinal: 5.0,
            objects: Vec::new(),
        }
    }

    /// The last lane-level target of the route: the destination road.
    #[must_use]
    pub fn destination_road(&self) -> Option<RoadId> {
        self.route.last().copied()
    }
}
