//! Errors of the simulator's public API.

use crate::map::{LaneId, MapError, RoadId};
use crate::scenario_file::ScenarioFileError;

/// Everything that can go wrong when building or stepping an environment.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimError {
    /// An action component was NaN or infinite; MetaDrive would silently propagate it into the
    /// physics, here it is refused before any state changes.
    #[error("action component {index} is not finite: {value}")]
    NonFiniteAction { index: usize, value: f32 },
    #[error("the map has an empty route")]
    EmptyRoute,
    #[error("route road {road:?} is not in the road network or has no lanes")]
    BadRouteRoad { road: RoadId },
    #[error("spawn lane {lane:?} is not in the road network")]
    BadSpawnLane { lane: LaneId },
    #[error("map generation failed: {0}")]
    Map(#[from] MapError),
    #[error("map for seed {seed} could not be built: {reason}")]
    MapBuild { seed: u64, reason: String },
    #[error("invalid scenario set {spec:?}: {reason}")]
    InvalidScenarioSet { spec: String, reason: &'static str },
    /// A scenario file or world snapshot was refused (`Env::from_scenario`, `Env::place_world`).
    #[error(transparent)]
    ScenarioFile(#[from] ScenarioFileError),
    /// `Env::place_world` on an environment not built from a scenario file: a snapshot names
    /// MetaDrive's roads, which only a scenario's network knows.
    #[error("a world snapshot can only be placed in an environment built from a scenario file")]
    NotAScenario,
    /// The dynamics produced a non-finite state (a bug guard: never handed out as an observation).
    #[error("non-finite simulator state at episode step {step}")]
    NonFiniteState { step: u32 },
}
