//! `hdsac online`: a live H-DSAC session (vehicles, simulated human, actors, learner, recorder on
//! one zenoh network), then its replay table, checkpoint, used config, and an evaluation of the
//! deterministic policy on the `test` scenarios.
//!
//! The vehicles: the embedded native simulator (default), `--workers N` `hdsac sim serve`
//! processes of this same binary, or `--vehicles a,b` already running elsewhere (`--connect`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use hdsac_dataset::read_table;
use hdsac_online::config::ActorPlacement;
use hdsac_online::fleet::WorkerSpec;
use hdsac_online::learner::Resume;
use hdsac_online::session::SessionResult;
use hdsac_online::{SessionAlgo, SessionConfig, run_session};
use hdsac_sim::rollout::RunSummary;
use hdsac_sim::{Env, ScenarioSet};
use hdsac_train::{registry, save_checkpoint};

use super::metadrive::{Bridge, VehicleKind};
use super::validation::drive_alone;
use crate::report::{Summary, progress};

/// A live session on the `train` scenarios with the simulated human.
#[derive(Debug, Args)]
pub struct OnlineArgs {
    /// Environment steps to drive (default: the session file's, else 50000).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Output directory: session.mcap, replay/, checkpoint/, config.toml, summary.json,
    /// curve.csv (takeover rate per window), metrics.csv/.parquet (proxy values, losses) and
    /// fig5.png/.svg
    /// (default: a new `runs/online-<unix seconds>`, so a second run never meets the first).
    #[arg(short = 'o', long = "out")]
    pub out: Option<PathBuf>,
    /// TOML session file (every option of the session; see config.toml in a run's output).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Episodes of the evaluation on `test` (0: no evaluation).
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: u64,
    /// Start from this checkpoint (an offline `hdsac train` run directory or its
    /// `checkpoint/`) instead of a fresh network; its algorithm config is used.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Continue the session in --out: its checkpoint (weights, optimiser, counters), its replay
    /// table refilled into the buffers, a new recording appended to the table. --steps is then
    /// the total to reach; the session file defaults to the run's config.toml.
    #[arg(long, conflicts_with = "init")]
    pub resume: bool,
    /// Start N `hdsac sim serve` worker processes (vehicle ids w1..wN, this same binary) that
    /// all feed the one learner, each driving its share of --steps; a worker that dies is
    /// detected (heartbeats), its episode closed as truncated, and it is started again.
    /// Their output goes to `<out>/workers/<id>.log`.
    #[arg(long, conflicts_with = "vehicles")]
    pub workers: Option<u32>,
    /// What the workers are: the native simulator, or the real MetaDrive through
    /// `bridges/metadrive` (one bridge process per env; needs `scripts/setup-metadrive.sh`).
    /// With `metadrive` the session runs on 1 bridge unless --workers says more, and the
    /// evaluation after it runs on MetaDrive's held-out seeds too.
    #[arg(long, value_enum, default_value_t = VehicleKind::Native)]
    pub vehicle: VehicleKind,
    /// Drive vehicles already running elsewhere (e.g. `hdsac sim serve` or the MetaDrive
    /// bridge on other hosts) instead of the embedded one: their ids, comma-separated. Needs
    /// --connect (or --listen for them to connect here). The session ends when they reported
    /// --steps steps together.
    #[arg(long, value_delimiter = ',')]
    pub vehicles: Vec<String>,
    /// Zenoh endpoints to connect to (a router such as `tcp/10.0.0.5:7447`, or a vehicle that
    /// listens); repeat for several. Workers connect to the same endpoints, so a router joins
    /// them all.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoints the session listens on (default `tcp/127.0.0.1:<free port>`, loopback only;
    /// none when --connect is given).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Where the policy runs. `remote` (default): one Rust actor per vehicle in this process
    /// answers every observation over zenoh (a round trip per step). `onboard`: the vehicle
    /// evaluates the policy itself, in-process, as the paper's vehicle does: the session writes
    /// the initial policy (the fresh H-DSAC, or --init's) to
    /// `<out>/workers/initial-policy.safetensors`, starts each MetaDrive bridge with
    /// `--actor onboard --policy` that file, runs no actor, and the learner's PolicyUpdates
    /// reach the vehicles on their `policy` keys. Needs `--vehicle metadrive` or --vehicles
    /// that run the policy themselves (started with `hdsac policy init`'s file); the native
    /// vehicle has no onboard actor. Default: the session file's `[actor] placement`.
    #[arg(long, value_enum)]
    pub actor: Option<ActorChoice>,
    /// Print the summary as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `--actor`: where the policy runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ActorChoice {
    /// A Rust actor per vehicle in the session, over the wire.
    Remote,
    /// The vehicle runs the policy itself from the PolicyUpdates.
    Onboard,
}

