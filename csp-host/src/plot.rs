//! Learning curves, line plots and heatmaps as PNG and SVG (plotters).

use plotters::prelude::*;
use std::path::Path;

/// Errors of plotting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// Drawing failed.
    #[error("plotting failed: {0}")]
    Draw(String),
    /// Writing the file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// One curve: a name and `(x, y)` points, with an optional shaded spread.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// `(x, low, high)` of a band drawn under the curve (for example min and max over seeds).
    pub band: Vec<(f64, f64, f64)>,
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    axes: (&str, &str),
    series: &[Series],
) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    let e = |x: &dyn std::fmt::Display| PlotError::Draw(x.to_string());
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let band_pts = series
        .iter()
        .flat_map(|s| s.band.iter().flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)]));
    for (x, y) in pts.copied().chain(band_pts) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-9 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc(axes.0)
        .y_desc(axes.1)
        .draw()
        .map_err(|x| e(&x))?;
    let colors = [BLUE, RED, BLACK, GREEN, MAGENTA];
    for (i, s) in series.iter().enumerate() {
        let c = colors[i % colors.len()];
        if s.band.len() >= 2 {
            let mut poly: Vec<(f64, f64)> = s.band.iter().map(|&(x, _, hi)| (x, hi)).collect();
            poly.extend(s.band.iter().rev().map(|&(x, lo, _)| (x, lo)));
            chart
                .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.15).filled())))
                .map_err(|x| e(&x))?;
        }
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

/// Writes learning curves (return against environment steps) as `<stem>.svg` and `<stem>.png`
/// into `dir`, each atomically.
pub fn write_curve(
    dir: &Path,
    stem: &str,
    title: &str,
    series: &[Series],
) -> Result<(), PlotError> {
    write_lines(dir, stem, title, ("environment steps", "return"), series)
}

/// Writes a line plot with the axis descriptions `axes` (x, y) as `<stem>.svg` and
/// `<stem>.png` into `dir`, each atomically.
pub fn write_lines(
    dir: &Path,
    stem: &str,
    title: &str,
    axes: (&str, &str),
    series: &[Series],
) -> Result<(), PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, 500)).into_drawing_area();
        draw(root, title, axes, series)?;
    }
    let svg_path = dir.join(format!("{stem}.svg"));
    crate::io::write_atomic(&svg_path, svg.as_bytes()).map_err(|source| PlotError::Io {
        path: svg_path.display().to_string(),
        source,
    })?;
    // The bitmap backend writes to a path; draw to a temporary name and rename over the target.
    let png_path = dir.join(format!("{stem}.png"));
    let tmp = crate::io::temporary_path(&png_path, Some("png"));
    {
        let root = BitMapBackend::new(&tmp, (800, 500)).into_drawing_area();
        draw(root, title, axes, series)?;
    }
    std::fs::rename(&tmp, &png_path).map_err(|source| PlotError::Io {
        path: png_path.display().to_string(),
        source,
    })
}

/// One heatmap cell: x range, y range, value.
type Cell = ((f64, f64), (f64, f64), f64);

