//! A privileged expert driver: it reads the map, the route and the true states of traffic and
//! static objects (no sensors), and drives like a careful human.
//!
//! - Path: the target lane on the current route road, continued along the route with
//!   [`Map::next_lane_on_route`] for [`ExpertConfig::path_length`] metres. A lane that ends
//!   before the destination (an acceleration lane, a deceleration lane's exit) is a dead end.
//! - Steering: Stanley on the front axle (path heading error + bounded cross-track correction)
//!   with the lane curvature as feed-forward, so curves are not cut.
//! - Speed: cruise speed, capped ahead of every curve by `sqrt(a_lat / curvature)` with a
//!   comfortable braking distance, then IDM against the nearest blocker on the path.
//! - Blockers: anything whose footprint is, or within [`ExpertConfig::prediction_horizon`]
//!   will be, inside the corridor the ego body sweeps along the path: static objects, traffic
//!   in the lane, traffic changing into it, crossing or merging at junctions (traffic is
//!   predicted along its lanes, including its chosen next lane). A dead-end lane's end is a
//!   blocker too, so the expert stops rather than run out of road.
//! - Lane changes: when the target lane's blocker is close and slow (or static, or the lane is
//!   a dead end), the neighbour lanes across broken lines are scored by their own blockers; the
//!   expert moves when one is clearly better and nothing is alongside or closing from behind.
//!
//! [`Expert::policy`] returns a Gaussian over the action (mean and a small fixed std) so that a
//! density rule can judge another driver's action against it.

use crate::env::Env;
use crate::geom::{OrientedBox, Vec2, wrap_angle};
use crate::map::{Lane, LaneId, LineType, Map};
use crate::traffic::TrafficVehicle;
use crate::vehicle::throttle_for_acceleration;
use std::collections::HashMap;

/// Path pieces kept (lanes are at least ~10 m long, the path at most ~100 m).
const MAX_SEGS: usize = 10;
/// How far behind the ego the path reaches, so vehicles behind can be recognised as followers.
const PATH_BACK: f64 = 20.0;
/// Slack at lane joints when projecting onto the path.
const JOINT_SLACK: f64 = 1.0;
/// Points farther than this from every path piece do not project (no query needs more: the
/// widest is a lane change's corridor plus a vehicle's size).
const PROJECT_BAND: f64 = 10.0;
/// Prediction step for traffic (s). With vehicle lengths >= 4.3 m and a corridor of ~2.6 m,
/// a crossing vehicle at 30 km/h cannot step over the corridor between samples.
const PREDICTION_DT: f64 = 0.5;
/// Traffic's free-road acceleration and target speed (`traffic.rs`), for predictions.
const TRAFFIC_ACCEL: f64 = 2.5;
const TRAFFIC_SPEED: f64 = 30.0 / 3.6;
/// Traffic's lateral relaxation time during its lane changes (`traffic.rs`).
const TRAFFIC_TAU_LATERAL: f64 = 0.8;

/// Below this speed (m/s) a blocker counts as standing: IDM keeps the standstill gap
/// (`ExpertConfig::static_gap`) from it, and the simulated human's standstill-gap rule applies.
pub const STANDING_SPEED: f64 = 1.0;

/// Lateral offset from a lane's centre (m) under which the ego counts as settled in it: lane
/// changes are decided only then, and a holding human hands back only then.
const SETTLED_OFFSET: f64 = 0.8;

/// Knobs of the expert.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpertConfig {
    /// Desired speed on a free straight road (km/h).
    pub cruise_kmh: f64,
    /// Lateral acceleration allowed in curves (m/s^2).
    pub lateral_accel: f64,
    /// Deceleration planned for curves and used by IDM as the comfortable one (m/s^2).
    pub comfort_decel: f64,
    /// IDM maximum acceleration (m/s^2).
    pub accel: f64,
    /// Hardest deceleration asked for (m/s^2).
    pub max_decel: f64,
    /// IDM standstill gap, bumper to bumper (m).
    pub min_gap: f64,
    /// Standstill gap to something standing still (m): room to steer around it from a stop.
    pub static_gap: f64,
    /// IDM time headway (s).
    pub time_headway: f64,
    /// Clearance kept on each side of the body from traffic (m).
    pub lateral_margin: f64,
    /// Clearance kept from static objects (m): they do not move, so less is needed, and
    /// squeezing past one from a standstill must stay possible.
    pub static_margin: f64,
    /// How far ahead traffic is predicted (s).
    pub prediction_horizon: f64,
    /// Length of the planned path ahead (m).
    pub path_length: f64,
    /// Stanley cross-track gain (1/s).
    pub stanley_gain: f64,
    /// Lane changes take about this long (s); sets the corridor of a lane change.
    pub lane_change_time: f64,
    /// Steps between two lane-change decisions.
    pub lane_change_cooldown: u32,
    /// Standard deviation of the action Gaussian, [steering, throttle].
    pub std: [f64; 2],
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            cruise_kmh: 55.0,
            lateral_accel: 2.5,
            comfort_decel: 3.0,
            accel: 2.0,
            max_decel: 8.0,
            min_gap: 3.0,
            static_gap: 7.0,
            time_headway: 1.0,
            lateral_margin: 0.35,
            static_margin: 0.15,
            prediction_horizon: 3.0,
            path_length: 90.0,
            stanley_gain: 1.5,
            lane_change_time: 2.5,
            lane_change_cooldown: 20,
            std: [0.12, 0.18],
        }
    }
}

