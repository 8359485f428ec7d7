//! Range checks of the simulator's user-given numbers (`[env]`, `[human.expert]`,
//! `[human.takeover]`), at parse time: a value out of range is an error naming the field and
//! its allowed range, never a hang, a panic or a silent default later.

use crate::env::EnvConfig;
use crate::expert::ExpertConfig;
use crate::takeover::TakeoverConfig;

/// A user-given number outside its allowed range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field} = {value}: must be {allowed}")]
pub struct RangeError {
    /// The field as the user writes it (`env.traffic_density`).
    pub field: String,
    pub value: String,
    /// The allowed range, in words (`in [0, 1]`).
    pub allowed: String,
}

/// Builds range checks of one table; the first failing check is the error.
#[derive(Debug)]
pub struct Checks<'a> {
    prefix: &'a str,
    first: Option<RangeError>,
}

impl<'a> Checks<'a> {
    /// Checks of the fields of `prefix` (`"env"`; `""` for top-level keys).
    #[must_use]
    pub fn new(prefix: &'a str) -> Self {
        Self {
            prefix,
            first: None,
        }
    }

    fn fail(&mut self, name: &str, value: String, allowed: String) {
        if self.first.is_none() {
            let field = if self.prefix.is_empty() {
                name.to_owned()
            } else {
                format!("{}.{name}", self.prefix)
            };
            self.first = Some(RangeError {
                field,
                value,
                allowed,
            });
        }
    }

    /// `lo <= value <= hi`, finite.
    pub fn float(&mut self, name: &str, value: f64, lo: f64, hi: f64) -> &mut Self {
        if !(value.is_finite() && (lo..=hi).contains(&value)) {
            self.fail(name, value.to_string(), format!("finite, in [{lo}, {hi}]"));
        }
        self
    }

    /// `lo < value <= hi`, finite.
    pub fn positive(&mut self, name: &str, value: f64, hi: f64) -> &mut Self {
        if !(value.is_finite() && value > 0.0 && value <= hi) {
            self.fail(name, value.to_string(), format!("finite, in (0, {hi}]"));
        }
        self
    }

    /// `lo <= value <= hi` for an integer.
    pub fn int(&mut self, name: &str, value: u64, lo: u64, hi: u64) -> &mut Self {
        if !(lo..=hi).contains(&value) {
            self.fail(
                name,
                value.to_string(),
                format!("an integer in [{lo}, {hi}]"),
            );
        }
        self
    }

    /// A rule between fields, said in words.
    pub fn rule(&mut self, name: &str, value: String, holds: bool, allowed: &str) -> &mut Self {
        if !holds {
            self.fail(name, value, allowed.to_owned());
        }
        self
    }

    /// The first failing check, if any.
    ///
    /// # Errors
    /// The first check that failed.
    pub fn done(&mut self) -> Result<(), RangeError> {
        self.first.take().map_or(Ok(()), Err)
    }
}

/// Widest speeds and distances accepted anywhere (generous: the checks catch nonsense and
/// typos, not unusual experiments).
const MAX_SPEED_KMH: f64 = 300.0;
const MAX_REWARD: f64 = 1e6;

impl EnvConfig {
    /// Checks every number of `[env]` (`prefix`: how the table is named to the user).
    ///
    /// # Errors
    /// The first value out of range, with its field and the allowed range.
    pub fn check(&self, prefix: &str) -> Result<(), RangeError> {
        let map = format!("{prefix}.map");
        Checks::new(&map)
            .int(
                "blocks",
                u64::try_from(self.map.blocks).unwrap_or(u64::MAX),
                0,
                50,
            )
            .int(
                "lane_num",
                u64::try_from(self.map.lane_num).unwrap_or(u64::MAX),
                1,
                8,
            )
            .float("lane_width", self.map.lane_width, 2.0, 10.0)
            .float("accident_prob", self.map.accident_prob, 0.0, 1.0)
            .done()?;
        let mut c = Checks::new(prefix);
        c.float("traffic_density", self.traffic_density, 0.0, 1.0)
            .positive("max_speed_kmh", self.max_speed_kmh, MAX_SPEED_KMH);
        if let Some(h) = self.horizon {
            c.int("horizon", u64::from(h), 1, 1_000_000);
        }
        for (name, v) in [
            ("driving_reward", self.driving_reward),
            ("speed_reward", self.speed_reward),
            ("success_reward", self.success_reward),
            ("out_of_road_penalty", self.out_of_road_penalty),
            ("crash_vehicle_penalty", self.crash_vehicle_penalty),
            ("crash_object_penalty", self.crash_object_penalty),
        ] {
            c.float(name, v, -MAX_REWARD, MAX_REWARD);
        }
        c.done()
    }
}

