//! Algorithms by name: build one from a name and a config, or rebuild one from a checkpoint.
//! The one place that maps names to types, shared by `hdsac train`, `hdsac eval` and sessions.

use std::path::Path;
use std::str::FromStr;

use hdsac_dataset::Dims;

use crate::algo::{Algorithm, ConfigError};
use crate::baselines::{Bc, BcConfig, Pvp, PvpConfig, Sac, SacConfig};
use crate::checkpoint::{CheckpointError, Manifest, read_checkpoint};
use crate::hdsac::{Hdsac, HdsacConfig, Preset};
use crate::ppo::{Ppo, PpoConfig};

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
    Ppo,
}

impl AlgoKind {
    pub const ALL: [Self; 9] = [
        Self::Hdsac,
        Self::Dsac,
        Self::Sac,
        Self::Cql,
        Self::Pvp,
        Self::Bc,
        Self::HgDagger,
        Self::Iwr,
        Self::Ppo,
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
            Self::Ppo => "ppo",
        }
    }

    /// Whether the algorithm learns from the environment reward (the others are reward-free).
    #[must_use]
    pub fn uses_reward(self) -> bool {
        matches!(self, Self::Dsac | Self::Sac | Self::Cql | Self::Ppo)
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
            Self::Ppo => serde_json::to_value(PpoConfig::default()),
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
    #[error(
        "unknown algorithm {name:?} (known: hdsac, dsac, sac, cql, pvp, bc, hg-dagger, iwr, ppo)"
    )]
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
    /// A value outside its range, e.g. "hdsac config: gamma = 2 is outside [0, 1)".
    #[error(transparent)]
    OutOfRange(#[from] ConfigError),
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
/// [`RegistryError::UnknownKey`], [`RegistryError::BadConfig`] or
/// [`RegistryError::OutOfRange`].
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
                return Err(unknown_key(kind, base, k));
            }
            base.insert(k.clone(), v.clone());
        }
    }
    // Round-trip through the typed config so a wrong type is reported here.
    build(kind, Dims { obs: 1, action: 1 }, &config).map(|_| config)
}

