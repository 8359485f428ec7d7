//! `hdsac sim`: run episodes of the native simulator and print their figures, draw a scenario
//! (`hdsac sim render`), or serve it as a vehicle on a zenoh network (`hdsac sim serve`).

use super::DriverChoice;
use super::metadrive::VehicleKind;
use crate::drawing::Picture;
use crate::episodes::{
    EnvArgs, Progress, parse_scenarios, print_report, run_recorded, simulated_human,
};
use anyhow::Context;
use hdsac_online::metadrive::{ExpertDrive, MetaDriveExpert, drive_expert};
use hdsac_online::policy_driver::PolicyDriver;
use hdsac_online::run_dir::checkpoint_dir;
use hdsac_sim::rollout::{Driver, EpisodeStats, NoisyDriver, RunReport, RunSummary};
use hdsac_sim::scenario_file::{ScenarioFile, WorldSnapshot};
use hdsac_sim::{Env, EnvConfig, ScenarioSet};
use std::path::PathBuf;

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
    /// The native per-step record of one seed under an action sequence (issue 20's paired run
    /// against MetaDrive: bridges/metadrive/conform.py).
    Conform(super::conform::ConformArgs),
    /// What the simulated human makes of one agent action in one world: the expert's Gaussian,
    /// the safety rule's verdict and the takeover decision, on a scenario file and a world
    /// snapshot (docs/SCENARIO_FILE.md). The MetaDrive bridge's hdsac_native module runs the
    /// same code each step; this is its reference (bridges/metadrive/tests/test_native.py).
    Judge(JudgeArgs),
}

/// Options of `hdsac sim judge`.
#[derive(Debug, Clone, clap::Args)]
pub struct JudgeArgs {
    /// The scenario (`hdsac-scenario` JSON).
    #[arg(long, value_name = "FILE.json")]
    pub scenario_file: PathBuf,
    /// The world of the step judged (`hdsac-world` JSON).
    #[arg(long, value_name = "FILE.json")]
    pub world: PathBuf,
    /// The agent's action `steering,throttle` (each in [-1, 1]).
    #[arg(long, value_parser = parse_action, allow_hyphen_values = true)]
    pub action: [f32; 2],
    /// The simulated human's knobs (as `hdsac sim --human-config`).
    #[arg(long, value_name = "FILE.toml")]
    pub human_config: Option<PathBuf>,
}

fn parse_action(s: &str) -> Result<[f32; 2], String> {
    let parts: Vec<&str> = s.split(',').collect();
    let [a, b] = parts.as_slice() else {
        return Err(format!("{s:?}: expected steering,throttle"));
    };
    let value = |t: &str| match t.trim().parse::<f32>() {
        Ok(v) if v.is_finite() && (-1.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("{t:?} is not a number in [-1, 1]")),
    };
    Ok([value(a)?, value(b)?])
}

fn parse_noise(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!(
            "{s:?} is not a finite, non-negative standard deviation"
        )),
    }
}

/// Options of an episode run.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Scenario seeds: `train` (100..=119), `test` (1000..=1009) or an inclusive range `A..B`;
    /// episodes cycle through them in order.
    #[arg(long, default_value = "test", value_parser = parse_scenarios)]
    pub scenarios: ScenarioSet,
    /// Drive MetaDrive's own scenario of one seed from this scenario file (`hdsac-scenario`,
    /// docs/SCENARIO_FILE.md, as the MetaDrive bridge exports it) instead of the native maps:
    /// every episode replays its roads, route, spawn, ego parameters, objects and traffic and is
    /// named by the file's seed, so --scenarios cannot be given with it. What the file and the
    /// loader could not express exactly is counted on stderr.
    #[arg(long, value_name = "FILE.json", conflicts_with = "scenarios")]
    pub scenario_file: Option<PathBuf>,
    /// Which simulator: `native` (this program's) or `metadrive` (the real MetaDrive: an expert
    /// drives it alone through the bridge's venv, one episode per seed of --scenarios, as
    /// `--driver expert`; `scripts/setup-metadrive.sh` first). The figures have the same keys.
    #[arg(long, value_enum, default_value_t = VehicleKind::Native)]
    pub vehicle: VehicleKind,
    /// `--vehicle metadrive`: MetaDrive's shipped PPO expert drives instead of hdsac's native
    /// privileged expert (which reads MetaDrive's ground truth through the hdsac_native module).
    #[arg(long)]
    pub ppo_expert: bool,
    /// `--vehicle metadrive`: the expert's actions are draws from its Gaussian, not its mean.
    #[arg(long)]
    pub stochastic: bool,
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
    /// Replace the --record file when it exists (refused otherwise).
    #[arg(long, requires = "record")]
    pub force: bool,
}

/// Options of `hdsac sim render`.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// Scenario seed whose map, objects and traffic are drawn.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Draw MetaDrive's scenario from this scenario file (docs/SCENARIO_FILE.md) instead of a
    /// native seed's (so --seed cannot be given with it).
    #[arg(long, value_name = "FILE.json", conflicts_with = "seed")]
    pub scenario_file: Option<PathBuf>,
    /// Output file; the extension picks the format: `.png` or `.svg`.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Replace --output when it exists (refused otherwise).
    #[arg(long)]
    pub force: bool,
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
        Some(SimAction::Conform(args)) => super::conform::run(args),
        Some(SimAction::Judge(args)) => judge(args),
        None if cmd.run.vehicle == VehicleKind::Metadrive => run_on_metadrive(&cmd.run),
        None => run_episodes(&cmd.run),
    }
}

