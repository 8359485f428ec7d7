//! The paper's UGV observation (H-DSAC, "Real-World Experiment Design", observation space) as
//! pure functions of one localisation pose, the detected obstacle boxes and the route: (a) speed,
//! lateral offset from the lane centre and heading relative to it, (b) 240 lidar-like distances
//! to the detected instances, (c) the next 30 checkpoints and the driving command.
//!
//! Layout [`UGV_OBS_LAYOUT`] (`ugv-307`), every value in [0, 1]:
//!
//! | index | value |
//! |---|---|
//! | 0 | speed / `max_speed_mps` (reversing reads 0) |
//! | 1 | `0.5 - lateral / lane_width_m`, lateral in metres positive to the LEFT of the route: left of the centre line reads below 0.5 (MetaDrive's index 8, whose own sign is right-positive), the lane's edges 0 and 1 |
//! | 2 | `0.5 - sin(yaw - route direction) / 2`: nose left of the route direction reads below 0.5 (the native sim's index 2) |
//! | 3..63 | 30 checkpoints x [forward, left] in the vehicle frame: the vector to the checkpoint scaled down to at most `checkpoint_range_m` long (bearing kept), each component `(c / range + 1) / 2` (0.5 = at the vehicle) |
//! | 63..67 | current driving command, one-hot [follow lane, left, right, straight] |
//! | 67..307 | 240 ray distances / `lidar_range_m`, 1 = nothing within range |
//!
//! The lidar is the tail so that H-DSAC's `obs_pool_tail = 240` (train/src/hdsac.rs) min-pools
//! exactly these rays, sector 0 starting at ray 0 as for MetaDrive's layout.
//!
//! Rays: ray `i` leaves the ego pose point `(x, y)` at `yaw + i * 2 pi / 240`, counter-clockwise
//! from the nose (ray 0 ahead, 60 left, 120 behind, 180 right), as sim/src/lidar.rs and
//! MetaDrive. Each reads the exact distance to the nearest edge of a detected box along it; a
//! box is closed, so a ray starting inside or on a box reads 0. The ego's own footprint is not
//! modelled: the rays start at the pose point, whatever point of the vehicle localisation gives.
//!
//! Route: the checkpoints are the centre polyline; segment `i` runs from checkpoint `i` to
//! `i + 1`, and segments shorter than [`MIN_SEGMENT_M`] (repeated checkpoints) are skipped.
//! The vehicle is projected onto the nearest point of the segments from `search_from` on (ties
//! go to the earliest, so a loop's shared start/end point counts as its start); a projection on
//! a checkpoint belongs to the segment leaving it, and that checkpoint counts as passed. The
//! checkpoints ahead are those after the projection point; the 30 slots hold them in order, the
//! last checkpoint repeated once fewer remain. The command is the next checkpoint's.
//! Lateral offset: the signed distance to the projection point (sign: which side of the
//! segment's direction the vehicle is on). Ends of the route:
//! - before the start (projection before checkpoint 0 on the first segment): every checkpoint
//!   is ahead, lateral and heading are measured against the first segment's line extended back,
//!   the distance to the end is the whole route;
//! - at or past the end (projection on the last checkpoint): none is ahead (`next_checkpoint =
//!   route length`, all slots the last checkpoint, its command), lateral and heading against the
//!   last segment's line extended forward, distance to the end 0.
//!
//! A vehicle far from the route gets finite values: the lateral feature and the checkpoint
//! vectors are clipped; [`RouteProgress::lateral_m`] keeps the metres.

use serde::Deserialize;
use std::f64::consts::{PI, TAU};
use std::fmt;
use std::ops::{Add, Mul, Range, Sub};

/// Checkpoints in the observation (the paper: "the next 30 checkpoints").
pub const N_CHECKPOINTS: usize = 30;
/// Lidar-like distances (the paper: 240, as MetaDrive's lidar).
pub const N_RAYS: usize = 240;
/// Driving commands in the one-hot.
pub const N_COMMANDS: usize = 4;
/// Observation length: 3 state values, 2 per checkpoint, the command, the rays.
pub const UGV_OBS_DIM: usize = 3 + 2 * N_CHECKPOINTS + N_COMMANDS + N_RAYS;
/// The layout's name as announced in the stream descriptor.
pub const UGV_OBS_LAYOUT: &str = "ugv-307";

pub const IDX_SPEED: usize = 0;
pub const IDX_LATERAL: usize = 1;
pub const IDX_HEADING: usize = 2;
/// Checkpoint `k` is at `CHECKPOINTS.start + 2k` (forward) and `+ 2k + 1` (left).
pub const CHECKPOINTS: Range<usize> = 3..3 + 2 * N_CHECKPOINTS;
pub const COMMAND: Range<usize> = CHECKPOINTS.end..CHECKPOINTS.end + N_COMMANDS;
pub const LIDAR: Range<usize> = COMMAND.end..COMMAND.end + N_RAYS;

/// Route segments shorter than this carry no direction and are skipped (1 mm).
pub const MIN_SEGMENT_M: f64 = 1e-3;
/// Largest accepted coordinate or box size: beyond any map frame (UTM northings are < 1e7 m),
/// and small enough that squared distances cannot overflow.
pub const MAX_COORD_M: f64 = 1e9;

/// One named part of the layout.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObsField {
    pub name: &'static str,
    pub range: Range<usize>,
}

/// The layout's parts in order; they tile `0..UGV_OBS_DIM`.
#[must_use]
pub fn ugv_obs_layout() -> [ObsField; 6] {
    let f = |name, range| ObsField { name, range };
    [
        f("speed", IDX_SPEED..IDX_SPEED + 1),
        f("lateral", IDX_LATERAL..IDX_LATERAL + 1),
        f("heading", IDX_HEADING..IDX_HEADING + 1),
        f("checkpoints", CHECKPOINTS),
        f("command", COMMAND),
        f("lidar", LIDAR),
    ]
}

