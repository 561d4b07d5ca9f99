//! report › curves: a figure of small panels, each a few lines of a measure against a setting
//! (e.g. success against noise level, one line per policy), with an interval drawn as a bar at
//! every point — the robustness experiment's figure. Series keep their colour and marker across
//! panels by label, and one legend names them all.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::HPos;

use super::canvas::Canvas;
use super::{FAMILY, Format, ReportError, RgbImage, draw_error, fonts, series_colour, text_style};
use crate::run::write_atomic;

/// One point of a series: `y` at `x`, with its interval `lo..=hi` (equal to `y` when exact).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// The setting.
    pub x: f64,
    /// The value.
    pub y: f64,
    /// The interval's lower end.
    pub lo: f64,
    /// The interval's upper end.
    pub hi: f64,
}

/// A line of one panel.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Its legend label; series with the same label share a colour in every panel.
    pub label: String,
    /// Its points, in x order.
    pub points: Vec<Point>,
}

/// One panel.
#[derive(Clone, Debug, PartialEq)]
pub struct CurvePanel {
    /// Its caption.
    pub title: String,
    /// The x axis's name.
    pub x_label: String,
    /// The y axis's name.
    pub y_label: String,
    /// Its lines.
    pub series: Vec<Series>,
}

const PANEL_W: u32 = 360;
const PANEL_H: u32 = 300;
const TITLE_H: u32 = 44;
const LEGEND_ROW_H: u32 = 26;
/// The narrowest figure, so that the title fits above one or two panels.
const MIN_WIDTH: u32 = 1000;

/// Draws `panels` in rows of `columns` under `title`, with one legend of every series label,
/// to `out` (PNG or SVG by its extension).
pub fn draw_curves(
    title: &str,
    panels: &[CurvePanel],
    columns: usize,
    out: &Path,
) -> Result<(), ReportError> {
    let format = Format::of(out)?;
    fonts()?;
    let mut labels: Vec<&str> = Vec::new();
    for s in panels.iter().flat_map(|p| &p.series) {
        if !labels.contains(&s.label.as_str()) {
            labels.push(&s.label);
        }
    }
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let per_row = ((columns as u32 * PANEL_W).max(MIN_WIDTH) / 260).max(1) as usize;
    let legend_h = LEGEND_ROW_H * labels.len().div_ceil(per_row) as u32 + 8;
    let size = (
        (columns as u32 * PANEL_W).max(MIN_WIDTH),
        TITLE_H + legend_h + rows as u32 * PANEL_H,
    );
    let layout = Layout {
        title,
        panels,
        labels: &labels,
        columns,
        rows,
        per_row,
        legend_h,
    };
    let bytes = match format {
        Format::Png => {
            let mut img = RgbImage::white(size.0, size.1);
            {
                let root = Canvas::new(&mut img.pixels, size).into_drawing_area();
                layout.draw(&root).map_err(draw_error)?;
                root.present().map_err(draw_error)?;
            }
            img.to_png()?
        }
        Format::Svg => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
                layout.draw(&root).map_err(draw_error)?;
                root.present().map_err(draw_error)?;
            }
            svg.into_bytes()
        }
    };
    Ok(write_atomic(out, &bytes)?)
}

struct Layout<'a> {
    title: &'a str,
    panels: &'a [CurvePanel],
    labels: &'a [&'a str],
    columns: usize,
    rows: usize,
    per_row: usize,
    legend_h: u32,
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

