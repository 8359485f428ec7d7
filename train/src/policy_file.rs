//! The policy as it travels: an algorithm's `policy.<layer>.weight|bias` tensors in one
//! safetensors file. A PolicyUpdate carries just the tensors; the *initial policy* of an onboard
//! actor (a vehicle that evaluates the policy itself, `[actor] placement = "onboard"`) also
//! says in its safetensors metadata how to evaluate them:
//!
//! | key | value |
//! |---|---|
//! | `format` | [`POLICY_FORMAT`] |
//! | `algorithm` | the algorithm's name (`hdsac`, ...) |
//! | `obs_dim`, `action_dim` | the vector sizes (decimal) |
//! | `policy` | JSON of [`crate::PolicySpec`]: `{"activation": "gelu", "head": "tanh_gaussian", "log_std_min": -20.0, "log_std_max": 0.5}`, with `"obs_pool": {"tail": 240, "width": 4}` when the policy min-pools its lidar (the first layer then takes the pooled size) |
//! | `config` | JSON of the algorithm's full config (so [`algorithm_from_policy`] rebuilds it) |
//!
//! The layers are `policy.0 .. policy.L-1`, weights `[out, in]`, applied as `x W^T + b` with the
//! activation between them and a linear last layer.
//!
//! Here, not in `hdsac-online`, so that whatever evaluates a policy (the online actor, `hdsac
//! policy`, the MetaDrive bridge's extension module) reads the file and takes updates by one
//! set of rules without pulling in zenoh.

use std::collections::HashMap;

use hdsac_dataset::Dims;
use hdsac_schemas::limits::{self, LimitError};

use crate::algo::{AlgoState, Algorithm, NamedTensor};
use crate::checkpoint::{CheckpointError, weights_bytes, weights_from_bytes, weights_metadata};
use crate::registry::{self, AlgoKind, RegistryError};

/// An update's version is above the current one by 1..=this (the wire's limit, re-exported for
/// an actor outside the online crate).
pub use hdsac_schemas::limits::VERSION_WINDOW;

/// `format` of an initial-policy file.
pub const POLICY_FORMAT: &str = "hdsac-policy/1";

