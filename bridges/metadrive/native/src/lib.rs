//! `hdsac_native`: the native simulator's privileged expert and simulated human, run on the real
//! MetaDrive's world from Python, and hdsac's policy for the bridge's onboard actor (the
//! MetaDrive bridge).
//!
//! One implementation: the expert and human classes hold an `hdsac_sim::Env` built from
//! MetaDrive's own scenario (`docs/SCENARIO_FILE.md`), and every step the bridge places
//! MetaDrive's world snapshot in it (`Env::place_world`) and asks the same `Expert` /
//! `SimulatedHuman` the native simulator uses. [`Policy`] is the algorithm the Rust actor runs,
//! rebuilt from an initial-policy file and updated by `hdsac_train::policy_file`'s rules.
//! Nothing of their rules is copied into Python.

use hdsac_sim::rollout::SimulatedHuman;
use hdsac_sim::scenario_file::{ScenarioFile, WorldSnapshot};
use hdsac_sim::takeover::TakeoverConfig;
use hdsac_sim::{Env, EnvConfig, Expert, ExpertConfig};
use hdsac_train::Algorithm;
use hdsac_train::policy_file::{self, POLICY_FORMAT};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The hdsac version this module was built from; the bridge refuses to start when its hdsac
/// binary reports another.
const HDSAC_VERSION: &str = hdsac_sim::VERSION;

/// The simulated human's knobs, as `hdsac sim --human-config` reads them (`[expert]`,
/// `[takeover]`); keys not given keep their defaults, unknown keys are refused.
#[derive(Debug, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct HumanKnobs {
    expert: ExpertConfig,
    takeover: TakeoverConfig,
}

fn value_error(what: &str, e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{what}: {e}"))
}

fn knobs(json: Option<&str>) -> PyResult<HumanKnobs> {
    json.map_or_else(
        || Ok(HumanKnobs::default()),
        |text| serde_json::from_str(text).map_err(|e| value_error("human knobs", e)),
    )
}

/// A native Env on MetaDrive's scenario, with the load report's counts as Python pairs.
fn scenario_env(scenario_json: &str) -> PyResult<(Env, Vec<(String, u64)>)> {
    let scenario =
        ScenarioFile::from_json(scenario_json).map_err(|e| value_error("scenario", e))?;
    let (env, report) = Env::from_scenario(EnvConfig::default(), &scenario)
        .map_err(|e| value_error("scenario", e))?;
    Ok((env, report.counts()))
}

fn place(env: &mut Env, world_json: &str) -> PyResult<()> {
    let world = WorldSnapshot::from_json(world_json).map_err(|e| value_error("world", e))?;
    env.place_world(&world).map_err(|e| value_error("world", e))
}

fn action(a: (f64, f64)) -> PyResult<[f32; 2]> {
    if !(a.0.is_finite() && a.1.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "agent action ({}, {}) is not finite",
            a.0, a.1
        )));
    }
    // Narrowing to the simulator's f32 actions is the bridge's own precision (float32 on the
    // wire).
    #[allow(clippy::cast_possible_truncation)]
    Ok([a.0 as f32, a.1 as f32])
}

/// The native expert driving MetaDrive: `place(world_json)` then `act()`.
#[pyclass(unsendable, module = "hdsac_native")]
#[derive(Debug)]
struct NativeExpert {
    env: Env,
    expert: Expert,
    unexpressed: Vec<(String, u64)>,
}

#[pymethods]
impl NativeExpert {
    /// `scenario_json`: MetaDrive's scenario of this episode (`hdsac-scenario` v1);
    /// `knobs_json`: `{"expert": {...}}` overrides (JSON), or None.
    #[new]
    #[pyo3(signature = (scenario_json, knobs_json = None))]
    fn new(scenario_json: &str, knobs_json: Option<&str>) -> PyResult<Self> {
        let knobs = knobs(knobs_json)?;
        let (env, unexpressed) = scenario_env(scenario_json)?;
        Ok(Self {
            env,
            expert: Expert::new(knobs.expert),
            unexpressed,
        })
    }

