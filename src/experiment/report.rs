//! The experiment's report, from its folder alone (`hdsac experiment report DIR` makes it
//! again): Table I as Markdown and CSV with the paper's figure beside each of ours, every run's
//! figures as Parquet, and the live methods' training curves on one figure.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};

use super::plan::{
    Family, HUMAN_DEMO, HUMAN_DEMO_DIR, Method, PLAN_FILE, PaperFigure, PaperRow, Plan,
};
use super::run::{RunResult, RunState, state};
use crate::plot::{Panel, plot_panels};

/// One run as the report sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRow {
    pub method: String,
    pub seed: u32,
    pub state: RunState,
}

/// Mean and sample std (n - 1; none for one value) of the values present.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stat {
    pub mean: f64,
    pub std: Option<f64>,
    pub n: usize,
}

impl Stat {
    #[must_use]
    pub fn of(values: &[f64]) -> Option<Self> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = (n > 1).then(|| {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        });
        Some(Self { mean, std, n })
    }
}

/// One method's row: its runs' figures over seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodRow {
    pub name: String,
    pub paper: PaperRow,
    pub done: usize,
    pub failed: usize,
    pub runs: usize,
    pub human_data: Option<Stat>,
    pub total_data: Option<Stat>,
    pub training_cost: Option<Stat>,
    pub test_return: Option<Stat>,
    pub test_cost: Option<Stat>,
    pub test_success: Option<Stat>,
}

/// Every run of the experiment in `dir` and its state; the human's row first when the plan
/// has offline methods.
///
/// # Errors
/// No experiment in `dir`.
pub fn collect(dir: &Path) -> Result<(Plan, Vec<RunRow>)> {
    let path = dir.join(PLAN_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{} holds no experiment (no {PLAN_FILE})", dir.display()))?;
    let plan: Plan =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut rows = Vec::new();
    if plan.needs_human_data()? {
        rows.push(RunRow {
            method: "human-demo".into(),
            seed: 0,
            state: state(&dir.join(HUMAN_DEMO_DIR)),
        });
    }
    for run in plan.runs(dir)? {
        rows.push(RunRow {
            method: run.method.name.into(),
            seed: run.seed,
            state: state(&run.dir),
        });
    }
    Ok((plan, rows))
}

fn stat(results: &[&RunResult], f: impl Fn(&RunResult) -> Option<f64>) -> Option<Stat> {
    Stat::of(&results.iter().filter_map(|r| f(r)).collect::<Vec<_>>())
}

/// The table's rows: the human's, then each method's in Table I's order.
///
/// # Errors
/// A plan naming a method this hdsac does not know.
pub fn method_rows(plan: &Plan, runs: &[RunRow]) -> Result<Vec<MethodRow>> {
    let mut names: Vec<(String, PaperRow)> = Vec::new();
    if plan.needs_human_data()? {
        names.push(("human-demo".into(), HUMAN_DEMO));
    }
    names.extend(
        plan.methods()?
            .iter()
            .map(|m: &&Method| (m.name.to_owned(), m.paper)),
    );
    Ok(names
        .into_iter()
        .map(|(name, paper)| {
            let mine: Vec<&RunRow> = runs.iter().filter(|r| r.method == name).collect();
            let results: Vec<&RunResult> = mine
                .iter()
                .filter_map(|r| match &r.state {
                    RunState::Done(res) => Some(res),
                    _ => None,
                })
                .collect();
            MethodRow {
                paper,
                done: results.len(),
                failed: mine
                    .iter()
                    .filter(|r| matches!(r.state, RunState::Failed(_)))
                    .count(),
                runs: mine.len(),
                human_data: stat(&results, |r| r.human_steps.map(|v| v as f64)),
                total_data: stat(&results, |r| r.total_steps.map(|v| v as f64)),
                training_cost: stat(&results, |r| r.training_cost),
                test_return: stat(&results, |r| r.test_return),
                test_cost: stat(&results, |r| r.test_cost),
                test_success: stat(&results, |r| r.test_success),
                name,
            }
        })
        .collect())
}

/// `12.3K`, `1M`, `0.83`: the paper's way of writing its figures.
fn number(v: f64) -> String {
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.2}M", v / 1e6)
    } else if a >= 1e3 {
        format!("{:.1}K", v / 1e3)
    } else if v.fract() == 0.0 {
        format!("{v:.0}")
    } else if a >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn ours(s: Option<Stat>) -> String {
    match s {
        None => "-".into(),
        Some(Stat {
            mean, std: None, ..
        }) => number(mean),
        Some(Stat {
            mean,
            std: Some(sd),
            ..
        }) => format!("{} ± {}", number(mean), number(sd)),
    }
}

