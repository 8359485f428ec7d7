//! Choosing a session's policy on held-out maps (`[validation]`): every snapshot the learner
//! kept (`learner.snapshot_every`) and the final policy drive the validation scenarios alone
//! (native simulator, no human, the policy's mean action); the best is the one `test` then
//! judges. Written next to the results as `validation.csv` ([`write_csv`]; the program draws
//! `validation.png/.svg` from the same points).

use std::path::Path;

use hdsac_sim::rollout::RunSummary;
use hdsac_sim::{Env, EnvConfig};
use hdsac_train::Algorithm;

use crate::config::ValidationConfig;
use crate::error::{Context, RunError};
use crate::evaluation::{check_episodes, drive_alone};
use crate::learner::PolicySnapshot;
use crate::policy::apply_policy;
use crate::session::clone_algorithm;

/// One policy's validation.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ValidationPoint {
    /// Transitions received and updates taken (all sessions) when the policy was taken.
    pub transitions: u64,
    pub updates: u64,
    /// The session's final policy (not a snapshot).
    pub is_final: bool,
    pub summary: RunSummary,
}

/// Every policy's validation, oldest first, and which one is best.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Validation {
    pub points: Vec<ValidationPoint>,
    pub best: usize,
}

impl Validation {
    #[must_use]
    pub fn best_point(&self) -> Option<&ValidationPoint> {
        self.points.get(self.best)
    }
}

/// Index of the best point: highest success rate, then highest return; the later one on a tie
/// (it has trained on more).
fn best_index(points: &[ValidationPoint]) -> usize {
    let mut best = 0;
    for (i, p) in points.iter().enumerate() {
        let b = &points[best].summary;
        let s = &p.summary;
        if (s.success_rate, s.episodic_return) >= (b.success_rate, b.episodic_return) {
            best = i;
        }
    }
    best
}

/// Validates `snapshots` (each put into a copy of `last`) and then `last` itself, taken at
/// `last_at` (transitions, updates).
///
/// # Errors
/// A snapshot that does not fit the algorithm, env failures.
pub fn validate(
    last: &mut (dyn Algorithm + Send),
    last_at: (u64, u64),
    snapshots: &[PolicySnapshot],
    env: &EnvConfig,
    cfg: &ValidationConfig,
) -> Result<Validation, RunError> {
    check(cfg)?;
    let mut env = Env::generated(env.clone())?;
    validate_with(last, last_at, snapshots, |a| {
        drive_alone(a, &mut env, cfg.scenarios, cfg.episodes)
    })
}

/// [`validate`] with another judge of each policy (`judge(policy)`: its figures), e.g.
/// MetaDrive's.
///
/// # Errors
/// A snapshot that does not fit the algorithm, the judge's failures.
pub fn validate_with(
    last: &mut (dyn Algorithm + Send),
    last_at: (u64, u64),
    snapshots: &[PolicySnapshot],
    mut judge: impl FnMut(&mut (dyn Algorithm + Send)) -> Result<RunSummary, RunError>,
) -> Result<Validation, RunError> {
    let mut points = Vec::with_capacity(snapshots.len() + 1);
    let mut copy = clone_algorithm(last)?;
    for s in snapshots {
        apply_policy(copy.as_mut(), &s.policy)
            .context(|| format!("loading the policy snapshot of update {}", s.updates))?;
        points.push(ValidationPoint {
            transitions: s.transitions,
            updates: s.updates,
            is_final: false,
            summary: judge(copy.as_mut())?,
        });
    }
    // The last snapshot may be the final policy itself (updates a multiple of the interval).
    if points.last().is_none_or(|p| p.updates != last_at.1) {
        points.push(ValidationPoint {
            transitions: last_at.0,
            updates: last_at.1,
            is_final: true,
            summary: judge(last)?,
        });
    } else if let Some(p) = points.last_mut() {
        p.is_final = true;
    }
    let best = best_index(&points);
    Ok(Validation { points, best })
}

