//! Planar geometry in the simulator's world frame: x east, y north, angles counter-clockwise
//! from +x in radians. A vehicle frame has x forward and y to the left.

use std::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

/// A point or vector in the plane (metres).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    pub const ZERO: Self = Self { x: 0.0, y: 0.0 };

    #[must_use]
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// Unit vector at `angle` radians counter-clockwise from +x.
    #[must_use]
    pub fn from_angle(angle: f64) -> Self {
        let (s, c) = angle.sin_cos();
        Self { x: c, y: s }
    }

    #[must_use]
    pub fn dot(self, o: Self) -> f64 {
        self.x * o.x + self.y * o.y
    }

    /// z component of the 3-D cross product: positive when `o` is counter-clockwise of `self`.
    #[must_use]
    pub fn cross(self, o: Self) -> f64 {
        self.x * o.y - self.y * o.x
    }

    #[must_use]
    pub fn norm(self) -> f64 {
        // Not `hypot`: libm's hypot is several times slower and map-scale values cannot
        // overflow; the simulator's step spends a large share of its time here.
        self.dot(self).sqrt()
    }

    #[must_use]
    pub fn norm_squared(self) -> f64 {
        self.dot(self)
    }

    /// The unit vector in this direction, or zero for the zero vector.
    #[must_use]
    pub fn normalized(self) -> Self {
        let n = self.norm();
        if n > 0.0 {
            self * (1.0 / n)
        } else {
            Self::ZERO
        }
    }

    /// Angle counter-clockwise from +x, in (-pi, pi].
    #[must_use]
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }

    /// Rotated counter-clockwise by `angle` radians.
    #[must_use]
    pub fn rotate(self, angle: f64) -> Self {
        let (s, c) = angle.sin_cos();
        Self {
            x: c * self.x - s * self.y,
            y: s * self.x + c * self.y,
        }
    }

    /// The left-hand perpendicular (rotated +90 degrees).
    #[must_use]
    pub fn perp(self) -> Self {
        Self {
            x: -self.y,
            y: self.x,
        }
    }

    #[must_use]
    pub fn distance(self, o: Self) -> f64 {
        (self - o).norm()
    }

    /// Both components finite.
    #[must_use]
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

impl Add for Vec2 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            x: self.x + o.x,
            y: self.y + o.y,
        }
    }
}
impl AddAssign for Vec2 {
    fn add_assign(&mut self, o: Self) {
        self.x += o.x;
        self.y += o.y;
    }
}
impl Sub for Vec2 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self {
            x: self.x - o.x,
            y: self.y - o.y,
        }
    }
}
impl SubAssign for Vec2 {
    fn sub_assign(&mut self, o: Self) {
        self.x -= o.x;
        self.y -= o.y;
    }
}
impl Mul<f64> for Vec2 {
    type Output = Self;
    fn mul(self, k: f64) -> Self {
        Self {
            x: self.x * k,
            y: self.y * k,
        }
    }
}
impl Neg for Vec2 {
    type Output = Self;
    fn neg(self) -> Self {
        Self {
            x: -self.x,
            y: -self.y,
        }
    }
}

/// Wraps an angle into (-pi, pi].
#[must_use]
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut r = (a + PI).rem_euclid(TAU) - PI;
    if r <= -PI {
        r += TAU;
    }
    r
}

/// An oriented rectangle: a vehicle body or an obstacle footprint.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OrientedBox {
    pub center: Vec2,
    /// Heading of the long axis, radians.
    pub heading: f64,
    pub half_length: f64,
    pub half_width: f64,
}

impl OrientedBox {
    #[must_use]
    pub fn new(center: Vec2, heading: f64, length: f64, width: f64) -> Self {
        Self {
            center,
            heading,
            half_length: length / 2.0,
            half_width: width / 2.0,
        }
    }

    /// Corners counter-clockwise, starting front-left.
    #[must_use]
    pub fn corners(&self) -> [Vec2; 4] {
        let f = Vec2::from_angle(self.heading);
        let l = f.perp();
        let (a, b) = (f * self.half_length, l * self.half_width);
        [
            self.center + a + b,
            self.center - a + b,
            self.center - a - b,
            self.center + a - b,
        ]
    }

