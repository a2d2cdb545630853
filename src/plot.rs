//! Plots people would rather look at than read, as SVG (plotters' SVG backend, no fonts
//! needed): the trajectory of a run over the world's walls and boxes, a learned 2-D
//! dynamical system (its BIC curve beside stream lines of the field over the demonstrations),
//! a learned behavior (its command over the inputs' plane, reproductions of demonstrations)
//! and the scree plot of a PCA (explained variance per component and cumulative); for
//! classifiers a curve plot (OOB error, CV error over chained inputs), bars (importance), a
//! class-coloured scatter (the first two principal components) and a confusion matrix; box
//! plots of several measures per group (demonstration quality per teaching mode).

use std::path::Path;

use plotters::prelude::*;

use crate::geom::Vec2;

/// Colours of successive curves (demonstrations, paths).
const SERIES_COLOURS: [RGBColor; 4] = [
    RGBColor(30, 90, 200),
    RGBColor(0, 150, 120),
    RGBColor(200, 100, 0),
    RGBColor(130, 60, 170),
];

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
        let colours = SERIES_COLOURS;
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

/// A learned 2-D dynamical system: the BIC curve of the K sweep (left) and stream lines of
/// the field with the demonstrations overlaid (right), in data units.
#[derive(Debug, Clone, Default)]
pub struct DsPlot {
    pub title: String,
    /// Axis names of the state plane (the model's state columns).
    pub x_name: String,
    pub y_name: String,
    /// (K, BIC) for every K tried.
    pub bic: Vec<(usize, f64)>,
    /// The chosen K, marked on the curve.
    pub chosen: usize,
    /// Demonstrations, one polyline each.
    pub demos: Vec<Vec<(f64, f64)>>,
    /// Integral curves of the learned field, one polyline each, seed first.
    pub streams: Vec<Vec<(f64, f64)>>,
    pub attractor: (f64, f64),
    /// The plane shown, (x0, x1, y0, y1).
    pub bounds: (f64, f64, f64, f64),
}

impl DsPlot {
    /// Writes both panels side by side.
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (1200, 560)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(&self.title, ("sans-serif", 18))?;
        let (left, right) = root.split_horizontally(460);
        // BIC panel.
        let k_max = self.bic.iter().map(|p| p.0).max().unwrap_or(1);
        let (lo, hi) = self
            .bic
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
        let (lo, hi) = if lo.is_finite() && hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (lo - 1.0, lo + 1.0)
        };
        let mut chart = ChartBuilder::on(&left)
            .caption("BIC = -2 ln L + ln(N) p", ("sans-serif", 14))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(0.5..k_max as f64 + 0.5, lo..hi)?;
        chart
            .configure_mesh()
            .x_desc("K (components)")
            .y_desc("BIC")
            .x_labels(k_max.min(10))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let blue = RGBColor(30, 90, 200);
        chart.draw_series(LineSeries::new(
            self.bic.iter().map(|&(k, b)| (k as f64, b)),
            blue.stroke_width(2),
        ))?;
        chart.draw_series(
            self.bic
                .iter()
                .map(|&(k, b)| Circle::new((k as f64, b), 3, blue.filled())),
        )?;
        if let Some(&(k, b)) = self.bic.iter().find(|p| p.0 == self.chosen) {
            chart.draw_series(std::iter::once(Circle::new(
                (k as f64, b),
                7,
                RED.stroke_width(2),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("K = {k}"),
                (k as f64, b),
                ("sans-serif", 13).into_font().color(&RED),
            )))?;
        }
        // Field panel.
        let (x0, x1, y0, y1) = self.bounds;
        let mut chart = ChartBuilder::on(&right)
            .caption(
                "stream lines of the learned field (grey), demonstrations (colour)",
                ("sans-serif", 14),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(self.x_name.as_str())
            .y_desc(self.y_name.as_str())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let grey = RGBColor(150, 150, 150);
        for s in &self.streams {
            chart.draw_series(LineSeries::new(s.iter().cloned(), grey.stroke_width(1)))?;
            if let Some(&p) = s.first() {
                chart.draw_series(std::iter::once(Circle::new(p, 2, grey.filled())))?;
            }
        }
        let colours = SERIES_COLOURS;
        for (i, d) in self.demos.iter().enumerate() {
            let c = colours[i % colours.len()];
            chart.draw_series(LineSeries::new(d.iter().cloned(), c.stroke_width(2)))?;
        }
        chart.draw_series(std::iter::once(Cross::new(
            self.attractor,
            7,
            RED.stroke_width(3),
        )))?;
        root.present()?;
        Ok(())
    }
}

