//! Block geometry: each block type of MetaDrive's PG maps as a plan of roads that attaches at the
//! previous block's exit socket. Plans are plain data so the generator can reject and resample a
//! block (or backtrack) before anything enters the road network.
//!
//! Dimensions follow MetaDrive 0.4.3 (`component/pgblock/*.py`, `component/pg_space.py`):
//! - First: a 10 m entrance road then a 40 m road (`FirstPGBlock`, `ENTRANCE_LENGTH` 10, map
//!   `exit_length` 50).
//! - Straight: one road, 40-80 m.
//! - Curve: an arc (radius 25-60 m, 45-135 deg, left or right) followed by a 40-80 m straight
//!   (`create_bend_straight`).
//! - Ramps: ramp radius 40 m, bend 10 deg, connecting part 20 m, ramp straight 15 m,
//!   acceleration/deceleration part 20-40 m (+ one lane width), socket part 20 m.
//! - Intersections: corner radius 10 m (the outermost lane's right-turn radius), exit roads 35 m,
//!   so the square's half-size is `10 + (lane_num - 1/2) * lane_width`.

use super::BlockKind;
use super::lane::{Lane, LineType};
use super::network::{NodeId, Road};
use crate::geom::{OrientedBox, Vec2, wrap_angle};
use std::f64::consts::{FRAC_PI_2, PI};

pub(crate) const FIRST_ENTRANCE_LEN: f64 = 10.0;
pub(crate) const FIRST_MAIN_LEN: f64 = 40.0;
pub(crate) const RAMP_RADIUS: f64 = 40.0;
pub(crate) const RAMP_ANGLE_DEG: f64 = 10.0;
pub(crate) const RAMP_CONNECT_LEN: f64 = 20.0;
pub(crate) const RAMP_LEN: f64 = 15.0;
pub(crate) const RAMP_EXTRA_PART: f64 = 10.0;
pub(crate) const RAMP_SOCKET_LEN: f64 = 20.0;
pub(crate) const OUT_RAMP_EXTRA_LEN: f64 = 15.0;
pub(crate) const INTERSECTION_RADIUS: f64 = 10.0;
pub(crate) const INTERSECTION_EXIT_LEN: f64 = 35.0;
/// MetaDrive's ramp speed limit (12 m/s).
const RAMP_SPEED_LIMIT_KMH: f64 = 43.2;

/// Where a block joins the next: a point on the centre line, the heading leaving the block, and
/// the two graph nodes there. `fwd` is the node of traffic moving along `heading`, `rev` that
/// of traffic moving against it (MetaDrive gives the two directions distinct nodes too, so a road
/// never has the road straight back as a successor).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Socket {
    pub pos: Vec2,
    pub heading: f64,
    pub fwd: NodeId,
    pub rev: NodeId,
}

/// A centre-line piece.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Seg {
    Straight(f64),
    Arc { radius: f64, angle: f64, left: bool },
}

impl Seg {
    /// Pose at the end of the piece, starting from (`p`, `h`).
    fn end(self, p: Vec2, h: f64) -> (Vec2, f64) {
        match self {
            Self::Straight(len) => (p + Vec2::from_angle(h) * len, h),
            Self::Arc {
                radius,
                angle,
                left,
            } => {
                let sgn = if left { 1.0 } else { -1.0 };
                let c = p + Vec2::from_angle(h).perp() * (sgn * radius);
                let end = c + (p - c).rotate(sgn * angle);
                (end, wrap_angle(h + sgn * angle))
            }
        }
    }

    fn reversed(self) -> Self {
        match self {
            Self::Straight(_) => self,
            Self::Arc {
                radius,
                angle,
                left,
            } => Self::Arc {
                radius,
                angle,
                left: !left,
            },
        }
    }

    /// The lane whose centre runs `lat` metres to the left of this piece started at (`p`, `h`).
    fn lane(self, p: Vec2, h: f64, lat: f64, width: f64, lines: [LineType; 2]) -> Lane {
        let left_dir = Vec2::from_angle(h).perp();
        match self {
            Self::Straight(len) => {
                let a = p + left_dir * lat;
                Lane::straight(a, a + Vec2::from_angle(h) * len, width, lines)
            }
            Self::Arc {
                radius,
                angle,
                left,
            } => {
                if left {
                    let c = p + left_dir * radius;
                    Lane::arc(c, radius - lat, h - FRAC_PI_2, angle, false, width, lines)
                } else {
                    let c = p - left_dir * radius;
                    Lane::arc(c, radius + lat, h + FRAC_PI_2, angle, true, width, lines)
                }
            }
        }
    }
}