fn paper(p: Option<PaperFigure>) -> String {
    match p {
        None => "-".into(),
        Some(PaperFigure { mean, std: None }) => number(mean),
        Some(PaperFigure {
            mean,
            std: Some(sd),
        }) => format!("{} ± {}", number(mean), number(sd)),
    }
}

/// Table I as Markdown: each cell ours, then the paper's in brackets.
#[must_use]
pub fn markdown(plan: &Plan, rows: &[MethodRow]) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Table I on the {} simulator: {} of {} methods\n",
        plan.vehicle.name(),
        plan.experiment,
        plan.methods.len()
    );
    let _ = writeln!(
        t,
        "Budget `{}`{}; seeds: {} (RL, offline), {} (human-in-the-loop). Test: each seed of the \
         held-out `test` maps once (disjoint from `train`). Each cell: ours (mean ± std over \
         seeds), then [the paper's, on MetaDrive].\n",
        plan.budget.name(),
        if plan.budget == super::plan::Budget::Quick {
            " (a smoke run: far too short to learn; not a result)"
        } else {
            ""
        },
        plan.seeds,
        plan.seeds_human_in_the_loop
    );
    t.push_str("| method | runs | human data | total data | training safety cost | test return | test safety cost | test success |\n");
    t.push_str("|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        let runs = if r.failed > 0 {
            format!("{}/{} ({} failed)", r.done, r.runs, r.failed)
        } else {
            format!("{}/{}", r.done, r.runs)
        };
        let cell = |o: Option<Stat>, p: Option<PaperFigure>| format!("{} [{}]", ours(o), paper(p));
        let _ = writeln!(
            t,
            "| {} | {runs} | {} | {} | {} | {} | {} | {} |",
            r.name,
            cell(r.human_data, r.paper.human_data),
            cell(r.total_data, r.paper.total_data),
            cell(r.training_cost, r.paper.training_cost),
            cell(r.test_return, r.paper.test_return),
            cell(r.test_cost, r.paper.test_cost),
            cell(r.test_success, r.paper.test_success),
        );
    }
    t
}

/// The same table as CSV, our mean and std and the paper's in columns of their own.
#[must_use]
pub fn csv(rows: &[MethodRow]) -> String {
    let mut t = String::from("method,runs_done,runs_failed,runs");
    for k in [
        "human_data",
        "total_data",
        "training_cost",
        "test_return",
        "test_cost",
        "test_success",
    ] {
        let _ = write!(t, ",{k}_mean,{k}_std,{k}_paper_mean,{k}_paper_std");
    }
    t.push('\n');
    let num = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    for r in rows {
        let _ = write!(t, "{},{},{},{}", r.name, r.done, r.failed, r.runs);
        for (o, p) in [
            (r.human_data, r.paper.human_data),
            (r.total_data, r.paper.total_data),
            (r.training_cost, r.paper.training_cost),
            (r.test_return, r.paper.test_return),
            (r.test_cost, r.paper.test_cost),
            (r.test_success, r.paper.test_success),
        ] {
            let _ = write!(
                t,
                ",{},{},{},{}",
                num(o.map(|s| s.mean)),
                num(o.and_then(|s| s.std)),
                num(p.map(|p| p.mean)),
                num(p.and_then(|p| p.std))
            );
        }
        t.push('\n');
    }
    t
}

