//! Shared by the fixture tests: the fixtures written by `ros2/fixtures-gen/generate.py`
//! (rosbags), and building each pinned message from the field values the fixture lists.

#![allow(dead_code)]
// each test crate uses a different part
// Test helpers outside #[test] functions: a failure in one is a test failure.
#![allow(clippy::panic, clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use hdsac_ros2::msgs::*;
use serde_json::Value;

pub fn fixtures_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

pub fn cdr_json() -> Value {
    let path = fixtures_dir().join("cdr.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

/// One serialised message of the fixture set.
pub struct Fixture {
    pub name: String,
    pub type_name: String,
    pub little_endian: bool,
    pub bytes: Vec<u8>,
    pub value: Value,
}

pub fn fixtures() -> Vec<Fixture> {
    let doc = cdr_json();
    let list = doc["fixtures"]
        .as_array()
        .unwrap_or_else(|| panic!("no fixtures"));
    list.iter()
        .map(|f| {
            let file = fixtures_dir().join(f["file"].as_str().unwrap_or_default());
            Fixture {
                name: f["name"].as_str().unwrap_or_default().to_owned(),
                type_name: f["type"].as_str().unwrap_or_default().to_owned(),
                little_endian: match f["endian"].as_str() {
                    Some("little") => true,
                    Some("big") => false,
                    other => panic!("endian {other:?}"),
                },
                bytes: std::fs::read(&file).unwrap_or_else(|e| panic!("{file:?}: {e}")),
                value: f["value"].clone(),
            }
        })
        .collect()
}

/// A pinned message built from the field values of a fixture (JSON object, ROS field names).
pub trait FromJson: Sized {
    fn from_json(v: &Value) -> Self;
}

fn field<'a>(v: &'a Value, name: &str) -> &'a Value {
    v.get(name)
        .unwrap_or_else(|| panic!("field {name} missing in {v}"))
}
fn f64_(v: &Value, name: &str) -> f64 {
    field(v, name)
        .as_f64()
        .unwrap_or_else(|| panic!("{name}: not a number"))
}
fn f32_(v: &Value, name: &str) -> f32 {
    let x = f64_(v, name);
    let y = x as f32;
    assert_eq!(f64::from(y), x, "{name}: {x} is not an f32");
    y
}
fn i32_(v: &Value, name: &str) -> i32 {
    let x = field(v, name)
        .as_i64()
        .unwrap_or_else(|| panic!("{name}: not an integer"));
    i32::try_from(x).unwrap_or_else(|_| panic!("{name}: {x} out of range"))
}
fn u32_(v: &Value, name: &str) -> u32 {
    let x = field(v, name)
        .as_u64()
        .unwrap_or_else(|| panic!("{name}: not an integer"));
    u32::try_from(x).unwrap_or_else(|_| panic!("{name}: {x} out of range"))
}
fn u8_(v: &Value, name: &str) -> u8 {
    let x = field(v, name)
        .as_u64()
        .unwrap_or_else(|| panic!("{name}: not an integer"));
    u8::try_from(x).unwrap_or_else(|_| panic!("{name}: {x} out of range"))
}
fn bool_(v: &Value, name: &str) -> bool {
    field(v, name)
        .as_bool()
        .unwrap_or_else(|| panic!("{name}: not a bool"))
}
fn string(v: &Value, name: &str) -> String {
    field(v, name)
        .as_str()
        .unwrap_or_else(|| panic!("{name}: not a string"))
        .to_owned()
}
fn nested<T: FromJson>(v: &Value, name: &str) -> T {
    T::from_json(field(v, name))
}
fn list<T: FromJson>(v: &Value, name: &str) -> Vec<T> {
    field(v, name)
        .as_array()
        .unwrap_or_else(|| panic!("{name}: not a list"))
        .iter()
        .map(T::from_json)
        .collect()
}
fn covariance(v: &Value) -> [f64; 36] {
    let items = field(v, "covariance")
        .as_array()
        .unwrap_or_else(|| panic!("covariance"));
    assert_eq!(items.len(), 36);
    let mut c = [0.0; 36];
    for (x, item) in c.iter_mut().zip(items) {
        *x = item
            .as_f64()
            .unwrap_or_else(|| panic!("covariance element"));
    }
    c
}

