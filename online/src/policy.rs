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
//! | `policy` | JSON of [`PolicySpec`]: `{"activation": "gelu", "head": "tanh_gaussian", "log_std_min": -20.0, "log_std_max": 0.5}`, with `"obs_pool": {"tail": 240, "width": 4}` when the policy min-pools its lidar (the first layer then takes the pooled size) |
//! | `config` | JSON of the algorithm's full config (so [`algorithm_from_policy`] rebuilds it) |
//!
//! The layers are `policy.0 .. policy.L-1`, weights `[out, in]`, applied as `x W^T + b` with the
//! activation between them and a linear last layer.

use std::collections::HashMap;
use std::path::Path;

use hdsac_dataset::Dims;
use hdsac_schemas::limits;
use hdsac_train::algo::NamedTensor;
use hdsac_train::checkpoint::{weights_bytes, weights_from_bytes, weights_metadata, write_atomic};
use hdsac_train::{AlgoKind, AlgoState, Algorithm, registry};

use crate::actor::is_policy_tensor;
use crate::error::OnlineError;

/// `format` of an initial-policy file.
pub const POLICY_FORMAT: &str = "hdsac-policy/1";

/// Where a session with onboard actors writes the policy its vehicles start with.
pub const INITIAL_POLICY_FILE: &str = "initial-policy.safetensors";

/// `algo`'s state with the policy tensors only.
fn policy_state(algo: &dyn Algorithm) -> AlgoState {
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
pub fn update_bytes(algo: &dyn Algorithm) -> Result<Vec<u8>, OnlineError> {
    Ok(weights_bytes(&policy_state(algo), None)?)
}

/// An initial-policy file of `algo`: its policy tensors and the metadata of the module docs.
///
/// # Errors
/// A safetensors or JSON error.
pub fn initial_policy_bytes(algo: &dyn Algorithm) -> Result<Vec<u8>, OnlineError> {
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

/// Writes [`initial_policy_bytes`] to `path` atomically (temporary file and rename), creating
/// its directory.
///
/// # Errors
/// IO, safetensors or JSON errors.
pub fn write_initial_policy(path: &Path, algo: &dyn Algorithm) -> Result<(), OnlineError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| OnlineError::Io {
            path: dir.to_owned(),
            source,
        })?;
    }
    write_atomic(path, &initial_policy_bytes(algo)?)?;
    Ok(())
}

/// Overwrites the tensors of `state` named in `update`, refusing the whole update if one of
/// them is unknown, has another shape or holds a NaN or infinite value (a policy with one acts
/// NaN, which every vehicle refuses: the watchdog would brake every step).
///
/// # Errors
/// [`OnlineError::Config`] naming the tensor; [`OnlineError::Refused`] for a non-finite one.
pub fn merge(state: &mut AlgoState, update: Vec<NamedTensor>) -> Result<(), OnlineError> {
    for t in &update {
        let Some(dst) = state.tensors.iter().find(|d| d.name == t.name) else {
            return Err(OnlineError::Config(format!("unknown tensor {}", t.name)));
        };
        if dst.shape != t.shape {
            return Err(OnlineError::Config(format!(
                "tensor {} has shape {:?}, the policy {:?}",
                t.name, t.shape, dst.shape
            )));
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
pub fn apply_policy(algo: &mut dyn Algorithm, bytes: &[u8]) -> Result<(), OnlineError> {
    load_policy_tensors(algo, weights_from_bytes(bytes, None)?)
}

/// Merges `tensors` into `algo`'s state and loads it (all or nothing, see [`merge`]).
fn load_policy_tensors(
    algo: &mut dyn Algorithm,
    tensors: Vec<NamedTensor>,
) -> Result<(), OnlineError> {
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
pub fn algorithm_from_policy(bytes: &[u8]) -> Result<Box<dyn Algorithm + Send>, OnlineError> {
    let meta = weights_metadata(bytes)?;
    let get = |k: &str| {
        meta.get(k).ok_or_else(|| {
            OnlineError::Config(format!(
                "the policy file's metadata has no {k:?} ({POLICY_FORMAT})"
            ))
        })
    };
    if get("format")? != POLICY_FORMAT {
        return Err(OnlineError::Config(format!(
            "the policy file is {:?}, not {POLICY_FORMAT}",
            get("format")?
        )));
    }
    let kind: AlgoKind = get("algorithm")?.parse()?;
    let size = |k: &str| {
        get(k)?
            .parse::<usize>()
            .map_err(|e| OnlineError::Config(format!("the policy file's {k}: {e}")))
    };
    let dims = Dims {
        obs: size("obs_dim")?,
        action: size("action_dim")?,
    };
    let config: serde_json::Value = serde_json::from_str(get("config")?)
        .map_err(|e| OnlineError::Config(format!("the policy file's config: {e}")))?;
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
fn to_json<T: serde::Serialize>(v: &T) -> Result<String, OnlineError> {
    serde_json::to_string(v).map_err(|e| OnlineError::Config(format!("policy metadata: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdsac_train::AlgoKind;

    fn algo(kind: AlgoKind, seed: u64) -> Box<dyn Algorithm + Send> {
        let mut cfg = kind.default_config();
        cfg["hidden"] = serde_json::json!([8, 8]);
        cfg["seed"] = serde_json::json!(seed);
        registry::build(kind, Dims { obs: 5, action: 2 }, &cfg).unwrap()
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
            // One flat object, as the bridge reads it.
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
    fn updates_are_all_or_nothing() {
        let obs = [0.1, -0.4, 0.3, 0.9, -0.2];
        let mut a = algo(AlgoKind::Hdsac, 1);
        let before = a.act(&obs, true);
        let other = algo(AlgoKind::Hdsac, 2);
        let mut state = policy_state(other.as_ref());
        // A good tensor first, then one of the wrong shape: nothing may change.
        state.tensors[1].shape = vec![state.tensors[1].data.len() / 2, 2];
        let bad = weights_bytes(&state, None).unwrap();
        assert!(apply_policy(a.as_mut(), &bad).is_err());
        assert_eq!(a.act(&obs, true), before);
        let mut unknown = policy_state(other.as_ref());
        unknown.tensors[0].name = "policy.9.weight".into();
        assert!(apply_policy(a.as_mut(), &weights_bytes(&unknown, None).unwrap()).is_err());
        assert!(apply_policy(a.as_mut(), b"not safetensors").is_err());
        assert_eq!(a.act(&obs, true), before);
        // One NaN anywhere (issue 22: an all-NaN update was taken and every action was NaN).
        let mut nan = policy_state(other.as_ref());
        let last = nan.tensors.len() - 1;
        nan.tensors[last].data[0] = f32::NAN;
        let e = apply_policy(a.as_mut(), &weights_bytes(&nan, None).unwrap()).unwrap_err();
        assert!(matches!(e, OnlineError::Refused(_)), "{e}");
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
}
