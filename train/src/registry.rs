//! Algorithms by name: build one from a name and a config, or rebuild one from a checkpoint.
//! The one place that maps names to types, shared by `hdsac train`, `hdsac eval` and sessions.

use std::path::Path;
use std::str::FromStr;

use hdsac_dataset::Dims;

use crate::algo::Algorithm;
use crate::baselines::{Bc, BcConfig, Pvp, PvpConfig, Sac, SacConfig};
use crate::checkpoint::{CheckpointError, Manifest, read_checkpoint};
use crate::hdsac::{Hdsac, HdsacConfig, Preset};

/// Every algorithm this crate implements.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlgoKind {
    Hdsac,
    Dsac,
    Sac,
    Cql,
    Pvp,
    Bc,
    HgDagger,
    Iwr,
}

impl AlgoKind {
    pub const ALL: [Self; 8] = [
        Self::Hdsac,
        Self::Dsac,
        Self::Sac,
        Self::Cql,
        Self::Pvp,
        Self::Bc,
        Self::HgDagger,
        Self::Iwr,
    ];

    /// The name written into checkpoints (equal to [`Algorithm::name`] of what `build` makes).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Hdsac => "hdsac",
            Self::Dsac => "dsac",
            Self::Sac => "sac",
            Self::Cql => "cql",
            Self::Pvp => "pvp",
            Self::Bc => "bc",
            Self::HgDagger => "hg_dagger",
            Self::Iwr => "iwr",
        }
    }

    /// Whether the algorithm learns from the environment reward (the others are reward-free).
    #[must_use]
    pub fn uses_reward(self) -> bool {
        matches!(self, Self::Dsac | Self::Sac | Self::Cql)
    }

    /// The default configuration as a JSON object (the paper's / reference defaults).
    #[must_use]
    pub fn default_config(self) -> serde_json::Value {
        let v = match self {
            Self::Hdsac => serde_json::to_value(HdsacConfig::default()),
            Self::Dsac => serde_json::to_value(HdsacConfig::dsac()),
            Self::Sac => serde_json::to_value(SacConfig::default()),
            Self::Cql => serde_json::to_value(SacConfig::cql()),
            Self::Pvp => serde_json::to_value(PvpConfig::default()),
            Self::Bc => serde_json::to_value(BcConfig::default()),
            Self::HgDagger => serde_json::to_value(BcConfig::hg_dagger()),
            Self::Iwr => serde_json::to_value(BcConfig::iwr()),
        };
        v.unwrap_or_default()
    }
}

impl std::fmt::Display for AlgoKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for AlgoKind {
    type Err = RegistryError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let key = s.trim().to_ascii_lowercase().replace('-', "_");
        Self::ALL
            .into_iter()
            .find(|k| k.name() == key || (key == "hgdagger" && *k == Self::HgDagger))
            .ok_or_else(|| RegistryError::UnknownAlgorithm { name: s.to_owned() })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error("unknown algorithm {name:?} (known: hdsac, dsac, sac, cql, pvp, bc, hg-dagger, iwr)")]
    UnknownAlgorithm { name: String },
    #[error("unknown {algorithm} config key {key:?} (known: {known})")]
    UnknownKey {
        algorithm: &'static str,
        key: String,
        known: String,
    },
    #[error("{algorithm} config is not valid: {source}")]
    BadConfig {
        algorithm: &'static str,
        source: serde_json::Error,
    },
    #[error("{algorithm} preset {preset} is not valid: {reason}")]
    BadPreset {
        algorithm: &'static str,
        preset: String,
        reason: String,
    },
    #[error("the checkpoint holds no observation/action dimensions")]
    NoDims,
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// The default config of `kind` with `overrides` (a JSON object, e.g. from a TOML table)
/// laid over it. Keys the algorithm does not have are refused, so a typo is never silently
/// ignored.
///
/// # Errors
/// [`RegistryError::UnknownKey`] or [`RegistryError::BadConfig`].
pub fn resolve_config(
    kind: AlgoKind,
    overrides: Option<&serde_json::Value>,
) -> Result<serde_json::Value, RegistryError> {
    let mut config = match overrides.and_then(|o| o.get("preset")) {
        Some(preset) => preset_config(kind, preset)?,
        None => kind.default_config(),
    };
    if let (Some(serde_json::Value::Object(over)), serde_json::Value::Object(base)) =
        (overrides, &mut config)
    {
        for (k, v) in over {
            if !base.contains_key(k) {
                let mut known: Vec<&str> = base.keys().map(String::as_str).collect();
                known.sort_unstable();
                return Err(RegistryError::UnknownKey {
                    algorithm: kind.name(),
                    key: k.clone(),
                    known: known.join(", "),
                });
            }
            base.insert(k.clone(), v.clone());
        }
    }
    // Round-trip through the typed config so a wrong type is reported here.
    build(kind, Dims { obs: 1, action: 1 }, &config).map(|_| config)
}

