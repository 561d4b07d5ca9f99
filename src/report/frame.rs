//! report › frame: the lesson's `plot(env)` figure of one PickPlace state — the row of
//! locations on a base line, the arm as a black disc above its location (holding its object),
//! objects as filled circles and targets as crosses in the colour cycle red, blue, green,
//! magenta, cyan, yellow, the status and reward lines, "EPISODE COMPLETED!" once every object is
//! on its target, and a legend.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::HPos;

use super::canvas::Canvas;
use super::{Format, MAX_SIDE, ReportError, RgbImage, draw_error, fonts, text_style};
use crate::env::{State, Task};
use crate::run::write_atomic;

/// Object / target i (1-based) is drawn in `CYCLE[(i − 1) % 6]`: MATLAB's `r b g m c y`, with
/// green, cyan and yellow darkened a little to stand out on white.
pub const CYCLE: [RGBColor; 6] = [
    RGBColor(230, 25, 25),
    RGBColor(25, 60, 230),
    RGBColor(20, 160, 40),
    RGBColor(210, 30, 210),
    RGBColor(0, 175, 200),
    RGBColor(235, 190, 0),
];

/// The colour of "EPISODE COMPLETED!".
pub const COMPLETED_GREEN: RGBColor = RGBColor(0, 150, 40);

/// The colour of a frame's caption: a grey the GIF palette holds exactly (black 4/15 of the way
/// to white).
pub const CAPTION_GREY: RGBColor = RGBColor(68, 68, 68);

/// The colour of object / target `i` (0-based).
pub fn object_colour(i: usize) -> RGBColor {
    CYCLE[i % CYCLE.len()]
}

// Layout in pixels. Locations are spaced at least `SPACING` apart so their labels never meet.
const SPACING: u32 = 80;
const LEFT: u32 = 50;
const RIGHT: u32 = 20;
const LEGEND_W: u32 = 290;
const MIN_WIDTH: u32 = 800;
const HEIGHT: u32 = 400;
const STATUS_Y: i32 = 32;
const REWARD_Y: i32 = 62;
const COMPLETED_Y: i32 = 98;
/// Centre height of the arm's disc.
pub const ARM_Y: i32 = 172;
const ARM_R: i32 = 26;
const HELD_R: i32 = 15;
/// Centre height of the objects lying on the row.
pub const OBJECT_Y: i32 = 246;
const OBJECT_R: i32 = 16;
/// Centre height of the target crosses.
pub const TARGET_Y: i32 = 290;
const TARGET_HALF: i32 = 10;
const BASE_Y: i32 = 318;
const LABEL_Y: i32 = 344;

/// Width of the row of locations for `task`.
fn track_width(task: Task) -> u32 {
    (task.locations() as u32 * SPACING).max(MIN_WIDTH - LEFT - RIGHT - LEGEND_W)
}

/// The picture size for `task`: 400 pixels high, at least 800 wide, wider for many locations.
pub fn frame_size(task: Task) -> (u32, u32) {
    (LEFT + track_width(task) + LEGEND_W + RIGHT, HEIGHT)
}

/// The x pixel of the centre of location `loc` (1-based).
pub fn location_x(task: Task, loc: u8) -> i32 {
    let step = track_width(task) as f64 / task.locations() as f64;
    (LEFT as f64 + (loc as f64 - 0.5) * step).round() as i32
}

/// The status line above the row, as the lesson words it.
pub fn status_text(state: &State) -> String {
    match state.arm_state {
        0 => format!("Arm at Location {} | Status: Empty", state.arm_pos),
        k => format!(
            "Arm at Location {} | Status: Carrying Object {k}",
            state.arm_pos
        ),
    }
}

/// The state, checked as the lesson's state vector (positions in range, one object per
/// location, `arm_state` agreeing with the carried object).
fn checked(task: Task, state: &State) -> Result<State, ReportError> {
    Ok(task.state_from_slice(&task.state_vec(state))?)
}

/// The figure of `state` as an RGB picture of [`frame_size`]; `reward` is the step's reward
/// ("Current Reward: r.rr"), `None` for a start state.
pub fn render_frame(
    task: Task,
    state: &State,
    reward: Option<f64>,
) -> Result<RgbImage, ReportError> {
    render_captioned_frame(task, state, reward, None)
}

/// [`render_frame`] with `caption` (e.g. "Episode 2 · step 5/12") in the top right corner,
/// above the legend.
pub fn render_captioned_frame(
    task: Task,
    state: &State,
    reward: Option<f64>,
    caption: Option<&str>,
) -> Result<RgbImage, ReportError> {
    let state = checked(task, state)?;
    fonts()?;
    let (w, h) = frame_size(task);
    if w > MAX_SIDE {
        return Err(ReportError::TooLarge {
            what: "frame width",
            got: w as u64,
            max: MAX_SIDE as u64,
        });
    }
    let mut img = RgbImage::white(w, h);
    {
        let root = Canvas::new(&mut img.pixels, (w, h)).into_drawing_area();
        draw(&root, task, &state, reward, caption).map_err(draw_error)?;
        root.present().map_err(draw_error)?;
    }
    Ok(img)
}

