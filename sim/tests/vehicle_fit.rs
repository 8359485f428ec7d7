//! A development harness, not a check: replays MetaDrive probe traces (written by
//! `bridges/metadrive/conform.py --dynamics-probe OUT`, converted to text) through the native
//! ego and prints, per trace, the largest position, heading and speed gap. Run with
//! `HDSAC_MD_TRACES=/path/md.txt cargo test -p hdsac-sim --test vehicle_fit -- --ignored --nocapture`.

use hdsac_sim::geom::Vec2;
use hdsac_sim::vehicle::{EgoState, VehicleParams};

fn env_f(name: &str) -> Option<f64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

#[test]
#[ignore = "needs MetaDrive traces (HDSAC_MD_TRACES)"]
fn replay_metadrive_traces() {
    let Ok(path) = std::env::var("HDSAC_MD_TRACES") else {
        return;
    };
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let filter = std::env::var("HDSAC_FIT_FILTER").unwrap_or_default();
    let (mut tot_p, mut tot_h) = (0.0, 0.0);
    while let Some(head) = lines.next() {
        let f: Vec<&str> = head.split_whitespace().collect();
        let (name, engine, brake, n): (&str, f64, f64, usize) = (
            f[1],
            f[2].parse().unwrap(),
            f[3].parse().unwrap(),
            f[4].parse().unwrap(),
        );
        let v0: Vec<f64> = lines
            .next()
            .unwrap()
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        let mut p = VehicleParams::metadrive_default(engine, brake, 80.0);
        if let Some(v) = env_f("FIT_IZ") {
            p.yaw_inertia = v;
        }
        if let Some(v) = env_f("FIT_CF") {
            p.cornering_front = v;
        }
        if let Some(v) = env_f("FIT_CR") {
            p.cornering_rear = v;
        }
        if let Some(v) = env_f("FIT_MU") {
            p.friction = v;
        }
        let mut s = EgoState::at_rest(Vec2::new(v0[0], v0[1]), v0[2]);
        let (mut mp, mut mh, mut mv) = (0.0_f64, 0.0_f64, 0.0_f64);
        let mut hs = Vec::new();
        for _ in 0..n {
            let r: Vec<f64> = lines
                .next()
                .unwrap()
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            s.step(&p, [r[0], r[1]]);
            let dp = (s.position - Vec2::new(r[2], r[3])).norm();
            let dh = (s.heading - r[4]).abs();
            let dv = (s.speed() - r[5].hypot(r[6])).abs() * 3.6;
            mp = mp.max(dp);
            mh = mh.max(dh);
            mv = mv.max(dv);
            hs.push((s.heading, r[4]));
        }
        if name.contains(&filter) {
            tot_p += mp;
            tot_h += mh;
            println!("{name:24} pos {mp:7.3} m  head {mh:6.3} rad  speed {mv:6.2} km/h");
            if std::env::var("FIT_VERBOSE").is_ok() {
                let d: Vec<String> = hs
                    .windows(2)
                    .take(60)
                    .map(|w| format!("{:.4}/{:.4}", w[1].0 - w[0].0, w[1].1 - w[0].1))
                    .collect();
                println!("   dh native/md {}", d.join(" "));
            }
        }
    }
    println!("TOTAL pos {tot_p:.3} head {tot_h:.3}");
}
