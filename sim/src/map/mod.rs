//! Maps: lanes, the road graph, and the procedural block generator (MetaDrive's PG maps).

mod accidents;
mod blocks;
mod generate;
pub mod lane;
pub mod network;
#[cfg(test)]
mod tests;

pub use lane::{Lane, LaneShape, LineType};
pub use network::{LaneHit, LaneId, NodeId, Road, RoadId, RoadNetwork};

use crate::geom::{OrientedBox, Vec2};

/// Why a map could not be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    #[error("invalid map config: {field} = {value}")]
    InvalidConfig { field: &'static str, value: f64 },
    #[error("map config asks for {blocks} blocks; block indices are u16")]
    TooManyBlocks { blocks: usize },
    #[error(
        "seed {seed}: placed only {placed} of {wanted} blocks without overlap after {attempts} candidates"
    )]
    NoRoom {
        seed: u64,
        placed: usize,
        wanted: usize,
        attempts: usize,
    },
}

/// Points farther than this from every route lane have no route progress.
pub const ROUTE_PROGRESS_MAX_DISTANCE: f64 = 50.0;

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

/// Map generation parameters (MetaDrive's `map_config` plus `accident_prob`); keys not given
/// keep their defaults, unknown keys are refused.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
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

    /// A procedural map (MetaDrive's PG map): a first block, then `config.blocks` blocks drawn
    /// with MetaDrive's probabilities and parameter ranges, each attached at the previous
    /// block's exit and resampled when it would overlap the road built so far; accident scenes on
    /// straight, curve and ramp blocks. The same seed and config give the same map.
    ///
    /// # Errors
    /// [`MapError::InvalidConfig`] for a lane count outside 1..=8, a lane width outside 2..=10 m
    /// or a probability outside [0, 1]; [`MapError::NoRoom`] when the blocks cannot be placed.
    pub fn generate(seed: u64, config: &MapConfig) -> Result<Self, MapError> {
        generate::generate(seed, config)
    }

    /// Where `road` is on the route.
    #[must_use]
    pub fn route_index(&self, road: RoadId) -> Option<usize> {
        self.route.iter().position(|&r| r == road)
    }

    /// A route road's contribution to the route length: the length of its lane 0.
    fn route_road_length(&self, road: RoadId) -> f64 {
        self.network
            .lane(LaneId { road, index: 0 })
            .map_or(0.0, Lane::length)
    }

    /// Total length of the route (sum of each route road's lane-0 length).
    #[must_use]
    pub fn route_length(&self) -> f64 {
        self.route.iter().map(|&r| self.route_road_length(r)).sum()
    }

    /// Distance along the route of `p`: project `p` onto the closest lane of any route road, take
    /// the fraction of that lane travelled and scale it to the road's lane-0 length, plus the
    /// lengths of the route roads before it. Monotone along every lane of the route, 0 at the
    /// start, [`Map::route_length`] at the end; `None` farther than
    /// [`ROUTE_PROGRESS_MAX_DISTANCE`] from every route lane.
    #[must_use]
    pub fn route_progress(&self, p: Vec2) -> Option<f64> {
        let mut offset = 0.0;
        let mut best: Option<(f64, f64)> = None;
        for &road_id in &self.route {
            let road_len = self.route_road_length(road_id);
            let Some(road) = self.network.road(road_id) else {
                continue;
            };
            for lane in &road.lanes {
                let len = lane.length();
                if len <= 0.0 {
                    continue;
                }
                let (s, _) = lane.local_coordinates(p);
                let s = s.clamp(0.0, len);
                let d = lane.position(s, 0.0).distance(p);
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, offset + s / len * road_len));
                }
            }
            offset += road_len;
        }
        best.filter(|&(d, _)| d <= ROUTE_PROGRESS_MAX_DISTANCE)
            .map(|(_, progress)| progress)
    }

    /// Lanes continuing `lane` in the network (see [`RoadNetwork::lane_successors`]).
    #[must_use]
    pub fn lane_successors(&self, lane: LaneId) -> Vec<LaneId> {
        self.network.lane_successors(lane)
    }

    /// The lane of the next route road that continues `lane`; `None` when `lane` is not on the
    /// route, is on the destination road, or ends without continuing on the route (an
    /// acceleration lane).
    #[must_use]
    pub fn next_lane_on_route(&self, lane: LaneId) -> Option<LaneId> {
        let k = self.route_index(lane.road)?;
        let next = *self.route.get(k + 1)?;
        self.network
            .lane_successors(lane)
            .into_iter()
            .find(|l| l.road == next)
    }

    /// Index (into [`Map::blocks`]) of the block whose lane contains `p`, preferring route lanes
    /// (for MetaDrive's trigger mode: traffic of a block starts when the ego enters it).
    #[must_use]
    pub fn block_at(&self, p: Vec2) -> Option<usize> {
        let hits = self.network.lanes_at(p, 0.0);
        let on_route = hits
            .iter()
            .find(|h| self.route_index(h.lane.road).is_some());
        on_route
            .or(hits.first())
            .and_then(|h| self.network.road(h.lane.road))
            .map(|r| usize::from(r.block))
    }

    /// The last lane-level target of the route: the destination road.
    #[must_use]
    pub fn destination_road(&self) -> Option<RoadId> {
        self.route.last().copied()
    }
}
