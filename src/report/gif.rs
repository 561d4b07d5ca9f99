//! report › gif: an episode as an animated GIF — one [`frame`](super::frame) per state (the
//! start, then one per step), looping forever. Colours are mapped onto one fixed palette: the
//! figure's few colours and their blends with white and black, which is all antialiasing makes.

use std::collections::HashMap;
use std::path::Path;

use gif::{Encoder, Frame, Repeat};

use plotters::style::RGBColor;

use super::frame::{COMPLETED_GREEN, CYCLE, frame_size, render_captioned_frame};
use super::{ReportError, RgbImage};
use crate::env::{State, Task};
use crate::run::write_atomic;

/// The global palette: white to each of the figure's colours in 16 steps, and each colour to
/// black in 8 (≤ 256 entries, `[r, g, b, …]`).
fn palette() -> Vec<[u8; 3]> {
    let rgb = |c: RGBColor| [c.0, c.1, c.2];
    let mut colours: Vec<[u8; 3]> = vec![[0, 0, 0], rgb(COMPLETED_GREEN)];
    colours.extend(CYCLE.iter().map(|&c| rgb(c)));
    let mix = |a: [u8; 3], b: [u8; 3], t: f64| -> [u8; 3] {
        std::array::from_fn(|k| (a[k] as f64 * (1.0 - t) + b[k] as f64 * t).round() as u8)
    };
    let mut out = vec![[255, 255, 255]];
    for &c in &colours {
        out.extend((0..15).map(|j| mix(c, [255; 3], j as f64 / 15.0)));
        if c != [0, 0, 0] {
            out.extend((1..8).map(|j| mix(c, [0; 3], j as f64 / 8.0)));
        }
    }
    out
}

/// Maps each pixel to its nearest palette entry (squared RGB distance), remembering answers.
fn quantise(img: &RgbImage, palette: &[[u8; 3]], cache: &mut HashMap<[u8; 3], u8>) -> Vec<u8> {
    img.pixels
        .chunks_exact(3)
        .map(|p| {
            let c = [p[0], p[1], p[2]];
            *cache.entry(c).or_insert_with(|| {
                let distance = |q: &[u8; 3]| -> i32 {
                    (0..3).map(|k| (c[k] as i32 - q[k] as i32).pow(2)).sum()
                };
                (0..palette.len())
                    .min_by_key(|&i| distance(&palette[i]))
                    .unwrap_or(0) as u8
            })
        })
        .collect()
}

/// A caption per frame of `frames` (as [`write_episode_gif`] takes them): "Episode k · step
/// t/T", where an episode begins at each start state (a frame without a reward) and T is the
/// number of steps it has.
pub fn episode_captions(frames: &[(State, Option<f64>)]) -> Vec<String> {
    let mut captions = Vec::with_capacity(frames.len());
    let mut start = 0;
    let mut episode = 0;
    while start < frames.len() {
        let end = (start + 1..frames.len())
            .find(|&i| frames[i].1.is_none())
            .unwrap_or(frames.len());
        episode += 1;
        let steps = frames[start..end].iter().filter(|f| f.1.is_some()).count();
        let mut t = 0;
        for frame in &frames[start..end] {
            t += frame.1.is_some() as usize;
            captions.push(format!("Episode {episode} · step {t}/{steps}"));
        }
        start = end;
    }
    captions
}

/// Writes an episode to `path` as an animated GIF that loops forever: one frame per entry of
/// `frames` (the start state with `None`, then each step's state and reward, so a T-step
/// episode has T + 1 frames; several episodes may follow one another), each shown for
/// 1/`fps` seconds (`fps` from 0.01 to 50: GIF delays are whole hundredths of a second, and
/// viewers slow anything faster). Each frame is captioned with [`episode_captions`].
pub fn write_episode_gif(
    task: Task,
    frames: &[(State, Option<f64>)],
    fps: f64,
    path: &Path,
) -> Result<(), ReportError> {
    write_captioned_gif(task, frames, &episode_captions(frames), fps, path)
}

