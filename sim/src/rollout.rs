//! Episodes: drivers, an optional simulated human who may take over, a per-step observer hook
//! and the run statistics.
//!
//! Each step the driver proposes the agent action `a_n`. With a [`SimulatedHuman`], the human
//! (the [`Expert`]'s Gaussian) judges `a_n` with a [`TakeoverModel`]: PVP's density rule and a
//! safety rule that rolls `a_n` forward with [`Env::predict_ego`]. While the human is engaged
//! the executed action `a_b` is the human's `a_h`, the expert's **mean** action (deterministic,
//! so a run is reproducible and the human never adds its own noise to the vehicle); otherwise
//! `a_b = a_n`. `a_h` is reported on every step a human watches, engaged or not.

use crate::env::{Env, Step};
use crate::error::SimError;
use crate::expert::{Expert, ExpertAction, ExpertConfig, STANDING_SPEED};
use crate::observation::Observation;
use crate::scenario::ScenarioSet;
use crate::takeover::{
    TakeoverConfig, TakeoverDecision, TakeoverInput, TakeoverModel, gaussian_density,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

/// Steps after which an episode is cut when the env has no horizon (so a run always ends).
pub const DEFAULT_STEP_CAP: u32 = 10_000;

/// Something that drives the ego.
pub trait Driver {
    /// A short name for tables.
    fn name(&self) -> &'static str;
    /// Called before each episode with its scenario seed.
    fn reset(&mut self, _seed: u64) {}
    /// The action for the current state of `env`.
    fn act(&mut self, env: &Env) -> [f32; 2];
}

/// The privileged expert, acting with its mean.
#[derive(Clone, Debug, Default)]
pub struct ExpertDriver {
    pub expert: Expert,
}

impl ExpertDriver {
    #[must_use]
    pub fn new(config: ExpertConfig) -> Self {
        Self {
            expert: Expert::new(config),
        }
    }
}

impl Driver for ExpertDriver {
    fn name(&self) -> &'static str {
        "expert"
    }
    fn reset(&mut self, _seed: u64) {
        self.expert.reset();
    }
    fn act(&mut self, env: &Env) -> [f32; 2] {
        self.expert.act(env)
    }
}

/// Uniform actions in [-1, 1]^2 from one seeded stream that runs on across episodes (so
/// repeated scenario seeds still see different actions, and a run is reproducible).
#[derive(Clone, Debug)]
pub struct RandomDriver {
    rng: ChaCha8Rng,
}

impl RandomDriver {
    #[must_use]
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Driver for RandomDriver {
    fn name(&self) -> &'static str {
        "random"
    }
    fn act(&mut self, _env: &Env) -> [f32; 2] {
        [
            self.rng.random_range(-1.0..=1.0),
            self.rng.random_range(-1.0..=1.0),
        ]
    }
}

/// Another driver's action plus Gaussian noise, clipped to [-1, 1]: the noise-injection way
/// (DART) of recording expert drives that also visit the states just off the expert's path,
/// so that imitation learns to recover from its own small errors.
pub struct NoisyDriver {
    inner: Box<dyn Driver>,
    /// `None`: no noise.
    noise: Option<Normal<f32>>,
    rng: ChaCha8Rng,
}

impl NoisyDriver {
    /// `std` is the noise's standard deviation per action component (a non-finite or negative
    /// value means no noise); `seed` seeds one stream that runs on across episodes.
    #[must_use]
    pub fn new(inner: Box<dyn Driver>, std: f32, seed: u64) -> Self {
        Self {
            inner,
            noise: Normal::new(0.0, std).ok().filter(|_| std > 0.0),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x006e_6f69_7379),
        }
    }
}

impl std::fmt::Debug for NoisyDriver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NoisyDriver")
            .field("inner", &self.inner.name())
            .field("std", &self.noise.map_or(0.0, |n| n.std_dev()))
            .finish_non_exhaustive()
    }
}

