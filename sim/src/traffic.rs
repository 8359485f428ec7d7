//! Traffic: IDM vehicles following lanes, MetaDrive's `PGTrafficManager` in trigger mode with
//! `IDMPolicy` (policy/idm_policy.py) behaviour.
//!
//! - Spawning (`_create_vehicles_once`): per block, spawn slots every 10 m on each of its
//!   traffic spawn lanes (lanes with an accident scene are skipped); the block gets
//!   `floor(floor(total spawn lane length / 10) * density)` vehicles on randomly chosen slots.
//!   They stand still (but are obstacles) until the ego enters their block.
//! - Longitudinal: IDM with target 30 km/h, jam distance 10 m (centre to centre, as MetaDrive
//!   measures it), time headway 1.5 s, exponent 10, `ACC_FACTOR` 1 and `DEACC_FACTOR` -5;
//!   the leader is the nearest vehicle, static object or the ego ahead in the lane (or its
//!   chosen successor lane) within 30 m. MetaDrive feeds the IDM value to the vehicle as a
//!   throttle in [-1, 1]; here it is scaled to 2.5 m/s^2 (full throttle of a 1.1 t car with
//!   4 x 800 N) and 6 m/s^2 (full brake, friction-limited).
//! - Lateral: every vehicle tracks its lane centre kinematically; a lane change switches the
//!   lane and lets the lateral offset decay with MetaDrive's `TAU_LATERAL` (0.8 s). Lane changes
//!   follow `IDMPolicy.lane_change_policy`: at most every 50 steps, when stuck behind a leader
//!   that is off the normal speed, move to the neighbour lane whose front vehicle is at least
//!   10 km/h faster (or which is free), if no vehicle is within 15 m behind or 5 m ahead there.
//!   Solid lines are never crossed.
//! - At a lane end a vehicle continues on a random successor road (same lane index, clamped);
//!   with none it leaves the map.
//!
//! Sizes: S/M/L/XL with p = .2/.3/.3/.2, MetaDrive vehicle_type.py `DEFAULT_LENGTH/WIDTH`.

use crate::geom::{OrientedBox, Vec2};
use crate::map::{LaneId, Map, RoadId, StaticObject};
use crate::vehicle::ENV_DT;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

const TARGET_SPEED: f64 = 30.0 / 3.6;
const DISTANCE_WANTED: f64 = 10.0;
const TIME_WANTED: f64 = 1.5;
const DELTA: i32 = 10;
const ACC_FACTOR: f64 = 1.0;
const DEACC_FACTOR: f64 = -5.0;
const MAX_LONG_DIST: f64 = 30.0;
const LANE_CHANGE_FREQ: u32 = 50;
const LANE_CHANGE_SPEED_INCREASE_KMH: f64 = 10.0;
const SAFE_LANE_CHANGE_DISTANCE: f64 = 15.0;
const MAX_SPEED_KMH: f64 = 100.0;
const TAU_LATERAL: f64 = 0.8;
const MAX_ACCEL: f64 = 2.5;
const MAX_DECEL: f64 = 6.0;
/// Spacing of spawn slots (MetaDrive `VEHICLE_GAP`).
const SLOT_GAP: f64 = 10.0;
/// An obstacle belongs to a lane if its centre is within this fraction of the lane width
/// from the centre line (an ego straddling a line blocks both lanes).
const IN_LANE: f64 = 0.75;

/// MetaDrive's traffic vehicle classes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum VehicleSize {
    S,
    M,
    L,
    XL,
}

impl VehicleSize {
    /// (length, width) in metres, MetaDrive vehicle_type.py.
    #[must_use]
    pub fn dimensions(self) -> (f64, f64) {
        match self {
            Self::S => (4.3, 1.7),
            Self::M => (4.6, 1.85),
            Self::L => (4.87, 2.046),
            Self::XL => (5.74, 2.3),
        }
    }

