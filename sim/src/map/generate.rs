//! The procedural map generator (MetaDrive's `BIG`, Block Incremental Generation): a first block,
//! then blocks of random type and parameters, each attached at the previous block's exit socket;
//! a candidate that overlaps the road already built is discarded and resampled, and after too
//! many failures in a row the previous block is discarded too (backtracking).

use super::accidents::place_accidents;
use super::blocks::{
    BlockParams, BlockPlan, Builder, Nodes, Socket, build_block, first_block, lane_boxes,
};
use super::network::{LaneId, RoadId, RoadNetwork};
use super::{BlockInfo, BlockKind, Map, MapConfig, MapError};
use crate::geom::{OrientedBox, Vec2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Candidates tried for one block before backtracking.
const TRIES_PER_BLOCK: usize = 20;
/// Candidates tried for the whole map before giving up.
const MAX_ATTEMPTS: usize = 400;
/// Footprint boxes: chord length and the trim at each end (so blocks meeting at a socket do not
/// overlap).
const BOX_STEP: f64 = 4.0;
const BOX_TRIM: f64 = 0.25;

/// MetaDrive's block probabilities (`pg_map` / `BlockType`), without the roundabout (not
/// implemented): its 0.1 is spread over the others in proportion, i.e. each divided by 0.9.
const BLOCK_WEIGHTS: [(BlockKind, f64); 6] = [
    (BlockKind::Curve, 0.3),
    (BlockKind::Straight, 0.1),
    (BlockKind::InRamp, 0.1),
    (BlockKind::OutRamp, 0.1),
    (BlockKind::Intersection, 0.15),
    (BlockKind::TIntersection, 0.15),
];

/// Draws a block type and its parameters (MetaDrive's parameter spaces).
pub(crate) fn sample_params(rng: &mut impl Rng) -> BlockParams {
    let total: f64 = BLOCK_WEIGHTS.iter().map(|(_, p)| p).sum();
    let mut u = rng.random::<f64>() * total;
    let mut kind = BlockKind::Curve;
    for (k, p) in BLOCK_WEIGHTS {
        kind = k;
        if u < p {
            break;
        }
        u -= p;
    }
    match kind {
        BlockKind::Straight => BlockParams::Straight {
            length: rng.random_range(40.0..80.0),
        },
        BlockKind::InRamp => BlockParams::InRamp {
            acc_length: rng.random_range(20.0..40.0),
        },
        BlockKind::OutRamp => BlockParams::OutRamp {
            dec_length: rng.random_range(20.0..40.0),
        },
        BlockKind::Intersection => BlockParams::Intersection {
            missing: None,
            exit: rng.random_range(0..3),
        },
        BlockKind::TIntersection => {
            let missing = rng.random_range(0..3u8);
            // The route takes one of the two exits that exist.
            let others: Vec<u8> = (0..3).filter(|&e| e != missing).collect();
            let exit = others
                .get(rng.random_range(0..others.len()))
                .copied()
                .unwrap_or(0);
            BlockParams::Intersection {
                missing: Some(missing),
                exit,
            }
        }
        // Curve (and the unused First/Roundabout arms, which never come out of the table).
        _ => BlockParams::Curve {
            length: rng.random_range(40.0..80.0),
            radius: rng.random_range(25.0..60.0),
            angle: rng.random_range(45.0_f64..135.0).to_radians(),
            left: rng.random::<bool>(),
        },
    }
}

/// Boxes covering one lane, with their axis-aligned bounds for a cheap first test.
#[derive(Clone, Debug)]
pub(crate) struct LaneFootprint {
    lo: Vec2,
    hi: Vec2,
    boxes: Vec<OrientedBox>,
}

pub(crate) fn lane_footprint(lane: &super::Lane) -> LaneFootprint {
    let boxes = lane_boxes(lane, BOX_STEP, BOX_TRIM);
    let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    for c in boxes.iter().flat_map(OrientedBox::corners) {
        lo = Vec2::new(lo.x.min(c.x), lo.y.min(c.y));
        hi = Vec2::new(hi.x.max(c.x), hi.y.max(c.y));
    }
    LaneFootprint { lo, hi, boxes }
}

/// Whether any lane of `a` overlaps any lane of `b`.
pub(crate) fn footprints_overlap(a: &[LaneFootprint], b: &[LaneFootprint]) -> bool {
    a.iter().any(|la| {
        b.iter().any(|lb| {
            la.lo.x <= lb.hi.x
                && lb.lo.x <= la.hi.x
                && la.lo.y <= lb.hi.y
                && lb.lo.y <= la.hi.y
                && la
                    .boxes
                    .iter()
                    .any(|ba| lb.boxes.iter().any(|bb| ba.intersects(bb)))
        })
    })
}

fn plan_footprint(plan: &BlockPlan) -> Vec<LaneFootprint> {
    plan.roads
        .iter()
        .flat_map(|r| r.road.lanes.iter().map(lane_footprint))
        .collect()
}

struct Placed {
    plan: BlockPlan,
    footprint: Vec<LaneFootprint>,
    /// The node allocator before this block, to rewind to when it is discarded.
    nodes_before: Nodes,
}

pub(crate) fn generate(seed: u64, config: &MapConfig) -> Result<Map, MapError> {
    validate(config)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut nodes = Nodes::default();
    if u16::try_from(config.blocks).is_err() {
        return Err(MapError::TooManyBlocks {
            blocks: config.blocks,
        });
    }
    let first = first_block(builder(&mut nodes, config, 0));
    let mut placed = vec![Placed {
        footprint: plan_footprint(&first),
        plan: first,
        nodes_before: Nodes::default(),
    }];
    let mut attempts = 0;
    let mut fails_here = 0;
    while placed.len() <= config.blocks {
        if attempts >= MAX_ATTEMPTS {
            return Err(MapError::NoRoom {
                seed,
                placed: placed.len() - 1,
                wanted: config.blocks,
                attempts,
            });
        }
        attempts += 1;
        let params = sample_params(&mut rng);
        let at: Socket = placed
            .last()
            .map_or_else(|| nodes.socket(Vec2::ZERO, 0.0), |p| p.plan.exit);
        let before = nodes;
        let plan = build_block(builder(&mut nodes, config, placed.len()), at, params);
        let footprint = plan_footprint(&plan);
        let fits = !plan.route.is_empty()
            && placed
                .iter()
                .all(|p| !footprints_overlap(&footprint, &p.footprint));
        if fits {
            placed.push(Placed {
                plan,
                footprint,
                nodes_before: before,
            });
            fails_here = 0;
        } else {
            nodes = before;
            fails_here += 1;
            if fails_here >= TRIES_PER_BLOCK && placed.len() > 1 {
                if let Some(p) = placed.pop() {
                    nodes = p.nodes_before;
                }
                fails_here = 0;
            }
        }
    }
    Ok(materialize(seed, config, placed, &mut rng))
}

fn builder<'a>(nodes: &'a mut Nodes, config: &MapConfig, block: usize) -> Builder<'a> {
    Builder {
        nodes,
        lane_num: config.lane_num,
        lane_width: config.lane_width,
        // Checked against u16 before generation starts.
        block: u16::try_from(block).unwrap_or(u16::MAX),
        roads: Vec::new(),
    }
}