/// Scales of the observation.
#[derive(Clone, Debug, PartialEq, Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct UgvObservationConfig {
    /// Ray length; 50 m as MetaDrive's lidar, which the paper's representation follows.
    pub lidar_range_m: f64,
    /// Speed reading 1. Not stated in the paper; 10 m/s (36 km/h) for campus roads.
    pub max_speed_mps: f64,
    /// Checkpoint vectors are clipped to this length; 50 m as MetaDrive's `NAVI_POINT_DIST`
    /// (not stated in the paper).
    pub checkpoint_range_m: f64,
    /// Lateral offset of +-half of it reads 0 / 1; 4.5 m as the native sim's index 8
    /// (MetaDrive's `MAX_LANE_WIDTH`; not stated in the paper).
    pub lane_width_m: f64,
}

impl Default for UgvObservationConfig {
    fn default() -> Self {
        Self {
            lidar_range_m: 50.0,
            max_speed_mps: 10.0,
            checkpoint_range_m: 50.0,
            lane_width_m: 4.5,
        }
    }
}

impl UgvObservationConfig {
    /// # Errors
    /// [`ObservationError::InvalidConfig`] naming the first field that is not finite and
    /// positive.
    pub fn validate(&self) -> Result<(), ObservationError> {
        for (field, value) in [
            ("lidar_range_m", self.lidar_range_m),
            ("max_speed_mps", self.max_speed_mps),
            ("checkpoint_range_m", self.checkpoint_range_m),
            ("lane_width_m", self.lane_width_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ObservationError::InvalidConfig { field, value });
            }
        }
        Ok(())
    }
}

/// Localisation: pose in the world/map frame (x, y in m, yaw in rad counter-clockwise from +x)
/// and speed (m/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EgoState {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub speed: f64,
}

/// A detected obstacle instance: centre, yaw (rad, of its length axis), full length and width
/// (m), world frame. Velocity is not part of the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleBox {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub length: f64,
    pub width: f64,
}

/// A route checkpoint's driving command (wire value in brackets).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DrivingCommand {
    /// 0
    FollowLane,
    /// 1
    Left,
    /// 2
    Right,
    /// 3
    Straight,
}

impl DrivingCommand {
    /// # Errors
    /// [`ObservationError::UnknownCommand`] for a value above 3.
    pub fn from_u8(value: u8) -> Result<Self, ObservationError> {
        match value {
            0 => Ok(Self::FollowLane),
            1 => Ok(Self::Left),
            2 => Ok(Self::Right),
            3 => Ok(Self::Straight),
            _ => Err(ObservationError::UnknownCommand { value }),
        }
    }

    /// The wire value, also the one-hot position.
    #[must_use]
    pub fn as_u8(self) -> u8 {
        match self {
            Self::FollowLane => 0,
            Self::Left => 1,
            Self::Right => 2,
            Self::Straight => 3,
        }
    }
}

/// A route point (world frame, m) with its driving command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Checkpoint {
    pub x: f64,
    pub y: f64,
    pub command: DrivingCommand,
}

/// Which input a refused value came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Input {
    Ego,
    Box { index: usize },
    Checkpoint { index: usize },
}

impl fmt::Display for Input {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Ego => write!(f, "ego"),
            Self::Box { index } => write!(f, "boxes[{index}]"),
            Self::Checkpoint { index } => write!(f, "route[{index}]"),
        }
    }
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ObservationError {
    #[error("observation config `{field}` must be finite and positive, got {value}")]
    InvalidConfig { field: &'static str, value: f64 },
    #[error("{input}.{field} is not finite ({value})")]
    NonFinite {
        input: Input,
        field: &'static str,
        value: f64,
    },
    #[error("{input}.{field} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        input: Input,
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("a route needs at least 2 checkpoints, got {got}")]
    TooFewCheckpoints { got: usize },
    #[error("every segment of the {checkpoints}-checkpoint route is shorter than {min_m} m")]
    DegenerateRoute { checkpoints: usize, min_m: f64 },
    #[error("unknown driving command {value} (0 follow lane, 1 left, 2 right, 3 straight)")]
    UnknownCommand { value: u8 },
    #[error("search_from {search_from} is not a segment of a route with {segments} segments")]
    SegmentOutOfRange { search_from: usize, segments: usize },
}

fn check(
    input: Input,
    field: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), ObservationError> {
    if !value.is_finite() {
        return Err(ObservationError::NonFinite {
            input,
            field,
            value,
        });
    }
    if !(min..=max).contains(&value) {
        return Err(ObservationError::OutOfRange {
            input,
            field,
            value,
            min,
            max,
        });
    }
    Ok(())
}

fn check_ego(ego: &EgoState) -> Result<(), ObservationError> {
    let (i, m) = (Input::Ego, MAX_COORD_M);
    check(i, "x", ego.x, -m, m)?;
    check(i, "y", ego.y, -m, m)?;
    check(i, "yaw", ego.yaw, f64::MIN, f64::MAX)?;
    check(i, "speed", ego.speed, f64::MIN, f64::MAX)
}

fn check_box(index: usize, b: &ObstacleBox) -> Result<(), ObservationError> {
    let (i, m) = (Input::Box { index }, MAX_COORD_M);
    check(i, "x", b.x, -m, m)?;
    check(i, "y", b.y, -m, m)?;
    check(i, "yaw", b.yaw, f64::MIN, f64::MAX)?;
    check(i, "length", b.length, 0.0, m)?;
    check(i, "width", b.width, 0.0, m)
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct V2 {
    x: f64,
    y: f64,
}

impl V2 {
    const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    fn from_angle(a: f64) -> Self {
        let (s, c) = a.sin_cos();
        Self::new(c, s)
    }
    fn dot(self, o: Self) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// z of the 3-D cross product: positive when `o` is to the left of `self`.
    fn cross(self, o: Self) -> f64 {
        self.x * o.y - self.y * o.x
    }
    fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    /// Into a frame rotated by the angle whose sine and cosine are `s`, `c`.
    fn to_frame(self, s: f64, c: f64) -> Self {
        Self::new(self.x * c + self.y * s, -self.x * s + self.y * c)
    }
}

impl Add for V2 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y)
    }
}

impl Sub for V2 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y)
    }
}

impl Mul<f64> for V2 {
    type Output = Self;
    fn mul(self, k: f64) -> Self {
        Self::new(self.x * k, self.y * k)
    }
}

fn wrap_angle(a: f64) -> f64 {
    (a + PI).rem_euclid(TAU) - PI
}

