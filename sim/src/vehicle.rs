//! The ego vehicle: MetaDrive's `DefaultVehicle` numbers on a dynamic bicycle model.
//!
//! MetaDrive drives a Bullet raycast vehicle. Its `_apply_throttle_brake` (base_vehicle.py) sets,
//! on each of the 4 wheels, once per env step:
//! - throttle `t >= 0`: engine force `t * max_engine_force` (0 above the max speed) and brake 2.0;
//! - throttle `t < 0`: engine force 0 and brake `|t| * max_brake_force`.
//!
//! The longitudinal model is fitted to MetaDrive as it runs (docs/experiments/
//! metadrive-conformance.md, "Physics"; `longitudinal_forces`): throttle `4 t F` with nothing
//! resisting, the idle brake's 400 N only when the engine force is 0, the brake `4 |t| B / 0.02`
//! until the unloaded rear wheels slide. Engine force per wheel U(750, 850) and brake
//! `engine - 670`, MetaDrive's own per seed (`env::metadrive_vehicle_forces`). MetaDrive reports
//! the pose one physics step late; so does this state.
//!
//! Resulting figures (tested): full throttle at 800 N reaches 80 km/h in 7.6 s, full brake at
//! 130 stops from 60 km/h in about 10 m (rear wheels sliding, 1.4 g). No air drag (Bullet has
//! none).
//!
//! Lateral: a dynamic bicycle model with linear tyres saturating at `mu` times the axle load,
//! integrated implicitly (stiff tyres at low speed would make explicit Euler unstable at 0.02 s),
//! blended into a kinematic bicycle below 3 m/s and purely kinematic below 1 m/s, where slip
//! angles are singular. The steering angle follows the action instantly, as MetaDrive's
//! `setSteeringValue` does.

use crate::geom::{OrientedBox, Vec2, wrap_angle};

/// Physics step (MetaDrive `physics_world_step_size`).
pub const PHYSICS_DT: f64 = 0.02;
/// Physics steps per env step (MetaDrive `decision_repeat`).
pub const SUBSTEPS: usize = 5;
/// One env step, seconds.
pub const ENV_DT: f64 = PHYSICS_DT * SUBSTEPS as f64;

const GRAVITY: f64 = 9.81;
/// Bullet's idle brake value set while throttling (impulse per wheel per physics step).
const IDLE_BRAKE: f64 = 2.0;
const WHEELS: f64 = 4.0;
/// A rear wheel's brake impulse cap per physics step at deceleration `a`: `c0 - c1 a` (N s),
/// fit on MetaDrive's brake runs (`longitudinal_forces`).
const REAR_BRAKE_CAP_0: f64 = 84.96;
const REAR_BRAKE_CAP_PER_DECEL: f64 = 4.575;
/// Below this forward speed the model is purely kinematic (m/s).
const KINEMATIC_BELOW: f64 = 1.0;
/// Above this forward speed the model is purely dynamic (m/s).
const DYNAMIC_ABOVE: f64 = 3.0;

/// Physical parameters of one vehicle.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VehicleParams {
    pub length: f64,
    pub width: f64,
    pub mass: f64,
    /// Distance from the centre of mass to the front / rear axle (m).
    pub front_wheelbase: f64,
    pub rear_wheelbase: f64,
    /// Yaw moment of inertia (kg m^2).
    pub yaw_inertia: f64,
    pub max_steering_rad: f64,
    /// Engine force per wheel at full throttle (N).
    pub engine_force: f64,
    /// Brake value per wheel at full brake (Bullet impulse cap per physics step, N s).
    pub brake_force: f64,
    /// Cornering stiffness per axle (N/rad).
    pub cornering_front: f64,
    pub cornering_rear: f64,
    pub friction: f64,
    /// No drive force above this speed.
    pub max_speed_kmh: f64,
}