fn validate(config: &MapConfig) -> Result<(), MapError> {
    if config.lane_num == 0 || config.lane_num > 8 {
        return Err(MapError::InvalidConfig {
            field: "lane_num",
            value: config.lane_num as f64,
        });
    }
    if !(config.lane_width.is_finite() && (2.0..=10.0).contains(&config.lane_width)) {
        return Err(MapError::InvalidConfig {
            field: "lane_width",
            value: config.lane_width,
        });
    }
    if !(0.0..=1.0).contains(&config.accident_prob) {
        return Err(MapError::InvalidConfig {
            field: "accident_prob",
            value: config.accident_prob,
        });
    }
    Ok(())
}

fn materialize(seed: u64, config: &MapConfig, placed: Vec<Placed>, rng: &mut ChaCha8Rng) -> Map {
    let mut network = RoadNetwork::new();
    let mut blocks = Vec::new();
    let mut route = Vec::new();
    let mut accident_sites: Vec<(BlockKind, Vec<RoadId>)> = Vec::new();
    for p in placed {
        let mut roads = Vec::new();
        let mut spawn = Vec::new();
        let mut sites = Vec::new();
        let ids: Vec<RoadId> = p
            .plan
            .roads
            .into_iter()
            .map(|r| {
                let id = network.add_road(r.road);
                roads.push(id);
                spawn.extend(
                    r.spawn_lanes
                        .iter()
                        .map(|&index| LaneId { road: id, index }),
                );
                if r.accident_site {
                    sites.push(id);
                }
                id
            })
            .collect();
        route.extend(p.plan.route.iter().filter_map(|&i| ids.get(i).copied()));
        accident_sites.push((p.plan.kind, sites));
        blocks.push(BlockInfo {
            kind: p.plan.kind,
            roads,
            traffic_spawn_lanes: spawn,
        });
    }
    let spawn_road = route.first().copied().unwrap_or(RoadId(0));
    let objects = place_accidents(rng, &network, &accident_sites, config.accident_prob);
    Map {
        seed,
        config: config.clone(),
        network,
        blocks,
        route,
        spawn_lane: LaneId {
            road: spawn_road,
            index: 0,
        },
        spawn_longitudinal: 5.0,
        objects,
    }
}
