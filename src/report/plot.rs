//! Learning-curve plots (PNG) with plotters: one line per group, mean with a shaded band of
//! one standard deviation over seeds.

use std::path::Path;

use plotters::prelude::*;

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

/// Draw curves to a PNG; writes to a temporary file and renames.
pub fn learning_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<(), String> {
    register_font();
    let tmp = path.with_extension("tmp.png");
    let max_x = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .fold(1.0, f64::max);
    {
        let root = BitMapBackend::new(&tmp, (900, 560)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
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
                .map_err(|e| e.to_string())?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            chart
                .draw_series(
                    c.points
                        .iter()
                        .map(|p| Circle::new((p.0, p.1), 3, color.filled())),
                )
                .map_err(|e| e.to_string())?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    std::fs::rename(&tmp, path).map_err(|e| e.to_string())
}
