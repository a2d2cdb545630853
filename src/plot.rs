//! Plots people would rather look at than read: the trajectory of a run over the world's
//! walls and boxes, as SVG (plotters' SVG backend, no fonts needed).

use std::path::Path;

use plotters::prelude::*;

use crate::geom::Vec2;

/// Everything a trajectory plot shows, in world metres.
#[derive(Debug, Clone, Default)]
pub struct TrajectoryPlot {
    pub title: String,
    pub walls: Vec<(Vec2, Vec2)>,
    /// Box obstacles as closed polygons.
    pub boxes: Vec<Vec<Vec2>>,
    /// Paths, each drawn as one polyline (one per episode).
    pub paths: Vec<Vec<Vec2>>,
    /// Points to mark in red with a label (collisions, stops).
    pub events: Vec<(Vec2, String)>,
    /// Goal or start markers, drawn in green.
    pub marks: Vec<Vec2>,
}

impl TrajectoryPlot {
    fn bounds(&self) -> (f64, f64, f64, f64) {
        let mut b = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let mut add = |p: &Vec2| {
            b.0 = b.0.min(p.x);
            b.1 = b.1.max(p.x);
            b.2 = b.2.min(p.y);
            b.3 = b.3.max(p.y);
        };
        self.walls.iter().for_each(|(a, c)| {
            add(a);
            add(c)
        });
        self.boxes.iter().flatten().for_each(&mut add);
        self.paths.iter().flatten().for_each(&mut add);
        self.marks.iter().for_each(&mut add);
        if !b.0.is_finite() {
            return (-1.0, 1.0, -1.0, 1.0);
        }
        let pad = 0.5;
        (b.0 - pad, b.1 + pad, b.2 - pad, b.3 + pad)
    }

    /// Writes the plot as SVG, with equal scales on both axes.
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let (x0, x1, y0, y1) = self.bounds();
        let scale_px_per_m = (1000.0 / (x1 - x0))
            .min(800.0 / (y1 - y0))
            .clamp(10.0, 200.0);
        let w = ((x1 - x0) * scale_px_per_m) as u32 + 80;
        let h = ((y1 - y0) * scale_px_per_m) as u32 + 80;
        let root = SVGBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for b in &self.boxes {
            let pts: Vec<(f64, f64)> = b.iter().map(|p| (p.x, p.y)).collect();
            chart.draw_series(std::iter::once(Polygon::new(
                pts,
                RGBColor(180, 140, 90).filled(),
            )))?;
        }
        chart.draw_series(
            self.walls.iter().map(|(a, b)| {
                PathElement::new(vec![(a.x, a.y), (b.x, b.y)], BLACK.stroke_width(2))
            }),
        )?;
        let colours = [
            RGBColor(30, 90, 200),
            RGBColor(0, 150, 120),
            RGBColor(200, 100, 0),
            RGBColor(130, 60, 170),
        ];
        for (i, p) in self.paths.iter().enumerate() {
            let c = colours[i % colours.len()];
            chart.draw_series(LineSeries::new(
                p.iter().map(|q| (q.x, q.y)),
                c.stroke_width(2),
            ))?;
            if let Some(s) = p.first() {
                chart.draw_series(std::iter::once(Circle::new((s.x, s.y), 4, c.filled())))?;
            }
        }
        chart.draw_series(
            self.marks
                .iter()
                .map(|p| Circle::new((p.x, p.y), 5, GREEN.filled())),
        )?;
        for (p, label) in &self.events {
            chart.draw_series(std::iter::once(Cross::new(
                (p.x, p.y),
                6,
                RED.stroke_width(2),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                label.clone(),
                (p.x, p.y),
                ("sans-serif", 12).into_font().color(&RED),
            )))?;
        }
        root.present()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_contains_the_path_and_walls() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("t.svg");
        let plot = TrajectoryPlot {
            title: "test".into(),
            walls: vec![(Vec2::new(0.0, 0.0), Vec2::new(4.0, 0.0))],
            boxes: vec![vec![
                Vec2::new(1.0, 1.0),
                Vec2::new(2.0, 1.0),
                Vec2::new(2.0, 2.0),
            ]],
            paths: vec![vec![Vec2::new(0.5, 0.5), Vec2::new(3.0, 0.5)]],
            events: vec![(Vec2::new(3.0, 0.5), "stop".into())],
            marks: vec![],
        };
        plot.write_svg(&f).unwrap();
        let s = std::fs::read_to_string(&f).unwrap();
        assert!(
            s.starts_with("<svg")
                && s.contains("polyline")
                && s.contains("polygon")
                && s.contains("stop"),
            "{}",
            &s[..200.min(s.len())]
        );
    }
}
