//! Conformance with the real MetaDrive 0.4.3 (issue 20): every expected value here was measured
//! on `SafeMetaDriveEnv` (bridges/metadrive/conform.py, docs/experiments/metadrive-conformance.md),
//! not read from its source.
//!
//! Frames: MetaDrive's x and y are the native ones shifted by y + 7 m (both y to the left of a
//! driver heading +x, heading counter-clockwise): steering +0.5 from rest raised MetaDrive's y
//! and heading, and moved the ego towards the centre line (index 0 fell).

// Tests: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use hdsac_sim::geom::{OrientedBox, Vec2, wrap_angle};
use hdsac_sim::map::{LaneShape, Map, MapConfig, ObjectKind, StaticObject};
use hdsac_sim::rollout::{Driver, ExpertDriver};
use hdsac_sim::vehicle::EgoState;
use hdsac_sim::{Env, EnvConfig};

fn quiet() -> EnvConfig {
    EnvConfig {
        traffic_density: 0.0,
        ..EnvConfig::default()
    }
}

/// MetaDrive's `random_spawn_lane_index`: the ego's spawn lane on the first road, measured per
/// seed on SafeMetaDriveEnv (the same with or without traffic and accidents, in any reset
/// order, whatever numpy's global seed).
const METADRIVE_SPAWN_LANES: [(u64, u16); 30] = [
    (100, 2),
    (101, 2),
    (102, 0),
    (103, 2),
    (104, 0),
    (105, 0),
    (106, 0),
    (107, 2),
    (108, 0),
    (109, 0),
    (110, 1),
    (111, 2),
    (112, 1),
    (113, 0),
    (114, 1),
    (115, 0),
    (116, 1),
    (117, 0),
    (118, 1),
    (119, 0),
    (1000, 2),
    (1001, 2),
    (1002, 2),
    (1003, 2),
    (1004, 2),
    (1005, 1),
    (1006, 1),
    (1007, 2),
    (1008, 1),
    (1009, 0),
];

#[test]
fn spawn_lane_follows_metadrive_per_seed() {
    let mut env = Env::generated(quiet()).unwrap();
    for (seed, lane) in METADRIVE_SPAWN_LANES {
        env.reset(seed).unwrap();
        let hit = env.ego().lane.unwrap();
        assert_eq!(hit.lane.index, lane, "seed {seed}");
        assert_eq!(hit.lane.road, env.map().route[0], "seed {seed}");
        assert!(hit.lateral.abs() < 1e-9 && (hit.longitudinal - 5.0).abs() < 1e-9);
    }
}

#[test]
fn start_observation_in_lane_2_matches_metadrive() {
    // MetaDrive seed 100 at reset (lane 2, the outer lane), to 3 decimals.
    let mut env = Env::generated(quiet()).unwrap();
    let (obs, _) = env.reset(100).unwrap();
    let want: [(usize, f32); 11] = [
        (0, 0.486),
        (1, 0.097),
        (2, 0.5),
        (3, 0.012),
        (7, 0.0),
        (8, 0.5),
        (9, 0.55),
        (10, 0.535),
        (11, 0.0),
        (14, 0.95),
        (15, 0.535),
    ];
    for (i, v) in want {
        assert!((obs[i] - v).abs() < 1e-3, "index {i}: {} vs {v}", obs[i]);
    }
}

/// 5 steps of `[0, 0.5]`, then 20 of `[steer, 0.5]`: MetaDrive seed 102 (lane 0) ended with
/// heading +-0.5636 rad and index 2 at 0.233 (steer 0.5) / 0.767 (steer -0.5), index 7 at
/// 0.472 both ways, index 8 at 0.09 (steer 0.5) and, after a lane change, 0.133 (steer -0.5).
fn turn(steer: f32) -> (Env, [f32; 259], f64) {
    let mut env = Env::straight(quiet(), 200.0).unwrap();
    let mut last = env.ego().state.heading;
    let mut obs = *env.observation();
    for t in 0..25 {
        last = env.ego().state.heading;
        obs = env
            .step([if t >= 5 { steer } else { 0.0 }, 0.5])
            .unwrap()
            .obs;
    }
    let change = env.ego().state.heading - last;
    (env, obs, change)
}

#[test]
fn heading_feature_falls_when_the_nose_turns_towards_the_centre_line() {
    for steer in [0.5_f32, -0.5] {
        let (env, obs, _) = turn(steer);
        let ego = env.ego();
        // The route's lane (the ego may have crossed onto the opposite road, whose heading is
        // reversed: with MetaDrive's throttle the native ego now turns as far as MetaDrive's).
        let road = env.map().network.road(env.map().route[0]).unwrap();
        let lane = &road.lanes[0];
        let (s_lane, _) = lane.local_coordinates(ego.state.position);
        let rel = wrap_angle(ego.state.heading - lane.heading_at(s_lane));
        // MetaDrive: 0.5 - sin(heading - lane heading) / 2.
        let want = 0.5 - rel.sin() / 2.0;
        assert!(
            (f64::from(obs[2]) - want).abs() < 1e-5,
            "{steer}: {} vs {want}",
            obs[2]
        );
        if steer > 0.0 {
            assert!(rel > 0.3 && obs[2] < 0.4, "nose left: {}", obs[2]);
        } else {
            assert!(rel < -0.3 && obs[2] > 0.6, "nose right: {}", obs[2]);
        }
    }
}

