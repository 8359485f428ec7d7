//! Route bookkeeping for the ego: which route road it is on, its lane, and its progress.
//!
//! Kept private and small so it can be swapped for the map crate's own `route_progress` /
//! successor helpers once those exist. The route's reference lane of a road is its lane 0
//! (MetaDrive's `current_ref_lanes[0]`); route distances are measured along those lanes.
//!
//! Which lane the ego is on follows MetaDrive 0.4.3's `ray_localization`: a vertical ray at the
//! ego's centre against each lane's physics body, the convex hull of the lane's `polygon`
//! (`BaseBlock._construct_lane`: a `BulletConvexHullShape` of points sampled every metre along
//! both edges, `POLYGON_SAMPLE_RATE` 1), with Bullet's collision margin around it ([`LaneBody`]).
//! So a lane reaches past its end (a straight lane to the next whole metre, an arc 1 m beyond
//! its last sample), an arc's body covers the chord inside its bend, and among the lanes hit
//! the nearest by MetaDrive's L1 `distance` wins, the current route road's first, then the
//! next one's (`NodeNetworkNavigation._get_current_lane`).

use crate::error::SimError;
use crate::geom::Vec2;
use crate::map::{Lane, LaneHit, LaneShape, Map, RoadId};
use std::sync::Arc;

/// Bullet's collision margin around a lane body, measured on MetaDrive 0.4.3 (seed 1000, ray
/// tests stepped by bisection): a point stays on a lane up to 0.042 m beside its edge or before
/// its start and 0.049-0.051 m past its end (the first block's entrance was kept 0.047 m past
/// its end by a slowly driven ego, the next road taken from 0.068 m: issue 20, seeds 101 and
/// 102). One margin for all sides, within 6 mm of each.
const BODY_MARGIN: f64 = 0.048;
/// MetaDrive's `PGLane.POLYGON_SAMPLE_RATE`: the lane polygon's spacing along the lane, and how
/// far an arc's polygon is extended past both ends along its end headings (metres).
const POLYGON_SAMPLE: f64 = 1.0;
/// Below this outer-edge radius the chord between two polygon samples cuts into the lane by
/// more than the margin (sag 0.125 m / r), so the lane's own strip is not surely inside its body.
const STRIP_INSIDE_MIN_RADIUS: f64 = 0.125 / BODY_MARGIN;

/// The body MetaDrive localises a lane by, in this crate's lane frame.
#[derive(Clone, Debug)]
pub(crate) enum LaneBody {
    /// A straight lane: the rectangle from s = 0 to `last` (MetaDrive's last polygon sample,
    /// `np.arange(0, length + 1, 1)[-1]`) across the lane's width.
    Strip { last: f64, half_width: f64 },
    /// An arc: the convex hull (counter-clockwise) of its polygon, with its bounding box.
    Hull {
        points: Vec<Vec2>,
        lo: Vec2,
        hi: Vec2,
        /// Whether the lane's own strip (0..length, within half its width) is surely inside.
        strip_inside: bool,
    },
}

/// The last value of `np.arange(0, length + 1, 1)`: numpy makes `ceil(stop / step)` samples,
/// computed in doubles as MetaDrive does, so a length a hair above a whole number (MetaDrive's
/// 35.000000000000014) reaches one metre further than one a hair below.
fn last_sample(length: f64) -> f64 {
    ((length + POLYGON_SAMPLE) / POLYGON_SAMPLE).ceil() - 1.0
}

