//! Scenario files and world snapshots (docs/SCENARIO_FILE.md) driven by the native simulator:
//! a hand-made scenario always, MetaDrive's exported scenario 1003 when its fixture is present
//! (`sim/tests/fixtures/metadrive-scenario-1003.json`, `metadrive-world-1003.json`, written by
//! the bridge's exporter).

// Tests: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use hdsac_sim::geom::{Vec2, wrap_angle};
use hdsac_sim::map::{Lane, LaneShape, LineType, Map, MapConfig, NodeId};
use hdsac_sim::rollout::SimulatedHuman;
use hdsac_sim::scenario_file::{SAMPLE_HEADING_TOLERANCE, SAMPLE_POSITION_TOLERANCE};
use hdsac_sim::{Env, EnvConfig, Expert, ScenarioFile, ScenarioFileError, SimError, WorldSnapshot};
use serde_json::{Value, json};
use std::f64::consts::FRAC_PI_2;
use std::path::PathBuf;

const W: f64 = 3.5;

fn fixture(name: &str) -> Option<String> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    match std::fs::read_to_string(&path) {
        Ok(text) => Some(text),
        Err(_) => {
            eprintln!("{} absent: skipped", path.display());
            None
        }
    }
}

fn lane_json(lane: &Lane, lines: [&str; 2]) -> Value {
    let mut v = match lane.shape {
        LaneShape::Straight { start, end } => json!({
            "shape": "straight", "start": [start.x, start.y], "end": [end.x, end.y],
        }),
        LaneShape::Arc {
            center,
            radius,
            start_phase,
            sweep,
            clockwise,
        } => json!({
            "shape": "arc", "center": [center.x, center.y], "radius": radius,
            "start_phase": start_phase, "sweep": sweep, "clockwise": clockwise,
        }),
    };
    let samples: Vec<[f64; 4]> = [0.0, 0.5, 1.0]
        .iter()
        .map(|&k| {
            let s = k * lane.length();
            let p = lane.position(s, 0.0);
            [s, p.x, p.y, lane.heading_at(s)]
        })
        .collect();
    let m = v.as_object_mut().unwrap();
    m.insert("width".into(), json!(W));
    m.insert("line_left".into(), json!(lines[0]));
    m.insert("line_right".into(), json!(lines[1]));
    m.insert("speed_limit_kmh".into(), json!(80.0));
    m.insert("samples".into(), json!(samples));
    v
}

const LINES: [[&str; 2]; 2] = [["continuous", "broken"], ["broken", "side"]];

/// Two lanes each: `a -> b` 60 m along +x (lane 0 at y = 0, lane 1 at y = -3.5; block 0),
/// then block 1: a left arc `b -> c` (90 degrees around (60, 40), lane 0 at radius 40) and
/// `c -> d` 60 m north. Route a, b, c, d; spawn lane 1 at 5 m; a cone on lane 0 at 40 m; a car
/// standing on `c -> d` lane 1 at 30 m.
fn hand_made() -> Value {
    let straight = |a: Vec2, b: Vec2, i: f64| {
        let left = (b - a).normalized().perp();
        Lane::straight(
            a - left * (i * W),
            b - left * (i * W),
            W,
            [LineType::Broken; 2],
        )
    };
    let arc = |i: f64| {
        Lane::arc(
            Vec2::new(60.0, 40.0),
            40.0 + i * W,
            -FRAC_PI_2,
            FRAC_PI_2,
            false,
            W,
            [LineType::Broken; 2],
        )
    };
    let ab = |i| straight(Vec2::new(0.0, 0.0), Vec2::new(60.0, 0.0), i);
    let cd = |i| straight(Vec2::new(100.0, 40.0), Vec2::new(100.0, 100.0), i);
    let road = |from: &str, to: &str, block: u32, lane: &dyn Fn(f64) -> Lane| {
        json!({"from": from, "to": to, "block": block, "lanes": [
            lane_json(&lane(0.0), LINES[0]), lane_json(&lane(1.0), LINES[1])]})
    };
    let car = cd(1.0).position(30.0, 0.0);
    json!({
        "format": "hdsac-scenario", "version": 1,
        "source": {"simulator": "hand", "seed": 42, "lane_num": 2, "lane_width": W},
        "blocks": [{"index": 0, "kind": "first"}, {"index": 1, "kind": "curve"}],
        "roads": [road("a", "b", 0, &ab), road("b", "c", 1, &arc), road("c", "d", 1, &cd)],
        "route": ["a", "b", "c", "d"],
        "spawn": {"from": "a", "to": "b", "lane": 1, "longitudinal": 5.0,
                  "position": [5.0, -W], "heading": 0.0},
        "ego": {"engine_force": 777.0, "brake_force": 107.0, "max_speed_kmh": 70.0,
                "length": 4.515, "width": 1.852},
        "objects": [{"kind": "cone", "position": [40.0, 0.0], "heading": 0.0,
                     "length": 0.4, "width": 0.4}],
        "traffic": [{"size": "L", "from": "c", "to": "d", "lane": 1, "longitudinal": 30.0,
                     "lateral": 0.0, "position": [car.x, car.y], "heading": FRAC_PI_2,
                     "speed": 0.0, "length": 4.87, "width": 2.046}],
        "unexpressed": [],
    })
}

