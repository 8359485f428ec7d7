//! `hdsac sim conform`: the native simulator's per-step record of one scenario seed under one
//! action sequence, the native half of issue 20's paired-run conformance check
//! (`bridges/metadrive/conform.py` replays the same actions on the real MetaDrive and compares).
//!
//! The record is one JSON object: `simulator`, `seed`, `driver`, `steps`, `actions` (what was
//! applied, one `[steering, throttle_brake]` per step) and `records`, the state after reset
//! (`step` 0, no action) and after each step: the 259 observation values, the ego's pose
//! (`x`, `y` in the native frame, y to the left; `heading` in radians counter-clockwise),
//! `speed_kmh`, `cost`, the crash flags, `out_of_road`, `arrive_dest`, `terminated`,
//! `truncated`, `reason` (`success`, `out_of_road`, `horizon` or empty), `route_index` and the lane under the
//! ego (`lane_road`, `lane_index`, `lane_lateral`, left positive, `lane_block`, 0 = the first block). Recording stops at the first
//! terminated or truncated step. With `--poses` nothing is driven: each given pose is observed
//! where it stands (the observation alone, compared without the dynamics), with the contact and
//! out-of-road flags of the ego standing there (`terminated`: out of road or arrived there).
//!
//! With `--scenario-file F` the run is on MetaDrive's own scenario of one seed
//! (`hdsac-scenario`, docs/SCENARIO_FILE.md: `Env::from_scenario`, the same loader as
//! `hdsac sim --scenario-file`) instead of the generated map of `--seed`: poses and records are
//! then in MetaDrive's world frame unchanged, and each record also names the lane's road by
//! MetaDrive's nodes (`lane_name`, `from|to`). A pose may carry MetaDrive's world snapshot of
//! that step (`world`, `hdsac-world`): the whole world is then placed (`Env::place_world`: the
//! ego with its velocity, yaw rate and steering, and MetaDrive's traffic and objects where they
//! stand), so the lidar and the contact flags observe MetaDrive's world too, not the native
//! traffic model's.

use super::DriverChoice;
use crate::episodes::EnvArgs;
use anyhow::Context;
use hdsac_sim::geom::Vec2;
use hdsac_sim::rollout::Driver;
use hdsac_sim::vehicle::EgoState;
use hdsac_sim::{Env, ScenarioFile, Step, WorldSnapshot};
use std::path::{Path, PathBuf};

/// Who drives a conformance run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ConformDriver {
    /// Uniform random actions (seeded by --driver-seed).
    Random,
    /// The privileged native expert.
    Expert,
    /// Always [0, 0].
    Zero,
    /// A constant `[--steer, --throttle]`.
    Constant,
    /// Steering `--steer * sin(2 pi t / --period)` at `--throttle`.
    Sweep,
    /// Full throttle for `--brake-after` steps, then full brake.
    Brake,
}