    /// What MetaDrive had that the scenario could not say exactly: `[(what, count)]`.
    #[getter]
    fn unexpressed(&self) -> Vec<(String, u64)> {
        self.unexpressed.clone()
    }

    /// Moves the native copy of the world to MetaDrive's state of this step.
    fn place(&mut self, world_json: &str) -> PyResult<()> {
        place(&mut self.env, world_json)
    }

    /// The expert's Gaussian in the placed world: `((mean_steer, mean_throttle), (std, std))`.
    fn act(&mut self) -> ((f64, f64), (f64, f64)) {
        let g = self.expert.policy(&self.env);
        ((g.mean[0], g.mean[1]), (g.std[0], g.std[1]))
    }

    /// The native observation of the placed world (259 values), for conformance checks.
    fn observation(&self) -> Vec<f32> {
        self.env.observation().to_vec()
    }
}

/// The native simulated human supervising an agent on MetaDrive: `place(world_json)` then
/// `judge(a_n)`; `reset()` between episodes (or build a new one per episode).
#[pyclass(unsendable, module = "hdsac_native")]
#[derive(Debug)]
struct NativeHuman {
    env: Env,
    human: SimulatedHuman,
    unexpressed: Vec<(String, u64)>,
}

#[pymethods]
impl NativeHuman {
    /// `scenario_json`: MetaDrive's scenario of this episode; `knobs_json`:
    /// `{"expert": {...}, "takeover": {...}}` overrides (JSON), or None.
    #[new]
    #[pyo3(signature = (scenario_json, knobs_json = None))]
    fn new(scenario_json: &str, knobs_json: Option<&str>) -> PyResult<Self> {
        let knobs = knobs(knobs_json)?;
        let (env, unexpressed) = scenario_env(scenario_json)?;
        Ok(Self {
            env,
            human: SimulatedHuman::new(knobs.expert, knobs.takeover),
            unexpressed,
        })
    }

    #[getter]
    fn unexpressed(&self) -> Vec<(String, u64)> {
        self.unexpressed.clone()
    }

    fn reset(&mut self) {
        self.human.reset();
    }

    fn place(&mut self, world_json: &str) -> PyResult<()> {
        place(&mut self.env, world_json)
    }

    /// Judges the agent's action in the placed world: a dict with `a_h` (the expert's mean,
    /// clipped), `mean`, `std`, `agent_action_unsafe` (None: not evaluated), `takeover`,
    /// `takeover_start`.
    fn judge<'py>(&mut self, py: Python<'py>, a_n: (f64, f64)) -> PyResult<Bound<'py, PyDict>> {
        let v = self.human.judge(&self.env, action(a_n)?);
        let d = PyDict::new(py);
        d.set_item("a_h", (f64::from(v.a_h[0]), f64::from(v.a_h[1])))?;
        d.set_item("mean", (v.gaussian.mean[0], v.gaussian.mean[1]))?;
        d.set_item("std", (v.gaussian.std[0], v.gaussian.std[1]))?;
        d.set_item("agent_action_unsafe", v.agent_action_unsafe)?;
        d.set_item("takeover", v.decision.takeover)?;
        d.set_item("takeover_start", v.decision.takeover_start)?;
        Ok(d)
    }

    fn observation(&self) -> Vec<f32> {
        self.env.observation().to_vec()
    }
}

/// The native takeover decision alone (`sim::takeover::TakeoverModel`) for a supervisor whose
/// Gaussian comes from elsewhere (MetaDrive's shipped PPO expert, `--human ppo-expert`): the
/// density rule, reaction delay and holds; no safety roll-out (there is no world to roll out).
#[pyclass(module = "hdsac_native")]
#[derive(Debug)]
struct TakeoverModel {
    model: hdsac_sim::takeover::TakeoverModel,
}

#[pymethods]
impl TakeoverModel {
    /// `knobs_json`: `{"takeover": {...}}` (JSON) or None; the safety rule is off here.
    #[new]
    #[pyo3(signature = (knobs_json = None))]
    fn new(knobs_json: Option<&str>) -> PyResult<Self> {
        let mut config = knobs(knobs_json)?.takeover;
        config.safety_rule = false;
        Ok(Self {
            model: hdsac_sim::takeover::TakeoverModel::new(config),
        })
    }

