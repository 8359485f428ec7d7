//! What `hdsac experiment table1` runs: the methods of the paper's Table I, their budgets and
//! seeds, and each run's folder and commands. Written to `experiment.toml` in the experiment's
//! folder, so a rerun resumes the same experiment and refuses another one.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

/// How a method learns, which sets its budget and its data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// Environment reward, nobody supervising (`online --human none`).
    Rl,
    /// Trained on the table of the simulated human's drives (`train`).
    Offline,
    /// Live with the simulated human taking over (`online`).
    HumanInTheLoop,
}

/// A figure of the paper's Table I: mean and, where it gives one, the std over seeds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperFigure {
    pub mean: f64,
    pub std: Option<f64>,
}

const fn fig(mean: f64, std: f64) -> Option<PaperFigure> {
    Some(PaperFigure {
        mean,
        std: Some(std),
    })
}

const fn one(mean: f64) -> Option<PaperFigure> {
    Some(PaperFigure { mean, std: None })
}

/// A row of Table I (MetaDrive; `None` where the paper has "-").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperRow {
    pub human_data: Option<PaperFigure>,
    pub total_data: Option<PaperFigure>,
    pub training_cost: Option<PaperFigure>,
    pub test_return: Option<PaperFigure>,
    pub test_cost: Option<PaperFigure>,
    pub test_success: Option<PaperFigure>,
}

/// One method of the table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Method {
    /// Its name on the command line and in the table (`--methods`).
    pub name: &'static str,
    /// The `--algo` that runs it.
    pub algo: &'static str,
    pub family: Family,
    pub paper: PaperRow,
}

/// Table I's methods in its order, with its figures (`h-dsac-paper.tex`, Table I).
pub const METHODS: [Method; 9] = [
    Method {
        name: "sac",
        algo: "sac",
        family: Family::Rl,
        paper: PaperRow {
            human_data: None,
            total_data: one(1e6),
            training_cost: fig(7.94e3, 3.24e3),
            test_return: fig(350.18, 16.21),
            test_cost: fig(1.00, 0.28),
            test_success: fig(0.73, 0.13),
        },
    },
    Method {
        name: "ppo",
        algo: "ppo",
        family: Family::Rl,
        paper: PaperRow {
            human_data: None,
            total_data: one(1e6),
            training_cost: fig(45.12e3, 21.11e3),
            test_return: fig(278.65, 35.07),
            test_cost: fig(3.92, 1.91),
            test_success: fig(0.44, 0.14),
        },
    },
    Method {
        name: "dsac",
        algo: "dsac",
        family: Family::Rl,
        paper: PaperRow {
            human_data: None,
            total_data: one(1e6),
            training_cost: fig(7.44e3, 3.59e3),
            test_return: fig(349.35, 22.15),
            test_cost: fig(0.47, 0.08),
            test_success: fig(0.77, 0.09),
        },
    },
    Method {
        name: "cql",
        algo: "cql",
        family: Family::Offline,
        paper: PaperRow {
            human_data: one(50e3),
            total_data: None,
            training_cost: None,
            test_return: fig(93.12, 16.31),
            test_cost: fig(1.45, 0.15),
            test_success: fig(0.09, 0.05),
        },
    },
    Method {
        name: "bc",
        algo: "bc",
        family: Family::Offline,
        paper: PaperRow {
            human_data: one(50e3),
            total_data: None,
            training_cost: None,
            test_return: fig(59.13, 8.92),
            test_cost: fig(0.12, 0.03),
            test_success: fig(0.0, 0.0),
        },
    },
    Method {
        name: "hg-dagger",
        algo: "hg-dagger",
        family: Family::HumanInTheLoop,
        paper: PaperRow {
            human_data: one(34.9e3),
            total_data: one(50e3),
            training_cost: one(56.13),
            test_return: one(142.35),
            test_cost: one(2.1),
            test_success: one(0.30),
        },
    },
    Method {
        name: "iwr",
        algo: "iwr",
        family: Family::HumanInTheLoop,
        paper: PaperRow {
            human_data: one(37.1e3),
            total_data: one(50e3),
            training_cost: one(48.78),
            test_return: one(329.97),
            test_cost: one(4.00),
            test_success: one(0.70),
        },
    },
    Method {
        name: "pvp",
        algo: "pvp",
        family: Family::HumanInTheLoop,
        paper: PaperRow {
            human_data: one(15.7e3),
            total_data: one(50e3),
            training_cost: fig(33.67, 3.46),
            test_return: fig(338.28, 10.21),
            test_cost: fig(0.65, 0.12),
            test_success: fig(0.80, 0.03),
        },
    },
    Method {
        name: "hdsac",
        algo: "hdsac",
        family: Family::HumanInTheLoop,
        paper: PaperRow {
            human_data: one(14.8e3),
            total_data: one(50e3),
            training_cost: fig(32.12, 4.68),
            test_return: fig(353.39, 12.34),
            test_cost: fig(0.31, 0.03),
            test_success: fig(0.83, 0.05),
        },
    },
];

