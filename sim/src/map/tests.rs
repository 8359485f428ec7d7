//! Properties of generated maps, checked over many seeds.

use super::generate::{footprints_overlap, lane_footprint};
use super::*;
use std::collections::HashSet;
use std::f64::consts::FRAC_PI_2;
use std::sync::OnceLock;

const SEEDS: u64 = 300;

fn maps() -> &'static [Map] {
    static MAPS: OnceLock<Vec<Map>> = OnceLock::new();
    MAPS.get_or_init(|| {
        (0..SEEDS)
            .map(|s| match Map::generate(s, &MapConfig::default()) {
                Ok(m) => m,
                Err(e) => panic!("seed {s}: {e}"),
            })
            .collect()
    })
}

fn lane_ids(map: &Map) -> impl Iterator<Item = LaneId> + '_ {
    map.network.iter_roads().flat_map(|(id, r)| {
        (0..r.lanes.len()).map(move |i| LaneId {
            road: id,
            index: u16::try_from(i).unwrap_or(u16::MAX),
        })
    })
}

#[test]
fn all_seeds_generate_with_every_block_kind() {
    let mut kinds = HashSet::new();
    for m in maps() {
        assert_eq!(m.blocks.len(), MapConfig::default().blocks + 1);
        assert_eq!(m.blocks[0].kind, BlockKind::First);
        kinds.extend(m.blocks.iter().map(|b| b.kind));
    }
    for k in [
        BlockKind::First,
        BlockKind::Straight,
        BlockKind::Curve,
        BlockKind::InRamp,
        BlockKind::OutRamp,
        BlockKind::Intersection,
        BlockKind::TIntersection,
    ] {
        assert!(kinds.contains(&k), "{k:?} never generated");
    }
}

#[test]
fn long_maps_generate() {
    let config = MapConfig {
        blocks: 12,
        ..MapConfig::default()
    };
    for seed in 0..20 {
        let m = Map::generate(seed, &config);
        assert!(m.is_ok(), "seed {seed}: {m:?}");
    }
}

#[test]
fn same_seed_same_map_and_seeds_differ() {
    let config = MapConfig::default();
    let a = Map::generate(42, &config).unwrap();
    let b = Map::generate(42, &config).unwrap();
    assert_eq!(a.network.roads, b.network.roads);
    assert_eq!(a.blocks, b.blocks);
    assert_eq!(a.route, b.route);
    assert_eq!(a.objects, b.objects);
    let c = Map::generate(43, &config).unwrap();
    assert_ne!(a.network.roads, c.network.roads);
}

#[test]
fn invalid_configs_are_rejected() {
    let bad = [
        MapConfig {
            lane_num: 0,
            ..MapConfig::default()
        },
        MapConfig {
            lane_width: f64::NAN,
            ..MapConfig::default()
        },
        MapConfig {
            accident_prob: 1.5,
            ..MapConfig::default()
        },
    ];
    for c in bad {
        assert!(matches!(
            Map::generate(0, &c),
            Err(MapError::InvalidConfig { .. })
        ));
    }
}

#[test]
fn other_lane_counts_generate() {
    for lane_num in [1, 2, 4] {
        let config = MapConfig {
            lane_num,
            ..MapConfig::default()
        };
        for seed in 0..30 {
            let m = Map::generate(seed, &config).unwrap();
            check_route_connects(&m);
            check_accidents_leave_a_lane(&m);
        }
    }
}

#[test]
fn road_block_indices_are_consistent() {
    for m in maps() {
        let mut seen = HashSet::new();
        for (k, b) in m.blocks.iter().enumerate() {
            for &r in &b.roads {
                assert_eq!(usize::from(m.network.road(r).unwrap().block), k);
                assert!(seen.insert(r), "road {r:?} in two blocks");
            }
            assert!(!b.traffic_spawn_lanes.is_empty(), "{:?}", b.kind);
            for l in &b.traffic_spawn_lanes {
                assert!(b.roads.contains(&l.road));
                assert!(m.network.lane(*l).is_some());
            }
        }
        assert_eq!(seen.len(), m.network.roads.len());
        let spawn = m.network.lane(m.spawn_lane).unwrap();
        assert_eq!(
            m.block_at(spawn.position(m.spawn_longitudinal, 0.0)),
            Some(0)
        );
    }
}