    fn reset(&mut self) {
        self.model.reset();
    }

    /// Advances one step: `(takeover, takeover_start)` for the agent's action under the
    /// supervisor's Gaussian `(mean, std)`.
    fn decide(
        &mut self,
        agent: (f64, f64),
        mean: (f64, f64),
        std: (f64, f64),
    ) -> PyResult<(bool, bool)> {
        let finite = [agent.0, agent.1, mean.0, mean.1, std.0, std.1]
            .iter()
            .all(|v| v.is_finite());
        if !finite {
            return Err(PyValueError::new_err(format!(
                "takeover input not finite: agent {agent:?}, mean {mean:?}, std {std:?}"
            )));
        }
        let d = self.model.decide(&hdsac_sim::takeover::TakeoverInput {
            agent_action: [agent.0, agent.1],
            expert_mean: [mean.0, mean.1],
            expert_std: [std.0, std.1],
            agent_action_unsafe: false,
            // Without a world nothing is known of lane changes or standing: the hold ends on
            // the first clear step (settled) and the stall rule never counts.
            settled: true,
            stalled: false,
        });
        Ok((d.takeover, d.takeover_start))
    }
}

/// hdsac's policy as the Rust actor evaluates it (`online/src/actor.rs`): the algorithm of an
/// initial-policy file (`hdsac policy init`, or a session's `workers/initial-policy.safetensors`)
/// with its network and head, and the learner's PolicyUpdates taken by the actor's rules.
/// Unsendable: an algorithm is Send but not Sync (its forward pass writes scratch buffers),
/// and the bridge acts and takes updates from its loop's thread only.
#[pyclass(unsendable, module = "hdsac_native")]
struct Policy {
    algo: Box<dyn Algorithm + Send>,
    /// Version of the weights in use: 0 for the file's, then the updates'.
    version: u64,
    /// The stochastic actions' draws: a stream of its own, seeded by the bridge (`--seed`),
    /// instead of the algorithm's, whose seed is the session's config in the file.
    rng: ChaCha8Rng,
    eps: Vec<f32>,
}

// By hand: an algorithm has no Debug (its networks are large); what identifies the policy.
impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims = self.algo.dims();
        f.debug_struct("Policy")
            .field("algorithm", &self.algo.name())
            .field("obs_dim", &dims.obs)
            .field("action_dim", &dims.action)
            .field("version", &self.version)
            .finish_non_exhaustive()
    }
}

impl Policy {
    /// `obs` checked as the Rust actor checks an Observation: its length and finite values.
    fn observation(&self, obs: &Bound<'_, PyAny>) -> PyResult<Vec<f32>> {
        // A sequence of numbers: a list, or a numpy array (float32 or not) through its
        // sequence protocol; the abi3 build has no buffer protocol before Python 3.11.
        let values: Vec<f32> = obs.extract()?;
        let want = self.algo.dims().obs;
        if values.len() != want {
            return Err(PyValueError::new_err(format!(
                "observation has {} values, the policy takes {want}",
                values.len()
            )));
        }
        if let Some(i) = values.iter().position(|x| !x.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "observation value {i} is {} (not finite)",
                values[i]
            )));
        }
        Ok(values)
    }
}

#[pymethods]
impl Policy {
    /// `policy_bytes`: an initial-policy file's bytes ([`POLICY_FORMAT`]); `seed`: the stream of
    /// the stochastic actions' standard-normal draws.
    #[new]
    #[pyo3(signature = (policy_bytes, seed = 0))]
    fn new(policy_bytes: &[u8], seed: u64) -> PyResult<Self> {
        let algo = policy_file::algorithm_from_policy(policy_bytes)
            .map_err(|e| value_error("policy file", e))?;
        let action = algo.dims().action;
        Ok(Self {
            algo,
            version: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            eps: vec![0.0; action],
        })
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.algo.dims().obs
    }

    #[getter]
    fn action_dim(&self) -> usize {
        self.algo.dims().action
    }