/// The expert's Gaussian over `[steering, throttle_brake]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExpertAction {
    /// Mean action, inside [-1, 1].
    pub mean: [f64; 2],
    /// Standard deviation per component, > 0.
    pub std: [f64; 2],
}

impl ExpertAction {
    /// The mean as an env action.
    #[must_use]
    pub fn clipped(&self) -> [f32; 2] {
        [
            self.mean[0].clamp(-1.0, 1.0) as f32,
            self.mean[1].clamp(-1.0, 1.0) as f32,
        ]
    }
}

/// What the expert decided at its last call (for traces and tests).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExpertDebug {
    /// Lane it drives in or changes to.
    pub target: Option<LaneId>,
    /// Nearest blocker on the path: bumper gap (m) and speed along the path (m/s).
    pub blocker: Option<(f64, f64)>,
    /// Speed limit from cruise speed and curves (m/s) and the acceleration asked for.
    pub speed_limit: f64,
    pub accel: f64,
    /// Lateral offset of the ego from the centre of the lane it drives in or changes to (m).
    pub lateral_offset: f64,
}

impl ExpertDebug {
    /// Settled in its lane: no lane change under way and not drifted off its centre.
    #[must_use]
    pub fn settled(&self) -> bool {
        self.lateral_offset.abs() < SETTLED_OFFSET
    }
}

/// One lane of the path: `from..to` in lane coordinates, starting at path distance `offset`
/// (path distance 0 is the ego's position).
#[derive(Clone, Copy, Debug, Default)]
struct Seg {
    lane: Option<LaneId>,
    from: f64,
    to: f64,
    offset: f64,
    curvature: f64,
    /// A circle around the piece (centre at its middle, radius half its length): a cheap test
    /// that skips pieces far from a point.
    centre: Vec2,
    radius: f64,
}

impl Seg {
    fn new(id: LaneId, lane: &Lane, from: f64, to: f64, offset: f64) -> Self {
        Self {
            lane: Some(id),
            from,
            to,
            offset,
            curvature: lane.curvature(),
            centre: lane.position((from + to) / 2.0, 0.0),
            radius: (to - from).abs() / 2.0 + JOINT_SLACK,
        }
    }
}

/// The planned path along one lane of the current road and its route continuation.
#[derive(Clone, Copy, Debug)]
struct Path {
    segs: [Seg; MAX_SEGS],
    n: usize,
    /// Path distance of the last point.
    end: f64,
    /// The path stops because its lane ends before the destination.
    dead_end: bool,
    /// Ego lateral offset from the path (left positive) and the rate (lateral metres per metre
    /// travelled) at which a lane change brings it to zero: the corridor's centre line is
    /// `sign(lat0) * max(0, |lat0| - rate * s)`.
    lat0: f64,
    rate: f64,
}

/// Where a point is relative to the path.
#[derive(Clone, Copy, Debug)]
struct PathPoint {
    s: f64,
    lateral: f64,
    heading: f64,
}

impl Path {
    fn segs(&self) -> &[Seg] {
        &self.segs[..self.n]
    }

    /// Corridor centre (lateral offset from the path) at path distance `s`.
    fn centre(&self, s: f64) -> f64 {
        (self.lat0.abs() - self.rate * s.max(0.0)).max(0.0) * self.lat0.signum()
    }