/// The standard painted lines of lane `i` of `n`: continuous centre line, broken lines between
/// lanes, the road edge (sidewalk) outside the last lane.
pub(crate) fn standard_lines(i: usize, n: usize) -> [LineType; 2] {
    let left = if i == 0 {
        LineType::Continuous
    } else {
        LineType::Broken
    };
    let right = if i + 1 == n {
        LineType::Side
    } else {
        LineType::Broken
    };
    [left, right]
}

/// Lateral offset (left positive) of lane `i`'s centre from the centre line.
fn lane_offset(i: usize, w: f64) -> f64 {
    -(w / 2.0 + w * i as f64)
}

/// A road of a plan, with what the generator needs to know about it.
#[derive(Clone, Debug)]
pub(crate) struct PlanRoad {
    pub road: Road,
    /// Traffic of this block may spawn on these lane indices.
    pub spawn_lanes: Vec<u16>,
    /// An accident scene may be placed on this road (a main road in the route direction).
    pub accident_site: bool,
}

/// A block before it enters the network.
#[derive(Clone, Debug)]
pub(crate) struct BlockPlan {
    pub kind: BlockKind,
    pub roads: Vec<PlanRoad>,
    /// Indices into `roads` of the route through this block, in driving order.
    pub route: Vec<usize>,
    /// Where the next block attaches.
    pub exit: Socket,
}

/// Allocates graph nodes; the generator rewinds it when a block is discarded.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Nodes {
    pub next: u32,
}

impl Nodes {
    fn node(&mut self) -> NodeId {
        let n = NodeId(self.next);
        self.next = self.next.saturating_add(1);
        n
    }

    pub fn socket(&mut self, pos: Vec2, heading: f64) -> Socket {
        Socket {
            pos,
            heading,
            fwd: self.node(),
            rev: self.node(),
        }
    }
}

/// Builds the roads of one block.
#[derive(Debug)]
pub(crate) struct Builder<'a> {
    pub nodes: &'a mut Nodes,
    pub lane_num: usize,
    pub lane_width: f64,
    pub block: u16,
    pub roads: Vec<PlanRoad>,
}

/// What kind of two-way road to build.
#[derive(Clone, Copy, Debug)]
struct TwoWay {
    /// Lanes in the socket's heading direction (an acceleration/deceleration lane adds one).
    fwd_lanes: usize,
    /// Lanes of the other direction.
    rev_lanes: usize,
    /// Lines of every lane are [`LineType::None`] (inside intersections).
    no_lines: bool,
}

