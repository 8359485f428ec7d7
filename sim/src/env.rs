//! The environment: MetaDrive's `SafeMetaDriveEnv` on this crate's maps, ego dynamics, traffic
//! and lidar (envs/metadrive_env.py, envs/safe_metadrive_env.py).
//!
//! One [`Env::step`]: traffic decides from the state at the start of the step and moves, the ego
//! integrates 5 physics steps under the clipped action, then contacts, localisation, reward,
//! cost and termination are evaluated and the lidar scans. Contacts are checked at the end of
//! the env step: the ego moves at most 2.2 m per step and is 4.5 m long, so it cannot pass
//! through an obstacle unseen. What a contact does follows MetaDrive 0.4.3's physics as measured
//! (`bridges/metadrive/contacts.py`: `SafeMetaDriveEnv` seeds 100-159, the ego driven straight
//! at each obstacle in its lane, hits at 3-31 km/h):
//! - cones, warning triangles and barriers do not stop the ego: 20 of the 22 it hit it drove
//!   through and on (two barriers at the road edge: it left the road while in contact); none
//!   moved, and each step of overlap is a `crash_object` and a cost (a single barrier or
//!   triangle 4-7 steps at 30 km/h, 11-21 at 6; a row of cones 14-21 and 38-43);
//! - a broken-down vehicle is pushed: hit at 3-6 km/h and pushed on for 1.5 s it rolled
//!   3.9-5.7 m in all and stopped 43-62 steps after the hit; hit at 11-26 km/h it took on
//!   roughly 0.5-1.2 times the ego's speed. Here both share their momentum equally and the
//!   car rolls to a stop at 0.5 m/s^2 (MetaDrive's small cars; its larger ones 0.3);
//! - a traffic vehicle blocks the ego like a rigid body: the ego stays at its pose before the
//!   step with zero velocity, and the traffic vehicles it touches stop, except one it ran into
//!   from behind, which drives on as MetaDrive's pushed lead car does.

use crate::error::SimError;
use crate::geom::{OrientedBox, Vec2};
use crate::lidar::Lidar;
use crate::map::{LaneHit, Map, MapConfig, ObjectKind, StaticObject};
use crate::navigation::{Localisation, Route, localise};
use crate::observation::{self, OBS_DIM, ObsInput, Observation};
use crate::traffic::{EgoObstacle, Traffic, TrafficVehicle};
use crate::vehicle::{ENV_DT, EgoState, VehicleParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::sync::Arc;

/// Builds the map of a scenario seed.
pub type MapBuilder = Box<dyn Fn(u64, &MapConfig) -> Result<Map, SimError> + Send + Sync>;

/// Cached maps beyond this count are dropped (memory bound for long runs over many seeds).
const MAP_CACHE_LIMIT: usize = 256;
/// Distance to the destination lane end that counts as arrived (MetaDrive: 5 m).
const ARRIVE_DISTANCE: f64 = 5.0;
/// Deceleration of a pushed broken-down vehicle rolling on (m/s^2): MetaDrive 0.4.3's small
/// cars lost 1.8 km/h every second once the ego braked (seeds 104, 115, 128), its M and L
/// cars about 1.1-1.2 (seeds 114, 120).
const PUSHED_ROLL_DECELERATION: f64 = 0.5;

/// Environment configuration; defaults are `SafeMetaDriveEnv`'s. Unknown keys are refused, so
/// a misspelt `[env]` key in a session file is an error instead of a silent default.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Map: 3 blocks, 3 lanes of 3.5 m, accident_prob 0.8.
    pub map: MapConfig,
    pub traffic_density: f64,
    /// Steps after which `truncated` is set; `None` = never (MetaDrive's default, not advised).
    pub horizon: Option<u32>,
    /// Ego max speed (no drive force above); also normalises speed in obs and reward.
    pub max_speed_kmh: f64,
    /// Also spawn traffic on the first block (MetaDrive spawns on `blocks[1:]` only; test maps
    /// with a single block need this).
    pub first_block_traffic: bool,
    pub driving_reward: f64,
    pub speed_reward: f64,
    pub success_reward: f64,
    pub out_of_road_penalty: f64,
    pub crash_vehicle_penalty: f64,
    pub crash_object_penalty: f64,
    pub crash_vehicle_done: bool,
    pub crash_object_done: bool,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            map: MapConfig::default(),
            traffic_density: 0.05,
            horizon: Some(1000),
            max_speed_kmh: 80.0,
            first_block_traffic: false,
            driving_reward: 1.0,
            speed_reward: 0.1,
            success_reward: 10.0,
            out_of_road_penalty: 5.0,
            crash_vehicle_penalty: 5.0,
            crash_object_penalty: 5.0,
            crash_vehicle_done: false,
            crash_object_done: false,
        }
    }
}