impl Driver for NoisyDriver {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed);
    }
    fn act(&mut self, env: &Env) -> [f32; 2] {
        let a = self.inner.act(env);
        match self.noise {
            Some(n) => [
                (a[0] + n.sample(&mut self.rng)).clamp(-1.0, 1.0),
                (a[1] + n.sample(&mut self.rng)).clamp(-1.0, 1.0),
            ],
            None => a,
        }
    }
}

/// Always `[0, 0]`: no steering, no throttle (the car never moves off).
#[derive(Clone, Copy, Debug, Default)]
pub struct ZeroDriver;

impl Driver for ZeroDriver {
    fn name(&self) -> &'static str {
        "zero"
    }
    fn act(&mut self, _env: &Env) -> [f32; 2] {
        [0.0, 0.0]
    }
}

/// What the human made of one agent action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HumanVerdict {
    /// The human's action (the expert's mean, clipped).
    pub a_h: [f32; 2],
    /// The expert's Gaussian the agent action was judged against.
    pub gaussian: ExpertAction,
    /// The safety rule's verdict on the agent action (`None`: not evaluated, because the rule
    /// is off or the density rule already triggered).
    pub agent_action_unsafe: Option<bool>,
    pub decision: TakeoverDecision,
}

/// The safety rule's verdict on `a_n`, given the expert's plan for this step (`expert` after
/// its `policy` call, whose mean throttle is `expert_throttle`): held for
/// `safety_horizon_steps` it leaves the road or touches something; held for
/// `obstacle_horizon_steps` it touches a static object (one roll-out over the longer horizon
/// decides both, since a roll-out stops at its first event); or, with `standstill_gap_rule`,
/// it closes in on something standing in the expert's path (`closes_in_on_standing`), which
/// needs no roll-out.
#[must_use]
pub fn agent_action_unsafe(
    env: &Env,
    a_n: [f32; 2],
    cfg: &TakeoverConfig,
    expert: &Expert,
    expert_throttle: f64,
) -> bool {
    if cfg.standstill_gap_rule && closes_in_on_standing(expert, a_n, expert_throttle) {
        return true;
    }
    let horizon = cfg.obstacle_horizon_steps.max(cfg.safety_horizon_steps);
    let p = env.predict_ego(a_n, horizon);
    let first_event = p.out_of_road_at.into_iter().chain(p.collision_at).min();
    first_event.is_some_and(|k| k <= cfg.safety_horizon_steps || p.hits_static_obstacle())
}

/// Inside the expert's standstill gap behind something standing in its path, `a_n` asks for
/// more throttle than the expert (any throttle where the expert brakes).
fn closes_in_on_standing(expert: &Expert, a_n: [f32; 2], expert_throttle: f64) -> bool {
    let static_gap = expert.config().static_gap;
    expert
        .debug()
        .blocker
        .is_some_and(|(gap, speed)| speed < STANDING_SPEED && gap < static_gap)
        && f64::from(a_n[1]) > expert_throttle.max(0.0)
}

/// The expert as a simulated human supervising an agent.
#[derive(Clone, Debug)]
pub struct SimulatedHuman {
    expert: Expert,
    model: TakeoverModel,
}

impl Default for SimulatedHuman {
    fn default() -> Self {
        Self::new(ExpertConfig::default(), TakeoverConfig::default())
    }
}

impl SimulatedHuman {
    #[must_use]
    pub fn new(expert: ExpertConfig, takeover: TakeoverConfig) -> Self {
        Self {
            expert: Expert::new(expert),
            model: TakeoverModel::new(takeover),
        }
    }

    #[must_use]
    pub fn takeover_config(&self) -> &TakeoverConfig {
        self.model.config()
    }

    pub fn reset(&mut self) {
        self.expert.reset();
        self.model.reset();
    }

