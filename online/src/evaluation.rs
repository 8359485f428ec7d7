//! Evaluating a policy on a scenario set, and the rule that keeps its figures honest: a
//! deterministic policy drives a seed the same way every time, so an evaluation of more
//! episodes than the set has seeds only repeats episodes and counts each repeat as a new one.
//! [`check_episodes`] refuses that; [`default_episodes`] is one episode per seed.

use hdsac_sim::rollout::{NoObserver, RunSummary, run};
use hdsac_sim::{Env, ScenarioSet};
use hdsac_train::Algorithm;

use crate::error::{Context, RunError};
use crate::policy_driver::PolicyDriver;

/// The largest set whose seed count is taken as an evaluation's episode count without asking
/// (`hdsac eval` with no `--episodes`): a wider range needs its episodes said.
pub const MAX_DEFAULT_EPISODES: u64 = 100_000;

/// The distinct scenarios an evaluation on `set` drives: its seeds (MetaDrive's `train` and
/// `test` are the bridge's own sets, 20 and 50 seeds, when `metadrive`).
#[must_use]
pub fn seed_count(set: ScenarioSet, metadrive: bool) -> u64 {
    match (metadrive, set) {
        (true, ScenarioSet::TRAIN) => crate::metadrive::TRAIN_SEEDS,
        (true, ScenarioSet::TEST) => crate::metadrive::TEST_SEEDS,
        _ => set.len(),
    }
}

/// Refuses `episodes` episodes on `seeds` distinct scenarios of `set` when the policy is
/// `deterministic` and there are more episodes than seeds; `what` names the option in the
/// message (`--episodes`, `--eval-episodes`, `[validation] episodes`).
///
/// # Errors
/// [`RunError::Refused`], saying how many seeds there are and what to do.
pub fn check_episodes(
    what: &str,
    set: ScenarioSet,
    seeds: u64,
    episodes: u64,
    deterministic: bool,
) -> Result<(), RunError> {
    if !deterministic || episodes <= seeds {
        return Ok(());
    }
    Err(RunError::refused(format!(
        "{what} {episodes} is more episodes than {set} has seeds ({seeds}): a deterministic policy \
         drives a seed the same way every time, so the figures would count each episode up to \
         {} times as if it were new; ask for at most {seeds} episodes, or widen the scenario set",
        episodes.div_ceil(seeds.max(1))
    )))
}

/// One episode per seed of `set`; refused when that is more than [`MAX_DEFAULT_EPISODES`].
///
/// # Errors
/// [`RunError::Refused`] for a huge set.
pub fn default_episodes(what: &str, set: ScenarioSet, seeds: u64) -> Result<u64, RunError> {
    if seeds > MAX_DEFAULT_EPISODES {
        return Err(RunError::refused(format!(
            "{set} holds {seeds} seeds, more than the {MAX_DEFAULT_EPISODES} an evaluation drives \
             by default (one episode each): say how many with {what}"
        )));
    }
    Ok(seeds)
}

/// `episodes` episodes of `algo`'s deterministic policy alone (no human) on `scenarios`.
///
/// # Errors
/// A policy that does not fit the simulator, env failures.
pub fn drive_alone(
    algo: &mut (dyn Algorithm + Send),
    env: &mut Env,
    scenarios: ScenarioSet,
    episodes: u64,
) -> Result<RunSummary, RunError> {
    let mut driver =
        PolicyDriver::new(algo, true).context(|| "the policy cannot drive the native simulator")?;
    let r = run(env, &mut driver, None, scenarios, episodes, &mut NoObserver)
        .context(|| format!("running episodes on {scenarios}"))?;
    Ok(r.summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn more_episodes_than_seeds_are_refused_only_for_a_deterministic_policy() {
        let test = ScenarioSet::TEST;
        assert!(check_episodes("--episodes", test, 10, 10, true).is_ok());
        assert!(check_episodes("--episodes", test, 10, 50, false).is_ok());
        let e = check_episodes("--episodes", test, 10, 50, true)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--episodes 50") && e.contains("than seeds 1000-1009 has seeds (10)"),
            "{e}"
        );
        assert!(e.contains("5 times"), "{e}");
    }

    #[test]
    fn the_default_is_one_episode_per_seed_of_a_sane_set() {
        assert_eq!(
            default_episodes("--episodes", ScenarioSet::TEST, 10).unwrap(),
            10
        );
        let wide = ScenarioSet {
            first: 0,
            last: 1 << 40,
        };
        let e = default_episodes("--episodes", wide, wide.len())
            .unwrap_err()
            .to_string();
        assert!(e.contains("--episodes"), "{e}");
        assert_eq!(seed_count(ScenarioSet::TEST, true), 50);
        assert_eq!(seed_count(ScenarioSet::TEST, false), 10);
        assert_eq!(seed_count(ScenarioSet { first: 3, last: 4 }, true), 2);
    }
}
