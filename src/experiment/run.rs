//! Running an experiment's runs: each a sequence of `hdsac` commands (this same program) in its
//! own folder, as many at once as asked, each folder's state read from its files so that a
//! killed experiment resumes where it stopped: a run with `result.json` is kept, an online run
//! with a `config.toml` resumes (`online --resume`, from its recording if it stopped before a
//! checkpoint), an offline one from its checkpoint, anything else starts afresh.

use std::collections::VecDeque;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use super::plan::{Family, HUMAN_DEMO_DIR, PLAN_FILE, Plan, RunSpec};

/// A finished run's figures (`result.json` in its folder), what the report reads.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunResult {
    pub method: String,
    pub seed: u32,
    pub human_steps: Option<u64>,
    pub total_steps: Option<u64>,
    pub training_cost: Option<f64>,
    pub test_return: Option<f64>,
    pub test_cost: Option<f64>,
    pub test_success: Option<f64>,
    /// Wall time of this run's commands in the session that finished it.
    pub wall_seconds: f64,
}

/// A run's figures once it finished.
pub const RESULT_FILE: &str = "result.json";
/// Why a run failed (its last attempt), with the end of its log.
pub const FAILED_FILE: &str = "failed.txt";
/// The run's commands' output (stderr; stdout when it is not a figure).
pub const LOG_FILE: &str = "experiment.log";

/// How a run stands, read from its folder.
#[derive(Clone, Debug, PartialEq)]
pub enum RunState {
    Done(RunResult),
    Failed(String),
    NotRun,
}

/// The state of the run in `dir`.
#[must_use]
pub fn state(dir: &Path) -> RunState {
    if let Ok(bytes) = std::fs::read(dir.join(RESULT_FILE))
        && let Ok(r) = serde_json::from_slice::<RunResult>(&bytes)
    {
        return RunState::Done(r);
    }
    match std::fs::read_to_string(dir.join(FAILED_FILE)) {
        Ok(why) => RunState::Failed(why),
        Err(_) => RunState::NotRun,
    }
}

