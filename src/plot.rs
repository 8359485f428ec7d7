//! Learning-curve plots (PNG or SVG by extension): a grid of panels, each with one or more
//! named series over training steps. Text uses an embedded font so plots render the same on
//! machines without system fonts.

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

// DejaVu Sans, cut to the characters plots use and fixed for plotters' glyph placement
// (assets/fonts/README.md; made by scripts/make-plot-font.py).
static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans-plot.ttf");
const FAMILY: &str = "sans-serif";

/// One line of a panel.
#[derive(Clone, Debug, Default)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// A range shaded behind the line in its colour, `(x, low, high)` (e.g. over seeds).
    pub band: Vec<(f64, f64, f64)>,
}

/// One chart of the grid.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub series: Vec<Series>,
}

impl Panel {
    #[must_use]
    pub fn new(title: impl Into<String>, x_label: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            series: Vec::new(),
        }
    }

    /// Adds a series, dropping non-finite points (a NaN loss must not blank the whole chart).
    pub fn line(mut self, label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        let points = points
            .into_iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        self.series.push(Series {
            label: label.into(),
            points,
            band: Vec::new(),
        });
        self
    }

    /// [`Panel::line`] with a shaded range `(x, low, high)` behind it.
    #[must_use]
    pub fn line_with_band(
        mut self,
        label: impl Into<String>,
        points: Vec<(f64, f64)>,
        band: Vec<(f64, f64, f64)>,
    ) -> Self {
        self = self.line(label, points);
        if let Some(s) = self.series.last_mut() {
            s.band = band
                .into_iter()
                .filter(|(x, lo, hi)| x.is_finite() && lo.is_finite() && hi.is_finite())
                .collect();
        }
        self
    }

    /// Whether any of its series has a point.
    pub fn has_data(&self) -> bool {
        self.series.iter().any(|s| !s.points.is_empty())
    }
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is embedded at compile time and known to parse; if it ever failed, text
        // would be missing from the plot but nothing else, which is why the error is dropped.
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];

/// Draws `panels` in a grid of `columns` columns to `path` (`.png` or `.svg`).
///
/// # Errors
/// An unknown extension, no panel with data, or a drawing/writing failure.
pub fn plot_panels(path: &Path, title: &str, panels: &[Panel], columns: usize) -> Result<()> {
    register_font();
    let panels: Vec<&Panel> = panels.iter().filter(|p| p.has_data()).collect();
    if panels.is_empty() {
        bail!(
            "nothing to plot into {}: every series is empty",
            path.display()
        );
    }
    let columns = columns.clamp(1, panels.len());
    let rows = panels.len().div_ceil(columns);
    let size = (
        u32::try_from(420 * columns).unwrap_or(1680),
        u32::try_from(300 * rows + 40).unwrap_or(1240),
    );
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "png" => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw(&root, title, &panels, rows, columns)?;
            root.present()
                .with_context(|| format!("writing {}", path.display()))?;
        }
        "svg" => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw(&root, title, &panels, rows, columns)?;
            root.present()
                .with_context(|| format!("writing {}", path.display()))?;
        }
        other => bail!(
            "unsupported plot format {other:?} for {} (use .png or .svg)",
            path.display()
        ),
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    panels: &[&Panel],
    rows: usize,
    columns: usize,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let root = root
        .titled(title, (FAMILY, 22))
        .map_err(|e| anyhow::anyhow!("drawing title: {e:?}"))?;
    let areas = root.split_evenly((rows, columns));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel).map_err(|e| anyhow::anyhow!("panel {}: {e}", panel.title))?;
    }
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in panel.series.iter().flat_map(|s| &s.points) {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    for (_, lo, hi) in panel.series.iter().flat_map(|s| &s.band) {
        y0 = y0.min(*lo);
        y1 = y1.max(*hi);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0).abs() * 0.05).max(1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("{e:?}");
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FAMILY, 16))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(55)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .label_style((FAMILY, 11))
        .x_labels(5)
        .y_labels(5)
        .x_label_formatter(&|v| tick_label(*v, x1 - x0))
        .y_label_formatter(&|v| tick_label(*v, y1 - y0))
        .draw()
        .map_err(|e| err(&e))?;
    for (i, s) in panel.series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        if s.band.len() > 1 {
            let outline: Vec<(f64, f64)> = s
                .band
                .iter()
                .map(|&(x, _, hi)| (x, hi))
                .chain(s.band.iter().rev().map(|&(x, lo, _)| (x, lo)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    color.mix(0.2).filled(),
                )))
                .map_err(|e| err(&e))?;
        }
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(s.label.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
    }
    if panel.series.len() > 1 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK.mix(0.3))
            .label_font((FAMILY, 11))
            .draw()
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// A tick as people write it: thousands as `10K`/`12.5K`, millions as `1M`, and otherwise
/// only the decimals the axis' `span` needs (`0.9`, not `0.9000000001`; `1500`, not `1500.0`).
#[must_use]
pub fn tick_label(v: f64, span: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    let a = v.abs();
    // Integers with no zeros to spare stay as they are (e.g. 1500); round thousands shorten.
    let scaled = [(1e6, "M"), (1e3, "K")]
        .into_iter()
        .find(|&(unit, _)| a >= unit && span >= unit / 10.0);
    if let Some((unit, suffix)) = scaled {
        return format!("{}{suffix}", trim_decimals(v / unit, span / unit));
    }
    trim_decimals(v, span)
}