    fn sample(rng: &mut ChaCha8Rng) -> Self {
        let u: f64 = rng.random();
        if u < 0.2 {
            Self::S
        } else if u < 0.5 {
            Self::M
        } else if u < 0.8 {
            Self::L
        } else {
            Self::XL
        }
    }
}

/// One traffic vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrafficVehicle {
    pub size: VehicleSize,
    pub lane: LaneId,
    pub longitudinal: f64,
    /// Offset from the lane centre, left positive (non-zero during a lane change).
    pub lateral: f64,
    /// Speed along the lane (m/s).
    pub speed: f64,
    /// Started moving (its block was entered by the ego).
    pub active: bool,
    /// Block that spawned it.
    pub block: u16,
    pub position: Vec2,
    pub heading: f64,
    next_lane: Option<LaneId>,
    overtake_timer: u32,
    leaving: bool,
}

impl TrafficVehicle {
    #[must_use]
    pub fn footprint(&self) -> OrientedBox {
        let (l, w) = self.size.dimensions();
        OrientedBox::new(self.position, self.heading, l, w)
    }

    /// World-frame velocity.
    #[must_use]
    pub fn velocity(&self) -> Vec2 {
        Vec2::from_angle(self.heading) * self.speed
    }

    /// The lane it will continue on past the end of its current lane (its turn choice at a
    /// junction), if any: privileged drivers predict crossing traffic with it.
    #[must_use]
    pub fn next_lane(&self) -> Option<LaneId> {
        self.next_lane
    }

    /// A vehicle at (`longitudinal`, `lateral`) on `lane` of `map` with `speed` along it, not
    /// yet active, belonging to its road's block (so that it starts when the ego enters that
    /// block, as spawned traffic does): the traffic of a scenario file or a world snapshot. Its
    /// pose is the lane's at that place; its turn choice is drawn when the env starts traffic
    /// with it. `None` when `map` has no such lane.
    #[must_use]
    pub fn placed(
        map: &Map,
        size: VehicleSize,
        lane: LaneId,
        longitudinal: f64,
        lateral: f64,
        speed: f64,
    ) -> Option<Self> {
        let road = map.network.road(lane.road)?;
        road.lanes.get(usize::from(lane.index))?;
        let mut v = Self {
            size,
            lane,
            longitudinal,
            lateral,
            speed,
            active: false,
            block: road.block,
            position: Vec2::ZERO,
            heading: 0.0,
            next_lane: None,
            overtake_timer: 0,
            leaving: false,
        };
        update_pose(map, &mut v, 0.0);
        Some(v)
    }
}

/// The ego as traffic sees it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EgoObstacle {
    pub position: Vec2,
    pub velocity: Vec2,
}

#[derive(Clone, Copy, Debug, Default)]
struct Surround {
    /// (distance, speed along the lane)
    front: Option<(f64, f64)>,
    back: Option<f64>,
}

/// All traffic of an episode.
#[derive(Clone, Debug, Default)]
pub struct Traffic {
    vehicles: Vec<TrafficVehicle>,
    /// Lanes continuing each lane (dense lane index).
    lane_next: Vec<Vec<LaneId>>,
    lane_base: Vec<usize>,
    /// Longitudinal positions of static objects on each lane (dense lane index).
    lane_objects: Vec<Vec<f64>>,
    accel: Vec<f64>,
    slots: Vec<(LaneId, f64)>,
    /// Vehicle indices on each lane (dense lane index), rebuilt each step; inner vectors keep
    /// their capacity so the hot path does not allocate.
    by_lane: Vec<Vec<usize>>,
}

impl Traffic {
    #[must_use]
    pub fn vehicles(&self) -> &[TrafficVehicle] {
        &self.vehicles
    }

    fn dense(&self, lane: LaneId) -> Option<usize> {
        self.lane_base
            .get(lane.road.0 as usize)
            .map(|b| b + usize::from(lane.index))
    }