/// [`RegistryError::UnknownKey`] for `key`, listing the keys `kind` does have.
fn unknown_key(
    kind: AlgoKind,
    own: &serde_json::Map<String, serde_json::Value>,
    key: &str,
) -> RegistryError {
    let mut known: Vec<&str> = own.keys().map(String::as_str).collect();
    known.sort_unstable();
    RegistryError::UnknownKey {
        algorithm: kind.name(),
        key: key.to_owned(),
        known: known.join(", "),
    }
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

/// Builds `kind` for `dims` from a full config (see [`resolve_config`]), after checking every
/// value against its documented range (`validate` of the config types).
///
/// # Errors
/// [`RegistryError::BadConfig`] when `config` does not deserialise,
/// [`RegistryError::OutOfRange`] when a value lies outside its range.
pub fn build(
    kind: AlgoKind,
    dims: Dims,
    config: &serde_json::Value,
) -> Result<Box<dyn Algorithm + Send>, RegistryError> {
    fn typed<T: serde::de::DeserializeOwned>(
        kind: AlgoKind,
        config: &serde_json::Value,
    ) -> Result<T, RegistryError> {
        serde_json::from_value(config.clone()).map_err(|source| RegistryError::BadConfig {
            algorithm: kind.name(),
            source,
        })
    }
    // A full config holds only the algorithm's own keys: another algorithm's config under
    // this name (say a SAC policy file relabelled `ppo`) is refused, not half-read.
    if let (serde_json::Value::Object(given), serde_json::Value::Object(own)) =
        (config, kind.default_config())
        && let Some(k) = given.keys().find(|k| !own.contains_key(k.as_str()))
    {
        return Err(unknown_key(kind, &own, k));
    }
    Ok(match kind {
        AlgoKind::Hdsac | AlgoKind::Dsac => {
            let cfg: HdsacConfig = typed(kind, config)?;
            cfg.validate()?;
            Box::new(Hdsac::new(dims, cfg))
        }
        AlgoKind::Sac | AlgoKind::Cql => {
            let cfg: SacConfig = typed(kind, config)?;
            cfg.validate()?;
            Box::new(Sac::new(dims, cfg))
        }
        AlgoKind::Pvp => {
            let cfg: PvpConfig = typed(kind, config)?;
            cfg.validate()?;
            Box::new(Pvp::new(dims, cfg))
        }
        AlgoKind::Bc | AlgoKind::HgDagger | AlgoKind::Iwr => {
            let cfg: BcConfig = typed(kind, config)?;
            cfg.validate()?;
            Box::new(Bc::new(dims, cfg))
        }
        AlgoKind::Ppo => {
            let cfg: PpoConfig = typed(kind, config)?;
            cfg.validate()?;
            Box::new(Ppo::new(dims, cfg))
        }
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
        assert!("ppo2".parse::<AlgoKind>().is_err());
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
        // A full config of another algorithm is refused under this one's name.
        let sac = AlgoKind::Sac.default_config();
        assert!(matches!(
            build(AlgoKind::Ppo, Dims { obs: 1, action: 1 }, &sac),
            Err(RegistryError::UnknownKey {
                algorithm: "ppo",
                ..
            })
        ));
        let wrong_type = serde_json::json!({ "proxy_bound": "five" });
        assert!(matches!(
            resolve_config(AlgoKind::Hdsac, Some(&wrong_type)),
            Err(RegistryError::BadConfig { .. })
        ));
    }

    /// `resolve_config(kind, overrides)`'s error text, or a panic when it is accepted.
    fn refused(kind: AlgoKind, overrides: serde_json::Value) -> String {
        match resolve_config(kind, Some(&overrides)) {
            Ok(_) => panic!("{kind} accepted {overrides}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn out_of_range_values_are_refused_naming_the_field_and_its_range() {
        use serde_json::json;
        let cases = [
            (
                AlgoKind::Hdsac,
                json!({"gamma": 2.0}),
                "hdsac config: gamma = 2 is outside [0, 1)",
            ),
            (
                AlgoKind::Hdsac,
                json!({"gamma": 1.0}),
                "hdsac config: gamma = 1 is outside [0, 1)",
            ),
            // 1e300 does not fit an f32: it arrives as inf.
            (
                AlgoKind::Hdsac,
                json!({"gamma": 1e300}),
                "hdsac config: gamma = inf is outside [0, 1)",
            ),
            (
                AlgoKind::Hdsac,
                json!({"tau": -3.0}),
                "hdsac config: tau = -3 is outside (0, 1]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"tau": 0.0}),
                "hdsac config: tau = 0 is outside (0, 1]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"lr_critic": 1e30}),
                "hdsac config: lr_critic = 1e30 is outside [0, 1]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"hidden": [256, 0]}),
                "hdsac config: hidden[1] = 0 is outside [1, 16384]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"hidden": [0]}),
                "hdsac config: hidden[0] = 0 is outside [1, 16384]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"batch": {"human": 0, "novice": 0}}),
                "hdsac config: batch.human + batch.novice = 0 + 0 = 0 is outside [1, 65536]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"policy_delay": 0}),
                "hdsac config: policy_delay = 0 is outside [1, 1e6]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"obs_pool_width": 0}),
                "hdsac config: obs_pool_width = 0 is outside [1, 65536]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"bc_weight": -1.0}),
                "hdsac config: bc_weight = -1 is outside [0, 1e6]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"takeover_cost": -0.5}),
                "hdsac config: takeover_cost = -0.5 is outside [0, 1e6]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"proxy_bound": -5.0}),
                "hdsac config: proxy_bound = -5 is outside (0, 1e6]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"eps_clip": -1.0}),
                "hdsac config: eps_clip = -1 is outside [0, 1e3]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"variance_ratio_clamp": 0.5}),
                "hdsac config: variance_ratio_clamp = 0.5 is outside 0 (off) or [1, 1e6]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"log_std_min": 1.0}),
                "hdsac config: log_std_min = 1 is outside [-50, log_std_max = 0.5]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"target_entropy": 1e9}),
                "hdsac config: target_entropy = 1e9 is outside [-1e4, 1e4]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"obs_std_floor": 0.0}),
                "hdsac config: obs_std_floor = 0 is outside (0, 1e6]",
            ),
            (
                AlgoKind::Hdsac,
                json!({"weight_decay": -1.0}),
                "hdsac config: weight_decay = -1 is outside [0, 2e3] (lr_critic and lr_policy \
                 times weight_decay at most 1)",
            ),
            (
                AlgoKind::Hdsac,
                json!({"weight_decay": 5000.0}),
                "hdsac config: weight_decay = 5000 is outside [0, 2e3] (lr_critic and \
                 lr_policy times weight_decay at most 1)",
            ),
            (
                AlgoKind::Dsac,
                json!({"gamma": 1.1}),
                "dsac config: gamma = 1.1 is outside [0, 1)",
            ),
            (
                AlgoKind::Sac,
                json!({"tau": 2.0}),
                "sac config: tau = 2 is outside (0, 1]",
            ),
            (
                AlgoKind::Cql,
                json!({"cql_samples": 0}),
                "cql config: cql_samples = 0 is outside [1, 1024]",
            ),
            (
                AlgoKind::Sac,
                json!({"cql_weight": -1.0}),
                "sac config: cql_weight = -1 is outside [0, 1e6]",
            ),
            (
                AlgoKind::Pvp,
                json!({"policy_delay": 0}),
                "pvp config: policy_delay = 0 is outside [1, 1e6]",
            ),
            (
                AlgoKind::Pvp,
                json!({"lr": 5.0}),
                "pvp config: lr = 5 is outside [0, 1]",
            ),
            (
                AlgoKind::Pvp,
                json!({"target_noise_clip": -0.5}),
                "pvp config: target_noise_clip = -0.5 is outside [0, 10]",
            ),
            (
                AlgoKind::Bc,
                json!({"batch": {"human": 0, "novice": 0}}),
                "bc config: batch.human + batch.novice = 0 + 0 = 0 is outside [1, 65536]",
            ),
            (
                AlgoKind::Iwr,
                json!({"intervention_weight": -2.0}),
                "iwr config: intervention_weight = -2 is outside [0, 1e6]",
            ),
            (
                AlgoKind::HgDagger,
                json!({"lr": -1e-3}),
                "hg_dagger config: lr = -0.001 is outside [0, 1]",
            ),
        ];
        for (kind, over, want) in cases {
            assert_eq!(refused(kind, over.clone()), want, "{kind} {over}");
        }
        // Too many layers.
        let deep = refused(AlgoKind::Sac, json!({"hidden": vec![8; 17]}));
        assert!(
            deep.contains("hidden") && deep.contains("at most 16 layers"),
            "{deep}"
        );
    }

    #[test]
    fn nan_is_refused_in_every_float_field_of_every_algorithm() {
        // JSON has no NaN: build from typed configs, which is what a caller of Hdsac::new etc.
        // would hold. Every f32 field set to NaN fails validate, naming that field.
        type Set = fn(&mut HdsacConfig);
        let fields: Vec<(&str, Set)> = vec![
            ("gamma", |c| c.gamma = f32::NAN),
            ("tau", |c| c.tau = f32::NAN),
            ("lr_critic", |c| c.lr_critic = f32::NAN),
            ("lr_policy", |c| c.lr_policy = f32::NAN),
            ("lr_alpha", |c| c.lr_alpha = f32::NAN),
            ("initial_log_alpha", |c| c.initial_log_alpha = f32::NAN),
            ("target_entropy", |c| c.target_entropy = Some(f32::NAN)),
            ("proxy_bound", |c| c.proxy_bound = f32::NAN),
            ("variance_b", |c| c.variance_b = f32::NAN),
            ("target_clip_sigmas", |c| c.target_clip_sigmas = f32::NAN),
            ("eps_clip", |c| c.eps_clip = f32::NAN),
            ("variance_ratio_clamp", |c| {
                c.variance_ratio_clamp = f32::NAN
            }),
            ("log_std_min", |c| c.log_std_min = f32::NAN),
            ("log_std_max", |c| c.log_std_max = f32::NAN),
            ("bc_weight", |c| c.bc_weight = f32::NAN),
            ("obs_std_floor", |c| c.obs_std_floor = f32::NAN),
            ("obs_noise", |c| c.obs_noise = f32::NAN),
            ("weight_decay", |c| c.weight_decay = f32::NAN),
            ("takeover_cost", |c| c.takeover_cost = f32::NAN),
        ];
        for (name, set) in &fields {
            let mut c = HdsacConfig::default();
            set(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(
                e.contains(&format!("{name} = NaN is outside")),
                "{name}: {e}"
            );
        }
        assert!(HdsacConfig::default().validate().is_ok());
        let nan = f32::NAN;
        let sac = SacConfig {
            lr_alpha: nan,
            ..SacConfig::default()
        };
        assert!(
            sac.validate()
                .unwrap_err()
                .to_string()
                .contains("lr_alpha = NaN")
        );
        let pvp = PvpConfig {
            exploration_noise: nan,
            ..PvpConfig::default()
        };
        assert!(
            pvp.validate()
                .unwrap_err()
                .to_string()
                .contains("exploration_noise = NaN")
        );
        let bc = BcConfig {
            log_std_max: nan,
            ..BcConfig::default()
        };
        assert!(
            bc.validate()
                .unwrap_err()
                .to_string()
                .contains("log_std_max = NaN")
        );
        // NaN inside a checkpoint's config (serde_json writes it as null: refused by type).
        let mut cfg = serde_json::to_value(HdsacConfig::default()).unwrap();
        cfg["gamma"] = serde_json::to_value(f32::NAN).unwrap();
        assert!(matches!(
            build(AlgoKind::Hdsac, Dims { obs: 2, action: 1 }, &cfg),
            Err(RegistryError::BadConfig { .. })
        ));
    }

    #[test]
    fn every_default_and_preset_and_the_edges_of_each_range_are_accepted() {
        use serde_json::json;
        for kind in AlgoKind::ALL {
            resolve_config(kind, None).unwrap();
        }
        resolve_config(AlgoKind::Hdsac, Some(&json!({"preset": "paper"}))).unwrap();
        for over in [
            json!({"gamma": 0.0, "tau": 1.0, "lr_critic": 1.0, "lr_policy": 0.0, "lr_alpha": 0.0}),
            json!({"gamma": 0.999_999, "policy_delay": 1, "hidden": [], "batch": {"human": 1, "novice": 0}}),
            json!({"variance_ratio_clamp": 0.0, "variance_b": 0.0, "eps_clip": 0.0, "bc_weight": 0.0}),
            json!({"variance_ratio_clamp": 1.0, "log_std_min": 0.5, "obs_pool_width": 1}),
            json!({"hidden": [16384], "batch": {"human": 32768, "novice": 32768}}),
        ] {
            resolve_config(AlgoKind::Hdsac, Some(&over)).unwrap_or_else(|e| panic!("{over}: {e}"));
        }
        resolve_config(
            AlgoKind::Pvp,
            Some(&json!({"target_noise": 0.0, "exploration_noise": 10.0})),
        )
        .unwrap();
        resolve_config(AlgoKind::Iwr, Some(&json!({"intervention_weight": null}))).unwrap();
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