fn check_route_connects(m: &Map) {
    assert!(m.route.len() >= 2);
    assert_eq!(m.spawn_lane.road, m.route[0]);
    for pair in m.route.windows(2) {
        let (a, b) = (
            m.network.road(pair[0]).unwrap(),
            m.network.road(pair[1]).unwrap(),
        );
        assert_eq!(a.to, b.from, "seed {}", m.seed);
        assert!(m.network.next_roads(pair[0]).contains(&pair[1]));
        for i in 0..a.lanes.len().min(b.lanes.len()) {
            let end = a.lanes[i].position(a.lanes[i].length(), 0.0);
            let start = b.lanes[i].position(0.0, 0.0);
            assert!(end.distance(start) < 1e-6, "seed {} lane {i}", m.seed);
            let id = LaneId {
                road: pair[0],
                index: u16::try_from(i).unwrap(),
            };
            assert_eq!(
                m.next_lane_on_route(id),
                Some(LaneId {
                    road: pair[1],
                    index: id.index
                })
            );
        }
    }
    let last = *m.route.last().unwrap();
    assert_eq!(
        m.next_lane_on_route(LaneId {
            road: last,
            index: 0
        }),
        None
    );
}

#[test]
fn route_roads_connect_lane_to_lane() {
    for m in maps() {
        check_route_connects(m);
    }
}

#[test]
fn every_lane_but_dead_ends_has_a_successor() {
    // Dead ends: the ends of the map, unused intersection exits, the end of an acceleration lane
    // and the end of an off-ramp. Everything else must be drivable onwards.
    for m in maps().iter().take(50) {
        let mut dead = 0;
        for id in lane_ids(m) {
            if m.lane_successors(id).is_empty() {
                dead += 1;
            }
        }
        // Upper bound: per block at most 3 stubs x lane_num plus one ramp/extra lane, plus both
        // map ends.
        let bound = m.blocks.len() * (3 * m.config.lane_num + 2) + 2 * m.config.lane_num;
        assert!(
            dead > 0 && dead <= bound,
            "seed {}: {dead} dead ends",
            m.seed
        );
    }
}

#[test]
fn blocks_do_not_overlap() {
    for m in maps() {
        let fps: Vec<Vec<_>> = m
            .blocks
            .iter()
            .map(|b| {
                b.roads
                    .iter()
                    .flat_map(|&r| m.network.road(r).unwrap().lanes.iter().map(lane_footprint))
                    .collect()
            })
            .collect();
        for i in 0..fps.len() {
            for j in i + 1..fps.len() {
                assert!(
                    !footprints_overlap(&fps[i], &fps[j]),
                    "seed {}: blocks {i} and {j} overlap",
                    m.seed
                );
            }
        }
    }
}

#[test]
fn lanes_at_finds_each_lane_on_its_centre_line() {
    for m in maps().iter().take(100) {
        for id in lane_ids(m) {
            let lane = m.network.lane(id).unwrap();
            for f in [0.1, 0.5, 0.9] {
                let p = lane.position(f * lane.length(), 0.0);
                let hits = m.network.lanes_at(p, 0.0);
                assert!(hits.iter().any(|h| h.lane == id), "seed {} {id:?}", m.seed);
            }
        }
    }
}