impl From<ActorChoice> for ActorPlacement {
    fn from(c: ActorChoice) -> Self {
        match c {
            ActorChoice::Remote => Self::Remote,
            ActorChoice::Onboard => Self::Onboard,
        }
    }
}

/// The figures of `--json` (with --resume: over every session of the run).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct OnlineSummary {
    pub human_steps: u64,
    pub total_steps: u64,
    pub training_cost: f64,
    pub takeover_rate: f64,
    pub wall_seconds: f64,
    pub success_rate: f64,
    pub episodic_return: f64,
    pub episodic_cost: f64,
    /// Updates the evaluated policy had taken: the final policy's, or the snapshot's that
    /// `[validation]` chose.
    #[serde(default)]
    pub policy_updates: u64,
    /// That policy's success rate on the validation scenarios (none without validation).
    #[serde(default)]
    pub validation_success_rate: Option<f64>,
    /// The final policy's `test` success rate, when validation chose another one.
    #[serde(default)]
    pub final_success_rate: Option<f64>,
}

/// Where a session keeps the checkpoint whose policy `[validation]` chose (the final critics
/// and optimiser, for evaluation; `--resume` and `--init` take `checkpoint/`).
pub const BEST_CHECKPOINT: &str = "checkpoint-best";

/// `runs/online-<unix seconds>`.
fn default_out() -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    PathBuf::from(format!("runs/online-{secs}"))
}

/// Reads a session file (the defaults without one).
///
/// # Errors
/// Unreadable file or invalid TOML / unknown keys.
pub(crate) fn read_config(path: Option<&Path>) -> Result<SessionConfig> {
    let Some(p) = path else {
        return Ok(SessionConfig::default());
    };
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))
}

/// The config as used: resolved deadline, the algorithm's full config (TOML has no null, so
/// unset options are left out and mean their default).
fn used_config(cfg: &SessionConfig, algo_config: serde_json::Value) -> SessionConfig {
    let mut used = cfg.clone();
    used.clock.action_deadline_ms =
        Some(u64::try_from(cfg.clock.deadline().as_millis()).unwrap_or(u64::MAX));
    if let serde_json::Value::Object(mut m) = algo_config {
        m.retain(|_, v| !v.is_null());
        used.algo = m;
    }
    used
}

/// Puts the fleet flags into the session config.
fn apply_fleet_args(cfg: &mut SessionConfig, args: &OnlineArgs) -> Result<()> {
    if let Some(n) = args.workers {
        cfg.fleet.workers = n;
        cfg.fleet.vehicles.clear();
    }
    if args.vehicle == VehicleKind::Metadrive {
        if !args.vehicles.is_empty() {
            bail!("--vehicle metadrive starts its bridges itself; --vehicles names running ones");
        }
        super::metadrive::refuse_env_it_is_not_told(&cfg.env)?;
        // MetaDrive's engine is a singleton: one bridge process per env, at least one.
        cfg.fleet.workers = cfg.fleet.workers.max(1);
        cfg.fleet.vehicles.clear();
    }
    if !args.vehicles.is_empty() {
        cfg.fleet.vehicles.clone_from(&args.vehicles);
        cfg.fleet.workers = 0;
    }
    if !args.connect.is_empty() {
        cfg.net.connect.clone_from(&args.connect);
        // Joined through what it connects to: it needs no port of its own.
        cfg.net.listen.clear();
    }
    if !args.listen.is_empty() {
        cfg.net.listen.clone_from(&args.listen);
    }
    if !cfg.fleet.vehicles.is_empty() && cfg.net.connect.is_empty() && args.listen.is_empty() {
        bail!(
            "--vehicles drives vehicles elsewhere: say where with --connect ENDPOINT (or --listen)"
        );
    }
    if let Some(a) = args.actor {
        cfg.actor.placement = a.into();
    }
    if cfg.actor.placement == ActorPlacement::Onboard
        && args.vehicle != VehicleKind::Metadrive
        && cfg.fleet.vehicles.is_empty()
    {
        bail!(
            "--actor onboard: the native vehicle (embedded or `sim serve` workers) has no onboard \
             actor; use --vehicle metadrive, or --vehicles that run the policy themselves"
        );
    }
    if cfg.net.tls.is_some() && cfg.fleet.workers > 0 {
        bail!(
            "[net.tls] does not reach worker processes (--workers, --vehicle metadrive): each \
             would need a certificate of its own; start `hdsac sim serve --tls-*` vehicles and \
             drive them with --vehicles (docs/SECURITY.md)"
        );
    }
    Ok(())
}