impl VehicleParams {
    /// MetaDrive's `DefaultVehicle` (vehicle_type.py: 4.515 x 1.852 m, 1100 kg, wheelbases
    /// 1.05234 / 1.4166 m; base config: max steering 40 deg, wheel friction 0.9) with the given
    /// per-episode engine and brake forces.
    #[must_use]
    pub fn metadrive_default(engine_force: f64, brake_force: f64, max_speed_kmh: f64) -> Self {
        let (mass, lf, lr) = (1100.0, 1.05234, 1.4166);
        Self {
            length: 4.515,
            width: 1.852,
            mass,
            front_wheelbase: lf,
            rear_wheelbase: lr,
            // The usual m * lf * lr approximation (dynamic index 1) of a passenger car.
            yaw_inertia: mass * lf * lr,
            max_steering_rad: 40f64.to_radians(),
            engine_force,
            brake_force,
            // Stiff tyres: Bullet's raycast wheels hold lateral velocity near zero until they
            // slide, so the car should behave almost kinematically below the friction limit.
            cornering_front: 80_000.0,
            cornering_rear: 80_000.0,
            friction: 0.9,
            max_speed_kmh,
        }
    }

    fn wheelbase(&self) -> f64 {
        self.front_wheelbase + self.rear_wheelbase
    }
}

/// The drive and the resisting force (N, whole car) for a clipped throttle/brake value at the
/// given speed, as measured on MetaDrive 0.4.3 (`DefaultVehicle`, seed 100, a straight road):
/// - throttle `t > 0` below the max speed: `4 t F`, nothing resisting (Bullet uses a wheel's
///   brake value as its rolling friction only when its engine force is 0): the speed rose by
///   exactly `4 t F / m` per second for F in {750, 800, 850}, t in {0.3, 0.6, 1.0};
/// - `t = 0`, or above the max speed: the idle brake 2.0 per wheel, 400 N (0.364 m/s^2);
/// - `t < 0`: brake value `b = |t| B` per wheel, the impulse cap per 0.02 s physics step, so
///   `b / 0.02` N per wheel, while each wheel's cap stays below its grip; then the rear wheels,
///   unloaded by the pitch, slide at `c0 - c1 a` (a the deceleration; fit on 9 brake runs,
///   B in {80, 130, 180} x |t| in {0.2, 0.5, 1.0}: c0 = 84.96 N s, c1 = 4.575 kg s, i.e. grip
///   0.924 m g lf / L and a centre of mass 0.556 m high; steady deceleration within 0.06 m/s^2
///   of MetaDrive's on every run, 2.9 to 17.0 m/s^2). The front wheels, loaded, never reach
///   their cap for B <= 180.
fn longitudinal_forces(p: &VehicleParams, throttle: f64, speed_kmh: f64) -> (f64, f64) {
    let idle = WHEELS * IDLE_BRAKE / PHYSICS_DT;
    if throttle > 0.0 {
        if speed_kmh > p.max_speed_kmh {
            (0.0, idle)
        } else {
            (WHEELS * throttle * p.engine_force, 0.0)
        }
    } else if throttle == 0.0 {
        (0.0, idle)
    } else {
        let b = -throttle * p.brake_force;
        let unsaturated = WHEELS * b / PHYSICS_DT;
        let a = unsaturated / p.mass;
        if b <= rear_brake_cap(a) {
            (0.0, unsaturated)
        } else {
            // 2 b + 2 (c0 - c1 a) = m a dt, per physics step.
            let a = 2.0 * (b + REAR_BRAKE_CAP_0)
                / (p.mass * PHYSICS_DT + 2.0 * REAR_BRAKE_CAP_PER_DECEL);
            (0.0, p.mass * a)
        }
    }
}

/// A rear wheel's brake impulse cap per physics step (N s) at deceleration `decel` (m/s^2).
fn rear_brake_cap(decel: f64) -> f64 {
    REAR_BRAKE_CAP_0 - REAR_BRAKE_CAP_PER_DECEL * decel
}