    fn project(&self, map: &Map, p: Vec2) -> Option<PathPoint> {
        let mut best: Option<PathPoint> = None;
        for (k, seg) in self.segs().iter().enumerate() {
            let reach = seg.radius + PROJECT_BAND;
            if (p - seg.centre).norm_squared() > reach * reach {
                continue;
            }
            let Some(lane) = seg.lane.and_then(|id| map.network.lane(id)) else {
                continue;
            };
            let (s, l) = lane.local_coordinates(p);
            let lo = if k == 0 {
                seg.from
            } else {
                seg.from - JOINT_SLACK
            };
            let hi = if k + 1 == self.n {
                seg.to
            } else {
                seg.to + JOINT_SLACK
            };
            if s < lo || s > hi {
                continue;
            }
            if best.is_none_or(|b| l.abs() < b.lateral.abs()) {
                best = Some(PathPoint {
                    s: seg.offset + (s - seg.from),
                    lateral: l,
                    heading: lane.heading_at(s),
                });
            }
        }
        best
    }

    /// The path distance interval a box covers inside the corridor (`half_width` either side of
    /// the corridor centre), if it reaches into it.
    fn intrusion(&self, map: &Map, b: &OrientedBox, half_width: f64) -> Option<(f64, f64)> {
        let c = self.project(map, b.center)?;
        // Upper bound of the bounding radius without hypot (half length + half width).
        if (c.lateral - self.centre(c.s)).abs() > half_width + b.half_length + b.half_width {
            return None;
        }
        let (mut s_lo, mut s_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut l_lo, mut l_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for corner in b.corners() {
            let Some(q) = self.project(map, corner) else {
                continue;
            };
            let l = q.lateral - self.centre(q.s);
            s_lo = s_lo.min(q.s);
            s_hi = s_hi.max(q.s);
            l_lo = l_lo.min(l);
            l_hi = l_hi.max(l);
        }
        (s_lo.is_finite() && l_hi >= -half_width && l_lo <= half_width).then_some((s_lo, s_hi))
    }
}

/// The nearest thing on a path the ego must not run into.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Blocker {
    /// Bumper-to-bumper distance along the path (m); may be negative (already overlapping).
    gap: f64,
    /// Its speed along the path (m/s, >= 0).
    speed: f64,
}

impl Blocker {
    fn nearer(a: Option<Self>, b: Self) -> Option<Self> {
        Some(match a {
            Some(a) if a.gap <= b.gap => a,
            _ => b,
        })
    }
}

/// The expert driver. Keeps a little state between steps (its target lane and a lane-change
/// cooldown); call [`Expert::reset`] at the start of an episode.
#[derive(Clone, Debug)]
pub struct Expert {
    config: ExpertConfig,
    /// Lane index (across the road) the expert is driving in or changing to.
    target_index: Option<u16>,
    cooldown: u32,
    /// `next_lane_on_route` per lane, for the map identified by `cache_key`.
    next_cache: HashMap<LaneId, Option<LaneId>>,
    cache_key: (usize, u64),
    debug: ExpertDebug,
}

impl Default for Expert {
    fn default() -> Self {
        Self::new(ExpertConfig::default())
    }
}

impl Expert {
    #[must_use]
    pub fn new(config: ExpertConfig) -> Self {
        Self {
            config,
            target_index: None,
            cooldown: 0,
            next_cache: HashMap::new(),
            cache_key: (0, 0),
            debug: ExpertDebug::default(),
        }
    }

    #[must_use]
    pub fn config(&self) -> &ExpertConfig {
        &self.config
    }

    /// What the last [`Expert::policy`] call decided.
    #[must_use]
    pub fn debug(&self) -> ExpertDebug {
        self.debug
    }

    /// Forgets the per-episode state.
    pub fn reset(&mut self) {
        self.target_index = None;
        self.cooldown = 0;
        self.next_cache.clear();
    }

    /// The mean action, clipped to [-1, 1].
    pub fn act(&mut self, env: &Env) -> [f32; 2] {
        self.policy(env).clipped()
    }

