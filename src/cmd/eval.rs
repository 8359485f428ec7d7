//! `hdsac eval`: drive the native simulator with a trained checkpoint's policy and print the
//! same figures as `hdsac sim`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use hdsac_online::evaluation::{check_episodes, default_episodes, seed_count};
use hdsac_online::policy_driver::PolicyDriver;
use hdsac_online::run_dir::checkpoint_dir;
use hdsac_sim::ScenarioSet;
use hdsac_sim::rollout::RunReport;
use hdsac_train::registry;

use super::metadrive::VehicleKind;
use crate::episodes::{
    EnvArgs, Progress, parse_scenarios, print_report, run_recorded, simulated_human,
};

/// Evaluation of a checkpoint on the native simulator.
#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// A run directory of `hdsac train` (its `checkpoint/` is used) or a checkpoint directory
    /// (the one holding `manifest.json`).
    #[arg(long)]
    pub ckpt: PathBuf,
    /// Scenario seeds: `train` (100..=119), `test` (1000..=1009) or an inclusive range `A..B`.
    #[arg(long, default_value = "test", value_parser = parse_scenarios)]
    pub scenarios: ScenarioSet,
    /// Number of episodes, cycling through the scenarios in order [default: one per seed of
    /// --scenarios, 10 on `test` (50 on MetaDrive's)]. More than the scenarios have seeds is
    /// refused unless --stochastic: a deterministic policy drives a seed the same way every
    /// time, so the repeats would only count the same episodes again.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: Option<u64>,
    #[command(flatten)]
    pub env: EnvArgs,
    /// Sample actions from the policy instead of acting with its mean (tanh of the mean).
    #[arg(long)]
    pub stochastic: bool,
    /// Print exactly one JSON object (the keys of `hdsac sim --json`) instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Also print one row per episode (native simulator only).
    #[arg(long)]
    pub per_episode: bool,
    /// Drive with the simulated human in the loop (native simulator only): it takes over
    /// whenever the policy goes wrong, as in a session, and the tables count its steps; shows
    /// how much a human would still have to do with this policy.
    #[arg(long)]
    pub takeover: bool,
    /// The simulated human's knobs for --takeover: a session file (its `[human.expert]` and
    /// `[human.takeover]` tables) or a file with `[expert]` and `[takeover]` tables.
    #[arg(long, value_name = "FILE.toml", requires = "takeover")]
    pub human_config: Option<PathBuf>,
    /// Where to drive: the native simulator, or the real MetaDrive through its bridge
    /// (`scripts/setup-metadrive.sh`; `test` then means MetaDrive's held-out seeds 1000..1049
    /// and the bridge's output goes to `eval-metadrive.log` beside the checkpoint).
    #[arg(long, value_enum, default_value_t = VehicleKind::Native)]
    pub vehicle: VehicleKind,
    /// Record the drive to this MCAP file (native simulator only): the messages a live vehicle
    /// publishes plus a foxglove.SceneUpdate top-down view, to watch the policy's failures in
    /// Foxglove or turn them into a table with `hdsac ingest`.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Replace the --record file when it exists (refused otherwise).
    #[arg(long, requires = "record")]
    pub force: bool,
}

impl EvalArgs {
    /// The episodes to drive: `--episodes`, or one per seed of `--scenarios`; refused when
    /// more than its seeds with a deterministic policy. With them, how the title says the
    /// policy acted: ` (stochastic)` (with the draws per seed when the seeds repeat) or
    /// nothing for its mean.
    ///
    /// # Errors
    /// As said, and a default over a huge set.
    fn episodes(&self) -> Result<(u64, String)> {
        let seeds = seed_count(self.scenarios, self.vehicle == VehicleKind::Metadrive);
        let n = match self.episodes {
            Some(n) => n,
            None => default_episodes("--episodes", self.scenarios, seeds)?,
        };
        check_episodes("--episodes", self.scenarios, seeds, n, !self.stochastic).map_err(|e| {
            anyhow::anyhow!("{e}, or pass --stochastic to sample the policy's actions")
        })?;
        let sampling = if !self.stochastic {
            String::new()
        } else if n > seeds {
            format!(
                " (stochastic, up to {} draws per seed)",
                n.div_ceil(seeds.max(1))
            )
        } else {
            " (stochastic)".to_owned()
        };
        Ok((n, sampling))
    }
}

/// Runs the evaluation and returns the report (no printing).
///
/// # Errors
/// Unreadable checkpoints, a policy that does not fit the simulator, env failures.
pub fn evaluate(args: &EvalArgs, show_progress: bool) -> Result<(RunReport, String)> {
    let (episodes, sampling) = args.episodes()?;
    let dir = checkpoint_dir(&args.ckpt);
    let (mut algo, manifest) = registry::from_checkpoint(&dir)
        .with_context(|| format!("loading the checkpoint in {}", dir.display()))?;
    let steps = algo.steps();
    if args.vehicle == VehicleKind::Metadrive {
        anyhow::ensure!(
            !args.takeover,
            "--takeover drives the native simulator's simulated human; it is not available with --vehicle metadrive"
        );
        anyhow::ensure!(
            args.record.is_none(),
            "--record writes the native simulator's drive; with --vehicle metadrive the bridge's output is in eval-metadrive.log"
        );
        anyhow::ensure!(
            args.env.env_config.is_none(),
            "--env-config sets the native simulator's environment; the MetaDrive bridge takes only --horizon"
        );
        let summary = hdsac_online::metadrive::evaluate(
            algo,
            args.scenarios,
            episodes,
            args.env.horizon()?,
            args.stochastic,
            &dir.join("eval-metadrive.log"),
        )?;
        let title = format!(
            "eval on MetaDrive: {} after {} steps, x{}{}",
            manifest.algorithm, steps, episodes, sampling
        );
        let report = RunReport {
            episodes: Vec::new(),
            summary,
            steps: 0,
            seconds: 0.0,
        };
        return Ok((report, title));
    }
    if let Some(path) = &args.record {
        super::claim_recording(path, args.force)?;
    }
    let mut human = simulated_human(args.takeover, args.human_config.as_deref())?;
    let mut driver = PolicyDriver::new(algo.as_mut(), !args.stochastic)?;
    let mut env = args.env.build()?;
    let mut progress = Progress::new(episodes, !show_progress);
    let report = run_recorded(
        &mut env,
        &mut driver,
        human.as_mut(),
        args.scenarios,
        episodes,
        &mut progress,
        args.record.as_deref(),
    )
    .context("running evaluation episodes")?;
    progress.bar.finish_and_clear();
    let title = format!(
        "eval: {} after {} steps, x{} on {}{}{}",
        manifest.algorithm,
        steps,
        episodes,
        args.scenarios,
        sampling,
        if args.takeover { " + takeover" } else { "" }
    );
    Ok((report, title))
}

/// `hdsac eval`.
///
/// # Errors
/// As [`evaluate`].
pub fn run(args: &EvalArgs) -> Result<()> {
    let (report, title) = evaluate(args, !args.json)?;
    print_report(&title, &report, args.json, args.per_episode)
}