    /// Version of the weights in use: 0 for the file's, then the last update taken.
    #[getter]
    fn version(&self) -> u64 {
        self.version
    }

    /// The algorithm's name (`hdsac`, `pvp`, ...).
    #[getter]
    fn algorithm(&self) -> &'static str {
        self.algo.name()
    }

    /// How the network maps an observation to an action (the file's `policy` metadata, JSON).
    #[getter]
    fn spec(&self) -> PyResult<String> {
        serde_json::to_string(&self.algo.policy_spec()).map_err(|e| value_error("policy spec", e))
    }

    /// Starts the stochastic actions' draws again from `seed`.
    fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// The action for one observation (a list or numpy array of `obs_dim` finite numbers): the
    /// head's mean (`deterministic`) or a sample with a draw from this policy's own stream.
    #[pyo3(signature = (obs, deterministic = false))]
    fn act(&mut self, obs: &Bound<'_, PyAny>, deterministic: bool) -> PyResult<Vec<f32>> {
        let obs = self.observation(obs)?;
        let mut action = vec![0.0; self.algo.dims().action];
        if deterministic {
            self.algo.act_into(&obs, true, &mut action);
        } else {
            for e in &mut self.eps {
                *e = self.rng.sample(StandardNormal);
            }
            self.algo.act_with_noise(&obs, &self.eps, &mut action);
        }
        Ok(action)
    }

    /// The stochastic action for the standard-normal draw `eps` (`action_dim` values): what
    /// `act(obs, False)` does with the draw it takes (`hdsac policy act --eps`).
    fn act_with_noise(
        &mut self,
        obs: &Bound<'_, PyAny>,
        eps: &Bound<'_, PyAny>,
    ) -> PyResult<Vec<f32>> {
        let obs = self.observation(obs)?;
        let eps: Vec<f32> = eps.extract()?;
        let want = self.algo.dims().action;
        if eps.len() != want || !eps.iter().all(|x| x.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "eps must be {want} finite values, got {eps:?}"
            )));
        }
        let mut action = vec![0.0; want];
        self.algo.act_with_noise(&obs, &eps, &mut action);
        Ok(action)
    }

    /// Takes a PolicyUpdate's `safetensors` as weights `version`, as the Rust actor does: the
    /// version above the one in use by 1..=VERSION_WINDOW, every tensor one of the policy's, of
    /// its shape and finite; all or nothing. ValueError naming why when refused (the weights
    /// in use stay).
    fn update(&mut self, safetensors: &[u8], version: u64) -> PyResult<()> {
        self.version =
            policy_file::take_update(self.algo.as_mut(), self.version, version, safetensors)
                .map_err(|e| value_error("PolicyUpdate refused", e))?;
        Ok(())
    }

    /// The policy tensors in use, as the `safetensors` of a PolicyUpdate (what the learner
    /// would send for these weights).
    fn update_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = policy_file::update_bytes(self.algo.as_ref())
            .map_err(|e| value_error("policy tensors", e))?;
        Ok(PyBytes::new(py, &bytes))
    }
}

/// PVP's density rule's density: `prod_i N(a_i; m_i, s_i)` (std floored at 1e-6).
#[pyfunction]
fn gaussian_density(a: (f64, f64), mean: (f64, f64), std: (f64, f64)) -> f64 {
    hdsac_sim::takeover::gaussian_density([a.0, a.1], [mean.0, mean.1], [std.0, std.1])
}

#[pymodule]
fn hdsac_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("HDSAC_VERSION", HDSAC_VERSION)?;
    m.add(
        "SCENARIO_FORMAT_VERSION",
        hdsac_sim::scenario_file::FORMAT_VERSION,
    )?;
    m.add_class::<NativeExpert>()?;
    m.add_class::<NativeHuman>()?;
    m.add_class::<TakeoverModel>()?;
    m.add_class::<Policy>()?;
    m.add("POLICY_FORMAT", POLICY_FORMAT)?;
    m.add("VERSION_WINDOW", policy_file::VERSION_WINDOW)?;
    m.add_function(wrap_pyfunction!(gaussian_density, m)?)?;
    Ok(())
}
