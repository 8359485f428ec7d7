//! `hdsac policy`: the policy file of an onboard actor (a vehicle that evaluates the policy
//! itself, `[actor] placement = "onboard"`): `init` writes the initial policy a session starts
//! with, `act` prints the Rust actor's actions for given observations from such a file (the
//! reference an onboard implementation is tested against).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use hdsac_dataset::Dims;
use hdsac_online::policy::{algorithm_from_policy, write_initial_policy};
use hdsac_online::session::build_algorithm;
use hdsac_train::{AlgoKind, registry};

use hdsac_online::run_dir::{checkpoint_dir, read_config};

#[derive(Debug, Args)]
pub struct PolicyCommand {
    #[command(subcommand)]
    pub command: PolicySub,
}

#[derive(Debug, Subcommand)]
pub enum PolicySub {
    /// Write the initial policy a session starts with (`hdsac online --actor onboard` writes
    /// the same to `<out>/workers/initial-policy.safetensors`): a fresh H-DSAC from the session
    /// file's `[algo]` and seed, or a checkpoint's policy. For an onboard vehicle started
    /// before the session (the bridge's `--actor onboard --policy FILE`).
    Init(InitArgs),
    /// The Rust actor's actions for observations, from an initial-policy file: JSON
    /// `{"deterministic": [[..]..], "stochastic": [[..]..]}` on stdout (`stochastic` for the
    /// standard-normal draws of --eps).
    Act(ActArgs),
}

#[derive(Debug, Args)]
pub struct InitArgs {
    /// The policy file to write (safetensors; written atomically).
    #[arg(short = 'o', long = "out")]
    pub out: PathBuf,
    /// Replace --out when it exists (refused otherwise).
    #[arg(long)]
    pub force: bool,
    /// TOML session file (its `[algo]` overrides, e.g. `hidden`, and `seed`).
    #[arg(long, conflicts_with = "init")]
    pub config: Option<PathBuf>,
    /// A checkpoint (an `hdsac train` or `hdsac online` run directory or its `checkpoint/`).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Algorithm of a fresh policy (`hdsac` as a session builds it; the others with the
    /// session file's `[algo]` overrides), e.g. to test an onboard actor on every head.
    #[arg(long, default_value = "hdsac", conflicts_with = "init")]
    pub algo: String,
    /// Observation size of a fresh policy (MetaDrive's and the native simulator's: 259).
    #[arg(long, default_value_t = 259)]
    pub obs_dim: usize,
    /// Action size of a fresh policy.
    #[arg(long, default_value_t = 2)]
    pub action_dim: usize,
}

#[derive(Debug, Args)]
pub struct ActArgs {
    /// An initial-policy file (`hdsac policy init`).
    #[arg(long)]
    pub policy: PathBuf,
    /// JSON array of observations (each an array of obs_dim numbers).
    #[arg(long)]
    pub obs: PathBuf,
    /// JSON array of standard-normal draws, one array of action_dim numbers per observation.
    #[arg(long)]
    pub eps: Option<PathBuf>,
}

fn read_rows(path: &Path, width: usize, what: &str) -> Result<Vec<Vec<f32>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let rows: Vec<Vec<f32>> =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != width) {
        bail!("{what} row {i} has {} values, {width} expected", r.len());
    }
    Ok(rows)
}

/// `hdsac policy`.
///
/// # Errors
/// Unreadable inputs, a policy file without hdsac's metadata, sizes that do not fit.
pub fn run(c: &PolicyCommand) -> Result<()> {
    match &c.command {
        PolicySub::Init(a) => {
            super::claim_output_file(&a.out, a.force)?;
            let algo = match &a.init {
                Some(dir) => {
                    let ckpt = checkpoint_dir(dir);
                    registry::from_checkpoint(&ckpt)
                        .with_context(|| format!("loading --init {}", ckpt.display()))?
                        .0
                }
                None => {
                    let cfg = read_config(a.config.as_deref())?;
                    let dims = Dims {
                        obs: a.obs_dim,
                        action: a.action_dim,
                    };
                    let kind: AlgoKind = a.algo.parse()?;
                    if kind == AlgoKind::Hdsac {
                        build_algorithm(&cfg, dims)?
                    } else {
                        let over = serde_json::Value::Object(cfg.algo.clone());
                        let config = registry::resolve_config(kind, Some(&over))?;
                        registry::build(kind, dims, &config)?
                    }
                }
            };
            write_initial_policy(&a.out, algo.as_ref())?;
            let d = algo.dims();
            eprintln!(
                "{}: {} policy, obs {} action {}",
                a.out.display(),
                algo.name(),
                d.obs,
                d.action
            );
            Ok(())
        }
        PolicySub::Act(a) => {
            let bytes = std::fs::read(&a.policy)
                .with_context(|| format!("reading {}", a.policy.display()))?;
            let mut algo = algorithm_from_policy(&bytes)
                .with_context(|| format!("loading {}", a.policy.display()))?;
            let d = algo.dims();
            let obs = read_rows(&a.obs, d.obs, "observation")?;
            let deterministic: Vec<Vec<f32>> = obs.iter().map(|o| algo.act(o, true)).collect();
            let mut out = serde_json::json!({ "deterministic": deterministic });
            if let Some(p) = &a.eps {
                let eps = read_rows(p, d.action, "eps")?;
                if eps.len() != obs.len() {
                    bail!("{} eps rows for {} observations", eps.len(), obs.len());
                }
                let stochastic: Vec<Vec<f32>> = obs
                    .iter()
                    .zip(&eps)
                    .map(|(o, e)| {
                        let mut act = vec![0.0; d.action];
                        algo.act_with_noise(o, e, &mut act);
                        act
                    })
                    .collect();
                out["stochastic"] = serde_json::json!(stochastic);
            }
            println!("{out}");
            Ok(())
        }
    }
}