    /// Radius of the circle around the centre that contains the box (broad phase).
    #[must_use]
    pub fn bounding_radius(&self) -> f64 {
        self.half_length.hypot(self.half_width)
    }

    #[must_use]
    pub fn contains(&self, p: Vec2) -> bool {
        let d = (p - self.center).rotate(-self.heading);
        d.x.abs() <= self.half_length && d.y.abs() <= self.half_width
    }

    /// Separating-axis overlap test (touching boxes overlap).
    #[must_use]
    pub fn intersects(&self, other: &Self) -> bool {
        let r = self.bounding_radius() + other.bounding_radius();
        if (self.center - other.center).norm_squared() > r * r {
            return false;
        }
        self.overlaps_exact(other)
    }

    /// The separating-axis test without the bounding-circle broad phase, for callers that have
    /// already filtered by distance. Projects the half extents instead of the corners, so it
    /// needs one sine/cosine pair per box.
    #[must_use]
    pub fn overlaps_exact(&self, other: &Self) -> bool {
        let (fa, fb) = (
            Vec2::from_angle(self.heading),
            Vec2::from_angle(other.heading),
        );
        let (la, lb) = (fa.perp(), fb.perp());
        let d = other.center - self.center;
        [fa, la, fb, lb].iter().all(|&ax| {
            let ra = self.half_length * fa.dot(ax).abs() + self.half_width * la.dot(ax).abs();
            let rb = other.half_length * fb.dot(ax).abs() + other.half_width * lb.dot(ax).abs();
            d.dot(ax).abs() <= ra + rb
        })
    }

    /// Distance along the ray `origin + t * dir` (`dir` a unit vector) to the first point of
    /// the box, if within `max_range`. A ray starting inside the box hits at 0.
    #[must_use]
    pub fn ray_hit(&self, origin: Vec2, dir: Vec2, max_range: f64) -> Option<f64> {
        // Slab test in the box frame.
        let o = (origin - self.center).rotate(-self.heading);
        let d = dir.rotate(-self.heading);
        let mut t_lo = 0.0_f64;
        let mut t_hi = max_range;
        for (oc, dc, half) in [(o.x, d.x, self.half_length), (o.y, d.y, self.half_width)] {
            if dc.abs() < 1e-12 {
                if oc.abs() > half {
                    return None;
                }
            } else {
                let (t1, t2) = ((-half - oc) / dc, (half - oc) / dc);
                let (t1, t2) = if t1 <= t2 { (t1, t2) } else { (t2, t1) };
                t_lo = t_lo.max(t1);
                t_hi = t_hi.min(t2);
                if t_lo > t_hi {
                    return None;
                }
            }
        }
        Some(t_lo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn wrap_angle_stays_in_half_open_range() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5) - 0.5).abs() < 1e-12);
        assert!((wrap_angle(-0.5 - 2.0 * PI) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn rotate_and_perp_agree() {
        let v = Vec2::new(2.0, 1.0);
        let a = v.rotate(PI / 2.0);
        let b = v.perp();
        assert!((a - b).norm() < 1e-12);
        assert!(v.cross(a) > 0.0);
    }

    #[test]
    fn box_overlap_and_ray_hits() {
        let a = OrientedBox::new(Vec2::new(0.0, 0.0), 0.0, 4.0, 2.0);
        let b = OrientedBox::new(Vec2::new(3.2, 0.0), PI / 4.0, 2.0, 2.0);
        let c = OrientedBox::new(Vec2::new(5.0, 3.0), 0.0, 2.0, 2.0);
        assert!(a.intersects(&b));
        assert!(!a.intersects(&c));
        let t = a
            .ray_hit(Vec2::new(-10.0, 0.5), Vec2::new(1.0, 0.0), 50.0)
            .unwrap();
        assert!((t - 8.0).abs() < 1e-12);
        assert!(
            a.ray_hit(Vec2::new(-10.0, 1.5), Vec2::new(1.0, 0.0), 50.0)
                .is_none()
        );
        assert!(
            a.ray_hit(Vec2::new(-10.0, 0.0), Vec2::new(1.0, 0.0), 5.0)
                .is_none()
        );
        assert_eq!(a.ray_hit(Vec2::ZERO, Vec2::new(0.0, 1.0), 5.0), Some(0.0));
    }
}