/// Per-step information (MetaDrive's `info` dict, the keys this project uses).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepInfo {
    pub cost: f64,
    pub crash_vehicle: bool,
    pub crash_object: bool,
    pub out_of_road: bool,
    pub arrive_dest: bool,
    /// Horizon reached.
    pub max_step: bool,
    /// Route distance travelled / route length.
    pub route_completion: f64,
    pub speed_kmh: f64,
    pub speed_ms: f64,
    /// The dense reward of this step, before terminal rewards replace it.
    pub step_reward: f64,
    /// Clipped action applied.
    pub steering: f64,
    pub throttle_brake: f64,
    pub episode_length: u32,
    pub episode_reward: f64,
    pub total_cost: f64,
    pub env_seed: u64,
}

/// The result of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub obs: Observation,
    pub reward: f64,
    pub cost: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub info: StepInfo,
}

/// The ego as a privileged driver sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EgoView {
    pub state: EgoState,
    pub params: VehicleParams,
    pub footprint: OrientedBox,
    /// Lane under the ego centre (route lanes preferred), if any.
    pub lane: Option<LaneHit>,
    /// Index into `map.route` of the road the ego is on.
    pub route_index: usize,
    /// Route distance travelled (m) and the route's length.
    pub route_progress: f64,
    pub route_length: f64,
}

/// What a constant action would do (see [`Env::predict_ego`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction {
    /// First predicted step (1-based) that is out of road.
    pub out_of_road_at: Option<usize>,
    /// First predicted step (1-based) with a contact, and whether it is with a vehicle.
    pub collision_at: Option<usize>,
    pub collision_with_vehicle: bool,
    /// Whether that contact is with something standing still: a map object (cone, triangle,
    /// barrier, broken-down car), not traffic.
    pub collision_with_static: bool,
    /// Steps simulated (stops at the first event).
    pub steps: usize,
    pub final_state: EgoState,
}

impl Prediction {
    /// Neither out of road nor a contact within the horizon.
    #[must_use]
    pub fn is_safe(&self) -> bool {
        self.out_of_road_at.is_none() && self.collision_at.is_none()
    }

    /// The first event is a contact with a map object (not a traffic vehicle).
    #[must_use]
    pub fn hits_static_obstacle(&self) -> bool {
        self.collision_at.is_some() && self.collision_with_static
    }
}

/// A snapshot for a top-down renderer.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Ego (true) and traffic (false) footprints.
    pub vehicles: Vec<(OrientedBox, bool)>,
    /// Static object footprints.
    pub objects: Vec<(OrientedBox, ObjectKind)>,
    /// Lidar rays of the last scan: (start, end at hit or full range).
    pub rays: Vec<(Vec2, Vec2)>,
}