    /// Rebuilds the traffic of a new episode.
    pub(crate) fn reset(
        &mut self,
        map: &Map,
        density: f64,
        first_block_traffic: bool,
        ego_spawn: Vec2,
        rng: &mut ChaCha8Rng,
    ) {
        self.vehicles.clear();
        self.index(map, &map.objects);
        self.spawn(map, density, first_block_traffic, ego_spawn, rng);
    }

    /// Starts traffic made of the given `vehicles` (a scenario file's, a world snapshot's)
    /// among `objects` instead of spawning it: each keeps its state (an active one drives on
    /// at once, an inactive one waits for its block) and draws its turn choice and lane-change
    /// timer as a spawned one does. From then on they drive with the native model.
    pub(crate) fn start(
        &mut self,
        map: &Map,
        objects: &[StaticObject],
        vehicles: impl IntoIterator<Item = TrafficVehicle>,
        rng: &mut ChaCha8Rng,
    ) {
        self.vehicles.clear();
        self.index(map, objects);
        for mut v in vehicles {
            v.next_lane = self.pick_next(v.lane, rng);
            v.overtake_timer = rng.random_range(0..LANE_CHANGE_FREQ);
            v.leaving = false;
            self.vehicles.push(v);
        }
    }

    /// The per-lane tables of `map`: successors, and where `objects` stand on each lane.
    fn index(&mut self, map: &Map, objects: &[StaticObject]) {
        self.lane_base.clear();
        self.lane_next.clear();
        let mut n = 0;
        for (ri, r) in map.network.roads.iter().enumerate() {
            self.lane_base.push(n);
            n += r.lanes.len();
            for li in 0..r.lanes.len() {
                self.lane_next.push(map.lane_successors(LaneId {
                    road: RoadId(u32::try_from(ri).unwrap_or(u32::MAX)),
                    index: u16::try_from(li).unwrap_or(u16::MAX),
                }));
            }
        }
        self.lane_objects = vec![Vec::new(); n];
        self.by_lane.resize_with(n, Vec::new);
        self.by_lane.truncate(n);
        for obj in objects {
            let c = obj.footprint.center;
            for id in map.network.lanes_near(c) {
                let (Some(lane), Some(d)) = (map.network.lane(id), self.dense(id)) else {
                    continue;
                };
                let (s, l) = lane.local_coordinates(c);
                let reach = obj.footprint.bounding_radius();
                if s >= -reach
                    && s <= lane.length() + reach
                    && l.abs() < lane.width * IN_LANE
                    && let Some(v) = self.lane_objects.get_mut(d)
                {
                    v.push(s);
                }
            }
        }
    }

    /// Spawns the native random traffic (MetaDrive's `_create_vehicles_once`).
    fn spawn(
        &mut self,
        map: &Map,
        density: f64,
        first_block_traffic: bool,
        ego_spawn: Vec2,
        rng: &mut ChaCha8Rng,
    ) {
        for (bi, block) in map.blocks.iter().enumerate() {
            if bi == 0 && !first_block_traffic {
                // MetaDrive spawns traffic on `map.blocks[1:]` only.
                continue;
            }
            self.slots.clear();
            let mut total_len = 0.0;
            for &lane_id in &block.traffic_spawn_lanes {
                let Some(lane) = map.network.lane(lane_id) else {
                    continue;
                };
                total_len += lane.length();
                let blocked = self
                    .dense(lane_id)
                    .and_then(|d| self.lane_objects.get(d))
                    .is_some_and(|v| !v.is_empty());
                if blocked {
                    continue;
                }
                let count = (lane.length() / SLOT_GAP).floor() as usize;
                for k in 0..count {
                    let s = k as f64 * SLOT_GAP + SLOT_GAP / 2.0;
                    if lane.position(s, 0.0).distance(ego_spawn) > 2.0 * SLOT_GAP {
                        self.slots.push((lane_id, s));
                    }
                }
            }
            let wanted = ((total_len / SLOT_GAP).floor() * density).floor() as usize;
            // Partial Fisher-Yates: the first `wanted` slots become a uniform random choice.
            let take = wanted.min(self.slots.len());
            for i in 0..take {
                let j = rng.random_range(i..self.slots.len());
                self.slots.swap(i, j);
            }
            for i in 0..take {
                let (lane, s) = self.slots[i];
                let size = VehicleSize::sample(rng);
                let mut v = TrafficVehicle {
                    size,
                    lane,
                    longitudinal: s,
                    lateral: 0.0,
                    speed: 0.0,
                    active: false,
                    block: u16::try_from(bi).unwrap_or(u16::MAX),
                    position: Vec2::ZERO,
                    heading: 0.0,
                    next_lane: None,
                    overtake_timer: rng.random_range(0..LANE_CHANGE_FREQ),
                    leaving: false,
                };
                v.next_lane = self.pick_next(lane, rng);
                update_pose(map, &mut v, 0.0);
                self.vehicles.push(v);
            }
        }
    }

