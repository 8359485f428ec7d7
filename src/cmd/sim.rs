//! `hdsac sim`: run episodes of the native simulator and print their figures, draw a scenario
//! (`hdsac sim render`), or serve it as a vehicle on a zenoh network (`hdsac sim serve`).

use super::DriverChoice;
use crate::render::{ActorRole, RenderActor, RenderScene, render_scene};
use crate::report::{Grid, Summary, format_float, progress};
use anyhow::Context;
use hdsac_sim::rollout::{
    self, Driver, EpisodeStats, NoisyDriver, RunReport, SimulatedHuman, StepObserver,
};
use hdsac_sim::{Env, EnvConfig, ScenarioSet};
use std::path::{Path, PathBuf};

/// `hdsac sim [OPTIONS]` runs episodes; `hdsac sim render ...` draws a scenario.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SimCommand {
    #[command(subcommand)]
    pub action: Option<SimAction>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, clap::Subcommand)]
pub enum SimAction {
    /// Draw a scenario's map (roads, lane lines, route, obstacles, traffic, ego) to a PNG or SVG,
    /// optionally after driving some steps.
    Render(RenderArgs),
    /// Run the native simulator (with the simulated human) as a vehicle process that speaks
    /// only hdsac/v1 over zenoh (docs/PROTOCOL.md): it announces itself, waits for an actor,
    /// then drives until --steps or Ctrl-C/SIGTERM, which end the current episode properly.
    Serve(super::serve::ServeArgs),
}

fn parse_noise(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!(
            "{s:?} is not a finite, non-negative standard deviation"
        )),
    }
}

/// clap parser of `--scenarios` (shared with `hdsac eval`).
pub(crate) fn parse_scenarios(s: &str) -> Result<ScenarioSet, String> {
    ScenarioSet::parse(s).map_err(|e| e.to_string())
}

/// Options of an episode run.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Scenario seeds: `train` (100..=119), `test` (1000..=1009) or an inclusive range `A..B`;
    /// episodes cycle through them in order.
    #[arg(long, default_value = "test", value_parser = parse_scenarios)]
    pub scenarios: ScenarioSet,
    /// Number of episodes to run.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: u64,
    /// Who drives: the privileged expert, uniform random actions, or zero actions.
    #[arg(long, value_enum, default_value_t = DriverChoice::Expert)]
    pub driver: DriverChoice,
    /// Let a simulated human (the expert) watch the driver and take over: PVP's density rule
    /// (free level 0.95) plus a 0.5 s safety prediction of the driver's action; while engaged the
    /// expert's mean action is executed.
    #[arg(long)]
    pub takeover: bool,
    /// The simulated human's knobs for --takeover, from TOML: a session file (its `[human.expert]`
    /// and `[human.takeover]` tables) or a file with `[expert]` and `[takeover]` tables; values
    /// not given keep their defaults. `hdsac sim --driver expert --action-noise 0.1 --takeover
    /// --human-config F` shows how often that human takes over from a near-expert driver.
    #[arg(long, value_name = "FILE.toml", requires = "takeover")]
    pub human_config: Option<PathBuf>,
    /// Print exactly one JSON object on stdout (success_rate, episodic_return, episodic_cost,
    /// route_completion, episode_length, steps_per_second, takeover_rate) instead of tables.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub env: EnvArgs,
    /// Gaussian noise (standard deviation per action component) added to the driver's action,
    /// clipped to [-1, 1]; expert drives with noise visit the states just off its path, which
    /// imitation needs to learn recovering (DART). Seeded by --seed.
    #[arg(long, default_value_t = 0.0, value_parser = parse_noise)]
    pub action_noise: f32,
    /// Seed of the random driver's and the action noise's streams (scenario seeds come from
    /// --scenarios).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also print one row per episode (seed, outcome, cost, length).
    #[arg(long)]
    pub per_episode: bool,
    /// Record the drive to this MCAP file as the messages a live vehicle publishes, plus a
    /// foxglove.SceneUpdate top-down view.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
}

/// Options of `hdsac sim render`.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// Scenario seed whose map, objects and traffic are drawn.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Output file; the extension picks the format: `.png` or `.svg`.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Draw the ego's 240 lidar rays (to their hit points).
    #[arg(long)]
    pub lidar: bool,
    /// Drive this many steps with --driver before drawing (0: the scene at reset).
    #[arg(long, default_value_t = 0)]
    pub steps: u32,
    /// Who drives during --steps.
    #[arg(long, value_enum, default_value_t = DriverChoice::Expert)]
    pub driver: DriverChoice,
    /// Drive with this checkpoint's policy (tanh of its mean) instead of --driver: a run
    /// directory of `hdsac train`/`online` or a checkpoint directory. With `--steps 1000` the
    /// picture shows where the policy's episode ended and the path it took there.
    #[arg(long, conflicts_with = "driver")]
    pub ckpt: Option<PathBuf>,
    /// Picture size in pixels along its longer side.
    #[arg(long, default_value_t = 1200, value_parser = clap::value_parser!(u32).range(64..=8192))]
    pub size: u32,
}

/// Dispatches `hdsac sim`.
///
/// # Errors
/// Env or output failures.
pub fn run(cmd: &SimCommand) -> anyhow::Result<()> {
    match &cmd.action {
        Some(SimAction::Render(args)) => render(args),
        Some(SimAction::Serve(args)) => super::serve::run(args),
        None => run_episodes(&cmd.run),
    }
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
        Ok(config)
    }

    /// The episode horizon these options give (the MetaDrive bridge takes only this).
    ///
    /// # Errors
    /// As [`EnvArgs::config`].
    pub fn horizon(&self) -> anyhow::Result<u32> {
        Ok(self.config()?.horizon.unwrap_or(DEFAULT_HORIZON))
    }

    /// The native simulator on generated maps with these options.
    ///
    /// # Errors
    /// As [`EnvArgs::config`], or when the first map cannot be built.
    pub fn build(&self) -> anyhow::Result<Env> {
        Env::generated(self.config()?).context("building the simulator")
    }
}