impl FromJson for Time {
    fn from_json(v: &Value) -> Self {
        Self {
            sec: i32_(v, "sec"),
            nanosec: u32_(v, "nanosec"),
        }
    }
}
impl FromJson for Header {
    fn from_json(v: &Value) -> Self {
        Self {
            stamp: nested(v, "stamp"),
            frame_id: string(v, "frame_id"),
        }
    }
}
impl FromJson for Bool {
    fn from_json(v: &Value) -> Self {
        Self {
            data: bool_(v, "data"),
        }
    }
}
impl FromJson for StringMsg {
    fn from_json(v: &Value) -> Self {
        Self {
            data: string(v, "data"),
        }
    }
}
impl FromJson for Point {
    fn from_json(v: &Value) -> Self {
        Self {
            x: f64_(v, "x"),
            y: f64_(v, "y"),
            z: f64_(v, "z"),
        }
    }
}
impl FromJson for Vector3 {
    fn from_json(v: &Value) -> Self {
        Self {
            x: f64_(v, "x"),
            y: f64_(v, "y"),
            z: f64_(v, "z"),
        }
    }
}
impl FromJson for Quaternion {
    fn from_json(v: &Value) -> Self {
        Self {
            x: f64_(v, "x"),
            y: f64_(v, "y"),
            z: f64_(v, "z"),
            w: f64_(v, "w"),
        }
    }
}
impl FromJson for Pose {
    fn from_json(v: &Value) -> Self {
        Self {
            position: nested(v, "position"),
            orientation: nested(v, "orientation"),
        }
    }
}
impl FromJson for PoseWithCovariance {
    fn from_json(v: &Value) -> Self {
        Self {
            pose: nested(v, "pose"),
            covariance: covariance(v),
        }
    }
}
impl FromJson for Twist {
    fn from_json(v: &Value) -> Self {
        Self {
            linear: nested(v, "linear"),
            angular: nested(v, "angular"),
        }
    }
}
impl FromJson for TwistWithCovariance {
    fn from_json(v: &Value) -> Self {
        Self {
            twist: nested(v, "twist"),
            covariance: covariance(v),
        }
    }
}
impl FromJson for Odometry {
    fn from_json(v: &Value) -> Self {
        Self {
            header: nested(v, "header"),
            child_frame_id: string(v, "child_frame_id"),
            pose: nested(v, "pose"),
            twist: nested(v, "twist"),
        }
    }
}
impl FromJson for ObjectHypothesis {
    fn from_json(v: &Value) -> Self {
        Self {
            class_id: string(v, "class_id"),
            score: f64_(v, "score"),
        }
    }
}
impl FromJson for ObjectHypothesisWithPose {
    fn from_json(v: &Value) -> Self {
        Self {
            hypothesis: nested(v, "hypothesis"),
            pose: nested(v, "pose"),
        }
    }
}
impl FromJson for BoundingBox3D {
    fn from_json(v: &Value) -> Self {
        Self {
            center: nested(v, "center"),
            size: nested(v, "size"),
        }
    }
}
impl FromJson for Detection3D {
    fn from_json(v: &Value) -> Self {
        Self {
            header: nested(v, "header"),
            results: list(v, "results"),
            bbox: nested(v, "bbox"),
            id: string(v, "id"),
        }
    }
}
impl FromJson for Detection3DArray {
    fn from_json(v: &Value) -> Self {
        Self {
            header: nested(v, "header"),
            detections: list(v, "detections"),
        }
    }
}
impl FromJson for AckermannDrive {
    fn from_json(v: &Value) -> Self {
        Self {
            steering_angle: f32_(v, "steering_angle"),
            steering_angle_velocity: f32_(v, "steering_angle_velocity"),
            speed: f32_(v, "speed"),
            acceleration: f32_(v, "acceleration"),
            jerk: f32_(v, "jerk"),
        }
    }
}
impl FromJson for AckermannDriveStamped {
    fn from_json(v: &Value) -> Self {
        Self {
            header: nested(v, "header"),
            drive: nested(v, "drive"),
        }
    }
}
impl FromJson for OrientedBox {
    fn from_json(v: &Value) -> Self {
        Self {
            id: string(v, "id"),
            center: nested(v, "center"),
            size: nested(v, "size"),
            velocity: nested(v, "velocity"),
        }
    }
}
impl FromJson for OrientedBoxArray {
    fn from_json(v: &Value) -> Self {
        Self {
            header: nested(v, "header"),
            boxes: list(v, "boxes"),
        }
    }
}
impl FromJson for RouteCheckpoint {
    fn from_json(v: &Value) -> Self {
        Self {
            position: nested(v, "position"),
            command: u8_(v, "command"),
        }
    }
}
impl FromJson for Route {
    fn from_json(v: &Value) -> Self {
        Self {
            header: nested(v, "header"),
            checkpoints: list(v, "checkpoints"),
        }
    }
}
impl FromJson for SteerThrottleBrake {
    fn from_json(v: &Value) -> Self {
        Self {
            header: nested(v, "header"),
            steer: f32_(v, "steer"),
            throttle: f32_(v, "throttle"),
            brake: f32_(v, "brake"),
        }
    }
}

