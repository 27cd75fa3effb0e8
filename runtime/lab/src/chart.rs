//! Line charts as PNG, drawn with `plotters`: panels in a grid, each with a title, labelled
//! axes with units and tick labels, and a legend when it has more than one line. The font
//! (DejaVu Sans, `assets/fonts`) is compiled in, so no system font is needed.

use plotters::prelude::*;
use std::path::Path;

/// Panel size in pixels: readable at the width the Markdown reports show them.
const PANEL: (u32, u32) = (520, 340);

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(80, 80, 80),
];

const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// One panel: a title, its axes (label with unit; logarithmic or not) and its lines.
#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x: Axis,
    pub y: Axis,
    /// (legend label, points in data units)
    pub lines: Vec<(String, Vec<(f64, f64)>)>,
}

#[derive(Debug, Clone)]
pub struct Axis {
    /// What the axis shows and its unit, e.g. "environment steps" or "latency (µs)".
    pub label: String,
    /// Base-10 logarithmic (values ≤ 0 are left out).
    pub log: bool,
}

impl Axis {
    pub fn linear(label: impl Into<String>) -> Self {
        Axis {
            label: label.into(),
            log: false,
        }
    }
    pub fn log(label: impl Into<String>) -> Self {
        Axis {
            label: label.into(),
            log: true,
        }
    }
    fn map(&self, v: f64) -> Option<f64> {
        match self.log {
            true if v > 0.0 => Some(v.log10()),
            true => None,
            false => v.is_finite().then_some(v),
        }
    }
}

impl Panel {
    pub fn new(title: impl Into<String>, x: Axis, y: Axis) -> Self {
        Panel {
            title: title.into(),
            x,
            y,
            lines: Vec::new(),
        }
    }

    pub fn line(mut self, label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        self.lines.push((label.into(), points));
        self
    }
}

/// Short numbers for tick labels.
pub fn fmt_num(v: f64) -> String {
    let a = v.abs();
    // a tick at zero computed as a sum of steps comes out as ±1e-18
    if a < 1e-12 {
        "0".into()
    } else if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e4 {
        format!("{:.0}k", v / 1e3)
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else if a >= 1e-3 {
        format!("{v:.3}")
    } else {
        format!("{v:.1e}")
    }
}

fn font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // the bytes are compiled in and known to be a valid TrueType font
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// The range of `values` with a margin, never empty.
fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for v in values {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return None;
    }
    if hi - lo < 1e-12 {
        return Some((lo - 0.5, hi + 0.5));
    }
    let m = 0.04 * (hi - lo);
    Some((lo - m, hi + m))
}

type Error = Box<dyn std::error::Error + Send + Sync>;

/// Lines with more points than this are drawn raw and faint, with their running mean.
const DENSE: usize = 150;

/// The centred running mean of `pts` over a window of about a fortieth of them (at least 5).
fn running_mean(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let half = (pts.len() / 80).max(2);
    (0..pts.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(pts.len()));
            let mean = pts[a..b].iter().map(|p| p.1).sum::<f64>() / (b - a) as f64;
            (pts[i].0, mean)
        })
        .collect()
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    p: &Panel,
) -> Result<(), Error> {
    let lines: Vec<(&str, Vec<(f64, f64)>)> = p
        .lines
        .iter()
        .map(|(label, pts)| {
            let pts = pts
                .iter()
                .filter_map(|&(x, y)| Some((p.x.map(x)?, p.y.map(y)?)))
                .collect();
            (label.as_str(), pts)
        })
        .collect();
    let all = || lines.iter().flat_map(|(_, v)| v.iter());
    let (Some((x0, x1)), Some((y0, y1))) = (range(all().map(|p| p.0)), range(all().map(|p| p.1)))
    else {
        area.titled(&p.title, ("sans-serif", 18))?.draw(&Text::new(
            "no data",
            (20, 40),
            ("sans-serif", 16),
        ))?;
        return Ok(());
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(44)
        .y_label_area_size(62)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    let (xlog, ylog) = (p.x.log, p.y.log);
    let xf = move |v: &f64| fmt_num(if xlog { 10f64.powf(*v) } else { *v });
    let yf = move |v: &f64| fmt_num(if ylog { 10f64.powf(*v) } else { *v });
    chart
        .configure_mesh()
        .x_desc(&p.x.label)
        .y_desc(&p.y.label)
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (k, (label, pts)) in lines.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        let series = if pts.len() == 1 {
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))?
        } else if pts.len() > DENSE {
            // hundreds of noisy updates: the raw values faint and thin (plotters draws
            // a 2-px line through dense steep segments as spikes out of the panel), their
            // running mean over it
            chart.draw_series(LineSeries::new(
                pts.iter().copied(),
                colour.mix(0.3).stroke_width(1),
            ))?;
            chart.draw_series(LineSeries::new(running_mean(pts), colour.stroke_width(2)))?
        } else {
            chart.draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))?
        };
        series.label(*label).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
        });
    }
    if p.lines.len() > 1 {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font(("sans-serif", 13))
            .draw()?;
    }
    Ok(())
}

