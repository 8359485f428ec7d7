//! Summary tables and machine-readable output shared by every command.

use comfy_table::{ContentArrangement, Table, presets::UTF8_FULL_CONDENSED};

/// A titled two-column table of named figures, printed at the end of a command.
#[derive(Debug, Default)]
pub struct Summary {
    title: String,
    rows: Vec<(String, String)>,
}

impl Summary {
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            rows: Vec::new(),
        }
    }

    /// Adds a row; floats are shown with a precision suited to their size.
    pub fn row(&mut self, name: impl Into<String>, value: impl std::fmt::Display) -> &mut Self {
        self.rows.push((name.into(), value.to_string()));
        self
    }

    pub fn float(&mut self, name: impl Into<String>, value: f64) -> &mut Self {
        self.row(name, format_float(value))
    }

    pub fn render(&self) -> String {
        let mut table = Table::new();
        table
            .load_preset(UTF8_FULL_CONDENSED)
            .set_content_arrangement(ContentArrangement::Dynamic)
            .set_header(vec![self.title.as_str(), ""]);
        for (k, v) in &self.rows {
            table.add_row(vec![k.as_str(), v.as_str()]);
        }
        table.to_string()
    }
}

/// A table with named columns and one row per item (per scenario, per worker, ...).
#[derive(Debug, Default)]
pub struct Grid {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Grid {
    pub fn new<S: Into<String>>(header: impl IntoIterator<Item = S>) -> Self {
        Self {
            header: header.into_iter().map(Into::into).collect(),
            rows: Vec::new(),
        }
    }

    pub fn push<S: Into<String>>(&mut self, row: impl IntoIterator<Item = S>) {
        self.rows.push(row.into_iter().map(Into::into).collect());
    }

    pub fn render(&self) -> String {
        let mut table = Table::new();
        table
            .load_preset(UTF8_FULL_CONDENSED)
            .set_content_arrangement(ContentArrangement::Dynamic)
            .set_header(self.header.clone());
        for r in &self.rows {
            table.add_row(r.clone());
        }
        table.to_string()
    }
}

/// Three significant decimals for small magnitudes, fewer for large ones.
#[must_use]
pub fn format_float(v: f64) -> String {
    let a = v.abs();
    if !v.is_finite() {
        format!("{v}")
    } else if a >= 10_000.0 {
        format!("{v:.0}")
    } else if a >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

/// A progress bar for `total` units of work with a consistent style; hidden when not a TTY
/// or when `quiet` (JSON output must stay clean on stdout: bars go to stderr anyway).
pub fn progress(total: u64, what: &str, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    let style = indicatif::ProgressStyle::with_template(
        "{prefix:>10} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg} (eta {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_prefix(what.to_string());
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_are_formatted_by_magnitude() {
        assert_eq!(format_float(0.12345), "0.123");
        assert_eq!(format_float(123.456), "123.5");
        assert_eq!(format_float(25_000.4), "25000");
    }

    #[test]
    fn summary_contains_every_row() {
        let mut s = Summary::new("sim");
        s.float("success_rate", 0.95).row("episodes", 50);
        let text = s.render();
        assert!(text.contains("success_rate") && text.contains("0.950") && text.contains("50"));
    }
}
