//! Learning-curve plots (PNG) with plotters: one line per group, mean with a shaded band of
//! one standard deviation over seeds, and the legend in a strip below the plot area, where it
//! covers no curve.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// One curve: (env step, mean, std) points.
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// Points, sorted by step.
    pub points: Vec<(f64, f64, f64)>,
}

const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Height of the plot (caption, axes and plot area) in pixels; the legend strip adds to it.
const PLOT_HEIGHT: u32 = 560;
/// Height of one legend row in pixels.
const LEGEND_ROW: u32 = 20;
/// Where the legend's lines start: under the plot area (margin + y label area).
const LEGEND_X: i32 = 15 + 60;

/// Draw curves to a PNG, written atomically ([`crate::atomic::write_with`]).
pub fn learning_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<(), String> {
    register_font();
    crate::atomic::write_with(path, |tmp| {
        draw(tmp, title, curves).map_err(std::io::Error::other)
    })
    .map_err(|e| e.to_string())
}

/// Draw curves to the PNG at `out`.
fn draw(out: &Path, title: &str, curves: &[Curve]) -> Result<(), String> {
    let max_x = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .fold(1.0, f64::max);
    {
        let legend_h = LEGEND_ROW * curves.len() as u32 + 10;
        let root = BitMapBackend::new(out, (900, PLOT_HEIGHT + legend_h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (plot, legend) = root.split_vertically(PLOT_HEIGHT);
        let mut chart = ChartBuilder::on(&plot)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..max_x * 1.02, 0.0..1000.0)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("episode return")
            .x_label_formatter(&|x| {
                if max_x >= 20_000.0 {
                    format!("{:.0}k", *x / 1000.0)
                } else {
                    format!("{:.0}", *x)
                }
            })
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, c) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let band: Vec<(f64, f64)> = c
                .points
                .iter()
                .map(|p| (p.0, (p.1 + p.2).min(1000.0)))
                .chain(c.points.iter().rev().map(|p| (p.0, (p.1 - p.2).max(0.0))))
                .collect();
            if c.points.iter().any(|p| p.2 > 0.0) {
                chart
                    .draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))
                    .map_err(|e| e.to_string())?;
            }
            chart
                .draw_series(LineSeries::new(
                    c.points.iter().map(|p| (p.0, p.1)),
                    color.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(
                    c.points
                        .iter()
                        .map(|p| Circle::new((p.0, p.1), 3, color.filled())),
                )
                .map_err(|e| e.to_string())?;
        }
        for (i, c) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let y = (LEGEND_ROW * i as u32 + LEGEND_ROW / 2) as i32;
            legend
                .draw(&PathElement::new(
                    vec![(LEGEND_X, y), (LEGEND_X + 18, y)],
                    color.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?;
            let style = ("sans-serif", 14)
                .into_font()
                .color(&BLACK)
                .pos(Pos::new(HPos::Left, VPos::Center));
            legend
                .draw(&Text::new(c.label.clone(), (LEGEND_X + 26, y), style))
                .map_err(|e| e.to_string())?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(())
}