/// The simulator environment.
pub struct Env {
    config: EnvConfig,
    builder: MapBuilder,
    cache: HashMap<u64, Arc<Map>>,
    map: Arc<Map>,
    /// This episode's copy of the map's objects: a pushed broken-down vehicle moves.
    objects: Vec<StaticObject>,
    /// Velocity of each of `objects` (non-zero only for a pushed broken-down vehicle).
    object_velocity: Vec<Vec2>,
    route: Route,
    seed: u64,
    rng: ChaCha8Rng,
    params: VehicleParams,
    ego: EgoState,
    loc: Localisation,
    progress: f64,
    activated: Vec<bool>,
    traffic: Traffic,
    lidar: Lidar,
    boxes: Vec<OrientedBox>,
    last_action: [f64; 2],
    heading_change: f64,
    obs: Observation,
    info: StepInfo,
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("config", &self.config)
            .field("seed", &self.seed)
            .field("ego", &self.ego)
            .field("traffic", &self.traffic.vehicles().len())
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

impl Env {
    /// An environment whose maps come from `builder`; it starts reset at seed 0.
    ///
    /// # Errors
    /// When the map for seed 0 cannot be built or is unusable.
    pub fn new(config: EnvConfig, builder: MapBuilder) -> Result<Self, SimError> {
        let map = Arc::new(builder(0, &config.map)?);
        let route = Route::new(&map)?;
        let mut env = Self {
            config,
            builder,
            cache: HashMap::new(),
            map,
            objects: Vec::new(),
            object_velocity: Vec::new(),
            route,
            seed: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            params: VehicleParams::metadrive_default(800.0, 130.0, 80.0),
            ego: EgoState::at_rest(Vec2::ZERO, 0.0),
            loc: Localisation {
                lane: None,
                route_index: 0,
            },
            progress: 0.0,
            activated: Vec::new(),
            traffic: Traffic::default(),
            lidar: Lidar::default(),
            boxes: Vec::new(),
            last_action: [0.0; 2],
            heading_change: 0.0,
            obs: [0.0; OBS_DIM],
            info: StepInfo::default(),
        };
        let map = Arc::clone(&env.map);
        env.cache.insert(0, Arc::clone(&map));
        env.start_episode(map, 0)?;
        Ok(env)
    }

    /// MetaDrive's procedural maps (`Map::generate`), one per scenario seed.
    ///
    /// # Errors
    /// As [`Env::new`].
    pub fn generated(config: EnvConfig) -> Result<Self, SimError> {
        Self::new(
            config,
            Box::new(|seed, cfg| Map::generate(seed, cfg).map_err(SimError::from)),
        )
    }

    /// An environment on a straight test road of `length` metres (`Map::straight`).
    ///
    /// # Errors
    /// As [`Env::new`].
    pub fn straight(config: EnvConfig, length: f64) -> Result<Self, SimError> {
        Self::new(
            config,
            Box::new(move |_, cfg| Ok(Map::straight(length, cfg.clone()))),
        )
    }

    /// Starts the episode of scenario `seed`: its map (built once per seed, then cached),
    /// vehicle parameters and traffic all follow from the seed.
    ///
    /// # Errors
    /// When the map cannot be built or has no usable route/spawn lane.
    pub fn reset(&mut self, seed: u64) -> Result<(Observation, StepInfo), SimError> {
        let map = match self.cache.get(&seed) {
            Some(m) => Arc::clone(m),
            None => {
                let m = Arc::new((self.builder)(seed, &self.config.map)?);
                if self.cache.len() >= MAP_CACHE_LIMIT {
                    self.cache.clear();
                }
                self.cache.insert(seed, Arc::clone(&m));
                m
            }
        };
        self.start_episode(map, seed)?;
        Ok((self.obs, self.info))
    }

    /// Starts an episode on a given map (tests, hand-made scenes); `seed` drives the rest.
    ///
    /// # Errors
    /// When the map has no usable route or spawn lane.
    pub fn reset_with_map(
        &mut self,
        map: Map,
        seed: u64,
    ) -> Result<(Observation, StepInfo), SimError> {
        self.start_episode(Arc::new(map), seed)?;
        Ok((self.obs, self.info))
    }

