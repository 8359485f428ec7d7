//! The simulated human's takeover decision, with the knobs a real driver has.
//!
//! Two rules can trigger a takeover:
//! - PVP's density rule: the expert's Gaussian density of the agent's action,
//!   `p = prod_i N(a_i; m_i, s_i)`, falls below `1 - free_level`;
//! - a safety rule: the agent's action, held for a short horizon, leads off the road or into
//!   an object, or, held for a longer one, into a static obstacle (a cone, a warning triangle,
//!   a broken-down car: what a driver sees standing in the lane from far away); the caller
//!   evaluates the predictions and passes the verdict in.
//!
//! - a stall rule (optional): the car has stood for `stall_steps` consecutive steps while the
//!   expert would drive off (a driver does not watch the car wait behind a barrier for good).
//!
//! A trigger only takes effect after `reaction_delay_steps` consecutive triggered steps (a driver
//! needs time to react), and once engaged the human holds control for at least
//! `min_hold_steps`; control returns when neither rule has triggered for the rest of the hold.

/// Knobs of the simulated human.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TakeoverConfig {
    /// Use PVP's density rule.
    pub density_rule: bool,
    /// PVP's `free_level`: take over when the density is below `1 - free_level`.
    pub free_level: f64,
    /// Use the safety (prediction) rule.
    pub safety_rule: bool,
    /// Prediction horizon of the safety rule, in env steps (0.1 s each).
    pub safety_horizon_steps: usize,
    /// Longer horizon of the safety rule for contacts with static obstacles only (0 or not
    /// above `safety_horizon_steps`: no separate horizon). Obstacles do not move, so this
    /// prediction does not grow uncertain as lane drift and traffic do.
    pub obstacle_horizon_steps: usize,
    /// Also unsafe (default on): inside the expert's standstill gap
    /// (`ExpertConfig::static_gap`) behind something standing in its path, the agent asks for
    /// more throttle than the expert (or any throttle where the expert brakes). Creeping up to
    /// an obstacle is safe by the roll-out until the last metre, and from there the expert (no
    /// reverse gear) cannot steer round it any more.
    pub standstill_gap_rule: bool,
    /// Consecutive triggered steps before the human actually takes over.
    pub reaction_delay_steps: u32,
    /// Minimum number of steps the human keeps control once engaged.
    pub min_hold_steps: u32,
    /// Once engaged, hand back only when the car is settled in a lane (the expert's own lane
    /// change finished, the car back near its lane's centre), for at most this many steps from
    /// the start of the takeover (0: off). A human who takes over to go round something drives
    /// the manoeuvre, not only the step that was unsafe; the limit keeps a car that cannot
    /// settle (a blocked lane change) from being driven by the human for good.
    pub settle_hold_steps: u32,
    /// Take over once the car has stood (speed under `expert::STANDING_SPEED`) for this many
    /// consecutive steps while the expert would drive off (its mean throttle above 0), however
    /// the agent acts (0: off). Standing is safe by every other rule, so without it a policy
    /// that stops behind an obstacle it should go round is never shown how to get going again.
    pub stall_steps: u32,
}

impl Default for TakeoverConfig {
    fn default() -> Self {
        Self {
            density_rule: true,
            free_level: 0.95,
            safety_rule: true,
            // 0.5 s and no minimum hold. With 1 s and a 5-step hold (the first defaults) this
            // human took over 34% of the steps of the expert itself driving with action noise
            // 0.05 on `train` (46% at 0.1, 64% at 0.2), a floor no stochastic policy gets
            // under; with these: 0.8%, 4.5%, 16%, still at cost 0 (`hdsac sim --driver expert
            // --scenarios train --episodes 20 --action-noise 0.1 --seed 1 --takeover
            // --human-config F`).
            safety_horizon_steps: 5,
            // 1.5 s: at 0.5 s a human engaged too late to go round a car broken down in the
            // lane (no reverse gear) and, under the contact rule before session 14 (which held
            // the ego against it; it now pushes the car, at a cost per step), stayed stuck
            // nose-on until the horizon; learned policies then stopped behind such cars.
            obstacle_horizon_steps: 15,
            // On, as a human would stop a car creeping at an obstacle it must go round; measured
            // effect within noise: 50k-step sessions (bc50) reached 0.62/0.62/0.47 success on
            // 100 held-out maps (seeds 0/1/2) against 0.51/0.61 without (seeds 0/1).
            standstill_gap_rule: true,
            reaction_delay_steps: 0,
            min_hold_steps: 1,
            settle_hold_steps: 0,
            stall_steps: 0,
        }
    }
}