/// The scree plot of a PCA: the fraction of variance each component explains (bars) and
/// the cumulative fraction (line), components numbered from 1.
#[derive(Debug, Clone, Default)]
pub struct ScreePlot {
    pub title: String,
    /// Explained-variance ratios, strongest component first.
    pub explained: Vec<f64>,
}

impl ScreePlot {
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let k = self.explained.len().max(1);
        let root = SVGBackend::new(path, (800, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.5..k as f64 + 0.5, 0.0..1.0)?;
        chart
            .configure_mesh()
            .x_desc("component")
            .y_desc("fraction of variance")
            .x_labels(k.min(20))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let blue = RGBColor(30, 90, 200);
        chart.draw_series(self.explained.iter().enumerate().map(|(i, &r)| {
            let x = (i + 1) as f64;
            Rectangle::new([(x - 0.35, 0.0), (x + 0.35, r)], blue.mix(0.6).filled())
        }))?;
        let mut cumulative = 0.0;
        let line: Vec<(f64, f64)> = self
            .explained
            .iter()
            .enumerate()
            .map(|(i, &r)| {
                cumulative += r;
                ((i + 1) as f64, cumulative)
            })
            .collect();
        let orange = RGBColor(200, 100, 0);
        chart.draw_series(LineSeries::new(
            line.iter().cloned(),
            orange.stroke_width(2),
        ))?;
        chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, orange.filled())))?;
        root.present()?;
        Ok(())
    }
}

/// Curves over a common x axis (OOB error over trees, CV error over inputs).
#[derive(Debug, Clone, Default)]
pub struct CurvePlot {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub series: Vec<(String, Vec<(f64, f64)>)>,
}

impl CurvePlot {
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let pts = self.series.iter().flat_map(|s| s.1.iter());
        // The y axis starts at 0 unless a curve goes below it (the Q-values of a sparse
        // reward are negative).
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64, 0.0f64);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() || x1 <= x0 {
            (x0, x1) = (0.0, 1.0);
        }
        let y0 = if y0 < 0.0 { y0 * 1.1 } else { 0.0 };
        let y1 = if y1 > 0.0 {
            y1 * 1.1
        } else if y0 < 0.0 {
            0.0
        } else {
            1.0
        };
        let root = SVGBackend::new(path, (800, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(self.x_desc.as_str())
            .y_desc(self.y_desc.as_str())
            .draw()?;
        for (i, (name, pts)) in self.series.iter().enumerate() {
            let c = SERIES_COLOURS[i % SERIES_COLOURS.len()];
            chart
                .draw_series(LineSeries::new(pts.iter().cloned(), c.stroke_width(2)))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
                });
        }
        if self.series.len() > 1 || self.series.first().is_some_and(|s| !s.0.is_empty()) {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
        root.present()?;
        Ok(())
    }
}

/// Labelled horizontal bars (importance of each input), largest first.
#[derive(Debug, Clone, Default)]
pub struct BarPlot {
    pub title: String,
    pub x_desc: String,
    pub bars: Vec<(String, f64)>,
}