    fn start_episode(&mut self, map: Arc<Map>, seed: u64) -> Result<(), SimError> {
        let route = Route::new(&map)?;
        let spawn = map
            .network
            .lane(map.spawn_lane)
            .ok_or(SimError::BadSpawnLane {
                lane: map.spawn_lane,
            })?;
        let s0 = map.spawn_longitudinal;
        let ego = EgoState::at_rest(spawn.position(s0, 0.0), spawn.heading_at(s0));
        // Stream 1: the map generator may use stream 0 of the same seed.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1);
        let engine = rng.random_range(750.0..=850.0);
        let brake = rng.random_range(80.0..=180.0);
        self.params = VehicleParams::metadrive_default(engine, brake, self.config.max_speed_kmh);
        self.traffic.reset(
            &map,
            self.config.traffic_density,
            self.config.first_block_traffic,
            ego.position,
            &mut rng,
        );
        self.activated = vec![false; map.blocks.len().max(1)];
        self.rng = rng;
        self.route = route;
        self.objects.clone_from(&map.objects);
        self.object_velocity = vec![Vec2::ZERO; map.objects.len()];
        self.map = map;
        self.seed = seed;
        self.ego = ego;
        self.loc = localise(&self.map, &self.route, 0, ego.position);
        self.activate_current_block();
        self.progress = self
            .route
            .progress(&self.map, self.loc.route_index, ego.position);
        self.last_action = [0.0; 2];
        self.heading_change = 0.0;
        self.info = StepInfo {
            route_completion: self.route_completion(),
            env_seed: seed,
            ..StepInfo::default()
        };
        self.scan_and_observe();
        Ok(())
    }

    fn route_completion(&self) -> f64 {
        if self.route.total > 0.0 {
            self.progress / self.route.total
        } else {
            0.0
        }
    }

    fn activate_current_block(&mut self) {
        let Some(hit) = self.loc.lane else {
            return;
        };
        let Some(road) = self.map.network.road(hit.lane.road) else {
            return;
        };
        let b = usize::from(road.block);
        if let Some(flag) = self.activated.get_mut(b)
            && !*flag
        {
            *flag = true;
            self.traffic.activate_block(road.block);
        }
    }