impl ExpertConfig {
    /// Checks every number of the expert's knobs.
    ///
    /// # Errors
    /// The first value out of range.
    pub fn check(&self, prefix: &str) -> Result<(), RangeError> {
        let mut c = Checks::new(prefix);
        c.positive("cruise_kmh", self.cruise_kmh, MAX_SPEED_KMH)
            .positive("lateral_accel", self.lateral_accel, 20.0)
            .positive("comfort_decel", self.comfort_decel, 20.0)
            .positive("accel", self.accel, 20.0)
            .positive("max_decel", self.max_decel, 50.0)
            .float("min_gap", self.min_gap, 0.0, 100.0)
            .float("static_gap", self.static_gap, 0.0, 100.0)
            .float("time_headway", self.time_headway, 0.0, 10.0)
            .float("lateral_margin", self.lateral_margin, 0.0, 5.0)
            .float("static_margin", self.static_margin, 0.0, 5.0)
            .positive("prediction_horizon", self.prediction_horizon, 30.0)
            .positive("path_length", self.path_length, 1000.0)
            .float("stanley_gain", self.stanley_gain, 0.0, 100.0)
            .positive("lane_change_time", self.lane_change_time, 30.0)
            .int(
                "lane_change_cooldown",
                u64::from(self.lane_change_cooldown),
                0,
                100_000,
            )
            .positive("std[0]", self.std[0], 10.0)
            .positive("std[1]", self.std[1], 10.0)
            .rule(
                "comfort_decel",
                self.comfort_decel.to_string(),
                self.comfort_decel <= self.max_decel,
                "at most max_decel",
            );
        c.done()
    }
}

impl TakeoverConfig {
    /// Checks every number of the takeover knobs.
    ///
    /// # Errors
    /// The first value out of range.
    pub fn check(&self, prefix: &str) -> Result<(), RangeError> {
        let steps = |v: usize| u64::try_from(v).unwrap_or(u64::MAX);
        let mut c = Checks::new(prefix);
        c.float("free_level", self.free_level, 0.0, 1.0)
            .int(
                "safety_horizon_steps",
                steps(self.safety_horizon_steps),
                0,
                1000,
            )
            .int(
                "obstacle_horizon_steps",
                steps(self.obstacle_horizon_steps),
                0,
                1000,
            )
            .int(
                "reaction_delay_steps",
                u64::from(self.reaction_delay_steps),
                0,
                1000,
            )
            .int("min_hold_steps", u64::from(self.min_hold_steps), 1, 100_000)
            .int(
                "settle_hold_steps",
                u64::from(self.settle_hold_steps),
                0,
                100_000,
            )
            .int("stall_steps", u64::from(self.stall_steps), 0, 100_000);
        c.done()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_pass() {
        assert_eq!(EnvConfig::default().check("env"), Ok(()));
        assert_eq!(ExpertConfig::default().check("human.expert"), Ok(()));
        assert_eq!(TakeoverConfig::default().check("human.takeover"), Ok(()));
    }

    #[test]
    fn a_value_out_of_range_names_its_field_and_range() {
        for (density, ok) in [(f64::NAN, false), (-1.0, false), (1e30, false), (0.3, true)] {
            let env = EnvConfig {
                traffic_density: density,
                ..EnvConfig::default()
            };
            match env.check("env") {
                Ok(()) => assert!(ok, "{density} passed"),
                Err(e) => {
                    assert!(!ok, "{density}: {e}");
                    assert_eq!(e.field, "env.traffic_density");
                    assert!(e.to_string().contains("in [0, 1]"), "{e}");
                }
            }
        }
        let env = EnvConfig {
            max_speed_kmh: f64::INFINITY,
            ..EnvConfig::default()
        };
        assert_eq!(env.check("env").unwrap_err().field, "env.max_speed_kmh");
        let env = EnvConfig {
            max_speed_kmh: -80.0,
            ..EnvConfig::default()
        };
        assert_eq!(env.check("env").unwrap_err().field, "env.max_speed_kmh");
        let mut env = EnvConfig::default();
        env.map.lane_num = 0;
        assert_eq!(env.check("env").unwrap_err().field, "env.map.lane_num");
        let expert = ExpertConfig {
            std: [0.1, 0.0],
            ..ExpertConfig::default()
        };
        assert_eq!(
            expert.check("human.expert").unwrap_err().field,
            "human.expert.std[1]"
        );
        let takeover = TakeoverConfig {
            free_level: 2.0,
            ..TakeoverConfig::default()
        };
        assert_eq!(
            takeover.check("human.takeover").unwrap_err().to_string(),
            "human.takeover.free_level = 2: must be finite, in [0, 1]"
        );
    }

    #[test]
    fn the_first_failing_check_is_the_error() {
        let mut c = Checks::new("");
        let e = c
            .float("a", 2.0, 0.0, 1.0)
            .int("b", 9, 0, 1)
            .done()
            .unwrap_err();
        assert_eq!(e.field, "a");
        assert_eq!(Checks::new("x").int("b", 1, 0, 1).done(), Ok(()));
    }
}