    /// Starts the vehicles of `block` (MetaDrive trigger mode).
    pub(crate) fn activate_block(&mut self, block: u16) {
        for v in &mut self.vehicles {
            if v.block == block {
                v.active = true;
            }
        }
    }

    /// Stops every vehicle whose footprint touches the ego's `fp`, except one the ego ran into
    /// from behind (the ego's centre behind the vehicle's): MetaDrive's physics pushes such a
    /// lead car along and its IDM keeps driving (measured on MetaDrive 0.4.3: after a rear-end
    /// contact at full throttle the lead kept moving, 8-29 km/h in the contacts logged),
    /// whereas stopping it holds an ego with throttle on behind it: the car restarts from rest
    /// and is stopped again at the next contact. Every other touching
    /// vehicle (the ego's centre level with or ahead of its own: it ran or pulled into the
    /// ego) stops, so it cannot drive through the ego.
    pub(crate) fn stop_touching(&mut self, fp: &OrientedBox) {
        for v in &mut self.vehicles {
            let ego_behind = (fp.center - v.position).dot(Vec2::from_angle(v.heading)) < 0.0;
            if v.footprint().intersects(fp) && !ego_behind {
                v.speed = 0.0;
            }
        }
    }

    /// Test scaffolding: places a standing, not yet activated M car at `longitudinal` on
    /// `lane` (a car waiting for its block, as trigger-mode traffic does).
    #[cfg(test)]
    pub(crate) fn place_standing(&mut self, map: &Map, lane: LaneId, longitudinal: f64) {
        let mut v = TrafficVehicle {
            size: VehicleSize::M,
            lane,
            longitudinal,
            lateral: 0.0,
            speed: 0.0,
            active: false,
            block: 0,
            position: Vec2::ZERO,
            heading: 0.0,
            next_lane: None,
            overtake_timer: 0,
            leaving: false,
        };
        update_pose(map, &mut v, 0.0);
        self.vehicles.push(v);
    }

    /// A random lane continuing `lane` (a turn choice at junctions).
    fn pick_next(&self, lane: LaneId, rng: &mut ChaCha8Rng) -> Option<LaneId> {
        let next = self.dense(lane).and_then(|d| self.lane_next.get(d))?;
        match next.len() {
            0 => None,
            1 => Some(next[0]),
            n => Some(next[rng.random_range(0..n)]),
        }
    }