/// The throttle/brake action that gives acceleration `a` (m/s^2) at forward speed `v` (m/s):
/// the inverse of `longitudinal_forces` (the expert's controller uses it). A deceleration
/// is asked of the brake (the idle brake's 400 N comes only at throttle 0).
#[must_use]
pub fn throttle_for_acceleration(p: &VehicleParams, a: f64, v: f64) -> f64 {
    if a >= 0.0 {
        // A hair of throttle holds the speed: any engine force lifts the idle brake.
        return (p.mass * a / (WHEELS * p.engine_force)).clamp(1e-3, 1.0);
    }
    if v <= 0.0 {
        return 0.0;
    }
    let decel = -a;
    // Unsaturated: b = m a dt / 4; saturated: 2 b + 2 (c0 - c1 a) = m a dt.
    let linear = p.mass * decel * PHYSICS_DT / WHEELS;
    let b = if linear <= rear_brake_cap(decel) {
        linear
    } else {
        decel * (p.mass * PHYSICS_DT + 2.0 * REAR_BRAKE_CAP_PER_DECEL) / 2.0 - REAR_BRAKE_CAP_0
    };
    if p.brake_force > 0.0 {
        (-b / p.brake_force).clamp(-1.0, 0.0)
    } else {
        -1.0
    }
}

/// The dynamic state of the ego vehicle (world frame pose, body frame velocities). The pose is
/// the one MetaDrive reports, one physics step behind the velocities (see [`EgoState::step`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EgoState {
    /// Centre of the body.
    pub position: Vec2,
    pub heading: f64,
    /// Forward velocity in the body frame (m/s), >= 0 (no reverse).
    pub vx: f64,
    /// Leftward velocity in the body frame (m/s).
    pub vy: f64,
    /// Yaw rate (rad/s, counter-clockwise positive).
    pub yaw_rate: f64,
    /// Front wheel angle (rad, positive = left).
    pub steering: f64,
}

impl EgoState {
    #[must_use]
    pub fn at_rest(position: Vec2, heading: f64) -> Self {
        Self {
            position,
            heading,
            vx: 0.0,
            vy: 0.0,
            yaw_rate: 0.0,
            steering: 0.0,
        }
    }

    /// World-frame velocity (m/s).
    #[must_use]
    pub fn velocity(&self) -> Vec2 {
        Vec2::new(self.vx, self.vy).rotate(self.heading)
    }

    /// Speed (m/s).
    #[must_use]
    pub fn speed(&self) -> f64 {
        self.vx.hypot(self.vy)
    }

    #[must_use]
    pub fn speed_kmh(&self) -> f64 {
        self.speed() * 3.6
    }

    #[must_use]
    pub fn footprint(&self, p: &VehicleParams) -> OrientedBox {
        OrientedBox::new(self.position, self.heading, p.length, p.width)
    }

    #[must_use]
    pub fn is_finite(&self) -> bool {
        self.position.is_finite()
            && self.heading.is_finite()
            && self.vx.is_finite()
            && self.vy.is_finite()
            && self.yaw_rate.is_finite()
            && self.steering.is_finite()
    }

    /// Advances one env step (5 physics steps) under a clipped action `[steering, throttle]`.
    /// Forces are fixed for the whole env step, as MetaDrive applies the action once per step.
    pub fn step(&mut self, p: &VehicleParams, action: [f64; 2]) {
        let steer = action[0].clamp(-1.0, 1.0);
        let throttle = action[1].clamp(-1.0, 1.0);
        self.steering = steer * p.max_steering_rad;
        let (drive, resist) = longitudinal_forces(p, throttle, self.speed_kmh());
        let grip = p.friction * p.mass * GRAVITY;
        let drive = drive.min(grip);
        // MetaDrive reports the chassis pose one physics step late (Bullet's motion-state
        // interpolation with latency: measured, the position under constant acceleration lags
        // explicit Euler's by exactly one 0.02 s step, x = a dt^2 (5N - 1)(5N - 2) / 2 after N
        // env steps, while the speed is current). The state holds that reported pose: the
        // step restores the true pose, integrates, and reports one physics step back.
        self.shift_pose(PHYSICS_DT);
        for _ in 0..SUBSTEPS {
            self.substep(p, drive, resist, grip);
        }
        self.shift_pose(-PHYSICS_DT);
        self.heading = wrap_angle(self.heading);
    }

