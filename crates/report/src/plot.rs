//! Figures: heat maps with region outlines, trajectories and markers, as PNG and SVG.
//!
//! Text is rendered with DejaVu Sans shipped in `assets/` (Bitstream Vera licence), so no
//! system font library is needed.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            // The font is compiled in; failing to parse it is a build defect.
            panic!("the bundled DejaVu Sans font does not parse");
        }
    });
}

/// An axis-aligned rectangle drawn as an outline with a legend entry.
#[derive(Clone, Debug)]
pub struct Outline {
    /// `(x_lo, x_hi)`.
    pub x: (f64, f64),
    /// `(y_lo, y_hi)`.
    pub y: (f64, f64),
    /// Colour.
    pub colour: RGBColor,
    /// Legend text.
    pub label: String,
}

/// A polyline (e.g. a simulated trajectory).
#[derive(Clone, Debug)]
pub struct Polyline {
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub colour: RGBColor,
    /// Legend text (only the first polyline with a given label gets an entry).
    pub label: Option<String>,
}

/// A marker.
#[derive(Clone, Debug)]
pub struct Marker {
    /// Position.
    pub at: (f64, f64),
    /// Colour.
    pub colour: RGBColor,
    /// Legend text.
    pub label: String,
}

/// A cell-centred heat map over a rectangle with overlays.
#[derive(Clone, Debug)]
pub struct Heatmap {
    /// Title above the plot.
    pub title: String,
    /// x-axis label (with unit).
    pub x_label: String,
    /// y-axis label (with unit).
    pub y_label: String,
    /// x extent.
    pub x_range: (f64, f64),
    /// y extent.
    pub y_range: (f64, f64),
    /// Cells along x.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
    /// Values, row-major `values[iy * nx + ix]`.
    pub values: Vec<f64>,
    /// Colour scale range.
    pub value_range: (f64, f64),
    /// Colour-bar label.
    pub colorbar_label: String,
    /// Region outlines.
    pub outlines: Vec<Outline>,
    /// Trajectories.
    pub polylines: Vec<Polyline>,
    /// Markers.
    pub markers: Vec<Marker>,
}