/// Refuses a `[validation]` of more episodes than its scenarios have seeds (the policy drives
/// them deterministically: more would only repeat them).
///
/// # Errors
/// [`RunError::Refused`].
pub fn check(cfg: &ValidationConfig) -> Result<(), RunError> {
    if cfg.episodes == 0 {
        return Ok(());
    }
    check_episodes(
        "[validation] episodes",
        cfg.scenarios,
        cfg.scenarios.len(),
        cfg.episodes,
        true,
    )
}

/// Refuses a MetaDrive validation of more episodes than its seeds.
///
/// # Errors
/// [`RunError::Refused`].
pub fn check_metadrive(cfg: &ValidationConfig) -> Result<(), RunError> {
    if cfg.metadrive_episodes == 0 {
        return Ok(());
    }
    check_episodes(
        "[validation] metadrive_episodes",
        cfg.metadrive_scenarios,
        cfg.metadrive_scenarios.len(),
        cfg.metadrive_episodes,
        true,
    )
}

/// A copy of `last` driving with the best point's policy (`None`: the final policy is best).
///
/// # Errors
/// As [`apply_policy`].
pub fn best_algorithm(
    last: &(dyn Algorithm + Send),
    validation: &Validation,
    snapshots: &[PolicySnapshot],
) -> Result<Option<Box<dyn Algorithm + Send>>, RunError> {
    let Some(best) = validation.best_point().filter(|p| !p.is_final) else {
        return Ok(None);
    };
    let Some(snapshot) = snapshots.iter().find(|s| s.updates == best.updates) else {
        return Ok(None);
    };
    let mut copy = clone_algorithm(last)?;
    apply_policy(copy.as_mut(), &snapshot.policy)
        .context(|| format!("loading the policy snapshot of update {}", snapshot.updates))?;
    Ok(Some(copy))
}

const HEADER: &str =
    "transitions,updates,final,best,success_rate,episodic_return,episodic_cost,route_completion";