/// SafeMetaDriveEnv's horizon, used where a config leaves it unset.
const DEFAULT_HORIZON: u32 = 1000;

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
    table
        .try_into()
        .with_context(|| format!("{}: the simulated human's knobs", path.display()))
}

/// The simulated human of `--takeover` (none without it), with `--human-config`'s knobs.
///
/// # Errors
/// An unreadable or invalid knobs file.
pub(crate) fn simulated_human(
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

/// Runs the episodes of `args` and returns the report (no printing).
///
/// # Errors
/// Env failures.
pub fn simulate(args: &RunArgs, show_progress: bool) -> anyhow::Result<RunReport> {
    let mut env = args.env.build()?;
    let mut driver = args.driver.build(args.seed);
    if args.action_noise > 0.0 {
        driver = Box::new(NoisyDriver::new(driver, args.action_noise, args.seed));
    }
    let mut human = simulated_human(args.takeover, args.human_config.as_deref())?;
    let mut observer = Progress::new(args.episodes, !show_progress);
    let report = run_recorded(
        &mut env,
        driver.as_mut(),
        human.as_mut(),
        args.scenarios,
        args.episodes,
        &mut observer,
        args.record.as_deref(),
    )
    .context("running episodes")?;
    observer.bar.finish_and_clear();
    Ok(report)
}

/// [`rollout::run`], also recording every step to `record` (MCAP, the messages a live vehicle
/// publishes plus a top-down view) when given.
///
/// # Errors
/// Env failures, an MCAP file that cannot be created or finished.
pub(crate) fn run_recorded(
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
    let mut recorder = super::sim_record::SimRecorder::create(path)?;
    let report = rollout::run(
        env,
        driver,
        human,
        scenarios,
        episodes,
        &mut super::sim_record::Pair(observer, &mut recorder),
    )?;
    let n = recorder.finish()?;
    eprintln!("recorded {n} messages to {}", path.display());
    Ok(report)
}

fn run_episodes(args: &RunArgs) -> anyhow::Result<()> {
    let report = simulate(args, !args.json)?;
    let title = format!(
        "sim: {} x{} on {}..={}{}",
        args.driver_name(),
        args.episodes,
        args.scenarios.first,
        args.scenarios.last,
        if args.takeover { " + takeover" } else { "" }
    );
    print_report(&title, &report, args.json, args.per_episode)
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

impl RunArgs {
    fn driver_name(&self) -> &'static str {
        match self.driver {
            DriverChoice::Expert => "expert",
            DriverChoice::Random => "random",
            DriverChoice::Zero => "zero",
        }
    }
}

fn outcome(e: &EpisodeStats) -> &'static str {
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

/// How the last step ended an episode, in `outcome`'s words.
fn step_outcome(info: &hdsac_sim::StepInfo) -> &'static str {
    // A crash does not end a SafeMetaDriveEnv episode; these three do.
    if info.arrive_dest {
        "success"
    } else if info.out_of_road {
        "out_of_road"
    } else if info.max_step {
        "horizon"
    } else {
        "ended"
    }
}

fn render(args: &RenderArgs) -> anyhow::Result<()> {
    // Fail early with a clear message when the format is unknown or the file cannot be written.
    let ext = args
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("png" | "svg")) {
        anyhow::bail!(
            "cannot render to {}: the file name must end in .png or .svg",
            args.output.display()
        );
    }
    std::fs::File::create(&args.output)
        .with_context(|| format!("cannot write {}", args.output.display()))?;
    let mut env = EnvArgs::default().build()?;
    env.reset(args.seed)
        .with_context(|| format!("building scenario {}", args.seed))?;
    let mut policy = match &args.ckpt {
        Some(path) => {
            let dir = super::eval::checkpoint_dir(path);
            let (algo, _) = hdsac_train::registry::from_checkpoint(&dir)
                .with_context(|| format!("loading the checkpoint in {}", dir.display()))?;
            Some(algo)
        }
        None => None,
    };
    let mut driver: Box<dyn Driver + '_> = match policy.as_deref_mut() {
        Some(algo) => Box::new(crate::policy_driver::PolicyDriver::new(algo, true)?),
        None => args.driver.build(args.seed),
    };
    driver.reset(args.seed);
    let mut trail = vec![env.ego().state.position];
    let mut outcome = "";
    for _ in 0..args.steps {
        let a = driver.act(&env);
        let step = env.step(a)?;
        trail.push(env.ego().state.position);
        if step.terminated || step.truncated {
            outcome = step_outcome(env.info());
            break;
        }
    }
    let scene = env.scene();
    let actors = scene
        .vehicles
        .iter()
        .map(|&(footprint, ego)| RenderActor {
            footprint,
            role: if ego {
                ActorRole::Ego
            } else {
                ActorRole::Traffic
            },
        })
        .collect();
    let picture = RenderScene {
        map: env.map(),
        objects: env.objects(),
        actors,
        lidar_rays: if args.lidar { scene.rays } else { Vec::new() },
        trail: if args.steps > 0 { trail } else { Vec::new() },
    };
    render_scene(&picture, &args.output, args.size)
        .with_context(|| format!("rendering to {}", args.output.display()))?;
    eprintln!(
        "wrote {} (seed {}, after {} steps{})",
        args.output.display(),
        args.seed,
        env.info().episode_length,
        if outcome.is_empty() {
            String::new()
        } else {
            format!(", episode ended: {outcome}")
        }
    );
    Ok(())
}
