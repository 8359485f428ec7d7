//! `hdsac sim render`'s picture: a scenario's map, objects, traffic and ego drawn to PNG or SVG,
//! optionally after a driver (the expert, a policy) drove it some steps, with the ego's path.

use std::path::Path;

use anyhow::Context;
use hdsac_sim::rollout::Driver;

use crate::episodes::EnvArgs;
use crate::render::{ActorRole, RenderActor, RenderScene, render_scene};

/// What to draw and where.
#[derive(Clone, Copy, Debug)]
pub struct Picture<'a> {
    /// `.png` or `.svg`.
    pub output: &'a Path,
    pub seed: u64,
    /// Draw this scenario file's scenario instead of `seed`'s.
    pub scenario_file: Option<&'a Path>,
    /// Steps to drive before drawing (0: the scene at reset).
    pub steps: u32,
    /// Draw the lidar rays.
    pub lidar: bool,
    /// Pixels along the longer side.
    pub size: u32,
}

/// How the last step ended an episode, in `outcome`'s words.
fn step_outcome(info: &hdsac_sim::StepInfo) -> &'static str {
    // A crash does not end a SafeMetaDriveEnv episode; these three do.
    if info.arrive_dest {
        "success"
    } else if info.out_of_road {
        "out_of_road"
    } else if info.max_step {
        "horizon"
    } else {
        "ended"
    }
}

impl Picture<'_> {
    /// Fails early, with a clear message, when the format is unknown or the file cannot be
    /// written.
    ///
    /// # Errors
    /// As said.
    pub fn check_output(&self) -> anyhow::Result<()> {
        let ext = self
            .output
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if !matches!(ext.as_deref(), Some("png" | "svg")) {
            anyhow::bail!(
                "cannot render to {}: the file name must end in .png or .svg",
                self.output.display()
            );
        }
        std::fs::File::create(self.output)
            .with_context(|| format!("cannot write {}", self.output.display()))?;
        Ok(())
    }

    /// Drives `driver` for `steps` steps on the scenario (stopping where its episode ends) and
    /// draws the scene with the ego's path.
    ///
    /// # Errors
    /// Env or drawing failures.
    pub fn draw(&self, driver: &mut dyn Driver) -> anyhow::Result<()> {
        let (mut env, seed) = match self.scenario_file {
            Some(path) => {
                let (env, set) = EnvArgs::default().build_on_scenario_file(path)?;
                (env, set.first)
            }
            None => (EnvArgs::default().build()?, self.seed),
        };
        env.reset(seed)
            .with_context(|| format!("building scenario {seed}"))?;
        driver.reset(seed);
        let mut trail = vec![env.ego().state.position];
        let mut outcome = "";
        for _ in 0..self.steps {
            let a = driver.act(&env);
            let step = env.step(a)?;
            trail.push(env.ego().state.position);
            if step.terminated || step.truncated {
                outcome = step_outcome(env.info());
                break;
            }
        }
        let scene = env.scene();
        let actors = scene
            .vehicles
            .iter()
            .map(|&(footprint, ego)| RenderActor {
                footprint,
                role: if ego {
                    ActorRole::Ego
                } else {
                    ActorRole::Traffic
                },
            })
            .collect();
        let picture = RenderScene {
            map: env.map(),
            objects: env.objects(),
            actors,
            lidar_rays: if self.lidar { scene.rays } else { Vec::new() },
            trail: if self.steps > 0 { trail } else { Vec::new() },
        };
        render_scene(&picture, self.output, self.size)
            .with_context(|| format!("rendering to {}", self.output.display()))?;
        eprintln!(
            "wrote {} (seed {}, after {} steps{})",
            self.output.display(),
            seed,
            env.info().episode_length,
            if outcome.is_empty() {
                String::new()
            } else {
                format!(", episode ended: {outcome}")
            }
        );
        Ok(())
    }
}
