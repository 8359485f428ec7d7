//! MetaDrive's 259-value `LidarStateObservation` (obs/state_obs.py), every value in [0, 1].
//!
//! | index | value |
//! |---|---|
//! | 0, 1 | distance from the ego centre to the left / right edge of its route road / 18 m |
//! | 2 | `0.5 - sin(heading - lane heading) / 2` (0.5 = aligned, < 0.5 = nose left, towards the centre line) |
//! | 3 | `(speed_kmh + 1) / (max_speed_kmh + 1)` |
//! | 4 | `(steering_action / 60 + 1) / 2` (MetaDrive's quirk, kept) |
//! | 5, 6 | `(last steering / throttle action + 1) / 2` |
//! | 7 | absolute heading change over the last step (rad) / 0.1 |
//! | 8 | `(lateral * 2 / 4.5 + 1) / 2` in the current lane, lateral positive to the RIGHT as MetaDrive's |
//! | 9..19 | 2 checkpoints x [fwd, left, bend radius, turn direction, turn angle] |
//! | 19..259 | lidar hit fractions |
//!
//! Side distances follow `BaseVehicle._dist_to_route_left_right`: left = lateral offset from the
//! left edge of the reference lane (lane 0, next to the centre line), right = road width minus
//! left. In two-way roads the left edge is the centre line. The turn direction value is 0.0 for
//! a lane turning left (its heading rising, the way steering +1 turns) and 1.0 for one turning
//! right.
//!
//! Every sign here was measured on MetaDrive 0.4.3 in paired runs (issue 20,
//! `bridges/metadrive/conform.py`, `sim/tests/conformance.rs`): MetaDrive's world frame is this
//! one shifted (x along the first road, y to the driver's left, heading counter-clockwise);
//! steering +0.5 from rest turned its nose left and index 2 fell to 0.233 in 20 steps, index 0
//! and index 8 fell (closer to the centre line), index 7 rose to 0.472 whichever way it
//! steered; a lane turning left (heading +1.57 rad along it) gave direction 0.0, one turning
//! right 1.0, and the angle value is unsigned.

use crate::geom::Vec2;
use crate::lidar::NUM_RAYS;
use crate::map::{LaneShape, Map};
use crate::navigation::Route;
use crate::vehicle::EgoState;

/// Number of state values before the lidar.
pub const STATE_DIM: usize = 19;
/// Observation length.
pub const OBS_DIM: usize = STATE_DIM + NUM_RAYS;
/// One observation, MetaDrive's layout.
pub type Observation = [f32; OBS_DIM];

/// MetaDrive: `(MAX_LANE_NUM + 1) * MAX_LANE_WIDTH` = 4 * 4.5 m.
const SIDE_NORM: f64 = 18.0;
const MAX_LANE_WIDTH: f64 = 4.5;
/// MetaDrive's `NAVI_POINT_DIST`.
const NAVI_POINT_DIST: f64 = 50.0;
/// Largest curve radius and angle of MetaDrive's block parameter space.
const CURVE_RADIUS_MAX: f64 = 60.0;
const CURVE_ANGLE_MAX_DEG: f64 = 135.0;
/// MetaDrive's `MAX_STEERING` constant used in the state observation.
const OBS_STEERING_NORM: f64 = 60.0;

/// What the observation is computed from.
pub(crate) struct ObsInput<'a> {
    pub map: &'a Map,
    pub route: &'a Route,
    pub route_index: usize,
    /// Lateral offset (left positive) in the lane under the ego, if any.
    pub lane_lateral: Option<f64>,
    pub ego: &'a EgoState,
    pub last_action: [f64; 2],
    /// Heading change over the last env step (rad).
    pub heading_change: f64,
    pub max_speed_kmh: f64,
    pub lidar: &'a [f64; NUM_RAYS],
}