/// Every run's own figures (`runs.parquet`), failed and missing ones included.
///
/// # Errors
/// Arrow or Parquet failures, IO.
pub fn write_runs_parquet(path: &Path, runs: &[RunRow]) -> Result<()> {
    let res = |r: &RunRow| match &r.state {
        RunState::Done(x) => Some(x.clone()),
        _ => None,
    };
    let results: Vec<Option<RunResult>> = runs.iter().map(res).collect();
    let status: Vec<&str> = runs
        .iter()
        .map(|r| match r.state {
            RunState::Done(_) => "done",
            RunState::Failed(_) => "failed",
            RunState::NotRun => "not run",
        })
        .collect();
    let u = |f: fn(&RunResult) -> Option<u64>| -> ArrayRef {
        Arc::new(UInt64Array::from(
            results
                .iter()
                .map(|r| r.as_ref().and_then(f))
                .collect::<Vec<_>>(),
        ))
    };
    let x = |f: fn(&RunResult) -> Option<f64>| -> ArrayRef {
        Arc::new(Float64Array::from(
            results
                .iter()
                .map(|r| r.as_ref().and_then(f))
                .collect::<Vec<_>>(),
        ))
    };
    let batch = RecordBatch::try_from_iter(vec![
        (
            "method",
            Arc::new(StringArray::from_iter_values(
                runs.iter().map(|r| r.method.as_str()),
            )) as ArrayRef,
        ),
        (
            "seed",
            Arc::new(UInt32Array::from_iter_values(runs.iter().map(|r| r.seed))) as ArrayRef,
        ),
        ("status", Arc::new(StringArray::from(status)) as ArrayRef),
        ("human_steps", u(|r| r.human_steps)),
        ("total_steps", u(|r| r.total_steps)),
        ("training_cost", x(|r| r.training_cost)),
        ("test_return", x(|r| r.test_return)),
        ("test_cost", x(|r| r.test_cost)),
        ("test_success", x(|r| r.test_success)),
        ("wall_seconds", x(|r| Some(r.wall_seconds))),
    ])?;
    crate::metrics::write_parquet_atomic(path, &batch)
}

/// Each live run's training curve (`curve.csv`): (steps, success rate of the episodes that
/// ended in the window, safety cost per step).
fn run_curve(dir: &Path) -> Vec<(f64, Option<f64>, f64)> {
    let Ok(points) = crate::online_figures::read_curve(&dir.join("curve.csv")) else {
        return Vec::new();
    };
    points
        .iter()
        .map(|p| {
            let success =
                (p.episodes_ended > 0).then(|| p.successes as f64 / p.episodes_ended as f64);
            (p.steps as f64, success, p.cost / p.window.max(1) as f64)
        })
        .collect()
}

/// A curve's points `(x, y)` and a band's `(x, low, high)`.
type Points = Vec<(f64, f64)>;
type Band = Vec<(f64, f64, f64)>;

/// Mean over seeds at each step present, with the seeds' min and max (the band).
fn over_seeds(curves: &[Points]) -> (Points, Band) {
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for c in curves {
        for &(x, y) in c {
            at.entry(x as u64).or_default().push(y);
        }
    }
    let mut mean = Vec::new();
    let mut band = Vec::new();
    for (x, ys) in at {
        let m = ys.iter().sum::<f64>() / ys.len() as f64;
        let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        mean.push((x as f64, m));
        band.push((x as f64, lo, hi));
    }
    (mean, band)
}