#[test]
fn route_progress_is_monotone_and_spans_the_route() {
    for m in maps() {
        let total: f64 = m
            .route
            .iter()
            .map(|&r| m.network.road(r).unwrap().lanes[0].length())
            .sum();
        assert!((m.route_length() - total).abs() < 1e-9);
        for index in [0, u16::try_from(m.config.lane_num - 1).unwrap()] {
            let mut lane = Some(LaneId {
                road: m.route[0],
                index,
            });
            let mut last = -1e-9;
            let mut first = None;
            while let Some(id) = lane {
                let l = m.network.lane(id).unwrap();
                let steps = (l.length() / 0.5).ceil() as usize;
                for k in 0..=steps {
                    let p = l.position(l.length() * k as f64 / steps as f64, 0.0);
                    let prog = m.route_progress(p).unwrap();
                    first.get_or_insert(prog);
                    assert!(prog >= last - 1e-6, "seed {}: {prog} after {last}", m.seed);
                    last = prog;
                }
                lane = m.next_lane_on_route(id);
            }
            assert!(first.unwrap().abs() < 1e-6);
            assert!((last - m.route_length()).abs() < 1e-6, "seed {}", m.seed);
        }
        assert_eq!(m.route_progress(Vec2::new(1e5, 1e5)), None);
    }
}

/// At every cross-section of every route road, some lane is free of objects.
fn check_accidents_leave_a_lane(m: &Map) {
    for &r in &m.route {
        let road = m.network.road(r).unwrap();
        let len = road.lanes[0].length();
        let steps = (len / 0.5).ceil() as usize;
        for k in 0..=steps {
            let frac = k as f64 / steps as f64;
            let blocked = road
                .lanes
                .iter()
                .filter(|l| {
                    let s = frac * l.length();
                    // Slightly narrower than the lane: an object spanning its own lane exactly does not
                    // block the neighbours.
                    let probe =
                        OrientedBox::new(l.position(s, 0.0), l.heading_at(s), 0.5, l.width - 0.2);
                    m.objects.iter().any(|o| o.footprint.intersects(&probe))
                })
                .count();
            assert!(blocked < road.lanes.len(), "seed {}: route closed", m.seed);
        }
    }
}

#[test]
fn accidents_never_close_the_route_and_lie_on_lanes() {
    let mut kinds = HashSet::new();
    for m in maps() {
        check_accidents_leave_a_lane(m);
        for o in &m.objects {
            kinds.insert(o.kind);
            let hits = m.network.lanes_at(o.footprint.center, 0.0);
            let hit = hits
                .iter()
                .find(|h| m.route_index(h.lane.road).is_some())
                .unwrap_or_else(|| panic!("seed {}: {o:?} off the route", m.seed));
            let block = &m.blocks[usize::from(m.network.road(hit.lane.road).unwrap().block)];
            assert!(matches!(
                block.kind,
                BlockKind::Straight | BlockKind::Curve | BlockKind::InRamp | BlockKind::OutRamp
            ));
            // Inside the lane's width (a barrier spans it exactly).
            let lane = m.network.lane(hit.lane).unwrap();
            for c in o.footprint.corners() {
                let (_, lat) = lane.local_coordinates(c);
                assert!(
                    lat.abs() <= lane.width / 2.0 + 0.05,
                    "seed {}: {o:?}",
                    m.seed
                );
            }
            // Second half of the lane (a warning triangle stands 10 m behind its vehicle).
            if o.kind != ObjectKind::WarningTriangle {
                assert!(hit.longitudinal >= lane.length() / 2.0 - 1e-9);
            }
            if o.kind == ObjectKind::Cone {
                assert_eq!(
                    usize::from(hit.lane.index),
                    m.network.road(hit.lane.road).unwrap().lanes.len() - 1
                );
            }
        }
    }
    for k in [
        ObjectKind::Cone,
        ObjectKind::WarningTriangle,
        ObjectKind::Barrier,
        ObjectKind::BrokenDownVehicle,
    ] {
        assert!(kinds.contains(&k), "{k:?} never placed");
    }
    // Every broken-down vehicle has its triangle.
    for m in maps() {
        let count = |k| m.objects.iter().filter(|o| o.kind == k).count();
        assert_eq!(
            count(ObjectKind::BrokenDownVehicle),
            count(ObjectKind::WarningTriangle)
        );
    }
}