    /// Judges the agent's action `a_n` in the current state and decides who drives this step.
    pub fn judge(&mut self, env: &Env, a_n: [f32; 2]) -> HumanVerdict {
        let gaussian = self.expert.policy(env);
        let mut input = TakeoverInput {
            agent_action: [f64::from(a_n[0]), f64::from(a_n[1])],
            expert_mean: gaussian.mean,
            expert_std: gaussian.std,
            agent_action_unsafe: false,
            settled: self.expert.debug().settled(),
            stalled: env.ego().state.speed() < STANDING_SPEED && gaussian.mean[1] > 0.0,
        };
        let cfg = self.model.config();
        // The prediction is the expensive part; the decision is an OR, so skip it when the
        // density rule alone already triggers.
        let density_triggers = cfg.density_rule
            && gaussian_density(input.agent_action, gaussian.mean, gaussian.std)
                < 1.0 - cfg.free_level;
        let agent_action_unsafe = (cfg.safety_rule && !density_triggers).then(|| {
            let unsafe_ = agent_action_unsafe(env, a_n, cfg, &self.expert, gaussian.mean[1]);
            input.agent_action_unsafe = unsafe_;
            unsafe_
        });
        let decision = self.model.decide(&input);
        HumanVerdict {
            a_h: gaussian.clipped(),
            gaussian,
            agent_action_unsafe,
            decision,
        }
    }
}

/// Everything about one executed step, for observers (the recorder plugs in here).
#[derive(Clone, Copy, Debug)]
pub struct StepRecord<'a> {
    /// Episode index within the run (0-based) and its scenario seed.
    pub episode: u64,
    pub seed: u64,
    /// The observation the actions were chosen from.
    pub obs: &'a Observation,
    /// What the env returned (next observation, reward, cost, flags, info).
    pub result: &'a Step,
    /// Agent (novice) action.
    pub a_n: [f32; 2],
    /// Human action, when a human watches.
    pub a_h: Option<[f32; 2]>,
    /// Executed (behaviour) action.
    pub a_b: [f32; 2],
    pub takeover: bool,
    pub takeover_start: bool,
}

/// Hooks called by the runner.
pub trait StepObserver {
    /// After a reset, with the first observation.
    fn on_reset(&mut self, _episode: u64, _seed: u64, _obs: &Observation) {}
    /// After every step.
    fn on_step(&mut self, _record: &StepRecord<'_>) {}
    /// After every episode.
    fn on_episode(&mut self, _stats: &EpisodeStats) {}
    /// After a reset and after every step, with the whole env (scene views read it).
    fn on_env(&mut self, _env: &Env) {}
}

/// An observer that does nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoObserver;

impl StepObserver for NoObserver {}

/// Statistics of one episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeStats {
    pub seed: u64,
    /// Arrived at the destination.
    pub success: bool,
    pub episodic_return: f64,
    pub episodic_cost: f64,
    /// Route completion at the last step.
    pub route_completion: f64,
    pub episode_length: u32,
    /// Steps driven by the human, and how many takeovers started.
    pub takeover_steps: u32,
    pub takeovers: u32,
    pub crash_vehicle_steps: u32,
    pub crash_object_steps: u32,
    pub out_of_road: bool,
    /// Ended by the horizon (or the step cap).
    pub truncated: bool,
}

/// The figures of a run (exactly these keys in `--json` output).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSummary {
    pub success_rate: f64,
    pub episodic_return: f64,
    pub episodic_cost: f64,
    pub route_completion: f64,
    pub episode_length: f64,
    /// Env steps per wall-clock second, drivers and takeover checks included.
    pub steps_per_second: f64,
    /// Takeover steps / all steps (0 without a human).
    pub takeover_rate: f64,
}

