//! report › canvas: the bitmap backend every PNG and GIF is drawn on — plotters'
//! `BitMapBackend` over an RGB buffer, except that text is laid out and rasterised here with
//! ab_glyph at sub-pixel positions, each glyph at its own bearing with kerning (plotters' own
//! ab_glyph text drops the bearings, so letters sit unevenly), in the embedded DejaVu Sans.

use std::sync::OnceLock;

use ab_glyph::{Font as _, FontRef, PxScale, ScaleFont as _, point};
use plotters::prelude::*;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
};

use super::FONT;

/// The embedded font, parsed once (`None` if it does not parse).
fn font() -> Option<&'static FontRef<'static>> {
    static PARSED: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    PARSED
        .get_or_init(|| FontRef::try_from_slice(FONT).ok())
        .as_ref()
}

/// An RGB buffer to draw on (3 bytes per pixel, rows top to bottom).
pub(crate) struct Canvas<'a> {
    inner: BitMapBackend<'a>,
}

impl<'a> Canvas<'a> {
    /// A canvas over `buffer` of `size` (`width × height × 3` bytes).
    pub(crate) fn new(buffer: &'a mut [u8], size: (u32, u32)) -> Canvas<'a> {
        Canvas {
            inner: BitMapBackend::with_buffer(buffer, size),
        }
    }
}

/// Glyph positions of `text` at `size` (plotters' meaning: the font's ascent-to-descent height
/// in pixels), with the pen starting at x = 0 on the baseline y = 0: the glyphs, the advance
/// width, the ascent and the descent (negative).
fn layout(font: &FontRef<'static>, size: f64, text: &str) -> (Vec<ab_glyph::Glyph>, f32, f32, f32) {
    let scaled = font.as_scaled(PxScale::from(size as f32));
    let mut caret = 0.0_f32;
    let mut previous = None;
    let mut glyphs = Vec::with_capacity(text.len());
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = previous {
            caret += scaled.kern(p, id);
        }
        glyphs.push(id.with_scale_and_position(scaled.scale(), point(caret, 0.0)));
        caret += scaled.h_advance(id);
        previous = Some(id);
    }
    (glyphs, caret, scaled.ascent(), scaled.descent())
}

fn font_error<E: std::error::Error + Send + Sync>() -> DrawingErrorKind<E> {
    DrawingErrorKind::FontError(Box::new(std::io::Error::other(
        "the embedded font does not parse",
    )))
}

type Error = <BitMapBackend<'static> as DrawingBackend>::ErrorType;