/// A validated route: at least 2 finite checkpoints, one segment of at least [`MIN_SEGMENT_M`].
/// Built once per route so that each observation only projects.
#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    points: Vec<Checkpoint>,
    /// Arc length from checkpoint 0 to each checkpoint.
    cum: Vec<f64>,
    first_seg: usize,
    last_seg: usize,
}

/// Where the vehicle is on the route; what the adapter needs besides the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RouteProgress {
    /// Segment of the projection: pass it as the next step's `search_from`, so progress never
    /// runs backwards and a route passing near itself (a loop) is not cut short.
    pub segment: usize,
    /// First checkpoint ahead; the route's length in checkpoints at or past its end.
    pub next_checkpoint: usize,
    /// Arc length from the projection to the last checkpoint (0 at or past the end).
    pub distance_to_end_m: f64,
    /// Signed offset from the centre line, positive to the left.
    pub lateral_m: f64,
    /// `yaw - route direction` in [-pi, pi), positive = nose left.
    pub heading_error_rad: f64,
    /// The command in the observation.
    pub command: DrivingCommand,
    /// The projection is on the last checkpoint: the route is done.
    pub at_end: bool,
}

struct Projection {
    segment: usize,
    next: usize,
    lateral: f64,
    dir: V2,
    to_end: f64,
    at_end: bool,
}

impl Route {
    /// # Errors
    /// [`ObservationError::TooFewCheckpoints`] below 2, [`ObservationError::NonFinite`] /
    /// [`ObservationError::OutOfRange`] naming the checkpoint and coordinate,
    /// [`ObservationError::DegenerateRoute`] when all checkpoints coincide.
    pub fn new(points: Vec<Checkpoint>) -> Result<Self, ObservationError> {
        if points.len() < 2 {
            return Err(ObservationError::TooFewCheckpoints { got: points.len() });
        }
        for (index, c) in points.iter().enumerate() {
            let i = Input::Checkpoint { index };
            check(i, "x", c.x, -MAX_COORD_M, MAX_COORD_M)?;
            check(i, "y", c.y, -MAX_COORD_M, MAX_COORD_M)?;
        }
        let mut cum = Vec::with_capacity(points.len());
        let mut total = 0.0;
        let (mut first_seg, mut last_seg) = (None, None);
        cum.push(0.0);
        for (i, w) in points.windows(2).enumerate() {
            let len = (pt(&w[1]) - pt(&w[0])).norm();
            if len >= MIN_SEGMENT_M {
                first_seg.get_or_insert(i);
                last_seg = Some(i);
            }
            total += len;
            cum.push(total);
        }
        let (Some(first_seg), Some(last_seg)) = (first_seg, last_seg) else {
            return Err(ObservationError::DegenerateRoute {
                checkpoints: points.len(),
                min_m: MIN_SEGMENT_M,
            });
        };
        Ok(Self {
            points,
            cum,
            first_seg,
            last_seg,
        })
    }

    #[must_use]
    pub fn checkpoints(&self) -> &[Checkpoint] {
        &self.points
    }

    /// Number of segments (checkpoints - 1).
    #[must_use]
    pub fn segments(&self) -> usize {
        self.points.len() - 1
    }

    /// Arc length of the whole route (m).
    #[must_use]
    pub fn length_m(&self) -> f64 {
        self.cum[self.points.len() - 1]
    }

    fn p(&self, i: usize) -> V2 {
        pt(&self.points[i])
    }

    fn valid(&self, i: usize) -> bool {
        self.cum[i + 1] - self.cum[i] >= MIN_SEGMENT_M
    }

    fn project(&self, p: V2, search_from: usize) -> Result<Projection, ObservationError> {
        let segments = self.segments();
        if search_from >= segments {
            return Err(ObservationError::SegmentOutOfRange {
                search_from,
                segments,
            });
        }
        // (segment, t in [0, 1], nearest point, squared distance, clamped at the segment's end)
        let mut best: Option<(usize, f64, V2, f64, bool)> = None;
        for i in search_from.min(self.last_seg)..=self.last_seg {
            if !self.valid(i) {
                continue;
            }
            let (a, b) = (self.p(i), self.p(i + 1));
            let d = b - a;
            let raw = (p - a).dot(d) / d.dot(d);
            // Clamped ends use the checkpoint itself, so a vertex ties exactly between the
            // segments meeting there.
            let (t, q, end) = if raw <= 0.0 {
                (0.0, a, false)
            } else if raw >= 1.0 {
                (1.0, b, true)
            } else {
                (raw, a + d * raw, false)
            };
            let e = p - q;
            let d2 = e.dot(e);
            if best.is_none_or(|bst| d2 < bst.3) {
                best = Some((i, t, q, d2, end));
            }
        }
        let Some((mut seg, mut t, q, _, mut end)) = best else {
            // Unreachable: `last_seg` is valid and in the range searched.
            return Err(ObservationError::DegenerateRoute {
                checkpoints: self.points.len(),
                min_m: MIN_SEGMENT_M,
            });
        };
        if end && let Some(j) = (seg + 1..=self.last_seg).find(|&j| self.valid(j)) {
            // On a checkpoint: it is passed, the segment leaving it is the one ahead.
            (seg, t, end) = (j, 0.0, false);
        }
        let a = self.p(seg);
        let len = self.cum[seg + 1] - self.cum[seg];
        let dir = (self.p(seg + 1) - a) * (1.0 / len);
        let n = self.points.len();
        let total = self.length_m();
        let proj = if seg == self.first_seg && (p - a).dot(dir) < 0.0 {
            Projection {
                segment: seg,
                next: 0,
                lateral: dir.cross(p - a),
                dir,
                to_end: total - self.cum[seg],
                at_end: false,
            }
        } else if end {
            Projection {
                segment: seg,
                next: n,
                lateral: dir.cross(p - self.p(seg + 1)),
                dir,
                to_end: 0.0,
                at_end: true,
            }
        } else {
            let e = p - q;
            let dist = e.norm();
            Projection {
                segment: seg,
                next: seg + 1,
                // The side of the segment's direction; off a vertex's outer corner both
                // segments agree on it.
                lateral: if dir.cross(e) < 0.0 { -dist } else { dist },
                dir,
                to_end: (total - self.cum[seg] - t * len).max(0.0),
                at_end: false,
            }
        };
        Ok(proj)
    }
}

