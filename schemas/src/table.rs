//! The Arrow schema of a replay table and the table format version.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use arrow_schema::{DataType, Field, Schema};

/// `major.minor`: readers accept any minor of their major (new minors only add optional
/// things) and refuse a newer major.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct FormatVersion {
    pub major: u32,
    pub minor: u32,
}

/// Version written by this build.
pub const TABLE_FORMAT_VERSION: FormatVersion = FormatVersion { major: 1, minor: 0 };

impl fmt::Display for FormatVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}", self.major, self.minor)
    }
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("format version {text:?} is not MAJOR.MINOR")]
pub struct FormatVersionParseError {
    pub text: String,
}

impl FromStr for FormatVersion {
    type Err = FormatVersionParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || FormatVersionParseError { text: s.to_owned() };
        let (major, minor) = s.split_once('.').ok_or_else(err)?;
        Ok(Self {
            major: major.parse().map_err(|_| err())?,
            minor: minor.parse().map_err(|_| err())?,
        })
    }
}

impl serde::Serialize for FormatVersion {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for FormatVersion {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// Column names, in schema order.
pub mod columns {
    pub const EPISODE_ID: &str = "episode_id";
    pub const STEP: &str = "step";
    pub const STAMP_NS: &str = "stamp_ns";
    pub const VEHICLE_ID: &str = "vehicle_id";
    pub const SOURCE: &str = "source";
    pub const OBS: &str = "obs";
    pub const NEXT_OBS: &str = "next_obs";
    pub const ACTION_NOVICE: &str = "action_novice";
    pub const ACTION_HUMAN: &str = "action_human";
    pub const ACTION_BEHAVIOR: &str = "action_behavior";
    pub const TAKEOVER: &str = "takeover";
    pub const TAKEOVER_START: &str = "takeover_start";
    pub const REWARD: &str = "reward";
    pub const COST: &str = "cost";
    pub const TERMINATED: &str = "terminated";
    pub const TRUNCATED: &str = "truncated";
    pub const POLICY_VERSION: &str = "policy_version";
    /// Columns holding float vectors (written with BYTE_STREAM_SPLIT, no dictionary).
    pub const FLOAT_LISTS: [&str; 5] =
        [OBS, NEXT_OBS, ACTION_NOVICE, ACTION_HUMAN, ACTION_BEHAVIOR];
}

/// Schema metadata key holding the format version.
pub const METADATA_FORMAT_VERSION: &str = "hdsac.table_format_version";

/// Name of the element field inside the fixed-size lists.
pub const LIST_ITEM: &str = "item";

fn f32_list(name: &str, len: usize, nullable: bool) -> Field {
    // Lengths beyond i32 cannot be represented by Arrow; clamp so a corrupt dims value gives
    // a schema mismatch later rather than a panic here.
    let len = i32::try_from(len).unwrap_or(i32::MAX);
    Field::new(
        name,
        DataType::FixedSizeList(
            Arc::new(Field::new(LIST_ITEM, DataType::Float32, false)),
            len,
        ),
        nullable,
    )
}

/// Arrow schema of a replay table with observations of `obs_dim` and actions of `action_dim`.
/// One row per transition; `action_human` is null where no human action was given.
#[must_use]
pub fn replay_table_schema(obs_dim: usize, action_dim: usize) -> Schema {
    use columns::*;
    let fields = vec![
        Field::new(EPISODE_ID, DataType::UInt64, false),
        Field::new(STEP, DataType::UInt32, false),
        Field::new(STAMP_NS, DataType::Int64, false),
        Field::new(VEHICLE_ID, DataType::Utf8, false),
        Field::new(SOURCE, DataType::Utf8, false),
        f32_list(OBS, obs_dim, false),
        f32_list(NEXT_OBS, obs_dim, false),
        f32_list(ACTION_NOVICE, action_dim, false),
        f32_list(ACTION_HUMAN, action_dim, true),
        f32_list(ACTION_BEHAVIOR, action_dim, false),
        Field::new(TAKEOVER, DataType::Boolean, false),
        Field::new(TAKEOVER_START, DataType::Boolean, false),
        Field::new(REWARD, DataType::Float32, false),
        Field::new(COST, DataType::Float32, false),
        Field::new(TERMINATED, DataType::Boolean, false),
        Field::new(TRUNCATED, DataType::Boolean, false),
        Field::new(POLICY_VERSION, DataType::UInt64, false),
    ];
    let metadata: std::collections::HashMap<String, String> = [(
        METADATA_FORMAT_VERSION.to_owned(),
        TABLE_FORMAT_VERSION.to_string(),
    )]
    .into_iter()
    .collect();
    Schema::new_with_metadata(fields, metadata)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_version_parses_and_orders() {
        let v: FormatVersion = "2.10".parse().expect("parses");
        assert_eq!(
            v,
            FormatVersion {
                major: 2,
                minor: 10
            }
        );
        assert!(v > TABLE_FORMAT_VERSION);
        assert!("2".parse::<FormatVersion>().is_err());
        assert!("a.1".parse::<FormatVersion>().is_err());
        assert_eq!(serde_json::to_string(&v).expect("json"), "\"2.10\"");
    }

    #[test]
    fn schema_has_the_contract_columns() {
        let s = replay_table_schema(259, 2);
        let names: Vec<_> = s.fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(names.len(), 17);
        assert_eq!(names[0], columns::EPISODE_ID);
        assert!(
            s.field_with_name(columns::ACTION_HUMAN)
                .expect("present")
                .is_nullable()
        );
        assert_eq!(
            s.field_with_name(columns::OBS)
                .expect("present")
                .data_type(),
            &DataType::FixedSizeList(
                Arc::new(Field::new(LIST_ITEM, DataType::Float32, false)),
                259
            )
        );
    }
}
