//! H-DSAC and its baselines (off-policy on the replay buffers, PPO on its own rollouts), networks, optimisers and checkpoints.
//!
//! Dense layers are a fused MLP with its own forward/backward on faer matmuls (see [`nn`] for
//! why not candle); checkpoints are safetensors, the format candle loads.

pub mod algo;
pub mod baselines;
pub mod bench;
pub mod checkpoint;
pub mod dist;
pub mod driver;
pub mod hdsac;
pub mod metric_log;
pub mod nn;
pub mod obs_pool;
pub mod policy_file;
pub mod ppo;
pub mod registry;

pub use algo::{AlgoState, Algorithm, PolicyHead, PolicySpec, UpdateMetrics};
pub use baselines::{Bc, BcConfig, BcLoss, BcTarget, Pvp, PvpConfig, Sac, SacConfig};
pub use checkpoint::{CheckpointError, Manifest, load_checkpoint, save_checkpoint};
pub use driver::{TrainError, train_offline};
pub use hdsac::{Hdsac, HdsacConfig, Preset};
pub use ppo::{OnPolicy, Ppo, PpoConfig};
pub use registry::{AlgoKind, RegistryError, build, from_checkpoint, resolve_config};
