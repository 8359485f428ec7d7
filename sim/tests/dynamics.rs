//! The native ego's dynamics against MetaDrive 0.4.3's, measured (issue 20's physics slice):
//! `bridges/metadrive/conform.py --dynamics-probe` drives `DefaultVehicle` on a straight map
//! (seed 100, no traffic, its engine / brake force set to the values named) and logs speed,
//! pose and heading after every env step. Each test replays one of those runs natively and holds
//! the figures MetaDrive reported (docs/experiments/metadrive-conformance.md, "Physics").

use hdsac_sim::geom::Vec2;
use hdsac_sim::vehicle::{EgoState, VehicleParams};

fn params(engine: f64, brake: f64) -> VehicleParams {
    VehicleParams::metadrive_default(engine, brake, 80.0)
}

fn drive(p: &VehicleParams, s: &mut EgoState, action: [f64; 2], steps: usize) {
    for _ in 0..steps {
        s.step(p, action);
    }
}

/// Full throttle at F = 800 N from rest: MetaDrive 10.473 km/h and 1.368 m after 10 steps,
/// 31.418 km/h and 12.830 m after 30 (exactly 4 F / m, no rolling resistance while the engine
/// pulls; the pose reported one physics step late). The old model lost 400 N to the idle brake
/// (27.5 km/h after 30 steps).
#[test]
fn full_throttle_from_rest_gains_4f_over_m_as_metadrive() {
    let p = params(800.0, 130.0);
    let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
    drive(&p, &mut s, [0.0, 1.0], 10);
    assert!((s.speed_kmh() - 10.473).abs() < 0.01, "{}", s.speed_kmh());
    assert!((s.position.x - 1.368).abs() < 0.005, "{}", s.position.x);
    drive(&p, &mut s, [0.0, 1.0], 20);
    assert!((s.speed_kmh() - 31.418).abs() < 0.01, "{}", s.speed_kmh());
    assert!((s.position.x - 12.830).abs() < 0.01, "{}", s.position.x);
    // Partial throttle is linear: t = 0.3 at F = 750 gave 8.836 km/h and 3.609 m after 30 steps.
    let p = params(750.0, 80.0);
    let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
    drive(&p, &mut s, [0.0, 0.3], 30);
    assert!((s.speed_kmh() - 8.836).abs() < 0.01, "{}", s.speed_kmh());
    assert!((s.position.x - 3.609).abs() < 0.005, "{}", s.position.x);
}

/// Coasting (throttle 0) from 52.364 km/h: MetaDrive 51.054 km/h 10 steps later (the idle brake
/// 2.0 per wheel, 400 N).
#[test]
fn coasting_sheds_the_idle_brake_as_metadrive() {
    let p = params(800.0, 130.0);
    let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
    s.vx = 52.364 / 3.6;
    drive(&p, &mut s, [0.0, 0.0], 10);
    assert!((s.speed_kmh() - 51.054).abs() < 0.01, "{}", s.speed_kmh());
}

/// Braking from 52.364 km/h. Light brake (|t| B = 26 per wheel) acts as `4 |t| B / 0.02` N:
/// MetaDrive 43.854 km/h after 5 steps, 35.345 after 10. Full brake at B = 130 and 80: the rear
/// wheels slide (47.026 / 37.591 / 27.660 / 12.697 km/h after 1 / 3 / 5 / 8 steps at B = 130;
/// 40.935 / 29.534 after 3 / 6 at B = 80). The old model shed a fixed 3.18 km/h per step,
/// friction-limited whatever the brake force.
#[test]
fn braking_follows_metadrives_brake_force_and_rear_wheel_slide() {
    let start = |b: f64| {
        let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
        s.vx = 52.364 / 3.6;
        (params(800.0, b), s)
    };
    let (p, mut s) = start(130.0);
    drive(&p, &mut s, [0.0, -0.2], 5);
    assert!((s.speed_kmh() - 43.854).abs() < 0.05, "{}", s.speed_kmh());
    drive(&p, &mut s, [0.0, -0.2], 5);
    assert!((s.speed_kmh() - 35.345).abs() < 0.05, "{}", s.speed_kmh());
    // Full brake: within 0.5 km/h (MetaDrive's first step overshoots the steady deceleration by
    // about 1 m/s^2 as the chassis pitches; the model has the steady value).
    let (p, mut s) = start(130.0);
    for (steps, want) in [(1, 47.026), (2, 37.591), (2, 27.660), (3, 12.697)] {
        drive(&p, &mut s, [0.0, -1.0], steps);
        assert!(
            (s.speed_kmh() - want).abs() < 0.5,
            "{} vs {want}",
            s.speed_kmh()
        );
    }
    let (p, mut s) = start(80.0);
    for (steps, want) in [(3, 40.935), (3, 29.534)] {
        drive(&p, &mut s, [0.0, -1.0], steps);
        assert!(
            (s.speed_kmh() - want).abs() < 0.5,
            "{} vs {want}",
            s.speed_kmh()
        );
    }
}

/// Steering 0.3 at 26.18 km/h (throttle 0.2): MetaDrive's heading 0.0058 / 0.0357 / 0.0860 /
/// 0.204 / 0.638 rad after 1 / 2 / 3 / 5 / 12 steps; at 10.47 km/h and steering 0.1, 0.0020 /
/// 0.0085 / 0.0165 / 0.080 after 1 / 2 / 3 / 10. The heading reported one physics step late is
/// most of MetaDrive's "one step later" reaction (the old model, semi-implicit and reporting the
/// current pose, put index 7 up to 0.196 away from MetaDrive's under random actions).
#[test]
fn heading_answers_a_steering_step_as_late_as_metadrives() {
    for (v0, steer, want) in [
        (
            26.182,
            0.3,
            &[
                (1, 0.0058),
                (2, 0.0357),
                (3, 0.0860),
                (5, 0.204),
                (12, 0.638),
            ][..],
        ),
        (
            10.473,
            0.1,
            &[(1, 0.0020), (2, 0.0085), (3, 0.0165), (10, 0.080)],
        ),
    ] {
        let p = params(800.0, 130.0);
        let mut s = EgoState::at_rest(Vec2::ZERO, 0.0);
        s.vx = v0 / 3.6;
        let mut done = 0;
        for &(steps, heading) in want {
            drive(&p, &mut s, [steer, 0.2], steps - done);
            done = steps;
            // The yaw builds a little faster natively in the second step (0.044 against
            // 0.036 rad at 26 km/h), then MetaDrive's catches up.
            let tol = 0.002 + 0.25 * heading;
            assert!(
                (s.heading - heading).abs() < tol,
                "v0 {v0} steer {steer} after {steps}: {} vs {heading}",
                s.heading
            );
        }
    }
}