#[test]
fn yaw_rate_feature_is_the_unsigned_heading_change() {
    for steer in [0.5_f32, -0.5] {
        let (_, obs, change) = turn(steer);
        let want = (change.abs() / 0.1).min(1.0);
        assert!(
            (f64::from(obs[7]) - want).abs() < 1e-5,
            "{steer}: {} vs {want}",
            obs[7]
        );
        assert!(obs[7] > 0.3, "{steer}: {}", obs[7]);
    }
}

#[test]
fn lane_lateral_feature_falls_towards_the_centre_line() {
    let (env, obs, _) = turn(0.5);
    let lat = env.ego().lane.unwrap().lateral;
    assert!(lat > 0.0, "the ego moved towards lane 0's left edge: {lat}");
    assert!(obs[8] < 0.4, "{}", obs[8]);
    assert!((f64::from(obs[8]) - (-lat * 2.0 / 4.5 + 1.0) / 2.0).abs() < 1e-5);
}

/// A cone (0.4 m across) at (forward, left) metres from the ego at spawn; MetaDrive's lidar saw
/// it on exactly one ray at 9.80 m (10 m away) or 13.93 m (14.14 m away).
#[test]
fn lidar_ray_order_matches_metadrive() {
    let cases: [((f64, f64), usize, f64); 6] = [
        ((10.0, 0.0), 0, 0.196),
        ((0.0, 10.0), 60, 0.196),
        ((0.0, -10.0), 180, 0.1967),
        ((-10.0, 0.0), 120, 0.1959),
        ((10.0, 10.0), 30, 0.2787),
        ((10.0, -10.0), 210, 0.2789),
    ];
    for ((fwd, left), ray, fraction) in cases {
        let mut map = Map::straight(200.0, MapConfig::default());
        let lane = map.network.lane(map.spawn_lane).unwrap().clone();
        let s0 = map.spawn_longitudinal;
        let h = lane.heading_at(s0);
        let centre = lane.position(s0, 0.0)
            + Vec2::from_angle(h) * fwd
            + Vec2::from_angle(h + std::f64::consts::FRAC_PI_2) * left;
        map.objects.push(StaticObject {
            kind: ObjectKind::Cone,
            footprint: OrientedBox::new(centre, 0.0, 0.4, 0.4),
        });
        let mut env = Env::straight(quiet(), 200.0).unwrap();
        env.reset_with_map(map, 0).unwrap();
        let obs = env.step([0.0, 0.0]).unwrap().obs;
        let lidar = &obs[19..];
        let nearest = (0..240)
            .min_by(|&a, &b| lidar[a].total_cmp(&lidar[b]))
            .unwrap();
        assert_eq!(nearest, ray, "cone at ({fwd}, {left})");
        assert!(
            (f64::from(lidar[ray]) - fraction).abs() < 0.01,
            "cone at ({fwd}, {left}): {} vs {fraction}",
            lidar[ray]
        );
    }
}

/// MetaDrive's bend values of a navigation checkpoint on an arc, measured on seeds 100-105: a
/// lane whose heading rises along it (the way steering +1 turns) gives direction 0.0, one
/// whose heading falls gives 1.0; the angle is unsigned, `(deg / 135 + 1) / 2`, and the radius
/// that of the reference lane over 60 + 3 * 3.5 (seed 100: 60.58 m -> 0.8593).
#[test]
fn curve_direction_feature_matches_metadrive() {
    let mut seen = [false; 2];
    for seed in 0..200_u64 {
        if seen == [true, true] {
            break;
        }
        let map = Map::generate(seed, &quiet().map).unwrap();
        let Some(&road) = map.route.get(2) else {
            continue;
        };
        let lane0 = &map.network.road(road).unwrap().lanes[0];
        let LaneShape::Arc { radius, sweep, .. } = lane0.shape else {
            continue;
        };
        let turn = wrap_angle(lane0.heading_at(lane0.length()) - lane0.heading_at(0.0));
        let rises = turn > 0.0;
        if seen[usize::from(rises)] {
            continue;
        }
        // Drive the expert onto route road 1: the second checkpoint is then road 2's end.
        let mut env = Env::generated(quiet()).unwrap();
        env.reset(seed).unwrap();
        let mut driver = ExpertDriver::default();
        driver.reset(seed);
        let mut obs = *env.observation();
        for _ in 0..200 {
            if env.ego().route_index == 1 {
                break;
            }
            obs = env.step(driver.act(&env)).unwrap().obs;
        }
        assert_eq!(env.ego().route_index, 1, "seed {seed}");
        let want_dir = if rises { 0.0 } else { 1.0 };
        assert_eq!(obs[17], want_dir, "seed {seed}: turn {turn}");
        let want_angle = (sweep.to_degrees() / 135.0 + 1.0) / 2.0;
        assert!(
            (f64::from(obs[18]) - want_angle).abs() < 1e-5,
            "seed {seed}"
        );
        assert!(
            (f64::from(obs[16]) - radius / 70.5).abs() < 1e-5,
            "seed {seed}"
        );
        seen[usize::from(rises)] = true;
    }
    assert_eq!(
        seen,
        [true, true],
        "no generated map with both curve senses"
    );
}