impl DrawingBackend for Canvas<'_> {
    type ErrorType = Error;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }

    /// Lines wider than a pixel are drawn segment by segment, each a filled quad, with a disc
    /// at every joint (round joins). plotters fills the whole path as one mitred polygon, whose
    /// miters shoot far past sharp turns, so a jagged series spilled over the axes and labels.
    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Error>> {
        let width = style.stroke_width();
        if width <= 1 || style.color().alpha == 0.0 {
            return self.inner.draw_path(path, style);
        }
        let points: Vec<BackendCoord> = path.into_iter().collect();
        let half = width as f64 / 2.0;
        let colour = style.color();
        for pair in points.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let (dx, dy) = ((b.0 - a.0) as f64, (b.1 - a.1) as f64);
            let length = dx.hypot(dy);
            if length == 0.0 {
                continue;
            }
            let (nx, ny) = (-dy / length * half, dx / length * half);
            let at = |p: BackendCoord, sign: f64| {
                (
                    (p.0 as f64 + sign * nx).round() as i32,
                    (p.1 as f64 + sign * ny).round() as i32,
                )
            };
            let quad = [at(a, 1.0), at(b, 1.0), at(b, -1.0), at(a, -1.0)];
            self.inner.fill_polygon(quad, &colour)?;
        }
        let radius = (half - 0.5).round().max(1.0) as u32;
        for &p in points.iter().skip(1).take(points.len().saturating_sub(2)) {
            self.inner.draw_circle(p, radius, &colour, true)?;
        }
        Ok(())
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.fill_polygon(vert, style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Error>> {
        let colour = style.color();
        if colour.alpha == 0.0 {
            return Ok(());
        }
        let font = font().ok_or_else(font_error)?;
        let (glyphs, width, ascent, descent) = layout(font, style.size(), text);
        // Offsets of the pen origin from the anchor, in the text's own (unrotated) frame.
        let dx = match style.anchor().h_pos {
            HPos::Left => 0.0,
            HPos::Center => -width / 2.0,
            HPos::Right => -width,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => ascent,
            VPos::Center => (ascent + descent) / 2.0,
            VPos::Bottom => descent,
        };
        let transform = style.transform();
        for glyph in glyphs {
            let Some(outline) = font.outline_glyph(glyph) else {
                continue;
            };
            let bounds = outline.px_bounds();
            let mut pixels = Vec::new();
            outline.draw(|x, y, coverage| {
                if coverage > 0.004 {
                    let gx = (bounds.min.x + x as f32 + dx).round() as i32;
                    let gy = (bounds.min.y + y as f32 + dy).round() as i32;
                    pixels.push((gx, gy, coverage));
                }
            });
            for (x, y, coverage) in pixels {
                let (x, y) = transform.transform(x, y);
                let ink = BackendColor {
                    alpha: colour.alpha * coverage.min(1.0) as f64,
                    rgb: colour.rgb,
                };
                self.inner.draw_pixel((pos.0 + x, pos.1 + y), ink)?;
            }
        }
        Ok(())
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), DrawingErrorKind<Error>> {
        let font = font().ok_or_else(font_error)?;
        let (_, width, ascent, descent) = layout(font, style.size(), text);
        Ok((width.ceil() as u32, (ascent - descent).ceil() as u32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{RgbImage, fonts, text_style};

    /// Columns that hold any dark pixel.
    fn inked_columns(img: &RgbImage) -> Vec<u32> {
        (0..img.width)
            .filter(|&x| (0..img.height).any(|y| img.pixel(x, y).is_some_and(|p| p[0] < 128)))
            .collect()
    }

    #[test]
    fn wide_jagged_lines_stay_beside_their_points() {
        // A jagged series, several points per pixel column as in a long run's Episode Q0:
        // plotters' mitred polygon reaches far above and below it.
        let mut img = RgbImage::white(200, 200);
        {
            let root = Canvas::new(&mut img.pixels, (200, 200)).into_drawing_area();
            let points: Vec<(i32, i32)> = (0..400)
                .map(|i: i32| (20 + i / 3, 80 + (i * 7919 % 41)))
                .collect();
            let red = RGBColor(255, 0, 0);
            let style = ShapeStyle::from(red).stroke_width(3);
            root.draw(&PathElement::new(points, style)).unwrap();
            root.present().unwrap();
        }
        let rows: Vec<u32> = (0..200)
            .filter(|&y| (0..200).any(|x| img.pixel(x, y) == Some([255, 0, 0])))
            .collect();
        // The points span rows 80..=120; a 3-pixel line adds at most 2 either side.
        assert!(rows[0] >= 78 && *rows.last().unwrap() <= 122, "{rows:?}");
        assert!(rows.len() >= 41, "{rows:?}");
        let columns: Vec<u32> = (0..200)
            .filter(|&x| (0..200).any(|y| img.pixel(x, y) == Some([255, 0, 0])))
            .collect();
        assert!(
            columns[0] >= 18 && *columns.last().unwrap() <= 155,
            "{columns:?}"
        );
    }

    #[test]
    fn text_is_drawn_where_its_anchor_says() {
        fonts().unwrap();
        let mut img = RgbImage::white(200, 60);
        {
            let root = Canvas::new(&mut img.pixels, (200, 60)).into_drawing_area();
            let style = text_style(24.0, BLACK, HPos::Center);
            root.draw(&Text::new("Loc 3", (100, 30), style)).unwrap();
            root.present().unwrap();
        }
        let cols = inked_columns(&img);
        let (first, last) = (cols[0], cols[cols.len() - 1]);
        // About 55 pixels wide, centred on x = 100 within a couple of pixels.
        assert!((40..80).contains(&(last - first)), "{first}..{last}");
        assert!(
            ((first + last) as i32 / 2 - 100).abs() <= 3,
            "{first}..{last}"
        );
        let rows: Vec<u32> = (0..60)
            .filter(|&y| (0..200).any(|x| img.pixel(x, y).is_some_and(|p| p[0] < 128)))
            .collect();
        let middle = (rows[0] + rows[rows.len() - 1]) as i32 / 2;
        assert!((middle - 30).abs() <= 4, "rows {rows:?}");
    }
}
