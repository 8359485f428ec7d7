//! Experiments of many runs: the paper's Table I (`hdsac experiment table1`), each method and
//! seed in its own run folder, resumable, and a report made from the folders alone.

pub mod plan;
pub mod report;
pub mod run;
