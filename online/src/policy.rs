//! The policy as it travels (the initial-policy file and PolicyUpdates, their format and rules:
//! [`hdsac_train::policy_file`]), with the errors of the online crate, and where a session puts
//! the file its onboard vehicles start with.

use std::path::Path;

use hdsac_train::Algorithm;
use hdsac_train::checkpoint::write_atomic;
use hdsac_train::policy_file::{self, PolicyFileError};

use crate::error::OnlineError;

pub use hdsac_train::policy_file::POLICY_FORMAT;

/// Where a session with onboard actors writes the policy its vehicles start with.
pub const INITIAL_POLICY_FILE: &str = "initial-policy.safetensors";

/// A policy-file error as the online crate reports it: the wire's refusals stay
/// [`OnlineError::Refused`] (the actor counts them by kind), the rest say what did not fit.
pub(crate) fn online_error(e: PolicyFileError) -> OnlineError {
    match e {
        PolicyFileError::Refused(l) => OnlineError::Refused(l),
        PolicyFileError::Checkpoint(c) => OnlineError::Checkpoint(c),
        PolicyFileError::Registry(r) => OnlineError::Registry(r),
        other => OnlineError::Config(other.to_string()),
    }
}

/// The `safetensors` bytes of a PolicyUpdate ([`policy_file::update_bytes`]).
///
/// # Errors
/// A safetensors error (malformed shapes; does not happen for an algorithm's own tensors).
pub fn update_bytes(algo: &dyn Algorithm) -> Result<Vec<u8>, OnlineError> {
    policy_file::update_bytes(algo).map_err(online_error)
}

/// An initial-policy file of `algo` ([`policy_file::initial_policy_bytes`]).
///
/// # Errors
/// A safetensors or JSON error.
pub fn initial_policy_bytes(algo: &dyn Algorithm) -> Result<Vec<u8>, OnlineError> {
    policy_file::initial_policy_bytes(algo).map_err(online_error)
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

/// Loads the policy tensors of safetensors `bytes` into `algo`, all or nothing
/// ([`policy_file::apply_policy`]).
///
/// # Errors
/// What was wrong with the bytes; [`OnlineError::Refused`] for a non-finite tensor.
pub fn apply_policy(algo: &mut dyn Algorithm, bytes: &[u8]) -> Result<(), OnlineError> {
    policy_file::apply_policy(algo, bytes).map_err(online_error)
}

/// Rebuilds the algorithm of an initial-policy file ([`policy_file::algorithm_from_policy`]).
///
/// # Errors
/// A file without the metadata of [`initial_policy_bytes`], or whose tensors do not fit.
pub fn algorithm_from_policy(bytes: &[u8]) -> Result<Box<dyn Algorithm + Send>, OnlineError> {
    policy_file::algorithm_from_policy(bytes).map_err(online_error)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdsac_dataset::Dims;
    use hdsac_train::checkpoint::weights_bytes;
    use hdsac_train::{AlgoKind, registry};

    fn algo(seed: u64) -> Box<dyn Algorithm + Send> {
        let mut cfg = AlgoKind::Hdsac.default_config();
        cfg["hidden"] = serde_json::json!([8, 8]);
        cfg["seed"] = serde_json::json!(seed);
        registry::build(AlgoKind::Hdsac, Dims { obs: 5, action: 2 }, &cfg).unwrap()
    }

    /// The rules are `policy_file`'s (tested there); here the errors the online crate's
    /// callers match on: the wire's refusals as `Refused`, the rest naming the tensor.
    #[test]
    fn refusals_keep_their_online_errors() {
        let obs = [0.1, -0.4, 0.3, 0.9, -0.2];
        let mut a = algo(1);
        let before = a.act(&obs, true);
        let mut nan = policy_file::policy_state(algo(2).as_ref());
        nan.tensors[0].data[0] = f32::NAN;
        let e = apply_policy(a.as_mut(), &weights_bytes(&nan, None).unwrap()).unwrap_err();
        assert!(matches!(e, OnlineError::Refused(_)), "{e}");
        let mut unknown = policy_file::policy_state(algo(2).as_ref());
        unknown.tensors[0].name = "policy.9.weight".into();
        let e = apply_policy(a.as_mut(), &weights_bytes(&unknown, None).unwrap()).unwrap_err();
        assert!(
            matches!(&e, OnlineError::Config(m) if m.contains("policy.9.weight")),
            "{e}"
        );
        assert_eq!(a.act(&obs, true), before);
        apply_policy(a.as_mut(), &update_bytes(algo(2).as_ref()).unwrap()).unwrap();
        assert_ne!(a.act(&obs, true), before);
    }

    #[test]
    fn a_written_initial_policy_rebuilds_the_same_actions() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("workers").join(INITIAL_POLICY_FILE);
        let mut a = algo(3);
        write_initial_policy(&path, a.as_ref()).unwrap();
        let mut b = algorithm_from_policy(&std::fs::read(&path).unwrap()).unwrap();
        let obs = [0.1, -0.4, 0.3, 0.9, -0.2];
        assert_eq!(a.act(&obs, true), b.act(&obs, true));
        let e = algorithm_from_policy(&update_bytes(a.as_ref()).unwrap())
            .err()
            .unwrap();
        assert!(
            matches!(&e, OnlineError::Config(m) if m.contains(POLICY_FORMAT)),
            "{e}"
        );
    }
}