fn pt(c: &Checkpoint) -> V2 {
    V2::new(c.x, c.y)
}

fn unit(v: f64) -> f32 {
    v.clamp(0.0, 1.0) as f32
}

/// Builds the observation into `out` and reports the route progress. `search_from`: the first
/// segment the projection may use (0 when unknown, else the previous step's
/// [`RouteProgress::segment`]). On error `out` is untouched.
///
/// # Errors
/// [`ObservationError::InvalidConfig`] for a bad `cfg`; [`ObservationError::NonFinite`] /
/// [`ObservationError::OutOfRange`] naming the input (ego or box index) and field;
/// [`ObservationError::SegmentOutOfRange`] for `search_from` past the last segment.
pub fn build_observation(
    cfg: &UgvObservationConfig,
    ego: &EgoState,
    boxes: &[ObstacleBox],
    route: &Route,
    search_from: usize,
    out: &mut [f32; UGV_OBS_DIM],
) -> Result<RouteProgress, ObservationError> {
    cfg.validate()?;
    check_ego(ego)?;
    for (i, b) in boxes.iter().enumerate() {
        check_box(i, b)?;
    }
    let p = V2::new(ego.x, ego.y);
    let proj = route.project(p, search_from)?;
    let heading_error = wrap_angle(ego.yaw - proj.dir.y.atan2(proj.dir.x));

    out[IDX_SPEED] = unit(ego.speed / cfg.max_speed_mps);
    out[IDX_LATERAL] = unit(0.5 - proj.lateral / cfg.lane_width_m);
    out[IDX_HEADING] = unit(0.5 - heading_error.sin() / 2.0);

    let pts = route.checkpoints();
    let (s, c) = ego.yaw.sin_cos();
    let range = cfg.checkpoint_range_m;
    for (k, slot) in out[CHECKPOINTS].chunks_exact_mut(2).enumerate() {
        let idx = (proj.next + k).min(pts.len() - 1);
        let mut v = (pt(&pts[idx]) - p).to_frame(s, c);
        let norm = v.norm();
        if norm > range {
            v = v * (range / norm);
        }
        slot[0] = unit((v.x / range + 1.0) / 2.0);
        slot[1] = unit((v.y / range + 1.0) / 2.0);
    }

    let command = pts[proj.next.min(pts.len() - 1)].command;
    out[COMMAND].fill(0.0);
    out[COMMAND.start + usize::from(command.as_u8())] = 1.0;

    let mut dist = [0.0; N_RAYS];
    scan(p, ego.yaw, boxes, cfg.lidar_range_m, &mut dist);
    for (o, d) in out[LIDAR].iter_mut().zip(dist) {
        *o = unit(d / cfg.lidar_range_m);
    }

    Ok(RouteProgress {
        segment: proj.segment,
        next_checkpoint: proj.next,
        distance_to_end_m: proj.to_end,
        lateral_m: proj.lateral,
        heading_error_rad: heading_error,
        command,
        at_end: proj.at_end,
    })
}

const RAY_STEP: f64 = TAU / N_RAYS as f64;

/// Exact distance along the ray from `(x, y)` at angle `angle` to the nearest point of `b`
/// (0 from inside or on it), if below `max_m`. The reference for the lidar's broad phase.
#[must_use]
pub fn ray_box_distance(x: f64, y: f64, angle: f64, b: &ObstacleBox, max_m: f64) -> Option<f64> {
    let (sb, cb) = b.yaw.sin_cos();
    let o = (V2::new(x, y) - V2::new(b.x, b.y)).to_frame(sb, cb);
    let d = V2::from_angle(angle).to_frame(sb, cb);
    slab(o, d, b.length / 2.0, b.width / 2.0, max_m)
}

/// Distances (m, at most `range`) of the 240 rays from `origin` at `yaw` to `boxes`.
fn scan(origin: V2, yaw: f64, boxes: &[ObstacleBox], range: f64, out: &mut [f64; N_RAYS]) {
    *out = [range; N_RAYS];
    let dirs: [V2; N_RAYS] = std::array::from_fn(|i| V2::from_angle(yaw + i as f64 * RAY_STEP));
    let (sy, cy) = yaw.sin_cos();
    for b in boxes {
        let (hl, hw) = (b.length / 2.0, b.width / 2.0);
        let radius = hl.hypot(hw);
        let c = V2::new(b.x, b.y) - origin;
        let dist = c.norm();
        if dist - radius > range {
            continue;
        }
        // Broad phase: only the rays within the angular span of the box's bounding circle,
        // widened by a hair so rounding cannot drop a ray that touches a corner.
        let (lo, hi) = if dist <= radius {
            (0, N_RAYS as i64 - 1)
        } else {
            let rel = c.to_frame(sy, cy);
            let bearing = rel.y.atan2(rel.x);
            let span = (radius / dist).asin() + 1e-9;
            #[allow(clippy::cast_possible_truncation)]
            (
                ((bearing - span) / RAY_STEP).ceil() as i64,
                ((bearing + span) / RAY_STEP).floor() as i64,
            )
        };
        let (sb, cb) = b.yaw.sin_cos();
        let o = V2::new(-c.x, -c.y).to_frame(sb, cb);
        for k in lo..=hi {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let i = k.rem_euclid(N_RAYS as i64) as usize;
            if let Some(t) = slab(o, dirs[i].to_frame(sb, cb), hl, hw, out[i]) {
                out[i] = t;
            }
        }
    }
}