/// What the human sees at one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TakeoverInput {
    /// The agent's (novice) action.
    pub agent_action: [f64; 2],
    /// The expert's Gaussian over its action.
    pub expert_mean: [f64; 2],
    pub expert_std: [f64; 2],
    /// The safety rule's verdict on the agent's action (`rollout::agent_action_unsafe`).
    pub agent_action_unsafe: bool,
    /// Whether the car is settled in the lane the expert drives in (no lane change under way).
    pub settled: bool,
    /// Whether the car stands while the expert would drive off (the stall rule counts these).
    pub stalled: bool,
}

/// The human's decision for one step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TakeoverDecision {
    /// The human controls the vehicle this step.
    pub takeover: bool,
    /// This is the first step of a takeover.
    pub takeover_start: bool,
}

/// Stateful takeover logic for one vehicle; call [`TakeoverModel::reset`] between episodes.
#[derive(Clone, Debug)]
pub struct TakeoverModel {
    config: TakeoverConfig,
    triggered_for: u32,
    engaged_for: Option<u32>,
    /// Consecutive steps with `TakeoverInput::stalled`.
    stalled_for: u32,
}

impl TakeoverModel {
    #[must_use]
    pub fn new(config: TakeoverConfig) -> Self {
        Self {
            config,
            triggered_for: 0,
            engaged_for: None,
            stalled_for: 0,
        }
    }

    #[must_use]
    pub fn config(&self) -> &TakeoverConfig {
        &self.config
    }

    pub fn reset(&mut self) {
        self.triggered_for = 0;
        self.engaged_for = None;
        self.stalled_for = 0;
    }

    /// Whether the density or the safety rule triggers on this input (the stall rule also
    /// needs the steps before it: [`TakeoverModel::decide`]).
    #[must_use]
    pub fn triggers(&self, input: &TakeoverInput) -> bool {
        let density = self.config.density_rule
            && gaussian_density(input.agent_action, input.expert_mean, input.expert_std)
                < 1.0 - self.config.free_level;
        let safety = self.config.safety_rule && input.agent_action_unsafe;
        density || safety
    }

    /// Advances one step and decides who drives.
    pub fn decide(&mut self, input: &TakeoverInput) -> TakeoverDecision {
        self.stalled_for = if input.stalled {
            self.stalled_for.saturating_add(1)
        } else {
            0
        };
        let stall = self.config.stall_steps > 0 && self.stalled_for >= self.config.stall_steps;
        let triggered = self.triggers(input) || stall;
        self.triggered_for = if triggered {
            self.triggered_for.saturating_add(1)
        } else {
            0
        };
        match self.engaged_for {
            Some(n) => {
                let n = n.saturating_add(1);
                let holding = n < self.config.settle_hold_steps && !input.settled;
                if n >= self.config.min_hold_steps.max(1) && !triggered && !holding {
                    self.engaged_for = None;
                    TakeoverDecision {
                        takeover: false,
                        takeover_start: false,
                    }
                } else {
                    self.engaged_for = Some(n);
                    TakeoverDecision {
                        takeover: true,
                        takeover_start: false,
                    }
                }
            }
            None => {
                if triggered && self.triggered_for > self.config.reaction_delay_steps {
                    self.engaged_for = Some(0);
                    TakeoverDecision {
                        takeover: true,
                        takeover_start: true,
                    }
                } else {
                    TakeoverDecision {
                        takeover: false,
                        takeover_start: false,
                    }
                }
            }
        }
    }
}

