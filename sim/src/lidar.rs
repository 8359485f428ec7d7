//! MetaDrive's 2-D lidar (component/sensors/lidar.py): 240 rays over 360 degrees, 50 m, ray `i`
//! at `heading + i * 2 pi / 240` (counter-clockwise from the nose), value = hit fraction.
//!
//! Broad phase: a box is tested only if its bounding circle reaches within range, and only
//! against the rays inside the angular span of that circle, so the cost grows with the objects
//! nearby and their apparent size, not with the map.
//!
//! Vehicles and barriers are boxes; MetaDrive's traffic cones and warning triangles are
//! cylinders (`TrafficCone` radius 0.2 m, `TrafficWarning` 0.5 m), which its rays pass beside
//! where a square of the same width would stop them (a row of cones 13-20 m ahead left rays
//! 11, 15 and 17 clear on MetaDrive that the square cones hit: whole episodes, seed 1000), so
//! they are scanned as circles ([`Lidar::scan_circles`]).

use crate::geom::{OrientedBox, Vec2};
use std::f64::consts::TAU;

pub const NUM_RAYS: usize = 240;
pub const RANGE: f64 = 50.0;
const RAY_STEP: f64 = TAU / NUM_RAYS as f64;

/// Lidar state: the last scan's origin, heading and hit fractions.
#[derive(Clone, Debug)]
pub struct Lidar {
    /// Ray directions relative to the nose.
    rel: [Vec2; NUM_RAYS],
    pub origin: Vec2,
    pub heading: f64,
    pub fractions: [f64; NUM_RAYS],
}

impl Default for Lidar {
    fn default() -> Self {
        let mut rel = [Vec2::ZERO; NUM_RAYS];
        for (i, r) in rel.iter_mut().enumerate() {
            *r = Vec2::from_angle(i as f64 * RAY_STEP);
        }
        Self {
            rel,
            origin: Vec2::ZERO,
            heading: 0.0,
            fractions: [1.0; NUM_RAYS],
        }
    }
}

impl Lidar {
    /// Scans from `origin` at `heading` against `boxes`.
    pub fn scan<'a>(
        &mut self,
        origin: Vec2,
        heading: f64,
        boxes: impl IntoIterator<Item = &'a OrientedBox>,
    ) {
        self.origin = origin;
        self.heading = heading;
        self.fractions = [1.0; NUM_RAYS];
        let (sh, ch) = heading.sin_cos();
        for b in boxes {
            self.scan_box(origin, sh, ch, b);
        }
    }

    /// Adds circles (`(center, radius)`: cylinders standing on the road) to the last scan,
    /// from its origin and heading.
    pub fn scan_circles(&mut self, circles: impl IntoIterator<Item = (Vec2, f64)>) {
        let (origin, (sh, ch)) = (self.origin, self.heading.sin_cos());
        for (center, radius) in circles {
            let d = center - origin;
            let Some((lo, hi)) = ray_span(d, d.norm(), radius, sh, ch) else {
                continue;
            };
            for k in lo..=hi {
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                let i = k.rem_euclid(NUM_RAYS as i64) as usize;
                let r = self.rel[i];
                let w = Vec2::new(r.x * ch - r.y * sh, r.x * sh + r.y * ch);
                // |t w - d| = radius: the nearer root, 0 from inside.
                let b = w.dot(d);
                let c = d.norm_squared() - radius * radius;
                let t = if c <= 0.0 {
                    0.0
                } else {
                    let disc = b * b - c;
                    if disc < 0.0 || b < 0.0 {
                        continue;
                    }
                    b - disc.sqrt()
                };
                if t < self.fractions[i] * RANGE {
                    self.fractions[i] = t / RANGE;
                }
            }
        }
    }

    fn scan_box(&mut self, origin: Vec2, sh: f64, ch: f64, b: &OrientedBox) {
        let d = b.center - origin;
        let Some((lo, hi)) = ray_span(d, d.norm(), b.bounding_radius(), sh, ch) else {
            return;
        };
        // Box frame: origin and ray directions rotated by -box heading.
        let (sb, cb) = b.heading.sin_cos();
        let o = Vec2::new(-d.x * cb - d.y * sb, d.x * sb - d.y * cb);
        for k in lo..=hi {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let i = k.rem_euclid(NUM_RAYS as i64) as usize;
            let r = self.rel[i];
            let w = Vec2::new(r.x * ch - r.y * sh, r.x * sh + r.y * ch);
            let dl = Vec2::new(w.x * cb + w.y * sb, -w.x * sb + w.y * cb);
            let max_t = self.fractions[i] * RANGE;
            if let Some(t) = slab(o, dl, b.half_length, b.half_width, max_t) {
                self.fractions[i] = t / RANGE;
            }
        }
    }

    /// World-frame direction of ray `i` in the last scan.
    #[must_use]
    pub fn ray_direction(&self, i: usize) -> Vec2 {
        self.rel[i % NUM_RAYS].rotate(self.heading)
    }

    /// (start, end) of every ray of the last scan, ending at its hit point or at full range.
    #[must_use]
    pub fn ray_segments(&self) -> Vec<(Vec2, Vec2)> {
        (0..NUM_RAYS)
            .map(|i| {
                let end = self.origin + self.ray_direction(i) * (self.fractions[i] * RANGE);
                (self.origin, end)
            })
            .collect()
    }
}