impl Builder<'_> {
    /// Two-way road from `a` along `seg`: returns the far socket and the indices of the forward
    /// and reverse roads.
    fn two_way(
        &mut self,
        a: Socket,
        seg: Seg,
        spec: TwoWay,
        spawn: bool,
    ) -> (Socket, usize, usize) {
        let (end, end_h) = seg.end(a.pos, a.heading);
        let b = self.nodes.socket(end, end_h);
        let w = self.lane_width;
        let lines = |i: usize, n: usize| {
            if spec.no_lines {
                [LineType::None; 2]
            } else {
                standard_lines(i, n)
            }
        };
        let fwd_lanes = (0..spec.fwd_lanes)
            .map(|i| {
                seg.lane(
                    a.pos,
                    a.heading,
                    lane_offset(i, w),
                    w,
                    lines(i, spec.fwd_lanes),
                )
            })
            .collect();
        let rev_seg = seg.reversed();
        let rev_h = wrap_angle(end_h + PI);
        let rev_lanes = (0..spec.rev_lanes)
            .map(|i| rev_seg.lane(end, rev_h, lane_offset(i, w), w, lines(i, spec.rev_lanes)))
            .collect();
        // Traffic never spawns on an extra (acceleration/deceleration) lane: it ends or leaves.
        let main = self.lane_num.min(spec.fwd_lanes).min(spec.rev_lanes);
        let spawn_lanes = |count: usize| -> Vec<u16> {
            if spawn {
                (0..count.min(main))
                    .map(|i| u16::try_from(i).unwrap_or(u16::MAX))
                    .collect()
            } else {
                Vec::new()
            }
        };
        let f = self.push(a.fwd, b.fwd, fwd_lanes, spawn_lanes(spec.fwd_lanes));
        let r = self.push(b.rev, a.rev, rev_lanes, spawn_lanes(spec.rev_lanes));
        (b, f, r)
    }

    fn push(&mut self, from: NodeId, to: NodeId, lanes: Vec<Lane>, spawn_lanes: Vec<u16>) -> usize {
        self.roads.push(PlanRoad {
            road: Road {
                from,
                to,
                lanes,
                block: self.block,
            },
            spawn_lanes,
            accident_site: false,
        });
        self.roads.len() - 1
    }

    fn plain(&self) -> TwoWay {
        TwoWay {
            fwd_lanes: self.lane_num,
            rev_lanes: self.lane_num,
            no_lines: false,
        }
    }

    /// A one-way, one-lane chain of pieces (a ramp) from `start` (pose), first node `from`, last
    /// node `to` (fresh nodes in between and, if `to` is `None`, at the end).
    fn one_way_chain(&mut self, p: Vec2, h: f64, segs: &[Seg], from: NodeId, to: Option<NodeId>) {
        let w = self.lane_width;
        let (mut p, mut h, mut node) = (p, h, from);
        for (k, seg) in segs.iter().enumerate() {
            let next = match to {
                Some(t) if k + 1 == segs.len() => t,
                _ => self.nodes.node(),
            };
            let mut lane = seg.lane(p, h, 0.0, w, [LineType::Continuous, LineType::Side]);
            lane.speed_limit_kmh = RAMP_SPEED_LIMIT_KMH;
            self.push(node, next, vec![lane], Vec::new());
            (p, h) = seg.end(p, h);
            node = next;
        }
    }

    fn mark_accident_site(&mut self, idx: usize) {
        if let Some(r) = self.roads.get_mut(idx) {
            r.accident_site = true;
        }
    }

    fn finish(self, kind: BlockKind, route: Vec<usize>, exit: Socket) -> BlockPlan {
        BlockPlan {
            kind,
            roads: self.roads,
            route,
            exit,
        }
    }
}

/// Parameters drawn for one block (MetaDrive's parameter spaces).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum BlockParams {
    Straight {
        length: f64,
    },
    Curve {
        length: f64,
        radius: f64,
        angle: f64,
        left: bool,
    },
    InRamp {
        acc_length: f64,
    },
    OutRamp {
        dec_length: f64,
    },
    /// `missing`: for a T intersection, which exit is absent (0 right, 1 straight, 2 left).
    /// `exit`: which exit the route (and the next block) takes, same numbering.
    Intersection {
        missing: Option<u8>,
        exit: u8,
    },
}

impl BlockParams {
    pub fn kind(&self) -> BlockKind {
        match self {
            Self::Straight { .. } => BlockKind::Straight,
            Self::Curve { .. } => BlockKind::Curve,
            Self::InRamp { .. } => BlockKind::InRamp,
            Self::OutRamp { .. } => BlockKind::OutRamp,
            Self::Intersection { missing: None, .. } => BlockKind::Intersection,
            Self::Intersection {
                missing: Some(_), ..
            } => BlockKind::TIntersection,
        }
    }
}

/// The first block, its entrance socket at the origin heading east.
pub(crate) fn first_block(b: Builder<'_>) -> BlockPlan {
    let mut b = b;
    let s0 = b.nodes.socket(Vec2::ZERO, 0.0);
    let spec = b.plain();
    let (s1, entrance, _) = b.two_way(s0, Seg::Straight(FIRST_ENTRANCE_LEN), spec, false);
    let (s2, main, _) = b.two_way(s1, Seg::Straight(FIRST_MAIN_LEN), spec, true);
    b.finish(BlockKind::First, vec![entrance, main], s2)
}

/// One non-first block attached at `at`.
pub(crate) fn build_block(b: Builder<'_>, at: Socket, params: BlockParams) -> BlockPlan {
    let mut b = b;
    let kind = params.kind();
    let spec = b.plain();
    match params {
        BlockParams::Straight { length } => {
            let (exit, f, _) = b.two_way(at, Seg::Straight(length), spec, true);
            b.mark_accident_site(f);
            b.finish(kind, vec![f], exit)
        }
        BlockParams::Curve {
            length,
            radius,
            angle,
            left,
        } => {
            let arc = Seg::Arc {
                radius,
                angle,
                left,
            };
            let (mid, bend, _) = b.two_way(at, arc, spec, true);
            let (exit, straight, _) = b.two_way(mid, Seg::Straight(length), spec, true);
            b.mark_accident_site(bend);
            b.mark_accident_site(straight);
            b.finish(kind, vec![bend, straight], exit)
        }
        BlockParams::InRamp { acc_length } => in_ramp(b, at, acc_length),
        BlockParams::OutRamp { dec_length } => out_ramp(b, at, dec_length),
        BlockParams::Intersection { missing, exit } => intersection(b, at, missing, exit),
    }
}