/// The full config `preset` names (H-DSAC's `default` or `paper`); the other algorithms have
/// no presets.
fn preset_config(
    kind: AlgoKind,
    preset: &serde_json::Value,
) -> Result<serde_json::Value, RegistryError> {
    let name = preset.as_str().unwrap_or_default();
    let bad = |reason: String| RegistryError::BadPreset {
        algorithm: kind.name(),
        preset: preset.to_string(),
        reason,
    };
    if kind != AlgoKind::Hdsac {
        return Err(bad("only hdsac has presets".into()));
    }
    let preset: Preset = name.parse().map_err(bad)?;
    serde_json::to_value(preset.config()).map_err(|source| RegistryError::BadConfig {
        algorithm: kind.name(),
        source,
    })
}

/// Builds `kind` for `dims` from a full config (see [`resolve_config`]).
///
/// # Errors
/// [`RegistryError::BadConfig`] when `config` does not deserialise.
pub fn build(
    kind: AlgoKind,
    dims: Dims,
    config: &serde_json::Value,
) -> Result<Box<dyn Algorithm + Send>, RegistryError> {
    let bad = |source| RegistryError::BadConfig {
        algorithm: kind.name(),
        source,
    };
    Ok(match kind {
        AlgoKind::Hdsac | AlgoKind::Dsac => Box::new(Hdsac::new(
            dims,
            serde_json::from_value(config.clone()).map_err(bad)?,
        )),
        AlgoKind::Sac | AlgoKind::Cql => Box::new(Sac::new(
            dims,
            serde_json::from_value(config.clone()).map_err(bad)?,
        )),
        AlgoKind::Pvp => Box::new(Pvp::new(
            dims,
            serde_json::from_value(config.clone()).map_err(bad)?,
        )),
        AlgoKind::Bc | AlgoKind::HgDagger | AlgoKind::Iwr => Box::new(Bc::new(
            dims,
            serde_json::from_value(config.clone()).map_err(bad)?,
        )),
    })
}