#[test]
fn engine_and_brake_forces_share_one_draw_as_in_metadrive() {
    // MetaDrive seeds 100-109: engine 756.4-840.7 N, brake always engine - 670 (U(750, 850) and
    // U(80, 180) from one uniform).
    let mut env = Env::generated(quiet()).unwrap();
    for seed in 100..110 {
        env.reset(seed).unwrap();
        let p = env.ego().params;
        assert!((750.0..=850.0).contains(&p.engine_force), "seed {seed}");
        assert!(
            // Each rounded to float32 apart, as MetaDrive stores them.
            (p.engine_force - p.brake_force - 670.0).abs() < 1e-4,
            "seed {seed}: {} {}",
            p.engine_force,
            p.brake_force
        );
    }
}

/// MetaDrive's ego forces per seed (`SafeMetaDriveEnv`, the bridge's config: `agent.config`
/// `max_engine_force` / `max_brake_force` after reset, float32), the train and test sets and a
/// few more: the native episode uses exactly these.
#[test]
fn engine_and_brake_forces_are_metadrives_per_seed() {
    let want: [(u64, f64, f64); 33] = [
        (100, 799.2365112304688, 129.2365264892578),
        (101, 756.3597412109375, 86.35974884033203),
        (102, 820.0846557617188, 150.08465576171875),
        (103, 761.7540283203125, 91.75404357910156),
        (104, 811.0761108398438, 141.07614135742188),
        (105, 840.6558227539062, 170.65582275390625),
        (106, 826.9556884765625, 156.95570373535156),
        (107, 838.6826782226562, 168.6826629638672),
        (108, 804.2564697265625, 134.25648498535156),
        (109, 804.6097412109375, 134.6097412109375),
        (110, 792.77490234375, 122.77491760253906),
        (111, 837.465087890625, 167.46510314941406),
        (112, 776.165771484375, 106.1657485961914),
        (113, 784.4618530273438, 114.46182250976562),
        (114, 782.2080078125, 112.20797729492188),
        (115, 799.0716552734375, 129.0716552734375),
        (116, 806.5362548828125, 136.5362548828125),
        (117, 797.4354248046875, 127.43543243408203),
        (118, 799.4427490234375, 129.44271850585938),
        (119, 781.453125, 111.453125),
        (1000, 837.2841796875, 167.28419494628906),
        (1001, 808.9774169921875, 138.97740173339844),
        (1002, 753.5282592773438, 83.52824401855469),
        (1003, 760.7349853515625, 90.73495483398438),
        (1004, 816.2583618164062, 146.2583465576172),
        (1005, 815.1331787109375, 145.1331787109375),
        (1006, 806.875732421875, 136.87576293945312),
        (1007, 835.429931640625, 165.42991638183594),
        (1008, 801.4419555664062, 131.4419708251953),
        (1009, 765.6846923828125, 95.6846694946289),
        (1059, 808.209228515625, 138.20919799804688),
        (150, 845.5631103515625, 175.56309509277344),
        (199, 846.3856201171875, 176.38563537597656),
    ];
    let mut env = Env::generated(quiet()).unwrap();
    for (seed, engine, brake) in want {
        env.reset(seed).unwrap();
        let p = env.ego().params;
        assert_eq!(
            (p.engine_force, p.brake_force),
            (engine, brake),
            "seed {seed}"
        );
        assert_eq!(
            hdsac_sim::env::metadrive_vehicle_forces(seed),
            (engine, brake)
        );
    }
}

