//! PNG plots of a run (plotters, bitmap backend). Each is drawn to a temporary file and renamed.

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use std::path::Path;

fn tmp_path(path: &Path) -> std::path::PathBuf {
    path.with_extension(format!("tmp.{}.png", std::process::id()))
}

/// Training cost per iteration.
pub fn training_cost(path: &Path, costs: &[(usize, f64)]) -> Result<()> {
    let tmp = tmp_path(path);
    {
        let root = BitMapBackend::new(&tmp, (800, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let (lo, hi) = costs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &(_, c)| {
                (l.min(c), h.max(c))
            });
        let (lo, hi) = if lo.is_finite() {
            (lo, hi.max(lo + 1e-9))
        } else {
            (0.0, 1.0)
        };
        let pad = 0.05 * (hi - lo);
        let n = costs.len().max(2);
        let mut chart = ChartBuilder::on(&root)
            .caption("Training cost per iteration", ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0usize..n - 1, (lo - pad)..(hi + pad))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .y_desc("mean cost of a rollout")
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .draw_series(LineSeries::new(
                costs.iter().map(|&(i, c)| (i, c)),
                BLUE.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .draw_series(
                costs
                    .iter()
                    .map(|&(i, c)| Circle::new((i, c), 4, BLUE.filled())),
            )
            .map_err(|e| anyhow!("{e}"))?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Mean distance per controller with ±std whiskers.
pub fn distance_bars(path: &Path, bars: &[(&str, f64, f64)], seconds: f64) -> Result<()> {
    let tmp = tmp_path(path);
    {
        let root = BitMapBackend::new(&tmp, (800, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let hi = bars.iter().map(|b| b.1 + b.2).fold(0.1, f64::max) * 1.15;
        let lo = bars.iter().map(|b| b.1 - b.2).fold(0.0, f64::min);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("Distance in {seconds} s (mean over six bases)"),
                ("sans-serif", 24),
            )
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((0..bars.len()).into_segmented(), lo..hi)
            .map_err(|e| anyhow!("{e}"))?;
        let names: Vec<String> = bars.iter().map(|b| b.0.to_string()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&|x| match x {
                SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .y_desc("distance along the heading (m)")
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        let colours = [BLUE, RGBColor(230, 140, 20), RGBColor(120, 120, 120)];
        chart
            .draw_series(bars.iter().enumerate().map(|(i, b)| {
                let c = colours[i % colours.len()];
                Rectangle::new(
                    [
                        (SegmentValue::Exact(i), 0.0),
                        (SegmentValue::Exact(i + 1), b.1),
                    ],
                    c.mix(0.8).filled(),
                )
            }))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .draw_series(bars.iter().enumerate().map(|(i, b)| {
                PathElement::new(
                    vec![
                        (SegmentValue::CenterOf(i), b.1 - b.2),
                        (SegmentValue::CenterOf(i), b.1 + b.2),
                    ],
                    BLACK.stroke_width(2),
                )
            }))
            .map_err(|e| anyhow!("{e}"))?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}
