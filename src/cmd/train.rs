//! `hdsac train`: offline training of any algorithm from a replay table, with a progress bar,
//! metric logs (CSV + Parquet), learning-curve plots, periodic checkpoints and an exact resume.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use hdsac_dataset::{ReplayBuffers, TransitionColumns, read_table};
use hdsac_train::{AlgoKind, Algorithm, TrainError, registry, save_checkpoint, train_offline};

use crate::metrics::{MetricLog, MetricLogIo};
use crate::plot::{Panel, plot_panels};
use crate::report::{Summary, progress};

/// Offline training from a replay table built by `hdsac ingest`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Algorithm: hdsac, dsac, sac, cql, pvp, bc, hg-dagger or iwr.
    #[arg(long, default_value = "hdsac")]
    pub algo: String,
    /// Replay table directory (from `hdsac ingest`).
    #[arg(long)]
    pub replay: PathBuf,
    /// Total gradient steps to reach (with --resume: including the steps already taken).
    #[arg(long, default_value_t = 30_000)]
    pub steps: u64,
    /// Output directory: checkpoint/, metrics.csv, metrics.parquet, curves.png/svg,
    /// config.toml, summary.json.
    #[arg(short = 'o', long = "out")]
    pub out: PathBuf,
    /// TOML file with `[algo]` overrides of the algorithm's config (e.g. `proxy_bound = 1.0`)
    /// and optional `[train]` values (`seed`, `log_every`, `checkpoint_every`, `holdout_every`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the minibatch stream (and of network initialisation).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Continue the run in --out from its last checkpoint, exactly where it stopped (on the
    /// same recordings: a --replay whose recordings differ from the checkpoint's is refused).
    #[arg(long)]
    pub resume: bool,
    /// Start a new run in an --out that holds one, replacing the old run's files (refused
    /// otherwise; other files in --out are left alone).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// Average and log metrics every this many steps.
    #[arg(long)]
    pub log_every: Option<u64>,
    /// Write a checkpoint every this many steps (and always at the end).
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Hold out every k-th episode from training to measure critic values on unseen
    /// transitions (0 = train on everything).
    #[arg(long)]
    pub holdout_every: Option<u64>,
    /// H-DSAC's starting configuration: `default` (the best measured one) or `paper` (exactly
    /// the authors' published H-DSAC); sets `[algo] preset`, whose other keys still apply on
    /// top. Only with `--algo hdsac`.
    #[arg(long, value_parser = super::online::parse_preset, conflicts_with = "resume")]
    pub preset: Option<hdsac_train::Preset>,
    /// Print the summary as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

impl TrainArgs {
    /// The run's checkpoint directory under `--out`.
    fn checkpoint_dir(&self) -> PathBuf {
        self.out.join("checkpoint")
    }

    /// The run's metric log under `--out`.
    fn metrics_csv(&self) -> PathBuf {
        self.out.join("metrics.csv")
    }
}

/// `[train]` section of the config file; command-line flags win over it.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct TrainSection {
    seed: Option<u64>,
    log_every: Option<u64>,
    checkpoint_every: Option<u64>,
    holdout_every: Option<u64>,
}

#[derive(Clone, Debug, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct ConfigFile {
    train: TrainSection,
    algo: Option<toml::Table>,
}

/// Everything that decided the run, written next to the results as `config.toml`.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct RunConfig {
    hdsac_version: String,
    algo: AlgoKind,
    replay: PathBuf,
    steps: u64,
    seed: u64,
    log_every: u64,
    checkpoint_every: u64,
    holdout_every: u64,
    obs_dim: usize,
    action_dim: usize,
    human_rows: usize,
    novice_rows: usize,
    heldout_rows: usize,
    recordings: Vec<String>,
    algo_config: toml::Table,
}

/// Figures printed at the end (and written as `summary.json`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainSummary {
    pub algo: String,
    pub steps: u64,
    pub steps_this_run: u64,
    pub wall_seconds: f64,
    pub grad_steps_per_second: f64,
    pub train_rows: usize,
    pub heldout_rows: usize,
    /// Held-out intervention rows: mean critic value at the human action and at the novice
    /// action, and the fraction of rows where the human action is valued higher.
    pub heldout_q_human: Option<f64>,
    pub heldout_q_novice: Option<f64>,
    pub heldout_human_preferred: Option<f64>,
    pub last: serde_json::Value,
    pub out: PathBuf,
}