fn unit(v: f64) -> f32 {
    // NaN would survive clamp; the env guards state finiteness, this keeps obs in range anyway.
    if v.is_nan() {
        0.0
    } else {
        v.clamp(0.0, 1.0) as f32
    }
}

pub(crate) fn build(inp: &ObsInput<'_>, out: &mut Observation) {
    let ego = inp.ego;
    let p = ego.position;
    let fwd = Vec2::from_angle(ego.heading);
    let (n_lanes, lane_w) = inp.route.road_shape(inp.map, inp.route_index);
    let ref_lane = inp.route.ref_lane(inp.map, inp.route_index);

    let (ref_long, ref_lat) = ref_lane.map_or((0.0, 0.0), |l| l.local_coordinates(p));
    let to_left = lane_w / 2.0 - ref_lat;
    let to_right = n_lanes as f64 * lane_w - to_left;
    out[0] = unit(to_left / SIDE_NORM);
    out[1] = unit(to_right / SIDE_NORM);

    let lane_dir = Vec2::from_angle(ref_lane.map_or(ego.heading, |l| l.heading_at(ref_long)));
    // fwd . left normal = sin(heading - lane heading); MetaDrive's value falls as the nose
    // turns left.
    out[2] = unit(0.5 - fwd.dot(lane_dir.perp()).clamp(-1.0, 1.0) / 2.0);
    out[3] = unit((ego.speed_kmh() + 1.0) / (inp.max_speed_kmh + 1.0));
    out[4] = unit((inp.last_action[0] / OBS_STEERING_NORM + 1.0) / 2.0);
    out[5] = unit((inp.last_action[0] + 1.0) / 2.0);
    out[6] = unit((inp.last_action[1] + 1.0) / 2.0);
    let cos_change = inp.heading_change.cos().clamp(0.0, 1.0);
    out[7] = unit(cos_change.acos() / 0.1);
    let lat = inp.lane_lateral.unwrap_or(ref_lat);
    out[8] = unit((-lat * 2.0 / MAX_LANE_WIDTH + 1.0) / 2.0);

    for k in 0..2 {
        let idx = (inp.route_index + k).min(inp.route.last_index());
        let base = 9 + 5 * k;
        let Some(lane) = inp.route.ref_lane(inp.map, idx) else {
            out[base..base + 5].copy_from_slice(&[0.5, 0.5, 0.0, 0.5, 0.5]);
            continue;
        };
        // Checkpoint: end of the reference lane, laterally in the middle of the road.
        let middle = (n_lanes as f64 / 2.0 - 0.5) * lane_w;
        let ckpt = lane.position(lane.length(), -middle);
        let mut d = ckpt - p;
        let norm = d.norm();
        if norm > NAVI_POINT_DIST {
            d = d * (NAVI_POINT_DIST / norm);
        }
        out[base] = unit((d.dot(fwd) / NAVI_POINT_DIST + 1.0) / 2.0);
        out[base + 1] = unit((d.dot(fwd.perp()) / NAVI_POINT_DIST + 1.0) / 2.0);
        let (bend, dir, angle) = match lane.shape {
            LaneShape::Straight { .. } => (0.0, 0.0, 0.0),
            LaneShape::Arc {
                radius,
                sweep,
                clockwise,
                ..
            } => (
                radius / (CURVE_RADIUS_MAX + n_lanes as f64 * lane_w),
                // MetaDrive's direction: -1 for a clockwise (right-turning) lane, +1 otherwise.
                if clockwise { -1.0 } else { 1.0 },
                sweep.to_degrees(),
            ),
        };
        out[base + 2] = unit(bend);
        out[base + 3] = unit((-dir + 1.0) / 2.0);
        out[base + 4] = unit((angle / CURVE_ANGLE_MAX_DEG + 1.0) / 2.0);
    }
    for (o, &f) in out[STATE_DIM..].iter_mut().zip(inp.lidar.iter()) {
        *o = unit(f);
    }
}