/// The viridis colour map at `t ∈ [0, 1]`.
pub fn viridis(t: f64) -> RGBColor {
    const ANCHORS: [(f64, f64, f64); 9] = [
        (68.0, 1.0, 84.0),
        (72.0, 40.0, 120.0),
        (62.0, 74.0, 137.0),
        (49.0, 104.0, 142.0),
        (38.0, 130.0, 142.0),
        (31.0, 158.0, 137.0),
        (53.0, 183.0, 121.0),
        (109.0, 205.0, 89.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let x = t * (ANCHORS.len() - 1) as f64;
    let i = (x.floor() as usize).min(ANCHORS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

impl Heatmap {
    /// Writes `<stem>.png` and `<stem>.svg`.
    pub fn render(&self, stem: &Path) -> anyhow::Result<()> {
        ensure_font();
        let png = stem.with_extension("png");
        let svg = stem.with_extension("svg");
        {
            let root = BitMapBackend::new(&png, (1000, 760)).into_drawing_area();
            self.draw(&root).with_context(|| format!("drawing {}", png.display()))?;
            root.present().map_err(|e| anyhow!("writing {}: {e}", png.display()))?;
        }
        {
            let root = SVGBackend::new(&svg, (1000, 760)).into_drawing_area();
            self.draw(&root).with_context(|| format!("drawing {}", svg.display()))?;
            root.present().map_err(|e| anyhow!("writing {}: {e}", svg.display()))?;
        }
        Ok(())
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        assert_eq!(self.values.len(), self.nx * self.ny, "heat map size");
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let (main, bar) = root.split_horizontally(860);
        let mut chart = ChartBuilder::on(&main)
            .caption(&self.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(64)
            .build_cartesian_2d(self.x_range.0..self.x_range.1, self.y_range.0..self.y_range.1)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        let dx = (self.x_range.1 - self.x_range.0) / self.nx as f64;
        let dy = (self.y_range.1 - self.y_range.0) / self.ny as f64;
        let (lo, hi) = self.value_range;
        let span = if hi > lo { hi - lo } else { 1.0 };
        chart
            .draw_series((0..self.ny).flat_map(|iy| {
                (0..self.nx).map(move |ix| {
                    let v = self.values[iy * self.nx + ix];
                    let x0 = self.x_range.0 + ix as f64 * dx;
                    let y0 = self.y_range.0 + iy as f64 * dy;
                    Rectangle::new(
                        [(x0, y0), (x0 + dx, y0 + dy)],
                        viridis((v - lo) / span).filled(),
                    )
                })
            }))
            .map_err(|e| anyhow!("{e}"))?;
        for o in &self.outlines {
            let c = o.colour;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(o.x.0, o.y.0), (o.x.1, o.y.1)],
                    c.stroke_width(3),
                )))
                .map_err(|e| anyhow!("{e}"))?
                .label(&o.label)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 18, y + 6)], c.stroke_width(3))
                });
        }
        let mut labelled = std::collections::BTreeSet::new();
        for p in &self.polylines {
            let c = p.colour;
            let series = chart
                .draw_series(LineSeries::new(p.points.iter().copied(), c.stroke_width(2)))
                .map_err(|e| anyhow!("{e}"))?;
            if let Some(l) = &p.label
                && labelled.insert(l.clone())
            {
                series.label(l).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
            }
        }
        for m in &self.markers {
            let c = m.colour;
            chart
                .draw_series(std::iter::once(Circle::new(m.at, 6, c.filled())))
                .map_err(|e| anyhow!("{e}"))?
                .label(&m.label)
                .legend(move |(x, y)| Circle::new((x + 9, y), 5, c.filled()));
        }
        if !self.outlines.is_empty() || !self.markers.is_empty() || !labelled.is_empty() {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 15))
                .position(SeriesLabelPosition::UpperLeft)
                .draw()
                .map_err(|e| anyhow!("{e}"))?;
        }
        // Colour bar.
        let mut cb = ChartBuilder::on(&bar)
            .margin_top(50)
            .margin_bottom(62)
            .margin_right(8)
            .y_label_area_size(58)
            .build_cartesian_2d(0.0..1.0, lo..(lo + span))
            .map_err(|e| anyhow!("{e}"))?;
        cb.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_desc(&self.colorbar_label)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        let steps = 100;
        cb.draw_series((0..steps).map(|k| {
            let a = lo + span * k as f64 / steps as f64;
            let b = lo + span * (k + 1) as f64 / steps as f64;
            Rectangle::new([(0.0, a), (1.0, b)], viridis((k as f64 + 0.5) / steps as f64).filled())
        }))
        .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_ends() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(f64::NAN), RGBColor(68, 1, 84));
    }

    #[test]
    fn renders_png_and_svg() {
        let dir = std::env::temp_dir().join(format!("surrogate-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let h = Heatmap {
            title: "test".into(),
            x_label: "x [m]".into(),
            y_label: "y [m]".into(),
            x_range: (0.0, 1.0),
            y_range: (0.0, 2.0),
            nx: 4,
            ny: 3,
            values: (0..12).map(|k| k as f64 / 11.0).collect(),
            value_range: (0.0, 1.0),
            colorbar_label: "p".into(),
            outlines: vec![Outline {
                x: (0.2, 0.4),
                y: (0.5, 1.0),
                colour: RED,
                label: "P_C".into(),
            }],
            polylines: vec![Polyline {
                points: vec![(0.1, 0.1), (0.9, 1.9)],
                colour: BLACK,
                label: Some("run".into()),
            }],
            markers: vec![Marker { at: (0.5, 0.5), colour: WHITE, label: "x0".into() }],
        };
        h.render(&dir.join("fig")).unwrap();
        assert!(std::fs::metadata(dir.join("fig.png")).unwrap().len() > 1000);
        let svg = std::fs::read_to_string(dir.join("fig.svg")).unwrap();
        assert!(svg.contains("<svg") && svg.contains("P_C"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
