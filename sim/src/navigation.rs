//! Route bookkeeping for the ego: which route road it is on, its lane, and its progress.
//!
//! Kept private and small so it can be swapped for the map crate's own `route_progress` /
//! successor helpers once those exist. The route's reference lane of a road is its lane 0
//! (MetaDrive's `current_ref_lanes[0]`); route distances are measured along those lanes.

use crate::error::SimError;
use crate::geom::Vec2;
use crate::map::{Lane, LaneHit, Map, RoadId};

/// Longitudinal slack when deciding whether a point is on a lane, so the joint between two
/// consecutive lanes is never a gap.
const LANE_END_SLACK: f64 = 0.05;

/// The ego's route with cumulative lengths.
#[derive(Clone, Debug, Default)]
pub(crate) struct Route {
    pub roads: Vec<RoadId>,
    /// Route distance at the start of each road.
    pub start: Vec<f64>,
    pub total: f64,
}

impl Route {
    pub fn new(map: &Map) -> Result<Self, SimError> {
        if map.route.is_empty() {
            return Err(SimError::EmptyRoute);
        }
        let mut start = Vec::with_capacity(map.route.len());
        let mut total = 0.0;
        for &road in &map.route {
            let lane = map
                .network
                .road(road)
                .and_then(|r| r.lanes.first())
                .ok_or(SimError::BadRouteRoad { road })?;
            start.push(total);
            total += lane.length();
        }
        Ok(Self {
            roads: map.route.clone(),
            start,
            total,
        })
    }

    pub fn last_index(&self) -> usize {
        self.roads.len().saturating_sub(1)
    }

    /// Reference lane (lane 0) of route road `idx`.
    pub fn ref_lane<'m>(&self, map: &'m Map, idx: usize) -> Option<&'m Lane> {
        let road = *self.roads.get(idx)?;
        map.network.road(road)?.lanes.first()
    }

    /// Number of lanes and lane width of route road `idx`.
    pub fn road_shape(&self, map: &Map, idx: usize) -> (usize, f64) {
        self.roads
            .get(idx)
            .and_then(|&r| map.network.road(r))
            .and_then(|r| r.lanes.first().map(|l| (r.lanes.len(), l.width)))
            .unwrap_or((1, map.config.lane_width))
    }

    /// Distance travelled along the route at `p`, given the current route index.
    pub fn progress(&self, map: &Map, idx: usize, p: Vec2) -> f64 {
        let Some(lane) = self.ref_lane(map, idx) else {
            return 0.0;
        };
        let (s, _) = lane.local_coordinates(p);
        self.start.get(idx).copied().unwrap_or(0.0) + s.clamp(0.0, lane.length())
    }
}

/// Where the ego is: its lane (if on one) and its route index.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Localisation {
    pub lane: Option<LaneHit>,
    pub route_index: usize,
}

/// Finds the lane under `p`. Lanes of the current or next route road win, the current road
/// while `p` is on it (up to `LANE_END_SLACK` past its end), as in MetaDrive: driven slowly
/// across the end of its first road (10 m long), MetaDrive 0.4.3 still reported the ego on that
/// road and its checkpoint at 10.040-10.047 m and on the next road from 10.068-10.074 m
/// (issue 20, seeds 101 and 102). Otherwise the lane whose centre line is nearest. No
/// allocation: walks the grid cell.
pub(crate) fn localise(map: &Map, route: &Route, route_index: usize, p: Vec2) -> Localisation {
    let mut best_route: Option<(usize, LaneHit)> = None;
    let mut best_other: Option<LaneHit> = None;
    for id in map.network.lanes_near(p) {
        let Some(lane) = map.network.lane(id) else {
            continue;
        };
        let (s, l) = lane.local_coordinates(p);
        if s < -LANE_END_SLACK || s > lane.length() + LANE_END_SLACK || l.abs() > lane.width / 2.0 {
            continue;
        }
        let hit = LaneHit {
            lane: id,
            longitudinal: s,
            lateral: l,
        };
        let on_route = (route_index..(route_index + 2).min(route.roads.len()))
            .find(|&j| route.roads[j] == id.road);
        if let Some(j) = on_route {
            let better =
                best_route.is_none_or(|(bj, bh)| j < bj || (j == bj && l.abs() < bh.lateral.abs()));
            if better {
                best_route = Some((j, hit));
            }
        } else if best_other.is_none_or(|b| l.abs() < b.lateral.abs()) {
            best_other = Some(hit);
        }
    }
    match best_route {
        Some((j, hit)) => Localisation {
            lane: Some(hit),
            route_index: j,
        },
        None => Localisation {
            lane: best_other,
            route_index,
        },
    }
}
