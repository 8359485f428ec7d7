//! Offline training: gradient steps on minibatches from loaded replay buffers.

use hdsac_dataset::{Batch, BufferError, ReplayBuffers, Sampler};

use crate::algo::{Algorithm, UpdateMetrics};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrainError {
    #[error(transparent)]
    Buffer(#[from] BufferError),
    /// An on-policy learner (PPO) learns from rollouts of its own policy, not from a table.
    #[error(
        "{algorithm} is on-policy: it learns from rollouts of its own policy, live \
         (`hdsac online --algo {algorithm} --human none`), not from a replay table"
    )]
    OnPolicy { algorithm: &'static str },
    #[error(
        "buffers hold obs {buffer_obs} / action {buffer_action}, the model obs {model_obs} / action {model_action}"
    )]
    Dims {
        buffer_obs: usize,
        buffer_action: usize,
        model_obs: usize,
        model_action: usize,
    },
    /// Gradient step `step` (the algorithm's count before it) gave a NaN or infinite loss or
    /// figure: training stops there. The step has already changed the algorithm's weights, so
    /// its state is not to be saved; the last checkpoint written before is the last good one.
    #[error(
        "training stopped at step {step}: {} not finite (the learner diverged; lower the \
         learning rates or check the data)",
        show_terms(terms)
    )]
    NonFinite {
        step: u64,
        /// Each non-finite metric's name and value ([`UpdateMetrics::non_finite`]).
        terms: Vec<(&'static str, f32)>,
    },
}

fn show_terms(terms: &[(&'static str, f32)]) -> String {
    let list: Vec<String> = terms.iter().map(|(n, v)| format!("{n} = {v}")).collect();
    format!(
        "{} {}",
        list.join(", "),
        if terms.len() == 1 { "is" } else { "are" }
    )
}

/// Runs `steps` gradient steps of `algo` on batches from `buffers`, calling
/// `on_metrics(step, metrics)` after each (`step` counts the algorithm's steps, so it continues
/// across resumes).
///
/// The batch of algorithm step `t` is drawn from a stream that is a function of `(seed, t)`
/// only, so N steps, checkpoint, load, M steps equals N + M steps straight.
///
/// After each step its metrics are checked: a NaN or infinite one stops training with
/// [`TrainError::NonFinite`] (that step's metrics are not passed to `on_metrics`).
///
/// # Errors
/// [`TrainError::Dims`] when the buffers and the model disagree, [`TrainError::Buffer`] when
/// both buffers are empty, [`TrainError::NonFinite`] when a step's loss is not finite.
pub fn train_offline(
    algo: &mut dyn Algorithm,
    buffers: &ReplayBuffers,
    steps: u64,
    seed: u64,
    mut on_metrics: impl FnMut(u64, &UpdateMetrics),
) -> Result<(), TrainError> {
    if algo.on_policy().is_some() {
        return Err(TrainError::OnPolicy {
            algorithm: algo.name(),
        });
    }
    let (bd, md) = (buffers.dims(), algo.dims());
    if bd != md {
        return Err(TrainError::Dims {
            buffer_obs: bd.obs,
            buffer_action: bd.action,
            model_obs: md.obs,
            model_action: md.action,
        });
    }
    if steps > 0 && algo.steps() == 0 {
        algo.prepare(buffers);
    }
    let mut sampler = Sampler::new(algo.batch_split(), seed);
    let mut batch: Batch = sampler.new_batch(bd);
    for _ in 0..steps {
        let t = algo.steps();
        sampler.reseed_for_step(seed, t);
        sampler.sample_into(buffers, &mut batch)?;
        let m = algo.update(&batch);
        let terms = m.non_finite();
        if !terms.is_empty() {
            return Err(TrainError::NonFinite { step: t, terms });
        }
        on_metrics(t, &m);
    }
    Ok(())
}
