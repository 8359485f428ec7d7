//! Env steps per second with a lane-following driver in traffic:
//! `cargo run --release -p hdsac-sim --example step_rate [steps]`.

use hdsac_sim::geom::wrap_angle;
use hdsac_sim::{Env, EnvConfig, SimError};
use std::time::Instant;

/// Lane keeping at 50 km/h, braking for anything the front lidar rays see within 20 m.
fn drive(env: &Env) -> [f32; 2] {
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
    let lidar = &env.lidar().fractions;
    let front = (0..6)
        .chain(234..240)
        .map(|i| lidar[i] * 50.0)
        .fold(50.0, f64::min);
    let target = if front < 20.0 { 0.0 } else { 50.0 };
    let throttle = 0.3 * (target - ego.state.speed_kmh());
    [
        steer.clamp(-1.0, 1.0) as f32,
        throttle.clamp(-1.0, 1.0) as f32,
    ]
}

fn main() -> Result<(), SimError> {
    let steps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(200_000);
    let density = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.1);
    // `straight` as third argument: one 2 km road with traffic on it, else MetaDrive maps.
    let straight = std::env::args().nth(3).is_some_and(|s| s == "straight");
    let config = EnvConfig {
        traffic_density: density,
        first_block_traffic: straight,
        ..EnvConfig::default()
    };
    let mut env = if straight {
        Env::straight(config, 2000.0)?
    } else {
        Env::generated(config)?
    };
    env.reset(100)?;
    let (mut episodes, mut seen, mut cost, mut arrived) = (1_u64, 0_u64, 0.0, 0_u64);
    let mut traffic = 0_usize;
    let start = Instant::now();
    for _ in 0..steps {
        let s = env.step(drive(&env))?;
        cost += s.cost;
        arrived += u64::from(s.info.arrive_dest);
        traffic += env.traffic().len();
        seen += u64::from(s.obs[19..].iter().any(|&v| v < 1.0));
        if s.terminated || s.truncated {
            env.reset(100 + episodes % 20)?;
            episodes += 1;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{steps} steps in {secs:.3} s = {:.0} steps/s; {episodes} episodes, mean traffic {:.1}, \
         lidar hit on {:.0}% of steps, cost {cost}, arrived {arrived}",
        steps as f64 / secs,
        traffic as f64 / steps as f64,
        100.0 * seen as f64 / steps as f64
    );
    Ok(())
}