/// Rebuilds the algorithm saved in checkpoint directory `dir`, with its weights, optimiser
/// state and counters.
///
/// # Errors
/// Unreadable checkpoints, unknown algorithms, or state that does not fit.
pub fn from_checkpoint(dir: &Path) -> Result<(Box<dyn Algorithm + Send>, Manifest), RegistryError> {
    let (state, manifest) = read_checkpoint(dir)?;
    let kind: AlgoKind = manifest.algorithm.parse()?;
    let dims = manifest.dims.ok_or(RegistryError::NoDims)?;
    let mut algo = build(kind, dims, &manifest.config)?;
    algo.load_state(&state)?;
    Ok((algo, manifest))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_match_the_algorithms() {
        let dims = Dims { obs: 3, action: 2 };
        for kind in AlgoKind::ALL {
            assert_eq!(kind.name().parse::<AlgoKind>().unwrap(), kind);
            let cfg = kind.default_config();
            let algo = build(kind, dims, &cfg).unwrap();
            assert_eq!(algo.name(), kind.name(), "{kind:?}");
        }
        assert_eq!("HG-DAgger".parse::<AlgoKind>().unwrap(), AlgoKind::HgDagger);
        assert!("ppo".parse::<AlgoKind>().is_err());
    }

    #[test]
    fn overrides_are_applied_and_typos_refused() {
        let over = serde_json::json!({ "proxy_bound": 1.0 });
        let cfg = resolve_config(AlgoKind::Hdsac, Some(&over)).unwrap();
        assert_eq!(cfg["proxy_bound"], serde_json::json!(1.0));
        let typo = serde_json::json!({ "proxy_bund": 1.0 });
        assert!(matches!(
            resolve_config(AlgoKind::Hdsac, Some(&typo)),
            Err(RegistryError::UnknownKey { .. })
        ));
        let wrong_type = serde_json::json!({ "proxy_bound": "five" });
        assert!(matches!(
            resolve_config(AlgoKind::Hdsac, Some(&wrong_type)),
            Err(RegistryError::BadConfig { .. })
        ));
    }

    #[test]
    fn a_stochastic_action_is_act_with_noise_of_the_algorithms_own_draw() {
        use rand::Rng;
        use rand_distr::StandardNormal;

        let dims = Dims { obs: 4, action: 2 };
        let obs = [0.3, -0.2, 0.5, 0.1];
        for kind in AlgoKind::ALL {
            let mut cfg = kind.default_config();
            cfg["hidden"] = serde_json::json!([8, 8]);
            let mut algo = build(kind, dims, &cfg).unwrap();
            let state: crate::algo::RngState =
                serde_json::from_value(algo.state().scalars["rng"].clone()).unwrap();
            let mut rng = state.restore();
            let eps: Vec<f32> = (0..2).map(|_| rng.sample(StandardNormal)).collect();
            let mut expected = [0.0; 2];
            algo.act_with_noise(&obs, &eps, &mut expected);
            assert_eq!(algo.act(&obs, false), expected, "{kind:?}");
            assert_ne!(
                algo.act(&obs, true),
                expected,
                "{kind:?}: the draw must matter"
            );
        }
    }

    #[test]
    fn a_preset_names_the_base_and_the_other_keys_lay_over_it() {
        let resolve = |v: serde_json::Value| resolve_config(AlgoKind::Hdsac, Some(&v));
        let typed = |v: serde_json::Value| -> HdsacConfig { serde_json::from_value(v).unwrap() };
        assert_eq!(
            typed(resolve(serde_json::json!({})).unwrap()),
            HdsacConfig::default()
        );
        assert_eq!(
            typed(resolve(serde_json::json!({"preset": "paper"})).unwrap()),
            HdsacConfig::paper()
        );
        let paper_bc =
            typed(resolve(serde_json::json!({"preset": "paper", "bc_weight": 3.0})).unwrap());
        assert_eq!(paper_bc.bc_weight, 3.0);
        assert_eq!(paper_bc.preset, Preset::Paper);
        assert_eq!(paper_bc.variance_ratio_clamp, 0.0);
        let err = resolve(serde_json::json!({"preset": "papr"}))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unknown preset") && err.contains("paper"),
            "{err}"
        );
        let err = resolve_config(AlgoKind::Sac, Some(&serde_json::json!({"preset": "paper"})))
            .unwrap_err()
            .to_string();
        assert!(err.contains("only hdsac"), "{err}");
    }

    #[test]
    fn policy_specs_say_how_the_policy_acts() {
        use crate::algo::{PolicyHead, PolicySpec};
        use crate::nn::Activation;

        let dims = Dims { obs: 3, action: 2 };
        let spec = |kind: AlgoKind| {
            build(kind, dims, &kind.default_config())
                .unwrap()
                .policy_spec()
        };
        assert_eq!(
            spec(AlgoKind::Hdsac),
            PolicySpec {
                activation: Activation::Gelu,
                head: PolicyHead::TanhGaussian {
                    log_std_min: -20.0,
                    log_std_max: 0.5
                },
                // The default pools the lidar tail (240 rays, here all 3 features) by 8.
                obs_pool: Some(crate::algo::ObsPoolSpec { tail: 3, width: 8 }),
            }
        );
        assert_eq!(spec(AlgoKind::Dsac).obs_pool, None);
        assert_eq!(
            spec(AlgoKind::Pvp),
            PolicySpec {
                activation: Activation::Relu,
                head: PolicyHead::Tanh {
                    exploration_noise: 0.1
                },
                obs_pool: None,
            }
        );
        assert!(matches!(
            spec(AlgoKind::Sac).head,
            PolicyHead::TanhGaussian { log_std_max, .. } if log_std_max == 2.0
        ));
    }

    #[test]
    fn checkpoints_rebuild_the_same_policy() {
        let dims = Dims { obs: 4, action: 2 };
        let dir = tempfile::tempdir().unwrap();
        for kind in [AlgoKind::Hdsac, AlgoKind::Pvp, AlgoKind::Iwr] {
            let mut cfg = kind.default_config();
            cfg["hidden"] = serde_json::json!([8, 8]);
            let mut algo = build(kind, dims, &cfg).unwrap();
            let path = dir.path().join(kind.name());
            crate::save_checkpoint(&path, algo.as_ref(), None, &[]).unwrap();
            let (mut back, manifest) = from_checkpoint(&path).unwrap();
            assert_eq!(manifest.algorithm, kind.name());
            let obs = [0.1, 0.2, 0.3, 0.4];
            assert_eq!(algo.act(&obs, true), back.act(&obs, true));
        }
    }
}