/// The command line of one worker: `hdsac sim serve` of this binary, reading the session's
/// `config.toml`, logging to `<out>/workers/<id>.log`.
pub fn worker_command(exe: &Path, out: &Path, spec: &WorkerSpec) -> std::process::Command {
    let mut c = std::process::Command::new(exe);
    c.args(["sim", "serve", "--vehicle-id", spec.vehicle.as_str()])
        .arg("--config")
        .arg(out.join("config.toml"))
        .args(["--steps", &spec.steps.to_string()])
        .args(["--first-episode", &spec.first_episode.to_string()])
        .args(["--stop-with-parent", &std::process::id().to_string()]);
    for e in &spec.connect {
        c.args(["--connect", e]);
    }
    log_worker_output(&mut c, out, spec.vehicle.as_str());
    c.stdin(std::process::Stdio::null());
    c
}

/// Sends a worker's stdout and stderr to `<out>/workers/<id>.log` (appending: a restarted
/// worker logs after its predecessor).
pub(crate) fn log_worker_output(c: &mut std::process::Command, out: &Path, id: &str) {
    let log = std::fs::create_dir_all(out.join("workers")).and_then(|()| {
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(out.join("workers").join(format!("{id}.log")))
    });
    match log.and_then(|f| f.try_clone().map(|g| (f, g))) {
        Ok((f, g)) => {
            c.stdout(f).stderr(g);
        }
        // No log file: the worker's output is dropped rather than mixed into ours.
        Err(_) => {
            c.stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null());
        }
    }
}

#[derive(Debug)]
pub struct OnlineRun {
    pub summary: OnlineSummary,
    pub session: SessionResult,
    pub eval: Option<RunSummary>,
    /// `[validation]` chose a snapshot over the final policy (`summary.policy_updates` is its).
    pub chose_snapshot: bool,
    pub out: PathBuf,
}

/// What `--resume` continues from.
struct Previous {
    summary: OnlineSummary,
    resume: Resume,
    recordings: usize,
}

fn previous(out: &Path) -> Result<Previous> {
    let path = out.join("summary.json");
    let full: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?,
    )?;
    let summary: OnlineSummary = serde_json::from_value(full["summary"].clone())
        .with_context(|| format!("{} has no session summary", path.display()))?;
    let updates_before = full["learner"]["updates_total"]
        .as_u64()
        .with_context(|| format!("{} has no learner update count", path.display()))?;
    let (_, columns) = read_table(&out.join("replay")).context("reading the session's table")?;
    let recordings = std::fs::read_dir(out)?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".mcap"))
        .count();
    Ok(Previous {
        summary,
        resume: Resume {
            previous: columns,
            updates_before,
        },
        recordings,
    })
}

