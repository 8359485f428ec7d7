//! The road graph, as MetaDrive's `NodeRoadNetwork`: a road is a directed edge between two nodes
//! holding its lanes side by side; lane 0 is next to the centre line (the driver's leftmost lane
//! in right-hand traffic), higher indices lie further right. A lane-level spatial grid answers
//! "which lanes are at this point" in time proportional to the lanes nearby.

use super::lane::Lane;
use crate::geom::Vec2;
use std::collections::HashMap;

/// A node of the road graph (a junction of roads).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub struct NodeId(pub u32);

/// Index of a road in [`RoadNetwork::roads`].
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub struct RoadId(pub u32);

/// A lane: its road and its index across the road (0 = next to the centre line).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub struct LaneId {
    pub road: RoadId,
    pub index: u16,
}

/// A directed road between two nodes.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Road {
    pub from: NodeId,
    pub to: NodeId,
    /// Lanes ordered from the centre line outward.
    pub lanes: Vec<Lane>,
    /// Index of the block that created this road.
    pub block: u16,
}

/// A lane found at a point, with the point's coordinates in that lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneHit {
    pub lane: LaneId,
    pub longitudinal: f64,
    pub lateral: f64,
}

/// Grid cell edge length for the lane index (metres).
const CELL: f64 = 20.0;

/// The road network of one map.
#[derive(Clone, Debug, Default)]
pub struct RoadNetwork {
    pub roads: Vec<Road>,
    by_nodes: HashMap<(NodeId, NodeId), RoadId>,
    outgoing: HashMap<NodeId, Vec<RoadId>>,
    grid: HashMap<(i32, i32), Vec<LaneId>>,
}

impl RoadNetwork {
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a road and indexes its lanes; returns its id. Adding a second road between the same
    /// two nodes replaces the lookup by nodes but keeps both roads.
    pub fn add_road(&mut self, road: Road) -> RoadId {
        let id = RoadId(u32::try_from(self.roads.len()).unwrap_or(u32::MAX));
        self.by_nodes.insert((road.from, road.to), id);
        self.outgoing.entry(road.from).or_default().push(id);
        for (i, lane) in road.lanes.iter().enumerate() {
            let lane_id = LaneId {
                road: id,
                index: u16::try_from(i).unwrap_or(u16::MAX),
            };
            for cell in cells_covering(lane) {
                self.grid.entry(cell).or_default().push(lane_id);
            }
        }
        self.roads.push(road);
        id
    }

    #[must_use]
    pub fn road(&self, id: RoadId) -> Option<&Road> {
        self.roads.get(id.0 as usize)
    }

    #[must_use]
    pub fn lane(&self, id: LaneId) -> Option<&Lane> {
        self.road(id.road)?.lanes.get(usize::from(id.index))
    }

    #[must_use]
    pub fn road_between(&self, from: NodeId, to: NodeId) -> Option<RoadId> {
        self.by_nodes.get(&(from, to)).copied()
    }

