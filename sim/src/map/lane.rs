//! One lane: a straight segment or a circular arc, with MetaDrive's lane API
//! (`position`, `local_coordinates`, `heading_at`) in this crate's frame.
//!
//! Convention: `longitudinal` runs from 0 at the lane start to `length()` at its end;
//! `lateral` is positive to the LEFT of the driving direction (y-left vehicle frame).
//! (MetaDrive's own lateral sign is mirrored by its y-flipped render frame; every quantity the
//! observation derives from it here is defined by side - left/right of the driver - instead.)

use crate::geom::{Vec2, wrap_angle};
use std::f64::consts::PI;

/// The painted line on one side of a lane, as MetaDrive's `PGLineType`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LineType {
    /// No line (e.g. inside intersections).
    None,
    /// Broken white line between lanes of one direction: may be crossed.
    Broken,
    /// Continuous line (centre line or outer line): touching it is out of road.
    Continuous,
    /// Road edge with sidewalk beyond it: touching it is out of road.
    Side,
}

impl LineType {
    /// Whether touching this line counts as leaving the road (MetaDrive's
    /// `on_continuous_line_done` / sidewalk rules).
    #[must_use]
    pub fn is_solid(self) -> bool {
        matches!(self, Self::Continuous | Self::Side)
    }
}

/// The centre-line geometry of a lane.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum LaneShape {
    Straight {
        start: Vec2,
        end: Vec2,
    },
    /// Arc around `center`; `start_phase` is the polar angle of the start point;
    /// `clockwise` is the true geometric turning sense in this frame (true = turning right).
    Arc {
        center: Vec2,
        radius: f64,
        start_phase: f64,
        /// Swept angle in radians, > 0.
        sweep: f64,
        clockwise: bool,
    },
}

/// A lane of the road network.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Lane {
    pub shape: LaneShape,
    pub width: f64,
    /// Line on the left / right side, in the driving direction.
    pub line_left: LineType,
    pub line_right: LineType,
    /// Speed limit in km/h (MetaDrive's lanes carry one; traffic uses it).
    pub speed_limit_kmh: f64,
    length: f64,
}

impl Lane {
    #[must_use]
    pub fn straight(start: Vec2, end: Vec2, width: f64, lines: [LineType; 2]) -> Self {
        Self {
            shape: LaneShape::Straight { start, end },
            width,
            line_left: lines[0],
            line_right: lines[1],
            speed_limit_kmh: 80.0,
            length: start.distance(end),
        }
    }

    /// An arc lane. `radius` is the radius of this lane's centre line.
    #[must_use]
    pub fn arc(
        center: Vec2,
        radius: f64,
        start_phase: f64,
        sweep: f64,
        clockwise: bool,
        width: f64,
        lines: [LineType; 2],
    ) -> Self {
        Self {
            shape: LaneShape::Arc {
                center,
                radius,
                start_phase,
                sweep,
                clockwise,
            },
            width,
            line_left: lines[0],
            line_right: lines[1],
            speed_limit_kmh: 80.0,
            length: radius * sweep,
        }
    }

    #[must_use]
    pub fn length(&self) -> f64 {
        self.length
    }

    /// World position at (`longitudinal`, `lateral`); extrapolates beyond the ends.
    #[must_use]
    pub fn position(&self, longitudinal: f64, lateral: f64) -> Vec2 {
        match self.shape {
            LaneShape::Straight { start, end } => {
                let dir = (end - start).normalized();
                start + dir * longitudinal + dir.perp() * lateral
            }
            LaneShape::Arc {
                center,
                radius,
                start_phase,
                clockwise,
                ..
            } => {
                let d = turn_sign(clockwise);
                let phi = start_phase + d * longitudinal / radius;
                // Left of a counter-clockwise traveller points to the centre.
                center + Vec2::from_angle(phi) * (radius - d * lateral)
            }
        }
    }