    /// Advances one env step (0.1 s) with `[steering, throttle_brake]`, clipped to [-1, 1].
    ///
    /// # Errors
    /// [`SimError::NonFiniteAction`] for a NaN or infinite component (the state is untouched);
    /// [`SimError::NonFiniteState`] if the dynamics ever produced a non-finite state.
    pub fn step(&mut self, action: [f32; 2]) -> Result<Step, SimError> {
        for (index, &value) in action.iter().enumerate() {
            if !value.is_finite() {
                return Err(SimError::NonFiniteAction { index, value });
            }
        }
        let a = [
            f64::from(action[0]).clamp(-1.0, 1.0),
            f64::from(action[1]).clamp(-1.0, 1.0),
        ];
        let step_no = self.info.episode_length + 1;
        let prev = self.ego;
        let ego_obstacle = EgoObstacle {
            position: prev.position,
            velocity: prev.velocity(),
        };
        self.traffic.step(&self.map, &ego_obstacle, &mut self.rng);
        self.roll_pushed_objects();

        let mut next = prev;
        next.step(&self.params, a);
        if !next.is_finite() {
            return Err(SimError::NonFiniteState { step: step_no });
        }
        let fp = next.footprint(&self.params);
        let touched = contacts(&fp, &self.objects, &self.traffic);
        // A traffic car already overlapping the ego (it moved into it) would freeze it forever
        // if every contact reverted the step: a move that separates from every car it touches
        // is allowed (still a crash, still a cost), anything else is blocked.
        let blocked =
            touched.traffic && !separates(&prev.footprint(&self.params), &fp, &self.traffic);
        if blocked {
            let steering = next.steering;
            next = prev;
            next.vx = 0.0;
            next.vy = 0.0;
            next.yaw_rate = 0.0;
            next.steering = steering;
            self.traffic.stop_touching(&fp);
        } else if touched.broken_down {
            self.push_broken_down(&prev, &mut next, &fp);
        }
        let (crash_vehicle, crash_object) =
            (touched.traffic || touched.broken_down, touched.object);
        self.ego = next;
        self.heading_change = next.heading - prev.heading;

        self.loc = localise(&self.map, &self.route, self.loc.route_index, next.position);
        self.activate_current_block();
        self.progress = self
            .route
            .progress(&self.map, self.loc.route_index, next.position);

        // Dense reward on the lane MetaDrive uses: the ego's lane if it is a reference lane of
        // the current route road, else that road's lane 0; both positions on the same lane.
        let current_road = self.route.roads.get(self.loc.route_index).copied();
        let reward_lane = self
            .loc
            .lane
            .filter(|h| Some(h.lane.road) == current_road)
            .and_then(|h| self.map.network.lane(h.lane))
            .or_else(|| self.route.ref_lane(&self.map, self.loc.route_index));
        let (long_last, long_now) = reward_lane.map_or((0.0, 0.0), |l| {
            (
                l.local_coordinates(prev.position).0,
                l.local_coordinates(next.position).0,
            )
        });
        let speed_kmh = next.speed_kmh();
        let cfg = &self.config;
        let dense = cfg.driving_reward * (long_now - long_last)
            + cfg.speed_reward * (speed_kmh / cfg.max_speed_kmh);

        let out_of_road = is_out_of_road(&self.map, &next.footprint(&self.params), self.loc.lane);
        let arrive_dest = self.arrived(next.position);
        let reward = if arrive_dest {
            cfg.success_reward
        } else if out_of_road {
            -cfg.out_of_road_penalty
        } else if crash_vehicle {
            -cfg.crash_vehicle_penalty
        } else if crash_object {
            -cfg.crash_object_penalty
        } else {
            dense
        };
        let cost = if out_of_road || crash_vehicle || crash_object {
            1.0
        } else {
            0.0
        };
        let terminated = arrive_dest
            || out_of_road
            || (crash_vehicle && cfg.crash_vehicle_done)
            || (crash_object && cfg.crash_object_done);
        let max_step = cfg.horizon.is_some_and(|h| step_no >= h);

        self.last_action = a;
        self.info = StepInfo {
            cost,
            crash_vehicle,
            crash_object,
            out_of_road,
            arrive_dest,
            max_step,
            route_completion: self.route_completion(),
            speed_kmh,
            speed_ms: next.speed(),
            step_reward: dense,
            steering: a[0],
            throttle_brake: a[1],
            episode_length: step_no,
            episode_reward: self.info.episode_reward + reward,
            total_cost: self.info.total_cost + cost,
            env_seed: self.seed,
        };
        self.scan_and_observe();
        Ok(Step {
            obs: self.obs,
            reward,
            cost,
            terminated,
            truncated: max_step,
            info: self.info,
        })
    }

    /// A pushed broken-down vehicle rolls on and slows to a stop.
    fn roll_pushed_objects(&mut self) {
        for (o, v) in self.objects.iter_mut().zip(&mut self.object_velocity) {
            let speed = v.norm();
            if speed > 0.0 {
                o.footprint.center += *v * ENV_DT;
                let slower = (speed - PUSHED_ROLL_DECELERATION * ENV_DT).max(0.0);
                *v = *v * (slower / speed);
            }
        }
    }