/// `curves.png/.svg`: training success and safety cost of every live method over environment
/// steps, the mean over seeds with their range shaded. `false` when no run has a curve.
///
/// # Errors
/// Drawing or writing failures.
pub fn plot_curves(dir: &Path, plan: &Plan) -> Result<bool> {
    let mut success = Panel::new(
        "training success rate (episodes ended per window)",
        "environment step",
    );
    let mut cost = Panel::new("safety cost per step", "environment step");
    for run_method in plan.methods()? {
        if run_method.family == Family::Offline {
            continue;
        }
        let curves: Vec<Vec<(f64, Option<f64>, f64)>> = plan
            .runs(dir)?
            .iter()
            .filter(|r| r.method == run_method)
            .map(|r| run_curve(&r.dir))
            .collect();
        let s: Vec<Vec<(f64, f64)>> = curves
            .iter()
            .map(|c| {
                c.iter()
                    .filter_map(|&(x, s, _)| s.map(|s| (x, s)))
                    .collect()
            })
            .collect();
        let c: Vec<Vec<(f64, f64)>> = curves
            .iter()
            .map(|c| c.iter().map(|&(x, _, k)| (x, k)).collect())
            .collect();
        let (sm, sb) = over_seeds(&s);
        let (cm, cb) = over_seeds(&c);
        success = success.line_with_band(run_method.name, sm, sb);
        cost = cost.line_with_band(run_method.name, cm, cb);
    }
    let panels = [success, cost];
    if !panels.iter().any(Panel::has_data) {
        return Ok(false);
    }
    for ext in ["png", "svg"] {
        plot_panels(
            &dir.join(format!("curves.{ext}")),
            "Table I methods: training curves (mean over seeds, range shaded)",
            &panels,
            2,
        )?;
    }
    Ok(true)
}

/// Writes `report.md`, `report.csv`, `runs.parquet` and the curves in `dir`; returns the
/// Markdown.
///
/// # Errors
/// No experiment in `dir`, IO, Parquet or drawing failures.
pub fn write(dir: &Path) -> Result<String> {
    let (plan, runs) = collect(dir)?;
    let rows = method_rows(&plan, &runs)?;
    let mut md = markdown(&plan, &rows);
    let failed: Vec<&RunRow> = runs
        .iter()
        .filter(|r| matches!(r.state, RunState::Failed(_)))
        .collect();
    if !failed.is_empty() {
        md.push_str("\n## Failed runs\n\n");
        for r in failed {
            if let RunState::Failed(why) = &r.state {
                let first = why.lines().next().unwrap_or_default();
                let _ = writeln!(md, "- {} seed {}: {first}", r.method, r.seed);
            }
        }
    }
    if plot_curves(dir, &plan)? {
        md.push_str("\n![training curves](curves.png)\n");
    }
    let write = |name: &str, text: &str| {
        hdsac_train::checkpoint::write_atomic(&dir.join(name), text.as_bytes())
    };
    write("report.md", &md)?;
    write("report.csv", &csv(&rows))?;
    write_runs_parquet(&dir.join("runs.parquet"), &runs)?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_are_the_mean_and_the_sample_std() {
        let s = Stat::of(&[0.8, 0.9, 1.0]).unwrap();
        assert!((s.mean - 0.9).abs() < 1e-12);
        assert!((s.std.unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(Stat::of(&[2.0]).unwrap().std, None);
        assert_eq!(Stat::of(&[]), None);
        assert_eq!(number(14_800.0), "14.8K");
        assert_eq!(number(1e6), "1.00M");
        assert_eq!(number(0.831), "0.83");
        assert_eq!(number(353.39), "353.4");
        assert_eq!(number(600.0), "600");
    }

    #[test]
    fn seeds_are_averaged_at_each_step_with_their_range() {
        let (m, b) = over_seeds(&[vec![(100.0, 0.2), (200.0, 0.4)], vec![(100.0, 0.6)]]);
        assert_eq!(m, vec![(100.0, 0.4), (200.0, 0.4)]);
        assert_eq!(b, vec![(100.0, 0.2, 0.6), (200.0, 0.4, 0.4)]);
    }
}