fn hand_made_env() -> Env {
    let file = ScenarioFile::from_json(&hand_made().to_string()).unwrap();
    Env::from_scenario(EnvConfig::default(), &file).unwrap().0
}

/// Drives the expert until the episode ends: (arrived, total cost, steps).
fn drive_expert(env: &mut Env) -> (bool, f64, u32) {
    let mut expert = Expert::default();
    loop {
        let a = expert.act(env);
        let step = env.step(a).unwrap();
        if step.terminated || step.truncated {
            return (
                step.info.arrive_dest,
                step.info.total_cost,
                step.info.episode_length,
            );
        }
    }
}

#[test]
fn a_scenario_env_replays_the_file_at_every_reset() {
    let mut env = hand_made_env();
    assert_eq!(env.seed(), 42);
    let ego = env.ego();
    assert!((ego.state.position - Vec2::new(5.0, -W)).norm() < 1e-9);
    assert!((ego.params.engine_force - 777.0).abs() < 1e-12);
    assert!((ego.params.brake_force - 107.0).abs() < 1e-12);
    assert!((ego.params.max_speed_kmh - 70.0).abs() < 1e-12);
    assert!((env.config().max_speed_kmh - 70.0).abs() < 1e-12);
    assert_eq!(
        env.traffic().len(),
        1,
        "the file's traffic, not spawned traffic"
    );
    assert_eq!(env.objects().len(), 1);
    let car0 = env.traffic()[0];
    assert!((car0.position - Vec2::new(100.0 + W, 70.0)).norm() < 1e-9);
    // Any seed replays the file (same map, ego, forces and traffic).
    env.reset(1003).unwrap();
    assert!((env.ego().state.position - Vec2::new(5.0, -W)).norm() < 1e-9);
    assert!((env.ego().params.engine_force - 777.0).abs() < 1e-12);
    assert_eq!(env.traffic()[0].position, car0.position);
    assert_eq!(env.map().network.roads.len(), 3);
}

#[test]
fn the_files_traffic_waits_for_its_block_then_drives_natively() {
    let mut env = hand_made_env();
    let start = env.traffic()[0].longitudinal;
    let mut expert = Expert::default();
    let mut entered_at = None;
    for k in 0..300 {
        let a = expert.act(&env);
        env.step(a).unwrap();
        let block = env
            .ego()
            .lane
            .and_then(|h| env.map().network.road(h.lane.road))
            .map(|r| r.block);
        let car = env.traffic()[0];
        if entered_at.is_none() {
            if block == Some(1) {
                entered_at = Some(k);
            } else {
                assert!(
                    car.longitudinal == start && !car.active,
                    "moved before the ego entered its block"
                );
            }
        }
        if entered_at.is_some_and(|e| k > e + 30) {
            assert!(car.active && car.speed > 2.0, "{car:?}");
            return;
        }
    }
    panic!("the ego never entered block 1 ({entered_at:?})");
}