/// Ray/rectangle slab test in the box frame (origin `o`, unit direction `d`, half sizes):
/// the entry distance, 0 from inside, if below `max_t`.
fn slab(o: V2, d: V2, hx: f64, hy: f64, max_t: f64) -> Option<f64> {
    let (mut lo, mut hi) = (0.0_f64, max_t);
    for (oc, dc, h) in [(o.x, d.x, hx), (o.y, d.y, hy)] {
        if dc.abs() < 1e-12 {
            // Parallel to this pair of faces: inside the slab or never.
            if oc.abs() > h {
                return None;
            }
        } else {
            let (t1, t2) = ((-h - oc) / dc, (h - oc) / dc);
            lo = lo.max(t1.min(t2));
            hi = hi.min(t1.max(t2));
            if lo > hi {
                return None;
            }
        }
    }
    (lo < max_t).then_some(lo)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const CMD: DrivingCommand = DrivingCommand::FollowLane;

    fn ck(x: f64, y: f64) -> Checkpoint {
        Checkpoint { x, y, command: CMD }
    }

    fn ego(x: f64, y: f64, yaw: f64) -> EgoState {
        EgoState {
            x,
            y,
            yaw,
            speed: 5.0,
        }
    }

    fn bx(x: f64, y: f64, yaw: f64, length: f64, width: f64) -> ObstacleBox {
        ObstacleBox {
            x,
            y,
            yaw,
            length,
            width,
        }
    }

    /// A straight route along +x from -100 m to +100 m, a checkpoint every 10 m.
    fn straight() -> Route {
        let pts = (0..=20).map(|i| ck(-100.0 + 10.0 * f64::from(i), 0.0));
        Route::new(pts.collect()).unwrap()
    }

    fn obs(
        e: &EgoState,
        boxes: &[ObstacleBox],
        route: &Route,
    ) -> ([f32; UGV_OBS_DIM], RouteProgress) {
        let mut out = [f32::NAN; UGV_OBS_DIM];
        let pr = build_observation(
            &UgvObservationConfig::default(),
            e,
            boxes,
            route,
            0,
            &mut out,
        )
        .unwrap();
        (out, pr)
    }

    fn rays(e: &EgoState, boxes: &[ObstacleBox]) -> Vec<f32> {
        obs(e, boxes, &straight()).0[LIDAR].to_vec()
    }

    fn close(a: f32, b: f64) -> bool {
        (f64::from(a) - b).abs() < 1e-6
    }

    #[test]
    fn layout_tiles_the_observation() {
        let mut next = 0;
        for f in ugv_obs_layout() {
            assert_eq!(f.range.start, next, "{}", f.name);
            next = f.range.end;
        }
        assert_eq!(next, UGV_OBS_DIM);
        assert_eq!(UGV_OBS_LAYOUT, format!("ugv-{UGV_OBS_DIM}"));
        // The lidar is the tail H-DSAC pools.
        assert_eq!(LIDAR, UGV_OBS_DIM - 240..UGV_OBS_DIM);
    }

    #[test]
    fn box_ahead_hits_ray_0_at_its_near_face_and_one_left_hits_ray_60() {
        let e = ego(0.0, 0.0, 0.0);
        let r = rays(&e, &[bx(11.0, 0.0, 0.0, 2.0, 2.0)]);
        assert!(close(r[0], 10.0 / 50.0), "{}", r[0]);
        assert_eq!(r[60], 1.0);
        let r = rays(&e, &[bx(0.0, 11.0, 0.0, 2.0, 2.0)]);
        assert!(close(r[60], 10.0 / 50.0), "{}", r[60]);
        assert_eq!(r[0], 1.0);
        assert_eq!(r[180], 1.0);
        // Right is ray 180, behind ray 120, in a rotated and shifted ego frame too.
        let e = ego(3.0, -4.0, 1.0);
        let right = V2::new(3.0, -4.0) + V2::from_angle(1.0 - PI / 2.0) * 21.0;
        let r = rays(&e, &[bx(right.x, right.y, 1.0, 2.0, 2.0)]);
        assert!(close(r[180], 20.0 / 50.0), "{}", r[180]);
        let back = V2::new(3.0, -4.0) - V2::from_angle(1.0) * 11.0;
        let r = rays(&e, &[bx(back.x, back.y, 1.0, 2.0, 2.0)]);
        assert!(close(r[120], 10.0 / 50.0), "{}", r[120]);
        assert_eq!(r[0], 1.0);
    }

    #[test]
    fn rotated_box_is_hit_at_its_corner() {
        // A 2 m square turned 45 degrees, centred 10 m ahead: ray 0 meets its corner at
        // 10 - sqrt 2; unrotated it would read 9.
        let r = rays(&ego(0.0, 0.0, 0.0), &[bx(10.0, 0.0, PI / 4.0, 2.0, 2.0)]);
        assert!(close(r[0], (10.0 - 2f64.sqrt()) / 50.0), "{}", r[0]);
        // A 10 x 1 m bar turned 30 degrees: its long face's normal is 60 degrees off ray 0,
        // so the 0.5 m half width takes 0.5 / cos 60 = 1 m off the centre's 10 m.
        let r = rays(&ego(0.0, 0.0, 0.0), &[bx(10.0, 0.0, PI / 6.0, 10.0, 1.0)]);
        let want = 10.0 - 0.5 / (PI / 3.0).cos();
        assert!(close(r[0], want / 50.0), "{} vs {}", r[0], want / 50.0);
    }

    #[test]
    fn overlapping_boxes_nearest_face_wins_and_inside_reads_zero() {
        let e = ego(0.0, 0.0, 0.0);
        let r = rays(
            &e,
            &[bx(20.0, 0.0, 0.0, 10.0, 2.0), bx(14.0, 0.0, 0.0, 4.0, 4.0)],
        );
        assert!(close(r[0], 12.0 / 50.0), "{}", r[0]);
        let r = rays(
            &e,
            &[bx(0.5, 0.0, 0.3, 4.0, 2.0), bx(30.0, 0.0, 0.0, 2.0, 2.0)],
        );
        assert!(r.iter().all(|&v| v == 0.0), "{r:?}");
    }

    #[test]
    fn nothing_in_range_reads_one() {
        let e = ego(0.0, 0.0, 0.0);
        assert!(rays(&e, &[]).iter().all(|&v| v == 1.0));
        let r = rays(&e, &[bx(0.0, 52.0, 0.0, 2.0, 2.0)]);
        assert!(r.iter().all(|&v| v == 1.0));
        // Near face at 49 m: in range.
        let r = rays(&e, &[bx(0.0, 50.0, 0.0, 2.0, 2.0)]);
        assert!(close(r[60], 49.0 / 50.0));
    }

    #[test]
    fn lateral_offset_sign() {
        let route = straight();
        let (o, p) = obs(&ego(5.0, 1.0, 0.0), &[], &route);
        assert!((p.lateral_m - 1.0).abs() < 1e-12);
        // Left of the centre reads below 0.5, as the native sim's index 8.
        assert!(close(o[IDX_LATERAL], 0.5 - 1.0 / 4.5));
        let (o, p) = obs(&ego(5.0, -2.0, 0.0), &[], &route);
        assert!((p.lateral_m + 2.0).abs() < 1e-12);
        assert!(close(o[IDX_LATERAL], 0.5 + 2.0 / 4.5));
        let (o, _) = obs(&ego(5.0, 0.0, 0.0), &[], &route);
        assert_eq!(o[IDX_LATERAL], 0.5);
        // Against a route running west, "left" is south.
        let west = Route::new(vec![ck(0.0, 0.0), ck(-50.0, 0.0)]).unwrap();
        let (_, p) = obs(&ego(-5.0, -1.0, PI), &[], &west);
        assert!((p.lateral_m - 1.0).abs() < 1e-12);
    }

    #[test]
    fn heading_error_sign() {
        let route = straight();
        let (o, p) = obs(&ego(5.0, 0.0, 0.3), &[], &route);
        assert!((p.heading_error_rad - 0.3).abs() < 1e-12);
        assert!(close(o[IDX_HEADING], 0.5 - 0.3f64.sin() / 2.0));
        let (o, p) = obs(&ego(5.0, 0.0, -0.3), &[], &route);
        assert!((p.heading_error_rad + 0.3).abs() < 1e-12);
        assert!(o[IDX_HEADING] > 0.5);
        let (o, _) = obs(&ego(5.0, 0.0, TAU), &[], &route);
        assert!(close(o[IDX_HEADING], 0.5));
    }

    #[test]
    fn far_from_the_route_is_finite_and_clipped() {
        let (o, p) = obs(&ego(0.0, 1000.0, 0.0), &[], &straight());
        assert!(o.iter().all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(o[IDX_LATERAL], 0.0);
        assert!((p.lateral_m - 1000.0).abs() < 1e-9);
        // Each checkpoint vector is on the range's rim, bearing kept.
        let (fx, fy) = (o[CHECKPOINTS.start], o[CHECKPOINTS.start + 1]);
        let (x, y) = (2.0 * f64::from(fx) - 1.0, 2.0 * f64::from(fy) - 1.0);
        assert!((x.hypot(y) - 1.0).abs() < 1e-6);
        assert!(y < -0.99 && x > 0.0);
    }

    #[test]
    fn checkpoints_in_the_vehicle_frame_and_padding() {
        let route = Route::new(vec![
            ck(0.0, 0.0),
            ck(10.0, 0.0),
            ck(20.0, 0.0),
            ck(30.0, 0.0),
            ck(40.0, 0.0),
        ])
        .unwrap();
        // Facing north at (5, 0): checkpoint 1 is 5 m to the right, 0 m ahead.
        let (o, p) = obs(&ego(5.0, 0.0, PI / 2.0), &[], &route);
        assert_eq!(p.next_checkpoint, 1);
        let slot = |k: usize| {
            (
                o[CHECKPOINTS.start + 2 * k],
                o[CHECKPOINTS.start + 2 * k + 1],
            )
        };
        assert!(close(slot(0).0, 0.5) && close(slot(0).1, (-5.0 / 50.0 + 1.0) / 2.0));
        assert!(close(slot(3).1, (-35.0 / 50.0 + 1.0) / 2.0));
        // Three checkpoints remain after slot 0: slots 4..30 repeat the last.
        for k in 4..N_CHECKPOINTS {
            assert_eq!(slot(k), slot(3), "slot {k}");
        }
        assert_ne!(slot(2), slot(3));
    }

    #[test]
    fn a_passed_checkpoint_drops_out_even_if_beside_the_vehicle() {
        let route = straight();
        // Just past the checkpoint at x = 0: the next one is at x = 10.
        let (o, p) = obs(&ego(0.01, 3.0, 0.0), &[], &route);
        assert_eq!(p.next_checkpoint, 11);
        assert!(close(o[CHECKPOINTS.start], (9.99 / 50.0 + 1.0) / 2.0));
        // Exactly on a checkpoint: passed, the segment leaving it is the lane.
        let (_, p) = obs(&ego(0.0, 0.0, 0.0), &[], &route);
        assert_eq!((p.segment, p.next_checkpoint), (10, 11));
        // Facing backwards, the next checkpoint stays the route's, now behind the vehicle.
        let (o, p) = obs(&ego(5.0, 0.0, PI), &[], &route);
        assert_eq!(p.next_checkpoint, 11);
        assert!(close(o[CHECKPOINTS.start], (-5.0 / 50.0 + 1.0) / 2.0));
        // A turn's inner and outer side: the vertex at (10, 0) of an east-then-north route.
        let turn = Route::new(vec![ck(0.0, 0.0), ck(10.0, 0.0), ck(10.0, 10.0)]).unwrap();
        let (_, p) = obs(&ego(12.0, -1.0, 0.0), &[], &turn);
        assert_eq!(p.segment, 1);
        assert!((p.lateral_m + 5f64.sqrt()).abs() < 1e-12, "{}", p.lateral_m);
    }

    #[test]
    fn route_ends() {
        let route = straight();
        // Before the start: all ahead, lateral against the first segment's extension.
        let (o, p) = obs(&ego(-130.0, 2.0, 0.0), &[], &route);
        assert_eq!((p.segment, p.next_checkpoint, p.at_end), (0, 0, false));
        assert!((p.lateral_m - 2.0).abs() < 1e-12);
        assert!((p.distance_to_end_m - 200.0).abs() < 1e-9);
        assert!(close(o[CHECKPOINTS.start], (30.0 / 50.0 + 1.0) / 2.0));
        // Midway.
        let (_, p) = obs(&ego(55.0, 0.0, 0.0), &[], &route);
        assert!((p.distance_to_end_m - 45.0).abs() < 1e-9);
        assert!(!p.at_end);
        // Exactly on the last checkpoint and past it: done.
        for x in [100.0, 120.0] {
            let (o, p) = obs(&ego(x, -1.5, 0.0), &[], &route);
            assert_eq!((p.segment, p.next_checkpoint, p.at_end), (19, 21, true));
            assert_eq!(p.distance_to_end_m, 0.0);
            assert!((p.lateral_m + 1.5).abs() < 1e-12);
            let first = (o[CHECKPOINTS.start], o[CHECKPOINTS.start + 1]);
            for k in 1..N_CHECKPOINTS {
                let s = CHECKPOINTS.start + 2 * k;
                assert_eq!((o[s], o[s + 1]), first);
            }
            let want = ((100.0 - x) / 50.0 + 1.0) / 2.0;
            assert!(close(first.0, want));
        }
    }

    #[test]
    fn loop_route_needs_the_segment_hint_near_its_end() {
        let sq = [
            (0.0, 0.0),
            (100.0, 0.0),
            (100.0, 100.0),
            (0.0, 100.0),
            (0.0, 0.0),
        ];
        let route = Route::new(sq.iter().map(|&(x, y)| ck(x, y)).collect()).unwrap();
        let e = ego(0.5, 0.2, -PI / 2.0);
        let cfg = UgvObservationConfig::default();
        let mut out = [0.0; UGV_OBS_DIM];
        let cold = build_observation(&cfg, &e, &[], &route, 0, &mut out).unwrap();
        assert_eq!(cold.segment, 0);
        let warm = build_observation(&cfg, &e, &[], &route, 3, &mut out).unwrap();
        assert_eq!(warm.segment, 3);
        assert!((warm.distance_to_end_m - 0.2).abs() < 1e-9);
        // On the shared start/end point, the tie goes to the start.
        let start = build_observation(&cfg, &ego(0.0, 0.0, 0.0), &[], &route, 0, &mut out);
        let start = start.map(|p| (p.segment, p.next_checkpoint, p.at_end, p.distance_to_end_m));
        assert_eq!(start, Ok((0, 1, false, 400.0)));
        // Progress does not run back: behind the hinted segment's start, its start is passed.
        let back = build_observation(&cfg, &ego(60.0, 0.0, 0.0), &[], &route, 1, &mut out);
        assert_eq!(back.map(|p| p.next_checkpoint), Ok(2));
        assert_eq!(
            build_observation(&cfg, &e, &[], &route, 4, &mut out),
            Err(ObservationError::SegmentOutOfRange {
                search_from: 4,
                segments: 4
            })
        );
    }

    #[test]
    fn command_one_hot_is_the_next_checkpoints() {
        let route = Route::new(vec![
            ck(0.0, 0.0),
            Checkpoint {
                x: 10.0,
                y: 0.0,
                command: DrivingCommand::Left,
            },
            Checkpoint {
                x: 10.0,
                y: 10.0,
                command: DrivingCommand::Right,
            },
        ])
        .unwrap();
        let (o, p) = obs(&ego(5.0, 0.0, 0.0), &[], &route);
        assert_eq!(p.command, DrivingCommand::Left);
        assert_eq!(&o[COMMAND], &[0.0, 1.0, 0.0, 0.0]);
        let (o, _) = obs(&ego(10.0, 5.0, 0.0), &[], &route);
        assert_eq!(&o[COMMAND], &[0.0, 0.0, 1.0, 0.0]);
        for v in 0..4 {
            assert_eq!(DrivingCommand::from_u8(v).map(DrivingCommand::as_u8), Ok(v));
        }
        assert_eq!(
            DrivingCommand::from_u8(4),
            Err(ObservationError::UnknownCommand { value: 4 })
        );
    }

    #[test]
    fn speed_is_clipped() {
        let route = straight();
        let mut e = ego(0.0, 0.0, 0.0);
        for (speed, want) in [(5.0, 0.5), (25.0, 1.0), (-1.0, 0.0)] {
            e.speed = speed;
            assert!(close(obs(&e, &[], &route).0[IDX_SPEED], want));
        }
    }

    #[test]
    fn non_finite_inputs_are_refused_by_name() {
        let cfg = UgvObservationConfig::default();
        let route = straight();
        let good_e = ego(1.0, 0.0, 0.0);
        let good_b = bx(5.0, 5.0, 0.0, 2.0, 2.0);
        let mut out = [0.5; UGV_OBS_DIM];
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for (field, set) in [
                ("x", (|e, v| e.x = v) as fn(&mut EgoState, f64)),
                ("y", |e, v| e.y = v),
                ("yaw", |e, v| e.yaw = v),
                ("speed", |e, v| e.speed = v),
            ] {
                let mut e = good_e;
                set(&mut e, bad);
                let got = build_observation(&cfg, &e, &[good_b], &route, 0, &mut out);
                assert!(
                    matches!(got, Err(ObservationError::NonFinite { input: Input::Ego, field: f, .. }) if f == field),
                    "{got:?}"
                );
            }
            for (field, set) in [
                ("x", (|b, v| b.x = v) as fn(&mut ObstacleBox, f64)),
                ("y", |b, v| b.y = v),
                ("yaw", |b, v| b.yaw = v),
                ("length", |b, v| b.length = v),
                ("width", |b, v| b.width = v),
            ] {
                let mut b = good_b;
                set(&mut b, bad);
                let got = build_observation(&cfg, &good_e, &[good_b, b], &route, 0, &mut out);
                assert!(
                    matches!(got, Err(ObservationError::NonFinite { input: Input::Box { index: 1 }, field: f, .. }) if f == field),
                    "{got:?}"
                );
            }
            for (field, set) in [
                ("x", (|c, v| c.x = v) as fn(&mut Checkpoint, f64)),
                ("y", |c, v| c.y = v),
            ] {
                let mut pts = route.checkpoints().to_vec();
                set(&mut pts[3], bad);
                let got = Route::new(pts);
                assert!(
                    matches!(got, Err(ObservationError::NonFinite { input: Input::Checkpoint { index: 3 }, field: f, .. }) if f == field),
                    "{got:?}"
                );
            }
        }
        // Refused before anything was written.
        assert!(out.iter().all(|&v| v == 0.5));
        let neg = bx(5.0, 5.0, 0.0, -1.0, 2.0);
        let got = build_observation(&cfg, &good_e, &[neg], &route, 0, &mut out);
        assert!(matches!(
            got,
            Err(ObservationError::OutOfRange {
                field: "length",
                ..
            })
        ));
        let far = ego(2e9, 0.0, 0.0);
        let got = build_observation(&cfg, &far, &[], &route, 0, &mut out);
        assert!(matches!(
            got,
            Err(ObservationError::OutOfRange { field: "x", .. })
        ));
    }

    #[test]
    fn short_or_degenerate_routes_are_refused() {
        assert_eq!(
            Route::new(vec![ck(0.0, 0.0)]),
            Err(ObservationError::TooFewCheckpoints { got: 1 })
        );
        assert_eq!(
            Route::new(vec![]),
            Err(ObservationError::TooFewCheckpoints { got: 0 })
        );
        assert!(matches!(
            Route::new(vec![ck(1.0, 1.0), ck(1.0, 1.0), ck(1.0, 1.0 + 1e-4)]),
            Err(ObservationError::DegenerateRoute { checkpoints: 3, .. })
        ));
        // Repeated checkpoints are skipped, not refused.
        let r = Route::new(vec![
            ck(0.0, 0.0),
            ck(0.0, 0.0),
            ck(10.0, 0.0),
            ck(10.0, 0.0),
        ])
        .unwrap();
        let (o, p) = obs(&ego(10.0, 0.0, 0.0), &[], &r);
        assert!(p.at_end && p.next_checkpoint == 4);
        assert!(o.iter().all(|v| v.is_finite()));
        let (_, p) = obs(&ego(-1.0, 0.0, 0.0), &[], &r);
        assert_eq!((p.segment, p.next_checkpoint), (1, 0));
    }

    #[test]
    fn config_validation_and_parsing() {
        assert_eq!(UgvObservationConfig::default().validate(), Ok(()));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let cfg = UgvObservationConfig {
                lane_width_m: bad,
                ..Default::default()
            };
            assert!(matches!(
                cfg.validate(),
                Err(ObservationError::InvalidConfig {
                    field: "lane_width_m",
                    ..
                })
            ));
            let mut out = [0.0; UGV_OBS_DIM];
            let got = build_observation(&cfg, &ego(0.0, 0.0, 0.0), &[], &straight(), 0, &mut out);
            assert!(got.is_err());
        }
        let cfg: UgvObservationConfig = serde_json::from_str(r#"{"lidar_range_m": 30}"#).unwrap();
        assert_eq!(cfg.lidar_range_m, 30.0);
        assert_eq!(cfg.max_speed_mps, 10.0);
        assert!(serde_json::from_str::<UgvObservationConfig>(r#"{"lidar_range": 30}"#).is_err());
        // The range rescales the rays.
        let mut out = [0.0; UGV_OBS_DIM];
        let b = [bx(11.0, 0.0, 0.0, 2.0, 2.0)];
        build_observation(&cfg, &ego(0.0, 0.0, 0.0), &b, &straight(), 0, &mut out).unwrap();
        assert!(close(out[LIDAR.start], 10.0 / 30.0));
    }

    fn scene() -> impl Strategy<Value = (EgoState, Vec<ObstacleBox>, Vec<Checkpoint>)> {
        let e = (-50.0..50.0, -50.0..50.0, -PI..PI, 0.0..15.0)
            .prop_map(|(x, y, yaw, speed)| EgoState { x, y, yaw, speed });
        let b = (-60.0..60.0, -60.0..60.0, -PI..PI, 0.2..8.0, 0.2..4.0)
            .prop_map(|(x, y, yaw, l, w)| bx(x, y, yaw, l, w));
        let steps = prop::collection::vec((1.0..15.0, -0.6..0.6, 0u8..4), 1..45);
        let route = (-60.0..60.0, -60.0..60.0, -PI..PI, steps).prop_map(|(x, y, h0, steps)| {
            let (mut p, mut h) = (V2::new(x, y), h0);
            let mut pts = vec![ck(p.x, p.y)];
            for (len, turn, cmd) in steps {
                h += turn;
                p = p + V2::from_angle(h) * len;
                pts.push(Checkpoint {
                    x: p.x,
                    y: p.y,
                    command: DrivingCommand::from_u8(cmd).unwrap(),
                });
            }
            pts
        });
        (e, prop::collection::vec(b, 0..12), route)
    }

    proptest! {
        #[test]
        fn translating_and_rotating_the_scene_changes_nothing(
            (e, boxes, pts) in scene(),
            (tx, ty, th) in (-5e4..5e4, -5e4..5e4, -PI..PI),
        ) {
            let route = Route::new(pts.clone()).unwrap();
            let (o1, p1) = obs(&e, &boxes, &route);
            let (s, c) = th.sin_cos();
            let mv = |x: f64, y: f64| (x * c - y * s + tx, x * s + y * c + ty);
            let (x, y) = mv(e.x, e.y);
            let e2 = EgoState { x, y, yaw: e.yaw + th, speed: e.speed };
            let boxes2: Vec<_> = boxes.iter().map(|b| {
                let (x, y) = mv(b.x, b.y);
                ObstacleBox { x, y, yaw: b.yaw + th, ..*b }
            }).collect();
            let pts2 = pts.iter().map(|p| { let (x, y) = mv(p.x, p.y); Checkpoint { x, y, ..*p } });
            let route2 = Route::new(pts2.collect()).unwrap();
            let (o2, p2) = obs(&e2, &boxes2, &route2);
            for i in 0..UGV_OBS_DIM {
                prop_assert!((o1[i] - o2[i]).abs() < 1e-5, "index {}: {} vs {}", i, o1[i], o2[i]);
                prop_assert!((0.0..=1.0).contains(&o1[i]));
            }
            prop_assert_eq!((p1.segment, p1.next_checkpoint, p1.command), (p2.segment, p2.next_checkpoint, p2.command));
            prop_assert!((p1.lateral_m - p2.lateral_m).abs() < 1e-6);
            prop_assert!((p1.distance_to_end_m - p2.distance_to_end_m).abs() < 1e-6);
        }

        #[test]
        fn broad_phase_scan_equals_every_ray_against_every_box((e, boxes, _) in scene()) {
            let mut d = [0.0; N_RAYS];
            scan(V2::new(e.x, e.y), e.yaw, &boxes, 50.0, &mut d);
            for (i, &got) in d.iter().enumerate() {
                let angle = e.yaw + i as f64 * RAY_STEP;
                let want = boxes.iter()
                    .filter_map(|b| ray_box_distance(e.x, e.y, angle, b, 50.0))
                    .fold(50.0, f64::min);
                prop_assert!((got - want).abs() < 1e-9, "ray {}: {} vs {}", i, got, want);
            }
        }
    }
}