/// `v` rounded to `decimals` decimals.
fn round_to(v: f64, decimals: usize) -> f64 {
    let k = 10f64.powi(i32::try_from(decimals).unwrap_or(8));
    (v * k).round() / k
}

/// `v` with enough decimals to tell ticks `span / 5` apart (and to show `v` itself where it
/// falls between them), trailing zeros removed.
fn trim_decimals(v: f64, span: f64) -> String {
    let step = (span.abs() / 5.0).max(1e-12);
    // Decimals: 0 for a step of 1 or more, 1 for 0.1..1, ... (capped: a flat axis of 1e-12).
    let mut decimals = (-step.log10().floor()).clamp(0.0, 6.0) as usize;
    // A tick between the step's digits (0.25 on a 0.1 grid) keeps the digits it has.
    while decimals < 8 && (round_to(v, decimals) - v).abs() > 1e-3 * step {
        decimals += 1;
    }
    let s = format!("{v:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    };
    // `-0` from a value that rounds to zero.
    if s == "-0" { "0".to_owned() } else { s }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_read_as_people_write_them() {
        // Step ticks of a 50K-step session.
        assert_eq!(tick_label(10_000.0, 50_000.0), "10K");
        assert_eq!(tick_label(12_500.0, 2_000.0), "12.5K");
        assert_eq!(tick_label(0.0, 50_000.0), "0");
        assert_eq!(tick_label(1_000_000.0, 1_000_000.0), "1M");
        assert_eq!(tick_label(250_000.0, 1_000_000.0), "250K");
        // A small range of big numbers keeps its digits.
        assert_eq!(tick_label(1500.0, 40.0), "1500");
        // Rates and losses keep their decimal point and no float noise.
        assert_eq!(tick_label(0.9, 1.0), "0.9");
        assert_eq!(tick_label(0.900_000_000_1, 1.0), "0.9");
        assert_eq!(tick_label(0.25, 0.5), "0.25");
        assert_eq!(tick_label(-0.000_01, 1.0), "0");
        assert_eq!(tick_label(-3.5, 20.0), "-3.5");
        assert_eq!(tick_label(-4.0, 20.0), "-4");
        assert_eq!(tick_label(-3.5, 5.0), "-3.5");
    }

    fn panels() -> Vec<Panel> {
        let pts: Vec<(f64, f64)> = (0..50)
            .map(|i| (f64::from(i), (f64::from(i) * 0.1).sin()))
            .collect();
        vec![
            Panel::new("loss", "step")
                .line("critic", pts.clone())
                .line("policy", pts.clone()),
            Panel::new("alpha", "step").line("alpha", pts),
            Panel::new("empty", "step").line("nothing", vec![(f64::NAN, 1.0)]),
        ]
    }

    #[test]
    fn writes_png_and_svg() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["curves.png", "curves.svg"] {
            let p = dir.path().join(name);
            plot_panels(&p, "test", &panels(), 2).unwrap();
            assert!(
                std::fs::metadata(&p).unwrap().len() > 1000,
                "{name} too small"
            );
        }
        let svg = std::fs::read_to_string(dir.path().join("curves.svg")).unwrap();
        // text made it into the picture, and the empty panel was dropped
        assert!(svg.contains("critic") && !svg.contains("nothing"));
    }

    #[test]
    fn refuses_empty_and_unknown_format() {
        let dir = tempfile::tempdir().unwrap();
        let empty = vec![Panel::new("e", "step").line("x", vec![])];
        assert!(plot_panels(&dir.path().join("a.png"), "t", &empty, 1).is_err());
        assert!(plot_panels(&dir.path().join("a.gif"), "t", &panels(), 1).is_err());
    }
}