/// Options of `hdsac sim conform`.
#[derive(Debug, Clone, clap::Args)]
pub struct ConformArgs {
    /// Scenario seed.
    #[arg(long, default_value_t = 100)]
    pub seed: u64,
    /// Run on MetaDrive's own scenario from this file (`hdsac-scenario`, docs/SCENARIO_FILE.md)
    /// instead of the generated map of --seed; poses and records are in MetaDrive's frame.
    #[arg(long, value_name = "FILE.json", conflicts_with = "seed")]
    pub scenario_file: Option<PathBuf>,
    /// Replay these actions: a JSON array of `[steering, throttle_brake]` pairs, or an object
    /// with an `actions` array (a record of this command or of conform.py).
    #[arg(long, value_name = "FILE.json", conflicts_with = "driver")]
    pub actions: Option<PathBuf>,
    /// Observe these poses instead of driving: a JSON object whose `poses` array holds, per
    /// step, `x`, `y`, `heading` (this simulator's frame), `speed_kmh`, the `action` that led
    /// there and the `heading_change` of that step; each is observed where it stands
    /// (`Env::place_ego`), so the record compares the observation alone, without the dynamics
    /// (conform.py's `pose` mode writes MetaDrive's poses so). With --scenario-file a pose may
    /// also hold `world`, MetaDrive's world snapshot of that step, which is placed whole
    /// (`Env::place_world`: ego, traffic and objects) instead.
    #[arg(long, value_name = "FILE.json", conflicts_with_all = ["driver", "actions"])]
    pub poses: Option<PathBuf>,
    /// Who drives when no --actions are given.
    #[arg(long, value_enum, default_value_t = ConformDriver::Random)]
    pub driver: ConformDriver,
    /// Seed of the random driver's stream.
    #[arg(long, default_value_t = 0)]
    pub driver_seed: u64,
    /// Steering of `constant` and amplitude of `sweep`.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub steer: f32,
    /// Throttle of `constant` and `sweep`.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    pub throttle: f32,
    /// Period (steps) of `sweep`.
    #[arg(long, default_value_t = 40, value_parser = clap::value_parser!(u32).range(1..))]
    pub period: u32,
    /// Steps of full throttle before `brake` brakes.
    #[arg(long, default_value_t = 30)]
    pub brake_after: u32,
    /// Steps to drive (fewer when --actions holds fewer, or when the episode ends).
    #[arg(long, default_value_t = 100)]
    pub steps: u32,
    /// Write the record here (`-`: stdout).
    #[arg(long, value_name = "FILE.json")]
    pub json_out: PathBuf,
    #[command(flatten)]
    pub env: EnvArgs,
}

/// One step of the record.
#[derive(Debug, serde::Serialize)]
struct Record {
    step: u32,
    obs: Vec<f32>,
    x: f64,
    y: f64,
    heading: f64,
    speed_kmh: f64,
    cost: f64,
    crash_vehicle: bool,
    crash_object: bool,
    out_of_road: bool,
    arrive_dest: bool,
    terminated: bool,
    truncated: bool,
    reason: &'static str,
    route_completion: f64,
    /// Index into the map's route of the road the ego is on (0 = the first block's entrance).
    route_index: usize,
    lane_road: Option<u32>,
    lane_index: Option<u16>,
    lane_lateral: Option<f64>,
    /// Map block of the lane under the ego (0 = the first block).
    lane_block: Option<u16>,
    /// With --scenario-file: the road of the lane under the ego by MetaDrive's node names,
    /// `from|to` (as conform.py records MetaDrive's own lane).
    #[serde(skip_serializing_if = "Option::is_none")]
    lane_name: Option<String>,
}

#[derive(Debug, serde::Serialize)]
struct Output<'a> {
    simulator: &'static str,
    seed: u64,
    driver: String,
    steps: usize,
    actions: &'a [[f32; 2]],
    records: &'a [Record],
}

/// MetaDrive's `from|to` of each native road of a scenario file's map, by road id.
type RoadNames = Vec<String>;

fn record(env: &Env, names: Option<&RoadNames>, step: u32, s: Option<&Step>) -> Record {
    let ego = env.ego();
    let info = env.info();
    let (terminated, truncated) = s.map_or((false, false), |s| (s.terminated, s.truncated));
    let reason = if info.arrive_dest {
        "success"
    } else if info.out_of_road {
        "out_of_road"
    } else if truncated {
        "horizon"
    } else {
        ""
    };
    Record {
        step,
        obs: env.observation().to_vec(),
        x: ego.state.position.x,
        y: ego.state.position.y,
        heading: ego.state.heading,
        speed_kmh: ego.state.speed_kmh(),
        cost: info.cost,
        crash_vehicle: info.crash_vehicle,
        crash_object: info.crash_object,
        out_of_road: info.out_of_road,
        arrive_dest: info.arrive_dest,
        terminated,
        truncated,
        reason,
        route_completion: info.route_completion,
        route_index: ego.route_index,
        lane_road: ego.lane.map(|h| h.lane.road.0),
        lane_index: ego.lane.map(|h| h.lane.index),
        lane_lateral: ego.lane.map(|h| h.lateral),
        lane_block: ego
            .lane
            .and_then(|h| env.map().network.road(h.lane.road))
            .map(|r| r.block),
        lane_name: ego.lane.and_then(|h| {
            let id = usize::try_from(h.lane.road.0).ok()?;
            names?.get(id).cloned()
        }),
    }
}