    /// Nearest obstacles ahead/behind at `s` on `lane` (continuing onto `next`), within 30 m.
    fn surround(
        &self,
        map: &Map,
        (skip, from): (usize, Vec2),
        lane_id: LaneId,
        s: f64,
        next: Option<LaneId>,
        ego: &EgoObstacle,
    ) -> Surround {
        let Some(lane) = map.network.lane(lane_id) else {
            return Surround::default();
        };
        let len = lane.length();
        let near_end = len - s < MAX_LONG_DIST;
        let mut out = Surround::default();
        let mut front = |d: f64, v: f64| {
            if d > 0.0 && d <= MAX_LONG_DIST && out.front.is_none_or(|(fd, _)| d < fd) {
                out.front = Some((d, v));
            }
        };
        let mut back_d: Option<f64> = None;
        let mut back = |d: f64| {
            if (0.0..=MAX_LONG_DIST).contains(&d) && back_d.is_none_or(|b| d < b) {
                back_d = Some(d);
            }
        };
        let bucket = |id: LaneId| {
            self.dense(id)
                .and_then(|d| self.by_lane.get(d))
                .map_or(&[][..], Vec::as_slice)
        };
        for &j in bucket(lane_id) {
            let Some(o) = self
                .vehicles
                .get(j)
                .filter(|o| j != skip && o.lane == lane_id)
            else {
                continue;
            };
            if o.longitudinal > s {
                front(o.longitudinal - s, o.speed);
            } else {
                back(s - o.longitudinal);
            }
        }
        if let Some(nl) = next.filter(|_| near_end) {
            for &j in bucket(nl) {
                if let Some(o) = self.vehicles.get(j).filter(|o| j != skip && o.lane == nl) {
                    front(len - s + o.longitudinal, o.speed);
                }
            }
        }
        let objects = |id: LaneId| self.dense(id).and_then(|d| self.lane_objects.get(d));
        if let Some(objs) = objects(lane_id) {
            for &os in objs {
                front(os - s, 0.0);
            }
        }
        if let Some(objs) = next.filter(|_| near_end).and_then(objects) {
            for &os in objs {
                front(len - s + os, 0.0);
            }
        }
        // The ego, if inside this lane (or the successor) near us.
        if (ego.position - from).norm_squared() < (2.0 * MAX_LONG_DIST).powi(2) {
            let (es, el) = lane.local_coordinates(ego.position);
            let along = ego.velocity.dot(Vec2::from_angle(lane.heading_at(es)));
            if el.abs() < lane.width * IN_LANE && es > -lane.width && es < len + lane.width {
                if es > s {
                    front(es - s, along);
                } else {
                    back(s - es);
                }
            } else if let Some(nl) = next.filter(|_| near_end).and_then(|n| map.network.lane(n)) {
                let (es, el) = nl.local_coordinates(ego.position);
                if el.abs() < nl.width * IN_LANE && es >= 0.0 {
                    let along = ego.velocity.dot(Vec2::from_angle(nl.heading_at(es)));
                    front(len - s + es, along);
                }
            }
        }
        out.back = back_d;
        out
    }

    /// One env step of all active traffic: decisions from the current state (as MetaDrive's
    /// policies act before physics), then motion.
    pub(crate) fn step(&mut self, map: &Map, ego: &EgoObstacle, rng: &mut ChaCha8Rng) {
        for b in &mut self.by_lane {
            b.clear();
        }
        for (i, v) in self.vehicles.iter().enumerate() {
            if let Some(b) = self.dense(v.lane).and_then(|d| self.by_lane.get_mut(d)) {
                b.push(i);
            }
        }
        self.accel.clear();
        for i in 0..self.vehicles.len() {
            let v = self.vehicles[i];
            if !v.active {
                self.accel.push(0.0);
                continue;
            }
            let sur = self.surround(
                map,
                (i, v.position),
                v.lane,
                v.longitudinal,
                v.next_lane,
                ego,
            );
            let mut acc = idm(v.speed, sur.front);
            if let Some((lane, s)) = self.lane_change(map, i, &v, &sur, ego) {
                let (Some(new_lane), Some(old_lane)) =
                    (map.network.lane(lane), map.network.lane(v.lane))
                else {
                    self.accel.push(acc);
                    continue;
                };
                let world = old_lane.position(v.longitudinal, v.lateral);
                let (_, lat) = new_lane.local_coordinates(world);
                let next = self.pick_next(lane, rng);
                let sur2 = self.surround(map, (i, v.position), lane, s, next, ego);
                acc = idm(v.speed, sur2.front);
                let vm = &mut self.vehicles[i];
                vm.lane = lane;
                vm.longitudinal = s;
                vm.lateral = lat;
                vm.next_lane = next;
                vm.overtake_timer = rng.random_range(0..LANE_CHANGE_FREQ / 2);
            } else {
                self.vehicles[i].overtake_timer += 1;
            }
            self.accel.push(acc);
        }
        for i in 0..self.vehicles.len() {
            if !self.vehicles[i].active {
                continue;
            }
            let a = self.accel.get(i).copied().unwrap_or(0.0);
            let mut v = self.vehicles[i];
            v.speed = (v.speed + a * ENV_DT).max(0.0);
            v.longitudinal += v.speed * ENV_DT;
            let old_lat = v.lateral;
            v.lateral *= (-ENV_DT / TAU_LATERAL).exp();
            // Move onto successor lanes past the end.
            loop {
                let Some(len) = map.network.lane(v.lane).map(crate::map::Lane::length) else {
                    v.leaving = true;
                    break;
                };
                if v.longitudinal <= len {
                    break;
                }
                match v.next_lane {
                    Some(n) => {
                        v.longitudinal -= len;
                        v.lane = n;
                        v.next_lane = self.pick_next(n, rng);
                    }
                    None => {
                        v.leaving = true;
                        break;
                    }
                }
            }
            if !v.leaving {
                let lat_rate = (v.lateral - old_lat) / ENV_DT;
                update_pose(map, &mut v, lat_rate);
            }
            self.vehicles[i] = v;
        }
        self.vehicles.retain(|v| !v.leaving);
    }