/// Draws `panels` in a grid of `columns`; returns the RGB8 image and its size.
pub fn draw(panels: &[Panel], columns: usize) -> anyhow::Result<(Vec<u8>, u32, u32)> {
    font();
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let (w, h) = (PANEL.0 * columns as u32, PANEL.1 * rows as u32);
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        let areas = root.split_evenly((rows, columns));
        for (area, p) in areas.iter().zip(panels) {
            draw_panel(area, p).map_err(|e| anyhow::anyhow!("drawing {:?}: {e}", p.title))?;
        }
        root.present()
            .map_err(|e| anyhow::anyhow!("drawing the chart: {e}"))?;
    }
    Ok((rgb, w, h))
}

/// Draws `panels` (a grid of `columns`) into the PNG at `path` (written atomically).
pub fn multi_png(path: &Path, panels: &[Panel], columns: usize) -> anyhow::Result<()> {
    let (rgb, w, h) = draw(panels, columns)?;
    Ok(vantage_runtime::files::write_png_rgb(path, &rgb, w, h)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_lines_labels_legends_and_empty_panels() {
        let panels = vec![
            Panel::new("mean return", Axis::linear("steps"), Axis::linear("return"))
                .line("a", vec![(0.0, 1.0), (10.0, 3.0)])
                .line("b", vec![(0.0, 2.0), (10.0, 0.5)]),
            Panel::new("latency", Axis::log("µs"), Axis::linear("share"))
                .line("tick", vec![(0.0, 1.0), (10.0, 0.5), (1000.0, 0.2)]),
            Panel::new("none", Axis::linear("x"), Axis::linear("y")),
        ];
        let (rgb, w, h) = draw(&panels, 2).unwrap();
        assert_eq!((w, h), (2 * PANEL.0, 2 * PANEL.1));
        let count = |c: RGBColor| {
            rgb.chunks(3)
                .filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2)
                .count()
        };
        assert!(count(PALETTE[0]) > 300, "the first line is drawn");
        assert!(count(PALETTE[1]) > 300, "the second line is drawn");
        // text is anti-aliased: count dark pixels in the first panel's left margin, where
        // only the y tick labels and the axis label are
        let dark = (0..PANEL.1)
            .flat_map(|y| (0..50).map(move |x| (x, y)))
            .filter(|&(x, y)| rgb[((y * w + x) * 3) as usize] < 100)
            .count();
        assert!(
            dark > 100,
            "tick labels and the axis label are drawn: {dark}"
        );
        assert_eq!(fmt_num(25000.0), "25k");
        assert_eq!(fmt_num(0.25), "0.250");
        assert_eq!(fmt_num(2.5e6), "2.5M");
    }

    /// Hundreds of noisy updates (a long training run) stay inside their panel: the line
    /// colour never reaches the title strip above the plot, and the running mean follows
    /// the trend, not the noise.
    #[test]
    fn a_dense_noisy_line_stays_in_its_panel() {
        let pts: Vec<(f64, f64)> = (0..900)
            .map(|i| (i as f64 * 2048.0, 1.0 + (i % 2) as f64 + i as f64 / 900.0))
            .collect();
        let mean = running_mean(&pts);
        assert_eq!(mean.len(), pts.len());
        assert!(mean.iter().zip(&pts).all(|(m, p)| m.0 == p.0));
        assert!((mean[450].1 - (1.5 + 0.5)).abs() < 0.05, "{:?}", mean[450]);
        let panels = vec![
            Panel::new("mean return", Axis::linear("steps"), Axis::linear("return"))
                .line("return", pts),
        ];
        let (rgb, w, _) = draw(&panels, 1).unwrap();
        let in_title = (0..24u32)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let i = ((y * w + x) * 3) as usize;
                rgb[i..i + 3] == [PALETTE[0].0, PALETTE[0].1, PALETTE[0].2]
            })
            .count();
        assert_eq!(in_title, 0, "line pixels in the title strip");
    }
}