#[test]
fn the_expert_drives_the_hand_made_scenario_to_its_end() {
    let mut env = hand_made_env();
    let (arrived, cost, steps) = drive_expert(&mut env);
    assert!(arrived, "cost {cost}, {steps} steps, {:?}", env.info());
    assert!(cost <= 1.0, "cost {cost}");
}

fn world(ego: Value, traffic: Value, objects: Value) -> WorldSnapshot {
    let v = json!({"format": "hdsac-world", "version": 1, "step": 57, "ego": ego,
                   "traffic": traffic, "objects": objects});
    WorldSnapshot::from_json(&v.to_string()).unwrap()
}

fn car_on(from: &str, to: &str, lane: u16, at: Vec2, heading: f64, speed: f64) -> Value {
    json!({"size": "M", "from": from, "to": to, "lane": lane, "longitudinal": 0.0,
           "lateral": 0.0, "position": [at.x, at.y], "heading": heading, "speed": speed,
           "length": 4.6, "width": 1.85})
}

#[test]
fn place_world_puts_metadrives_world_in_the_env() {
    let mut env = hand_made_env();
    // The ego on the last road (route index 2) right after reset, 10 m/s north with a little
    // slip; a car standing 10 m ahead in its lane; the cone gone.
    let h = FRAC_PI_2 + 0.02;
    let ego = json!({"position": [100.0 + W, 50.0], "heading": h, "velocity": [-0.2, 10.0],
                     "yaw_rate": 0.01, "steering": 0.03, "last_action": [0.1, 0.4]});
    let cars = json!([car_on(
        "c",
        "d",
        1,
        Vec2::new(100.0 + W, 60.0),
        FRAC_PI_2,
        0.0
    )]);
    env.place_world(&world(ego, cars, json!([]))).unwrap();
    let view = env.ego();
    assert!((view.state.position - Vec2::new(100.0 + W, 50.0)).norm() < 1e-12);
    assert!((view.state.heading - h).abs() < 1e-12);
    let v = Vec2::new(-0.2, 10.0);
    assert!((view.state.vx - v.dot(Vec2::from_angle(h))).abs() < 1e-12);
    assert!((view.state.vy - v.dot(Vec2::from_angle(h).perp())).abs() < 1e-12);
    assert!(
        (view.state.yaw_rate - 0.01).abs() < 1e-12 && (view.state.steering - 0.03).abs() < 1e-12
    );
    assert_eq!(
        view.route_index, 2,
        "relocalised on the route wherever the ego is"
    );
    assert_eq!(env.info().episode_length, 57);
    assert!(env.objects().is_empty());
    assert_eq!(env.traffic().len(), 1);
    let car = env.traffic()[0];
    assert!((car.longitudinal - 20.0).abs() < 1e-9 && car.lateral.abs() < 1e-9);
    // The expert, the simulated human and the prediction see that world: full throttle runs
    // into the car, the expert brakes for it.
    let prediction = env.predict_ego([0.0, 1.0], 20);
    assert!(prediction.collision_with_vehicle, "{prediction:?}");
    let action = Expert::default().policy(&env);
    assert!(action.mean.iter().all(|m| m.is_finite()));
    assert!(action.mean[1] < 0.0, "{action:?}");
    let verdict = SimulatedHuman::default().judge(&env, [0.0, 1.0]);
    assert!(verdict.decision.takeover, "{verdict:?}");
    // The observation is that of the pose: the lidar sees the car 10 m ahead.
    assert!(
        env.lidar().fractions[0] < 0.2,
        "{}",
        env.lidar().fractions[0]
    );
}