/// The run's settings: flags over the config file's `[train]` over the defaults.
struct Settings {
    file: ConfigFile,
    kind: AlgoKind,
    seed: u64,
    log_every: u64,
    checkpoint_every: u64,
    holdout_every: u64,
}

impl Settings {
    fn of(args: &TrainArgs) -> Result<Self> {
        let file: ConfigFile = match &args.config {
            Some(p) => toml::from_str(
                &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            )
            .with_context(|| format!("parsing {}", p.display()))?,
            None => ConfigFile::default(),
        };
        let kind: AlgoKind = args.algo.parse()?;
        let seed = args.seed.or(file.train.seed).unwrap_or(0);
        let log_every = args
            .log_every
            .or(file.train.log_every)
            .unwrap_or(100)
            .max(1);
        let checkpoint_every = args
            .checkpoint_every
            .or(file.train.checkpoint_every)
            .unwrap_or(5_000)
            .max(1);
        let holdout_every = args
            .holdout_every
            .or(file.train.holdout_every)
            .unwrap_or(10);
        Ok(Self {
            file,
            kind,
            seed,
            log_every,
            checkpoint_every,
            holdout_every,
        })
    }
}

/// The table's rows: the training buffers and the held-out episodes.
struct Data {
    info: hdsac_dataset::TableInfo,
    buffers: ReplayBuffers,
    heldout: TransitionColumns,
}

fn load_data(args: &TrainArgs, holdout_every: u64) -> Result<Data> {
    let (info, columns) = read_table(&args.replay)
        .with_context(|| format!("reading replay table {}", args.replay.display()))?;
    if columns.is_empty() {
        bail!(
            "replay table {} holds no transitions",
            args.replay.display()
        );
    }
    let (train_rows, heldout) = split_heldout(&columns, holdout_every);
    let dims = columns.dims();
    let mut buffers = ReplayBuffers::new(dims, train_rows.len().max(1), train_rows.len().max(1));
    buffers
        .extend_from_columns(&train_rows)
        .context("loading the replay buffers")?;
    if buffers.is_empty() {
        bail!("nothing left to train on after holding out every {holdout_every}th episode");
    }
    Ok(Data {
        info,
        buffers,
        heldout,
    })
}

/// What a training run writes in its --out (what `--force` replaces).
const TRAIN_RUN_ENTRIES: [&str; 7] = [
    "checkpoint",
    "config.toml",
    "summary.json",
    "metrics.csv",
    "metrics.parquet",
    "curves.png",
    "curves.svg",
];

/// The entries of a training run in `out`, those that exist.
fn train_run_entries(out: &Path) -> Vec<PathBuf> {
    TRAIN_RUN_ENTRIES
        .iter()
        .map(|n| out.join(n))
        .filter(|p| p.symlink_metadata().is_ok())
        .collect()
}