    /// Moves the pose along the current velocity for `dt` seconds (negative: back).
    fn shift_pose(&mut self, dt: f64) {
        self.position += self.velocity() * dt;
        self.heading += self.yaw_rate * dt;
    }

    fn substep(&mut self, p: &VehicleParams, drive: f64, resist: f64, grip: f64) {
        let dt = PHYSICS_DT;
        let delta = self.steering;
        // Longitudinal use of the friction circle shrinks what is left for cornering.
        let fx_net = (drive - if self.vx > 0.0 { resist } else { 0.0 }).abs();
        let lat_share = (1.0 - (fx_net / grip).powi(2)).max(0.05).sqrt();
        let l = p.wheelbase();
        let cap_f = p.friction * p.mass * GRAVITY * p.rear_wheelbase / l * lat_share;
        let cap_r = p.friction * p.mass * GRAVITY * p.front_wheelbase / l * lat_share;

        let w = ((self.vx - KINEMATIC_BELOW) / (DYNAMIC_ABOVE - KINEMATIC_BELOW)).clamp(0.0, 1.0);
        let (mut vy, mut r, mut fyf) = (0.0, 0.0, 0.0);
        if w > 0.0 {
            (vy, r, fyf) = self.lateral_implicit(p, dt, cap_f, cap_r);
        }
        if w < 1.0 {
            // Kinematic bicycle about the centre of mass.
            let r_kin = self.vx * delta.tan() / l;
            let vy_kin = r_kin * p.rear_wheelbase;
            vy = w * vy + (1.0 - w) * vy_kin;
            r = w * r + (1.0 - w) * r_kin;
            fyf *= w;
        }

        // Longitudinal: drive minus resistance (which only stops, never reverses).
        let mut vx =
            self.vx + dt * ((drive - fyf * delta.sin()) / p.mass + self.vy * self.yaw_rate);
        if vx > 0.0 {
            vx = (vx - dt * resist / p.mass).max(0.0);
        } else {
            vx = 0.0;
        }
        if vx == 0.0 {
            vy = 0.0;
            r = 0.0;
        }
        // Explicit Euler for the pose (the measured lag above fits it, not semi-implicit).
        self.shift_pose(dt);
        self.vx = vx;
        self.vy = vy;
        self.yaw_rate = r;
    }