    /// Heading (radians) of the lane direction at `longitudinal`.
    #[must_use]
    pub fn heading_at(&self, longitudinal: f64) -> f64 {
        match self.shape {
            LaneShape::Straight { start, end } => (end - start).angle(),
            LaneShape::Arc {
                radius,
                start_phase,
                clockwise,
                ..
            } => {
                let d = turn_sign(clockwise);
                wrap_angle(start_phase + d * longitudinal / radius + d * PI / 2.0)
            }
        }
    }

    /// Signed curvature at any point: positive when the lane turns left.
    #[must_use]
    pub fn curvature(&self) -> f64 {
        match self.shape {
            LaneShape::Straight { .. } => 0.0,
            LaneShape::Arc {
                radius, clockwise, ..
            } => turn_sign(clockwise) / radius,
        }
    }

    /// (`longitudinal`, `lateral`) of a world point in this lane's frame. For arcs the
    /// longitudinal value is unwrapped around the middle of the arc, so points within half a turn
    /// of it get continuous values.
    #[must_use]
    pub fn local_coordinates(&self, p: Vec2) -> (f64, f64) {
        match self.shape {
            LaneShape::Straight { start, end } => {
                let dir = (end - start).normalized();
                let delta = p - start;
                (delta.dot(dir), delta.dot(dir.perp()))
            }
            LaneShape::Arc {
                center,
                radius,
                start_phase,
                sweep,
                clockwise,
            } => {
                let d = turn_sign(clockwise);
                let delta = p - center;
                let rel = d * (delta.angle() - start_phase);
                let mid = sweep / 2.0;
                let rel = mid + wrap_angle(rel - mid);
                (rel * radius, d * (radius - delta.norm()))
            }
        }
    }

    /// Whether the point lies on this lane: inside its length (with `margin` metres of slack at
    /// both ends) and within half its width laterally.
    #[must_use]
    pub fn contains(&self, p: Vec2, margin: f64) -> bool {
        let (s, l) = self.local_coordinates(p);
        s >= -margin && s <= self.length + margin && l.abs() <= self.width / 2.0
    }

    /// Start and end points of the centre line.
    #[must_use]
    pub fn endpoints(&self) -> (Vec2, Vec2) {
        (self.position(0.0, 0.0), self.position(self.length, 0.0))
    }
}

fn turn_sign(clockwise: bool) -> f64 {
    if clockwise { -1.0 } else { 1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINES: [LineType; 2] = [LineType::Broken, LineType::Broken];

    #[test]
    fn straight_lane_round_trips() {
        let lane = Lane::straight(Vec2::new(1.0, 2.0), Vec2::new(1.0, 12.0), 3.5, LINES);
        assert!((lane.length() - 10.0).abs() < 1e-12);
        let p = lane.position(4.0, 1.0);
        // heading +y, left is -x
        assert!((p - Vec2::new(0.0, 6.0)).norm() < 1e-12);
        let (s, l) = lane.local_coordinates(p);
        assert!((s - 4.0).abs() < 1e-12 && (l - 1.0).abs() < 1e-12);
        assert!((lane.heading_at(3.0) - PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn arc_lanes_round_trip_both_senses() {
        for clockwise in [false, true] {
            let lane = Lane::arc(Vec2::new(5.0, -3.0), 20.0, 0.3, 1.5, clockwise, 3.5, LINES);
            for (s, l) in [(0.0, 0.0), (7.0, 1.2), (29.0, -1.5)] {
                let p = lane.position(s, l);
                let (s2, l2) = lane.local_coordinates(p);
                assert!((s - s2).abs() < 1e-9, "{clockwise} {s} {s2}");
                assert!((l - l2).abs() < 1e-9, "{clockwise} {l} {l2}");
                // the heading is the derivative of position along s
                let h = lane.heading_at(s);
                let dp = lane.position(s + 1e-6, l) - lane.position(s, l);
                assert!((wrap_angle(dp.angle() - h)).abs() < 1e-4);
            }
            // positive lateral is the driver's left
            let h = lane.heading_at(10.0);
            let left = lane.position(10.0, 1.0) - lane.position(10.0, 0.0);
            assert!(Vec2::from_angle(h).cross(left) > 0.0);
            assert_eq!(lane.curvature() > 0.0, !clockwise);
        }
    }
}
