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
use crate::geom::{OrientedBox, Vec2, wrap_angle};
use crate::lidar::Lidar;
use crate::map::{LaneHit, Map, MapConfig, ObjectKind, StaticObject};
use crate::navigation::{Localisation, Route, localise};
use crate::observation::{self, OBS_DIM, ObsInput, Observation};
use crate::scenario_file::{
    LoadReport, NodeNames, PlacedVehicle, ScenarioFile, ScenarioFileError, WorldSnapshot,
};
use crate::traffic::{EgoObstacle, Traffic, TrafficVehicle};
use crate::vehicle::{ENV_DT, EgoState, PHYSICS_DT, VehicleParams};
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

/// What an environment built from a scenario file replays at every reset instead of drawing
/// it from the seed: the ego's parameters and the traffic as MetaDrive spawned them, and the
/// node names world snapshots refer to.
#[derive(Debug)]
struct Replay {
    params: VehicleParams,
    traffic: Vec<TrafficVehicle>,
    names: NodeNames,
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
    /// Set when built from a scenario file ([`Env::from_scenario`]).
    replay: Option<Arc<Replay>>,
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
            replay: None,
        };
        let map = Arc::clone(&env.map);
        env.cache.insert(0, Arc::clone(&map));
        env.start_episode(map, 0)?;
        Ok(env)
    }

    /// MetaDrive's procedural maps (`Map::generate`), one per scenario seed.
    ///
    /// The ego spawns, as in MetaDrive (`random_spawn_lane_index`), on the first road's lane
    /// [`metadrive_spawn_lane`] of the seed.
    ///
    /// # Errors
    /// As [`Env::new`].
    pub fn generated(config: EnvConfig) -> Result<Self, SimError> {
        Self::new(
            config,
            Box::new(|seed, cfg| {
                let mut map = Map::generate(seed, cfg).map_err(SimError::from)?;
                let lanes = map
                    .network
                    .road(map.spawn_lane.road)
                    .map_or(1, |r| r.lanes.len());
                let lane_num = u32::try_from(cfg.lane_num.min(lanes)).unwrap_or(1);
                // Below lane_num (at most 8, validated by the generator): u16 holds it.
                map.spawn_lane.index =
                    u16::try_from(metadrive_spawn_lane(seed, lane_num)).unwrap_or(0);
                Ok(map)
            }),
        )
    }

    /// An environment that replays MetaDrive's scenario of one seed (`hdsac-scenario` file,
    /// docs/SCENARIO_FILE.md) at every reset, whatever the seed asked for: its road network,
    /// route, spawn and objects ([`ScenarioFile::to_map`], in MetaDrive's frame), the ego's
    /// engine and brake force, top speed and size from the file's `ego`, and the file's traffic
    /// in place of the native random traffic (standing until the ego enters their block, then
    /// driven by the native traffic model, as spawned traffic is). `config.max_speed_kmh`
    /// becomes the file's top speed (it also normalises speed in the observation and reward,
    /// as the vehicle's does in MetaDrive) and `config.map` describes the file's map;
    /// `traffic_density` and `first_block_traffic` have no effect (nor another map given to
    /// [`Env::reset_with_map`]: the file's ego and traffic belong to the file's map). The env
    /// starts reset at the file's seed; the report says what the file and the loader could not
    /// express exactly.
    ///
    /// # Errors
    /// [`SimError::ScenarioFile`] for a refused file, or as [`Env::new`].
    pub fn from_scenario(
        mut config: EnvConfig,
        scenario: &ScenarioFile,
    ) -> Result<(Self, LoadReport), SimError> {
        let built = scenario.build()?;
        config.max_speed_kmh = built.params.max_speed_kmh;
        config.map = built.map.config.clone();
        let map = Arc::new(built.map);
        let traffic = built
            .traffic
            .iter()
            .map(|v| place_vehicle(&map, v, |_| false))
            .collect::<Result<Vec<_>, _>>()?;
        let shared = Arc::clone(&map);
        let mut env = Self::new(config, Box::new(move |_, _| Ok((*shared).clone())))?;
        env.replay = Some(Arc::new(Replay {
            params: built.params,
            traffic,
            names: built.names,
        }));
        env.reset(map.seed)?;
        Ok((env, built.report))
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
        // The forces are MetaDrive's own for this seed (`metadrive_vehicle_forces`); the two
        // draws they once took from this stream are kept, unused, so that the traffic drawn
        // after them stays as it was.
        let _unused: f64 = rng.random_range(750.0..=850.0);
        let _unused: f64 = rng.random_range(80.0..=180.0);
        if let Some(replay) = self.replay.as_deref() {
            self.params = replay.params;
            self.traffic
                .start(&map, &map.objects, replay.traffic.iter().copied(), &mut rng);
        } else {
            let (engine, brake) = metadrive_vehicle_forces(seed);
            self.params =
                VehicleParams::metadrive_default(engine, brake, self.config.max_speed_kmh);
            self.traffic.reset(
                &map,
                self.config.traffic_density,
                self.config.first_block_traffic,
                ego.position,
                &mut rng,
            );
        }
        self.activated = vec![false; map.blocks.len().max(1)];
        self.rng = rng;
        self.route = route;
        self.objects.clone_from(&map.objects);
        self.object_velocity = vec![Vec2::ZERO; map.objects.len()];
        self.map = map;
        self.seed = seed;
        self.ego = ego;
        self.locate_ego(0);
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

    /// Finds the lane under the ego's position (route roads from `route_index` on winning),
    /// activates its block and updates the route progress: after every move of the ego.
    fn locate_ego(&mut self, route_index: usize) {
        let p = self.ego.position;
        self.loc = localise(&self.map, &self.route, route_index, p);
        self.activate_current_block();
        self.progress = self.route.progress(&self.map, self.loc.route_index, p);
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

        self.locate_ego(self.loc.route_index);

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
        let cost = safety_cost(out_of_road, crash_vehicle, crash_object);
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

    /// Puts the ego at `state`, as if the last step had brought it there under `action` with a
    /// heading change of `heading_change` (rad), and observes it there: the observation this
    /// simulator gives of a pose measured elsewhere (issue 20's conformance check replays
    /// MetaDrive's poses through it, which compares the observation alone, without the drift of
    /// two dynamics models). Traffic and objects stay where they are. The info's contact and
    /// out-of-road flags and its cost are those of the ego standing there (the rules of
    /// [`Env::step`] at that pose, with no contact response); rewards and counters are kept.
    ///
    /// # Errors
    /// [`SimError::NonFiniteState`] for a non-finite state, action or heading change (nothing
    /// is changed then).
    pub fn place_ego(
        &mut self,
        state: EgoState,
        action: [f64; 2],
        heading_change: f64,
    ) -> Result<&Observation, SimError> {
        if !(state.is_finite()
            && action.iter().all(|a| a.is_finite())
            && heading_change.is_finite())
        {
            return Err(SimError::NonFiniteState {
                step: self.info.episode_length,
            });
        }
        self.ego = state;
        self.locate_ego(self.loc.route_index);
        self.last_action = [action[0].clamp(-1.0, 1.0), action[1].clamp(-1.0, 1.0)];
        self.heading_change = heading_change;
        let fp = state.footprint(&self.params);
        let touched = contacts(&fp, &self.objects, &self.traffic);
        let out_of_road = is_out_of_road(&self.map, &fp, self.loc.lane);
        self.info.crash_vehicle = touched.traffic || touched.broken_down;
        self.info.crash_object = touched.object;
        self.info.out_of_road = out_of_road;
        self.info.arrive_dest = self.arrived(state.position);
        self.info.cost = safety_cost(out_of_road, self.info.crash_vehicle, touched.object);
        self.info.route_completion = self.route_completion();
        self.info.speed_kmh = state.speed_kmh();
        self.info.speed_ms = state.speed();
        self.scan_and_observe();
        Ok(&self.obs)
    }

    /// Puts MetaDrive's world of one step (`hdsac-world` snapshot) into this environment, built
    /// from the same scenario file ([`Env::from_scenario`]), so that the expert, the simulated
    /// human and [`Env::predict_ego`] see MetaDrive's state: the ego at the snapshot's pose,
    /// body-frame velocity from its world velocity (forward speed at least 0), yaw rate,
    /// steering and last action; the snapshot's traffic and objects in place of the env's (a
    /// vehicle's lane coordinates recomputed from its position on the lane named, its heading
    /// as given; each moving car put one physics step, `speed` x 0.02 s, further along its
    /// lane, where MetaDrive's body stands when it reports that pose). The ego is relocalised
    /// on the route wherever it is (the snapshot may be any step), every block up to the
    /// ego's counts as entered (MetaDrive builds its blocks along the route and starts a
    /// block's traffic when the ego enters it), and a vehicle is active when it moves or its
    /// block was entered. Observation and info are then those of
    /// [`Env::place_ego`] at that pose, with the heading change from the ego's previous heading
    /// and the episode length the snapshot's step. Nothing changes when the snapshot is refused.
    ///
    /// # Errors
    /// [`SimError::NotAScenario`] for an env not built from a scenario file;
    /// [`SimError::ScenarioFile`] for a non-finite number (the field named) or a vehicle on a
    /// road or lane the network lacks (the vehicle named).
    pub fn place_world(&mut self, world: &WorldSnapshot) -> Result<(), SimError> {
        let replay = self.replay.as_deref().ok_or(SimError::NotAScenario)?;
        let placed = world.place(&replay.names, &self.map.network)?;
        let map = Arc::clone(&self.map);
        let entered_before = self.activated.clone();
        let traffic = placed
            .traffic
            .iter()
            .map(|v| {
                // MetaDrive reports a body's pose one 0.02 s physics step late (Bullet's
                // motion-state interpolation, as the ego's: `EgoState`), while its lidar and
                // contact tests meet the body where it is, which is where the native traffic
                // holds it: a car of 8 m/s stood 0.17 m ahead of its reported pose for
                // MetaDrive's rays (whole episodes, seeds 1000-1004: moving each car on by
                // 0.01 / 0.02 / 0.03 s left a mean lidar gap of 0.21 / 0.14 / 0.22 on seed
                // 1000, 0.28 unmoved).
                let v = PlacedVehicle {
                    longitudinal: v.longitudinal + v.speed * PHYSICS_DT,
                    ..*v
                };
                place_vehicle(&map, &v, |block| {
                    v.speed > 0.0 || entered_before.get(usize::from(block)) == Some(&true)
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let heading_change = wrap_angle(placed.ego.heading - self.ego.heading);
        self.objects = placed.objects;
        self.object_velocity = vec![Vec2::ZERO; self.objects.len()];
        self.traffic
            .start(&map, &self.objects, traffic, &mut self.rng);
        self.loc.route_index = self.route_index_at(placed.ego.position);
        self.info.episode_length = u32::try_from(world.step).unwrap_or(u32::MAX);
        self.place_ego(placed.ego, placed.last_action, heading_change)?;
        let current_block = self
            .loc
            .lane
            .and_then(|h| map.network.road(h.lane.road))
            .map(|r| r.block);
        if let Some(current) = current_block {
            for b in 0..=current {
                if let Some(flag) = self.activated.get_mut(usize::from(b))
                    && !*flag
                {
                    *flag = true;
                    self.traffic.activate_block(b);
                }
            }
        }
        Ok(())
    }

    /// The route index to localise `p` from: the current one when `p` is on the current or
    /// next route road (as after a step), else the first route road with a lane under `p`
    /// (a pose from anywhere along the route), else the current one.
    fn route_index_at(&self, p: Vec2) -> usize {
        let here = localise(&self.map, &self.route, self.loc.route_index, p);
        if here
            .lane
            .is_some_and(|h| self.route.roads.get(here.route_index) == Some(&h.lane.road))
        {
            return self.loc.route_index;
        }
        self.map
            .network
            .lanes_at(p, 0.0)
            .into_iter()
            .filter_map(|h| self.map.route_index(h.lane.road))
            .min()
            .unwrap_or(self.loc.route_index)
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
        self.boxes.extend(
            self.objects
                .iter()
                .filter(|o| !is_round(o.kind))
                .map(|o| o.footprint),
        );
        self.lidar
            .scan(self.ego.position, self.ego.heading, self.boxes.iter());
        // MetaDrive's cones and warning triangles are cylinders (lidar.rs).
        self.lidar.scan_circles(
            self.objects
                .iter()
                .filter(|o| is_round(o.kind))
                .map(|o| (o.footprint.center, o.footprint.half_length)),
        );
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

/// Whether MetaDrive builds objects of `kind` as upright cylinders (`TrafficCone`,
/// `TrafficWarning`); their footprints are squares of the cylinder's diameter.
fn is_round(kind: ObjectKind) -> bool {
    matches!(kind, ObjectKind::Cone | ObjectKind::WarningTriangle)
}

/// A resolved scenario or snapshot vehicle as a traffic vehicle of `map`, active when
/// `active(block)` says so for its block.
fn place_vehicle(
    map: &Map,
    v: &PlacedVehicle,
    active: impl Fn(u16) -> bool,
) -> Result<TrafficVehicle, SimError> {
    let mut t = TrafficVehicle::placed(map, v.size, v.lane, v.longitudinal, v.lateral, v.speed)
        .ok_or_else(|| ScenarioFileError::Invalid {
            field: "traffic".to_owned(),
            reason: format!("lane {:?} is not in the road network", v.lane),
        })?;
    t.heading = v.heading;
    t.active = active(t.block);
    Ok(t)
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

/// The safety cost of a step: 1 when the ego is out of road or touches a vehicle or an object.
fn safety_cost(out_of_road: bool, crash_vehicle: bool, crash_object: bool) -> f64 {
    if out_of_road || crash_vehicle || crash_object {
        1.0
    } else {
        0.0
    }
}

/// How much longer than the ego's body MetaDrive's line contact box is (m), and how near a
/// solid line it reacts (m): fitted to 1932 steps of SafeMetaDriveEnv on the first block (seeds
/// 100, 101, 102, 104, constant steering -0.8..0.8 into the centre line and the road edge,
/// 48 of them the first out-of-road step): a box of 4.67-4.73 m by the body's 1.852 m reaching
/// within 0.035-0.045 m of the line classifies every one of those steps as MetaDrive did; the
/// body itself (4.515 m) reaching the line missed 22 (issue 20). On 6352 more steps (steering
/// sweeps, and the paired runs of seeds 100-109 and 1000-1009) it misses 11, each a step that
/// MetaDrive already ends with the box still 0.041-0.069 m from the line (10 of them under a
/// sinusoidal steering sweep), against 56 for the body rule.
const LINE_CONTACT_EXTRA_LENGTH: f64 = 0.185;
const LINE_CONTACT_MARGIN: f64 = 0.04;

/// MetaDrive's `_is_out_of_road` with `on_continuous_line_done`: the centre is on no lane, or
/// the ego's line contact box (its body [`LINE_CONTACT_EXTRA_LENGTH`] longer) comes within
/// [`LINE_CONTACT_MARGIN`] of a solid (continuous or road-edge) line of the lane under the
/// centre.
fn is_out_of_road(map: &Map, fp: &OrientedBox, lane: Option<LaneHit>) -> bool {
    let Some(hit) = lane else {
        return true;
    };
    let Some(lane) = map.network.lane(hit.lane) else {
        return true;
    };
    let reach = lane.width / 2.0 - LINE_CONTACT_MARGIN;
    let (left_solid, right_solid) = (lane.line_left.is_solid(), lane.line_right.is_solid());
    if !left_solid && !right_solid {
        return false;
    }
    let contact_box = OrientedBox {
        half_length: fp.half_length + LINE_CONTACT_EXTRA_LENGTH / 2.0,
        ..*fp
    };
    contact_box.corners().iter().any(|&c| {
        let (_, l) = lane.local_coordinates(c);
        (left_solid && l > reach) || (right_solid && l < -reach)
    })
}

/// The ego's spawn lane index on the first road for scenario `seed` among `lane_num` lanes:
/// MetaDrive 0.4.3's `random_spawn_lane_index` (on in `MetaDriveEnv`). Measured on
/// `SafeMetaDriveEnv` for seeds 100-199 and 1000-1049, MetaDrive's spawn lane is a function of
/// the seed alone (the same with and without traffic or accidents, in any reset order, whatever
/// numpy's global seed), and equals `get_np_random(seed).randint(lane_num)`: numpy's legacy
/// `RandomState` seeded from the first 8 bytes of `sha512(str(seed))`, the agent manager's
/// first draw after the engine seeds it (all 150 seeds agree). That is reproduced here bit for
/// bit (SHA-512, MT19937's `init_by_array`, numpy's masked rejection sampling). MetaDrive maps
/// a seed outside `start_seed..start_seed + num_scenarios` into that range first; the native
/// seed is used as is, so both agree when the bridge's scenario range holds the seed.
#[must_use]
pub fn metadrive_spawn_lane(seed: u64, lane_num: u32) -> u32 {
    let mut rng = np_rng::get_np_random(seed);
    rng.randint(lane_num)
}

/// The ego's engine and brake force per wheel (N; Bullet's engine force and brake value) for
/// scenario `seed`, as MetaDrive 0.4.3's `SafeMetaDriveEnv` draws them (measured on all 160
/// seeds 100-199 and 1000-1059, bit for bit after float32 rounding).
///
/// MetaDrive's engine is reseeded with `get_np_random(seed)` at every reset and hands every
/// object it spawns `randint(0, 65536)` as its seed. Before the ego, it spawns the accident
/// scenes' objects (cones, warning triangles, broken-down cars) of MetaDrive's own map, `k` of
/// them; the ego's seed is the engine's draw `k`. `sample_parameters` then seeds the vehicle's
/// parameter space with `get_np_random(vehicle_seed).randint(0, 10^6)`; every space of it is
/// seeded alike, so both forces come from one uniform `u`: engine `850 - 100 u`, brake
/// `180 - 100 u` (brake = engine - 670, as measured), rounded to float32.
///
/// `k` depends on MetaDrive's map generator and accident draws (accident_prob 0.8, 3 blocks),
/// which the native map does not reproduce, so it is the measured count for the seeds in
/// [`METADRIVE_OBJECTS_BEFORE_EGO`] (the `train`, `test` and `validation` sets are inside) and 0
/// elsewhere (then a value from MetaDrive's distribution, not its value for that seed).
#[must_use]
pub fn metadrive_vehicle_forces(seed: u64) -> (f64, f64) {
    let k = METADRIVE_OBJECTS_BEFORE_EGO
        .iter()
        .find_map(|&(first, ks)| {
            let i = usize::try_from(seed.checked_sub(first)?).ok()?;
            ks.get(i).copied()
        })
        .unwrap_or(0);
    let mut engine_rng = np_rng::get_np_random(seed);
    let mut vehicle_seed = 0;
    for _ in 0..=k {
        vehicle_seed = engine_rng.randint(65_536);
    }
    let space_seed = np_rng::get_np_random(u64::from(vehicle_seed)).randint(1_000_000);
    let u = np_rng::get_np_random(u64::from(space_seed)).random_sample();
    // float32, as MetaDrive's parameter space stores them.
    #[allow(clippy::cast_possible_truncation)]
    let f32_round = |v: f64| f64::from(v as f32);
    (f32_round(850.0 - 100.0 * u), f32_round(180.0 - 100.0 * u))
}

/// For runs of scenario seeds (first seed, counts): how many objects MetaDrive 0.4.3's
/// `SafeMetaDriveEnv` (accident_prob 0.8, the bridge's config) spawns before the ego at reset,
/// measured with `conform.py --vehicle-forces` (the engine's seed draws logged). Each count is
/// the `objects_before_ego` of its seed in seed order; to regenerate, in bridges/metadrive with
/// the MetaDrive venv: `python conform.py --vehicle-forces 100..199` and `... 1000..1059`
/// (`sim/tests/conformance.rs` holds the forces they give for 33 seeds).
pub const METADRIVE_OBJECTS_BEFORE_EGO: [(u64, &[u32]); 2] =
    [(100, &METADRIVE_K_100), (1000, &METADRIVE_K_1000)];
const METADRIVE_K_100: [u32; 100] = [
    24, 14, 2, 2, 4, 1, 13, 3, 2, 3, 12, 2, 4, 2, 3, 3, 0, 0, 4, 14, 2, 1, 13, 2, 0, 0, 13, 12, 5,
    2, 2, 14, 0, 13, 0, 0, 15, 13, 25, 3, 14, 2, 1, 0, 14, 13, 2, 24, 12, 3, 25, 3, 1, 3, 1, 0, 5,
    0, 0, 12, 4, 13, 0, 1, 12, 2, 1, 36, 12, 4, 15, 14, 2, 1, 12, 5, 2, 14, 14, 13, 36, 14, 3, 24,
    3, 12, 13, 5, 12, 14, 12, 2, 3, 0, 15, 1, 3, 3, 15, 24,
];
const METADRIVE_K_1000: [u32; 60] = [
    12, 0, 3, 12, 12, 12, 12, 0, 13, 0, 6, 0, 1, 12, 0, 1, 2, 1, 15, 0, 1, 12, 2, 0, 14, 1, 2, 14,
    24, 2, 0, 4, 2, 15, 2, 4, 14, 15, 2, 1, 0, 12, 14, 3, 24, 3, 26, 4, 0, 1, 3, 2, 12, 2, 3, 12,
    3, 3, 3, 0,
];

/// numpy's legacy `RandomState` as MetaDrive seeds it (`metadrive/utils/random_utils.py`).
mod np_rng {
    const N: usize = 624;
    const M: usize = 397;

    /// MT19937 with numpy's legacy seeding and bounded draws.
    pub(super) struct Mt19937 {
        mt: [u32; N],
        index: usize,
    }

    impl Mt19937 {
        fn from_seed(s: u32) -> Self {
            let mut mt = [0_u32; N];
            mt[0] = s;
            for i in 1..N {
                let prev = mt[i - 1];
                // `i < 624`: the cast is exact.
                #[allow(clippy::cast_possible_truncation)]
                let add = i as u32;
                mt[i] = 1_812_433_253_u32
                    .wrapping_mul(prev ^ (prev >> 30))
                    .wrapping_add(add);
            }
            Self { mt, index: N }
        }

        /// `init_by_array` of the reference MT19937 (what `RandomState.seed(list)` calls).
        pub(super) fn from_key(key: &[u32]) -> Self {
            let mut r = Self::from_seed(19_650_218);
            let mt = &mut r.mt;
            let (mut i, mut j) = (1_usize, 0_usize);
            for _ in 0..N.max(key.len()) {
                let prev = mt[i - 1];
                #[allow(clippy::cast_possible_truncation)]
                let jj = j as u32;
                mt[i] = (mt[i] ^ (prev ^ (prev >> 30)).wrapping_mul(1_664_525))
                    .wrapping_add(key.get(j).copied().unwrap_or(0))
                    .wrapping_add(jj);
                i += 1;
                j += 1;
                if i >= N {
                    mt[0] = mt[N - 1];
                    i = 1;
                }
                if j >= key.len() {
                    j = 0;
                }
            }
            for _ in 0..N - 1 {
                let prev = mt[i - 1];
                #[allow(clippy::cast_possible_truncation)]
                let ii = i as u32;
                mt[i] =
                    (mt[i] ^ (prev ^ (prev >> 30)).wrapping_mul(1_566_083_941)).wrapping_sub(ii);
                i += 1;
                if i >= N {
                    mt[0] = mt[N - 1];
                    i = 1;
                }
            }
            mt[0] = 0x8000_0000;
            r
        }

        fn twist(&mut self) {
            for i in 0..N {
                let y = (self.mt[i] & 0x8000_0000) | (self.mt[(i + 1) % N] & 0x7fff_ffff);
                let mag = if y & 1 == 1 { 0x9908_b0df } else { 0 };
                self.mt[i] = self.mt[(i + M) % N] ^ (y >> 1) ^ mag;
            }
            self.index = 0;
        }

        pub(super) fn next_u32(&mut self) -> u32 {
            if self.index >= N {
                self.twist();
            }
            let mut y = self.mt[self.index];
            self.index += 1;
            y ^= y >> 11;
            y ^= (y << 7) & 0x9d2c_5680;
            y ^= (y << 15) & 0xefc6_0000;
            y ^ (y >> 18)
        }

        /// `RandomState.random_sample()`: a 53-bit double from two words.
        pub(super) fn random_sample(&mut self) -> f64 {
            let a = f64::from(self.next_u32() >> 5);
            let b = f64::from(self.next_u32() >> 6);
            (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
        }

        /// `RandomState.randint(n)`: 0 for n <= 1, else masked rejection sampling.
        pub(super) fn randint(&mut self, n: u32) -> u32 {
            if n <= 1 {
                return 0;
            }
            let max = n - 1;
            let mut mask = max;
            for shift in [1, 2, 4, 8, 16] {
                mask |= mask >> shift;
            }
            loop {
                let v = self.next_u32() & mask;
                if v <= max {
                    return v;
                }
            }
        }
    }

    /// `get_np_random(seed)`: `RandomState` seeded with the 32-bit words of the first 8 bytes
    /// (little endian) of `sha512(str(seed))`.
    pub(super) fn get_np_random(seed: u64) -> Mt19937 {
        let digest = sha512(seed.to_string().as_bytes());
        let mut word = [0_u8; 8];
        word.copy_from_slice(&digest[..8]);
        let mut big = u64::from_le_bytes(word);
        let mut key = Vec::with_capacity(2);
        if big == 0 {
            key.push(0);
        }
        while big > 0 {
            #[allow(clippy::cast_possible_truncation)]
            key.push(big as u32);
            big >>= 32;
        }
        Mt19937::from_key(&key)
    }

    /// SHA-512 of `msg` (what Python's `hashlib.sha512` gives; the `sha2` crate zenoh's TLS
    /// stack already builds).
    pub(super) fn sha512(msg: &[u8]) -> [u8; 64] {
        use sha2::Digest;
        let mut out = [0_u8; 64];
        out.copy_from_slice(&sha2::Sha512::digest(msg));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[test]
    fn numpy_random_state_as_metadrive_seeds_it() {
        // Python's hashlib and numpy 2.4.6 (the bridge's venv) gave these values.
        assert_eq!(
            hex(&np_rng::sha512(b"100")[..16]),
            "643c30f73a3017050b287794fc8c5bb9"
        );
        assert_eq!(
            hex(&np_rng::sha512(&[b'a'; 200])[..16]),
            "4b11459c33f52a22ee8236782714c150"
        );
        let mut r = np_rng::get_np_random(7);
        let raw: Vec<u32> = (0..3).map(|_| r.next_u32()).collect();
        assert_eq!(raw, [1_182_090_800, 2_681_904_411, 3_945_706_192]);
        // get_np_random(s).randint(3) for s in 0..64
        let want = "0101121011121020121100102210212021210220121121222012202000102221";
        let got: String = (0..64)
            .map(|s| char::from(b'0' + metadrive_spawn_lane(s, 3) as u8))
            .collect();
        assert_eq!(got, want);
        let mut r = np_rng::get_np_random(12345);
        let eights: Vec<u32> = (0..12).map(|_| r.randint(8)).collect();
        let fives: Vec<u32> = (0..12).map(|_| r.randint(5)).collect();
        assert_eq!(eights, [7, 2, 2, 7, 2, 2, 7, 2, 5, 7, 1, 4]);
        assert_eq!(fives, [1, 3, 0, 4, 0, 4, 2, 4, 0, 0, 1, 0]);
        assert_eq!(metadrive_spawn_lane(5, 1), 0);
    }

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

    #[test]
    fn the_lidar_sees_cones_and_warning_triangles_as_metadrives_cylinders() {
        // A cone 10 m ahead of the ego, 0.23 m beside its nose ray; a warning triangle 20 m to
        // its left, 0.6 m beside ray 60. Their square footprints (0.4 m, 1.0 m, turned 45
        // degrees: 0.28 m, 0.71 m wide each side) reach both rays; MetaDrive's cylinders
        // (radius 0.2 m, 0.5 m) do not, while a barrier of the same footprint, a box in
        // MetaDrive too, still stops ray 60 (whole episodes, seed 1000).
        let mut env = quiet_straight();
        let mut map = (*env.map).clone();
        let p = env.ego.position;
        assert!(env.ego.heading.abs() < 1e-12);
        let square = |kind, c: Vec2, side: f64| StaticObject {
            kind,
            footprint: OrientedBox::new(c, std::f64::consts::FRAC_PI_4, side, side),
        };
        map.objects = vec![
            square(ObjectKind::Cone, p + Vec2::new(10.0, 0.23), 0.4),
            square(ObjectKind::WarningTriangle, p + Vec2::new(-0.6, 20.0), 1.0),
        ];
        env.reset_with_map(map.clone(), 0).unwrap();
        assert_eq!(env.lidar.fractions[0], 1.0, "ray 0 passes the cone");
        assert_eq!(env.lidar.fractions[60], 1.0, "ray 60 passes the triangle");
        assert!(env.lidar.fractions[1] < 1.0, "the cone is seen at all");
        map.objects[1].kind = ObjectKind::Barrier;
        env.reset_with_map(map, 0).unwrap();
        let hit = env.lidar.fractions[60] * 50.0;
        assert!((19.8..20.0).contains(&hit), "{hit}");
    }
}
