//! PNG plots of a run (plotters, bitmap backend). Each is drawn to a temporary file and renamed.

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use std::path::Path;

fn tmp_path(path: &Path) -> std::path::PathBuf {
    path.with_extension(format!("tmp.{}.png", std::process::id()))
}

/// One curve of [`cost_curves`]: a name and (iteration, mean, std) points.
pub type Curve = (String, Vec<(usize, f64, f64)>);

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Training cost per iteration: one line per curve, with a ±std band when std > 0.
pub fn cost_curves(path: &Path, title: &str, curves: &[Curve]) -> Result<()> {
    iteration_curves(path, title, "mean cost of a rollout", curves)
}

/// Any figure per iteration (`y_desc` names it): one line per curve over the iterations the
/// curves cover, with a ±std band when std > 0.
pub fn iteration_curves(path: &Path, title: &str, y_desc: &str, curves: &[Curve]) -> Result<()> {
    let tmp = tmp_path(path);
    {
        let root = BitMapBackend::new(&tmp, (900, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let pts = curves.iter().flat_map(|c| c.1.iter());
        let (lo, hi) = pts.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &(_, m, s)| {
            (l.min(m - s), h.max(m + s))
        });
        let (lo, hi) = if lo.is_finite() {
            (lo, hi.max(lo + 1e-9))
        } else {
            (0.0, 1.0)
        };
        let pad = 0.05 * (hi - lo);
        let xs = curves.iter().flat_map(|c| c.1.iter().map(|p| p.0));
        let first = xs.clone().min().unwrap_or(0);
        let last = xs.max().unwrap_or(1).max(first + 1);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(first..last, (lo - pad)..(hi + pad))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .y_desc(y_desc)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for (i, (name, points)) in curves.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            if points.iter().any(|p| p.2 > 0.0) {
                let band: Vec<(usize, f64)> = points
                    .iter()
                    .map(|&(x, m, s)| (x, m + s))
                    .chain(points.iter().rev().map(|&(x, m, s)| (x, m - s)))
                    .collect();
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        band,
                        colour.mix(0.15).filled(),
                    )))
                    .map_err(|e| anyhow!("{e}"))?;
            }
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|&(x, m, _)| (x, m)),
                    colour.stroke_width(2),
                ))
                .map_err(|e| anyhow!("{e}"))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        if curves.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| anyhow!("{e}"))?;
        }
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Mean distance per controller with ±std whiskers.
pub fn distance_bars(path: &Path, bars: &[(String, f64, f64)], seconds: f64) -> Result<()> {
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
            .build_cartesian_2d((0..bars.len().saturating_sub(1)).into_segmented(), lo..hi)
            .map_err(|e| anyhow!("{e}"))?;
        let names: Vec<String> = bars.iter().map(|b| b.0.clone()).collect();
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
        chart
            .draw_series(bars.iter().enumerate().map(|(i, b)| {
                let c = PALETTE[i % PALETTE.len()];
                let mut bar = Rectangle::new(
                    [
                        (SegmentValue::Exact(i), 0.0),
                        (SegmentValue::Exact(i + 1), b.1),
                    ],
                    c.mix(0.8).filled(),
                );
                bar.set_margin(0, 0, 24, 24);
                bar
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

/// A heat map of shares (0 = red, 1 and above = green): one row per entry of `rows`, one column
/// per `columns` label, each cell printed with its percentage.
pub fn share_heat_map(
    path: &Path,
    title: &str,
    columns: &[&str],
    rows: &[(String, [f64; 2])],
) -> Result<()> {
    let tmp = tmp_path(path);
    {
        let (label_w, cell_w, cell_h, top) = (380i32, 170i32, 34i32, 70i32);
        let width = (label_w + cell_w * columns.len() as i32 + 20) as u32;
        let height = (top + cell_h * rows.len() as i32 + 20) as u32;
        let root = BitMapBackend::new(&tmp, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let text = |s: &str, x: i32, y: i32, size: i32| {
            root.draw(&Text::new(s.to_string(), (x, y), ("sans-serif", size)))
                .map_err(|e| anyhow!("{e}"))
        };
        text(title, 10, 10, 22)?;
        for (j, c) in columns.iter().enumerate() {
            text(c, label_w + cell_w * j as i32 + 10, top - 24, 16)?;
        }
        for (i, (name, shares)) in rows.iter().enumerate() {
            let y = top + cell_h * i as i32;
            text(name, 10, y + 9, 16)?;
            for (j, &share) in shares.iter().take(columns.len()).enumerate() {
                let x = label_w + cell_w * j as i32;
                let t = share.clamp(0.0, 1.0);
                let colour = RGBColor((255.0 * (1.0 - t)) as u8, (200.0 * t + 40.0) as u8, 60);
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell_w - 4, y + cell_h - 4)],
                    colour.mix(0.85).filled(),
                ))
                .map_err(|e| anyhow!("{e}"))?;
                text(&format!("{:.0} %", 100.0 * share), x + 50, y + 8, 18)?;
            }
        }
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}
