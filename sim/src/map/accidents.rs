//! Accident scenes (MetaDrive's `TrafficObjectManager`): each straight, curve or ramp block holds
//! one with probability `accident_prob`, in the second half of one of its main route roads:
//! - 1/3: a cone zone on the outermost lane, 10 m long, a cone every 2 m in three rows;
//! - else 1/2: a broken-down vehicle with a warning triangle 10 m behind it, on a random lane;
//! - else 1/2: a barrier (2 m wide, at the lane's centre) across one random lane.
//!
//! A scene occupies one lane, and only roads with at least two lanes get one, so the route is
//! never closed.

use super::network::{LaneId, RoadId, RoadNetwork};
use super::{BlockKind, ObjectKind, StaticObject};
use crate::geom::OrientedBox;
use rand::Rng;

/// Square footprints of MetaDrive's cylinders (component/static_object/traffic_object.py):
/// `TrafficCone.RADIUS` 0.2 and `TrafficWarning.RADIUS` 0.5, so 0.4 m and 1.0 m across, what
/// the lidar sees of them head-on.
pub(crate) const CONE_SIZE: f64 = 0.4;
pub(crate) const TRIANGLE_SIZE: f64 = 1.0;
/// MetaDrive's `TrafficBarrier` box: 0.3 m along the lane, 2.0 m across it (its `LENGTH` lies
/// along the object's panda y axis, which a heading of 0 points across the lane), centred.
pub(crate) const BARRIER_DEPTH: f64 = 0.3;
pub(crate) const BARRIER_WIDTH: f64 = 2.0;
pub(crate) const BROKEN_VEHICLE_LENGTH: f64 = 4.5;
pub(crate) const BROKEN_VEHICLE_WIDTH: f64 = 1.9;
const CONE_ZONE_LENGTH: f64 = 10.0;
const CONE_SPACING: f64 = 2.0;
const TRIANGLE_BEHIND: f64 = 10.0;
/// Shortest road that can hold a scene in its second half.
const MIN_SITE_LENGTH: f64 = 20.0;

/// Uniform in [lo, hi), or `lo` when the range is empty (a short lane).
fn uniform(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// One accident scene per eligible block, with probability `prob`.
pub(crate) fn place_accidents(
    rng: &mut impl Rng,
    network: &RoadNetwork,
    sites: &[(BlockKind, Vec<RoadId>)],
    prob: f64,
) -> Vec<StaticObject> {
    let mut out = Vec::new();
    for (kind, roads) in sites {
        if !matches!(
            kind,
            BlockKind::Straight | BlockKind::Curve | BlockKind::InRamp | BlockKind::OutRamp
        ) {
            continue;
        }
        // Draw the coin for every eligible block, so a block's draw does not depend on the
        // geometry of the ones before it.
        let happens = rng.random::<f64>() < prob;
        let pick = rng.random::<f64>();
        let scene = rng.random::<f64>();
        if !happens {
            continue;
        }
        let candidates: Vec<RoadId> = roads
            .iter()
            .copied()
            .filter(|&r| {
                network.road(r).is_some_and(|road| {
                    road.lanes.len() >= 2
                        && road.lanes.iter().all(|l| l.length() >= MIN_SITE_LENGTH)
                })
            })
            .collect();
        if candidates.is_empty() {
            continue;
        }
        let idx = ((pick * candidates.len() as f64) as usize).min(candidates.len() - 1);
        let Some(&road_id) = candidates.get(idx) else {
            continue;
        };
        let Some(road) = network.road(road_id) else {
            continue;
        };
        let n = road.lanes.len();
        let lane_at = |i: usize| LaneId {
            road: road_id,
            index: u16::try_from(i).unwrap_or(u16::MAX),
        };
        if scene < 1.0 / 3.0 {
            cone_zone(rng, network, lane_at(n - 1), &mut out);
        } else {
            let lane = lane_at(rng.random_range(0..n));
            if scene < 2.0 / 3.0 {
                broken_down_vehicle(rng, network, lane, &mut out);
            } else {
                barrier(rng, network, lane, &mut out);
            }
        }
    }
    out
}

fn object(
    network: &RoadNetwork,
    lane: LaneId,
    s: f64,
    lat: f64,
    kind: ObjectKind,
) -> Option<StaticObject> {
    let l = network.lane(lane)?;
    let (length, width) = match kind {
        ObjectKind::Cone => (CONE_SIZE, CONE_SIZE),
        ObjectKind::WarningTriangle => (TRIANGLE_SIZE, TRIANGLE_SIZE),
        ObjectKind::Barrier => (BARRIER_DEPTH, BARRIER_WIDTH.min(l.width)),
        ObjectKind::BrokenDownVehicle => (BROKEN_VEHICLE_LENGTH, BROKEN_VEHICLE_WIDTH),
    };
    Some(StaticObject {
        kind,
        footprint: OrientedBox::new(l.position(s, lat), l.heading_at(s), length, width),
    })
}

fn cone_zone(rng: &mut impl Rng, net: &RoadNetwork, lane: LaneId, out: &mut Vec<StaticObject>) {
    let Some(l) = net.lane(lane) else { return };
    let len = l.length();
    let s0 = uniform(rng, len / 2.0, len - CONE_ZONE_LENGTH - CONE_SIZE);
    let rows = [-l.width / 4.0, 0.0, l.width / 4.0];
    let count = (CONE_ZONE_LENGTH / CONE_SPACING) as usize;
    for k in 0..=count {
        let s = s0 + CONE_SPACING * k as f64;
        for lat in rows {
            out.extend(object(net, lane, s, lat, ObjectKind::Cone));
        }
    }
}

fn broken_down_vehicle(
    rng: &mut impl Rng,
    net: &RoadNetwork,
    lane: LaneId,
    out: &mut Vec<StaticObject>,
) {
    let Some(l) = net.lane(lane) else { return };
    let len = l.length();
    let lo = (len / 2.0).max(TRIANGLE_BEHIND + TRIANGLE_SIZE);
    let s = uniform(rng, lo, len - BROKEN_VEHICLE_LENGTH / 2.0 - 0.5);
    out.extend(object(net, lane, s, 0.0, ObjectKind::BrokenDownVehicle));
    out.extend(object(
        net,
        lane,
        s - TRIANGLE_BEHIND,
        0.0,
        ObjectKind::WarningTriangle,
    ));
}

fn barrier(rng: &mut impl Rng, net: &RoadNetwork, lane: LaneId, out: &mut Vec<StaticObject>) {
    let Some(l) = net.lane(lane) else { return };
    let len = l.length();
    let s = uniform(rng, len / 2.0, len - BARRIER_DEPTH);
    out.extend(object(net, lane, s, 0.0, ObjectKind::Barrier));
}