/// Ray index range (unwrapped, `lo..=hi`) covering a circle of `radius` whose centre is at
/// `d` (distance `dist`) from the origin, for a scan at heading (sin `sh`, cos `ch`): all rays
/// when the origin is inside it, none when it is out of range.
fn ray_span(d: Vec2, dist: f64, radius: f64, sh: f64, ch: f64) -> Option<(i64, i64)> {
    if dist - radius > RANGE {
        return None;
    }
    if dist <= radius {
        return Some((0, NUM_RAYS as i64 - 1));
    }
    let rel = Vec2::new(d.x * ch + d.y * sh, -d.x * sh + d.y * ch);
    let bearing = rel.angle();
    let span = (radius / dist).asin();
    // Truncation to ray indices is the intent.
    #[allow(clippy::cast_possible_truncation)]
    Some((
        ((bearing - span) / RAY_STEP).ceil() as i64,
        ((bearing + span) / RAY_STEP).floor() as i64,
    ))
}

/// Ray/box slab test in the box frame; entry distance if below `max_t` (0 if starting inside).
fn slab(o: Vec2, d: Vec2, hx: f64, hy: f64, max_t: f64) -> Option<f64> {
    let mut lo = 0.0_f64;
    let mut hi = max_t;
    for (oc, dc, h) in [(o.x, d.x, hx), (o.y, d.y, hy)] {
        if dc.abs() < 1e-12 {
            if oc.abs() > h {
                return None;
            }
        } else {
            let inv = 1.0 / dc;
            let (t1, t2) = ((-h - oc) * inv, (h - oc) * inv);
            let (t1, t2) = if t1 <= t2 { (t1, t2) } else { (t2, t1) };
            lo = lo.max(t1);
            hi = hi.min(t2);
            if lo > hi {
                return None;
            }
        }
    }
    (lo < max_t).then_some(lo)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_at_known_bearing_hits_the_right_ray() {
        // Ego at (10, 5) heading 30 deg; a 1 m cube 20 m away at +45 deg from the nose
        // (ray 30); its near face is 19.5 m away along that ray.
        let heading = 30f64.to_radians();
        let origin = Vec2::new(10.0, 5.0);
        let bearing = heading + 45f64.to_radians();
        let c = origin + Vec2::from_angle(bearing) * 20.0;
        let b = OrientedBox::new(c, bearing, 1.0, 1.0);
        let mut lidar = Lidar::default();
        lidar.scan(origin, heading, [&b]);
        assert!((lidar.fractions[30] - 19.5 / 50.0).abs() < 1e-9);
        let hits: Vec<usize> = (0..NUM_RAYS)
            .filter(|&i| lidar.fractions[i] < 1.0)
            .collect();
        // 1 m at 20 m spans ~2.9 deg: only rays 30 (+- 1 at 1.5 deg spacing) can hit.
        assert!(hits.iter().all(|&i| (29..=31).contains(&i)), "{hits:?}");
        // Agrees with the reference ray test on every ray.
        for i in 0..NUM_RAYS {
            let want = b
                .ray_hit(origin, lidar.ray_direction(i), RANGE)
                .map_or(1.0, |t| t / RANGE);
            assert!((lidar.fractions[i] - want).abs() < 1e-9, "ray {i}");
        }
    }

    #[test]
    fn nearest_box_wins_and_out_of_range_is_ignored() {
        let near = OrientedBox::new(Vec2::new(10.0, 0.0), 0.0, 2.0, 2.0);
        let far = OrientedBox::new(Vec2::new(30.0, 0.0), 0.0, 2.0, 2.0);
        let gone = OrientedBox::new(Vec2::new(0.0, 60.0), 0.0, 2.0, 2.0);
        let mut lidar = Lidar::default();
        lidar.scan(Vec2::ZERO, 0.0, [&far, &near, &gone]);
        assert!((lidar.fractions[0] - 9.0 / 50.0).abs() < 1e-12);
        assert_eq!(lidar.fractions[60], 1.0);
        // rays behind see nothing
        assert_eq!(lidar.fractions[120], 1.0);
    }

    #[test]
    fn a_cone_is_a_cylinder_rays_pass_beside() {
        // A cone (radius 0.2 m) 19.4 m out, ray 11 (16.5 degrees) passing 0.23 m from its
        // centre: its square footprint (0.4 m, seen 0.25 m wide each side at that bearing)
        // stops the ray, the cylinder lets it pass, as MetaDrive's rays passed the row of cones
        // of seed 1000 (whole episodes, step 141: rays 11, 15 and 17).
        let ray = 16.5f64.to_radians();
        let c = Vec2::from_angle(ray) * 19.4 + Vec2::from_angle(ray).perp() * 0.23;
        let mut square = Lidar::default();
        square.scan(Vec2::ZERO, 0.0, [&OrientedBox::new(c, 0.0, 0.4, 0.4)]);
        assert!(square.fractions[11] < 1.0);
        let mut round = Lidar::default();
        round.scan(Vec2::ZERO, 0.0, std::iter::empty::<&OrientedBox>());
        round.scan_circles([(c, 0.2)]);
        assert_eq!(round.fractions[11], 1.0);
        // Head-on a cylinder is hit at its near side.
        let mut ahead = Lidar::default();
        ahead.scan(Vec2::new(1.0, 2.0), 0.5, std::iter::empty::<&OrientedBox>());
        ahead.scan_circles([(Vec2::new(1.0, 2.0) + Vec2::from_angle(0.5) * 10.0, 0.5)]);
        assert!((ahead.fractions[0] - 9.5 / RANGE).abs() < 1e-12);
        // Nothing behind, and an origin inside the circle reads 0 on every ray.
        assert_eq!(ahead.fractions[120], 1.0);
        ahead.scan_circles([(Vec2::new(1.0, 2.0), 0.5)]);
        assert!(ahead.fractions.iter().all(|&f| f == 0.0));
    }

    #[test]
    fn wrap_around_the_nose() {
        // A box straddling the nose direction covers rays near 0 and near 239.
        let b = OrientedBox::new(Vec2::new(5.0, 0.0), 0.0, 1.0, 3.0);
        let mut lidar = Lidar::default();
        lidar.scan(Vec2::ZERO, 0.0, [&b]);
        assert!(lidar.fractions[0] < 1.0 && lidar.fractions[239] < 1.0 && lidar.fractions[1] < 1.0);
    }
}