    /// The expert's Gaussian over its action for the current state of `env`.
    pub fn policy(&mut self, env: &Env) -> ExpertAction {
        let map = env.map();
        let key = (std::ptr::from_ref(map) as usize, env.seed());
        if key != self.cache_key {
            self.next_cache.clear();
            self.cache_key = key;
        }
        // Early returns below (off the route) leave nothing stale behind.
        self.debug = ExpertDebug::default();
        let ego = env.ego();
        let st = ego.state;
        let p = &ego.params;
        let v = st.vx.max(0.0);
        let Some((road_lane, n_lanes)) = self.current_lane(env) else {
            // Nowhere near the route: stop.
            return self.gaussian(0.0, -1.0);
        };
        let max_index = u16::try_from(n_lanes.saturating_sub(1)).unwrap_or(0);
        let target_index = self.target_index.unwrap_or(road_lane.index).min(max_index);
        let mut target = LaneId {
            road: road_lane.road,
            index: target_index,
        };
        let half_width = p.width / 2.0 + self.config.lateral_margin;
        let Some(mut path) = self.path(map, target, (st.position, st.heading), v) else {
            return self.gaussian(0.0, -1.0);
        };
        let mut blocker = self.blocker(env, &path, half_width);

        self.cooldown = self.cooldown.saturating_sub(1);
        let settled = path.lat0.abs() < SETTLED_OFFSET;
        if settled && self.cooldown == 0 && self.wants_to_change(&path, blocker, v) {
            let current_utility = self.utility(&path, blocker);
            let mut best: Option<(f64, LaneId, Path, Option<Blocker>)> = None;
            for side in [-1_i32, 1] {
                let Some(cand) = self.neighbour(map, target, side) else {
                    continue;
                };
                let Some(cpath) = self.path(map, cand, (st.position, st.heading), v) else {
                    continue;
                };
                if cpath.dead_end && cpath.end < self.config.path_length * 0.9 && !path.dead_end {
                    continue;
                }
                if !self.merge_is_safe(env, &cpath, v) {
                    continue;
                }
                let cblocker = self.blocker(env, &cpath, half_width);
                let u = self.utility(&cpath, cblocker);
                if u > current_utility + 15.0 && best.as_ref().is_none_or(|b| u > b.0) {
                    best = Some((u, cand, cpath, cblocker));
                }
            }
            if let Some((_, cand, cpath, cblocker)) = best {
                target = cand;
                path = cpath;
                blocker = cblocker;
                self.cooldown = self.config.lane_change_cooldown;
            }
        } else if !settled && !self.merge_is_safe(env, &path, v) {
            // Something closed in on the lane being changed to: go back if still mostly in the
            // old lane.
            if road_lane.index != target.index
                && let Some(back) = self.path(map, road_lane, (st.position, st.heading), v)
            {
                target = road_lane;
                path = back;
                blocker = self.blocker(env, &path, half_width);
            }
        }
        self.target_index = Some(target.index);

        let steer = self.steering(env, &path);
        let v0 = self.speed_limit(&path);
        let a = self.idm(v, v0, blocker);
        let throttle = throttle_for_acceleration(p, a, v);
        self.debug = ExpertDebug {
            target: Some(target),
            blocker: blocker.map(|b| (b.gap, b.speed)),
            speed_limit: v0,
            accel: a,
            lateral_offset: path.lat0,
        };
        self.gaussian(steer, throttle)
    }

    fn gaussian(&self, steer: f64, throttle: f64) -> ExpertAction {
        ExpertAction {
            mean: [steer.clamp(-1.0, 1.0), throttle.clamp(-1.0, 1.0)],
            std: [self.config.std[0].max(1e-3), self.config.std[1].max(1e-3)],
        }
    }

    /// The route lane the ego is in (or nearest to) and the number of lanes of its road.
    fn current_lane(&self, env: &Env) -> Option<(LaneId, usize)> {
        let map = env.map();
        let ego = env.ego();
        if let Some(hit) = ego.lane
            && map.route_index(hit.lane.road).is_some()
        {
            let n = map.network.road(hit.lane.road)?.lanes.len();
            return Some((hit.lane, n));
        }
        let road_id = *map.route.get(ego.route_index)?;
        let road = map.network.road(road_id)?;
        let mut best: Option<(f64, u16)> = None;
        for (i, lane) in road.lanes.iter().enumerate() {
            let (_, l) = lane.local_coordinates(ego.state.position);
            if best.is_none_or(|(d, _)| l.abs() < d) {
                best = Some((l.abs(), u16::try_from(i).unwrap_or(u16::MAX)));
            }
        }
        let (d, index) = best?;
        (d < 3.0 * map.config.lane_width).then_some((
            LaneId {
                road: road_id,
                index,
            },
            road.lanes.len(),
        ))
    }

    fn next_on_route(&mut self, map: &Map, lane: LaneId) -> Option<LaneId> {
        *self
            .next_cache
            .entry(lane)
            .or_insert_with(|| map.next_lane_on_route(lane))
    }