/// `hdsac sim --vehicle metadrive`: an expert drives the real MetaDrive alone.
fn run_on_metadrive(args: &RunArgs) -> anyhow::Result<()> {
    let native_only = [
        (args.scenario_file.is_some(), "--scenario-file"),
        (args.takeover, "--takeover"),
        (args.record.is_some(), "--record"),
        (args.action_noise > 0.0, "--action-noise"),
        (
            args.driver != DriverChoice::Expert,
            "--driver other than expert",
        ),
    ];
    if let Some((_, flag)) = native_only.iter().find(|(given, _)| *given) {
        anyhow::bail!(
            "{flag} drives the native simulator only; --vehicle metadrive runs an expert"
        );
    }
    let env = args.env.config()?;
    let drive = ExpertDrive {
        expert: if args.ppo_expert {
            MetaDriveExpert::Ppo
        } else {
            MetaDriveExpert::Native
        },
        scenarios: args.scenarios,
        episodes: args.episodes,
        horizon: hdsac_online::metadrive::horizon(&env),
        traffic_density: env.traffic_density,
        accident_prob: env.map.accident_prob,
        stochastic: args.stochastic,
        knobs: None,
    };
    let log = std::env::temp_dir().join(format!("hdsac-sim-metadrive-{}.log", std::process::id()));
    let bar = crate::report::progress(args.episodes, "episodes", args.json);
    let report = drive_expert(&drive, &log, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    let episodes: Vec<EpisodeStats> = serde_json::from_value(report["per_episode"].clone())
        .context("the MetaDrive evaluation's per-episode rows")?;
    let seconds = report["seconds"].as_f64().unwrap_or(0.0);
    let run = RunReport {
        summary: RunSummary::from_episodes(&episodes, seconds),
        steps: episodes.iter().map(|e| u64::from(e.episode_length)).sum(),
        episodes,
        seconds,
    };
    if let Some(unexpressed) = report["unexpressed"].as_object().filter(|m| !m.is_empty()) {
        eprintln!("MetaDrive's scenarios held what the scenario file expresses approximately:");
        for (what, n) in unexpressed {
            eprintln!("  {n} x {what}");
        }
    }
    let title = format!(
        "sim --vehicle metadrive: {} expert x{} on {}",
        if args.ppo_expert { "PPO" } else { "native" },
        args.episodes,
        args.scenarios
    );
    print_report(&title, &run, args.json, args.per_episode)
}

/// `hdsac sim judge`: one verdict of the simulated human, as JSON.
fn judge(args: &JudgeArgs) -> anyhow::Result<()> {
    let read = |path: &PathBuf| {
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
    };
    let scenario = ScenarioFile::from_json(&read(&args.scenario_file)?)
        .with_context(|| format!("{}", args.scenario_file.display()))?;
    let world = WorldSnapshot::from_json(&read(&args.world)?)
        .with_context(|| format!("{}", args.world.display()))?;
    let (mut env, _) = Env::from_scenario(EnvConfig::default(), &scenario)?;
    env.place_world(&world)?;
    let mut human =
        simulated_human(true, args.human_config.as_deref())?.context("a simulated human")?;
    let v = human.judge(&env, args.action);
    let out = serde_json::json!({
        "a_h": v.a_h,
        "mean": v.gaussian.mean,
        "std": v.gaussian.std,
        "agent_action_unsafe": v.agent_action_unsafe,
        "takeover": v.decision.takeover,
        "takeover_start": v.decision.takeover_start,
        "observation": env.observation().to_vec(),
    });
    println!("{out}");
    Ok(())
}

/// Runs the episodes of `args` and returns the report (no printing).
///
/// # Errors
/// Env failures.
pub fn simulate(args: &RunArgs, show_progress: bool) -> anyhow::Result<RunReport> {
    let (mut env, scenarios) = match &args.scenario_file {
        Some(path) => args.env.build_on_scenario_file(path)?,
        None => (args.env.build()?, args.scenarios),
    };
    if let Some(path) = &args.record {
        super::claim_recording(path, args.force)?;
    }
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
        scenarios,
        args.episodes,
        &mut observer,
        args.record.as_deref(),
    )
    .context("running episodes")?;
    observer.bar.finish_and_clear();
    Ok(report)
}

fn run_episodes(args: &RunArgs) -> anyhow::Result<()> {
    // clap's `requires` cannot see that --vehicle was left at its default: said here instead
    // of the flags being ignored.
    if args.ppo_expert || args.stochastic {
        anyhow::bail!(
            "--ppo-expert and --stochastic drive the real MetaDrive: add --vehicle metadrive"
        );
    }
    let report = simulate(args, !args.json)?;
    let on = match &args.scenario_file {
        Some(path) => path.display().to_string(),
        None => args.scenarios.to_string(),
    };
    let title = format!(
        "sim: {} x{} on {on}{}",
        args.driver_name(),
        args.episodes,
        if args.takeover { " + takeover" } else { "" }
    );
    print_report(&title, &report, args.json, args.per_episode)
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

fn render(args: &RenderArgs) -> anyhow::Result<()> {
    let picture = Picture {
        output: &args.output,
        seed: args.seed,
        scenario_file: args.scenario_file.as_deref(),
        steps: args.steps,
        lidar: args.lidar,
        size: args.size,
    };
    super::claim_output_file(&args.output, args.force)?;
    picture.check_output()?;
    let mut policy = match &args.ckpt {
        Some(path) => {
            let dir = checkpoint_dir(path);
            let (algo, _) = hdsac_train::registry::from_checkpoint(&dir)
                .with_context(|| format!("loading the checkpoint in {}", dir.display()))?;
            Some(algo)
        }
        None => None,
    };
    let mut driver: Box<dyn Driver + '_> = match policy.as_deref_mut() {
        Some(algo) => Box::new(PolicyDriver::new(algo, true)?),
        None => args.driver.build(args.seed),
    };
    picture.draw(driver.as_mut())
}
