//! report: the fifth stage of the flow (env → replay → learner → train/eval → report → cli) —
//! pictures: the lesson's `plot(env)` figure of a state ([`frame`]), an animated GIF of an
//! episode ([`gif`]) and MATLAB's training monitor drawn from run folders ([`plot`]).
//!
//! Everything is rendered in memory (an RGB buffer, or an SVG string) and written atomically.
//! Text is drawn with the DejaVu Sans font embedded in the binary, so no system font (nor
//! fontconfig) is needed at run time.

mod canvas;
pub mod curves;
pub mod frame;
pub mod gif;
pub mod plot;

use std::path::Path;
use std::sync::OnceLock;

use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{Color as _, FontStyle, IntoFont as _, RGBColor, TextStyle};

use crate::error::{EnvError, WriteError};
use crate::records::RecordError;

pub use frame::{draw_frame, frame_size, frame_svg, render_captioned_frame, render_frame};
pub use gif::{episode_captions, write_captioned_gif, write_episode_gif};
pub use plot::{RunPlots, XAxis, plot_runs, write_run_plots};

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("cannot draw the state: {0}")]
    State(#[from] EnvError),

    #[error("output file {path} has extension {extension:?}: expected {expected}")]
    Extension {
        path: String,
        extension: String,
        expected: &'static str,
    },

    #[error("frames per second = {got} is invalid: expected a number from 0.01 to 50")]
    Fps { got: f64 },

    #[error("an episode GIF needs at least one frame (the start state), got none")]
    NoFrames,

    #[error("{captions} captions for {frames} frames: expected one caption per frame")]
    Captions { frames: usize, captions: usize },

    #[error("{what} = {got} pixels is too large: expected at most {max}")]
    TooLarge {
        what: &'static str,
        got: u64,
        max: u64,
    },

    #[error("no run folders given: expected at least one")]
    NoRuns,

    #[error("run folder {path} does not exist or is not a folder")]
    NotARunFolder { path: String },

    #[error("{detail}")]
    RunFormat { detail: String },

    #[error(transparent)]
    Records(#[from] RecordError),

    #[error("{path} is not a readable config: {detail}")]
    Config { path: String, detail: String },

    #[error("the embedded font assets/fonts/DejaVuSans.ttf could not be loaded")]
    Font,

    #[error("drawing failed: {0}")]
    Draw(String),

    #[error("cannot encode {format}: {detail}")]
    Encode {
        format: &'static str,
        detail: String,
    },

    #[error(transparent)]
    Write(#[from] WriteError),
}

/// The font every picture's text is drawn with (DejaVu Sans, Bitstream Vera licence in
/// `assets/fonts/DejaVuSans-LICENSE.txt`).
pub(crate) const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The font family name pictures ask for.
pub(crate) const FAMILY: &str = "sans-serif";

/// Registers the embedded font with plotters (once per process); every drawing calls it first.
pub(crate) fn fonts() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(ReportError::Font) }
}

/// An output format chosen by a file's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Format {
    Png,
    Svg,
}

impl Format {
    /// The format of `path` (`.png` or `.svg`, any case).
    pub(crate) fn of(path: &Path) -> Result<Format, ReportError> {
        let extension = path
            .extension()
            .map(|e| e.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        match extension.as_str() {
            "png" => Ok(Format::Png),
            "svg" => Ok(Format::Svg),
            _ => Err(ReportError::Extension {
                path: path.display().to_string(),
                extension,
                expected: ".png or .svg",
            }),
        }
    }
}

/// An RGB picture in memory, 3 bytes per pixel, rows top to bottom.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width × height × 3` bytes.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    /// A white picture of `width × height`.
    pub(crate) fn white(width: u32, height: u32) -> RgbImage {
        RgbImage {
            width,
            height,
            pixels: vec![255; width as usize * height as usize * 3],
        }
    }

    /// The colour at (x, y), if inside.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]])
    }

    /// The picture as PNG bytes.
    pub fn to_png(&self) -> Result<Vec<u8>, ReportError> {
        let fail = |e: png::EncodingError| ReportError::Encode {
            format: "PNG",
            detail: e.to_string(),
        };
        let mut bytes = Vec::new();
        let mut encoder = png::Encoder::new(&mut bytes, self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(fail)?;
        writer.write_image_data(&self.pixels).map_err(fail)?;
        writer.finish().map_err(fail)?;
        Ok(bytes)
    }
}

/// Largest picture side in pixels (GIF stores sizes as 16 bits).
pub(crate) const MAX_SIDE: u32 = 30_000;

/// Series colours (matplotlib's tab10), shared by the training plots and the curve figures.
const SERIES_COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The colour of the `k`-th series (tab10, cycling).
pub(crate) fn series_colour(k: usize) -> RGBColor {
    SERIES_COLOURS[k % SERIES_COLOURS.len()]
}

/// DejaVu Sans at `size` in `colour`, anchored at its vertical centre and at `h`.
pub(crate) fn text_style(size: f64, colour: RGBColor, h: HPos) -> TextStyle<'static> {
    TextStyle {
        font: (FAMILY, size).into_font(),
        color: colour.to_backend_color(),
        pos: Pos::new(h, VPos::Center),
    }
}

/// Turns a plotters drawing error into a [`ReportError`].
pub(crate) fn draw_error(e: impl std::fmt::Display) -> ReportError {
    ReportError::Draw(e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_follow_the_extension() {
        assert_eq!(Format::of(Path::new("a/b.PNG")).unwrap(), Format::Png);
        assert_eq!(Format::of(Path::new("b.svg")).unwrap(), Format::Svg);
        let e = Format::of(Path::new("b.jpg")).unwrap_err().to_string();
        assert!(e.contains("\"jpg\"") && e.contains(".png or .svg"), "{e}");
        let e = Format::of(Path::new("noext")).unwrap_err().to_string();
        assert!(e.contains("\"\""), "{e}");
    }

    #[test]
    fn the_embedded_font_loads() {
        fonts().unwrap();
        fonts().unwrap();
    }

    #[test]
    fn png_round_trips() {
        let mut img = RgbImage::white(3, 2);
        img.pixels[3..6].copy_from_slice(&[10, 20, 30]);
        let bytes = img.to_png().unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (3, 2));
        assert_eq!(&buf[..9], &[255, 255, 255, 10, 20, 30, 255, 255, 255]);
    }
}
