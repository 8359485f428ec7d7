//! A learned policy as a simulator [`Driver`]: the bridge between `train`'s algorithms and
//! `sim`'s episode runner, used by `hdsac eval`, `sim render --ckpt` and the evaluations of a
//! session ([`crate::evaluation`], [`crate::validation`]).

use hdsac_sim::Env;
use hdsac_sim::observation::OBS_DIM;
use hdsac_sim::rollout::Driver;
use hdsac_train::Algorithm;

/// Why a policy cannot drive the native simulator.
#[derive(Debug, thiserror::Error)]
pub enum PolicyDriverError {
    #[error(
        "the policy was trained on observations of {policy} values and actions of {policy_action}, \
         but the native simulator gives {env} and takes 2"
    )]
    DimensionMismatch {
        policy: usize,
        policy_action: usize,
        env: usize,
    },
}

/// Drives with an algorithm's policy (deterministic: the tanh of the mean, or stochastic).
pub struct PolicyDriver<'a> {
    algo: &'a mut (dyn Algorithm + Send),
    deterministic: bool,
    action: [f32; 2],
}

impl<'a> PolicyDriver<'a> {
    /// Wraps `algo`; refuses a policy whose dimensions are not the simulator's.
    ///
    /// # Errors
    /// [`PolicyDriverError::DimensionMismatch`].
    pub fn new(
        algo: &'a mut (dyn Algorithm + Send),
        deterministic: bool,
    ) -> Result<Self, PolicyDriverError> {
        let dims = algo.dims();
        if dims.obs != OBS_DIM || dims.action != 2 {
            return Err(PolicyDriverError::DimensionMismatch {
                policy: dims.obs,
                policy_action: dims.action,
                env: OBS_DIM,
            });
        }
        Ok(Self {
            algo,
            deterministic,
            action: [0.0; 2],
        })
    }
}

impl std::fmt::Debug for PolicyDriver<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyDriver")
            .field("algorithm", &self.algo.name())
            .field("deterministic", &self.deterministic)
            .finish_non_exhaustive()
    }
}

impl Driver for PolicyDriver<'_> {
    fn name(&self) -> &'static str {
        "policy"
    }

    fn act(&mut self, env: &Env) -> [f32; 2] {
        self.algo
            .act_into(env.observation(), self.deterministic, &mut self.action);
        // A diverged network must never put NaN into the env (its step refuses it): stop instead.
        if self.action.iter().any(|a| !a.is_finite()) {
            return [0.0, -1.0];
        }
        self.action
    }
}