/// [`write_episode_gif`] with a caption of the caller's for each frame (`captions` as long as
/// `frames`; an empty caption draws none).
pub fn write_captioned_gif(
    task: Task,
    frames: &[(State, Option<f64>)],
    captions: &[String],
    fps: f64,
    path: &Path,
) -> Result<(), ReportError> {
    if !(0.01..=50.0).contains(&fps) {
        return Err(ReportError::Fps { got: fps });
    }
    if frames.is_empty() {
        return Err(ReportError::NoFrames);
    }
    if captions.len() != frames.len() {
        return Err(ReportError::Captions {
            frames: frames.len(),
            captions: captions.len(),
        });
    }
    let delay = (100.0 / fps).round() as u16;
    let palette = palette();
    let flat: Vec<u8> = palette.iter().flatten().copied().collect();
    let fail = |e: gif::EncodingError| ReportError::Encode {
        format: "GIF",
        detail: e.to_string(),
    };
    let (w, h) = frame_size(task);
    let too_large = |what, got: u32| ReportError::TooLarge {
        what,
        got: got as u64,
        max: u16::MAX as u64,
    };
    let w = u16::try_from(w).map_err(|_| too_large("GIF width", w))?;
    let h = u16::try_from(h).map_err(|_| too_large("GIF height", h))?;
    let mut cache = HashMap::new();
    let mut bytes = Vec::new();
    {
        let mut encoder = Encoder::new(&mut bytes, w, h, &flat).map_err(fail)?;
        encoder.set_repeat(Repeat::Infinite).map_err(fail)?;
        for ((state, reward), caption) in frames.iter().zip(captions) {
            let caption = Some(caption.as_str()).filter(|c| !c.is_empty());
            let img = render_captioned_frame(task, state, *reward, caption)?;
            let indices = quantise(&img, &palette, &mut cache);
            let mut frame = Frame::from_indexed_pixels(w, h, indices, None);
            frame.delay = delay;
            encoder.write_frame(&frame).map_err(fail)?;
        }
    }
    Ok(write_atomic(path, &bytes)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_palette_fits_a_gif_and_holds_the_figure_colours() {
        let p = palette();
        assert!(p.len() <= 256, "{}", p.len());
        for c in CYCLE.iter().map(|c| [c.0, c.1, c.2]) {
            assert!(p.contains(&c));
        }
        assert!(p.contains(&[255, 255, 255]) && p.contains(&[0, 0, 0]));
        let grey = super::super::frame::CAPTION_GREY;
        assert!(p.contains(&[grey.0, grey.1, grey.2]));
    }

    #[test]
    fn captions_count_episodes_and_steps() {
        let t = Task::new(1, 3).unwrap();
        let s = t.state_from_slice(&[1, 0, 2, 3]).unwrap();
        // Two episodes of 2 and 1 steps, by hand.
        let frames = [
            (s, None),
            (s, Some(-1.0)),
            (s, Some(2.0)),
            (s, None),
            (s, Some(2.0)),
        ];
        assert_eq!(
            episode_captions(&frames),
            [
                "Episode 1 · step 0/2",
                "Episode 1 · step 1/2",
                "Episode 1 · step 2/2",
                "Episode 2 · step 0/1",
                "Episode 2 · step 1/1",
            ]
        );
        // Frames that do not open with a start state still belong to episode 1.
        assert_eq!(
            episode_captions(&frames[1..3]),
            ["Episode 1 · step 1/2", "Episode 1 · step 2/2"]
        );
        assert!(episode_captions(&[]).is_empty());
    }

    #[test]
    fn bad_fps_and_empty_episodes_are_errors() {
        let t = Task::new(1, 3).unwrap();
        let s = t.state_from_slice(&[1, 0, 2, 3]).unwrap();
        let out = std::env::temp_dir().join("pickplace-never-written.gif");
        for fps in [0.0, -1.0, 51.0, f64::NAN, f64::INFINITY] {
            let e = write_episode_gif(t, &[(s, None)], fps, &out).unwrap_err();
            assert!(e.to_string().contains(&format!("{fps}")), "{e}");
        }
        let e = write_episode_gif(t, &[], 2.0, &out).unwrap_err();
        assert!(matches!(e, ReportError::NoFrames), "{e}");
        let e = write_captioned_gif(t, &[(s, None)], &[], 2.0, &out).unwrap_err();
        assert!(e.to_string().contains("0 captions for 1 frames"), "{e}");
        assert!(!out.exists());
    }
}
