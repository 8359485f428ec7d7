//! Damaged recordings: ingest never panics and keeps exactly the messages before the damage.

use std::collections::BTreeSet;
use std::sync::OnceLock;

use hdsac_ingest::mcap_read::ChunkSpan;
use hdsac_ingest::pipeline::RecordingRead;
use hdsac_ingest::synth::{SynthConfig, expected_stats, record_to_vec};
use hdsac_ingest::{AssemblerConfig, DecoderRegistry, ReadLimits, RecorderOptions, read_recording};
use proptest::prelude::*;

struct Fixture {
    bytes: Vec<u8>,
    transitions: usize,
    chunks: Vec<ChunkSpan>,
}

#[allow(clippy::unwrap_used)] // test fixture: a failure here is a test failure
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let cfg = SynthConfig {
            vehicles: 3,
            episodes_per_vehicle: 2,
            steps_per_episode: 30,
            obs_dim: 12,
            ..SynthConfig::default()
        };
        let opts = RecorderOptions {
            chunk_messages: 25,
            ..RecorderOptions::default()
        };
        let bytes = record_to_vec(cfg, opts).unwrap();
        let clean = read(&bytes);
        assert_eq!(clean.columns.len() as u64, expected_stats(&cfg).transitions);
        Fixture {
            transitions: clean.columns.len(),
            chunks: clean.scan.chunks.clone(),
            bytes,
        }
    })
}

fn read(bytes: &[u8]) -> RecordingRead {
    read_recording(
        bytes,
        "p.mcap",
        &DecoderRegistry::hdsac(),
        AssemblerConfig::default(),
        &ReadLimits::default(),
    )
}

/// End of the last chunk that lies wholly before `offset` (the good prefix).
fn good_prefix(f: &Fixture, offset: usize) -> usize {
    f.chunks
        .iter()
        .map(|c| c.end as usize)
        .filter(|&e| e <= offset)
        .max()
        .unwrap_or(0)
}

fn keys(r: &RecordingRead) -> BTreeSet<(String, u64, u32)> {
    let c = &r.columns;
    (0..c.len())
        .map(|i| (c.vehicle_id[i].clone(), c.episode_id[i], c.step[i]))
        .collect()
}

#[test]
fn truncation_sweep_is_monotone_and_exact() {
    let f = fixture();
    assert!(f.chunks.len() > 10);
    let mut last = 0;
    for cut in (0..=f.bytes.len()).step_by(53).chain([f.bytes.len()]) {
        let r = read(&f.bytes[..cut]);
        let n = r.columns.len();
        assert!(
            n >= last,
            "transitions fell from {last} to {n} at cut {cut}"
        );
        last = n;
        // Exactly what the complete chunks before the cut give: nothing lost, nothing invented.
        let prefix = read(&f.bytes[..good_prefix(f, cut)]);
        assert_eq!(r.columns, prefix.columns, "cut {cut}");
    }
    assert_eq!(last, f.transitions);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn truncated_anywhere_keeps_the_good_prefix(cuts in proptest::collection::vec(0.0f64..=1.0, 1..6)) {
        let f = fixture();
        let mut offsets: Vec<usize> = cuts.iter().map(|c| (c * f.bytes.len() as f64) as usize).collect();
        offsets.sort_unstable();
        let mut last = 0;
        for cut in offsets {
            let r = read(&f.bytes[..cut]);
            prop_assert!(r.columns.len() >= last);
            last = r.columns.len();
            let prefix = read(&f.bytes[..good_prefix(f, cut)]);
            prop_assert_eq!(&r.columns, &prefix.columns);
            if cut < f.bytes.len() {
                prop_assert!(!r.scan.complete && r.scan.truncated);
            }
        }
    }

    #[test]
    fn flipped_bytes_cost_only_what_follows_the_damage(
        flips in proptest::collection::vec((0.0f64..1.0, 1u8..=255), 1..4),
    ) {
        let f = fixture();
        let mut bytes = f.bytes.clone();
        let mut first = usize::MAX;
        for (at, mask) in &flips {
            let i = ((*at * bytes.len() as f64) as usize).min(bytes.len() - 1);
            bytes[i] ^= mask;
            first = first.min(i);
        }
        let r = read(&bytes);
        prop_assert!(r.columns.len() <= f.transitions);
        prop_assert!(r.columns.validate().is_ok());
        prop_assert!(r.columns.obs.iter().chain(&r.columns.next_obs).all(|x| x.is_finite()));
        // Every transition of the chunks before the first flipped byte is still there.
        let before = keys(&read(&f.bytes[..good_prefix(f, first)]));
        let got = keys(&r);
        prop_assert!(before.is_subset(&got), "lost {} transitions before offset {}",
            before.difference(&got).count(), first);
    }

    #[test]
    fn random_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..2048), magic in any::<bool>()) {
        let mut bytes = if magic { b"\x89MCAP0\r\n".to_vec() } else { Vec::new() };
        bytes.extend(data);
        let r = read(&bytes);
        prop_assert!(r.columns.is_empty());
    }
}
