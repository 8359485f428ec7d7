//! Checkpoints commit as one step and verify: weights that are not the ones the manifest was
//! written with are refused, and a save stopped before its manifest leaves the previous
//! checkpoint readable.

// Helpers outside #[test] fns are test code too.
#![allow(clippy::unwrap_used, clippy::panic)]

use std::path::Path;

use hdsac_dataset::{BatchSplit, Dims};
use hdsac_train::algo::Algorithm;
use hdsac_train::checkpoint::{
    CheckpointError, MANIFEST_FILE, PREVIOUS_WEIGHTS_FILE, SaveStop, WEIGHTS_FILE, load_checkpoint,
    read_checkpoint, save_checkpoint, save_checkpoint_stopping_at,
};
use hdsac_train::{Hdsac, HdsacConfig};

const D: Dims = Dims { obs: 4, action: 2 };

fn small(seed: u64) -> Hdsac {
    Hdsac::new(
        D,
        HdsacConfig {
            hidden: vec![8, 8],
            batch: BatchSplit {
                human: 4,
                novice: 4,
            },
            obs_pool_tail: 0,
            seed,
            ..HdsacConfig::default()
        },
    )
}

fn policy_params(a: &dyn Algorithm) -> Vec<f32> {
    a.state()
        .tensors
        .into_iter()
        .filter(|t| t.name.starts_with("policy."))
        .flat_map(|t| t.data)
        .collect()
}

fn names(dir: &Path) -> Vec<String> {
    let mut n: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    n.sort();
    n
}

fn mismatch(dir: &Path) -> String {
    match read_checkpoint(dir) {
        Err(e @ CheckpointError::WeightsMismatch { .. }) => e.to_string(),
        Err(e) => panic!("another error: {e}"),
        Ok(_) => panic!("{} was accepted", dir.display()),
    }
}

#[test]
fn a_save_leaves_weights_and_a_manifest_naming_their_hash_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let a = small(1);
    let m = save_checkpoint(dir.path(), &a, None, &[]).unwrap();
    let bytes = std::fs::read(dir.path().join(WEIGHTS_FILE)).unwrap();
    assert_eq!(
        m.weights_blake3.as_deref(),
        Some(blake3::hash(&bytes).to_hex().as_str())
    );
    assert_eq!(m.weights_bytes, Some(bytes.len() as u64));
    // Saved twice: still only the two files (no temporary or previous weights left).
    save_checkpoint(dir.path(), &a, None, &[]).unwrap();
    assert_eq!(names(dir.path()), [MANIFEST_FILE, WEIGHTS_FILE]);
    let (_, back) = read_checkpoint(dir.path()).unwrap();
    assert_eq!(back, m);
}

#[test]
fn flipped_bytes_in_the_tensor_data_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(dir.path(), &small(1), None, &[]).unwrap();
    let path = dir.path().join(WEIGHTS_FILE);
    let mut bytes = std::fs::read(&path).unwrap();
    // The last bytes are tensor data (the header comes first): one float changes, the file
    // still parses.
    let last = bytes.len() - 3;
    bytes[last] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let err = mismatch(dir.path());
    assert!(
        err.starts_with(&format!(
            "checkpoint {}: weights do not match the manifest's blake3",
            dir.path().display()
        )),
        "{err}"
    );
    let mut algo = small(1);
    assert!(matches!(
        load_checkpoint(dir.path(), &mut algo, None),
        Err(CheckpointError::WeightsMismatch { .. })
    ));
}

#[test]
fn a_manifest_from_one_save_with_weights_from_another_is_refused() {
    let (one, two) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    save_checkpoint(one.path(), &small(1), None, &[]).unwrap();
    save_checkpoint(two.path(), &small(2), None, &[]).unwrap();
    std::fs::copy(two.path().join(WEIGHTS_FILE), one.path().join(WEIGHTS_FILE)).unwrap();
    assert!(mismatch(one.path()).contains("mixed from two saves"));
}

#[test]
fn a_save_stopped_between_weights_and_manifest_leaves_the_previous_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (first, second, third) = (small(1), small(2), small(3));
    save_checkpoint(dir.path(), &first, None, &["first".into()]).unwrap();
    save_checkpoint_stopping_at(
        dir.path(),
        &second,
        None,
        &["second".into()],
        Some(SaveStop::AfterWeightsRenamed),
    )
    .unwrap();
    // The new weights are in place under the old manifest: the old weights are read.
    let mut back = small(9);
    let m = load_checkpoint(dir.path(), &mut back, None).unwrap();
    assert_eq!(m.provenance, ["first"]);
    assert_eq!(policy_params(&back), policy_params(&first));
    // A second interrupted save keeps the same (still committed) first weights.
    save_checkpoint_stopping_at(
        dir.path(),
        &third,
        None,
        &["third".into()],
        Some(SaveStop::AfterWeightsRenamed),
    )
    .unwrap();
    let mut back = small(9);
    load_checkpoint(dir.path(), &mut back, None).unwrap();
    assert_eq!(policy_params(&back), policy_params(&first));
    // A complete save commits, and removes the kept weights.
    save_checkpoint(dir.path(), &third, None, &["third".into()]).unwrap();
    let mut back = small(9);
    let m = load_checkpoint(dir.path(), &mut back, None).unwrap();
    assert_eq!(m.provenance, ["third"]);
    assert_eq!(policy_params(&back), policy_params(&third));
    assert!(!dir.path().join(PREVIOUS_WEIGHTS_FILE).exists());
}

#[test]
fn checkpoints_from_before_the_hash_still_load() {
    let dir = tempfile::tempdir().unwrap();
    let a = small(1);
    save_checkpoint(dir.path(), &a, None, &[]).unwrap();
    let path = dir.path().join(MANIFEST_FILE);
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let obj = json.as_object_mut().unwrap();
    assert!(obj.remove("weights_blake3").is_some() && obj.remove("weights_bytes").is_some());
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    let mut back = small(9);
    let m = load_checkpoint(dir.path(), &mut back, None).unwrap();
    assert_eq!(m.weights_blake3, None);
    assert_eq!(policy_params(&back), policy_params(&a));
    // The next save over it writes the hash.
    let m = save_checkpoint(dir.path(), &a, None, &[]).unwrap();
    assert!(m.weights_blake3.is_some());
    read_checkpoint(dir.path()).unwrap();
}