fn ramp_dims() -> (f64, f64) {
    let a = RAMP_ANGLE_DEG.to_radians();
    let longitude = 2.0 * RAMP_RADIUS * a.sin() + RAMP_CONNECT_LEN * a.cos();
    let lateral = 2.0 * RAMP_RADIUS * (1.0 - a.cos()) + RAMP_CONNECT_LEN * a.sin();
    (longitude, lateral)
}

fn bend(left: bool) -> Seg {
    Seg::Arc {
        radius: RAMP_RADIUS,
        angle: RAMP_ANGLE_DEG.to_radians(),
        left,
    }
}

/// On-ramp: a straight main road (`extend`), an acceleration part with one extra lane on the
/// right fed by a one-lane ramp from the right side, and a socket part. The extra lane ends with
/// the acceleration part (no successor): vehicles on it merge left.
fn in_ramp(mut b: Builder<'_>, at: Socket, acc_length: f64) -> BlockPlan {
    let (w, n) = (b.lane_width, b.lane_num);
    let (bend_long, lateral) = ramp_dims();
    let extend_len = bend_long + RAMP_LEN + RAMP_EXTRA_PART;
    let spec = b.plain();
    let (s1, extend, _) = b.two_way(at, Seg::Straight(extend_len), spec, true);
    let acc_spec = TwoWay {
        fwd_lanes: n + 1,
        ..spec
    };
    let (s2, acc, _) = b.two_way(s1, Seg::Straight(acc_length + w), acc_spec, true);
    let (exit, socket_road, _) = b.two_way(s2, Seg::Straight(RAMP_SOCKET_LEN), spec, true);
    // The ramp ends where the extra lane starts, tangent to it.
    let f = Vec2::from_angle(at.heading);
    let join = s1.pos + f.perp() * lane_offset(n, w);
    let start = join - f * (bend_long + RAMP_LEN) - f.perp() * lateral;
    let from = b.nodes.node();
    b.one_way_chain(
        start,
        at.heading,
        &[
            Seg::Straight(RAMP_LEN),
            bend(true),
            Seg::Straight(RAMP_CONNECT_LEN),
            bend(false),
        ],
        from,
        Some(s1.fwd),
    );
    for r in [extend, acc, socket_road] {
        b.mark_accident_site(r);
    }
    b.finish(BlockKind::InRamp, vec![extend, acc, socket_road], exit)
}

/// Off-ramp: a deceleration part with one extra lane on the right, from whose end a one-lane ramp
/// leaves to the right, then a straight main road to the socket. The extra lane starts with the
/// block (no predecessor): vehicles reach it by changing lanes.
fn out_ramp(mut b: Builder<'_>, at: Socket, dec_length: f64) -> BlockPlan {
    let (w, n) = (b.lane_width, b.lane_num);
    let (bend_long, _) = ramp_dims();
    let spec = b.plain();
    let dec_spec = TwoWay {
        fwd_lanes: n + 1,
        ..spec
    };
    let (s1, dec, _) = b.two_way(at, Seg::Straight(dec_length + w), dec_spec, true);
    let extend_len = bend_long + RAMP_LEN + OUT_RAMP_EXTRA_LEN;
    let (exit, extend, _) = b.two_way(s1, Seg::Straight(extend_len), spec, true);
    let f = Vec2::from_angle(at.heading);
    let start = s1.pos + f.perp() * lane_offset(n, w);
    b.one_way_chain(
        start,
        at.heading,
        &[
            bend(false),
            Seg::Straight(RAMP_CONNECT_LEN),
            bend(true),
            Seg::Straight(RAMP_LEN),
        ],
        s1.fwd,
        None,
    );
    b.mark_accident_site(dec);
    b.mark_accident_site(extend);
    b.finish(BlockKind::OutRamp, vec![dec, extend], exit)
}

/// Half the side of an intersection's square: from its centre to each arm's mouth.
pub(crate) fn intersection_half_size(lane_num: usize, lane_width: f64) -> f64 {
    INTERSECTION_RADIUS + (lane_num as f64 - 0.5) * lane_width
}