/// The human's own row of Table I ("Human Demo."): its 50K transitions and how it drives.
pub const HUMAN_DEMO: PaperRow = PaperRow {
    human_data: one(50e3),
    total_data: None,
    training_cost: one(23.0),
    test_return: one(377.523),
    test_cost: one(0.39),
    test_success: one(0.97),
};

/// The method called `name` (`-` and `_` alike).
///
/// # Errors
/// An unknown name, the message listing the known ones.
pub fn method(name: &str) -> Result<&'static Method> {
    let key = name.trim().to_ascii_lowercase().replace('_', "-");
    METHODS.iter().find(|m| m.name == key).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown method {name:?} (Table I's: {})",
            METHODS.map(|m| m.name).join(", ")
        )
    })
}

/// How long each family runs.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Budget {
    /// The paper's: RL 1M environment steps, human-in-the-loop 50K, offline on 50K
    /// transitions of the human's drives (50K gradient steps).
    Paper,
    /// A smoke run, far too short to learn (the report says so): RL 600 steps,
    /// human-in-the-loop 400, offline on ~1.5K transitions (200 gradient steps).
    Quick,
}

impl Budget {
    /// Environment steps of a live run of `family`; for offline ones the gradient steps.
    #[must_use]
    pub fn steps(self, family: Family) -> u64 {
        match (self, family) {
            (Self::Paper, Family::Rl) => 1_000_000,
            (Self::Paper, Family::HumanInTheLoop | Family::Offline) => 50_000,
            (Self::Quick, Family::Rl) => 600,
            (Self::Quick, Family::HumanInTheLoop) => 400,
            (Self::Quick, Family::Offline) => 200,
        }
    }

    /// Transitions of the human's drives the offline methods learn from.
    #[must_use]
    pub fn human_transitions(self) -> u64 {
        match self {
            Self::Paper => 50_000,
            Self::Quick => 1_500,
        }
    }

    /// Episodes of each live run's validation (`[validation] episodes`; 0: none).
    #[must_use]
    pub fn validation_episodes(self) -> u64 {
        match self {
            Self::Paper => 50,
            Self::Quick => 0,
        }
    }

    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Quick => "quick",
        }
    }
}

/// Where the live methods drive.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Vehicle {
    /// The native simulator (embedded in each run).
    Native,
    /// The real MetaDrive through its bridge (`scripts/setup-metadrive.sh`).
    Metadrive,
}

impl Vehicle {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Native => "native",
            Self::Metadrive => "metadrive",
        }
    }

    /// Distinct seeds of its held-out `test` set (the evaluation drives each once).
    #[must_use]
    pub fn test_seeds(self) -> u64 {
        match self {
            Self::Native => 10,
            Self::Metadrive => 50,
        }
    }
}

/// One experiment, as `experiment.toml` records it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub experiment: String,
    pub methods: Vec<String>,
    /// Seeds of the RL and offline methods (the paper: 5).
    pub seeds: u32,
    /// Seeds of the human-in-the-loop methods (the paper: 3).
    pub seeds_human_in_the_loop: u32,
    pub budget: Budget,
    pub vehicle: Vehicle,
}

/// The file in an experiment's folder that says which experiment it is.
pub const PLAN_FILE: &str = "experiment.toml";

/// The folder of the human's drives (the offline methods' table) and its own row.
pub const HUMAN_DEMO_DIR: &str = "human-demo";