/// Writes `validation.csv` in `out`: a row per point, oldest first.
///
/// # Errors
/// IO failures.
pub fn write_csv(out: &Path, v: &Validation) -> Result<(), RunError> {
    let mut text = String::from(HEADER);
    text.push('\n');
    for (i, p) in v.points.iter().enumerate() {
        let s = &p.summary;
        text.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            p.transitions,
            p.updates,
            p.is_final,
            i == v.best,
            s.success_rate,
            s.episodic_return,
            s.episodic_cost,
            s.route_completion
        ));
    }
    hdsac_train::checkpoint::write_atomic(&out.join("validation.csv"), text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(updates: u64, success_rate: f64, episodic_return: f64) -> ValidationPoint {
        ValidationPoint {
            transitions: updates,
            updates,
            is_final: false,
            summary: RunSummary {
                success_rate,
                episodic_return,
                ..RunSummary::default()
            },
        }
    }

    fn tiny(seed: u64) -> Box<dyn Algorithm + Send> {
        use hdsac_train::{AlgoKind, registry};
        let overrides = serde_json::json!({"hidden": [8, 8], "seed": seed});
        let config = registry::resolve_config(AlgoKind::Hdsac, Some(&overrides)).unwrap();
        let dims = hdsac_dataset::Dims {
            obs: hdsac_sim::observation::OBS_DIM,
            action: 2,
        };
        registry::build(AlgoKind::Hdsac, dims, &config).unwrap()
    }

    #[test]
    fn the_chosen_snapshot_is_the_policy_of_the_best_algorithm() {
        let early = tiny(1);
        let last = tiny(2);
        let bytes = |a: &dyn Algorithm| crate::policy::update_bytes(a).unwrap();
        assert_ne!(bytes(early.as_ref()), bytes(last.as_ref()));
        let snapshots = vec![PolicySnapshot {
            transitions: 10,
            updates: 5,
            policy: bytes(early.as_ref()),
        }];
        let mut final_point = point(9, 0.0, 0.0);
        final_point.is_final = true;
        let v = Validation {
            points: vec![point(5, 0.5, 0.0), final_point.clone()],
            best: 0,
        };
        let best = best_algorithm(last.as_ref(), &v, &snapshots)
            .unwrap()
            .unwrap();
        assert_eq!(bytes(best.as_ref()), snapshots[0].policy);
        // The final policy best: nothing to copy.
        let v = Validation {
            points: vec![point(5, 0.5, 0.0), final_point],
            best: 1,
        };
        assert!(
            best_algorithm(last.as_ref(), &v, &snapshots)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn validate_drives_every_snapshot_and_the_final_policy_once() {
        let mut last = tiny(2);
        let snapshots = [5, 10].map(|u| PolicySnapshot {
            transitions: 2 * u,
            updates: u,
            policy: crate::policy::update_bytes(tiny(u).as_ref()).unwrap(),
        });
        let env = EnvConfig {
            horizon: Some(20),
            ..EnvConfig::default()
        };
        let cfg = ValidationConfig {
            episodes: 2,
            ..ValidationConfig::default()
        };
        let v = validate(last.as_mut(), (30, 12), &snapshots, &env, &cfg).unwrap();
        let at: Vec<_> = v.points.iter().map(|p| (p.updates, p.is_final)).collect();
        assert_eq!(at, [(5, false), (10, false), (12, true)]);
        assert!(v.points.iter().all(|p| p.summary.episode_length > 0.0));
        // the final policy taken at a snapshot point is that point, marked final
        let v = validate(last.as_mut(), (20, 10), &snapshots, &env, &cfg).unwrap();
        let at: Vec<_> = v.points.iter().map(|p| (p.updates, p.is_final)).collect();
        assert_eq!(at, [(5, false), (10, true)]);
    }

    #[test]
    fn more_validation_episodes_than_seeds_are_refused() {
        let cfg = ValidationConfig::default();
        assert!(check(&cfg).is_ok(), "the default: 50 episodes on 50 seeds");
        let more = ValidationConfig {
            episodes: cfg.scenarios.len() + 1,
            ..cfg
        };
        let e = check(&more).unwrap_err().to_string();
        assert!(e.contains("[validation] episodes"), "{e}");
        // MetaDrive's own seeds: 10 by default, disjoint from its train and test sets.
        assert!(check_metadrive(&cfg).is_ok());
        let s = cfg.metadrive_scenarios;
        assert!(s.first > 2049 && s.len() == 10, "{s:?}");
        let more = ValidationConfig {
            metadrive_episodes: s.len() + 1,
            ..ValidationConfig::default()
        };
        let e = check_metadrive(&more).unwrap_err().to_string();
        assert!(e.contains("[validation] metadrive_episodes"), "{e}");
    }

    #[test]
    fn another_judge_sees_the_final_policy_and_each_snapshot_once() {
        let dims = hdsac_dataset::Dims { obs: 3, action: 2 };
        let cfg = serde_json::json!({"hidden": [4]});
        let resolved = hdsac_train::resolve_config(hdsac_train::AlgoKind::Bc, Some(&cfg)).unwrap();
        let mut last = hdsac_train::build(hdsac_train::AlgoKind::Bc, dims, &resolved).unwrap();
        let policy = crate::policy::update_bytes(last.as_ref()).unwrap();
        let snapshots: Vec<PolicySnapshot> = [4, 8]
            .map(|u| PolicySnapshot {
                transitions: u * 2,
                updates: u,
                policy: policy.clone(),
            })
            .to_vec();
        let mut seen = 0;
        let v = validate_with(last.as_mut(), (20, 9), &snapshots, |_| {
            seen += 1;
            // The later the better, so the final policy wins.
            Ok(RunSummary {
                success_rate: f64::from(seen) / 10.0,
                ..RunSummary::default()
            })
        })
        .unwrap();
        assert_eq!(seen, 3);
        assert_eq!(v.best, 2);
        assert!(v.best_point().unwrap().is_final);
    }

    #[test]
    fn best_is_highest_success_then_return_then_latest() {
        let p = [
            point(1, 0.5, 10.0),
            point(2, 0.7, 5.0),
            point(3, 0.7, 9.0),
            point(4, 0.6, 99.0),
            point(5, 0.7, 9.0),
        ];
        assert_eq!(best_index(&p), 4);
        assert_eq!(best_index(&p[..4]), 2);
        assert_eq!(best_index(&p[..2]), 1);
        assert_eq!(best_index(&p[..1]), 0);
    }
}