pub fn run_online(args: &OnlineArgs) -> Result<OnlineRun> {
    if args.resume && args.out.is_none() {
        bail!("--resume continues a run: name it with -o/--out");
    }
    let out = &args.out.clone().unwrap_or_else(default_out);
    let ckpt_dir = out.join("checkpoint");
    let config = match (&args.config, args.resume) {
        (Some(p), _) => Some(p.clone()),
        (None, true) => Some(out.join("config.toml")),
        (None, false) => None,
    };
    let mut cfg = read_config(config.as_deref())?;
    if let Some(n) = args.steps {
        cfg.steps = n;
    }
    apply_fleet_args(&mut cfg, args)?;
    let prev = if args.resume {
        Some(previous(out)?)
    } else {
        if ckpt_dir.join("manifest.json").exists() {
            bail!(
                "{} already holds a session; pass --resume to continue it or choose another --out",
                out.display()
            );
        }
        None
    };
    let steps_before = prev.as_ref().map_or(0, |p| p.summary.total_steps);
    if cfg.steps <= steps_before {
        bail!("the run already has {steps_before} steps; --steps is the total to reach");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // Built or loaded now, checked against what the vehicles announce before the first action.
    let algo = match &args.init {
        _ if args.resume => SessionAlgo::Loaded {
            algo: registry::from_checkpoint(&ckpt_dir)
                .with_context(|| format!("resuming from {}", ckpt_dir.display()))?
                .0,
            origin: format!("the checkpoint {}", ckpt_dir.display()),
        },
        Some(dir) => {
            if !cfg.algo.is_empty() {
                bail!(
                    "--init uses the checkpoint's algorithm config; remove [algo] from the session file"
                );
            }
            let ckpt = super::eval::checkpoint_dir(dir);
            SessionAlgo::Loaded {
                algo: registry::from_checkpoint(&ckpt)
                    .with_context(|| format!("loading --init {}", ckpt.display()))?
                    .0,
                origin: format!("the checkpoint {}", ckpt.display()),
            }
        }
        None => SessionAlgo::Fresh,
    };
    let algo_config = match &algo {
        SessionAlgo::Loaded { algo, .. } => algo.state().config,
        SessionAlgo::Fresh => hdsac_online::session::fresh_algo_config(&cfg)?,
    };
    hdsac_train::checkpoint::write_atomic(
        &out.join("config.toml"),
        toml::to_string_pretty(&used_config(&cfg, algo_config))?.as_bytes(),
    )?;

    let started = Instant::now();
    let recording = match &prev {
        Some(p) => out.join(format!("session-{}.mcap", p.recordings + 1)),
        None => out.join("session.mcap"),
    };
    let mut this = cfg.clone();
    this.steps = cfg.steps - steps_before;
    let bar = progress(this.steps, "online", args.json);
    let mut on_step = |r: &hdsac_online::vehicle::VehicleReport| {
        bar.set_position(r.steps);
        if r.steps.is_multiple_of(100) {
            bar.set_message(format!(
                "takeover {:.2} watchdog {}",
                r.human_steps as f64 / r.steps.max(1) as f64,
                r.watchdog_stops
            ));
        }
    };
    let resume = prev.as_ref().map(|p| p.resume.clone());
    // Onboard actors start from a file: the algorithm is built (or loaded) and its policy
    // written before the vehicles start; they are checked against it at the handshake.
    let algo = if this.actor.placement == ActorPlacement::Onboard {
        hdsac_online::session::prepare_onboard(
            &this,
            algo,
            super::metadrive::METADRIVE_DIMS,
            &super::metadrive::initial_policy_path(out),
        )?
    } else {
        algo
    };
    let exe = std::env::current_exe().context("finding this program to start workers")?;
    let bridge = match args.vehicle {
        VehicleKind::Native => None,
        VehicleKind::Metadrive => Some(Bridge::locate()?),
    };
    let launcher = |spec: &WorkerSpec| match &bridge {
        Some(b) => super::metadrive::worker_command(b, &exe, out, &this, spec),
        None => worker_command(&exe, out, spec),
    };
    let mut session = run_session(
        &this,
        &recording,
        algo,
        resume,
        &mut on_step,
        Some(&launcher),
    )?;
    bar.finish_and_clear();

    let ingest = hdsac_ingest::ingest_files(
        std::slice::from_ref(&recording),
        &out.join("replay"),
        args.resume,
    )
    .context("ingesting the session's recording")?;
    let provenance: Vec<String> = ingest
        .files
        .iter()
        .map(|f| format!("online:{}:{}", f.path.display(), f.blake3))
        .collect();
    save_checkpoint(&ckpt_dir, session.learner.algo.as_ref(), None, &provenance)?;
    super::online_curves::write_session_curves(
        out,
        steps_before,
        &session.vehicle.curve,
        &session.learner.metrics,
    )?;

    // Choosing the policy on held-out maps of the native simulator (a MetaDrive session's
    // policy is judged on MetaDrive alone).
    let validation = if cfg.validation.episodes > 0 && args.vehicle == VehicleKind::Native {
        let at = (
            steps_before + session.learner.report.transitions,
            session.learner.report.updates_total,
        );
        let v = super::validation::validate(
            session.learner.algo.as_mut(),
            at,
            &session.learner.snapshots,
            &cfg.env,
            &cfg.validation,
        )?;
        super::validation::write(out, &v, &cfg.validation)?;
        Some(v)
    } else {
        None
    };
    let mut selected = match (&validation, cfg.validation.select) {
        (Some(v), true) => super::validation::best_algorithm(
            session.learner.algo.as_ref(),
            v,
            &session.learner.snapshots,
        )?,
        _ => None,
    };
    if let (Some(algo), Some(point)) = (&selected, validation.as_ref().and_then(|v| v.best_point()))
    {
        let mut why = provenance.clone();
        why.push(format!(
            "policy: the snapshot of update {} ({} transitions), best on validation {}..={}",
            point.updates,
            point.transitions,
            cfg.validation.scenarios.first,
            cfg.validation.scenarios.last
        ));
        save_checkpoint(&out.join(BEST_CHECKPOINT), algo.as_ref(), None, &why)?;
    }
    let wall_seconds = started.elapsed().as_secs_f64();

    let mut test_env = None;
    let eval = if args.eval_episodes > 0 && args.vehicle == VehicleKind::Metadrive {
        let policy = hdsac_online::session::clone_algorithm(session.learner.algo.as_ref())?;
        Some(super::metadrive::evaluate(
            policy,
            ScenarioSet::TEST,
            args.eval_episodes,
            cfg.env.horizon.unwrap_or(1000),
            false,
            &out.join("eval-metadrive.log"),
        )?)
    } else if args.eval_episodes > 0 {
        let algo = match selected.as_mut() {
            Some(b) => b.as_mut(),
            None => session.learner.algo.as_mut(),
        };
        let env = test_env.insert(Env::generated(cfg.env.clone())?);
        Some(drive_alone(
            algo,
            env,
            ScenarioSet::TEST,
            args.eval_episodes,
        )?)
    } else {
        None
    };
    // The final policy on `test` too when another one was chosen, so both are on record (on
    // the same env: each episode resets it from its seed).
    let final_eval = match (&selected, test_env.as_mut()) {
        (Some(_), Some(env)) => Some(drive_alone(
            session.learner.algo.as_mut(),
            env,
            ScenarioSet::TEST,
            args.eval_episodes,
        )?),
        _ => None,
    };
    let chose_snapshot = selected.is_some();
    let evaluated = validation.as_ref().and_then(|v| {
        if chose_snapshot {
            v.best_point()
        } else {
            v.points.last()
        }
    });
    let v = &session.vehicle;
    let e = eval.unwrap_or_default();
    let before = prev.map(|p| p.summary).unwrap_or_default();
    let (human, total) = (
        before.human_steps + v.human_steps,
        before.total_steps + v.steps,
    );
    let summary = OnlineSummary {
        human_steps: human,
        total_steps: total,
        training_cost: before.training_cost + v.total_cost,
        takeover_rate: human as f64 / total.max(1) as f64,
        wall_seconds: before.wall_seconds + wall_seconds,
        success_rate: e.success_rate,
        episodic_return: e.episodic_return,
        episodic_cost: e.episodic_cost,
        policy_updates: evaluated.map_or(session.learner.report.updates_total, |p| p.updates),
        validation_success_rate: evaluated.map(|p| p.summary.success_rate),
        final_success_rate: final_eval.map(|f| f.success_rate),
    };
    let full = serde_json::json!({
        "summary": summary,
        "vehicle": v,
        "actor": session.actor,
        "actor_placement": this.actor.placement,
        "learner": session.learner.report,
        "assembly": session.learner.assembly,
        "recorder": session.recorder,
        "eval": eval,
        "final_eval": final_eval,
        "validation": validation,
        "actor_latency_p50_us": v.latency_quantile_us(0.5),
        "actor_latency_p99_us": v.latency_quantile_us(0.99),
        "locators": session.locators,
        "fleet": session.fleet,
        "announced": session.announced,
    });
    hdsac_train::checkpoint::write_atomic(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&full)?.as_bytes(),
    )?;
    Ok(OnlineRun {
        summary,
        session,
        eval,
        chose_snapshot,
        out: out.clone(),
    })
}