impl Plan {
    /// The table1 experiment of `methods` (all of Table I when empty), `seeds` for every
    /// method when given (else the paper's 5 and 3).
    ///
    /// # Errors
    /// An unknown or repeated method, 0 seeds, offline methods on MetaDrive (their table is
    /// of the native simulator's drives).
    pub fn table1(
        methods: &[String],
        seeds: Option<u32>,
        budget: Budget,
        vehicle: Vehicle,
    ) -> Result<Self> {
        let mut chosen: Vec<&'static Method> = Vec::new();
        for name in methods {
            let m = method(name)?;
            if chosen.contains(&m) {
                bail!("method {} is given twice", m.name);
            }
            chosen.push(m);
        }
        if chosen.is_empty() {
            chosen = METHODS.iter().collect();
        }
        // Table I's order, whatever order they were given in.
        chosen.sort_by_key(|m| METHODS.iter().position(|x| x == *m));
        if seeds == Some(0) {
            bail!("--seeds 0: an experiment needs at least one seed per method");
        }
        if vehicle == Vehicle::Metadrive
            && let Some(m) = chosen.iter().find(|m| m.family == Family::Offline)
        {
            bail!(
                "{}: the offline methods learn from the native simulator's recorded drives; with \
                 --vehicle metadrive leave them out of --methods",
                m.name
            );
        }
        Ok(Self {
            experiment: "table1".into(),
            methods: chosen.iter().map(|m| m.name.to_owned()).collect(),
            seeds: seeds.unwrap_or(5),
            seeds_human_in_the_loop: seeds.unwrap_or(3),
            budget,
            vehicle,
        })
    }

    /// The plan's methods.
    ///
    /// # Errors
    /// A method name of another hdsac (in an `experiment.toml` written by it).
    pub fn methods(&self) -> Result<Vec<&'static Method>> {
        self.methods.iter().map(|n| method(n)).collect()
    }

    /// Seeds of `family`.
    #[must_use]
    pub fn seeds_of(&self, family: Family) -> u32 {
        match family {
            Family::HumanInTheLoop => self.seeds_human_in_the_loop,
            Family::Rl | Family::Offline => self.seeds,
        }
    }

    /// Whether the experiment needs the human's recorded drives (an offline method).
    ///
    /// # Errors
    /// As [`Plan::methods`].
    pub fn needs_human_data(&self) -> Result<bool> {
        Ok(self.methods()?.iter().any(|m| m.family == Family::Offline))
    }

    /// Every run of the experiment: (method, seed, folder), method by method.
    ///
    /// # Errors
    /// As [`Plan::methods`].
    pub fn runs(&self, dir: &Path) -> Result<Vec<RunSpec>> {
        let mut runs = Vec::new();
        for m in self.methods()? {
            for seed in 1..=self.seeds_of(m.family) {
                runs.push(RunSpec {
                    method: m,
                    seed,
                    dir: dir.join(m.name).join(format!("seed-{seed}")),
                });
            }
        }
        Ok(runs)
    }
}

/// One run: a method with one seed, in its own folder.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    pub method: &'static Method,
    pub seed: u32,
    pub dir: PathBuf,
}

impl RunSpec {
    /// `method/seed-k`, how the progress view and the errors name it.
    #[must_use]
    pub fn label(&self) -> String {
        format!("{}/seed-{}", self.method.name, self.seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_takes_table_i_order_and_refuses_what_cannot_run() {
        let p = Plan::table1(
            &["hdsac".into(), "SAC".into()],
            None,
            Budget::Quick,
            Vehicle::Native,
        )
        .unwrap();
        assert_eq!(p.methods, ["sac", "hdsac"]);
        assert_eq!((p.seeds, p.seeds_human_in_the_loop), (5, 3));
        let runs = p.runs(Path::new("x")).unwrap();
        assert_eq!(runs.len(), 8);
        assert_eq!(runs[7].dir, Path::new("x/hdsac/seed-3"));
        assert!(
            Plan::table1(&["nope".into()], None, Budget::Quick, Vehicle::Native)
                .unwrap_err()
                .to_string()
                .contains("unknown method \"nope\"")
        );
        assert!(Plan::table1(&[], Some(0), Budget::Quick, Vehicle::Native).is_err());
        assert!(
            Plan::table1(&["bc".into()], None, Budget::Paper, Vehicle::Metadrive)
                .unwrap_err()
                .to_string()
                .contains("offline methods")
        );
        let all = Plan::table1(&[], Some(1), Budget::Paper, Vehicle::Native).unwrap();
        assert_eq!(all.methods.len(), 9);
        assert!(all.needs_human_data().unwrap());
        let text = toml::to_string(&all).unwrap();
        assert_eq!(toml::from_str::<Plan>(&text).unwrap(), all);
    }
}