/// File names of `paths`, comma-separated, for a message.
fn names(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .filter_map(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join(", ")
}

fn remove_entries(paths: &[PathBuf]) -> Result<()> {
    for p in paths {
        let removed = if p.is_dir() {
            std::fs::remove_dir_all(p)
        } else {
            std::fs::remove_file(p)
        };
        removed.with_context(|| format!("removing {} (--force)", p.display()))?;
    }
    Ok(())
}

/// `--resume` continues exactly where the run stopped only on the data it trained on: the
/// recordings (name and blake3) in the checkpoint's provenance must be those of `--replay`
/// (the table's path itself may differ: a moved table is the same data).
fn check_same_recordings(checkpoint: &[String], now: &[String], replay: &Path) -> Result<()> {
    let recordings = |p: &[String]| -> std::collections::BTreeSet<String> {
        p.iter()
            .filter(|l| !l.starts_with("table:"))
            .cloned()
            .collect()
    };
    let (was, is) = (recordings(checkpoint), recordings(now));
    if was != is {
        let gone = was.difference(&is).count();
        let new = is.difference(&was).count();
        bail!(
            "--replay {} is not the data this run trained on: {gone} of the checkpoint's {} recordings are not in it and {new} of its {} are new; resume with the run's table, or start a new run",
            replay.display(),
            was.len(),
            is.len()
        );
    }
    Ok(())
}

/// The algorithm and its metric log: resumed from `--out`'s checkpoint, or fresh from the
/// config file's `[algo]` (and `--preset`) over the algorithm's defaults.
fn open_algorithm(
    args: &TrainArgs,
    set: &Settings,
    dims: hdsac_dataset::Dims,
    provenance: &[String],
) -> Result<(Box<dyn Algorithm + Send>, MetricLog)> {
    let kind = set.kind;
    let ckpt_dir = args.checkpoint_dir();
    if args.resume {
        let (algo, manifest) = registry::from_checkpoint(&ckpt_dir)
            .with_context(|| format!("resuming from {}", ckpt_dir.display()))?;
        if manifest.algorithm != kind.name() {
            bail!(
                "--algo {} but the checkpoint in {} is {}",
                kind.name(),
                ckpt_dir.display(),
                manifest.algorithm
            );
        }
        check_same_recordings(&manifest.provenance, provenance, &args.replay)?;
        let log = MetricLog::read_csv(&args.metrics_csv())?.truncated_to(algo.steps());
        return Ok((algo, log));
    }
    let held = train_run_entries(&args.out);
    if !held.is_empty() {
        if !args.force {
            bail!(
                "{} already holds a run ({}); pass --resume to continue it, --force to replace it, or choose another --out",
                args.out.display(),
                names(&held)
            );
        }
        remove_entries(&held)?;
    }
    let mut overrides = set.file.algo.as_ref().map(toml_to_json).transpose()?;
    if let Some(p) = args.preset {
        let preset = serde_json::Value::String(p.name().into());
        match overrides.get_or_insert_with(|| serde_json::json!({})) {
            serde_json::Value::Object(m) => {
                m.insert("preset".into(), preset);
            }
            _ => bail!("[algo] of the config file is not a table"),
        }
    }
    let mut config = registry::resolve_config(kind, overrides.as_ref())?;
    if let Some(obj) = config.as_object_mut() {
        obj.insert("seed".into(), serde_json::json!(set.seed));
    }
    Ok((registry::build(kind, dims, &config)?, MetricLog::new()))
}

pub fn run(args: &TrainArgs) -> Result<TrainSummary> {
    let set = Settings::of(args)?;
    let data = load_data(args, set.holdout_every)?;
    let dims = data.buffers.dims();
    let provenance: Vec<String> = std::iter::once(format!("table:{}", args.replay.display()))
        .chain(
            data.info
                .recordings
                .iter()
                .map(|r| format!("{}:{}", r.file_name, r.blake3)),
        )
        .collect();
    let (mut algo, mut log) = open_algorithm(args, &set, dims, &provenance)?;
    // Refused before the run folder is made: a table is not an on-policy learner's rollouts.
    if algo.on_policy().is_some() {
        return Err(TrainError::OnPolicy {
            algorithm: algo.name(),
        }
        .into());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    let run_config = RunConfig {
        hdsac_version: env!("CARGO_PKG_VERSION").into(),
        algo: set.kind,
        replay: args.replay.clone(),
        steps: args.steps,
        seed: set.seed,
        log_every: set.log_every,
        checkpoint_every: set.checkpoint_every,
        holdout_every: set.holdout_every,
        obs_dim: dims.obs,
        action_dim: dims.action,
        human_rows: data.buffers.human.len(),
        novice_rows: data.buffers.novice.len(),
        heldout_rows: data.heldout.len(),
        recordings: provenance.clone(),
        algo_config: json_to_toml(&algo.state().config)?,
    };
    hdsac_train::checkpoint::write_atomic(
        &args.out.join("config.toml"),
        toml::to_string_pretty(&run_config)?.as_bytes(),
    )?;

    let started = Instant::now();
    let done = train_loop(
        args,
        &set,
        algo.as_mut(),
        &data.buffers,
        &mut log,
        &provenance,
    )?;
    let wall = started.elapsed().as_secs_f64();
    log.close_window(algo.steps());
    log.write_csv(&args.metrics_csv())?;
    log.write_parquet(&args.out.join("metrics.parquet"))?;
    if log.rows().is_empty() {
        eprintln!("no metrics were logged (no steps taken): curves not drawn");
    } else {
        plot_run(&log, set.kind, &args.out)?;
    }

    let held = heldout_q(algo.as_mut(), &data.heldout);
    let summary = TrainSummary {
        algo: set.kind.name().into(),
        steps: algo.steps(),
        steps_this_run: done,
        wall_seconds: wall,
        grad_steps_per_second: if wall > 0.0 { done as f64 / wall } else { 0.0 },
        train_rows: data.buffers.len(),
        heldout_rows: data.heldout.len(),
        heldout_q_human: held.map(|h| h.0),
        heldout_q_novice: held.map(|h| h.1),
        heldout_human_preferred: held.map(|h| h.2),
        last: log.last_json(),
        out: args.out.clone(),
    };
    hdsac_train::checkpoint::write_atomic(
        &args.out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    Ok(summary)
}

/// Trains to `--steps` in chunks that end at each checkpoint; returns the steps taken. A
/// non-finite loss stops it with the last good checkpoint left as it was.
fn train_loop(
    args: &TrainArgs,
    set: &Settings,
    algo: &mut (dyn Algorithm + Send),
    buffers: &ReplayBuffers,
    log: &mut MetricLog,
    provenance: &[String],
) -> Result<u64> {
    let (ckpt_dir, metrics_csv) = (args.checkpoint_dir(), args.metrics_csv());
    let start_step = algo.steps();
    let todo = args.steps.saturating_sub(start_step);
    let bar = progress(todo, "train", args.json);
    let mut done = 0;
    // The step of the checkpoint on disk (a resumed run starts from one).
    let mut saved = args.resume.then_some(start_step);
    while done < todo {
        let every = set.checkpoint_every;
        let chunk = (every - algo.steps() % every).min(todo - done);
        let trained = train_offline(algo, buffers, chunk, set.seed, |step, m| {
            log.add(step, m, set.log_every);
            bar.inc(1);
            if step.is_multiple_of(set.log_every) {
                bar.set_message(log.last_message());
            }
        });
        if let Err(e @ TrainError::NonFinite { .. }) = trained {
            // The failing step already changed the weights: they are not saved, and the
            // checkpoint on disk (the last good state) stays as it is. The metrics up to the
            // failure are kept for diagnosis (a resume truncates them to the checkpoint).
            bar.abandon();
            log.write_csv(&metrics_csv)?;
            let kept = match saved {
                Some(step) => format!(
                    "the last good checkpoint, {} at step {step}, is kept unchanged (resume \
                     from it with --resume after changing the config)",
                    ckpt_dir.display()
                ),
                None => "no checkpoint was written (the run had not reached its first \
                         checkpoint)"
                    .to_owned(),
            };
            bail!("{e}; {kept}");
        }
        trained?;
        done += chunk;
        save_checkpoint(&ckpt_dir, algo, None, provenance)?;
        saved = Some(algo.steps());
        log.write_csv(&metrics_csv)?;
    }
    bar.finish_and_clear();
    Ok(done)
}

pub fn print(summary: &TrainSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(summary)?);
        return Ok(());
    }
    let mut s = Summary::new(format!("train {}", summary.algo));
    s.row("steps", summary.steps)
        .row("steps this run", summary.steps_this_run)
        .float("wall seconds", summary.wall_seconds)
        .float("grad steps/s", summary.grad_steps_per_second)
        .row("train rows", summary.train_rows)
        .row("held-out rows", summary.heldout_rows);
    if let (Some(h), Some(n), Some(p)) = (
        summary.heldout_q_human,
        summary.heldout_q_novice,
        summary.heldout_human_preferred,
    ) {
        s.float("held-out Q(human)", h)
            .float("held-out Q(novice)", n)
            .float("human preferred", p);
    }
    if let Some(obj) = summary.last.as_object() {
        for (k, v) in obj {
            if let Some(x) = v.as_f64() {
                s.float(format!("last {k}"), x);
            }
        }
    }
    s.row("results", summary.out.display());
    println!("{}", s.render());
    Ok(())
}

/// Rows of every `every`-th episode (by the order episodes first appear) are held out.
fn split_heldout(cols: &TransitionColumns, every: u64) -> (TransitionColumns, TransitionColumns) {
    if every == 0 {
        return (cols.clone(), TransitionColumns::new(cols.dims()));
    }
    let mut order: std::collections::HashMap<(&str, u64), u64> = std::collections::HashMap::new();
    let keep: Vec<bool> = (0..cols.len())
        .map(|i| {
            let n = order.len() as u64;
            let idx = *order
                .entry((cols.vehicle_id[i].as_str(), cols.episode_id[i]))
                .or_insert(n);
            idx % every != every - 1
        })
        .collect();
    (cols.select(|i| keep[i]), cols.select(|i| !keep[i]))
}

/// Mean critic value at a_b (human) and a_n (novice) over held-out rows where a human was in
/// control, and the fraction of those rows where the human action scores higher.
fn heldout_q(
    algo: &mut (dyn Algorithm + Send),
    held: &TransitionColumns,
) -> Option<(f64, f64, f64)> {
    let rows: Vec<usize> = (0..held.len()).filter(|&i| held.takeover[i]).collect();
    if rows.is_empty() {
        return None;
    }
    let (o, a) = (held.obs_dim, held.action_dim);
    let (mut sum_h, mut sum_n, mut preferred) = (0.0, 0.0, 0usize);
    for chunk in rows.chunks(512) {
        let obs: Vec<f32> = chunk
            .iter()
            .flat_map(|&i| held.obs[i * o..(i + 1) * o].iter().copied())
            .collect();
        let a_h: Vec<f32> = chunk
            .iter()
            .flat_map(|&i| held.action_behavior[i * a..(i + 1) * a].iter().copied())
            .collect();
        let a_n: Vec<f32> = chunk
            .iter()
            .flat_map(|&i| held.action_novice[i * a..(i + 1) * a].iter().copied())
            .collect();
        let qh = algo.q_values(&obs, &a_h, chunk.len())?;
        let qn = algo.q_values(&obs, &a_n, chunk.len())?;
        for (h, n) in qh.iter().zip(&qn) {
            sum_h += f64::from(*h);
            sum_n += f64::from(*n);
            preferred += usize::from(h > n);
        }
    }
    let k = rows.len() as f64;
    Some((sum_h / k, sum_n / k, preferred as f64 / k))
}

fn plot_run(log: &MetricLog, kind: AlgoKind, out: &Path) -> Result<()> {
    let s = |name: &str| log.series(name);
    let panels = vec![
        Panel::new("critic loss", "step")
            .line("total", s("critic_loss"))
            .line("proxy value", s("pv_loss"))
            .line("TD", s("td_loss")),
        Panel::new("mean Q on intervened rows", "step")
            .line("human action", s("q_human"))
            .line("novice action", s("q_novice")),
        Panel::new("policy loss", "step").line("policy", s("policy_loss")),
        Panel::new("temperature alpha", "step").line("alpha", s("alpha")),
        Panel::new("policy entropy", "step").line("entropy", s("entropy")),
        Panel::new("critic std", "step").line("mean std", s("mean_std")),
        Panel::new("behaviour cloning loss", "step").line("bc", s("bc_loss")),
        Panel::new("CQL penalty", "step").line("cql", s("cql_penalty")),
    ];
    for ext in ["png", "svg"] {
        plot_panels(
            &out.join(format!("curves.{ext}")),
            &format!("hdsac train {kind}"),
            &panels,
            3,
        )?;
    }
    Ok(())
}

/// `[algo]` as JSON. JSON has no NaN or infinity (serde_json would turn them into null, which
/// an optional field reads as "absent"), so such a value is refused here, by name.
fn toml_to_json(t: &toml::Table) -> Result<serde_json::Value> {
    fn check(path: &str, v: &toml::Value) -> Result<()> {
        match v {
            toml::Value::Float(x) if !x.is_finite() => {
                bail!("[algo] {path} = {x} is not a finite number")
            }
            toml::Value::Array(items) => items
                .iter()
                .enumerate()
                .try_for_each(|(i, x)| check(&format!("{path}[{i}]"), x)),
            toml::Value::Table(t) => t
                .iter()
                .try_for_each(|(k, x)| check(&format!("{path}.{k}"), x)),
            _ => Ok(()),
        }
    }
    t.iter().try_for_each(|(k, v)| check(k, v))?;
    Ok(serde_json::to_value(t)?)
}

fn json_to_toml(v: &serde_json::Value) -> Result<toml::Table> {
    // TOML has no null: drop null entries (e.g. `target_entropy = None` means "-act_dim").
    let mut v = v.clone();
    if let Some(obj) = v.as_object_mut() {
        obj.retain(|_, x| !x.is_null());
    }
    Ok(serde_json::from_value(v)?)
}