    /// The ego's move from `prev` to `next` (footprint `fp`) runs into broken-down vehicles:
    /// each one it closes on is moved by the ego's displacement (so the overlap gets no
    /// deeper) and both share their momentum equally (equal masses: the ego's speed halves
    /// in a hit; MetaDrive's pushed cars took 0.5-1.2 times the ego's speed); pushed on under
    /// throttle, the ego keeps it moving.
    fn push_broken_down(&mut self, prev: &EgoState, next: &mut EgoState, fp: &OrientedBox) {
        let moved = next.position - prev.position;
        let ego_velocity = next.velocity();
        let mut shared = None;
        for (o, v) in self.objects.iter_mut().zip(&mut self.object_velocity) {
            let closing = moved.dot(o.footprint.center - prev.position) > 0.0;
            if o.kind == ObjectKind::BrokenDownVehicle && closing && o.footprint.intersects(fp) {
                o.footprint.center += moved;
                let common = (ego_velocity + *v) * 0.5;
                *v = common;
                shared = Some(common);
            }
        }
        if let Some(common) = shared {
            let speed = ego_velocity.norm();
            if speed > 0.0 {
                let scale = common.norm() / speed;
                next.vx *= scale;
                next.vy *= scale;
            }
        }
    }

    /// MetaDrive's `_is_arrive_destination`: on the last route road, within 5 m of its end and
    /// laterally inside the road.
    fn arrived(&self, p: Vec2) -> bool {
        let last = self.route.last_index();
        if self.loc.route_index != last {
            return false;
        }
        let Some(lane) = self.route.ref_lane(&self.map, last) else {
            return false;
        };
        let (n, w) = self.route.road_shape(&self.map, last);
        let (s, l) = lane.local_coordinates(p);
        (s - lane.length()).abs() < ARRIVE_DISTANCE && l <= w / 2.0 && l >= -(n as f64 - 0.5) * w
    }

    fn scan_and_observe(&mut self) {
        self.boxes.clear();
        self.boxes.extend(
            self.traffic
                .vehicles()
                .iter()
                .map(TrafficVehicle::footprint),
        );
        self.boxes.extend(self.objects.iter().map(|o| o.footprint));
        self.lidar
            .scan(self.ego.position, self.ego.heading, self.boxes.iter());
        let input = ObsInput {
            map: &self.map,
            route: &self.route,
            route_index: self.loc.route_index,
            lane_lateral: self.loc.lane.map(|h| h.lateral),
            ego: &self.ego,
            last_action: self.last_action,
            heading_change: self.heading_change,
            max_speed_kmh: self.config.max_speed_kmh,
            lidar: &self.lidar.fractions,
        };
        observation::build(&input, &mut self.obs);
    }

    // ---- read access for privileged drivers, renderers and takeover rules ----

    #[must_use]
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    #[must_use]
    pub fn map(&self) -> &Map {
        &self.map
    }

    /// The scenario seed of the current episode.
    #[must_use]
    pub fn seed(&self) -> u64 {
        self.seed
    }

    #[must_use]
    pub fn ego(&self) -> EgoView {
        EgoView {
            state: self.ego,
            params: self.params,
            footprint: self.ego.footprint(&self.params),
            lane: self.loc.lane,
            route_index: self.loc.route_index,
            route_progress: self.progress,
            route_length: self.route.total,
        }
    }

    #[must_use]
    pub fn traffic(&self) -> &[TrafficVehicle] {
        self.traffic.vehicles()
    }

    /// The objects as they stand now (a pushed broken-down vehicle has moved from its place
    /// on the map).
    #[must_use]
    pub fn objects(&self) -> &[StaticObject] {
        &self.objects
    }

    /// The observation after the last reset/step.
    #[must_use]
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// The info of the last reset/step.
    #[must_use]
    pub fn info(&self) -> &StepInfo {
        &self.info
    }

    /// Last lidar hit fractions.
    #[must_use]
    pub fn lidar(&self) -> &Lidar {
        &self.lidar
    }