/// The heatmap's colour of a value at fraction `t` of the range: blue (low) to red (high).
fn heat(t: f64) -> RGBColor {
    RGBColor(
        (255.0 * t) as u8,
        (80.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8,
        (255.0 * (1.0 - t)) as u8,
    )
}

/// A heatmap of `values[j][i]` over the grid `xs[i]` x `ys[j]`, written as `<stem>.svg` and
/// `<stem>.png` into `dir`: blue is low and red is high, with a colour bar beside the cells; the
/// range's ends are also printed in the title.
pub fn write_heatmap(
    dir: &Path,
    stem: &str,
    title: &str,
    axes: (&str, &str),
    xs: &[f64],
    ys: &[f64],
    values: &[Vec<f64>],
) -> Result<(), PlotError> {
    let finite = values.iter().flatten().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo > hi { (0.0, 1.0) } else { (lo, hi) };
    let title = format!("{title}  [{lo:.3} .. {hi:.3}]");
    let step = |v: &[f64], i: usize| -> (f64, f64) {
        let d = if v.len() > 1 {
            (v[v.len() - 1] - v[0]) / (v.len() - 1) as f64
        } else {
            1.0
        };
        (v[i] - d / 2.0, v[i] + d / 2.0)
    };
    fn paint<DB: DrawingBackend>(
        root: DrawingArea<DB, plotters::coord::Shift>,
        title: &str,
        axes: (&str, &str),
        cells: &[Cell],
        range: (f64, f64, f64, f64),
        lohi: (f64, f64),
    ) -> Result<(), PlotError>
    where
        DB::ErrorType: 'static,
    {
        let e = |x: &dyn std::fmt::Display| PlotError::Draw(x.to_string());
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let (lo, hi) = lohi;
        let (root, bar) = root.split_horizontally(root.dim_in_pixel().0 - 90);
        // The colour scale: which colour is a high value and which a low one.
        let mut scale = ChartBuilder::on(&bar)
            .margin_top(40)
            .margin_bottom(50)
            .margin_right(10)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..1.0, lo..hi.max(lo + f64::EPSILON))
            .map_err(|x| e(&x))?;
        scale
            .configure_mesh()
            .disable_x_axis()
            .disable_mesh()
            .y_labels(6)
            .y_label_style(("sans-serif", 12))
            .y_label_formatter(&|v| {
                // As many decimals as the range needs to tell its labels apart.
                let span = (hi - lo).abs();
                let decimals = if span >= 50.0 {
                    0
                } else if span >= 5.0 {
                    1
                } else {
                    3
                };
                format!("{v:.decimals$}")
            })
            .draw()
            .map_err(|x| e(&x))?;
        const STEPS: usize = 64;
        scale
            .draw_series((0..STEPS).map(|k| {
                let (a, b) = (k as f64 / STEPS as f64, (k + 1) as f64 / STEPS as f64);
                let y = |t: f64| lo + t * (hi - lo);
                Rectangle::new([(0.0, y(a)), (1.0, y(b))], heat((a + b) / 2.0).filled())
            }))
            .map_err(|x| e(&x))?;
        let mut chart = ChartBuilder::on(&root)
            // A long title (a matrix's gain and its parameter's range) in a smaller font, so
            // that it fits above the cells.
            .caption(
                title,
                ("sans-serif", if title.len() > 64 { 14 } else { 18 }),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(range.0..range.1, range.2..range.3)
            .map_err(|x| e(&x))?;
        chart
            .configure_mesh()
            .x_desc(axes.0)
            .y_desc(axes.1)
            .disable_mesh()
            .draw()
            .map_err(|x| e(&x))?;
        chart
            .draw_series(cells.iter().map(|&((x0, x1), (y0, y1), v)| {
                let t = if hi > lo && v.is_finite() {
                    ((v - lo) / (hi - lo)).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                Rectangle::new([(x0, y0), (x1, y1)], heat(t).filled())
            }))
            .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
        Ok(())
    }
    let mut cells = Vec::new();
    for (j, row) in values.iter().enumerate() {
        for (i, v) in row.iter().enumerate() {
            cells.push((step(xs, i), step(ys, j), *v));
        }
    }
    let range = (
        step(xs, 0).0,
        step(xs, xs.len() - 1).1,
        step(ys, 0).0,
        step(ys, ys.len() - 1).1,
    );
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (730, 520)).into_drawing_area();
        paint(root, &title, axes, &cells, range, (lo, hi))?;
    }
    let svg_path = dir.join(format!("{stem}.svg"));
    crate::io::write_atomic(&svg_path, svg.as_bytes()).map_err(|source| PlotError::Io {
        path: svg_path.display().to_string(),
        source,
    })?;
    // The bitmap backend writes to a path; draw to a temporary name and rename over the target.
    let png_path = dir.join(format!("{stem}.png"));
    let tmp = crate::io::temporary_path(&png_path, Some("png"));
    {
        let root = BitMapBackend::new(&tmp, (730, 520)).into_drawing_area();
        paint(root, &title, axes, &cells, range, (lo, hi))?;
    }
    std::fs::rename(&tmp, &png_path).map_err(|source| PlotError::Io {
        path: png_path.display().to_string(),
        source,
    })
}