    /// The path from the ego's position along `lane` and its route continuation.
    fn path(&mut self, map: &Map, lane: LaneId, ego: (Vec2, f64), v: f64) -> Option<Path> {
        let l = map.network.lane(lane)?;
        let (s0, lat0) = l.local_coordinates(ego.0);
        // A lane change closes the offset over about `lane_change_time`, or faster when the ego
        // already points at the lane (it swept there from a stop, say).
        let blend = (v * self.config.lane_change_time).max(8.0);
        let toward = -lat0.signum() * wrap_angle(ego.1 - l.heading_at(s0));
        let rate = (lat0.abs() / blend).max(toward.clamp(0.0, 0.8).tan());
        let mut path = Path {
            segs: [Seg::default(); MAX_SEGS],
            n: 1,
            end: l.length() - s0,
            dead_end: false,
            lat0,
            rate,
        };
        path.segs[0] = Seg::new(lane, l, s0 - PATH_BACK, l.length(), -PATH_BACK);
        let mut cur = lane;
        while path.end < self.config.path_length && path.n < MAX_SEGS {
            match self.next_on_route(map, cur) {
                Some(next) => {
                    let Some(nl) = map.network.lane(next) else {
                        break;
                    };
                    path.segs[path.n] = Seg::new(next, nl, 0.0, nl.length(), path.end);
                    path.n += 1;
                    path.end += nl.length();
                    cur = next;
                }
                None => {
                    path.dead_end = map.destination_road() != Some(cur.road);
                    break;
                }
            }
        }
        Some(path)
    }

    /// The neighbour lane on `side` (-1 left, +1 right) reachable across a broken line.
    fn neighbour(&self, map: &Map, lane: LaneId, side: i32) -> Option<LaneId> {
        let road = map.network.road(lane.road)?;
        let l = road.lanes.get(usize::from(lane.index))?;
        let line = if side < 0 { l.line_left } else { l.line_right };
        if line != LineType::Broken {
            return None;
        }
        let index = if side < 0 {
            lane.index.checked_sub(1)?
        } else {
            lane.index + 1
        };
        (usize::from(index) < road.lanes.len()).then_some(LaneId {
            road: lane.road,
            index,
        })
    }

    fn wants_to_change(&self, path: &Path, blocker: Option<Blocker>, v: f64) -> bool {
        let cruise = self.config.cruise_kmh / 3.6;
        let lookahead = 25.0 + 3.0 * v;
        let blocked = blocker.is_some_and(|b| b.gap < lookahead && b.speed < 0.8 * cruise);
        blocked || (path.dead_end && path.end < lookahead + 20.0)
    }

    /// How good a path is for the next few seconds: free distance, crediting a moving leader.
    fn utility(&self, path: &Path, blocker: Option<Blocker>) -> f64 {
        let free = if path.dead_end { path.end } else { 1000.0 };
        blocker.map_or(free, |b| (b.gap + 4.0 * b.speed).min(free))
    }

    /// Nothing alongside the target lane's first metres, and nothing closing in from behind.
    fn merge_is_safe(&self, env: &Env, path: &Path, v: f64) -> bool {
        let map = env.map();
        let ego = env.ego();
        let hl = ego.params.length / 2.0;
        for t in env.traffic() {
            if (t.position - ego.state.position).norm_squared() > 60.0 * 60.0 {
                continue;
            }
            let Some(q) = path.project(map, t.position) else {
                continue;
            };
            let lane_width = map.config.lane_width;
            if q.lateral.abs() > lane_width * 0.5 + t.footprint().half_width {
                continue;
            }
            let closing = (t.speed - v).max(0.0);
            let rear = hl + 6.0 + 4.0 * closing + t.footprint().half_length;
            let front = hl + 2.0 + t.footprint().half_length;
            if q.s > -rear && q.s < front {
                return false;
            }
        }
        true
    }

