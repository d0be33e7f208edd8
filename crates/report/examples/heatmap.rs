//! A figure as the reproduction draws it: a heat map with a region outline, a polyline and
//! a marker, written as PNG and SVG with the bundled font (no system font library).
//!
//! `cargo run -p report --example heatmap [DIR]` (run by `cargo xtask ci`; default: a
//! folder under the system's temporary directory, removed afterwards).

#![allow(clippy::print_stdout)]

use plotters::style::{BLACK, RED, WHITE};
use report::plot::{Heatmap, Marker, Outline, Polyline};

fn main() -> anyhow::Result<()> {
    let given = std::env::args().nth(1).map(std::path::PathBuf::from);
    let dir = given.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("report-example-{}", std::process::id()))
    });
    std::fs::create_dir_all(&dir)?;
    let (nx, ny) = (40, 30);
    // p(x, y) = exp(−((x − 0.6)² + (y − 1.2)²) / 0.2) on [0, 1] × [0, 2].
    let values = (0..ny)
        .flat_map(|j| {
            (0..nx).map(move |i| {
                let (x, y) = ((i as f64 + 0.5) / nx as f64, 2.0 * (j as f64 + 0.5) / ny as f64);
                (-((x - 0.6).powi(2) + (y - 1.2).powi(2)) / 0.2).exp()
            })
        })
        .collect();
    let figure = Heatmap {
        title: "a value slice".into(),
        x_label: "x".into(),
        y_label: "y".into(),
        x_range: (0.0, 1.0),
        y_range: (0.0, 2.0),
        nx,
        ny,
        values,
        value_range: (0.0, 1.0),
        colorbar_label: "p".into(),
        outlines: vec![Outline {
            x: (0.2, 0.4),
            y: (0.5, 1.0),
            colour: RED,
            label: "avoid".into(),
        }],
        polylines: vec![Polyline {
            points: vec![(0.1, 0.1), (0.5, 1.0), (0.9, 1.9)],
            colour: BLACK,
            label: Some("a run".into()),
        }],
        markers: vec![Marker { at: (0.6, 1.2), colour: WHITE, label: "x0".into() }],
    };
    figure.render(&dir.join("heatmap"))?;
    for ext in ["png", "svg"] {
        let bytes = std::fs::metadata(dir.join(format!("heatmap.{ext}")))?.len();
        anyhow::ensure!(bytes > 0, "heatmap.{ext} is empty");
        println!("{}: {bytes} bytes", dir.join(format!("heatmap.{ext}")).display());
    }
    if given.is_none() {
        std::fs::remove_dir_all(&dir)?;
    }
    Ok(())
}