/// Opens the experiment folder for `plan`: a new folder gets its `experiment.toml`; one that
/// has one must hold this same experiment (a rerun resumes it).
///
/// # Errors
/// A folder of another experiment (the differing plan named), an unreadable plan, IO.
pub fn open(dir: &Path, plan: &Plan) -> Result<()> {
    let path = dir.join(PLAN_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let there: Plan = toml::from_str(&text)
                .with_context(|| format!("{} is not an experiment plan", path.display()))?;
            if &there != plan {
                bail!(
                    "{} holds another experiment ({}), not this one ({}): choose another -o, or \
                     rerun it with the options it was made with",
                    dir.display(),
                    describe(&there),
                    describe(plan)
                );
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if dir.exists() && std::fs::read_dir(dir)?.next().is_some() {
                bail!(
                    "{} exists and holds no experiment ({PLAN_FILE}): choose another -o",
                    dir.display()
                );
            }
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            hdsac_train::checkpoint::write_atomic(&path, toml::to_string(plan)?.as_bytes())?;
            Ok(())
        }
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}

fn describe(p: &Plan) -> String {
    format!(
        "{} of {}, {} seeds ({} human-in-the-loop), budget {}, vehicle {}",
        p.experiment,
        p.methods.join(","),
        p.seeds,
        p.seeds_human_in_the_loop,
        p.budget.name(),
        p.vehicle.name()
    )
}

/// What runs the runs.
#[derive(Clone, Debug)]
pub struct Runner {
    /// The `hdsac` program each command runs (this one).
    pub program: PathBuf,
    pub dir: PathBuf,
    pub plan: Plan,
}

/// A step's command, its name in the log, and where its stdout goes (`None`: the log).
struct Step {
    what: &'static str,
    command: Command,
    stdout_to: Option<PathBuf>,
}

impl Runner {
    fn hdsac(&self) -> Command {
        Command::new(&self.program)
    }

    /// The human's drives (for the offline methods' table) and the human's own row.
    fn human_demo_steps(&self) -> Vec<Step> {
        let d = self.dir.join(HUMAN_DEMO_DIR);
        let table = d.join("replay");
        // The expert's episodes on `train` are about 300 steps.
        let episodes = self.plan.budget.human_transitions().div_ceil(300);
        let mut drive = self.hdsac();
        drive
            .args([
                "sim",
                "--scenarios",
                "train",
                "--driver",
                "expert",
                "--json",
            ])
            .args(["--episodes", &episodes.to_string(), "--force", "--record"])
            .arg(d.join("drive.mcap"));
        let mut ingest = self.hdsac();
        ingest
            .arg("ingest")
            .arg(d.join("drive.mcap"))
            .arg("-o")
            .arg(&table)
            .arg("--json");
        let mut test = self.hdsac();
        test.args(["sim", "--scenarios", "test", "--driver", "expert", "--json"])
            .args(["--episodes", &self.plan.vehicle.test_seeds().to_string()]);
        vec![
            Step {
                what: "the human drives the train maps",
                command: drive,
                stdout_to: Some(d.join("drive.json")),
            },
            Step {
                what: "its drives into a table",
                command: ingest,
                stdout_to: Some(d.join("ingest.json")),
            },
            Step {
                what: "the human on test",
                command: test,
                stdout_to: Some(d.join("test.json")),
            },
        ]
    }

    /// The live session of a human-in-the-loop or RL run (resumed when it was started).
    fn online_steps(&self, run: &RunSpec) -> Result<Vec<Step>> {
        let steps = self.plan.budget.steps(run.method.family).to_string();
        let mut c = self.hdsac();
        c.arg("online").arg("-o").arg(&run.dir);
        c.args(["--steps", &steps, "--json"]);
        c.args([
            "--eval-episodes",
            &self.plan.vehicle.test_seeds().to_string(),
        ]);
        c.args(["--vehicle", self.plan.vehicle.name()]);
        if run.dir.join("config.toml").exists() {
            c.arg("--resume");
        } else {
            let session = run.dir.join("session.toml");
            std::fs::create_dir_all(&run.dir)?;
            let text = format!(
                "[algo]\nseed = {s}\n\n[learner]\nseed = {s}\n\n[validation]\nepisodes = {v}\n",
                s = run.seed,
                v = self.plan.budget.validation_episodes()
            );
            hdsac_train::checkpoint::write_atomic(&session, text.as_bytes())?;
            c.arg("--config").arg(session).arg("--force");
            c.args(["--algo", run.method.algo]);
            if run.method.family == Family::Rl {
                c.args(["--human", "none"]);
            }
        }
        Ok(vec![Step {
            what: "the live session",
            command: c,
            stdout_to: Some(run.dir.join("online.json")),
        }])
    }

    /// Training on the human's table, then the evaluation on `test`.
    fn offline_steps(&self, run: &RunSpec) -> Vec<Step> {
        let steps = self.plan.budget.steps(Family::Offline).to_string();
        let mut train = self.hdsac();
        train
            .args(["train", "--algo", run.method.algo, "--steps", &steps])
            .arg("--replay")
            .arg(self.dir.join(HUMAN_DEMO_DIR).join("replay"))
            .args(["--seed", &run.seed.to_string(), "--json", "-o"])
            .arg(&run.dir);
        if run.dir.join("checkpoint").join("manifest.json").exists() {
            train.arg("--resume");
        } else {
            train.arg("--force");
        }
        let mut eval = self.hdsac();
        eval.args(["eval", "--scenarios", "test", "--json", "--ckpt"])
            .arg(&run.dir);
        vec![
            Step {
                what: "offline training",
                command: train,
                stdout_to: Some(run.dir.join("train.json")),
            },
            Step {
                what: "the evaluation on test",
                command: eval,
                stdout_to: Some(run.dir.join("eval.json")),
            },
        ]
    }

    /// Runs `steps` in `dir`, appending their stderr to its log; the first failure stops.
    fn execute(&self, dir: &Path, steps: Vec<Step>) -> Result<()> {
        std::fs::create_dir_all(dir)?;
        let log_path = dir.join(LOG_FILE);
        for mut step in steps {
            let mut log = File::options()
                .create(true)
                .append(true)
                .open(&log_path)
                .with_context(|| format!("opening {}", log_path.display()))?;
            writeln!(log, "== {}: {:?}", step.what, step.command)?;
            step.command.stdin(Stdio::null()).stderr(log.try_clone()?);
            let out = match &step.stdout_to {
                Some(_) => step.command.stdout(Stdio::piped()).output(),
                None => step.command.stdout(log.try_clone()?).output(),
            }
            .with_context(|| format!("starting {}", step.what))?;
            if !out.status.success() {
                bail!(
                    "{} failed ({}); the end of {}:\n{}",
                    step.what,
                    out.status,
                    log_path.display(),
                    hdsac_online::workers::failure_lines(&log_path)
                );
            }
            if let Some(path) = &step.stdout_to {
                hdsac_train::checkpoint::write_atomic(path, &out.stdout)?;
            }
        }
        Ok(())
    }

    /// Makes the human's drives and table when the experiment needs them and they are not
    /// made yet.
    ///
    /// # Errors
    /// A failing command (also written to the folder's `failed.txt`).
    pub fn human_demo(&self) -> Result<RunResult> {
        let d = self.dir.join(HUMAN_DEMO_DIR);
        if let RunState::Done(r) = state(&d) {
            return Ok(r);
        }
        let started = Instant::now();
        // A killed ingest leaves a partial table: derived from the recording, so made again.
        let table = d.join("replay");
        let cleared = if table.exists() {
            std::fs::remove_dir_all(&table)
                .with_context(|| format!("removing the partial {}", table.display()))
        } else {
            Ok(())
        };
        let done = cleared
            .and_then(|()| self.execute(&d, self.human_demo_steps()))
            .and_then(|()| human_demo_result(&d, started));
        settle(&d, done)
    }

    /// Runs one run to its end (or resumes it); its result, also in its `result.json`.
    ///
    /// # Errors
    /// A failing command (also written to the run's `failed.txt`).
    pub fn run(&self, run: &RunSpec) -> Result<RunResult> {
        if let RunState::Done(r) = state(&run.dir) {
            return Ok(r);
        }
        let started = Instant::now();
        let done = match run.method.family {
            Family::Offline => self
                .execute(&run.dir, self.offline_steps(run))
                .and_then(|()| offline_result(&self.dir, run, started)),
            Family::Rl | Family::HumanInTheLoop => self
                .online_steps(run)
                .and_then(|s| self.execute(&run.dir, s))
                .and_then(|()| online_result(run, started)),
        };
        settle(&run.dir, done)
    }

    /// Every run of the plan, `jobs` at once, `on_change(label, state)` told as each starts and
    /// ends. Failures do not stop the others: they are in the returned states.
    ///
    /// # Errors
    /// The human's drives failing when offline methods need them (their runs are then
    /// failed too), or folders that cannot be written.
    pub fn run_all(
        &self,
        jobs: usize,
        on_change: &(dyn Fn(&RunSpec, &str) + Sync),
    ) -> Result<Vec<(RunSpec, RunState)>> {
        let runs = self.plan.runs(&self.dir)?;
        let demo = if self.plan.needs_human_data()? {
            Some(self.human_demo().map_err(|e| format!("{e:#}")))
        } else {
            None
        };
        let queue = Mutex::new(runs.iter().cloned().collect::<VecDeque<_>>());
        let finished = Mutex::new(Vec::new());
        std::thread::scope(|s| {
            for _ in 0..jobs.max(1) {
                s.spawn(|| {
                    loop {
                        let next = queue.lock().map(|mut q| q.pop_front());
                        let Ok(Some(run)) = next else { break };
                        let outcome = match (&demo, run.method.family) {
                            (Some(Err(why)), Family::Offline) => settle::<RunResult>(
                                &run.dir,
                                Err(anyhow::anyhow!("the human's drives failed: {why}")),
                            ),
                            _ => {
                                on_change(&run, "running");
                                self.run(&run)
                            }
                        };
                        let st = match outcome {
                            Ok(r) => RunState::Done(r),
                            Err(e) => RunState::Failed(format!("{e:#}")),
                        };
                        on_change(
                            &run,
                            if matches!(st, RunState::Done(_)) {
                                "done"
                            } else {
                                "failed"
                            },
                        );
                        if let Ok(mut f) = finished.lock() {
                            f.push((run, st));
                        }
                    }
                });
            }
        });
        let mut finished = finished
            .into_inner()
            .map_err(|_| anyhow::anyhow!("a run thread panicked"))?;
        finished.sort_by_key(|(r, _)| runs.iter().position(|x| x == r));
        Ok(finished)
    }
}

/// Records how a run ended: its `result.json`, or its `failed.txt` (and the error again).
fn settle<T: serde::Serialize>(dir: &Path, done: Result<T>) -> Result<T> {
    std::fs::create_dir_all(dir)?;
    match done {
        Ok(r) => {
            let text = serde_json::to_vec_pretty(&r)?;
            hdsac_train::checkpoint::write_atomic(&dir.join(RESULT_FILE), &text)?;
            // A failure of an earlier attempt is history now.
            let _ = std::fs::remove_file(dir.join(FAILED_FILE));
            Ok(r)
        }
        Err(e) => {
            let why = format!("{e:#}\n");
            hdsac_train::checkpoint::write_atomic(&dir.join(FAILED_FILE), why.as_bytes())?;
            Err(e)
        }
    }
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))
}