impl LaneBody {
    pub fn of(lane: &Lane) -> Self {
        let half_width = lane.width / 2.0;
        match lane.shape {
            LaneShape::Straight { .. } => Self::Strip {
                last: last_sample(lane.length()) * POLYGON_SAMPLE,
                half_width,
            },
            LaneShape::Arc {
                radius,
                start_phase,
                sweep,
                clockwise,
                ..
            } => {
                // MetaDrive's length: |r (end_phase - start_phase)| with end_phase =
                // start_phase + direction * angle (its float rounding decides the sample count).
                let d = if clockwise { -1.0 } else { 1.0 };
                let length = (radius * ((start_phase + d * sweep) - start_phase)).abs();
                let n = last_sample(length);
                let start_dir = Vec2::from_angle(lane.heading_at(0.0));
                let end_dir = Vec2::from_angle(lane.heading_at(length));
                let mut pts = Vec::new();
                for side in [half_width, -half_width] {
                    pts.push(lane.position(0.0, side) - start_dir * POLYGON_SAMPLE);
                    let mut k = 0.0;
                    while k <= n {
                        pts.push(lane.position(k * POLYGON_SAMPLE, side));
                        k += 1.0;
                    }
                    pts.push(lane.position(n * POLYGON_SAMPLE, side) + end_dir * POLYGON_SAMPLE);
                }
                let points = convex_hull(pts);
                let (mut lo, mut hi) = (
                    Vec2::new(f64::INFINITY, f64::INFINITY),
                    Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
                );
                for p in &points {
                    lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
                    hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
                }
                Self::Hull {
                    points,
                    lo,
                    hi,
                    strip_inside: radius + half_width >= STRIP_INSIDE_MIN_RADIUS,
                }
            }
        }
    }

    /// Whether MetaDrive's ray at `p` hits this body (with Bullet's margin); `(s, l)` are `p`'s
    /// coordinates on `lane` (the lane the body was built from).
    pub fn contains(&self, lane: &Lane, p: Vec2, s: f64, l: f64) -> bool {
        match self {
            Self::Strip { last, half_width } => {
                s >= -BODY_MARGIN && s <= last + BODY_MARGIN && l.abs() <= half_width + BODY_MARGIN
            }
            Self::Hull {
                points,
                lo,
                hi,
                strip_inside,
            } => {
                if *strip_inside
                    && (0.0..=lane.length()).contains(&s)
                    && l.abs() <= lane.width / 2.0
                {
                    return true;
                }
                if p.x < lo.x - BODY_MARGIN
                    || p.y < lo.y - BODY_MARGIN
                    || p.x > hi.x + BODY_MARGIN
                    || p.y > hi.y + BODY_MARGIN
                {
                    return false;
                }
                hull_contains(points, p, BODY_MARGIN)
            }
        }
    }
}

/// MetaDrive's `AbstractLane.distance`: |lateral| plus how far `s` lies beyond either end.
fn metadrive_distance(lane: &Lane, s: f64, l: f64) -> f64 {
    l.abs() + (s - lane.length()).max(0.0) + (-s).max(0.0)
}

