//! `hdsac sim --record run.mcap`: a [`StepObserver`] that writes a drive as exactly the messages
//! a live vehicle publishes (Observation, StepReport, EpisodeEvent, Heartbeat), plus a
//! `foxglove.SceneUpdate` top-down view, so recordings of the simulator and of real vehicles
//! go through the same ingest.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context;
use hdsac_ingest::{RecordError, Recorder, RecorderOptions};
use hdsac_online::convert::{self, Headers};
use hdsac_online::scene;
use hdsac_schemas::{Topic, VehicleId, v1};
use hdsac_sim::rollout::{EpisodeStats, StepObserver, StepRecord};
use hdsac_sim::vehicle::ENV_DT;
use hdsac_sim::{Env, Observation};

/// The vehicle id the simulator records under.
pub const SIM_VEHICLE_ID: &str = "sim-0";
/// A heartbeat every this many steps (and at every episode start).
const HEARTBEAT_EVERY: u64 = 100;

/// Records a run; errors are kept and returned by [`SimRecorder::finish`] since observer hooks
/// cannot fail.
pub struct SimRecorder {
    rec: Option<Recorder<BufWriter<File>>>,
    error: Option<RecordError>,
    vehicle: VehicleId,
    base_ns: u64,
    /// Distinguishes this run's episodes from other runs' in one table.
    run_id: u64,
    steps_total: u64,
    headers: Headers,
    seed: u64,
    /// The env was just reset: the next scene carries the map.
    send_map: bool,
    last_outcome: Option<v1::Outcome>,
}

impl std::fmt::Debug for SimRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimRecorder")
            .field("vehicle", &self.vehicle)
            .field("steps_total", &self.steps_total)
            .finish_non_exhaustive()
    }
}

impl SimRecorder {
    /// # Errors
    /// When the file cannot be created.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        let rec = Recorder::create(path, RecorderOptions::default())
            .with_context(|| format!("cannot record to {}", path.display()))?;
        let vehicle = VehicleId::new(SIM_VEHICLE_ID)?;
        let base_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX / 2));
        Ok(Self {
            rec: Some(rec),
            error: None,
            vehicle: vehicle.clone(),
            base_ns,
            run_id: (base_ns / 1_000_000) * 1_000,
            steps_total: 0,
            headers: Headers::new(vehicle),
            seed: 0,
            send_map: false,
            last_outcome: None,
        })
    }

    /// Writes the summary and footer.
    ///
    /// # Errors
    /// The first write failure of the run, or the final one.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        if let Some(e) = self.error.take() {
            return Err(e).context("recording failed");
        }
        let Some(rec) = self.rec.take() else {
            return Ok(0);
        };
        let n = rec.messages();
        rec.finish().context("finishing the recording")?;
        Ok(n)
    }

    fn stamp(&self) -> u64 {
        self.base_ns + (self.steps_total as f64 * ENV_DT * 1e9) as u64
    }

    fn header(&mut self, topic: Topic, step: u32) -> Option<v1::Header> {
        let stamp = i64::try_from(self.stamp()).unwrap_or(i64::MAX);
        self.headers.next(topic, stamp, step)
    }

    fn write<M: hdsac_schemas::NamedMessage>(&mut self, topic: Topic, msg: &M) {
        if self.error.is_some() {
            return;
        }
        let t = self.stamp();
        if let Some(rec) = self.rec.as_mut()
            && let Err(e) = rec.write_vehicle(&self.vehicle, topic, t, msg)
        {
            self.error = Some(e);
        }
    }

    fn observation(&mut self, step: u32, obs: &Observation) {
        let msg = convert::observation(self.header(Topic::Obs, step), obs);
        self.write(Topic::Obs, &msg);
    }

    fn heartbeat(&mut self, step: u32) {
        let counters = convert::VehicleCounters {
            steps: self.steps_total,
            ..convert::VehicleCounters::default()
        };
        let msg = convert::vehicle_heartbeat(
            self.header(Topic::Heartbeat, step),
            counters,
            convert::sim_descriptor(),
        );
        self.write(Topic::Heartbeat, &msg);
    }
}

impl StepObserver for SimRecorder {
    fn on_reset(&mut self, episode: u64, seed: u64, obs: &Observation) {
        self.headers.episode_id = self.run_id + episode;
        self.seed = seed;
        self.send_map = true;
        self.heartbeat(0);
        let start = convert::episode_start(self.header(Topic::Episode, 0), seed);
        self.write(Topic::Episode, &start);
        self.observation(0, obs);
    }

    fn on_step(&mut self, r: &StepRecord<'_>) {
        let step = r.result.info.episode_length.saturating_sub(1);
        self.steps_total += 1;
        let report = convert::step_report(self.header(Topic::Step, step), r, 0);
        self.write(Topic::Step, &report);
        self.last_outcome = report.outcome;
        if !(r.result.terminated || r.result.truncated) {
            self.observation(step + 1, &r.result.obs);
        }
        if self.steps_total.is_multiple_of(HEARTBEAT_EVERY) {
            self.heartbeat(step + 1);
        }
    }

    fn on_episode(&mut self, stats: &EpisodeStats) {
        let header = self.header(Topic::Episode, stats.episode_length);
        let end = convert::episode_end(header, stats, self.last_outcome.take());
        self.write(Topic::Episode, &end);
    }

    fn on_env(&mut self, env: &Env) {
        let with_map = std::mem::take(&mut self.send_map);
        let msg = scene::scene_update(env, self.stamp(), with_map);
        self.write(Topic::Scene, &msg);
    }
}

/// Two observers called in turn (the progress bar and the recorder).
pub struct Pair<'a>(pub &'a mut dyn StepObserver, pub &'a mut dyn StepObserver);

impl std::fmt::Debug for Pair<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Pair")
    }
}

impl StepObserver for Pair<'_> {
    fn on_reset(&mut self, episode: u64, seed: u64, obs: &Observation) {
        self.0.on_reset(episode, seed, obs);
        self.1.on_reset(episode, seed, obs);
    }
    fn on_step(&mut self, record: &StepRecord<'_>) {
        self.0.on_step(record);
        self.1.on_step(record);
    }
    fn on_episode(&mut self, stats: &EpisodeStats) {
        self.0.on_episode(stats);
        self.1.on_episode(stats);
    }
    fn on_env(&mut self, env: &Env) {
        self.0.on_env(env);
        self.1.on_env(env);
    }
}