impl Layout<'_> {
    fn colour(&self, label: &str) -> RGBColor {
        let k = self.labels.iter().position(|l| *l == label).unwrap_or(0);
        series_colour(k)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let width = root.dim_in_pixel().0 as i32;
        root.draw(&Text::new(
            self.title.to_string(),
            (width / 2, TITLE_H as i32 / 2),
            text_style(20.0, BLACK, HPos::Center),
        ))?;
        let cell = width / self.per_row as i32;
        for (k, label) in self.labels.iter().enumerate() {
            let (row, col) = (k / self.per_row, k % self.per_row);
            let x = col as i32 * cell + 20;
            let y = TITLE_H as i32 + row as i32 * LEGEND_ROW_H as i32 + LEGEND_ROW_H as i32 / 2;
            let c = self.colour(label);
            root.draw(&PathElement::new(
                vec![(x, y), (x + 30, y)],
                c.stroke_width(3),
            ))?;
            root.draw(&Circle::new((x + 15, y), 4, c.filled()))?;
            root.draw(&Text::new(
                label.to_string(),
                (x + 38, y),
                text_style(15.0, BLACK, HPos::Left),
            ))?;
        }
        let (_, body) = root.split_vertically(TITLE_H + self.legend_h);
        let cells = body.split_evenly((self.rows, self.columns));
        for (area, panel) in cells.iter().zip(self.panels) {
            self.draw_panel(area, panel)?;
        }
        Ok(())
    }

    fn draw_panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        panel: &CurvePanel,
    ) -> DrawResult<DB> {
        let points = || panel.series.iter().flat_map(|s| &s.points);
        let finite = |v: f64| v.is_finite();
        let range = |values: Vec<f64>| {
            let lo = values
                .iter()
                .copied()
                .filter(|v| finite(*v))
                .fold(f64::INFINITY, f64::min);
            let hi = values
                .iter()
                .copied()
                .filter(|v| finite(*v))
                .fold(f64::NEG_INFINITY, f64::max);
            if !lo.is_finite() {
                (0.0, 1.0)
            } else if hi - lo < 1e-9 {
                (lo - 0.5, hi + 0.5)
            } else {
                let pad = 0.06 * (hi - lo);
                (lo - pad, hi + pad)
            }
        };
        let (x0, x1) = range(points().map(|p| p.x).collect());
        let (y0, y1) = range(points().flat_map(|p| [p.y, p.lo, p.hi]).collect());
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FAMILY, 17))
            .margin(8)
            .margin_right(16)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .x_labels(6)
            .y_labels(6)
            .label_style((FAMILY, 12))
            .axis_desc_style((FAMILY, 13))
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()?;
        for s in &panel.series {
            let c = self.colour(&s.label);
            let ok: Vec<&Point> = s
                .points
                .iter()
                .filter(|p| finite(p.x) && finite(p.y))
                .collect();
            chart.draw_series(LineSeries::new(
                ok.iter().map(|p| (p.x, p.y)),
                c.stroke_width(2),
            ))?;
            chart.draw_series(ok.iter().map(|p| Circle::new((p.x, p.y), 3, c.filled())))?;
            for p in ok
                .iter()
                .filter(|p| finite(p.lo) && finite(p.hi) && p.hi > p.lo)
            {
                let w = 0.012 * (x1 - x0);
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(p.x, p.lo), (p.x, p.hi)],
                    c.stroke_width(1),
                )))?;
                for y in [p.lo, p.hi] {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(p.x - w, y), (p.x + w, y)],
                        c.stroke_width(1),
                    )))?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A two-panel figure is written in both formats; its size follows the layout (two panels
    /// side by side, widened to the narrowest figure; one legend row for two labels), and the
    /// lines are drawn in their colours.
    #[test]
    fn curves_are_drawn_in_both_formats() {
        let dir = std::env::temp_dir().join(format!("pickplace-curves-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let series = |label: &str, y: f64| Series {
            label: label.into(),
            points: (0..5)
                .map(|i| Point {
                    x: i as f64 * 0.1,
                    y: y - i as f64,
                    lo: y - i as f64 - 0.3,
                    hi: y - i as f64 + 0.3,
                })
                .collect(),
        };
        let panel = |t: &str| CurvePanel {
            title: t.into(),
            x_label: "level".into(),
            y_label: "success".into(),
            series: vec![series("a", 10.0), series("b", 5.0)],
        };
        let panels = [panel("grasp"), panel("slip")];
        let png = dir.join("c.png");
        draw_curves("figure", &panels, 2, &png).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let reader = decoder.read_info().unwrap();
        let info = reader.info();
        assert_eq!(
            (info.width, info.height),
            (MIN_WIDTH, TITLE_H + LEGEND_ROW_H + 8 + PANEL_H)
        );
        let svg = dir.join("c.svg");
        draw_curves("figure", &panels, 2, &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.contains("#1F77B4") || text.contains("rgb(31,119,180)"),
            "colour a"
        );
        assert!(draw_curves("figure", &panels, 2, &dir.join("c.gif")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