/// Counter-clockwise convex hull (Andrew's monotone chain); collinear points dropped.
fn convex_hull(mut pts: Vec<Vec2>) -> Vec<Vec2> {
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let turn = |o: Vec2, a: Vec2, b: Vec2| (a - o).cross(b - o);
    let mut hull: Vec<Vec2> = Vec::with_capacity(pts.len() * 2);
    for &p in &pts {
        while hull.len() >= 2 && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in pts.iter().rev().skip(1) {
        while hull.len() >= lower && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
    hull
}

/// Whether `p` lies in the counter-clockwise convex polygon `hull` or within `margin` of it.
fn hull_contains(hull: &[Vec2], p: Vec2, margin: f64) -> bool {
    let n = hull.len();
    if n < 3 {
        return false;
    }
    let mut inside = true;
    let mut nearest = f64::INFINITY;
    for i in 0..n {
        let (a, b) = (hull[i], hull[(i + 1) % n]);
        let e = b - a;
        if e.cross(p - a) < 0.0 {
            inside = false;
        }
        let t = ((p - a).dot(e) / e.norm_squared()).clamp(0.0, 1.0);
        nearest = nearest.min((a + e * t).distance(p));
    }
    inside || nearest <= margin
}

/// The ego's route with cumulative lengths, and the map's lane bodies it is localised by.
#[derive(Clone, Debug, Default)]
pub(crate) struct Route {
    pub roads: Vec<RoadId>,
    /// Route distance at the start of each road.
    pub start: Vec<f64>,
    pub total: f64,
    /// MetaDrive's localisation body of every lane of the map, by road and lane index.
    bodies: Arc<Vec<Vec<LaneBody>>>,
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
        let bodies = map
            .network
            .roads
            .iter()
            .map(|r| r.lanes.iter().map(LaneBody::of).collect())
            .collect();
        Ok(Self {
            roads: map.route.clone(),
            start,
            total,
            bodies: Arc::new(bodies),
        })
    }

    fn body(&self, id: crate::map::LaneId) -> Option<&LaneBody> {
        self.bodies
            .get(usize::try_from(id.road.0).ok()?)?
            .get(usize::from(id.index))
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

/// Finds the lane under `p` as MetaDrive does (the module doc): among the lanes whose body
/// holds `p`, the nearest by MetaDrive's L1 distance of the current route road, else of the
/// next one, else of any road. Driven slowly across the end of its first road (10 m, straight),
/// MetaDrive 0.4.3 still reported the ego on that road and its checkpoint at 10.040-10.047 m and
/// on the next road from 10.068-10.074 m (issue 20, seeds 101 and 102); at the end of an arc it
/// keeps the arc up to 1-2 m past its end (whole episodes, seeds 1000-1004). No allocation:
/// walks the grid cell (a point deeper than the grid's padding inside a wide bend's chord is
/// missed; the ego is off the road there).
pub(crate) fn localise(map: &Map, route: &Route, route_index: usize, p: Vec2) -> Localisation {
    let mut best_route: Option<(usize, f64, LaneHit)> = None;
    let mut best_other: Option<(f64, LaneHit)> = None;
    for id in map.network.lanes_near(p) {
        let Some(lane) = map.network.lane(id) else {
            continue;
        };
        let (s, l) = lane.local_coordinates(p);
        let on = route.body(id).map_or_else(
            || lane.contains(p, BODY_MARGIN),
            |b| b.contains(lane, p, s, l),
        );
        if !on {
            continue;
        }
        let hit = LaneHit {
            lane: id,
            longitudinal: s,
            lateral: l,
        };
        let dist = metadrive_distance(lane, s, l);
        let on_route = (route_index..(route_index + 2).min(route.roads.len()))
            .find(|&j| route.roads[j] == id.road);
        if let Some(j) = on_route {
            let better = best_route.is_none_or(|(bj, bd, _)| j < bj || (j == bj && dist < bd));
            if better {
                best_route = Some((j, dist, hit));
            }
        } else if best_other.is_none_or(|(bd, _)| dist < bd) {
            best_other = Some((dist, hit));
        }
    }
    match best_route {
        Some((j, _, hit)) => Localisation {
            lane: Some(hit),
            route_index: j,
        },
        None => Localisation {
            lane: best_other.map(|(_, h)| h),
            route_index,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::LineType;
    use std::f64::consts::FRAC_PI_2;

    const LINES: [LineType; 2] = [LineType::Broken, LineType::Broken];

    fn holds(lane: &Lane, p: Vec2) -> bool {
        let (s, l) = lane.local_coordinates(p);
        LaneBody::of(lane).contains(lane, p, s, l)
    }

    #[test]
    fn a_straight_lane_reaches_to_metadrives_last_polygon_sample() {
        // MetaDrive 0.4.3, seed 1000: the entrance (10 m) is held 0.0496 m past its end, the
        // straight `1R0_0_ -> 1R0_1_` (63.588 m) to 64 m, 0.0496 m beyond that; 0.042 m beside.
        let entrance = Lane::straight(Vec2::new(0.0, 7.0), Vec2::new(10.0, 7.0), 3.5, LINES);
        assert!(holds(&entrance, Vec2::new(10.047, 7.0)));
        assert!(!holds(&entrance, Vec2::new(10.068, 7.0)));
        assert!(holds(&entrance, Vec2::new(5.0, 7.0 + 1.75 + 0.04)));
        assert!(!holds(&entrance, Vec2::new(5.0, 7.0 + 1.75 + 0.06)));
        let ramp = Lane::straight(Vec2::ZERO, Vec2::new(63.588, 0.0), 3.5, LINES);
        assert!(holds(&ramp, Vec2::new(64.04, 0.0)));
        assert!(!holds(&ramp, Vec2::new(64.06, 0.0)));
        // A length a hair above a whole number gets one more sample (numpy's arange).
        assert_eq!(last_sample(35.000_000_000_000_014), 36.0);
        assert_eq!(last_sample(34.999_999_999_999_99), 35.0);
        assert_eq!(last_sample(10.0), 10.0);
    }

    #[test]
    fn an_arc_reaches_a_metre_past_its_last_sample_and_covers_its_chord() {
        // MetaDrive 0.4.3, seed 1000: the arc `1R0_1_ -> 2X2_0_` (r 20.5 m, 90 degrees, 32.2 m)
        // is held 1.849 m along its end heading past its end (last sample 33 m, then 1 m on),
        // 1.050 m before its start; the midpoint of its inner edge's chord is on it.
        let (r, w) = (20.5, 3.5);
        let arc = Lane::arc(Vec2::ZERO, r, -FRAC_PI_2, FRAC_PI_2, false, w, LINES);
        let length = arc.length();
        let end = arc.position(length, 0.0);
        let end_dir = Vec2::from_angle(arc.heading_at(length));
        assert!(holds(&arc, end + end_dir * 1.80));
        assert!(!holds(&arc, end + end_dir * 1.90));
        let start = arc.position(0.0, 0.0);
        let start_dir = Vec2::from_angle(arc.heading_at(0.0));
        assert!(holds(&arc, start - start_dir * 1.03));
        assert!(!holds(&arc, start - start_dir * 1.07));
        let inner = |s: f64| arc.position(s, w / 2.0);
        let chord_middle = (inner(0.0) + inner(length)) * 0.5;
        assert!(holds(&arc, chord_middle));
        assert!(
            !arc.contains(chord_middle, 0.05),
            "outside the lane's own strip"
        );
    }

    #[test]
    fn the_ego_stays_on_an_arc_it_has_just_left_as_in_metadrive() {
        // Whole episodes on MetaDrive 0.4.3 (seeds 100-104, 1000-1004): at the end of every arc
        // of the route MetaDrive kept the ego and its checkpoints on the arc for 1-3 steps, up
        // to 1.6 m past its end, where the next road starts (the old rule, 0.05 m past the end,
        // had moved on: checkpoint values apart by up to 1.0 on 62 steps).
        let map = (0..40)
            .filter_map(|seed| Map::generate(seed, &crate::map::MapConfig::default()).ok())
            .find(|m| {
                m.route.windows(2).any(|w| {
                    let lane0 = |r| m.network.road(r).and_then(|r| r.lanes.first());
                    matches!(lane0(w[0]).map(|l| l.shape), Some(LaneShape::Arc { .. }))
                        && matches!(
                            lane0(w[1]).map(|l| l.shape),
                            Some(LaneShape::Straight { .. })
                        )
                })
            })
            .expect("a generated route with an arc followed by a straight road");
        let route = Route::new(&map).unwrap();
        let j = (0..route.roads.len() - 1)
            .find(|&j| {
                let arc = route.ref_lane(&map, j).map(|l| l.shape);
                let next = route.ref_lane(&map, j + 1).map(|l| l.shape);
                matches!(arc, Some(LaneShape::Arc { .. }))
                    && matches!(next, Some(LaneShape::Straight { .. }))
            })
            .unwrap();
        let arc = route.ref_lane(&map, j).unwrap().clone();
        let length = arc.length();
        let end = arc.position(length, 0.0);
        let ahead = Vec2::from_angle(arc.heading_at(length));
        // MetaDrive's reach along the end heading: to its last sample, then 1 m on.
        let reach = last_sample(length) - length + 1.0;
        let at = |d: f64| localise(&map, &route, j, end + ahead * d);
        assert_eq!(at(0.5).route_index, j, "0.5 m past the arc's end");
        assert_eq!(at(reach - 0.1).route_index, j, "{reach} m reach");
        let beyond = at(reach + 0.2);
        assert_eq!(beyond.route_index, j + 1, "past its body: the next road");
        assert_eq!(
            beyond.lane.map(|h| h.lane.road),
            Some(route.roads[j + 1]),
            "{beyond:?}"
        );
    }
}
