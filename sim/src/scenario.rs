//! Scenario sets: which map/traffic seeds episodes are drawn from.

use crate::error::SimError;

/// A contiguous, inclusive range of scenario seeds. Episodes cycle through it in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ScenarioSet {
    pub first: u64,
    pub last: u64,
}

impl ScenarioSet {
    /// H-DSAC's training scenarios: 20 seeds from 100 (the paper's `start_seed` 100).
    pub const TRAIN: Self = Self {
        first: 100,
        last: 119,
    };
    /// Held-out evaluation seeds from 1000 (PVP's protocol).
    pub const TEST: Self = Self {
        first: 1000,
        last: 1009,
    };
    /// Held-out seeds for choosing among policies (in neither `TRAIN` nor `TEST`).
    pub const VALIDATION: Self = Self {
        first: 1010,
        last: 1059,
    };

    /// The most seeds a parsed set may hold (2^32): a larger range is a typo or a wrapped
    /// number, never a set of maps anyone drives.
    pub const MAX_LEN: u64 = 1 << 32;

    /// Parses `"train"`, `"test"`, or an inclusive range `"A..B"` (A <= B, at most
    /// [`ScenarioSet::MAX_LEN`] seeds).
    ///
    /// # Errors
    /// [`SimError::InvalidScenarioSet`] for anything else.
    pub fn parse(spec: &str) -> Result<Self, SimError> {
        let bad = |reason| SimError::InvalidScenarioSet {
            spec: spec.to_owned(),
            reason,
        };
        match spec.trim() {
            "train" => Ok(Self::TRAIN),
            "test" => Ok(Self::TEST),
            other => {
                let (a, b) = other
                    .split_once("..")
                    .ok_or(bad("expected train, test or A..B"))?;
                let first: u64 = a.trim().parse().map_err(|_| bad("A is not a seed"))?;
                let last: u64 = b.trim().parse().map_err(|_| bad("B is not a seed"))?;
                if first > last {
                    return Err(bad("A must not exceed B"));
                }
                let set = Self { first, last };
                if set.len() > Self::MAX_LEN {
                    return Err(bad("more seeds than any run can drive (at most 2^32)"));
                }
                Ok(set)
            }
        }
    }

    /// Number of seeds in the set: never 0, and `u64::MAX` for the one set that holds more
    /// (`0..=u64::MAX`; [`ScenarioSet::parse`] refuses sets over [`ScenarioSet::MAX_LEN`]). A set
    /// built with `first > last` counts as its first seed alone.
    #[must_use]
    pub fn len(&self) -> u64 {
        self.last.saturating_sub(self.first).saturating_add(1)
    }

    /// Never empty (kept for clippy's `len_without_is_empty`).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The seed of the `episode`-th episode (0-based), cycling through the set.
    #[must_use]
    pub fn seed_for_episode(&self, episode: u64) -> u64 {
        self.first + episode % self.len()
    }

    /// All seeds in order.
    pub fn seeds(&self) -> impl Iterator<Item = u64> {
        self.first..=self.last
    }
}

/// As people write a seed set: `seeds 1010-1059`, or `seed 1003` for one.
impl std::fmt::Display for ScenarioSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.first == self.last {
            write!(f, "seed {}", self.first)
        } else {
            write!(f, "seeds {}-{}", self.first, self.last)
        }
    }
}

impl std::str::FromStr for ScenarioSet {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_is_written_as_people_write_it() {
        assert_eq!(ScenarioSet::VALIDATION.to_string(), "seeds 1010-1059");
        assert_eq!(
            ScenarioSet::parse("1003..1003").unwrap().to_string(),
            "seed 1003"
        );
    }

    #[test]
    fn parses_named_sets_and_ranges() {
        let train = ScenarioSet::parse("train").unwrap();
        assert_eq!(
            train.seeds().collect::<Vec<_>>(),
            (100..=119).collect::<Vec<_>>()
        );
        assert_eq!(ScenarioSet::parse("test").unwrap().len(), 10);
        assert_eq!(
            ScenarioSet::parse("5..7").unwrap(),
            ScenarioSet { first: 5, last: 7 }
        );
        for bad in ["", "7..5", "x..3", "trainx", "1..", "..2"] {
            assert!(ScenarioSet::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn huge_sets_are_refused_and_never_overflow() {
        let all = format!("0..{}", u64::MAX);
        let e = ScenarioSet::parse(&all).unwrap_err().to_string();
        assert!(e.contains("2^32"), "{e}");
        assert!(ScenarioSet::parse(&format!("0..{}", ScenarioSet::MAX_LEN)).is_err());
        let most = ScenarioSet::parse(&format!("5..{}", ScenarioSet::MAX_LEN + 4)).unwrap();
        assert_eq!(most.len(), ScenarioSet::MAX_LEN);
        // Built directly (a session file), the count saturates instead of wrapping to 0.
        let wide = ScenarioSet {
            first: 0,
            last: u64::MAX,
        };
        assert_eq!(wide.len(), u64::MAX);
        assert_eq!(wide.seed_for_episode(7), 7);
        let backwards = ScenarioSet { first: 9, last: 3 };
        assert_eq!((backwards.len(), backwards.seed_for_episode(4)), (1, 9));
    }

    #[test]
    fn episodes_cycle_through_seeds() {
        let s = ScenarioSet::parse("10..12").unwrap();
        let seeds: Vec<u64> = (0..7).map(|e| s.seed_for_episode(e)).collect();
        assert_eq!(seeds, vec![10, 11, 12, 10, 11, 12, 10]);
    }
}