/// Calls `$f::<T>($($arg),*)` for the pinned type whose TYPE_NAME is `$name` (every pinned type
/// listed once here, so a test iterating over the fixtures reaches each).
#[macro_export]
macro_rules! with_type {
    ($name:expr, $f:ident $args:tt) => {{
        use hdsac_ros2::msgs::*;
        let name: &str = $name;
        $crate::with_type!(@each name, $f $args;
            Time, Header, Bool, StringMsg, Point, Quaternion, Pose, PoseWithCovariance, Vector3,
            Twist, TwistWithCovariance, Odometry, ObjectHypothesis, ObjectHypothesisWithPose,
            BoundingBox3D, Detection3D, Detection3DArray, AckermannDrive, AckermannDriveStamped,
            OrientedBox, OrientedBoxArray, RouteCheckpoint, Route, SteerThrottleBrake)
    }};
    (@each $name:ident, $f:ident $args:tt; $($t:ty),*) => {{
        $(
            if $name == <$t as RosMessage>::TYPE_NAME {
                $f::<$t> $args
            } else
        )*
        {
            panic!("{} is not a pinned type", $name)
        }
    }};
}

/// Every pinned type name, from the same list as `with_type!`.
pub fn pinned_type_names() -> Vec<&'static str> {
    fn name<T: RosMessage>() -> &'static str {
        T::TYPE_NAME
    }
    let mut names = Vec::new();
    macro_rules! push {
        ($($t:ty),*) => { $( names.push(name::<$t>()); )* };
    }
    push!(
        Time,
        Header,
        Bool,
        StringMsg,
        Point,
        Quaternion,
        Pose,
        PoseWithCovariance,
        Vector3,
        Twist,
        TwistWithCovariance,
        Odometry,
        ObjectHypothesis,
        ObjectHypothesisWithPose,
        BoundingBox3D,
        Detection3D,
        Detection3DArray,
        AckermannDrive,
        AckermannDriveStamped,
        OrientedBox,
        OrientedBoxArray,
        RouteCheckpoint,
        Route,
        SteerThrottleBrake
    );
    names
}

/// Whether a type contains a sequence anywhere (a cut inside one may read as a count the bytes
/// left cannot hold rather than as a truncation).
pub fn has_sequence(desc: &TypeDescription) -> bool {
    desc.fields.iter().any(|f| {
        f.shape == Shape::Sequence || matches!(f.kind, FieldKind::Nested(d) if has_sequence(d))
    })
}