impl BarPlot {
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let mut bars = self.bars.clone();
        bars.sort_by(|a, b| b.1.total_cmp(&a.1));
        let n = bars.len().max(1);
        let hi = bars.iter().map(|b| b.1).fold(0.0f64, f64::max).max(1e-9) * 1.1;
        let lo = bars.iter().map(|b| b.1).fold(0.0f64, f64::min);
        let root = SVGBackend::new(path, (900, (60 + 18 * n) as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let (left, right) = root.split_horizontally(300);
        let mut chart = ChartBuilder::on(&right)
            .caption(&self.title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .build_cartesian_2d(lo..hi, 0.0..n as f64)?;
        chart
            .configure_mesh()
            .x_desc(self.x_desc.as_str())
            .disable_y_mesh()
            .draw()?;
        let blue = RGBColor(30, 90, 200);
        chart.draw_series(bars.iter().enumerate().map(|(i, b)| {
            let y = (n - 1 - i) as f64;
            Rectangle::new([(0.0, y + 0.15), (b.1, y + 0.85)], blue.mix(0.7).filled())
        }))?;
        // The names at the left, one a bar (the chart's plot area starts 10 + 26 px down).
        let plot_h = (60 + 18 * n) as f64 - 10.0 - 26.0 - 30.0 - 10.0;
        for (i, b) in bars.iter().enumerate() {
            let y = 36.0 + plot_h * (i as f64 + 0.5) / n as f64;
            left.draw(&Text::new(
                b.0.clone(),
                (8, y as i32 - 6),
                ("sans-serif", 12),
            ))?;
        }
        root.present()?;
        Ok(())
    }
}

/// Points coloured by class (the first two principal components of the scenario data).
#[derive(Debug, Clone, Default)]
pub struct ScatterPlot {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub class_names: Vec<String>,
    /// (x, y, class index).
    pub points: Vec<(f64, f64, usize)>,
}

impl ScatterPlot {
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y, _) in &self.points {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !(x1 > x0 && y1 > y0) {
            (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
        }
        let root = SVGBackend::new(path, (800, 640)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(self.x_desc.as_str())
            .y_desc(self.y_desc.as_str())
            .draw()?;
        for (c, name) in self.class_names.iter().enumerate() {
            let colour = SERIES_COLOURS[c % SERIES_COLOURS.len()];
            chart
                .draw_series(
                    self.points
                        .iter()
                        .filter(|p| p.2 == c)
                        .map(|p| Circle::new((p.0, p.1), 2, colour.mix(0.6).filled())),
                )?
                .label(name.as_str())
                .legend(move |(x, y)| Circle::new((x + 8, y), 4, colour.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    }
}

/// A confusion matrix (rows: true class, columns: predicted) with counts in the cells,
/// shaded by the fraction of the row.
#[derive(Debug, Clone, Default)]
pub struct ConfusionPlot {
    pub title: String,
    pub class_names: Vec<String>,
    pub counts: Vec<Vec<usize>>,
}

impl ConfusionPlot {
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let k = self.class_names.len().max(1);
        let cell = 110i32;
        let (ox, oy) = (130i32, 70i32);
        let size = (ox + cell * k as i32 + 20, oy + cell * k as i32 + 40);
        let root = SVGBackend::new(path, (size.0 as u32, size.1 as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        root.draw(&Text::new(self.title.clone(), (10, 10), ("sans-serif", 16)))?;
        root.draw(&Text::new("predicted →", (ox, oy - 40), ("sans-serif", 13)))?;
        root.draw(&Text::new("true ↓", (10, oy - 20), ("sans-serif", 13)))?;
        for (j, name) in self.class_names.iter().enumerate() {
            root.draw(&Text::new(
                name.clone(),
                (ox + cell * j as i32 + 10, oy - 18),
                ("sans-serif", 13),
            ))?;
            root.draw(&Text::new(
                name.clone(),
                (10, oy + cell * j as i32 + cell / 2),
                ("sans-serif", 13),
            ))?;
        }
        for (i, row) in self.counts.iter().enumerate() {
            let total: usize = row.iter().sum();
            for (j, &c) in row.iter().enumerate() {
                let f = if total > 0 {
                    c as f64 / total as f64
                } else {
                    0.0
                };
                let shade = RGBColor((255.0 - 200.0 * f) as u8, (255.0 - 140.0 * f) as u8, 255);
                let (x, y) = (ox + cell * j as i32, oy + cell * i as i32);
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell - 2, y + cell - 2)],
                    shade.filled(),
                ))?;
                root.draw(&Text::new(
                    format!("{c}"),
                    (x + 30, y + cell / 2 - 8),
                    ("sans-serif", 18),
                ))?;
            }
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

    #[test]
    fn ds_svg_has_both_panels() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("ds.svg");
        let plot = DsPlot {
            title: "ds".into(),
            x_name: "px".into(),
            y_name: "py".into(),
            bic: vec![(1, 10.0), (2, 5.0), (3, 7.0)],
            chosen: 2,
            demos: vec![vec![(1.0, 1.0), (0.5, 0.2), (0.0, 0.0)]],
            streams: vec![vec![(-1.0, 1.0), (-0.5, 0.4), (0.0, 0.0)]],
            attractor: (0.0, 0.0),
            bounds: (-1.5, 1.5, -1.5, 1.5),
        };
        plot.write_svg(&f).unwrap();
        let s = std::fs::read_to_string(&f).unwrap();
        assert!(s.starts_with("<svg") && s.contains("K = 2") && s.contains("px"));
        // BIC curve, one demo and one stream line.
        assert!(s.matches("<polyline").count() >= 3, "{s}");
    }
}

/// A learned behavior: its command u over the plane of its two visual inputs as a colour
/// field (blue negative, white zero, red positive, scaled to the largest |u| shown) with
/// the demonstrated ticks dotted over it (left), and reproductions: the demonstrated u of
/// a few demonstrations against the model's u from the same features, over time (right).
#[derive(Debug, Clone, Default)]
pub struct BehaviorPlot {
    pub title: String,
    pub x_name: String,
    pub y_name: String,
    pub u_name: String,
    /// (x0, x1, y0, y1) of the field.
    pub bounds: (f64, f64, f64, f64),
    /// Row-major `cells × cells` values of u, row 0 at y0.
    pub field: Vec<f64>,
    pub cells: usize,
    /// Demonstrated (f₁, f₂).
    pub points: Vec<(f64, f64)>,
    /// Per reproduced demonstration: (t, demonstrated u, model u).
    pub reproductions: Vec<Vec<(f64, f64, f64)>>,
}

impl BehaviorPlot {
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (1200, 560)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(&self.title, ("sans-serif", 18))?;
        let (left, right) = root.split_horizontally(560);
        let (x0, x1, y0, y1) = self.bounds;
        let mut chart = ChartBuilder::on(&left)
            .caption(
                format!(
                    "{} over the inputs (red > 0, blue < 0); dots: demonstrations",
                    self.u_name
                ),
                ("sans-serif", 13),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(self.x_name.as_str())
            .y_desc(self.y_name.as_str())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let scale = self
            .field
            .iter()
            .fold(
                0.0f64,
                |m, v| if v.is_finite() { m.max(v.abs()) } else { m },
            )
            .max(1e-12);
        let n = self.cells.max(1);
        let (dx, dy) = ((x1 - x0) / n as f64, (y1 - y0) / n as f64);
        chart.draw_series(self.field.iter().enumerate().map(|(i, &u)| {
            let (r, c) = (i / n, i % n);
            let a = (u / scale).clamp(-1.0, 1.0);
            let fade = |x: f64| (255.0 * (1.0 - x.abs())) as u8;
            let colour = if a >= 0.0 {
                RGBColor(255, fade(a), fade(a))
            } else {
                RGBColor(fade(a), fade(a), 255)
            };
            let (cx, cy) = (x0 + c as f64 * dx, y0 + r as f64 * dy);
            Rectangle::new([(cx, cy), (cx + dx, cy + dy)], colour.filled())
        }))?;
        let dots = RGBColor(40, 40, 40).mix(0.5);
        chart.draw_series(
            self.points
                .iter()
                .filter(|p| (x0..=x1).contains(&p.0) && (y0..=y1).contains(&p.1))
                .map(|&p| Circle::new(p, 1, dots.filled())),
        )?;

        let t_max = self
            .reproductions
            .iter()
            .flatten()
            .fold(1e-9f64, |m, p| m.max(p.0));
        let u_abs = self
            .reproductions
            .iter()
            .flatten()
            .fold(1e-9f64, |m, p| m.max(p.1.abs()).max(p.2.abs()));
        let mut chart = ChartBuilder::on(&right)
            .caption(
                "reproductions: demonstrated (solid) and model (dashed) command",
                ("sans-serif", 13),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..t_max, -1.05 * u_abs..1.05 * u_abs)?;
        chart
            .configure_mesh()
            .x_desc("t (s) from the demonstration's start")
            .y_desc(self.u_name.as_str())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let colours = SERIES_COLOURS;
        for (i, r) in self.reproductions.iter().enumerate() {
            let c = colours[i % colours.len()];
            chart.draw_series(LineSeries::new(
                r.iter().map(|p| (p.0, p.1)),
                c.stroke_width(2),
            ))?;
            chart.draw_series(DashedLineSeries::new(
                r.iter().map(|p| (p.0, p.2)),
                4,
                3,
                c.stroke_width(1),
            ))?;
        }
        root.present()?;
        Ok(())
    }
}

/// The five numbers of a box plot: quartiles by linear interpolation between order
/// statistics (the default of R and numpy), whiskers at the most extreme values within
/// 1.5 IQR of the box, and the values beyond them.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxStats {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub whisker_lo: f64,
    pub whisker_hi: f64,
    pub outliers: Vec<f64>,
}

impl BoxStats {
    /// `None` for no finite value.
    pub fn of(values: &[f64]) -> Option<Self> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let quantile = |q: f64| {
            let h = q * (v.len() - 1) as f64;
            let (i, f) = (h.floor() as usize, h - h.floor());
            v[i] + f * (v[(i + 1).min(v.len() - 1)] - v[i])
        };
        let (q1, median, q3) = (quantile(0.25), quantile(0.5), quantile(0.75));
        let reach = 1.5 * (q3 - q1);
        let inside = |x: &&f64| **x >= q1 - reach && **x <= q3 + reach;
        Some(Self {
            q1,
            median,
            q3,
            whisker_lo: *v.iter().find(inside).unwrap_or(&q1),
            whisker_hi: *v.iter().rev().find(inside).unwrap_or(&q3),
            outliers: v.iter().copied().filter(|x| !inside(&x)).collect(),
        })
    }
}

/// Box plots of several measures side by side, one box per group in each (the thesis's
/// Figs. 4.9–4.11: demonstration quality per teaching mode).
#[derive(Debug, Clone, Default)]
pub struct BoxPlot {
    pub title: String,
    pub groups: Vec<String>,
    /// (measure name, per group its values).
    pub measures: Vec<(String, Vec<Vec<f64>>)>,
}

impl BoxPlot {
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        let cols = 3usize;
        let rows = self.measures.len().div_ceil(cols).max(1);
        let root = SVGBackend::new(path, (1050, 40 + 300 * rows as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(&self.title, ("sans-serif", 18))?;
        let panels = root.split_evenly((rows, cols));
        let n = self.groups.len().max(1);
        for ((name, per_group), panel) in self.measures.iter().zip(panels.iter()) {
            let stats: Vec<Option<BoxStats>> = per_group.iter().map(|v| BoxStats::of(v)).collect();
            let all = per_group
                .iter()
                .flatten()
                .copied()
                .filter(|x| x.is_finite());
            let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
            let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
            let pad = ((hi - lo) * 0.08).max(1e-9);
            let groups = self.groups.clone();
            let mut chart = ChartBuilder::on(panel)
                .caption(name, ("sans-serif", 14))
                .margin(12)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(-0.5..n as f64 - 0.5, lo - pad..hi + pad)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(n)
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 1e-6 && i >= 0.0 {
                        groups.get(i as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .draw()?;
            for (i, s) in stats.iter().enumerate() {
                let Some(s) = s else { continue };
                let x = i as f64;
                let colour = SERIES_COLOURS[i % SERIES_COLOURS.len()];
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.25, s.q1), (x + 0.25, s.q3)],
                    colour.mix(0.35).filled(),
                )))?;
                let line = |a: (f64, f64), b: (f64, f64)| PathElement::new(vec![a, b], colour);
                chart.draw_series([
                    line((x - 0.25, s.median), (x + 0.25, s.median)),
                    line((x, s.q3), (x, s.whisker_hi)),
                    line((x, s.q1), (x, s.whisker_lo)),
                    line((x - 0.12, s.whisker_hi), (x + 0.12, s.whisker_hi)),
                    line((x - 0.12, s.whisker_lo), (x + 0.12, s.whisker_lo)),
                ])?;
                chart.draw_series(
                    s.outliers
                        .iter()
                        .map(|&y| Circle::new((x, y), 3, colour.stroke_width(1))),
                )?;
            }
        }
        root.present()?;
        Ok(())
    }
}

#[cfg(test)]
mod box_tests {
    use super::BoxStats;

    #[test]
    fn box_numbers_are_the_interpolated_quartiles_and_the_whiskers_stop_at_1_5_iqr() {
        // 1..=8 and 30: h = q·8 → q1 at 2 → 3, median at 4 → 5, q3 at 6 → 7; IQR 4, so
        // the whiskers reach 1 and 8 and 30 (> 7 + 6) is an outlier.
        let s = BoxStats::of(&[30.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]).unwrap();
        assert_eq!((s.q1, s.median, s.q3), (3.0, 5.0, 7.0));
        assert_eq!((s.whisker_lo, s.whisker_hi), (1.0, 8.0));
        assert_eq!(s.outliers, vec![30.0]);
        // Between order statistics: [1, 2, 3, 4] has q1 at h = 0.75 → 1.75.
        let s = BoxStats::of(&[4.0, 3.0, 2.0, 1.0]).unwrap();
        assert!((s.q1 - 1.75).abs() < 1e-12 && (s.median - 2.5).abs() < 1e-12);
        assert!((s.q3 - 3.25).abs() < 1e-12 && s.outliers.is_empty());
        assert_eq!(BoxStats::of(&[f64::NAN]), None);
    }
}