pub fn print(r: &OnlineRun, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(&r.summary)?);
        return Ok(());
    }
    let s0 = &r.summary;
    let v = &r.session.vehicle;
    let l = &r.session.learner.report;
    let mut s = Summary::new("online");
    let f = &r.session.fleet;
    let a = &r.session.announced;
    s.row(
        "vehicles",
        format!(
            "{} ({}), obs {} action {} {}",
            f.vehicles.len(),
            f.mode,
            a.obs_dim,
            a.action_dim,
            a.obs_layout
        ),
    );
    if f.mode != "embedded" {
        let restarts: u32 = f.vehicles.iter().map(|v| v.restarts).sum();
        s.row(
            "vehicles lost / restarted",
            format!("{} / {restarts}", f.losses()),
        );
        for v in f
            .vehicles
            .iter()
            .filter(|v| !v.losses.is_empty() || v.given_up.is_some())
        {
            let what: Vec<String> = v
                .losses
                .iter()
                .map(|l| {
                    format!(
                        "{} at step {} ({:.1} s)",
                        l.reason, l.at_steps, l.at_seconds
                    )
                })
                .chain(v.given_up.iter().map(|g| format!("given up: {g}")))
                .collect();
            s.row(format!("  {}", v.vehicle_id), what.join("; "));
        }
    }
    s.row("total steps", s0.total_steps)
        .row("human steps", s0.human_steps)
        .float("takeover rate", s0.takeover_rate)
        .float("training cost", s0.training_cost)
        .row("episodes finished", v.episodes.len())
        .float("drive steps/s", v.steps as f64 / v.wall_seconds.max(1e-9))
        .row(
            "gradient updates (live + catch-up)",
            format!("{} + {}", l.updates_live, l.updates_catch_up),
        )
        .row("policy versions published", l.policy_versions_published)
        .row(
            "stale / invalid actions",
            format!("{} / {}", v.stale_actions, v.invalid_actions),
        )
        .row("watchdog stops", v.watchdog_stops);
    if let (Some(p50), Some(p99)) = (v.latency_quantile_us(0.5), v.latency_quantile_us(0.99)) {
        s.row(
            "actor latency p50 / p99 (us)",
            format!("{p50:.0} / {p99:.0}"),
        );
    }
    if let Some(v) = s0.validation_success_rate {
        s.row(
            "policy evaluated",
            if r.chose_snapshot {
                format!(
                    "update {} (best on validation: success {v:.2})",
                    s0.policy_updates
                )
            } else {
                format!(
                    "final, update {} (validation success {v:.2})",
                    s0.policy_updates
                )
            },
        );
    }
    if r.eval.is_some() {
        s.float("test success rate", s0.success_rate)
            .float("test episodic return", s0.episodic_return)
            .float("test episodic cost", s0.episodic_cost);
        if let Some(f) = s0.final_success_rate {
            s.float("test success rate, final policy", f);
        }
    }
    s.float("wall seconds", s0.wall_seconds)
        .row("results", r.out.display());
    println!("{}", s.render());
    Ok(())
}

