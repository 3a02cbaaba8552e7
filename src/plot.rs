//! Pictures for people: training curves beside a trained model.

use std::path::Path;

use plotters::prelude::*;

use crate::train::EpochMetrics;

/// A picture that could not be drawn or written. The drawing backend's error type depends on the
/// backend, so its message is kept.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{0}")]
    Draw(String),
    #[error("{file}: {reason}")]
    Write { file: String, reason: String },
}

fn draw_error(e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// Every text is set in a monospaced face: plotters (0.3) draws each glyph in a box from its pen
/// position, and the proportional DejaVu Sans' J and j reach left of it and lose most of their
/// strokes ("MPJPE" came out as "MP_PE"); the monospaced face keeps every glyph inside its box.
const FONT: &str = "monospace";

/// One curve of a panel: its legend, the figure it plots per epoch, its colour.
type Series = (&'static str, fn(&EpochMetrics) -> f64, RGBColor);

/// Draws the loss curves (left), the validation errors by group (middle) and the validation
/// generation error the kept epoch is chosen by (right), log-scaled.
pub fn training_curves(
    history: &[EpochMetrics],
    best_epoch: usize,
    title: &str,
    path: &Path,
) -> Result<(), PlotError> {
    let root = BitMapBackend::new(path, (1650, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let root = root.titled(title, (FONT, 20)).map_err(draw_error)?;
    let (left, rest) = root.split_horizontally(550);
    let (middle, right) = rest.split_horizontally(550);
    let losses: [Series; 2] =
        [("train loss", |m| m.train_loss, BLUE), ("validation loss", |m| m.val_loss, RED)];
    let errors: [Series; 4] = [
        ("val reconstruction", |m| m.val_recon, BLACK),
        ("val pose", |m| m.val_pose, BLUE),
        ("val translation", |m| m.val_trans, GREEN),
        ("val joints", |m| m.val_joints, RED),
    ];
    let generation: [Series; 2] = [
        ("val MPJPE, 1 sample", |m| m.val_mpjpe_mm_k1, BLUE),
        ("val MPJPE, best of 16", |m| m.val_mpjpe_mm_best_of_k, RED),
    ];
    panel(&left, history, &losses, "loss per sample", best_epoch)?;
    panel(&middle, history, &errors, "validation MSE (standardised)", best_epoch)?;
    panel(&right, history, &generation, "validation generation error (mm)", best_epoch)?;
    root.present()
        .map_err(|e| PlotError::Write { file: path.display().to_string(), reason: e.to_string() })
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    history: &[EpochMetrics],
    series: &[Series],
    y_label: &str,
    best_epoch: usize,
) -> Result<(), PlotError> {
    let values = || {
        history
            .iter()
            .flat_map(|m| series.iter().map(move |(_, f, _)| f(m)))
            .filter(|v| *v > 0.0 && v.is_finite())
    };
    let lo = values().fold(f64::INFINITY, f64::min).max(1e-6);
    let hi = values().fold(0.0, f64::max).max(lo * 10.0);
    let epochs = history.len().max(2);
    let bottom = log_axis_bottom(lo * 0.8);
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(1..epochs, (bottom..hi * 1.25).log_scale())
        .map_err(draw_error)?;
    // enough labels that plotters also writes 2..9 times each power of ten over two decades
    chart
        .configure_mesh()
        .label_style((FONT, 12))
        .axis_desc_style((FONT, 14))
        .x_desc("epoch")
        .y_desc(y_label)
        .y_labels(20)
        .y_label_formatter(&|v| tick(*v))
        .draw()
        .map_err(draw_error)?;
    for (name, f, color) in series {
        let color = *color;
        chart
            .draw_series(LineSeries::new(
                history.iter().map(|m| (m.epoch, f(m))),
                color.stroke_width(2),
            ))
            .map_err(draw_error)?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(best_epoch, bottom), (best_epoch, hi * 1.25)],
            BLACK.mix(0.3),
        )))
        .map_err(draw_error)?
        .label(format!("kept: epoch {best_epoch}"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.mix(0.3)));
    chart
        .configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(draw_error)?;
    Ok(())
}

/// Where a log axis showing values from `lo` up starts. plotters labels a log axis from the first
/// power of ten inside it, so the axis starts just under the power of ten at or below `lo`: curves
/// under the first power of ten (a best-of-16 error in the tens of mm) would get no labels
/// otherwise.
fn log_axis_bottom(lo: f64) -> f64 {
    0.99 * 10f64.powf(lo.log10().floor())
}

/// A tick value with at most three significant digits (log-scale ticks such as 0.7 otherwise print
/// as 0.7000000000000001).
fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let decimals = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::{log_axis_bottom, tick};

    #[test]
    fn log_axes_start_under_a_power_of_ten_below_the_data() {
        for (lo, power) in [(14.7, 10.0), (0.04, 0.01), (70.0, 10.0), (100.0, 100.0), (0.5, 0.1)] {
            let bottom = log_axis_bottom(lo);
            // plotters' first label is the power of ten at the ceiling of the bottom's logarithm
            let first_label = 10f64.powf(bottom.log10().ceil());
            assert!(
                bottom < power && (first_label - power).abs() < 1e-9 * power,
                "{lo}: axis from {bottom}, first label {first_label}"
            );
        }
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(0.7000000000000001), "0.7");
        assert_eq!(tick(0.30000000000000004), "0.3");
        assert_eq!(tick(0.045), "0.045");
        assert_eq!(tick(200.0), "200");
        assert_eq!(tick(1234.6), "1235");
    }
}