    /// One implicit-Euler step of the lateral/yaw dynamics with linear tyres; an axle whose force
    /// exceeds its friction cap is re-solved with that force held at the cap.
    /// Returns (vy, yaw rate, front lateral force).
    fn lateral_implicit(
        &self,
        p: &VehicleParams,
        dt: f64,
        cap_f: f64,
        cap_r: f64,
    ) -> (f64, f64, f64) {
        let (m, iz, lf, lr) = (p.mass, p.yaw_inertia, p.front_wheelbase, p.rear_wheelbase);
        let (cf, cr) = (p.cornering_front, p.cornering_rear);
        let (delta, vx) = (self.steering, self.vx);
        let (c, inv_vx) = (delta.cos(), 1.0 / vx);
        let mut sat_f: Option<f64> = None;
        let mut sat_r: Option<f64> = None;
        let mut out = (self.vy, self.yaw_rate, 0.0);
        for _ in 0..3 {
            // Axle force = k0 + kv * vy + kr * r.
            let (f0, fv, fr) = sat_f.map_or((cf * delta, -cf * inv_vx, -cf * lf * inv_vx), |f| {
                (f, 0.0, 0.0)
            });
            let (r0, rv, rr) =
                sat_r.map_or((0.0, -cr * inv_vx, cr * lr * inv_vx), |f| (f, 0.0, 0.0));
            let a11 = (c * fv + rv) / m;
            let a12 = -vx + (c * fr + rr) / m;
            let b1 = (c * f0 + r0) / m;
            let a21 = (lf * c * fv - lr * rv) / iz;
            let a22 = (lf * c * fr - lr * rr) / iz;
            let b2 = (lf * c * f0 - lr * r0) / iz;
            let (m11, m12, m21, m22) = (1.0 - dt * a11, -dt * a12, -dt * a21, 1.0 - dt * a22);
            let (h1, h2) = (self.vy + dt * b1, self.yaw_rate + dt * b2);
            let det = m11 * m22 - m12 * m21;
            if det.abs() < 1e-12 {
                return out;
            }
            let vy = (h1 * m22 - m12 * h2) / det;
            let r = (m11 * h2 - m21 * h1) / det;
            let ff = f0 + fv * vy + fr * r;
            let fr_force = r0 + rv * vy + rr * r;
            out = (vy, r, ff);
            let mut changed = false;
            if sat_f.is_none() && ff.abs() > cap_f {
                sat_f = Some(cap_f.copysign(ff));
                changed = true;
            }
            if sat_r.is_none() && fr_force.abs() > cap_r {
                sat_r = Some(cap_r.copysign(fr_force));
                changed = true;
            }
            if !changed {
                break;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> VehicleParams {
        VehicleParams::metadrive_default(800.0, 130.0, 80.0)
    }

    #[test]
    fn full_throttle_reaches_max_speed_in_plausible_time() {
        let p = params();
        let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
        let mut t = 0.0;
        while s.speed_kmh() < 79.0 && t < 60.0 {
            s.step(&p, [0.0, 1.0]);
            t += ENV_DT;
        }
        assert!((6.0..9.0).contains(&t), "0-79 km/h took {t} s");
        for _ in 0..200 {
            s.step(&p, [0.0, 1.0]);
        }
        assert!(
            s.speed_kmh() < 82.0,
            "no drive above the max: {}",
            s.speed_kmh()
        );
        assert!(s.position.y.abs() < 1e-9 && s.heading.abs() < 1e-12);
    }

    #[test]
    fn full_brake_from_60_stops_in_plausible_distance() {
        let p = params();
        let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
        s.vx = 60.0 / 3.6;
        let mut steps = 0;
        while s.vx > 0.0 && steps < 1000 {
            s.step(&p, [0.0, -1.0]);
            steps += 1;
        }
        let d = s.position.x;
        // MetaDrive at B = 130: 13.9 m/s^2 steady, about 10 m from 60 km/h (the old friction-
        // limited model took 16 m; this range encoded it as 12-25 m).
        assert!((9.0..12.0).contains(&d), "stopping distance {d} m");
        // no reverse
        for _ in 0..10 {
            s.step(&p, [0.0, -1.0]);
        }
        assert!(s.vx == 0.0 && (s.position.x - d).abs() < 1e-12);
    }

    #[test]
    fn steering_turns_left_and_is_stable_at_all_speeds() {
        let p = params();
        for v0 in [0.5, 2.0, 5.0, 15.0, 22.0] {
            let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
            s.vx = v0;
            for _ in 0..50 {
                s.step(&p, [0.5, 0.1]);
                assert!(s.is_finite());
                assert!(s.yaw_rate.abs() < 3.0, "v0 {v0}: yaw rate {}", s.yaw_rate);
            }
            assert!(s.position.y > 0.0, "v0 {v0}: turned left");
        }
    }

    #[test]
    fn low_speed_turn_radius_matches_kinematic_bicycle() {
        let p = params();
        let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
        s.vx = 0.8;
        s.step(&p, [1.0, 0.0]);
        // The idle brake slows the car within the step, so compare the ratio r / v loosely.
        let expected = p.max_steering_rad.tan() / (p.front_wheelbase + p.rear_wheelbase);
        let got = s.yaw_rate / s.vx;
        assert!((got / expected - 1.0).abs() < 0.02, "{got} vs {expected}");
    }

    #[test]
    fn hard_cornering_at_speed_saturates_lateral_acceleration() {
        let p = params();
        let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
        s.vx = 22.0;
        for _ in 0..30 {
            s.step(&p, [1.0, 0.0]);
        }
        let lat_acc = s.speed() * s.yaw_rate.abs();
        assert!(
            lat_acc < 1.2 * 0.9 * GRAVITY,
            "lateral acceleration {lat_acc}"
        );
    }
}