/// The figure of `state` as an SVG document.
pub fn frame_svg(task: Task, state: &State, reward: Option<f64>) -> Result<String, ReportError> {
    let state = checked(task, state)?;
    fonts()?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, frame_size(task)).into_drawing_area();
        draw(&root, task, &state, reward, None).map_err(draw_error)?;
        root.present().map_err(draw_error)?;
    }
    Ok(svg)
}

/// Writes the figure of `state` to `path`, PNG or SVG by its extension (`.png`, `.svg`).
pub fn draw_frame(
    task: Task,
    state: &State,
    reward: Option<f64>,
    path: &Path,
) -> Result<(), ReportError> {
    let bytes = match Format::of(path)? {
        Format::Png => render_frame(task, state, reward)?.to_png()?,
        Format::Svg => frame_svg(task, state, reward)?.into_bytes(),
    };
    Ok(write_atomic(path, &bytes)?)
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A cross (the lesson's 'x' marker) centred at (x, y).
fn cross<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    (x, y): (i32, i32),
    half: i32,
    colour: &RGBColor,
) -> DrawResult<DB> {
    let style = colour.stroke_width(4);
    root.draw(&PathElement::new(
        vec![(x - half, y - half), (x + half, y + half)],
        style,
    ))?;
    root.draw(&PathElement::new(
        vec![(x - half, y + half), (x + half, y - half)],
        style,
    ))
}

/// A filled circle for object `i` (0-based) with its number inside.
fn object<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    centre: (i32, i32),
    radius: i32,
    i: usize,
) -> DrawResult<DB> {
    let colour = object_colour(i);
    root.draw(&Circle::new(centre, radius, colour.filled()))?;
    // Dark digits on the light colours (cyan, yellow), white on the others.
    let ink = if i % CYCLE.len() >= 4 { BLACK } else { WHITE };
    root.draw(&Text::new(
        format!("{}", i + 1),
        centre,
        text_style(radius as f64 * 1.2, ink, HPos::Center),
    ))
}

/// The whole figure of `s`: the caption, the text above the row, the row with its targets,
/// objects and arm, and the legend.
fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    task: Task,
    s: &State,
    reward: Option<f64>,
    caption: Option<&str>,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    if let Some(caption) = caption {
        // Right-aligned with the legend's box, on the status line's height.
        let right = (LEFT + track_width(task) + LEGEND_W - 10) as i32;
        root.draw(&Text::new(
            caption.to_string(),
            (right, STATUS_Y),
            text_style(18.0, CAPTION_GREY, HPos::Right),
        ))?;
    }
    status_lines(root, task, s, reward)?;
    base_line(root, task)?;
    targets(root, task, s)?;
    objects_and_arm(root, task, s)?;
    legend(root, task)
}

/// The text above the row: the status line, the reward line (when there is a reward) and
/// "EPISODE COMPLETED!" once every object is on its target.
fn status_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    task: Task,
    s: &State,
    reward: Option<f64>,
) -> DrawResult<DB> {
    let centre = LEFT as i32 + track_width(task) as i32 / 2;
    root.draw(&Text::new(
        status_text(s),
        (centre, STATUS_Y),
        text_style(22.0, BLACK, HPos::Center),
    ))?;
    if let Some(r) = reward {
        root.draw(&Text::new(
            format!("Current Reward: {r:.2}"),
            (centre, REWARD_Y),
            text_style(20.0, BLACK, HPos::Center),
        ))?;
    }
    if s.misplaced() == 0 {
        root.draw(&Text::new(
            "EPISODE COMPLETED!",
            (centre, COMPLETED_Y),
            text_style(28.0, COMPLETED_GREEN, HPos::Center),
        ))?;
    }
    Ok(())
}

/// The base line with a tick and a label under each location.
fn base_line<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, task: Task) -> DrawResult<DB> {
    let track = track_width(task) as i32;
    let grey = RGBColor(90, 90, 90);
    root.draw(&PathElement::new(
        vec![
            (LEFT as i32 - 20, BASE_Y),
            (LEFT as i32 + track + 20, BASE_Y),
        ],
        BLACK.stroke_width(3),
    ))?;
    for loc in 1..=task.locations() as u8 {
        let x = location_x(task, loc);
        root.draw(&PathElement::new(
            vec![(x, BASE_Y), (x, BASE_Y + 7)],
            grey.stroke_width(2),
        ))?;
        root.draw(&Text::new(
            format!("Loc {loc}"),
            (x, LABEL_Y),
            text_style(18.0, BLACK, HPos::Center),
        ))?;
    }
    Ok(())
}