    /// Nearest blocker on the path: static objects, a dead end, and traffic now or predicted.
    fn blocker(&self, env: &Env, path: &Path, half_width: f64) -> Option<Blocker> {
        let map = env.map();
        let ego = env.ego();
        let pos = ego.state.position;
        let hl = ego.params.length / 2.0;
        let v = ego.state.vx.max(0.0);
        let static_half_width = half_width - self.config.lateral_margin + self.config.static_margin;
        let reach = path.end.max(0.0) + 10.0;
        let reach2 = reach * reach;
        let mut best: Option<Blocker> = None;
        if path.dead_end {
            best = Some(Blocker {
                gap: path.end - hl,
                speed: 0.0,
            });
        }
        for o in env.objects() {
            if (o.footprint.center - pos).norm_squared() > reach2 {
                continue;
            }
            if let Some((s_lo, s_hi)) = path.intrusion(map, &o.footprint, static_half_width)
                && s_hi > -hl
            {
                best = Blocker::nearer(
                    best,
                    Blocker {
                        gap: s_lo - hl,
                        speed: 0.0,
                    },
                );
            }
        }
        let horizon_reach = reach + TRAFFIC_SPEED * self.config.prediction_horizon;
        // The ego's body where it stands, with a margin: a vehicle predicted to run into it
        // there cannot be avoided by braking.
        let fp = ego.footprint;
        let ego_box = OrientedBox::new(
            fp.center,
            fp.heading,
            2.0 * fp.half_length + 0.6,
            2.0 * fp.half_width + 0.6,
        );
        for t in env.traffic() {
            if (t.position - pos).norm_squared() > horizon_reach * horizon_reach {
                continue;
            }
            if let Some(b) = self.traffic_blocker(map, path, t, half_width, &ego_box, v) {
                best = Blocker::nearer(best, b);
            }
        }
        best
    }

    fn traffic_blocker(
        &self,
        map: &Map,
        path: &Path,
        t: &TrafficVehicle,
        half_width: f64,
        ego_box: &OrientedBox,
        v: f64,
    ) -> Option<Blocker> {
        let hl = ego_box.half_length - 0.3;
        // Its motion relative to the path where it is now.
        let now = path.project(map, t.position);
        let aligned = now.is_some_and(|q| wrap_angle(t.heading - q.heading).abs() < 0.6);
        if aligned && now.is_some_and(|q| q.s < 0.0) {
            // A follower: keeping its distance is its job.
            return None;
        }
        let along = now.map_or(0.0, |q| (t.speed * (t.heading - q.heading).cos()).max(0.0));
        let steps = (self.config.prediction_horizon / PREDICTION_DT).round() as usize;
        for k in 0..=steps {
            let time = k as f64 * PREDICTION_DT;
            let b = if k == 0 {
                t.footprint()
            } else {
                predict_footprint(map, t, time)?
            };
            let Some((s_lo, s_hi)) = path.intrusion(map, &b, half_width) else {
                continue;
            };
            if s_hi < -hl {
                continue;
            }
            if aligned {
                // A leader (or one changing into the lane): where it is now, in path terms.
                return Some(Blocker {
                    gap: s_lo - along * time - hl,
                    speed: along,
                });
            }
            if k > 0 && (s_hi <= hl + 1.0 || b.intersects(ego_box)) {
                // It would hit the ego where the ego is now: braking cannot help, moving on can.
                return None;
            }
            if k > 0 && v > 3.0 {
                // The ego clears the conflict well before it arrives: go first.
                let clear = (s_hi + hl + 2.0) / v;
                if clear + 1.0 < time {
                    return None;
                }
                // Too late to stop short of it: stopping inside its way is the worst choice,
                // so carry on.
                let stop = v * v / (2.0 * 0.8 * self.config.max_decel);
                if s_lo - hl < stop + 0.5 {
                    return None;
                }
            }
            return Some(Blocker {
                gap: s_lo - hl,
                speed: 0.0,
            });
        }
        None
    }

    /// Stanley on the front axle; returns the steering action. No curvature feed-forward: with
    /// the front axle on an arc, the heading error to the arc's tangent there already equals the
    /// steady-state steering angle, and adding `atan(L * curvature)` would double it.
    fn steering(&self, env: &Env, path: &Path) -> f64 {
        let map = env.map();
        let ego = env.ego();
        let st = ego.state;
        let p = &ego.params;
        let front = st.position + Vec2::from_angle(st.heading) * p.front_wheelbase;
        let Some(q) = path.project(map, front) else {
            return 0.0;
        };
        let v = st.vx.max(0.0);
        let heading_error = wrap_angle(q.heading - st.heading);
        // Bounded cross-track correction: lane changes and recoveries at about 1.5 m/s lateral.
        let max_corr = (1.5 / v.max(1.0)).clamp(0.1, 0.6).asin();
        let corr = (self.config.stanley_gain * -q.lateral / (v + 2.0))
            .atan()
            .clamp(-max_corr, max_corr);
        (heading_error + corr) / p.max_steering_rad
    }

