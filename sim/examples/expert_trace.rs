//! Prints the expert's per-step state for one scenario (a debugging aid):
//! `cargo run --release -p hdsac-sim --example expert_trace SEED [FROM_STEP]`.

use hdsac_sim::geom::wrap_angle;
use hdsac_sim::{Env, EnvConfig, Expert, SimError};

fn main() -> Result<(), SimError> {
    let mut args = std::env::args().skip(1);
    let seed: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(1000);
    let from: u32 = args.next().and_then(|s| s.parse().ok()).unwrap_or(0);
    let mut env = Env::generated(EnvConfig::default())?;
    env.reset(seed)?;
    let kinds: Vec<String> = env
        .map()
        .blocks
        .iter()
        .map(|b| format!("{:?}", b.kind))
        .collect();
    println!("seed {seed}: {}", kinds.join(" "));
    let mut expert = Expert::default();
    loop {
        let g = expert.policy(&env);
        let ego = env.ego();
        let a = g.clipped();
        let step = env.step(a)?;
        let n = step.info.episode_length;
        if n >= from {
            let (lane, lat, herr) = ego.lane.map_or((String::from("-"), 0.0, 0.0), |h| {
                let l = env.map().network.lane(h.lane);
                let he = l.map_or(0.0, |l| {
                    wrap_angle(ego.state.heading - l.heading_at(h.longitudinal))
                });
                (
                    format!("r{}l{} s{:.1}", h.lane.road.0, h.lane.index, h.longitudinal),
                    h.lateral,
                    he,
                )
            });
            let d = expert.debug();
            println!(
                "      target {:?} blocker {:?} v0 {:.1} accel {:+.2}",
                d.target.map(|t| (t.road.0, t.index)),
                d.blocker,
                d.speed_limit,
                d.accel
            );
            println!(
                "{n:4} route {} {lane} lat {lat:+.2} herr {herr:+.3} v {:.1} a [{:+.2} {:+.2}] cost {} oor {} cv {} co {}",
                ego.route_index,
                ego.state.speed_kmh(),
                a[0],
                a[1],
                step.cost,
                step.info.out_of_road,
                step.info.crash_vehicle,
                step.info.crash_object
            );
        }
        if std::env::var_os("TRACE_TRAFFIC").is_some() && n >= from {
            let pos = env.ego().state.position;
            for t in env.traffic() {
                let d = (t.position - pos).norm();
                if d < 50.0 {
                    println!(
                        "      traffic r{}l{} s{:.1} lat{:+.2} v{:.1} active {} d {d:.1}",
                        t.lane.road.0, t.lane.index, t.longitudinal, t.lateral, t.speed, t.active
                    );
                }
            }
            for o in env.objects() {
                let d = (o.footprint.center - pos).norm();
                if d < 50.0 {
                    println!("      object {:?} at d {d:.1}", o.kind);
                }
            }
        }
        if step.terminated || step.truncated {
            println!("end: arrive {} after {n}", step.info.arrive_dest);
            break;
        }
    }
    Ok(())
}