/// The targets: a numbered cross each, side by side when several share a location.
fn targets<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    task: Task,
    s: &State,
) -> DrawResult<DB> {
    for loc in 1..=task.locations() as u8 {
        let here: Vec<usize> = (0..task.objects())
            .filter(|&i| s.target_pos[i] == loc)
            .collect();
        let step = 2 * TARGET_HALF + 18; // room for the number beside each cross
        let x0 = location_x(task, loc) - (here.len() as i32 - 1) * step / 2;
        for (j, &i) in here.iter().enumerate() {
            let x = x0 + j as i32 * step;
            cross(root, (x, TARGET_Y), TARGET_HALF, &object_colour(i))?;
            root.draw(&Text::new(
                format!("{}", i + 1),
                (x + TARGET_HALF + 3, TARGET_Y + 6),
                text_style(17.0, object_colour(i), HPos::Left),
            ))?;
        }
    }
    Ok(())
}

/// The objects lying on the row, then the arm above its location, holding its object inside
/// a white ring.
fn objects_and_arm<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    task: Task,
    s: &State,
) -> DrawResult<DB> {
    for i in 0..task.objects() {
        if s.objects_pos[i] > 0 {
            object(
                root,
                (location_x(task, s.objects_pos[i]), OBJECT_Y),
                OBJECT_R,
                i,
            )?;
        }
    }
    let arm = (location_x(task, s.arm_pos), ARM_Y);
    root.draw(&Circle::new(arm, ARM_R, BLACK.filled()))?;
    if s.arm_state > 0 {
        root.draw(&Circle::new(arm, HELD_R + 2, WHITE.filled()))?;
        object(root, arm, HELD_R, s.arm_state as usize - 1)?;
    }
    Ok(())
}

/// The legend on the right: the arm, then object i beside target i.
fn legend<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, task: Task) -> DrawResult<DB> {
    let n = task.objects() as i32;
    let row = 26;
    let x0 = (LEFT + track_width(task) + 30) as i32;
    let x1 = x0 + LEGEND_W as i32 - 40;
    let height = (n + 1) * row + 16;
    let y0 = (ARM_Y + BASE_Y) / 2 - height / 2;
    root.draw(&Rectangle::new(
        [(x0, y0), (x1, y0 + height)],
        RGBColor(150, 150, 150).stroke_width(1),
    ))?;
    let text = |label: String, x: i32, y: i32| {
        Text::new(label, (x + 18, y), text_style(16.0, BLACK, HPos::Left))
    };
    let mut y = y0 + 8 + row / 2;
    root.draw(&Circle::new((x0 + 18, y), 8, BLACK.filled()))?;
    root.draw(&text("Arm".into(), x0 + 18, y))?;
    let column = (x1 - x0) / 2;
    for i in 0..n as usize {
        y += row;
        let (xo, xt) = (x0 + 18, x0 + 18 + column);
        root.draw(&Circle::new((xo, y), 8, object_colour(i).filled()))?;
        root.draw(&text(format!("Object {}", i + 1), xo, y))?;
        cross(root, (xt, y), 6, &object_colour(i))?;
        root.draw(&text(format!("Target {}", i + 1), xt, y))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(task: Task, v: &[i64]) -> State {
        task.state_from_slice(v).unwrap()
    }

    #[test]
    fn labels_never_overlap_and_sizes_grow_with_locations() {
        for m in [3, 6, 12, 40] {
            let task = Task::new(1, m).unwrap();
            let (w, h) = frame_size(task);
            assert!(w >= 800 && h == 400);
            let gap = location_x(task, 2) - location_x(task, 1);
            assert!(gap >= SPACING as i32 - 1, "m = {m}: gap {gap}");
            assert!(location_x(task, m as u8) < (w - LEGEND_W) as i32);
        }
    }

    #[test]
    fn status_text_names_the_carried_object() {
        let t = Task::new(2, 6).unwrap();
        assert_eq!(
            status_text(&state(t, &[2, 1, 0, 3, 4, 5])),
            "Arm at Location 2 | Status: Carrying Object 1"
        );
        assert_eq!(
            status_text(&state(t, &[6, 0, 1, 3, 4, 5])),
            "Arm at Location 6 | Status: Empty"
        );
    }

    #[test]
    fn a_state_the_task_cannot_be_in_is_an_error_not_a_panic() {
        let t = Task::new(2, 6).unwrap();
        let bad = State {
            arm_pos: 9,
            ..State::default()
        };
        let e = render_frame(t, &bad, None).unwrap_err().to_string();
        assert!(e.contains("arm_pos = 9"), "{e}");
        let mut two = state(t, &[1, 0, 2, 3, 4, 5]);
        two.objects_pos[1] = 2;
        let e = frame_svg(t, &two, None).unwrap_err().to_string();
        assert!(e.contains("both lie at location 2"), "{e}");
    }
}