/// The road names of a scenario file, indexed as `Env::from_scenario` numbers its roads: the
/// loader adds one road per `roads` entry, in the file's order (`RoadNetwork::add_road`), so
/// road id k is entry k. Checked against the built network (road count and each road's lane
/// count), so a loader that numbered otherwise fails here instead of naming the wrong road.
fn road_names(file: &ScenarioFile, env: &Env) -> anyhow::Result<RoadNames> {
    let network = &env.map().network;
    anyhow::ensure!(
        network.roads.len() == file.roads.len(),
        "the scenario file has {} roads, its native network {}",
        file.roads.len(),
        network.roads.len()
    );
    for (k, r) in file.roads.iter().enumerate() {
        let id = hdsac_sim::map::RoadId(u32::try_from(k)?);
        let lanes = network.road(id).map(|road| road.lanes.len());
        anyhow::ensure!(
            lanes == Some(r.lanes.len()),
            "scenario road {k} ({} -> {}): the native network's road {k} has {lanes:?} lanes, \
             not {}",
            r.from,
            r.to,
            r.lanes.len()
        );
    }
    Ok(file
        .roads
        .iter()
        .map(|r| format!("{}|{}", r.from, r.to))
        .collect())
}

/// Reads and parses one JSON file.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Reads `[[s, t], ...]` or `{"actions": [[s, t], ...], ...}`.
fn read_actions(path: &Path) -> anyhow::Result<Vec<[f32; 2]>> {
    let list = match read_json(path)? {
        serde_json::Value::Object(mut o) => o
            .remove("actions")
            .with_context(|| format!("{}: no `actions` array", path.display()))?,
        v => v,
    };
    serde_json::from_value(list).with_context(|| {
        format!(
            "{}: actions must be [steering, throttle] pairs",
            path.display()
        )
    })
}

/// One pose of `--poses`.
#[derive(Debug, serde::Deserialize)]
struct Pose {
    x: f64,
    y: f64,
    heading: f64,
    speed_kmh: f64,
    action: [f32; 2],
    heading_change: f64,
    /// MetaDrive's world snapshot of this step (--scenario-file only): placed whole.
    #[serde(default)]
    world: Option<WorldSnapshot>,
}

#[derive(Debug, serde::Deserialize)]
struct Poses {
    poses: Vec<Pose>,
}

fn read_poses(path: &Path) -> anyhow::Result<Vec<Pose>> {
    Ok(read_json::<Poses>(path)?.poses)
}

/// The action source of a run without --actions.
struct Scripted<'a> {
    args: &'a ConformArgs,
    inner: Option<Box<dyn Driver>>,
}

impl Scripted<'_> {
    fn act(&mut self, env: &Env, t: u32) -> [f32; 2] {
        let a = self.args;
        match a.driver {
            ConformDriver::Constant => [a.steer, a.throttle],
            ConformDriver::Sweep => {
                let phase = std::f64::consts::TAU * f64::from(t) / f64::from(a.period);
                #[allow(clippy::cast_possible_truncation)]
                let s = (f64::from(a.steer) * phase.sin()) as f32;
                [s, a.throttle]
            }
            ConformDriver::Brake => [0.0, if t < a.brake_after { 1.0 } else { -1.0 }],
            ConformDriver::Random | ConformDriver::Expert | ConformDriver::Zero => {
                self.inner.as_mut().map_or([0.0, 0.0], |d| d.act(env))
            }
        }
    }
}