    /// Roads leaving the end node of `road`, excluding the road straight back.
    #[must_use]
    pub fn next_roads(&self, road: RoadId) -> Vec<RoadId> {
        let Some(r) = self.road(road) else {
            return Vec::new();
        };
        self.outgoing
            .get(&r.to)
            .map(|v| {
                v.iter()
                    .copied()
                    .filter(|&n| self.road(n).is_some_and(|nr| nr.to != r.from))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Lanes that continue `lane`: lanes of the roads leaving its road's end node whose start
    /// meets its end (within 1 mm) in the same direction. An acceleration lane that ends, or a
    /// road's last lane at a dead end, has none; a lane before a junction has one per turn.
    #[must_use]
    pub fn lane_successors(&self, lane: LaneId) -> Vec<LaneId> {
        let Some(l) = self.lane(lane) else {
            return Vec::new();
        };
        let end = l.position(l.length(), 0.0);
        let end_heading = l.heading_at(l.length());
        let mut out = Vec::new();
        for next in self.next_roads(lane.road) {
            let Some(road) = self.road(next) else {
                continue;
            };
            for (i, nl) in road.lanes.iter().enumerate() {
                let aligned =
                    crate::geom::wrap_angle(nl.heading_at(0.0) - end_heading).abs() < 1e-3;
                if aligned && nl.position(0.0, 0.0).distance(end) < 1e-3 {
                    out.push(LaneId {
                        road: next,
                        index: u16::try_from(i).unwrap_or(u16::MAX),
                    });
                }
            }
        }
        out
    }

    /// Every road, with its id.
    pub fn iter_roads(&self) -> impl Iterator<Item = (RoadId, &Road)> {
        self.roads
            .iter()
            .enumerate()
            .map(|(i, r)| (RoadId(u32::try_from(i).unwrap_or(u32::MAX)), r))
    }

    /// Every lane whose area (with `margin` metres of slack at the ends) contains `p`.
    #[must_use]
    pub fn lanes_at(&self, p: Vec2, margin: f64) -> Vec<LaneHit> {
        let mut out = Vec::new();
        let Some(cands) = self.grid.get(&cell_of(p)) else {
            return out;
        };
        for &id in cands {
            if let Some(lane) = self.lane(id) {
                let (s, l) = lane.local_coordinates(p);
                if s >= -margin && s <= lane.length() + margin && l.abs() <= lane.width / 2.0 {
                    out.push(LaneHit {
                        lane: id,
                        longitudinal: s,
                        lateral: l,
                    });
                }
            }
        }
        out
    }

    /// Lanes near `p` (same grid cell), whether or not they contain it.
    pub fn lanes_near(&self, p: Vec2) -> impl Iterator<Item = LaneId> + '_ {
        self.grid.get(&cell_of(p)).into_iter().flatten().copied()
    }

    /// Axis-aligned bounds of all lanes: (min, max).
    #[must_use]
    pub fn bounds(&self) -> (Vec2, Vec2) {
        let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for lane in self.roads.iter().flat_map(|r| &r.lanes) {
            for p in sample_points(lane, lane.width / 2.0) {
                lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
        }
        (lo, hi)
    }
}

fn cell_of(p: Vec2) -> (i32, i32) {
    // Saturating float->int casts are the intent: points far outside the map share edge cells.
    #[allow(clippy::cast_possible_truncation)]
    ((p.x / CELL).floor() as i32, (p.y / CELL).floor() as i32)
}

/// Points along both edges of a lane, every few metres, extended a little past the ends.
fn sample_points(lane: &Lane, half_width: f64) -> impl Iterator<Item = Vec2> + '_ {
    let len = lane.length();
    let steps = ((len + 10.0) / 2.0).ceil().max(1.0) as usize;
    (0..=steps).flat_map(move |k| {
        let s = -5.0 + (len + 10.0) * k as f64 / steps as f64;
        [
            lane.position(s, half_width),
            lane.position(s, -half_width),
            lane.position(s, 0.0),
        ]
    })
}

/// Grid cells touched by a lane (with one cell of padding so queries near cell borders work).
fn cells_covering(lane: &Lane) -> Vec<(i32, i32)> {
    let mut cells: Vec<(i32, i32)> = Vec::new();
    for p in sample_points(lane, lane.width / 2.0 + 1.0) {
        let (cx, cy) = cell_of(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                cells.push((cx + dx, cy + dy));
            }
        }
    }
    cells.sort_unstable();
    cells.dedup();
    cells
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::lane::LineType;

    #[test]
    fn lanes_are_found_at_points_on_them() {
        let mut net = RoadNetwork::new();
        let lanes = (0..3)
            .map(|i| {
                let y = -1.75 - 3.5 * f64::from(i);
                Lane::straight(
                    Vec2::new(0.0, y),
                    Vec2::new(100.0, y),
                    3.5,
                    [LineType::Broken; 2],
                )
            })
            .collect();
        let id = net.add_road(Road {
            from: NodeId(0),
            to: NodeId(1),
            lanes,
            block: 0,
        });
        let hits = net.lanes_at(Vec2::new(50.0, -5.0), 0.0);
        assert_eq!(hits.len(), 1);
        assert_eq!(hits[0].lane, LaneId { road: id, index: 1 });
        assert!((hits[0].lateral - 0.25).abs() < 1e-9);
        assert!(net.lanes_at(Vec2::new(50.0, 5.0), 0.0).is_empty());
    }
}