/// Why a policy file or update was not taken.
#[derive(Debug, thiserror::Error)]
pub enum PolicyFileError {
    /// Not safetensors, a tensor that is not f32, a tensor the file lacks, or weights the
    /// algorithm does not load.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The metadata's algorithm or config is not one hdsac builds.
    #[error(transparent)]
    Registry(#[from] RegistryError),
    #[error("the policy file's metadata has no {key:?} ({POLICY_FORMAT})")]
    MissingMetadata { key: &'static str },
    #[error("the policy file is {found:?}, not {POLICY_FORMAT}")]
    Format { found: String },
    #[error("the policy file's {key}: {message}")]
    Metadata { key: &'static str, message: String },
    #[error("unknown tensor {0}")]
    UnknownTensor(String),
    #[error("tensor {name} has shape {found:?}, the policy {expected:?}")]
    Shape {
        name: String,
        found: Vec<usize>,
        expected: Vec<usize>,
    },
    /// Outside the wire's limits: a version not within the window above the current one, or
    /// a weight that is not finite.
    #[error(transparent)]
    Refused(#[from] LimitError),
    #[error("policy metadata: {0}")]
    Json(serde_json::Error),
}

/// Tensors a PolicyUpdate carries: the policy network only (`policy.<layer>.weight|bias`, and
/// `policy.obs_shift|obs_scale` of a policy that standardises its observations), not its target
/// or optimiser moments, which an actor never uses.
#[must_use]
pub fn is_policy_tensor(name: &str) -> bool {
    name.strip_prefix("policy.").is_some_and(|rest| {
        rest.starts_with(|c: char| c.is_ascii_digit()) || rest == "obs_shift" || rest == "obs_scale"
    })
}

/// `algo`'s state with the policy tensors only.
#[must_use]
pub fn policy_state(algo: &dyn Algorithm) -> AlgoState {
    let state = algo.state();
    AlgoState {
        tensors: state
            .tensors
            .into_iter()
            .filter(|t| is_policy_tensor(&t.name))
            .collect(),
        ..state
    }
}

/// The `safetensors` bytes of a PolicyUpdate: `algo`'s policy tensors, no metadata.
///
/// # Errors
/// A safetensors error (malformed shapes; does not happen for an algorithm's own tensors).
pub fn update_bytes(algo: &dyn Algorithm) -> Result<Vec<u8>, PolicyFileError> {
    Ok(weights_bytes(&policy_state(algo), None)?)
}

/// An initial-policy file of `algo`: its policy tensors and the metadata of the module docs.
///
/// # Errors
/// A safetensors or JSON error.
pub fn initial_policy_bytes(algo: &dyn Algorithm) -> Result<Vec<u8>, PolicyFileError> {
    let state = policy_state(algo);
    let dims = algo.dims();
    let metadata = HashMap::from([
        ("format".to_owned(), POLICY_FORMAT.to_owned()),
        ("algorithm".to_owned(), algo.name().to_owned()),
        ("obs_dim".to_owned(), dims.obs.to_string()),
        ("action_dim".to_owned(), dims.action.to_string()),
        ("policy".to_owned(), to_json(&algo.policy_spec())?),
        ("config".to_owned(), to_json(&state.config)?),
    ]);
    Ok(weights_bytes(&state, Some(metadata))?)
}

/// Overwrites the policy tensors of `state` named in `update`, refusing the whole update if one
/// of them is not one of the policy's ([`is_policy_tensor`]: a critic's, a target's or an
/// optimiser moment is no business of an actor's, even where `state` has it), has another shape
/// or holds a NaN or infinite value (a policy with one acts NaN, which every vehicle refuses:
/// the watchdog would brake every step).
///
/// # Errors
/// [`PolicyFileError::UnknownTensor`], [`PolicyFileError::Shape`], or
/// [`PolicyFileError::Refused`] for a non-finite tensor; `state` is unchanged then.
pub fn merge(state: &mut AlgoState, update: Vec<NamedTensor>) -> Result<(), PolicyFileError> {
    // Every tensor checked before any is written: all or nothing.
    for t in &update {
        let known = is_policy_tensor(&t.name);
        let Some(dst) = state.tensors.iter().find(|d| known && d.name == t.name) else {
            return Err(PolicyFileError::UnknownTensor(t.name.clone()));
        };
        if dst.shape != t.shape {
            return Err(PolicyFileError::Shape {
                name: t.name.clone(),
                found: t.shape.clone(),
                expected: dst.shape.clone(),
            });
        }
        limits::check_finite(&t.name, &t.data)?;
    }
    for t in update {
        if let Some(dst) = state.tensors.iter_mut().find(|d| d.name == t.name) {
            dst.data = t.data;
        }
    }
    Ok(())
}

/// Loads the policy tensors of safetensors `bytes` into `algo`, all or nothing: malformed
/// bytes, a tensor that is not f32, unknown, of another shape or not finite leave `algo` as it
/// was.
///
/// # Errors
/// What was wrong with the bytes.
pub fn apply_policy(algo: &mut dyn Algorithm, bytes: &[u8]) -> Result<(), PolicyFileError> {
    load_policy_tensors(algo, weights_from_bytes(bytes, None)?)
}

/// Takes a PolicyUpdate (its `version` and `safetensors`) into `algo`, whose weights are
/// version `current`, as an actor does: the version is above `current` by at most
/// [`VERSION_WINDOW`] (checked before the weights are parsed: a version far ahead would
/// make every later genuine update look old), then [`apply_policy`]. Returns the version
/// taken; on an error `algo` is as it was.
///
/// # Errors
/// [`PolicyFileError::Refused`] for the version or a non-finite weight, or what
/// [`apply_policy`] refuses.
pub fn take_update(
    algo: &mut dyn Algorithm,
    current: u64,
    version: u64,
    safetensors: &[u8],
) -> Result<u64, PolicyFileError> {
    limits::check_version(current, version)?;
    apply_policy(algo, safetensors)?;
    Ok(version)
}

/// Merges `tensors` into `algo`'s state and loads it (all or nothing, see [`merge`]).
fn load_policy_tensors(
    algo: &mut dyn Algorithm,
    tensors: Vec<NamedTensor>,
) -> Result<(), PolicyFileError> {
    let mut state = algo.state();
    merge(&mut state, tensors)?;
    algo.load_state(&state)?;
    Ok(())
}

/// Rebuilds the algorithm of an initial-policy file (its metadata's algorithm, sizes and
/// config) with the file's policy weights; its other networks keep their seeded initial values.
/// Every policy tensor must be in the file.
///
/// # Errors
/// A file without the metadata of [`initial_policy_bytes`], or whose tensors do not fit.
pub fn algorithm_from_policy(bytes: &[u8]) -> Result<Box<dyn Algorithm + Send>, PolicyFileError> {
    let meta = weights_metadata(bytes)?;
    let get = |key: &'static str| {
        meta.get(key)
            .ok_or(PolicyFileError::MissingMetadata { key })
    };
    let format = get("format")?;
    if format != POLICY_FORMAT {
        return Err(PolicyFileError::Format {
            found: format.clone(),
        });
    }
    let kind: AlgoKind = get("algorithm")?.parse()?;
    let size = |key: &'static str| {
        get(key)?
            .parse::<usize>()
            .map_err(|e| PolicyFileError::Metadata {
                key,
                message: e.to_string(),
            })
    };
    let dims = Dims {
        obs: size("obs_dim")?,
        action: size("action_dim")?,
    };
    let config: serde_json::Value =
        serde_json::from_str(get("config")?).map_err(|e| PolicyFileError::Metadata {
            key: "config",
            message: e.to_string(),
        })?;
    let mut algo = registry::build(kind, dims, &config)?;
    let names: Vec<String> = policy_state(algo.as_ref())
        .tensors
        .into_iter()
        .map(|t| t.name)
        .collect();
    load_policy_tensors(algo.as_mut(), weights_from_bytes(bytes, Some(&names))?)?;
    Ok(algo)
}

/// JSON text of a metadata value.
fn to_json<T: serde::Serialize>(v: &T) -> Result<String, PolicyFileError> {
    serde_json::to_string(v).map_err(PolicyFileError::Json)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn algo(kind: AlgoKind, seed: u64) -> Box<dyn Algorithm + Send> {
        let mut cfg = kind.default_config();
        cfg["hidden"] = serde_json::json!([8, 8]);
        cfg["seed"] = serde_json::json!(seed);
        registry::build(kind, Dims { obs: 5, action: 2 }, &cfg).unwrap()
    }

    #[test]
    fn only_policy_layers_travel() {
        assert!(is_policy_tensor("policy.0.weight"));
        assert!(is_policy_tensor("policy.3.bias"));
        assert!(is_policy_tensor("policy.obs_shift"));
        assert!(is_policy_tensor("policy.obs_scale"));
        assert!(!is_policy_tensor("policy.obs_other"));
        assert!(!is_policy_tensor("policy.adam_m"));
        assert!(!is_policy_tensor("policy_target.0.weight"));
        assert!(!is_policy_tensor("q1.0.weight"));
    }

    #[test]
    fn an_initial_policy_rebuilds_the_same_actions() {
        let obs = [0.1, -0.4, 0.3, 0.9, -0.2];
        for kind in [AlgoKind::Hdsac, AlgoKind::Pvp, AlgoKind::Bc] {
            let mut a = algo(kind, 3);
            let bytes = initial_policy_bytes(a.as_ref()).unwrap();
            let meta = weights_metadata(&bytes).unwrap();
            assert_eq!(meta["format"], POLICY_FORMAT);
            assert_eq!(
                (meta["obs_dim"].as_str(), meta["action_dim"].as_str()),
                ("5", "2")
            );
            let spec: serde_json::Value = serde_json::from_str(&meta["policy"]).unwrap();
            assert_eq!(
                spec["activation"],
                serde_json::to_value(a.policy_spec().activation).unwrap()
            );
            // One flat object, as an outside evaluator reads it.
            let (head, key) = match kind {
                AlgoKind::Pvp => ("tanh", "exploration_noise"),
                _ => ("tanh_gaussian", "log_std_max"),
            };
            assert_eq!(spec["head"], head, "{spec}");
            assert!(spec[key].is_number(), "{spec}");
            let names: Vec<String> = weights_from_bytes(&bytes, None)
                .unwrap()
                .into_iter()
                .map(|t| t.name)
                .collect();
            assert!(names.iter().all(|n| is_policy_tensor(n)), "{names:?}");
            // H-DSAC's policy carries its observation map as well.
            let map = usize::from(kind == AlgoKind::Hdsac) * 2;
            assert_eq!(names.len(), 6 + map, "3 layers: {names:?}");
            // Another seed's algorithm, given the file, acts as the first.
            let mut b = algorithm_from_policy(&bytes).unwrap();
            assert_eq!(a.act(&obs, true), b.act(&obs, true), "{kind:?}");
            let mut c = algo(kind, 4);
            assert_ne!(a.act(&obs, true), c.act(&obs, true));
            apply_policy(c.as_mut(), &bytes).unwrap();
            assert_eq!(a.act(&obs, true), c.act(&obs, true), "{kind:?}");
        }
    }

    #[test]
    fn a_file_without_its_metadata_is_refused_by_name() {
        let a = algo(AlgoKind::Hdsac, 1);
        let state = policy_state(a.as_ref());
        let with = |meta: &[(&str, &str)]| {
            let m = meta
                .iter()
                .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
                .collect();
            algorithm_from_policy(&weights_bytes(&state, Some(m)).unwrap())
        };
        let e = with(&[]).err().unwrap();
        assert!(
            matches!(e, PolicyFileError::MissingMetadata { key: "format" }),
            "{e}"
        );
        let e = with(&[("format", "x")]).err().unwrap();
        assert!(
            matches!(&e, PolicyFileError::Format { found } if found == "x"),
            "{e}"
        );
        let e = with(&[
            ("format", POLICY_FORMAT),
            ("algorithm", "hdsac"),
            ("obs_dim", "five"),
        ])
        .err()
        .unwrap();
        assert!(
            matches!(e, PolicyFileError::Metadata { key: "obs_dim", .. }),
            "{e}"
        );
    }

    #[test]
    fn updates_are_all_or_nothing() {
        let obs = [0.1, -0.4, 0.3, 0.9, -0.2];
        let mut a = algo(AlgoKind::Hdsac, 1);
        let before = a.act(&obs, true);
        let other = algo(AlgoKind::Hdsac, 2);
        let mut state = policy_state(other.as_ref());
        // A good tensor first, then one of the wrong shape: nothing may change.
        state.tensors[1].shape = vec![state.tensors[1].data.len() / 2, 2];
        let bad = weights_bytes(&state, None).unwrap();
        let e = apply_policy(a.as_mut(), &bad).unwrap_err();
        assert!(matches!(e, PolicyFileError::Shape { .. }), "{e}");
        assert_eq!(a.act(&obs, true), before);
        let mut unknown = policy_state(other.as_ref());
        unknown.tensors[0].name = "policy.9.weight".into();
        let e = apply_policy(a.as_mut(), &weights_bytes(&unknown, None).unwrap()).unwrap_err();
        assert!(
            matches!(&e, PolicyFileError::UnknownTensor(n) if n == "policy.9.weight"),
            "{e}"
        );
        // The critic's tensors are the algorithm's but not the policy's: an update has no
        // business with them.
        let mut critic = policy_state(other.as_ref());
        critic.tensors.extend(
            other
                .state()
                .tensors
                .into_iter()
                .filter(|t| t.name == "q1.0.weight"),
        );
        assert_eq!(critic.tensors.len(), 9);
        let e = apply_policy(a.as_mut(), &weights_bytes(&critic, None).unwrap()).unwrap_err();
        assert!(
            matches!(&e, PolicyFileError::UnknownTensor(n) if n == "q1.0.weight"),
            "{e}"
        );
        assert!(apply_policy(a.as_mut(), b"not safetensors").is_err());
        assert_eq!(a.act(&obs, true), before);
        // One NaN anywhere (issue 22: an all-NaN update was taken and every action was NaN).
        let mut nan = policy_state(other.as_ref());
        let last = nan.tensors.len() - 1;
        nan.tensors[last].data[0] = f32::NAN;
        let e = apply_policy(a.as_mut(), &weights_bytes(&nan, None).unwrap()).unwrap_err();
        assert!(
            matches!(e, PolicyFileError::Refused(LimitError::NotFinite { .. })),
            "{e}"
        );
        assert!(e.to_string().contains(&nan.tensors[last].name), "{e}");
        for t in &mut nan.tensors {
            t.data.fill(f32::INFINITY);
        }
        assert!(apply_policy(a.as_mut(), &weights_bytes(&nan, None).unwrap()).is_err());
        assert_eq!(a.act(&obs, true), before);
        // The learner's own bytes apply.
        apply_policy(a.as_mut(), &update_bytes(other.as_ref()).unwrap()).unwrap();
        assert_ne!(a.act(&obs, true), before);
        // A PolicyUpdate has no metadata, so it does not rebuild an algorithm.
        assert!(algorithm_from_policy(&update_bytes(other.as_ref()).unwrap()).is_err());
    }

    #[test]
    fn updates_are_taken_only_within_the_version_window() {
        let obs = [0.1, -0.4, 0.3, 0.9, -0.2];
        let mut a = algo(AlgoKind::Hdsac, 1);
        let before = a.act(&obs, true);
        let update = update_bytes(algo(AlgoKind::Hdsac, 2).as_ref()).unwrap();
        for (current, version) in [(0, 0), (5, 5), (5, 4), (0, VERSION_WINDOW + 1)] {
            let e = take_update(a.as_mut(), current, version, &update).unwrap_err();
            assert!(
                matches!(e, PolicyFileError::Refused(LimitError::Version { .. })),
                "{current} -> {version}: {e}"
            );
            assert_eq!(a.act(&obs, true), before);
        }
        let v = take_update(a.as_mut(), 3, 3 + VERSION_WINDOW, &update).unwrap();
        assert_eq!(v, 3 + VERSION_WINDOW);
        assert_ne!(a.act(&obs, true), before);
    }
}
