//! Episodes of the native simulator as `hdsac sim` and `hdsac eval` run and print them: the
//! environment options, the simulated human of `--takeover`, a progress bar, the drive
//! (recorded to MCAP on request) and the tables (one row per episode, the summary) whose keys
//! both commands share.

use std::path::{Path, PathBuf};

use anyhow::Context;
use hdsac_sim::rollout::{self, Driver, EpisodeStats, RunReport, SimulatedHuman, StepObserver};
use hdsac_sim::{Env, EnvConfig, ScenarioFile, ScenarioSet};

use crate::report::{Grid, Summary, format_float, progress};

/// clap parser of `--scenarios` (shared with `hdsac eval`).
pub fn parse_scenarios(s: &str) -> Result<ScenarioSet, String> {
    ScenarioSet::parse(s).map_err(|e| e.to_string())
}

/// The environment options of `hdsac sim` and `hdsac eval`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct EnvArgs {
    /// Steps after which an episode is truncated [default: 1000 (SafeMetaDriveEnv's), or the
    /// --env-config file's `horizon`].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub horizon: Option<u32>,
    /// The environment's settings from TOML (native simulator only): a session file's `[env]`
    /// table, e.g. a run's config.toml to drive in the environment its policy was trained in,
    /// or a file of `[env]` keys alone (max_speed_kmh, traffic_density, horizon, crash_*_done,
    /// [map] ...). Keys not given keep SafeMetaDriveEnv's defaults; unknown keys are refused.
    #[arg(long, value_name = "FILE.toml")]
    pub env_config: Option<PathBuf>,
}

impl EnvArgs {
    /// The configuration these options describe.
    ///
    /// # Errors
    /// An unreadable or invalid --env-config file.
    pub fn config(&self) -> anyhow::Result<EnvConfig> {
        let mut config = match &self.env_config {
            Some(path) => read_env_config(path)?,
            None => EnvConfig::default(),
        };
        if let Some(h) = self.horizon {
            config.horizon = Some(h);
        }
        let source = self
            .env_config
            .as_ref()
            .map_or_else(|| "--horizon".to_owned(), |p| p.display().to_string());
        config.check("env").with_context(|| source)?;
        Ok(config)
    }

    /// The episode horizon these options give (the MetaDrive bridge takes only this).
    ///
    /// # Errors
    /// As [`EnvArgs::config`].
    pub fn horizon(&self) -> anyhow::Result<u32> {
        Ok(hdsac_online::metadrive::horizon(&self.config()?))
    }

    /// The native simulator on generated maps with these options.
    ///
    /// # Errors
    /// As [`EnvArgs::config`], or when the first map cannot be built.
    pub fn build(&self) -> anyhow::Result<Env> {
        Env::generated(self.config()?).context("building the simulator")
    }

    /// The native simulator replaying the scenario file at `path` (`Env::from_scenario`) with
    /// these options, and the one-seed scenario set that names its episodes. The load report
    /// (lanes checked, what the file and the loader could not express exactly) goes to stderr:
    /// a replay's fidelity is never silent.
    ///
    /// # Errors
    /// As [`EnvArgs::config`], or an unreadable or refused scenario file.
    pub fn build_on_scenario_file(&self, path: &Path) -> anyhow::Result<(Env, ScenarioSet)> {
        let file = ScenarioFile::load(path)
            .with_context(|| format!("reading the scenario file {}", path.display()))?;
        let (env, report) = Env::from_scenario(self.config()?, &file)
            .with_context(|| format!("loading the scenario file {}", path.display()))?;
        let seed = file.seed();
        eprintln!("scenario file {} (seed {seed}): {report}", path.display());
        Ok((
            env,
            ScenarioSet {
                first: seed,
                last: seed,
            },
        ))
    }
}

/// Reads the `[env]` table of a session file, or a file whose top level is that table.
fn read_env_config(path: &Path) -> anyhow::Result<EnvConfig> {
    let mut doc = read_toml_table(path)?;
    let table = match doc.remove("env") {
        Some(toml::Value::Table(env)) => env,
        Some(_) => anyhow::bail!("{}: `env` is not a table", path.display()),
        // A session file that leaves `[env]` out drives SafeMetaDriveEnv's defaults; anything
        // else must be the env table itself (and its unknown keys are refused below).
        None if doc
            .clone()
            .try_into::<hdsac_online::config::SessionConfig>()
            .is_ok() =>
        {
            toml::Table::new()
        }
        None => doc,
    };
    table
        .try_into()
        .with_context(|| format!("{}: the environment's settings", path.display()))
}

/// A progress bar over episodes that shows the running success rate and cost.
#[derive(Debug)]
pub struct Progress {
    pub bar: indicatif::ProgressBar,
    successes: u64,
    cost: f64,
}

impl Progress {
    /// A bar over `episodes` episodes; hidden when `quiet`.
    #[must_use]
    pub fn new(episodes: u64, quiet: bool) -> Self {
        Self {
            bar: progress(episodes, "episodes", quiet),
            successes: 0,
            cost: 0.0,
        }
    }
}