#[test]
fn place_world_refuses_an_unknown_lane_or_nan_and_changes_nothing() {
    let mut env = hand_made_env();
    let before = env.ego();
    let ego = json!({"position": [30.0, -W], "heading": 0.0, "velocity": [5.0, 0.0],
                     "yaw_rate": 0.0, "steering": 0.0, "last_action": [0.0, 0.0]});
    let cars = json!([
        car_on("a", "b", 1, Vec2::new(40.0, -W), 0.0, 5.0),
        car_on("b", "x", 0, Vec2::new(40.0, 0.0), 0.0, 5.0)
    ]);
    let err = env
        .place_world(&world(ego.clone(), cars, json!([])))
        .unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("traffic[1]") && text.contains("\"x\""),
        "{text}"
    );
    let cars = json!([car_on("a", "b", 5, Vec2::new(40.0, -W), 0.0, 5.0)]);
    let err = env
        .place_world(&world(ego.clone(), cars, json!([])))
        .unwrap_err();
    assert!(
        matches!(
            err,
            SimError::ScenarioFile(ScenarioFileError::NoLane { lane: 5, .. })
        ),
        "{err}"
    );
    let mut snap = world(ego, json!([]), json!([]));
    snap.ego.steering = f64::NAN;
    let err = env.place_world(&snap).unwrap_err();
    assert!(err.to_string().contains("ego.steering"), "{err}");
    assert_eq!(env.ego(), before);
    assert_eq!(env.traffic().len(), 1);
    assert_eq!(env.objects().len(), 1);
    // A generated env has no scenario to place a snapshot in.
    let mut native = Env::generated(EnvConfig::default()).unwrap();
    snap.ego.steering = 0.0;
    assert_eq!(native.place_world(&snap), Err(SimError::NotAScenario));
}

#[test]
fn a_car_reported_on_a_lane_it_has_left_goes_on_the_lane_under_it() {
    // MetaDrive's traffic names the lane it last localised on (5.3 m off on a roundabout):
    // the car is placed where it is, on the lane under it pointing its way.
    let mut env = hand_made_env();
    let ego = json!({"position": [10.0, -W], "heading": 0.0, "velocity": [5.0, 0.0],
                     "yaw_rate": 0.0, "steering": 0.0, "last_action": [0.0, 0.0]});
    let cars = json!([car_on("c", "d", 1, Vec2::new(40.0, 0.0), 0.0, 5.0)]);
    env.place_world(&world(ego.clone(), cars, json!([])))
        .unwrap();
    let car = env.traffic()[0];
    let ab = env
        .map()
        .network
        .road_between(NodeId(0), NodeId(1))
        .unwrap();
    assert_eq!((car.lane.road, car.lane.index), (ab, 0), "{car:?}");
    // One physics step (0.02 s at 5 m/s) further on: MetaDrive reports its poses that late.
    assert!(
        (car.longitudinal - 40.1).abs() < 1e-9 && car.lateral.abs() < 1e-9,
        "{car:?}"
    );
    // Far from every lane it is refused, naming the lane it claimed.
    let cars = json!([car_on("c", "d", 1, Vec2::new(40.0, -60.0), 0.0, 5.0)]);
    let err = env.place_world(&world(ego, cars, json!([]))).unwrap_err();
    assert!(err.to_string().contains("on no lane"), "{err}");
}

// ---- MetaDrive's scenario 1003 (when the exporter's fixture is present) ----

fn metadrive_1003() -> Option<ScenarioFile> {
    fixture("metadrive-scenario-1003.json").map(|t| ScenarioFile::from_json(&t).unwrap())
}

#[test]
fn every_metadrive_lane_is_rebuilt_within_tolerance() {
    let Some(file) = metadrive_1003() else {
        return;
    };
    let (map, report) = file.to_map().unwrap();
    eprintln!("scenario 1003: {report}");
    let lanes: usize = file.roads.iter().map(|r| r.lanes.len()).sum();
    assert_eq!(report.lanes_checked, lanes);
    assert!(report.samples_checked >= 3 * lanes);
    assert!(report.max_position_gap <= SAMPLE_POSITION_TOLERANCE);
    assert!(report.max_heading_gap <= SAMPLE_HEADING_TOLERANCE);
    assert_eq!(map.route.len(), file.route.len() - 1);
    assert_eq!(map.network.roads.len(), file.roads.len());
    // Consecutive route roads are connected lane to lane (the expert follows successors).
    for pair in map.route.windows(2) {
        let connected = (0..map.network.road(pair[0]).unwrap().lanes.len()).any(|i| {
            map.lane_successors(hdsac_sim::map::LaneId {
                road: pair[0],
                index: u16::try_from(i).unwrap(),
            })
            .iter()
            .any(|l| l.road == pair[1])
        });
        assert!(connected, "route roads {pair:?} do not connect");
    }
}