/// `hdsac bench online`: actor latency (observation published -> action received at the
/// vehicle) over a lockstep session while the learner trains, and the session's step rate.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchOnlineArgs {
    /// Steps of the measured session.
    #[arg(long, default_value_t = 10_000)]
    pub steps: u64,
    /// Session file (default: the embedded default, lockstep).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct OnlineBench {
    pub steps: u64,
    pub steps_per_second: f64,
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
    pub latency_max_us: Option<f64>,
    pub gradient_updates_live: u64,
    pub watchdog_stops: u64,
}

pub fn bench(args: &BenchOnlineArgs) -> Result<()> {
    let mut cfg = read_config(args.config.as_deref())?;
    cfg.steps = args.steps;
    let dir = tempfile::tempdir()?;
    let bar = progress(cfg.steps, "bench", args.json);
    let r = run_session(
        &cfg,
        &dir.path().join("bench.mcap"),
        SessionAlgo::Fresh,
        None,
        &mut |v| bar.set_position(v.steps),
        None,
    )?;
    bar.finish_and_clear();
    let v = &r.vehicle;
    let b = OnlineBench {
        steps: v.steps,
        steps_per_second: v.steps as f64 / v.wall_seconds.max(1e-9),
        latency_p50_us: v.latency_quantile_us(0.5),
        latency_p99_us: v.latency_quantile_us(0.99),
        latency_max_us: v.latency_quantile_us(1.0),
        gradient_updates_live: r.learner.report.updates_live,
        watchdog_stops: v.watchdog_stops,
    };
    if args.json {
        println!("{}", serde_json::to_string(&b)?);
        return Ok(());
    }
    let us = |x: Option<f64>| x.map_or_else(|| "-".to_owned(), |v| format!("{v:.0}"));
    let mut s = Summary::new("bench online (lockstep, learner training)");
    s.row("steps", b.steps)
        .float("steps/s", b.steps_per_second)
        .row("actor latency p50 (us)", us(b.latency_p50_us))
        .row("actor latency p99 (us)", us(b.latency_p99_us))
        .row("actor latency max (us)", us(b.latency_max_us))
        .row("gradient updates while driving", b.gradient_updates_live)
        .row("watchdog stops", b.watchdog_stops);
    println!("{}", s.render());
    Ok(())
}