impl StepObserver for Progress {
    fn on_episode(&mut self, stats: &EpisodeStats) {
        self.successes += u64::from(stats.success);
        self.cost += stats.episodic_cost;
        self.bar.inc(1);
        let done = self.bar.position().max(1);
        self.bar.set_message(format!(
            "success {:.2} cost {:.2}",
            self.successes as f64 / done as f64,
            self.cost / done as f64
        ));
    }
}

/// The simulated human's knobs as `--human-config` reads them.
#[derive(Debug, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct HumanKnobs {
    expert: hdsac_sim::ExpertConfig,
    takeover: hdsac_sim::takeover::TakeoverConfig,
}

/// A TOML file as a table, errors naming the file.
fn read_toml_table(path: &Path) -> anyhow::Result<toml::Table> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Reads `[human.expert]`/`[human.takeover]` of a session file, or `[expert]`/`[takeover]`.
fn read_human_knobs(path: &Path) -> anyhow::Result<HumanKnobs> {
    let mut doc = read_toml_table(path)?;
    let table = match doc.remove("human") {
        Some(toml::Value::Table(human)) => human
            .into_iter()
            .filter(|(k, _)| k == "expert" || k == "takeover")
            .collect(),
        Some(_) => anyhow::bail!("{}: `human` is not a table", path.display()),
        None => doc,
    };
    let knobs: HumanKnobs = table
        .try_into()
        .with_context(|| format!("{}: the simulated human's knobs", path.display()))?;
    knobs
        .expert
        .check("expert")
        .and_then(|()| knobs.takeover.check("takeover"))
        .with_context(|| format!("{}", path.display()))?;
    Ok(knobs)
}

/// The simulated human of `--takeover` (none without it), with `--human-config`'s knobs.
///
/// # Errors
/// An unreadable or invalid knobs file.
pub fn simulated_human(
    takeover: bool,
    human_config: Option<&Path>,
) -> anyhow::Result<Option<SimulatedHuman>> {
    if !takeover {
        return Ok(None);
    }
    Ok(Some(match human_config {
        Some(path) => {
            let knobs = read_human_knobs(path)?;
            SimulatedHuman::new(knobs.expert, knobs.takeover)
        }
        None => SimulatedHuman::default(),
    }))
}

/// [`rollout::run`], also recording every step to `record` (MCAP, the messages a live vehicle
/// publishes plus a top-down view) when given.
///
/// # Errors
/// Env failures, an MCAP file that cannot be created or finished.
pub fn run_recorded(
    env: &mut Env,
    driver: &mut dyn Driver,
    human: Option<&mut SimulatedHuman>,
    scenarios: ScenarioSet,
    episodes: u64,
    observer: &mut Progress,
    record: Option<&Path>,
) -> anyhow::Result<RunReport> {
    let Some(path) = record else {
        return Ok(rollout::run(
            env, driver, human, scenarios, episodes, observer,
        )?);
    };
    let mut recorder = crate::sim_record::SimRecorder::create(path)?;
    let report = rollout::run(
        env,
        driver,
        human,
        scenarios,
        episodes,
        &mut crate::sim_record::Pair(observer, &mut recorder),
    )?;
    let n = recorder.finish()?;
    eprintln!("recorded {n} messages to {}", path.display());
    Ok(report)
}

/// Prints a run as `hdsac sim` does: one JSON object with `json`, else an optional per-episode
/// grid and the summary table. Shared by `hdsac eval` so both speak the same keys.
///
/// # Errors
/// When the summary cannot be serialised.
pub fn print_report(
    title: &str,
    report: &RunReport,
    json: bool,
    per_episode: bool,
) -> anyhow::Result<()> {
    let s = &report.summary;
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    if per_episode {
        let mut grid = Grid::new([
            "episode", "seed", "outcome", "return", "cost", "route", "length", "takeover",
        ]);
        for (i, e) in report.episodes.iter().enumerate() {
            grid.push([
                i.to_string(),
                e.seed.to_string(),
                outcome(e).to_owned(),
                format_float(e.episodic_return),
                format_float(e.episodic_cost),
                format_float(e.route_completion),
                e.episode_length.to_string(),
                e.takeover_steps.to_string(),
            ]);
        }
        println!("{}", grid.render());
    }
    let mut t = Summary::new(title);
    t.float("success_rate", s.success_rate)
        .float("episodic_return", s.episodic_return)
        .float("episodic_cost", s.episodic_cost)
        .float("route_completion", s.route_completion)
        .float("episode_length", s.episode_length)
        .float("steps_per_second", s.steps_per_second)
        .float("takeover_rate", s.takeover_rate)
        .row(
            "episodes / steps",
            format!("{} / {}", report.episodes.len(), report.steps),
        );
    println!("{}", t.render());
    Ok(())
}

/// How an episode ended, in words (`success`, `out_of_road`, `horizon`, `ended`).
#[must_use]
pub fn outcome(e: &EpisodeStats) -> &'static str {
    if e.success {
        "success"
    } else if e.out_of_road {
        "out_of_road"
    } else if e.truncated {
        "horizon"
    } else {
        "ended"
    }
}
