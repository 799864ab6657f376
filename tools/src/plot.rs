//! Plot writing (plotters): the same figure as SVG (for documents) and PNG (for a glance).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use plotters::coord::Shift;
use plotters::prelude::*;

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers a sans-serif font for the bitmap backend (SVG text needs none).
pub fn register_font() -> anyhow::Result<()> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let path = std::env::var("MYOHAND_FONT")
            .ok()
            .or_else(|| FONT_PATHS.iter().find(|p| Path::new(p).exists()).map(|s| s.to_string()))
            .ok_or("no TrueType font found: install fonts-dejavu-core or set MYOHAND_FONT")?;
        let bytes: &'static [u8] =
            Box::leak(std::fs::read(&path).map_err(|e| format!("{path}: {e}"))?.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{path}: not a font"))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

const COLORS: [RGBColor; 4] =
    [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189)];

fn draw_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let all = series.iter().flat_map(|(_, p)| p.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let pad = (y1 - y0).max(1e-9) * 0.08;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad).min(0.0)..(y1 + pad))
        .map_err(|e| anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(|e| anyhow!("{e:?}"))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    root.present().map_err(|e| anyhow!("{e:?}"))?;
    Ok(())
}

/// A line chart as `NAME.svg` and `NAME.png` in `dir`.
pub fn lines(
    dir: &Path,
    name: &str,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> anyhow::Result<Vec<PathBuf>> {
    let svg = dir.join(format!("{name}.svg"));
    let png = dir.join(format!("{name}.png"));
    draw_lines(&SVGBackend::new(&svg, (900, 560)).into_drawing_area(), title, x_label, y_label, series)
        .with_context(|| format!("writing {}", svg.display()))?;
    draw_lines(&BitMapBackend::new(&png, (900, 560)).into_drawing_area(), title, x_label, y_label, series)
        .with_context(|| format!("writing {}", png.display()))?;
    Ok(vec![svg, png])
}

/// Finger and thumb segments of one pose (world coordinates, mm).
pub struct Pose {
    pub label: String,
    pub finger: [[f64; 3]; 2],
    pub thumb: [[f64; 3]; 2],
}

fn draw_poses<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, poses: &[Pose]) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let root =
        root.titled("Extreme thumb positions (paper fig. 4)", ("sans-serif", 22)).map_err(|e| anyhow!("{e:?}"))?;
    let panels = root.split_evenly((1, 2));
    let views: [(&str, usize, usize, &str, &str); 2] = [
        ("side view (finger plane)", 0, 1, "x: back of hand -> palm (mm)", "y: wrist -> tips (mm)"),
        ("view from the tips", 0, 2, "x: back of hand -> palm (mm)", "z: across the hand (mm)"),
    ];
    for (panel, (title, a, b, xl, yl)) in panels.iter().zip(views) {
        let mut chart = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-20f64..110f64, -70f64..90f64)
            .map_err(|e| anyhow!("{e:?}"))?;
        chart
            .configure_mesh()
            .x_desc(xl)
            .y_desc(yl)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
        for (i, p) in poses.iter().enumerate() {
            let c = COLORS[i % COLORS.len()];
            let seg = |s: &[[f64; 3]; 2]| vec![(s[0][a], s[0][b]), (s[1][a], s[1][b])];
            chart
                .draw_series(std::iter::once(PathElement::new(seg(&p.finger), c.stroke_width(3))))
                .map_err(|e| anyhow!("{e:?}"))?
                .label(p.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
            chart
                .draw_series(std::iter::once(PathElement::new(seg(&p.thumb), c.stroke_width(3))))
                .map_err(|e| anyhow!("{e:?}"))?;
            chart
                .draw_series(std::iter::once(Circle::new((p.thumb[1][a], p.thumb[1][b]), 4, c.filled())))
                .map_err(|e| anyhow!("{e:?}"))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    root.present().map_err(|e| anyhow!("{e:?}"))?;
    Ok(())
}

/// The pose figure as `NAME.svg` and `NAME.png`.
pub fn poses(dir: &Path, name: &str, poses: &[Pose]) -> anyhow::Result<Vec<PathBuf>> {
    let svg = dir.join(format!("{name}.svg"));
    let png = dir.join(format!("{name}.png"));
    draw_poses(&SVGBackend::new(&svg, (1200, 620)).into_drawing_area(), poses)?;
    draw_poses(&BitMapBackend::new(&png, (1200, 620)).into_drawing_area(), poses)?;
    Ok(vec![svg, png])
}