fn driver_name(args: &ConformArgs) -> String {
    if let Some(p) = &args.actions {
        return format!("actions:{}", p.display());
    }
    if let Some(p) = &args.poses {
        return format!("poses:{}", p.display());
    }
    match args.driver {
        ConformDriver::Random => format!("random:{}", args.driver_seed),
        ConformDriver::Expert => "expert".to_owned(),
        ConformDriver::Zero => "zero".to_owned(),
        ConformDriver::Constant => format!("constant:{},{}", args.steer, args.throttle),
        ConformDriver::Sweep => format!("sweep:{},{},{}", args.steer, args.throttle, args.period),
        ConformDriver::Brake => format!("brake:{}", args.brake_after),
    }
}

/// Runs `hdsac sim conform`.
///
/// # Errors
/// Env failures, unreadable actions, an unwritable output.
pub fn run(args: &ConformArgs) -> anyhow::Result<()> {
    // One path for both maps: only the environment and the seed differ.
    let (mut env, seed, names) = match &args.scenario_file {
        Some(path) => {
            let (env, set) = args.env.build_on_scenario_file(path)?;
            let file = ScenarioFile::load(path)
                .with_context(|| format!("reading the scenario file {}", path.display()))?;
            let names = road_names(&file, &env)?;
            (env, set.first, Some(names))
        }
        None => (args.env.build()?, args.seed, None),
    };
    let names = names.as_ref();
    env.reset(seed)
        .with_context(|| format!("building scenario {seed}"))?;
    let replay = args.actions.as_deref().map(read_actions).transpose()?;
    let inner = match args.driver {
        ConformDriver::Random => Some(DriverChoice::Random.build(args.driver_seed)),
        ConformDriver::Expert => Some(DriverChoice::Expert.build(args.driver_seed)),
        ConformDriver::Zero => Some(DriverChoice::Zero.build(args.driver_seed)),
        _ => None,
    };
    let mut scripted = Scripted { args, inner };
    if let Some(d) = scripted.inner.as_mut() {
        d.reset(seed);
    }
    let mut actions = Vec::new();
    let mut records = vec![record(&env, names, 0, None)];
    let poses = args.poses.as_deref().map(read_poses).transpose()?;
    for (t, p) in (1..).zip(poses.iter().flatten()) {
        match &p.world {
            Some(world) => {
                anyhow::ensure!(
                    names.is_some(),
                    "pose {t}: a world snapshot needs --scenario-file (it names the file's roads)"
                );
                env.place_world(world)
                    .with_context(|| format!("pose {t}: placing its world snapshot"))?;
            }
            None => {
                let mut state = EgoState::at_rest(Vec2::new(p.x, p.y), p.heading);
                state.vx = p.speed_kmh / 3.6;
                let a = [f64::from(p.action[0]), f64::from(p.action[1])];
                env.place_ego(state, a, p.heading_change)
                    .with_context(|| format!("pose {t}"))?;
            }
        }
        actions.push(p.action);
        let mut r = record(&env, names, t, None);
        // What the step rules would end here (nothing is driven, so the record goes on).
        r.terminated = env.info().out_of_road || env.info().arrive_dest;
        records.push(r);
    }
    let steps = if poses.is_some() { 0 } else { args.steps };
    for t in 0..steps {
        let a = match &replay {
            Some(list) => match list.get(t as usize) {
                Some(&a) => a,
                None => break,
            },
            None => scripted.act(&env, t),
        };
        let step = env.step(a).with_context(|| format!("step {t}"))?;
        actions.push(a);
        records.push(record(&env, names, t + 1, Some(&step)));
        if step.terminated || step.truncated {
            break;
        }
    }
    let out = Output {
        simulator: "native",
        seed,
        driver: driver_name(args),
        steps: actions.len(),
        actions: &actions,
        records: &records,
    };
    let text = serde_json::to_string(&out)?;
    if args.json_out.as_os_str() == "-" {
        println!("{text}");
    } else {
        std::fs::write(&args.json_out, text)
            .with_context(|| format!("writing {}", args.json_out.display()))?;
    }
    Ok(())
}