/// Density of `a` under independent Gaussians per dimension.
#[must_use]
pub fn gaussian_density(a: [f64; 2], mean: [f64; 2], std: [f64; 2]) -> f64 {
    let mut p = 1.0;
    for i in 0..2 {
        let s = std[i].max(1e-6);
        let z = (a[i] - mean[i]) / s;
        p *= (-0.5 * z * z).exp() / (s * (2.0 * std::f64::consts::PI).sqrt());
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(agent: [f64; 2], unsafe_: bool) -> TakeoverInput {
        TakeoverInput {
            agent_action: agent,
            expert_mean: [0.0, 0.5],
            expert_std: [0.2, 0.2],
            agent_action_unsafe: unsafe_,
            settled: true,
            stalled: false,
        }
    }

    #[test]
    fn density_matches_closed_form() {
        // N(0;0,0.2) = 1/(0.2*sqrt(2pi)) = 1.99471; N(0.7;0.5,0.2) = 1.99471*exp(-0.5) = 1.20985
        let p = gaussian_density([0.0, 0.7], [0.0, 0.5], [0.2, 0.2]);
        assert!((p - 1.994_711_4 * 1.209_853_6).abs() < 1e-5, "{p}");
    }

    #[test]
    fn density_rule_triggers_only_far_from_the_expert() {
        let m = TakeoverModel::new(TakeoverConfig {
            safety_rule: false,
            ..Default::default()
        });
        assert!(!m.triggers(&input([0.0, 0.5], false)));
        assert!(m.triggers(&input([0.9, -1.0], false)));
        // the safety verdict is ignored when that rule is off
        assert!(!m.triggers(&input([0.0, 0.5], true)));
    }

    #[test]
    fn reaction_delay_and_minimum_hold() {
        let cfg = TakeoverConfig {
            reaction_delay_steps: 2,
            min_hold_steps: 3,
            ..Default::default()
        };
        let mut m = TakeoverModel::new(cfg);
        let bad = input([0.9, -1.0], false);
        let good = input([0.0, 0.5], false);
        // two triggered steps pass before the human reacts on the third
        assert!(!m.decide(&bad).takeover);
        assert!(!m.decide(&bad).takeover);
        let d = m.decide(&bad);
        assert!(d.takeover && d.takeover_start);
        // held for at least 3 steps even though the agent is now fine
        let d = m.decide(&good);
        assert!(d.takeover && !d.takeover_start);
        assert!(m.decide(&good).takeover);
        assert!(!m.decide(&good).takeover);
        // released: a fresh trigger needs the delay again
        assert!(!m.decide(&bad).takeover);
    }

    #[test]
    fn stays_engaged_while_triggered() {
        let mut m = TakeoverModel::new(TakeoverConfig {
            min_hold_steps: 1,
            ..Default::default()
        });
        let bad = input([0.0, 0.5], true);
        assert!(m.decide(&bad).takeover_start);
        for _ in 0..10 {
            let d = m.decide(&bad);
            assert!(d.takeover && !d.takeover_start);
        }
    }

    #[test]
    fn holds_until_settled_for_at_most_the_settle_hold() {
        let unsettled = |agent| TakeoverInput {
            settled: false,
            ..input(agent, false)
        };
        for limit in [0_u32, 1, 3] {
            let mut m = TakeoverModel::new(TakeoverConfig {
                settle_hold_steps: limit,
                ..Default::default()
            });
            assert!(m.decide(&input([0.9, -1.0], false)).takeover_start);
            // The agent is fine again but the car is not settled: held while fewer than
            // `limit` steps have passed since the start, then handed back.
            let held = (0..5)
                .take_while(|_| m.decide(&unsettled([0.0, 0.5])).takeover)
                .count();
            assert_eq!(held, limit.saturating_sub(1) as usize, "limit {limit}");
        }
        // settled: handed back at once
        let mut m = TakeoverModel::new(TakeoverConfig {
            settle_hold_steps: 10,
            ..Default::default()
        });
        assert!(m.decide(&input([0.9, -1.0], false)).takeover_start);
        assert!(!m.decide(&input([0.0, 0.5], false)).takeover);
    }

    #[test]
    fn stall_rule_takes_over_after_its_steps_and_hands_back_once_moving() {
        let stalled = TakeoverInput {
            stalled: true,
            ..input([0.0, 0.5], false)
        };
        let moving = input([0.0, 0.5], false);
        // off by default: standing with an agreeable action never triggers
        let mut off = TakeoverModel::new(TakeoverConfig::default());
        assert!((0..50).all(|_| !off.decide(&stalled).takeover));
        let mut m = TakeoverModel::new(TakeoverConfig {
            stall_steps: 3,
            ..Default::default()
        });
        assert!(!m.decide(&stalled).takeover);
        assert!(!m.decide(&stalled).takeover);
        let d = m.decide(&stalled);
        assert!(d.takeover && d.takeover_start);
        assert!(m.decide(&stalled).takeover, "still standing: held");
        assert!(!m.decide(&moving).takeover, "moving again: handed back");
        // the count starts again after any step that is not stalled
        assert!(!m.decide(&stalled).takeover);
        assert!(!m.decide(&stalled).takeover);
        assert!(m.decide(&stalled).takeover_start);
        m.reset();
        assert!(!m.decide(&stalled).takeover, "reset clears the count");
    }
}