/// MetaDrive's frame is the native one shifted by y + 8.75 m (measured:
/// docs/experiments/metadrive-conformance.md): the loaded first block is the native
/// generator's first block moved by that much, lane by lane, lines included.
#[test]
fn the_loaded_first_block_is_the_native_one_shifted_by_8_75() {
    let Some(file) = metadrive_1003() else {
        return;
    };
    let (loaded, _) = file.to_map().unwrap();
    let native = Map::generate(1003, &MapConfig::default()).unwrap();
    let shift = Vec2::new(0.0, 8.75);
    let roads = |m: &Map| -> Vec<Vec<Lane>> {
        m.blocks[0]
            .roads
            .iter()
            .map(|&r| m.network.road(r).unwrap().lanes.clone())
            .collect()
    };
    let (want, got) = (roads(&native), roads(&loaded));
    assert_eq!(want.len(), got.len(), "roads in the first block");
    for lanes in &want {
        let (a0, _) = lanes[0].endpoints();
        let twin = got
            .iter()
            .find(|g| (g[0].endpoints().0 - (a0 + shift)).norm() < 1e-6)
            .unwrap_or_else(|| panic!("no loaded road starts at {:?}", a0 + shift));
        assert_eq!(twin.len(), lanes.len());
        for (i, (n, l)) in lanes.iter().zip(twin).enumerate() {
            let ((na, nb), (la, lb)) = (n.endpoints(), l.endpoints());
            assert!(
                (na + shift - la).norm() < 1e-6 && (nb + shift - lb).norm() < 1e-6,
                "lane {i}: native {na:?}..{nb:?}, loaded {la:?}..{lb:?}"
            );
            assert!(wrap_angle(n.heading_at(0.0) - l.heading_at(0.0)).abs() < 1e-9);
            assert_eq!(
                (n.line_left, n.line_right),
                (l.line_left, l.line_right),
                "lane {i} lines"
            );
            assert!((n.width - l.width).abs() < 1e-9);
        }
    }
}

#[test]
fn the_native_expert_drives_metadrive_scenario_1003_to_its_destination() {
    let Some(file) = metadrive_1003() else {
        return;
    };
    let (mut env, report) = Env::from_scenario(EnvConfig::default(), &file).unwrap();
    eprintln!("scenario 1003: {report}");
    let (arrived, cost, steps) = drive_expert(&mut env);
    eprintln!(
        "expert on MetaDrive's 1003: arrived {arrived}, cost {cost}, {steps} steps, route \
         completion {:.3}",
        env.info().route_completion
    );
    assert!(arrived, "{:?}", env.info());
    assert!(cost <= 1.0, "cost {cost}");
}

#[test]
fn place_world_with_metadrives_snapshot_puts_the_ego_there() {
    let (Some(file), Some(text)) = (metadrive_1003(), fixture("metadrive-world-1003.json")) else {
        return;
    };
    let snap = WorldSnapshot::from_json(&text).unwrap();
    let (mut env, _) = Env::from_scenario(EnvConfig::default(), &file).unwrap();
    env.place_world(&snap).unwrap();
    let ego = env.ego();
    let [x, y] = snap.ego.position;
    assert!((ego.state.position - Vec2::new(x, y)).norm() < 1e-9);
    assert!(wrap_angle(ego.state.heading - snap.ego.heading).abs() < 1e-9);
    let v = Vec2::new(snap.ego.velocity[0], snap.ego.velocity[1]);
    assert!((ego.state.speed() - v.norm()).abs() < 1e-3 + 1e-9 * v.norm());
    assert!(
        ego.lane.is_some(),
        "the ego is on a lane of MetaDrive's network"
    );
    assert_eq!(env.traffic().len(), snap.traffic.len());
    assert_eq!(env.objects().len(), snap.objects.len());
    let action = Expert::default().policy(&env);
    eprintln!("expert at MetaDrive's step {}: {action:?}", snap.step);
    assert!(action.mean.iter().chain(&action.std).all(|v| v.is_finite()));
    let verdict = SimulatedHuman::default().judge(&env, [0.0, 0.0]);
    assert!(verdict.a_h.iter().all(|v| v.is_finite()));
}