    /// MetaDrive's overtaking rule; returns the new lane and longitudinal position.
    fn lane_change(
        &self,
        map: &Map,
        i: usize,
        v: &TrafficVehicle,
        sur: &Surround,
        ego: &EgoObstacle,
    ) -> Option<(LaneId, f64)> {
        let (_, front_speed) = sur.front?;
        let kmh = 3.6;
        if (v.speed * kmh - 30.0).abs() <= 3.0
            || (front_speed * kmh - 30.0).abs() <= 3.0
            || v.overtake_timer <= LANE_CHANGE_FREQ
        {
            return None;
        }
        let road = map.network.road(v.lane.road)?;
        let lane = road.lanes.get(usize::from(v.lane.index))?;
        let pos = lane.position(v.longitudinal, v.lateral);
        // Left first (MetaDrive gives left overtakes priority), then right.
        let candidates = [
            (v.lane.index.checked_sub(1), lane.line_left.is_solid()),
            (Some(v.lane.index + 1), lane.line_right.is_solid()),
        ];
        for (idx, solid) in candidates {
            let Some(idx) = idx.filter(|&k| usize::from(k) < road.lanes.len() && !solid) else {
                continue;
            };
            let id = LaneId {
                road: v.lane.road,
                index: idx,
            };
            let new_lane = road.lanes.get(usize::from(idx))?;
            let (s, _) = new_lane.local_coordinates(pos);
            let next = v.next_lane.map(|n| LaneId {
                road: n.road,
                index: idx.min(map.network.road(n.road).map_or(0, |r| {
                    u16::try_from(r.lanes.len().saturating_sub(1)).unwrap_or(0)
                })),
            });
            let other = self.surround(map, (i, v.position), id, s, next, ego);
            let safe = other.back.is_none_or(|b| b > SAFE_LANE_CHANGE_DISTANCE)
                && other.front.is_none_or(|(d, _)| d > 5.0);
            if !safe {
                continue;
            }
            let speed = other.front.map_or(MAX_SPEED_KMH, |(_, sp)| sp * kmh);
            if speed - front_speed * kmh > LANE_CHANGE_SPEED_INCREASE_KMH {
                return Some((id, s));
            }
        }
        None
    }
}

/// MetaDrive's IDM value (a throttle in [-1, 1]) turned into an acceleration.
fn idm(speed: f64, front: Option<(f64, f64)>) -> f64 {
    let mut a = ACC_FACTOR * (1.0 - (speed.max(0.0) / TARGET_SPEED).powi(DELTA));
    if let Some((d, front_speed)) = front {
        let ab = -ACC_FACTOR * DEACC_FACTOR;
        let gap = DISTANCE_WANTED
            + speed * TIME_WANTED
            + speed * (speed - front_speed) / (2.0 * ab.sqrt());
        a -= ACC_FACTOR * (gap / d.max(1e-2)).powi(2);
    }
    let a = a.clamp(-1.0, 1.0);
    if a >= 0.0 {
        a * MAX_ACCEL
    } else {
        a * MAX_DECEL
    }
}

