//! Bad input never panics a decoder, and a cut message reads as truncated.

// Test helpers outside #[test] functions: a failure in one is a test failure.
#![allow(clippy::panic, clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{fixtures, has_sequence};
use hdsac_ros2::cdr::{CdrError, Endian};
use hdsac_ros2::msgs::*;
use proptest::prelude::*;

fn decode_any<T: RosMessage>(bytes: &[u8]) -> Option<CdrError> {
    T::from_cdr(bytes).err()
}

fn decode_all(bytes: &[u8]) {
    for name in common::pinned_type_names() {
        let _ = with_type!(name, decode_any(bytes));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(
        header in prop_oneof![Just(vec![0u8, 1, 0, 0]), Just(vec![0u8, 0, 0, 0]), Just(vec![])],
        tail in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        let mut bytes = header;
        bytes.extend(tail);
        decode_all(&bytes);
    }

    #[test]
    fn mutated_fixtures_never_panic(
        pick in any::<prop::sample::Index>(),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let all = fixtures();
        let f = &all[pick.index(all.len())];
        let mut bytes = f.bytes.clone();
        for (at, value) in edits {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        decode_all(&bytes);
    }
}

fn cut_everywhere<T: RosMessage + std::fmt::Debug>(name: &str, bytes: &[u8]) {
    let sequences = has_sequence(T::DESCRIPTION);
    for len in 0..bytes.len() {
        match T::from_cdr(&bytes[..len]) {
            Err(CdrError::Truncated { .. }) => {}
            // A cut inside a sequence's elements leaves a count the bytes left cannot hold.
            Err(CdrError::SequenceTooLong { .. }) if sequences => {}
            other => panic!("{name} cut to {len} of {}: {other:?}", bytes.len()),
        }
    }
}

#[test]
fn every_fixture_cut_short_is_truncated() {
    for f in fixtures() {
        with_type!(&f.type_name, cut_everywhere(&f.name, &f.bytes));
    }
}

#[test]
fn a_cut_outside_sequences_reports_truncated_even_in_types_with_sequences() {
    // Route with four checkpoints cut inside the header's frame id, and inside its last
    // checkpoint (the count of 4 still fits the bytes then: 4 * 25 <= what is left).
    let route = Route {
        header: Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "map".into(),
        },
        checkpoints: vec![RouteCheckpoint::default(); 4],
    };
    let bytes = route.to_cdr(Endian::Little);
    assert!(matches!(
        Route::from_cdr(&bytes[..14]),
        Err(CdrError::Truncated { .. })
    ));
    assert!(matches!(
        Route::from_cdr(&bytes[..bytes.len() - 1]),
        Err(CdrError::Truncated { .. })
    ));
}

#[test]
fn trailing_padding_is_tolerated_up_to_three_bytes() {
    let odom = Odometry::default();
    let mut bytes = odom.to_cdr(Endian::Big);
    bytes.extend([0, 0, 0]);
    assert_eq!(Odometry::from_cdr(&bytes), Ok(odom.clone()));
    bytes.push(0);
    assert_eq!(
        Odometry::from_cdr(&bytes),
        Err(CdrError::TrailingBytes { count: 4 })
    );
}

#[test]
fn an_invalid_bool_is_refused() {
    assert_eq!(
        Bool::from_cdr(&[0, 1, 0, 0, 2]),
        Err(CdrError::InvalidBool {
            offset: 4,
            value: 2
        })
    );
}

// ---- random messages round-trip ---------------------------------------------------------------

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![any::<i32>().prop_map(f64::from), -1e6f64..1e6]
}

fn header() -> impl Strategy<Value = Header> {
    (any::<i32>(), any::<u32>(), "[a-z_]{0,12}").prop_map(|(sec, nanosec, frame_id)| Header {
        stamp: Time { sec, nanosec },
        frame_id,
    })
}

fn point() -> impl Strategy<Value = Point> {
    (finite(), finite(), finite()).prop_map(|(x, y, z)| Point { x, y, z })
}

fn vector3() -> impl Strategy<Value = Vector3> {
    (finite(), finite(), finite()).prop_map(|(x, y, z)| Vector3 { x, y, z })
}

fn pose() -> impl Strategy<Value = Pose> {
    (point(), finite(), finite(), finite(), finite()).prop_map(|(position, x, y, z, w)| Pose {
        position,
        orientation: Quaternion { x, y, z, w },
    })
}

fn pose_cov() -> impl Strategy<Value = PoseWithCovariance> {
    (pose(), finite()).prop_map(|(pose, base)| PoseWithCovariance {
        pose,
        covariance: std::array::from_fn(|i| base + i as f64),
    })
}

fn detection() -> impl Strategy<Value = Detection3D> {
    (
        header(),
        proptest::collection::vec(("\\PC{0,9}", finite(), pose_cov()), 0..4),
        pose(),
        vector3(),
        "[a-z0-9-]{0,7}",
    )
        .prop_map(|(header, results, center, size, id)| Detection3D {
            header,
            results: results
                .into_iter()
                .map(|(class_id, score, pose)| ObjectHypothesisWithPose {
                    hypothesis: ObjectHypothesis { class_id, score },
                    pose,
                })
                .collect(),
            bbox: BoundingBox3D { center, size },
            id,
        })
}

fn endian() -> impl Strategy<Value = Endian> {
    prop_oneof![Just(Endian::Little), Just(Endian::Big)]
}

fn round_trip_and_cut<T: RosMessage + PartialEq + std::fmt::Debug>(msg: &T, endian: Endian) {
    let bytes = msg.to_cdr(endian);
    assert_eq!(T::from_cdr(&bytes).as_ref(), Ok(msg));
    cut_everywhere::<T>(T::TYPE_NAME, &bytes);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn detections_round_trip(
        header in header(),
        detections in proptest::collection::vec(detection(), 0..4),
        endian in endian(),
    ) {
        round_trip_and_cut(&Detection3DArray { header, detections }, endian);
    }

    #[test]
    fn routes_round_trip(
        header in header(),
        checkpoints in proptest::collection::vec((point(), any::<u8>()), 0..6),
        endian in endian(),
    ) {
        let checkpoints = checkpoints
            .into_iter()
            .map(|(position, command)| RouteCheckpoint { position, command })
            .collect();
        round_trip_and_cut(&Route { header, checkpoints }, endian);
    }

    #[test]
    fn boxes_and_odometry_round_trip(
        header in header(),
        boxes in proptest::collection::vec(("[a-z]{0,5}", pose(), vector3(), vector3()), 0..4),
        child in "[a-z_]{0,9}",
        pose in pose_cov(),
        endian in endian(),
    ) {
        let boxes = boxes
            .into_iter()
            .map(|(id, center, size, velocity)| OrientedBox { id, center, size, velocity })
            .collect();
        round_trip_and_cut(&OrientedBoxArray { header: header.clone(), boxes }, endian);
        let odom = Odometry { header, child_frame_id: child, pose, ..Odometry::default() };
        round_trip_and_cut(&odom, endian);
    }
}