impl RunSummary {
    /// Means over `episodes`; `seconds` is the wall time they took.
    #[must_use]
    pub fn from_episodes(episodes: &[EpisodeStats], seconds: f64) -> Self {
        if episodes.is_empty() {
            return Self::default();
        }
        let n = episodes.len() as f64;
        let mean = |f: fn(&EpisodeStats) -> f64| episodes.iter().map(f).sum::<f64>() / n;
        let steps: u64 = episodes.iter().map(|e| u64::from(e.episode_length)).sum();
        let takeover: u64 = episodes.iter().map(|e| u64::from(e.takeover_steps)).sum();
        Self {
            success_rate: mean(|e| f64::from(u8::from(e.success))),
            episodic_return: mean(|e| e.episodic_return),
            episodic_cost: mean(|e| e.episodic_cost),
            route_completion: mean(|e| e.route_completion),
            episode_length: mean(|e| f64::from(e.episode_length)),
            steps_per_second: if seconds > 0.0 {
                steps as f64 / seconds
            } else {
                0.0
            },
            takeover_rate: if steps > 0 {
                takeover as f64 / steps as f64
            } else {
                0.0
            },
        }
    }
}

/// A finished run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunReport {
    pub episodes: Vec<EpisodeStats>,
    pub summary: RunSummary,
    pub steps: u64,
    pub seconds: f64,
}

/// The vehicle side's mixing: the human (if any) judges `a_n`; the executed action is
/// `a_b = I * a_h + (1 - I) * a_n` with `I` the takeover flag. Returns `(a_h, decision, a_b)`.
pub fn mix_human(
    human: Option<&mut SimulatedHuman>,
    env: &Env,
    a_n: [f32; 2],
) -> (Option<[f32; 2]>, TakeoverDecision, [f32; 2]) {
    let (a_h, decision) = match human {
        Some(h) => {
            let v = h.judge(env, a_n);
            (Some(v.a_h), v.decision)
        }
        None => (
            None,
            TakeoverDecision {
                takeover: false,
                takeover_start: false,
            },
        ),
    };
    (a_h, decision, behavior_action(a_n, a_h, decision.takeover))
}

/// The executed action `a_b = I * a_h + (1 - I) * a_n`: the human's action while it takes over
/// (`takeover` with an `a_h`), the agent's otherwise. Every human source (the simulated one,
/// real input devices) mixes with this rule.
#[must_use]
pub fn behavior_action(a_n: [f32; 2], a_h: Option<[f32; 2]>, takeover: bool) -> [f32; 2] {
    match a_h {
        Some(a) if takeover => a,
        _ => a_n,
    }
}

/// Runs one episode of scenario `seed`.
///
/// # Errors
/// When the env cannot reset to `seed` or a step fails.
pub fn run_episode(
    env: &mut Env,
    driver: &mut dyn Driver,
    mut human: Option<&mut SimulatedHuman>,
    episode: u64,
    seed: u64,
    observer: &mut dyn StepObserver,
) -> Result<EpisodeStats, SimError> {
    env.reset(seed)?;
    driver.reset(seed);
    if let Some(h) = human.as_deref_mut() {
        h.reset();
    }
    observer.on_reset(episode, seed, env.observation());
    observer.on_env(env);
    let cap = env.config().horizon.unwrap_or(DEFAULT_STEP_CAP);
    let mut stats = EpisodeStats {
        seed,
        ..EpisodeStats::default()
    };
    loop {
        let obs = *env.observation();
        let a_n = driver.act(env);
        let (a_h, decision, a_b) = mix_human(human.as_deref_mut(), env, a_n);
        let result = env.step(a_b)?;
        stats.episodic_return += result.reward;
        stats.episodic_cost += result.cost;
        stats.takeover_steps += u32::from(decision.takeover);
        stats.takeovers += u32::from(decision.takeover_start);
        stats.crash_vehicle_steps += u32::from(result.info.crash_vehicle);
        stats.crash_object_steps += u32::from(result.info.crash_object);
        stats.out_of_road |= result.info.out_of_road;
        stats.episode_length = result.info.episode_length;
        stats.route_completion = result.info.route_completion;
        observer.on_step(&StepRecord {
            episode,
            seed,
            obs: &obs,
            result: &result,
            a_n,
            a_h,
            a_b,
            takeover: decision.takeover,
            takeover_start: decision.takeover_start,
        });
        observer.on_env(env);
        if result.terminated || result.truncated || stats.episode_length >= cap {
            stats.success = result.info.arrive_dest;
            stats.truncated = !result.terminated;
            break;
        }
    }
    observer.on_episode(&stats);
    Ok(stats)
}