/// A 4-way (or, with `missing`, T) intersection entered at `at`. Arms: 0 entry, then exits
/// 1 right, 2 straight, 3 left. Every arriving arm connects to every other arm with a full-width
/// connector road (straight through, or a 90-degree arc; lane i to lane i; no painted lines), and
/// every exit has a 35 m two-way stub road. The route takes exit `exit`.
fn intersection(mut b: Builder<'_>, at: Socket, missing: Option<u8>, exit: u8) -> BlockPlan {
    let kind = if missing.is_some() {
        BlockKind::TIntersection
    } else {
        BlockKind::Intersection
    };
    let half = intersection_half_size(b.lane_num, b.lane_width);
    let centre = at.pos + Vec2::from_angle(at.heading) * half;
    // Outward heading of each arm.
    let out = [
        wrap_angle(at.heading + PI),
        wrap_angle(at.heading - FRAC_PI_2),
        at.heading,
        wrap_angle(at.heading + FRAC_PI_2),
    ];
    let present = |k: usize| k == 0 || missing.is_none_or(|m| usize::from(m) + 1 != k);
    // Mouth sockets: heading outward; arm 0 is the entry socket itself (heading inward).
    let mut mouths: [Option<Socket>; 4] = [Some(at), None, None, None];
    for k in 1..4 {
        if present(k) {
            mouths[k] = Some(
                b.nodes
                    .socket(centre + Vec2::from_angle(out[k]) * half, out[k]),
            );
        }
    }
    let arrival = |k: usize, s: &Socket| if k == 0 { s.fwd } else { s.rev };
    let departure = |k: usize, s: &Socket| if k == 0 { s.rev } else { s.fwd };
    let (w, n) = (b.lane_width, b.lane_num);
    let mut connectors = [[None::<usize>; 4]; 4];
    for j in 0..4 {
        for k in 0..4 {
            let (Some(mj), Some(mk)) = (mouths[j], mouths[k]) else {
                continue;
            };
            if j == k {
                continue;
            }
            let in_h = wrap_angle(out[j] + PI);
            let turn = wrap_angle(out[k] - in_h);
            let seg = if turn.abs() < 0.1 {
                Seg::Straight(2.0 * half)
            } else {
                Seg::Arc {
                    radius: half,
                    angle: FRAC_PI_2,
                    left: turn > 0.0,
                }
            };
            let lanes = (0..n)
                .map(|i| seg.lane(mj.pos, in_h, lane_offset(i, w), w, [LineType::None; 2]))
                .collect();
            connectors[j][k] = Some(b.push(arrival(j, &mj), departure(k, &mk), lanes, Vec::new()));
        }
    }
    let spec = b.plain();
    let mut stubs = [None::<(Socket, usize)>; 4];
    for k in 1..4 {
        if let Some(m) = mouths[k] {
            let (end, f, _) = b.two_way(m, Seg::Straight(INTERSECTION_EXIT_LEN), spec, true);
            stubs[k] = Some((end, f));
        }
    }
    let k = usize::from(exit) + 1;
    match (
        connectors[0].get(k).copied().flatten(),
        stubs.get(k).copied().flatten(),
    ) {
        (Some(c), Some((end, stub))) => b.finish(kind, vec![c, stub], end),
        // Unreachable with parameters from `sample_params`; the generator treats an empty
        // route as a failed block and resamples.
        _ => b.finish(kind, Vec::new(), at),
    }
}

/// Boxes covering a lane (chords of at most `step` metres), shortened by `trim` at both ends of
/// each so that roads meeting end to end do not count as overlapping.
pub(crate) fn lane_boxes(lane: &Lane, step: f64, trim: f64) -> Vec<OrientedBox> {
    let len = lane.length();
    let k = (len / step).ceil().max(1.0);
    let ds = len / k;
    let mut out = Vec::new();
    let mut s = 0.0;
    for _ in 0..(k as usize) {
        let a = lane.position(s, 0.0);
        let b = lane.position(s + ds, 0.0);
        let chord = b.distance(a);
        // An arc bulges past its chord by the sagitta.
        let curv = lane.curvature().abs();
        let sag = if curv > 0.0 {
            (1.0 - (ds * curv / 2.0).cos()) / curv
        } else {
            0.0
        };
        out.push(OrientedBox::new(
            (a + b) * 0.5,
            (b - a).angle(),
            (chord - 2.0 * trim).max(0.05),
            lane.width + 2.0 * sag,
        ));
        s += ds;
    }
    out
}