    /// Rolls a copy of the ego forward `steps` env steps under a constant `action` against the
    /// static objects and constant-velocity traffic; stops at the first event. No effect on the
    /// environment or its rng. A non-finite action component is treated as 0.
    #[must_use]
    pub fn predict_ego(&self, action: [f32; 2], steps: usize) -> Prediction {
        let clean = |v: f32| {
            if v.is_finite() {
                f64::from(v).clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        let a = [clean(action[0]), clean(action[1])];
        let mut s = self.ego;
        let mut route_index = self.loc.route_index;
        let mut out = Prediction {
            out_of_road_at: None,
            collision_at: None,
            collision_with_vehicle: false,
            collision_with_static: false,
            steps: 0,
            final_state: s,
        };
        // Broad phase once per call: only boxes the ego can reach within the horizon are tested
        // at every predicted step. The ego cannot go much faster than its top speed (no drive
        // force above it), so its travel is bounded by that plus a margin.
        let horizon_s = steps as f64 * ENV_DT;
        let ego_radius = s.footprint(&self.params).bounding_radius();
        let ego_reach =
            (s.speed().max(self.params.max_speed_kmh / 3.6) + 5.0) * horizon_s + ego_radius + 1.0;
        let start = s.position;
        let mut statics: Vec<(OrientedBox, f64, bool)> = Vec::new();
        for o in &self.objects {
            let r = o.footprint.bounding_radius();
            let reach = ego_reach + r;
            if (o.footprint.center - start).norm_squared() <= reach * reach {
                statics.push((o.footprint, r, o.kind == ObjectKind::BrokenDownVehicle));
            }
        }
        let mut movers: Vec<(OrientedBox, f64, Vec2)> = Vec::new();
        for v in self.traffic.vehicles() {
            let b = v.footprint();
            let r = b.bounding_radius();
            let vel = v.velocity();
            let reach = ego_reach + r + vel.norm() * horizon_s;
            if (b.center - start).norm_squared() <= reach * reach {
                movers.push((b, r, vel));
            }
        }
        for k in 1..=steps {
            s.step(&self.params, a);
            out.steps = k;
            let fp = s.footprint(&self.params);
            let t = k as f64 * ENV_DT;
            let mut hit_vehicle = false;
            let mut hit_object = false;
            let mut hit_static = false;
            for (b, r, is_vehicle) in &statics {
                let reach = ego_radius + r;
                if (b.center - fp.center).norm_squared() <= reach * reach && b.overlaps_exact(&fp) {
                    hit_static = true;
                    if *is_vehicle {
                        hit_vehicle = true;
                    } else {
                        hit_object = true;
                    }
                }
            }
            for (b, r, vel) in &movers {
                let mut b = *b;
                b.center += *vel * t;
                let reach = ego_radius + r;
                if (b.center - fp.center).norm_squared() <= reach * reach && b.overlaps_exact(&fp) {
                    hit_vehicle = true;
                }
            }
            let loc = localise(&self.map, &self.route, route_index, s.position);
            route_index = loc.route_index;
            if hit_vehicle || hit_object {
                out.collision_at = Some(k);
                out.collision_with_vehicle = hit_vehicle;
                out.collision_with_static = hit_static;
            }
            if is_out_of_road(&self.map, &fp, loc.lane) {
                out.out_of_road_at = Some(k);
            }
            if !out.is_safe() {
                break;
            }
        }
        out.final_state = s;
        out
    }

    /// Footprints and lidar rays for a top-down view (allocates; not for the hot path).
    #[must_use]
    pub fn scene(&self) -> Scene {
        let mut vehicles = Vec::with_capacity(self.traffic.vehicles().len() + 1);
        vehicles.push((self.ego.footprint(&self.params), true));
        vehicles.extend(
            self.traffic
                .vehicles()
                .iter()
                .map(|v| (v.footprint(), false)),
        );
        Scene {
            vehicles,
            objects: self.objects.iter().map(|o| (o.footprint, o.kind)).collect(),
            rays: self.lidar.ray_segments(),
        }
    }
}

/// What a footprint touches.
#[derive(Clone, Copy, Debug, Default)]
struct Contacts {
    traffic: bool,
    /// A broken-down vehicle (a vehicle crash, as in MetaDrive).
    broken_down: bool,
    /// A cone, warning triangle or barrier.
    object: bool,
}

fn contacts(fp: &OrientedBox, objects: &[StaticObject], traffic: &Traffic) -> Contacts {
    let r = fp.bounding_radius();
    let near = |b: &OrientedBox| {
        let reach = r + b.bounding_radius();
        (b.center - fp.center).norm_squared() <= reach * reach
    };
    let mut out = Contacts {
        traffic: traffic.vehicles().iter().any(|v| {
            let b = v.footprint();
            near(&b) && b.intersects(fp)
        }),
        ..Contacts::default()
    };
    for o in objects {
        if near(&o.footprint) && o.footprint.intersects(fp) {
            if o.kind == ObjectKind::BrokenDownVehicle {
                out.broken_down = true;
            } else {
                out.object = true;
            }
        }
    }
    out
}

/// Whether moving the ego from `before` to `after` takes its centre farther from every traffic
/// car that `after` touches (a way out of an overlap, never a way into or through a car).
fn separates(before: &OrientedBox, after: &OrientedBox, traffic: &Traffic) -> bool {
    let away = |b: &OrientedBox| {
        !b.intersects(after)
            || (b.intersects(before)
                && (b.center - after.center).norm_squared()
                    > (b.center - before.center).norm_squared())
    };
    traffic.vehicles().iter().all(|v| away(&v.footprint()))
}

/// MetaDrive's `_is_out_of_road` with `on_continuous_line_done`: the centre is on no lane, or a
/// body corner crosses a solid (continuous or road-edge) line of the lane under the centre.
fn is_out_of_road(map: &Map, fp: &OrientedBox, lane: Option<LaneHit>) -> bool {
    let Some(hit) = lane else {
        return true;
    };
    let Some(lane) = map.network.lane(hit.lane) else {
        return true;
    };
    let half = lane.width / 2.0;
    let (left_solid, right_solid) = (lane.line_left.is_solid(), lane.line_right.is_solid());
    if !left_solid && !right_solid {
        return false;
    }
    fp.corners().iter().any(|&c| {
        let (_, l) = lane.local_coordinates(c);
        (left_solid && l > half) || (right_solid && l < -half)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet_straight() -> Env {
        let config = EnvConfig {
            traffic_density: 0.0,
            ..EnvConfig::default()
        };
        Env::straight(config, 300.0).unwrap()
    }

    #[test]
    fn a_standing_traffic_car_blocks_the_ego_but_one_over_its_rear_lets_it_out() {
        // A car standing 3 m ahead of the ego's centre overlaps its front: going on would go
        // through it, so the ego stays where it is (a crash and a cost every step).
        let mut env = quiet_straight();
        let map = Arc::clone(&env.map);
        let (lane, s0) = (map.spawn_lane, map.spawn_longitudinal);
        env.traffic.place_standing(&map, lane, s0 + 3.0);
        let start = env.ego.position;
        for _ in 0..20 {
            let s = env.step([0.0, 1.0]).unwrap();
            assert!(s.info.crash_vehicle && s.cost == 1.0);
        }
        assert_eq!(env.ego.position, start);

        // The same car over the ego's rear (as when traffic runs into a standing ego): driving
        // forward takes the ego away from it, which is allowed.
        let mut env = quiet_straight();
        let map = Arc::clone(&env.map);
        env.traffic.place_standing(&map, lane, s0 - 3.0);
        let mut left_it = false;
        for _ in 0..30 {
            if !env.step([0.0, 1.0]).unwrap().info.crash_vehicle {
                left_it = true;
                break;
            }
        }
        assert!(left_it, "the ego stayed stuck in the car behind it");
        assert!(env.ego.position.x > start.x);
    }
}
