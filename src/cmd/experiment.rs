//! `hdsac experiment`: the paper's Table I in one command, and its report.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use crate::experiment::plan::{Budget, Plan, RunSpec, Vehicle};
use crate::experiment::{report, run};

#[derive(Debug, Args)]
pub struct ExperimentCommand {
    #[command(subcommand)]
    pub action: ExperimentAction,
}

#[derive(Debug, Subcommand)]
pub enum ExperimentAction {
    /// Every method of the paper's Table I with its seeds, each run in `-o DIR/<method>/seed-<k>`
    /// (its config, recording, checkpoint, summary), as many at once as --jobs; then the
    /// report (`DIR/report.md`, `.csv`, `runs.parquet`, `curves.png/.svg`). Killed, run it
    /// again: finished runs are kept, unfinished ones resume (a live session from its
    /// recording or checkpoint, offline training from its checkpoint).
    Table1(Table1Args),
    /// Make an experiment's report again from its run folders alone.
    Report(ReportArgs),
}

#[derive(Debug, Args)]
pub struct Table1Args {
    /// The experiment's folder (its plan is `DIR/experiment.toml`; a folder of another
    /// experiment is refused).
    #[arg(short = 'o', long = "out")]
    pub out: PathBuf,
    /// Seeds of every method (default: the paper's, 5 for RL and offline, 3 for
    /// human-in-the-loop).
    #[arg(long)]
    pub seeds: Option<u32>,
    /// Methods to run, comma-separated, of Table I's: sac, ppo, dsac (RL, environment
    /// reward, nobody supervising), cql, bc (offline on the simulated human's 50K
    /// transitions, made first in DIR/human-demo), hg-dagger, iwr, pvp, hdsac
    /// (human-in-the-loop, live with the simulated human). Default: all.
    #[arg(long, value_delimiter = ',')]
    pub methods: Vec<String>,
    /// `paper`: RL 1M environment steps, human-in-the-loop 50K, offline 50K gradient steps
    /// on 50K transitions, validation on 50 held-out maps. `quick`: a smoke run far too short
    /// to learn (the report says so).
    #[arg(long, value_enum, default_value_t = Budget::Paper)]
    pub budget: Budget,
    /// Where the live methods drive: the native simulator, or the real MetaDrive (offline
    /// methods then not available).
    #[arg(long, value_enum, default_value_t = Vehicle::Native)]
    pub vehicle: Vehicle,
    /// Runs at once (default: half the cores, at least 1: a run trains on up to 2 threads).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Print the report's Markdown only at the end (no progress view).
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The experiment's folder.
    pub dir: PathBuf,
}

/// Dispatches `hdsac experiment`.
///
/// # Errors
/// As [`table1`] and [`report::write`].
pub fn run(c: &ExperimentCommand) -> Result<()> {
    match &c.action {
        ExperimentAction::Table1(a) => table1(a),
        ExperimentAction::Report(a) => {
            print!("{}", report::write(&a.dir)?);
            Ok(())
        }
    }
}

/// `hdsac experiment table1`.
///
/// # Errors
/// A plan that cannot run (unknown method, 0 seeds, offline methods on MetaDrive, no MetaDrive
/// bridge), a folder of another experiment; failed runs are in the report, not errors.
pub fn table1(a: &Table1Args) -> Result<()> {
    let plan = Plan::table1(&a.methods, a.seeds, a.budget, a.vehicle)?;
    if a.vehicle == Vehicle::Metadrive {
        hdsac_online::metadrive::Bridge::locate()
            .context("--vehicle metadrive needs the MetaDrive bridge")?;
    }
    run::open(&a.out, &plan)?;
    let runner = run::Runner {
        program: std::env::current_exe().context("finding this program to run the runs")?,
        dir: a.out.clone(),
        plan: plan.clone(),
    };
    let jobs = a.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, |n| (n.get() / 2).max(1))
    });
    let view = Progress::new(&plan.runs(&a.out)?, a.quiet);
    let finished = runner.run_all(jobs, &|r, s| view.set(r, s))?;
    view.clear();
    let failed = finished
        .iter()
        .filter(|(_, s)| matches!(s, run::RunState::Failed(_)))
        .count();
    print!("{}", report::write(&a.out)?);
    if failed > 0 {
        eprintln!(
            "{failed} of {} runs failed (their folders' failed.txt and experiment.log say why); \
             run the same command again to retry them",
            finished.len()
        );
    }
    Ok(())
}

/// One line per run: waiting, running (with the time), done or failed.
struct Progress {
    multi: MultiProgress,
    bars: Vec<(String, ProgressBar)>,
}

impl Progress {
    fn new(runs: &[RunSpec], quiet: bool) -> Self {
        let multi = if quiet {
            MultiProgress::with_draw_target(indicatif::ProgressDrawTarget::hidden())
        } else {
            MultiProgress::new()
        };
        let style = ProgressStyle::with_template("{prefix:>18} {spinner} {msg} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner());
        let bars = runs
            .iter()
            .map(|r| {
                let b = multi.add(ProgressBar::new_spinner());
                b.set_style(style.clone());
                b.set_prefix(r.label());
                b.set_message(match run::state(&r.dir) {
                    run::RunState::Done(_) => "done (kept)",
                    run::RunState::Failed(_) => "waiting (failed before)",
                    run::RunState::NotRun => "waiting",
                });
                (r.label(), b)
            })
            .collect();
        Self { multi, bars }
    }

    fn set(&self, r: &RunSpec, state: &str) {
        if let Some((_, b)) = self.bars.iter().find(|(l, _)| *l == r.label()) {
            if state == "running" {
                b.reset_elapsed();
                b.enable_steady_tick(std::time::Duration::from_millis(250));
            } else {
                b.disable_steady_tick();
            }
            b.set_message(state.to_owned());
        }
    }

    fn clear(&self) {
        let _ = self.multi.clear();
    }
}