fn update_pose(map: &Map, v: &mut TrafficVehicle, lat_rate: f64) {
    if let Some(lane) = map.network.lane(v.lane) {
        v.position = lane.position(v.longitudinal, v.lateral);
        let yaw = if v.speed > 0.1 {
            lat_rate.atan2(v.speed)
        } else {
            0.0
        };
        v.heading = lane.heading_at(v.longitudinal) + yaw;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{MapConfig, ObjectKind, StaticObject};
    use rand::SeedableRng;

    fn ego_far() -> EgoObstacle {
        EgoObstacle {
            position: Vec2::new(-1000.0, -1000.0),
            velocity: Vec2::ZERO,
        }
    }

    fn setup(map: &Map, density: f64, seed: u64) -> Traffic {
        let mut t = Traffic::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        t.reset(map, density, true, Vec2::new(-500.0, 0.0), &mut rng);
        t
    }

    #[test]
    fn spawn_count_follows_metadrive_formula_and_vehicles_wait_for_trigger() {
        let map = Map::straight(400.0, MapConfig::default());
        let t = setup(&map, 0.1, 3);
        // 6 lanes x 400 m -> 240 slots -> 24 vehicles.
        assert_eq!(t.vehicles().len(), 24);
        let mut t = t;
        let before: Vec<f64> = t.vehicles().iter().map(|v| v.longitudinal).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        t.step(&map, &ego_far(), &mut rng);
        let after: Vec<f64> = t.vehicles().iter().map(|v| v.longitudinal).collect();
        assert_eq!(before, after, "inactive traffic stands still");
        t.activate_block(0);
        for _ in 0..50 {
            t.step(&map, &ego_far(), &mut rng);
        }
        assert!(t.vehicles().iter().any(|v| v.speed > 5.0));
    }

    #[test]
    fn idm_reaches_target_speed_and_stops_behind_an_obstacle() {
        // One lane each way: no lane to escape to.
        let config = MapConfig {
            lane_num: 1,
            ..MapConfig::default()
        };
        let mut map = Map::straight(400.0, config);
        let lane = map.spawn_lane;
        let pos = map.network.lane(lane).unwrap().position(150.0, 0.0);
        map.objects.push(StaticObject {
            kind: ObjectKind::Barrier,
            footprint: OrientedBox::new(pos, 0.0, 0.5, 2.0),
        });
        let mut t = Traffic::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        t.reset(&map, 0.0, true, Vec2::ZERO, &mut rng);
        t.place_standing(&map, lane, 10.0);
        t.vehicles[0].active = true;
        let mut max_speed: f64 = 0.0;
        for _ in 0..600 {
            t.step(&map, &ego_far(), &mut rng);
            max_speed = max_speed.max(t.vehicles()[0].speed);
        }
        let v = t.vehicles()[0];
        assert!(
            (max_speed * 3.6 - 30.0).abs() < 2.0,
            "max {}",
            max_speed * 3.6
        );
        assert!(v.speed < 0.2, "stopped: {}", v.speed);
        // Stopped short of the barrier, near the 10 m (centre to centre) jam distance.
        let gap = 150.0 - v.longitudinal;
        assert!((5.0..=12.0).contains(&gap), "gap {gap}");
    }

    #[test]
    fn vehicles_leave_at_the_map_end() {
        let map = Map::straight(100.0, MapConfig::default());
        let mut t = setup(&map, 0.2, 5);
        assert!(!t.vehicles().is_empty());
        t.activate_block(0);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..600 {
            t.step(&map, &ego_far(), &mut rng);
        }
        assert!(t.vehicles().is_empty());
    }
}
