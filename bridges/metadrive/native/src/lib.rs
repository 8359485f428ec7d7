//! `hdsac_native`: the native simulator's privileged expert and simulated human, run on the real
//! MetaDrive's world from Python (the MetaDrive bridge).
//!
//! One implementation: the classes here hold an `hdsac_sim::Env` built from MetaDrive's own
//! scenario (`docs/SCENARIO_FILE.md`), and every step the bridge places MetaDrive's world
//! snapshot in it (`Env::place_world`) and asks the same `Expert` / `SimulatedHuman` the native
//! simulator uses. Nothing of their rules is copied into Python.

use hdsac_sim::rollout::SimulatedHuman;
use hdsac_sim::scenario_file::{ScenarioFile, WorldSnapshot};
use hdsac_sim::takeover::TakeoverConfig;
use hdsac_sim::{Env, EnvConfig, Expert, ExpertConfig};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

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
    m.add_function(wrap_pyfunction!(gaussian_density, m)?)?;
    Ok(())
}
