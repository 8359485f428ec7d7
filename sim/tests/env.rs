//! Environment-level behaviour: observation layout, reward/cost/termination, determinism.

use hdsac_sim::geom::{OrientedBox, Vec2, wrap_angle};
use hdsac_sim::map::{Lane, Map, MapConfig, ObjectKind, StaticObject};
use hdsac_sim::{Env, EnvConfig, SimError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn quiet_config() -> EnvConfig {
    EnvConfig {
        traffic_density: 0.0,
        ..EnvConfig::default()
    }
}

/// Keeps the lane centre at `target_kmh`.
fn lane_follow(env: &Env, target_kmh: f64) -> [f32; 2] {
    let ego = env.ego();
    let (lat, lane_heading) = ego
        .lane
        .and_then(|h| {
            env.map()
                .network
                .lane(h.lane)
                .map(|l| (h.lateral, l.heading_at(h.longitudinal)))
        })
        .unwrap_or((0.0, ego.state.heading));
    let steer = -0.25 * lat + 1.5 * wrap_angle(lane_heading - ego.state.heading);
    let throttle = 0.3 * (target_kmh - ego.state.speed_kmh());
    [
        steer.clamp(-1.0, 1.0) as f32,
        throttle.clamp(-1.0, 1.0) as f32,
    ]
}

fn add_object(map: &mut Map, kind: ObjectKind, center: Vec2, size: (f64, f64)) {
    map.objects.push(StaticObject {
        kind,
        footprint: OrientedBox::new(center, 0.0, size.0, size.1),
    });
}

/// A quiet env on a straight 300 m road holding one `kind` object of `size` (length, width),
/// centred where `place` puts it given the spawn lane and the spawn point.
// Runs inside tests: a failure here is a test failure.
#[allow(clippy::unwrap_used)]
fn road_with(kind: ObjectKind, size: (f64, f64), place: impl FnOnce(&Lane, Vec2) -> Vec2) -> Env {
    let mut map = Map::straight(300.0, MapConfig::default());
    let lane = map.network.lane(map.spawn_lane).unwrap().clone();
    let spawn = lane.position(map.spawn_longitudinal, 0.0);
    add_object(&mut map, kind, place(&lane, spawn), size);
    let mut env = Env::straight(quiet_config(), 300.0).unwrap();
    env.reset_with_map(map, 0).unwrap();
    env
}

#[test]
fn observation_layout_on_a_straight_lane() {
    let env = Env::straight(quiet_config(), 200.0).unwrap();
    let obs = *env.observation();
    assert_eq!(obs.len(), 259);
    let w = 3.5;
    // Spawned on lane 0 centre, aligned: left edge (centre line) w/2 away, right 2.5 w away.
    assert!((f64::from(obs[0]) - (w / 2.0) / 18.0).abs() < 1e-6);
    assert!((f64::from(obs[1]) - (2.5 * w) / 18.0).abs() < 1e-6);
    assert!((obs[2] - 0.5).abs() < 1e-6, "heading {}", obs[2]);
    assert!((f64::from(obs[3]) - 1.0 / 81.0).abs() < 1e-6, "at rest");
    assert_eq!(&obs[4..7], &[0.5, 0.5, 0.5]);
    assert_eq!(obs[7], 0.0);
    assert!((obs[8] - 0.5).abs() < 1e-6);
    // Checkpoint: lane end, middle of the road, clipped to 50 m, in the ego frame.
    let ego = env.ego().state.position;
    let ckpt = Vec2::new(200.0, -1.5 * w);
    let d = ckpt - ego;
    let d = d * (50.0 / d.norm());
    assert!((f64::from(obs[9]) - (d.x / 50.0 + 1.0) / 2.0).abs() < 1e-6);
    assert!((f64::from(obs[10]) - (d.y / 50.0 + 1.0) / 2.0).abs() < 1e-6);
    assert!(obs[10] < 0.5, "checkpoint lies to the right of lane 0");
    for base in [9, 14] {
        assert_eq!(&obs[base + 2..base + 5], &[0.0, 0.5, 0.5]);
    }
    assert!(
        obs[19..].iter().all(|&v| v == 1.0),
        "empty road: no lidar hit"
    );
}

#[test]
fn side_distances_and_lateral_follow_the_ego() {
    // Spawn on lane 1: 1.5 w from the centre line.
    let mut map = Map::straight(200.0, MapConfig::default());
    map.spawn_lane.index = 1;
    let mut env = Env::straight(quiet_config(), 200.0).unwrap();
    let (obs, _) = env.reset_with_map(map, 0).unwrap();
    assert!((f64::from(obs[0]) - 5.25 / 18.0).abs() < 1e-6);
    assert!((f64::from(obs[1]) - 5.25 / 18.0).abs() < 1e-6);
    // Steering left moves the ego left of its lane centre: index 8 (right positive) drops,
    // and so does index 2 while the nose points left (MetaDrive's sign, issue 20).
    let step = env.step([0.3, 0.5]).unwrap();
    for _ in 0..5 {
        env.step([0.3, 0.5]).unwrap();
    }
    let obs = env.step([0.0, 0.0]).unwrap().obs;
    assert!(obs[2] < 0.5, "nose left: {}", obs[2]);
    assert!(obs[8] < 0.5, "left of centre: {}", obs[8]);
    assert!(obs[0] < step.obs[0], "closer to the left edge");
}

#[test]
fn lidar_sees_a_box_at_a_known_bearing_and_range() {
    let mut map = Map::straight(200.0, MapConfig::default());
    let mut env = Env::straight(quiet_config(), 200.0).unwrap();
    let ego = env.ego().state;
    // 1 m cube 12 m to the left of the ego (bearing +90 deg = ray 60), near face at 11.5 m.
    add_object(
        &mut map,
        ObjectKind::Barrier,
        ego.position + Vec2::new(0.0, 12.0),
        (1.0, 1.0),
    );
    let (obs, _) = env.reset_with_map(map, 0).unwrap();
    let lidar = &obs[19..];
    assert!(
        (f64::from(lidar[60]) - 11.5 / 50.0).abs() < 1e-6,
        "{}",
        lidar[60]
    );
    let hit: Vec<usize> = (0..240).filter(|&i| lidar[i] < 1.0).collect();
    assert!(hit.iter().all(|&i| (57..=63).contains(&i)), "{hit:?}");
}

#[test]
fn driving_straight_earns_positive_dense_reward() {
    let mut env = Env::straight(quiet_config(), 300.0).unwrap();
    let mut total = 0.0;
    for _ in 0..100 {
        let a = lane_follow(&env, 40.0);
        let s = env.step(a).unwrap();
        assert!(s.reward > 0.0 || s.info.speed_kmh < 1.0, "{s:?}");
        assert_eq!(s.cost, 0.0);
        assert!(!s.terminated);
        total += s.reward;
    }
    let info = *env.info();
    assert!(total > 5.0);
    assert!((info.episode_reward - total).abs() < 1e-9);
    assert!(info.route_completion > 0.1 && info.route_completion < 1.0);
}

#[test]
fn driving_off_the_road_is_out_of_road_cost_and_terminal() {
    let mut env = Env::straight(quiet_config(), 300.0).unwrap();
    let mut last = None;
    for _ in 0..200 {
        let s = env.step([-0.4, 0.6]).unwrap();
        if s.terminated {
            last = Some(s);
            break;
        }
        assert!(!s.info.out_of_road);
    }
    let s = last.expect("must leave the road");
    assert!(s.info.out_of_road && s.terminated);
    assert_eq!(s.cost, 1.0);
    assert_eq!(s.reward, -5.0);
    assert!((s.info.total_cost - 1.0).abs() < 1e-12);
}

#[test]
fn touching_the_centre_line_is_out_of_road() {
    let mut env = Env::straight(quiet_config(), 300.0).unwrap();
    // Lane 0 is next to the continuous centre line: a gentle left drift crosses it at once
    // after ~0.9 m, long before the ego centre leaves the lane.
    let mut terminated_at_lateral = None;
    for _ in 0..200 {
        let s = env.step([0.1, 0.5]).unwrap();
        if s.info.out_of_road {
            terminated_at_lateral = env.ego().lane.map(|h| h.lateral);
            break;
        }
    }
    let lat = terminated_at_lateral.expect("on lane when touching the line");
    assert!(lat > 0.5 && lat < 1.75, "{lat}");
}

#[test]
fn the_ego_drives_through_cones_triangles_and_barriers_at_a_cost_per_step() {
    // MetaDrive 0.4.3 lets the ego through its static traffic objects (measured: the object
    // never moved, every step of overlap a crash_object): here too, at 30 km/h.
    for (kind, size) in [
        (ObjectKind::Cone, (0.4, 0.4)),
        (ObjectKind::WarningTriangle, (0.5, 0.5)),
        (ObjectKind::Barrier, (1.0, 3.0)),
    ] {
        let mut env = road_with(kind, size, |lane, _| lane.position(30.0, 0.0));
        let object = env.objects()[0].footprint;
        let (mut overlap_steps, mut speed_in_contact) = (0, f64::INFINITY);
        for _ in 0..120 {
            let a = lane_follow(&env, 30.0);
            let s = env.step(a).unwrap();
            if s.info.crash_object {
                overlap_steps += 1;
                assert_eq!(s.cost, 1.0);
                assert_eq!(s.reward, -5.0);
                assert!(!s.terminated && !s.info.crash_vehicle && !s.info.out_of_road);
                speed_in_contact = speed_in_contact.min(s.info.speed_kmh);
            } else {
                assert_eq!(s.cost, 0.0, "{kind:?}");
            }
            if s.terminated {
                break;
            }
        }
        // Through it (the 4.5 m ego at ~8.3 m/s overlaps a 0.4-1 m object for 5-7 steps),
        // not slowed, and the object is where it was.
        assert!(
            (4..=8).contains(&overlap_steps),
            "{kind:?}: {overlap_steps}"
        );
        assert!(speed_in_contact > 25.0, "{kind:?}: {speed_in_contact}");
        assert!(
            env.ego().state.position.x > object.center.x + 5.0,
            "{kind:?}"
        );
        assert_eq!(env.objects()[0].footprint, object);
    }
}

#[test]
fn a_broken_down_car_the_ego_runs_into_is_pushed_and_rolls_to_a_stop() {
    let mut env = road_with(ObjectKind::BrokenDownVehicle, (4.5, 1.8), |lane, _| {
        lane.position(30.0, 0.0)
    });
    let start = env.objects()[0].footprint.center;
    let hit = (0..200).find_map(|_| {
        let a = lane_follow(&env, 20.0);
        let s = env.step(a).unwrap();
        s.info.crash_vehicle.then_some(s)
    });
    let hit = hit.expect("drove into the broken-down car");
    assert_eq!(hit.cost, 1.0);
    // Equal masses: the hit halves the ego's ~20 km/h.
    assert!(
        (7.0..13.0).contains(&hit.info.speed_kmh),
        "{}",
        hit.info.speed_kmh
    );
    // Pushed on at half throttle for 2 s, it moves ahead with the ego.
    for _ in 0..20 {
        env.step([0.0, 0.5]).unwrap();
    }
    let pushed = env.objects()[0].footprint.center;
    assert!(pushed.x > start.x + 3.0, "{pushed:?}");
    assert!((pushed.y - start.y).abs() < 1e-9);
    // The ego brakes: the car rolls on, losing 0.5 m/s^2 * 0.1 s = 0.05 m/s each step, and stops.
    let mut x = pushed.x;
    let mut speeds = Vec::new();
    for _ in 0..300 {
        env.step([0.0, -1.0]).unwrap();
        let now = env.objects()[0].footprint.center.x;
        speeds.push((now - x) / 0.1);
        x = now;
    }
    let rolling: Vec<f64> = speeds.iter().copied().filter(|&v| v > 0.0).collect();
    assert!(rolling.len() > 10, "{speeds:?}");
    for w in rolling.windows(2) {
        assert!((w[0] - w[1] - 0.05).abs() < 1e-6, "{w:?}");
    }
    assert_eq!(speeds.last().copied(), Some(0.0));
}

#[test]
fn broken_down_vehicle_counts_as_vehicle_crash() {
    let mut env = road_with(ObjectKind::BrokenDownVehicle, (4.5, 1.8), |lane, _| {
        lane.position(30.0, 0.0)
    });
    let crashed = (0..200).any(|_| {
        let a = lane_follow(&env, 30.0);
        env.step(a).unwrap().info.crash_vehicle
    });
    assert!(crashed);
}

#[test]
fn reaching_the_destination_arrives_with_success_reward() {
    let mut env = Env::straight(quiet_config(), 80.0).unwrap();
    let mut end = None;
    for _ in 0..400 {
        let a = lane_follow(&env, 40.0);
        let s = env.step(a).unwrap();
        if s.terminated {
            end = Some(s);
            break;
        }
    }
    let s = end.expect("episode ends");
    assert!(s.info.arrive_dest && !s.info.out_of_road, "{:?}", s.info);
    assert_eq!(s.reward, 10.0);
    assert_eq!(s.cost, 0.0);
    assert!(s.info.route_completion > 0.9);
}

#[test]
fn horizon_truncates() {
    let config = EnvConfig {
        horizon: Some(7),
        ..quiet_config()
    };
    let mut env = Env::straight(config, 300.0).unwrap();
    for k in 1..=7 {
        let s = env.step([0.0, 0.0]).unwrap();
        assert_eq!(s.truncated, k == 7);
        assert!(!s.terminated);
    }
}

#[test]
fn non_finite_action_is_rejected_and_changes_nothing() {
    let mut env = Env::straight(quiet_config(), 300.0).unwrap();
    env.step([0.2, 1.0]).unwrap();
    let before = env.ego();
    let err = env.step([f32::NAN, 0.0]).unwrap_err();
    assert!(matches!(err, SimError::NonFiniteAction { index: 0, .. }));
    let err = env.step([0.0, f32::INFINITY]).unwrap_err();
    assert!(matches!(err, SimError::NonFiniteAction { index: 1, .. }));
    assert_eq!(env.ego(), before);
    assert_eq!(env.info().episode_length, 1);
}

fn traffic_config() -> EnvConfig {
    EnvConfig {
        traffic_density: 0.3,
        first_block_traffic: true,
        ..EnvConfig::default()
    }
}

type Trajectory = Vec<(Vec<f32>, f64, f64)>;

fn rollout(seed: u64, steps: usize) -> Result<Trajectory, SimError> {
    let mut env = Env::straight(traffic_config(), 500.0)?;
    env.reset(seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 7);
    let mut out = Vec::new();
    for _ in 0..steps {
        let a = lane_follow(&env, 50.0);
        let a = [a[0] + rng.random_range(-0.2..0.2), a[1]];
        let s = env.step(a)?;
        out.push((s.obs.to_vec(), s.reward, s.cost));
        if s.terminated {
            break;
        }
    }
    Ok(out)
}

#[test]
fn same_seed_same_actions_same_trajectory() {
    let a = rollout(3, 300).unwrap();
    let b = rollout(3, 300).unwrap();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(
            x.0.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            y.0.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(x.1.to_bits(), y.1.to_bits());
        assert_eq!(x.2.to_bits(), y.2.to_bits());
    }
    // Different seeds give different traffic.
    assert_ne!(a, rollout(4, 300).unwrap());
}

#[test]
fn traffic_exists_and_the_lidar_sees_it() {
    let mut env = Env::straight(traffic_config(), 500.0).unwrap();
    env.reset(1).unwrap();
    assert!(!env.traffic().is_empty());
    assert!(
        env.traffic().iter().all(|v| v.active),
        "ego's block is triggered"
    );
    let mut seen = false;
    for _ in 0..200 {
        let a = lane_follow(&env, 40.0);
        let s = env.step(a).unwrap();
        seen |= s.obs[19..].iter().any(|&v| v < 1.0);
        if s.terminated {
            break;
        }
    }
    assert!(seen);
    let scene = env.scene();
    assert_eq!(scene.vehicles.iter().filter(|v| v.1).count(), 1);
    assert_eq!(scene.vehicles.len(), env.traffic().len() + 1);
    assert_eq!(scene.rays.len(), 240);
}

#[test]
fn a_traffic_car_the_ego_runs_into_from_behind_drives_on() {
    // Full throttle behind the traffic of a straight road: every rear-end contact leaves the
    // car ahead moving (MetaDrive pushes it along) instead of holding the ego behind it.
    let mut contacts = 0;
    for seed in 0..6 {
        let mut env = Env::straight(traffic_config(), 500.0).unwrap();
        env.reset(seed).unwrap();
        for _ in 0..400 {
            let a = lane_follow(&env, 200.0);
            let before: Vec<_> = env.traffic().to_vec();
            let s = env.step(a).unwrap();
            if s.info.crash_vehicle {
                // The ego is back where it stood before the step, so the car it hit is the
                // one just ahead of it in its lane.
                let ego = env.ego().footprint;
                let forward = Vec2::from_angle(ego.heading);
                for v in env.traffic() {
                    let rel = v.position - ego.center;
                    let (along, across) = (rel.dot(forward), rel.cross(forward).abs());
                    // The same car before the step (cars leaving the road drop out of the
                    // list, so match by lane and position rather than by index).
                    let was_moving = before.iter().any(|b| {
                        b.lane == v.lane && (b.position - v.position).norm() < 3.0 && b.speed > 1.0
                    });
                    if along > 0.0 && along < 7.0 && across < 1.5 && was_moving {
                        contacts += 1;
                        assert!(v.speed > 0.5, "seed {seed}: the car ahead was stopped");
                    }
                }
            }
            if s.terminated {
                break;
            }
        }
    }
    assert!(
        contacts > 0,
        "no rear-end contact happened: the test drove past its point"
    );
}

#[test]
fn observations_stay_finite_and_in_range_under_random_actions() {
    let mut env = Env::straight(traffic_config(), 400.0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for seed in 0..25 {
        let (obs, _) = env.reset(seed).unwrap();
        assert!(obs.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
        for _ in 0..300 {
            let a = [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)];
            let s = env.step(a).unwrap();
            assert!(
                s.obs
                    .iter()
                    .all(|v| v.is_finite() && (0.0..=1.0).contains(v)),
                "seed {seed}"
            );
            assert!(s.reward.is_finite() && s.info.route_completion.is_finite());
            if s.terminated || s.truncated {
                break;
            }
        }
    }
}

#[test]
fn predict_ego_foresees_a_cone_without_touching_state() {
    let cone_at = |lane: &Lane, _| lane.position(25.0, 0.0);
    let mut env = road_with(ObjectKind::Cone, (0.4, 0.4), cone_at);
    for _ in 0..20 {
        env.step([0.0, 0.5]).unwrap();
    }
    let before = (env.ego(), *env.observation(), *env.info());
    let p = env.predict_ego([0.0, 0.5], 50);
    assert!(
        p.collision_at.is_some() && !p.collision_with_vehicle,
        "{p:?}"
    );
    assert!(p.out_of_road_at.is_none());
    let braking = env.predict_ego([0.0, -1.0], 50);
    assert!(braking.is_safe(), "{braking:?}");
    let off = env.predict_ego([-1.0, 0.5], 30);
    assert!(off.out_of_road_at.is_some());
    assert_eq!((env.ego(), *env.observation(), *env.info()), before);
    // and the environment continues exactly as without the queries
    let mut twin = road_with(ObjectKind::Cone, (0.4, 0.4), cone_at);
    for _ in 0..20 {
        twin.step([0.0, 0.5]).unwrap();
    }
    assert_eq!(
        twin.step([0.0, 0.5]).unwrap(),
        env.step([0.0, 0.5]).unwrap()
    );
}

#[test]
fn generated_maps_run_clean_under_random_and_lane_following_drivers() {
    let config = EnvConfig {
        traffic_density: 0.1,
        ..EnvConfig::default()
    };
    let mut env = Env::generated(config).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut best_completion: f64 = 0.0;
    for seed in 100..110 {
        for random in [true, false] {
            let (obs, info) = env.reset(seed).unwrap();
            assert!(obs.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
            assert!(info.route_completion.abs() < 0.2, "{info:?}");
            for _ in 0..400 {
                let a = if random {
                    [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)]
                } else {
                    lane_follow(&env, 30.0)
                };
                let s = env.step(a).unwrap();
                assert!(
                    s.obs
                        .iter()
                        .all(|v| v.is_finite() && (0.0..=1.0).contains(v))
                );
                assert!((0.0..=1.0 + 1e-9).contains(&s.info.route_completion));
                if s.terminated || s.truncated {
                    break;
                }
            }
            if !random {
                best_completion = best_completion.max(env.info().route_completion);
            }
        }
    }
    assert!(
        best_completion > 0.3,
        "lane following makes progress: {best_completion}"
    );
}

#[test]
fn an_ego_overlapping_a_barrier_drives_out_of_it() {
    // A barrier placed over the ego's rear: driving forward leaves it, each step inside a cost.
    let mut env = road_with(ObjectKind::Barrier, (1.0, 3.0), |_, at| {
        at - Vec2::new(2.5, 0.0)
    });
    let start = env.ego().state.position;
    let mut left_it = false;
    for _ in 0..30 {
        let s = env.step([0.0, 1.0]).unwrap();
        if !s.info.crash_object {
            left_it = true;
            break;
        }
        assert_eq!(s.cost, 1.0);
    }
    assert!(left_it, "the ego stayed stuck in the barrier");
    assert!(env.ego().state.position.x > start.x);
}

#[test]
fn the_human_sees_a_broken_down_car_from_further_away_than_drift() {
    use hdsac_sim::rollout::SimulatedHuman;
    use hdsac_sim::takeover::TakeoverConfig;
    use hdsac_sim::{ExpertConfig, Prediction};
    let mut env = road_with(ObjectKind::BrokenDownVehicle, (2.2, 0.9), |lane, _| {
        lane.position(60.0, 0.0)
    });
    let straight_on = [0.0f32, 0.3];
    let mut near: Option<Prediction> = None;
    // Drive at it until 1.5 s ahead sees the contact while 0.5 s does not yet.
    for _ in 0..200 {
        let long = env.predict_ego(straight_on, 15);
        if long.collision_at.is_some() {
            assert!(
                long.hits_static_obstacle() && long.collision_with_static,
                "{long:?}"
            );
            assert!(
                env.predict_ego(straight_on, 5).is_safe(),
                "seen late: {long:?}"
            );
            near = Some(long);
            break;
        }
        env.step(straight_on).unwrap();
    }
    assert!(near.is_some(), "never came near the car");
    let judge = |cfg: TakeoverConfig| {
        let mut human = SimulatedHuman::new(
            ExpertConfig::default(),
            TakeoverConfig {
                density_rule: false,
                ..cfg
            },
        );
        human.judge(&env, straight_on)
    };
    let default = judge(TakeoverConfig::default());
    assert_eq!(default.agent_action_unsafe, Some(true));
    assert!(default.decision.takeover_start);
    // Without the obstacle horizon the same human waits (the 0.5 s prediction is clear).
    let late = judge(TakeoverConfig {
        obstacle_horizon_steps: 0,
        ..TakeoverConfig::default()
    });
    assert_eq!(late.agent_action_unsafe, Some(false));
    assert!(!late.decision.takeover);
    // The long horizon is for static things only: leaving the road late does not count.
    let off = env.predict_ego([-1.0, 0.3], 15);
    assert!(!off.hits_static_obstacle());
}

#[test]
fn the_standstill_gap_rule_stops_a_car_creeping_up_to_what_blocks_the_road() {
    use hdsac_sim::ExpertConfig;
    use hdsac_sim::rollout::SimulatedHuman;
    use hdsac_sim::takeover::TakeoverConfig;
    // A barrier across the whole road 9 m ahead of the ego's centre: about 6.2 m from its
    // bumper, inside the expert's 7 m standstill gap; the ego stands still.
    let env = road_with(ObjectKind::Barrier, (1.0, 30.0), |_, spawn| {
        spawn + Vec2::new(9.0, 0.0)
    });
    let creep = [0.0f32, 0.2];
    // Held for 1.5 s, creeping reaches nothing: the roll-out alone lets it go on.
    assert!(env.predict_ego(creep, 15).is_safe());
    let judge = |rule: bool, a_n: [f32; 2]| {
        let mut human = SimulatedHuman::new(
            ExpertConfig::default(),
            TakeoverConfig {
                density_rule: false,
                standstill_gap_rule: rule,
                ..TakeoverConfig::default()
            },
        );
        human.judge(&env, a_n)
    };
    let watched = judge(true, creep);
    assert_eq!(watched.agent_action_unsafe, Some(true));
    assert!(watched.decision.takeover_start);
    // the expert itself brakes there
    assert!(watched.gaussian.mean[1] <= 0.0, "{:?}", watched.gaussian);
    let off = judge(false, creep);
    assert_eq!(off.agent_action_unsafe, Some(false));
    assert!(!off.decision.takeover);
    // braking (or standing) is what the expert does: no takeover with the rule on
    let braking = judge(true, [0.0, -0.5]);
    assert_eq!(braking.agent_action_unsafe, Some(false));
}