#[test]
fn accident_probability_is_respected() {
    let none = MapConfig {
        accident_prob: 0.0,
        ..MapConfig::default()
    };
    let all = MapConfig {
        accident_prob: 1.0,
        ..MapConfig::default()
    };
    let mut with_site = 0;
    for seed in 0..50 {
        assert!(Map::generate(seed, &none).unwrap().objects.is_empty());
        let m = Map::generate(seed, &all).unwrap();
        let eligible = m
            .blocks
            .iter()
            .filter(|b| {
                matches!(
                    b.kind,
                    BlockKind::Straight | BlockKind::Curve | BlockKind::InRamp | BlockKind::OutRamp
                )
            })
            .count();
        if eligible > 0 {
            with_site += 1;
            assert!(!m.objects.is_empty(), "seed {seed}");
        }
    }
    assert!(with_site > 10);
}

#[test]
fn intersections_have_turn_lanes_for_the_route() {
    let mut turns = 0;
    for m in maps() {
        for (k, b) in m.blocks.iter().enumerate() {
            if !matches!(b.kind, BlockKind::Intersection | BlockKind::TIntersection) {
                continue;
            }
            let connector = m
                .route
                .iter()
                .copied()
                .find(|&r| usize::from(m.network.road(r).unwrap().block) == k)
                .unwrap();
            let lane = &m.network.road(connector).unwrap().lanes[0];
            assert_eq!(lane.line_left, LineType::None);
            if lane.curvature() != 0.0 {
                turns += 1;
            }
            // A 4-way intersection has 12 connectors + 6 stub roads, a T 6 + 4.
            let expect = if b.kind == BlockKind::Intersection {
                18
            } else {
                10
            };
            assert_eq!(b.roads.len(), expect);
        }
    }
    assert!(turns > 20);
}

#[test]
fn footprint_overlap_detects_crossings_but_not_roads_meeting_end_to_end() {
    let lines = [LineType::Broken; 2];
    let a = Lane::straight(Vec2::new(0.0, 0.0), Vec2::new(40.0, 0.0), 3.5, lines);
    let follows = Lane::straight(Vec2::new(40.0, 0.0), Vec2::new(80.0, 0.0), 3.5, lines);
    let crosses = Lane::straight(Vec2::new(20.0, -20.0), Vec2::new(20.0, 20.0), 3.5, lines);
    // An arc leaving a's end turning left (radius 25, as tight as a curve block gets).
    let bends = Lane::arc(
        Vec2::new(40.0, 25.0),
        25.0,
        -FRAC_PI_2,
        1.5,
        false,
        3.5,
        lines,
    );
    let fp = |l: &Lane| vec![lane_footprint(l)];
    assert!(footprints_overlap(&fp(&a), &fp(&crosses)));
    assert!(!footprints_overlap(&fp(&a), &fp(&follows)));
    assert!(!footprints_overlap(&fp(&a), &fp(&bends)));
}

#[test]
fn generator_rejects_and_resamples_some_candidates() {
    // With many blocks a random walk of blocks runs into itself; the generator must still
    // produce overlap-free maps, which only works if it rejects candidates.
    let config = MapConfig {
        blocks: 12,
        ..MapConfig::default()
    };
    for seed in 0..10 {
        let m = Map::generate(seed, &config).unwrap();
        assert_eq!(m.blocks.len(), 13);
        let fps: Vec<Vec<_>> = m
            .blocks
            .iter()
            .map(|b| {
                b.roads
                    .iter()
                    .flat_map(|&r| m.network.road(r).unwrap().lanes.iter().map(lane_footprint))
                    .collect()
            })
            .collect();
        for i in 0..fps.len() {
            for j in i + 1..fps.len() {
                assert!(
                    !footprints_overlap(&fps[i], &fps[j]),
                    "seed {seed}: {i} {j}"
                );
            }
        }
    }
}