/// Driven slowly across the end of the first road (10 m), MetaDrive kept the ego on it, with its
/// checkpoint there, at x = 10.040 and 10.047 m, and had switched to the main road (checkpoint
/// 39.93 m ahead) at 10.068 and 10.074 m (seeds 101 and 102).
#[test]
fn checkpoint_switches_just_past_the_road_end_as_in_metadrive() {
    let mut env = Env::generated(quiet()).unwrap();
    env.reset(102).unwrap();
    let road0 = env.map().route[0];
    let lane = env.map().network.road(road0).unwrap().lanes[0].clone();
    let end = lane.length();
    assert!((end - 10.0).abs() < 1e-9);
    for (past, route_index, fwd) in [(0.04, 0, -0.04), (0.047, 0, -0.047), (0.068, 1, 39.932)] {
        let p = lane.position(end + past, 0.0);
        let state = EgoState::at_rest(p, lane.heading_at(end));
        let obs = *env.place_ego(state, [0.0, 0.0], 0.0).unwrap();
        assert_eq!(env.ego().route_index, route_index, "{past} m past the end");
        let got = (f64::from(obs[9]) * 2.0 - 1.0) * 50.0;
        assert!(
            (got - fwd).abs() < 1e-3,
            "{past} m past the end: {got} vs {fwd}"
        );
    }
}

/// The last step before and the first step out of road of MetaDrive's ego steered at a
/// constant -0.8..0.8 into the centre line (y = 0 here) and the road edge (y = -10.5) from lane
/// 0 (seed 102) and lane 2 (seed 100): x, y (this frame), heading, out of road. MetaDrive ends
/// the episode before the body's corner reaches the line (up to 0.12 m short at a steep
/// heading); the old rule, the body's corner across the line, got 12 of these 48 wrong.
const METADRIVE_OUT_OF_ROAD: [(f64, f64, f64, bool); 48] = [
    (12.5728, -1.2158, 0.1047, false),
    (12.9863, -1.1638, 0.1105, true),
    (9.5449, -1.2947, 0.1256, false),
    (9.8762, -1.2391, 0.1349, true),
    (7.7597, -1.3267, 0.1528, false),
    (8.0159, -1.2656, 0.1674, true),
    (6.8121, -1.3992, 0.1508, false),
    (7.0185, -1.3412, 0.1686, true),
    (6.1933, -1.4022, 0.1684, false),
    (6.3552, -1.3378, 0.1925, true),
    (5.7816, -1.3895, 0.1854, false),
    (5.8996, -1.3187, 0.2159, true),
    (34.3190, -8.5633, -0.4226, false),
    (34.6972, -8.7428, -0.4285, true),
    (24.3013, -8.1753, -0.5738, false),
    (24.6471, -8.4194, -0.5857, true),
    (17.4397, -8.0261, -0.7942, false),
    (17.7130, -8.3541, -0.8180, true),
    (14.1147, -7.6721, -0.9373, false),
    (14.3178, -8.0356, -0.9723, true),
    (10.8018, -7.7564, -1.2303, false),
    (10.8551, -8.1687, -1.2885, true),
    (7.7665, -7.6993, -1.6188, false),
    (7.6300, -8.0264, -1.6962, true),
    (34.1367, -2.0220, 0.4198, false),
    (34.5160, -1.8434, 0.4257, true),
    (24.4939, -2.1889, 0.5804, false),
    (24.8370, -1.9433, 0.5922, true),
    (17.3149, -2.6167, 0.7836, false),
    (17.5867, -2.2974, 0.8070, true),
    (14.2255, -2.6297, 0.9563, false),
    (14.4217, -2.2624, 0.9913, true),
    (10.7639, -2.9439, 1.2017, false),
    (10.8290, -2.5326, 1.2600, true),
    (7.6992, -2.6479, 1.6561, false),
    (7.5512, -2.3279, 1.7332, true),
    (12.3848, -9.2617, -0.1021, false),
    (12.7986, -9.3127, -0.1079, true),
    (9.4302, -9.1870, -0.1224, false),
    (9.7532, -9.2402, -0.1315, true),
    (7.6905, -9.1577, -0.1490, false),
    (7.9403, -9.2163, -0.1632, true),
    (6.9681, -9.1445, -0.1643, false),
    (7.1794, -9.2070, -0.1826, true),
    (6.1637, -9.0868, -0.1641, false),
    (6.3217, -9.1488, -0.1876, true),
    (5.7625, -9.0997, -0.1807, false),
    (5.8779, -9.1682, -0.2104, true),
];

#[test]
fn out_of_road_is_where_metadrive_ends_the_episode() {
    let mut env = Env::generated(quiet()).unwrap();
    env.reset(102).unwrap();
    let mut wrong = Vec::new();
    for (x, y, heading, out) in METADRIVE_OUT_OF_ROAD {
        env.place_ego(EgoState::at_rest(Vec2::new(x, y), heading), [0.0, 0.0], 0.0)
            .unwrap();
        if env.info().out_of_road != out {
            wrong.push((x, y, heading, out));
        }
    }
    assert!(wrong.is_empty(), "{} of 48 wrong: {wrong:?}", wrong.len());
}