fn f(v: &serde_json::Value) -> Option<f64> {
    v.as_f64()
}

fn online_result(run: &RunSpec, started: Instant) -> Result<RunResult> {
    let s = read_json(&run.dir.join("summary.json"))?;
    let s = &s["summary"];
    Ok(RunResult {
        method: run.method.name.into(),
        seed: run.seed,
        // Nobody supervises an RL run: no human data (the paper's "-").
        human_steps: s["human_steps"]
            .as_u64()
            .filter(|_| run.method.family != Family::Rl),
        total_steps: s["total_steps"].as_u64(),
        training_cost: f(&s["training_cost"]),
        test_return: f(&s["episodic_return"]),
        test_cost: f(&s["episodic_cost"]),
        test_success: f(&s["success_rate"]),
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

fn offline_result(dir: &Path, run: &RunSpec, started: Instant) -> Result<RunResult> {
    let e = read_json(&run.dir.join("eval.json"))?;
    let demo = read_json(&dir.join(HUMAN_DEMO_DIR).join(RESULT_FILE))?;
    Ok(RunResult {
        method: run.method.name.into(),
        seed: run.seed,
        human_steps: demo["human_steps"].as_u64(),
        total_steps: None,
        training_cost: None,
        test_return: f(&e["episodic_return"]),
        test_cost: f(&e["episodic_cost"]),
        test_success: f(&e["success_rate"]),
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

fn human_demo_result(d: &Path, started: Instant) -> Result<RunResult> {
    let drive = read_json(&d.join("drive.json"))?;
    let ingest = read_json(&d.join("ingest.json"))?;
    let test = read_json(&d.join("test.json"))?;
    let transitions = ingest["transitions_added"].as_u64();
    // The drive's cost: the mean per episode times its episodes (rows / mean length).
    let episodes = match (transitions, f(&drive["episode_length"])) {
        (Some(t), Some(len)) if len > 0.0 => t as f64 / len,
        _ => 0.0,
    };
    Ok(RunResult {
        method: "human-demo".into(),
        seed: 0,
        human_steps: transitions,
        total_steps: None,
        training_cost: f(&drive["episodic_cost"]).map(|c| c * episodes),
        test_return: f(&test["episodic_return"]),
        test_cost: f(&test["episodic_cost"]),
        test_success: f(&test["success_rate"]),
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}