    /// Highest speed that respects the cruise speed and every curve ahead (braking in time).
    fn speed_limit(&self, path: &Path) -> f64 {
        let cfg = &self.config;
        let mut v0 = cfg.cruise_kmh / 3.6;
        for seg in path.segs() {
            let seg_end = seg.offset + (seg.to - seg.from);
            if seg.curvature == 0.0 || seg_end < 0.0 {
                continue;
            }
            let v_curve = (cfg.lateral_accel / seg.curvature.abs()).sqrt();
            let d = seg.offset.max(0.0);
            v0 = v0.min((v_curve * v_curve + 2.0 * cfg.comfort_decel * d).sqrt());
        }
        v0.max(1.0)
    }

    /// Intelligent Driver Model acceleration.
    fn idm(&self, v: f64, v0: f64, blocker: Option<Blocker>) -> f64 {
        let cfg = &self.config;
        let mut a = cfg.accel * (1.0 - (v / v0).powi(4));
        if let Some(b) = blocker {
            let dv = v - b.speed;
            let s0 = if b.speed < STANDING_SPEED {
                cfg.static_gap
            } else {
                cfg.min_gap
            };
            let s_star = s0
                + (v * cfg.time_headway + v * dv / (2.0 * (cfg.accel * cfg.comfort_decel).sqrt()))
                    .max(0.0);
            let gap = b.gap.max(0.1);
            a -= cfg.accel * (s_star / gap).powi(2);
            if b.gap < 0.5 {
                a = -cfg.max_decel;
            }
        }
        a.clamp(-cfg.max_decel, cfg.accel)
    }
}

