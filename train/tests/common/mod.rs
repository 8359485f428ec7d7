//! Replay rows shared by this crate's integration tests.

use hdsac_dataset::TransitionRef;

/// A toy row: on a `human` row the human has taken over and drives `ah`, else the novice
/// drives `an`. Not a takeover's first step, reward and cost 0, not an episode's end: a test
/// sets the fields it varies with `..toy_row(..)`.
pub fn toy_row<'a>(
    obs: &'a [f32],
    next: &'a [f32],
    an: &'a [f32],
    ah: &'a [f32],
    human: bool,
) -> TransitionRef<'a> {
    TransitionRef {
        obs,
        next_obs: next,
        action_novice: an,
        action_human: ah,
        has_human: human,
        action_behavior: if human { ah } else { an },
        takeover: human,
        takeover_start: false,
        reward: 0.0,
        cost: 0.0,
        terminated: false,
        truncated: false,
    }
}