/// Runs `episodes` episodes cycling through `scenarios` in order.
///
/// # Errors
/// As [`run_episode`].
pub fn run(
    env: &mut Env,
    driver: &mut dyn Driver,
    mut human: Option<&mut SimulatedHuman>,
    scenarios: ScenarioSet,
    episodes: u64,
    observer: &mut dyn StepObserver,
) -> Result<RunReport, SimError> {
    let start = Instant::now();
    let mut out = Vec::with_capacity(usize::try_from(episodes).unwrap_or(0));
    for e in 0..episodes {
        let seed = scenarios.seed_for_episode(e);
        out.push(run_episode(
            env,
            driver,
            human.as_deref_mut(),
            e,
            seed,
            observer,
        )?);
    }
    let seconds = start.elapsed().as_secs_f64();
    let summary = RunSummary::from_episodes(&out, seconds);
    Ok(RunReport {
        steps: out.iter().map(|e| u64::from(e.episode_length)).sum(),
        episodes: out,
        summary,
        seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;

    /// Checks the takeover bookkeeping of every step.
    #[derive(Default)]
    struct Checker {
        steps: u32,
        takeover_steps: u32,
        starts: u32,
        rising_edges: u32,
        was_engaged: bool,
        with_human: u32,
    }

    impl StepObserver for Checker {
        fn on_reset(&mut self, _episode: u64, _seed: u64, _obs: &Observation) {
            self.was_engaged = false;
        }
        fn on_step(&mut self, r: &StepRecord<'_>) {
            self.steps += 1;
            self.takeover_steps += u32::from(r.takeover);
            self.starts += u32::from(r.takeover_start);
            if r.takeover && !self.was_engaged {
                self.rising_edges += 1;
                assert!(r.takeover_start, "a takeover began without takeover_start");
            }
            assert!(!r.takeover_start || r.takeover);
            self.was_engaged = r.takeover;
            if let Some(a_h) = r.a_h {
                self.with_human += 1;
                let expected = if r.takeover { a_h } else { r.a_n };
                assert_eq!(r.a_b, expected);
            } else {
                assert!(!r.takeover);
                assert_eq!(r.a_b, r.a_n);
            }
        }
    }

    fn env() -> Env {
        Env::generated(EnvConfig {
            horizon: Some(300),
            ..EnvConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn human_takes_over_a_random_driver_and_marks_each_start_once() {
        let mut env = env();
        let mut driver = RandomDriver::new(7);
        let mut human = SimulatedHuman::default();
        let mut check = Checker::default();
        let report = run(
            &mut env,
            &mut driver,
            Some(&mut human),
            ScenarioSet::TEST,
            2,
            &mut check,
        )
        .unwrap();
        assert!(check.starts > 0, "the human never took over");
        assert_eq!(check.starts, check.rising_edges);
        assert_eq!(check.with_human, check.steps);
        let episodes_starts: u32 = report.episodes.iter().map(|e| e.takeovers).sum();
        assert_eq!(episodes_starts, check.starts);
        let rate = f64::from(check.takeover_steps) / f64::from(check.steps);
        assert!((report.summary.takeover_rate - rate).abs() < 1e-12);
        // A random driver is judged unfit most of the time.
        assert!(rate > 0.5, "takeover rate {rate}");
        // With the human in charge that often, the car gets somewhere.
        assert!(
            report.summary.route_completion > 0.1,
            "{:?}",
            report.summary
        );
    }

    #[test]
    fn without_a_human_nothing_is_taken_over() {
        let mut env = env();
        let mut check = Checker::default();
        let report = run(
            &mut env,
            &mut ZeroDriver,
            None,
            ScenarioSet::TEST,
            1,
            &mut check,
        )
        .unwrap();
        assert_eq!(check.with_human, 0);
        assert_eq!(report.summary.takeover_rate, 0.0);
        assert_eq!(report.summary.success_rate, 0.0);
        // Zero actions never move the car, so the horizon ends the episode.
        assert_eq!(report.episodes[0].episode_length, 300);
        assert!(report.episodes[0].truncated);
    }

    #[test]
    fn expert_driver_reports_success() {
        let mut env = Env::generated(EnvConfig::default()).unwrap();
        let mut driver = ExpertDriver::default();
        let report = run(
            &mut env,
            &mut driver,
            None,
            ScenarioSet {
                first: 1000,
                last: 1000,
            },
            1,
            &mut NoObserver,
        )
        .unwrap();
        let e = report.episodes[0];
        assert!(e.success && !e.truncated, "{e:?}");
        assert_eq!(report.summary.success_rate, 1.0);
        assert!(report.summary.route_completion > 0.9);
        assert_eq!(report.steps, u64::from(e.episode_length));
    }

    #[test]
    fn summary_means_and_rates() {
        let a = EpisodeStats {
            success: true,
            episodic_return: 10.0,
            episodic_cost: 1.0,
            route_completion: 1.0,
            episode_length: 100,
            takeover_steps: 30,
            ..EpisodeStats::default()
        };
        let b = EpisodeStats {
            episodic_return: 0.0,
            episodic_cost: 3.0,
            route_completion: 0.5,
            episode_length: 300,
            takeover_steps: 10,
            ..EpisodeStats::default()
        };
        let s = RunSummary::from_episodes(&[a, b], 2.0);
        assert_eq!(s.success_rate, 0.5);
        assert_eq!(s.episodic_return, 5.0);
        assert_eq!(s.episodic_cost, 2.0);
        assert_eq!(s.route_completion, 0.75);
        assert_eq!(s.episode_length, 200.0);
        assert_eq!(s.steps_per_second, 200.0);
        assert_eq!(s.takeover_rate, 0.1);
        assert_eq!(RunSummary::from_episodes(&[], 1.0), RunSummary::default());
    }

    #[test]
    fn noisy_driver_perturbs_within_bounds_reproducibly_and_zero_noise_is_the_inner_driver() {
        let mut env = Env::generated(EnvConfig::default()).unwrap();
        env.reset(1000).unwrap();
        let constant = || -> Box<dyn Driver> { Box::new(ZeroDriver) };
        let mut quiet = NoisyDriver::new(constant(), 0.0, 1);
        assert_eq!(quiet.act(&env), [0.0, 0.0]);
        let mut nan = NoisyDriver::new(constant(), f32::NAN, 1);
        assert_eq!(nan.act(&env), [0.0, 0.0]);

        let draws = |seed| {
            let mut d = NoisyDriver::new(constant(), 0.5, seed);
            (0..200).map(|_| d.act(&env)).collect::<Vec<_>>()
        };
        let (a, b, c) = (draws(3), draws(3), draws(4));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().flatten().all(|v| (-1.0..=1.0).contains(v)));
        let mean = a.iter().map(|x| x[0]).sum::<f32>() / 200.0;
        let var = a.iter().map(|x| (x[0] - mean).powi(2)).sum::<f32>() / 200.0;
        assert!(mean.abs() < 0.15, "{mean}");
        // Clipping at +-1 trims the tails a little: the std is close to, not above, 0.5.
        assert!((0.35..0.55).contains(&var.sqrt()), "{}", var.sqrt());
    }
}