/// A traffic vehicle's footprint `time` seconds ahead: along its lane (then its chosen next
/// lane) at free-road IDM acceleration up to its target speed, lane-change offset decaying.
fn predict_footprint(map: &Map, t: &TrafficVehicle, time: f64) -> Option<OrientedBox> {
    let v0 = t.speed;
    let ds = if v0 >= TRAFFIC_SPEED {
        v0 * time
    } else {
        let t_acc = ((TRAFFIC_SPEED - v0) / TRAFFIC_ACCEL).min(time);
        v0 * t_acc + 0.5 * TRAFFIC_ACCEL * t_acc * t_acc + TRAFFIC_SPEED * (time - t_acc)
    };
    let mut lane_id = t.lane;
    let mut s = t.longitudinal + ds;
    let lane = map.network.lane(lane_id)?;
    if s > lane.length()
        && let Some(next) = t.next_lane()
    {
        s -= lane.length();
        lane_id = next;
    }
    let lane = map.network.lane(lane_id)?;
    let lat = t.lateral * (-time / TRAFFIC_TAU_LATERAL).exp();
    let (len, wid) = t.size.dimensions();
    Some(OrientedBox::new(
        lane.position(s, lat),
        lane.heading_at(s),
        len,
        wid,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;
    use crate::map::{MapConfig, ObjectKind, StaticObject};

    fn quiet() -> EnvConfig {
        EnvConfig {
            traffic_density: 0.0,
            ..EnvConfig::default()
        }
    }

    /// Drives until the episode ends; returns (arrived, total cost, steps).
    fn drive(env: &mut Env, expert: &mut Expert) -> (bool, f64, u32) {
        loop {
            let a = expert.act(env);
            let s = env.step(a).unwrap();
            if s.terminated || s.truncated {
                return (s.info.arrive_dest, s.info.total_cost, s.info.episode_length);
            }
        }
    }

    fn add(map: &mut Map, kind: ObjectKind, lane: u16, s: f64, size: (f64, f64)) {
        let id = LaneId {
            road: map.spawn_lane.road,
            index: lane,
        };
        let l = map.network.lane(id).unwrap();
        map.objects.push(StaticObject {
            kind,
            footprint: OrientedBox::new(l.position(s, 0.0), l.heading_at(s), size.0, size.1),
        });
    }

    #[test]
    fn completes_a_straight_road_without_cost() {
        let mut env = Env::straight(quiet(), 300.0).unwrap();
        let mut expert = Expert::default();
        let (arrived, cost, steps) = drive(&mut env, &mut expert);
        assert!(arrived, "did not arrive in {steps} steps");
        assert_eq!(cost, 0.0);
        // It actually cruises: 300 m at well above walking pace.
        assert!(steps < 400, "{steps} steps");
    }

    #[test]
    fn changes_lane_around_a_broken_down_vehicle() {
        let mut map = Map::straight(300.0, MapConfig::default());
        add(
            &mut map,
            ObjectKind::BrokenDownVehicle,
            0,
            120.0,
            (4.5, 1.9),
        );
        add(&mut map, ObjectKind::WarningTriangle, 0, 110.0, (0.5, 0.5));
        let mut env = Env::straight(quiet(), 300.0).unwrap();
        env.reset_with_map(map, 0).unwrap();
        let mut expert = Expert::default();
        let mut left_lane_0 = false;
        loop {
            let a = expert.act(&env);
            let s = env.step(a).unwrap();
            left_lane_0 |= env.ego().lane.is_some_and(|h| h.lane.index == 1);
            assert_eq!(s.cost, 0.0, "cost at step {}", s.info.episode_length);
            if s.terminated || s.truncated {
                assert!(s.info.arrive_dest);
                break;
            }
        }
        assert!(left_lane_0, "it should have moved to lane 1");
    }

    #[test]
    fn stops_before_what_it_cannot_pass() {
        let mut map = Map::straight(300.0, MapConfig::default());
        for lane in 0..3 {
            add(&mut map, ObjectKind::Barrier, lane, 100.0, (0.8, 3.5));
        }
        let mut env = Env::straight(quiet(), 300.0).unwrap();
        env.reset_with_map(map, 0).unwrap();
        let mut expert = Expert::default();
        for _ in 0..400 {
            let a = expert.act(&env);
            let s = env.step(a).unwrap();
            assert_eq!(s.cost, 0.0, "cost at step {}", s.info.episode_length);
            assert!(!s.terminated);
        }
        let ego = env.ego();
        assert!(
            ego.state.speed() < 0.1,
            "still moving: {}",
            ego.state.speed()
        );
        let front = ego.state.position.x + ego.params.length / 2.0;
        assert!((90.0..99.6).contains(&front), "front bumper at {front}");
    }

    #[test]
    fn slows_behind_a_slow_leader_it_cannot_pass() {
        // One lane: the parked vehicle cannot be passed, the expert must stop behind it.
        let config = MapConfig {
            lane_num: 1,
            ..MapConfig::default()
        };
        let mut map = Map::straight(300.0, config.clone());
        add(
            &mut map,
            ObjectKind::BrokenDownVehicle,
            0,
            150.0,
            (4.5, 1.9),
        );
        let mut env = Env::straight(
            EnvConfig {
                map: config,
                ..quiet()
            },
            300.0,
        )
        .unwrap();
        env.reset_with_map(map, 0).unwrap();
        let mut expert = Expert::default();
        for _ in 0..300 {
            let a = expert.act(&env);
            assert_eq!(env.step(a).unwrap().cost, 0.0);
        }
        assert!(env.ego().state.speed() < 0.1);
        assert!(env.ego().state.position.x > 130.0, "stopped early");
    }

    #[test]
    fn reaches_the_destination_on_generated_test_maps() {
        let mut env = Env::generated(EnvConfig::default()).unwrap();
        let mut expert = Expert::default();
        for seed in [1000, 1001, 1002] {
            env.reset(seed).unwrap();
            expert.reset();
            let (arrived, _, steps) = drive(&mut env, &mut expert);
            assert!(arrived, "seed {seed}: not arrived after {steps} steps");
        }
    }

    #[test]
    fn policy_is_a_proper_gaussian_inside_the_action_box() {
        let env = Env::straight(quiet(), 100.0).unwrap();
        let mut expert = Expert::default();
        let g = expert.policy(&env);
        for i in 0..2 {
            assert!(g.std[i] > 0.0 && g.std[i] < 0.5);
            assert!((-1.0..=1.0).contains(&g.mean[i]));
        }
        // At rest on a free road it accelerates and does not steer.
        assert!(g.mean[1] > 0.3, "{g:?}");
        assert!(g.mean[0].abs() < 0.05, "{g:?}");
        assert_eq!(expert.act(&env), g.clipped());
    }

    #[test]
    fn throttle_mapping_inverts_the_vehicle_forces() {
        let p = crate::vehicle::VehicleParams::metadrive_default(800.0, 130.0, 80.0);
        for a in [-6.0, -2.0, -0.2, 0.0, 0.5, 2.0] {
            let t = throttle_for_acceleration(&p, a, 10.0);
            let mut s = crate::vehicle::EgoState::at_rest(Vec2::ZERO, 0.0);
            s.vx = 10.0;
            s.step(&p, [0.0, t]);
            let got = (s.vx - 10.0) / crate::vehicle::ENV_DT;
            assert!((got - a).abs() < 0.1, "asked {a}, got {got} (throttle {t})");
        }
    }
}
