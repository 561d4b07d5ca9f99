//! report: the pictures, decoded and sampled — frames (PNG and SVG) and episode GIFs — and the
//! picture commands' refusal of output folders that do not exist.

mod common;

use std::fs;
use std::path::PathBuf;

use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, State, Task};
use pickplace_rl::report::frame::{
    ARM_Y, CAPTION_GREY, COMPLETED_GREEN, OBJECT_Y, TARGET_Y, location_x, object_colour,
};
use pickplace_rl::report::{
    RgbImage, draw_frame, frame_size, frame_svg, render_captioned_frame, render_frame,
    write_captioned_gif, write_episode_gif,
};

fn tmp(name: &str) -> PathBuf {
    common::scratch("report", name)
}

fn state(task: Task, v: &[i64]) -> State {
    task.state_from_slice(v).unwrap()
}

fn decode_png(bytes: &[u8]) -> RgbImage {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    pixels.truncate(info.buffer_size());
    RgbImage {
        width: info.width,
        height: info.height,
        pixels,
    }
}

fn at(img: &RgbImage, x: i32, y: i32) -> [u8; 3] {
    img.pixel(x as u32, y as u32).unwrap()
}

fn rgb(c: plotters::style::RGBColor) -> [u8; 3] {
    [c.0, c.1, c.2]
}

/// Pixels of `colour` within the rows `rows`.
fn count(img: &RgbImage, rows: std::ops::Range<u32>, colour: [u8; 3]) -> usize {
    rows.flat_map(|y| (0..img.width).map(move |x| (x, y)))
        .filter(|&(x, y)| img.pixel(x, y) == Some(colour))
        .count()
}

/// Caption-grey pixels in the frame's top right corner (right of x = `from`, rows 18..48).
fn caption_ink(img: &RgbImage, from: u32) -> usize {
    (18..48)
        .flat_map(|y| (from..img.width).map(move |x| (x, y)))
        .filter(|&(x, y)| img.pixel(x, y) == Some(rgb(CAPTION_GREY)))
        .count()
}

/// Dark (text) pixels within the rows `rows`.
fn dark(img: &RgbImage, rows: std::ops::Range<u32>) -> usize {
    rows.flat_map(|y| (0..img.width).map(move |x| (x, y)))
        .filter(|&(x, y)| img.pixel(x, y).is_some_and(|p| p.iter().all(|&c| c < 100)))
        .count()
}

#[test]
fn a_png_frame_shows_the_arm_objects_and_targets_where_they_are() {
    let dir = tmp("png");
    let task = Task::new(1, 3).unwrap();
    let s = state(task, &[1, 0, 2, 3]);
    let path = dir.join("start.png");
    draw_frame(task, &s, None, &path).unwrap();
    let img = decode_png(&fs::read(&path).unwrap());
    assert_eq!((img.width, img.height), (800, 400));
    assert_eq!((img.width, img.height), frame_size(task));
    // The arm's black disc over location 1, nothing at the arm's height over 2 and 3.
    assert_eq!(at(&img, location_x(task, 1), ARM_Y), [0, 0, 0]);
    for loc in [2, 3] {
        assert_eq!(at(&img, location_x(task, loc), ARM_Y), [255, 255, 255]);
    }
    // Object 1 (red) lies at location 2, its target's cross at location 3.
    let red = rgb(object_colour(0));
    assert_eq!(at(&img, location_x(task, 2), OBJECT_Y - 12), red);
    assert_eq!(
        at(&img, location_x(task, 3), OBJECT_Y - 12),
        [255, 255, 255]
    );
    assert_eq!(at(&img, location_x(task, 3), TARGET_Y), red);
    // The status line is drawn; no reward line and no completion for a start state.
    assert!(dark(&img, 18..48) > 300, "no status text");
    assert_eq!(dark(&img, 50..76), 0);
    assert_eq!(count(&img, 80..120, rgb(COMPLETED_GREEN)), 0);
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_carried_object_sits_in_the_arm_and_completion_is_announced() {
    let task = Task::new(2, 6).unwrap();
    let carrying = render_frame(task, &state(task, &[2, 1, 0, 3, 2, 5]), Some(-2.01)).unwrap();
    let x = location_x(task, 2);
    assert_eq!(at(&carrying, x, ARM_Y - 23), [0, 0, 0]); // the arm's rim
    assert_eq!(at(&carrying, x, ARM_Y - 11), rgb(object_colour(0))); // object 1 inside it
    assert_eq!(
        at(&carrying, location_x(task, 3), OBJECT_Y - 12),
        rgb(object_colour(1))
    );
    assert!(dark(&carrying, 50..76) > 200, "no reward line");

    let done = render_frame(task, &state(task, &[5, 0, 2, 5, 2, 5]), Some(2.0)).unwrap();
    assert!(
        count(&done, 80..120, rgb(COMPLETED_GREEN)) > 200,
        "no EPISODE COMPLETED!"
    );
    assert_eq!(at(&done, location_x(task, 5), ARM_Y), [0, 0, 0]);
}

#[test]
fn many_locations_widen_the_frame() {
    let task = Task::new(3, 12).unwrap();
    let img = render_frame(task, &state(task, &[12, 0, 1, 2, 3, 10, 11, 12]), None).unwrap();
    assert!(img.width > 800 && img.height == 400);
    assert_eq!(at(&img, location_x(task, 12), ARM_Y), [0, 0, 0]);
    assert_eq!(
        at(&img, location_x(task, 3), OBJECT_Y - 12),
        rgb(object_colour(2))
    );
}

#[test]
fn an_svg_frame_holds_its_texts() {
    let task = Task::new(2, 6).unwrap();
    let svg = frame_svg(task, &state(task, &[5, 0, 2, 5, 2, 5]), Some(2.0)).unwrap();
    for text in [
        "Loc 3",
        "Loc 6",
        "Arm at Location 5 | Status: Empty",
        "Current Reward: 2.00",
        "EPISODE COMPLETED!",
        "Object 2",
        "Target 1",
    ] {
        assert!(
            svg.contains(&format!("\n{text}\n</text>")),
            "{text} missing"
        );
    }
    let (w, h) = frame_size(task);
    assert!(svg.starts_with(&format!("<svg width=\"{w}\" height=\"{h}\"")));
    let start = frame_svg(task, &state(task, &[1, 0, 2, 3, 4, 5]), None).unwrap();
    assert!(!start.contains("Current Reward") && !start.contains("COMPLETED"));

    let dir = tmp("svg");
    let path = dir.join("f.svg");
    draw_frame(task, &state(task, &[2, 1, 0, 3, 2, 5]), Some(-0.5), &path).unwrap();
    let written = fs::read_to_string(&path).unwrap();
    assert!(written.contains("Status: Carrying Object 1") && written.contains("Reward: -0.50"));
    let e = draw_frame(
        task,
        &state(task, &[2, 1, 0, 3, 2, 5]),
        None,
        &dir.join("f.jpg"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("\"jpg\"") && e.contains(".png or .svg"), "{e}");
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn an_episode_gif_has_one_frame_per_state_and_loops() {
    let dir = tmp("gif");
    let task = Task::new(2, 6).unwrap();
    let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
    let start = env.reset(Some(7));
    let mut frames = vec![(start, None)];
    for a in [0, 1, 2, 3, 4, 5, 6, 7, 0] {
        let step = env.step(a);
        frames.push((step.state, Some(step.reward)));
    }
    let path = dir.join("episode.gif");
    write_episode_gif(task, &frames, 4.0, &path).unwrap();

    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(fs::File::open(&path).unwrap()).unwrap();
    assert_eq!(decoder.repeat(), gif::Repeat::Infinite);
    let (w, h) = (decoder.width() as u32, decoder.height() as u32);
    assert_eq!((w, h), frame_size(task));
    let mut decoded = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!(frame.delay, 25);
        let pixels = frame
            .buffer
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]]);
        decoded.push(RgbImage {
            width: w,
            height: h,
            pixels: pixels.collect(),
        });
    }
    assert_eq!(decoded.len(), 9 + 1);
    // Every frame carries its caption ("Episode 1 · step t/9") in the top right corner, right
    // of the row of locations; the plain frame has none there.
    let right = location_x(task, 6) as u32 + 40;
    for img in &decoded {
        assert!(caption_ink(img, right) > 50, "no caption");
    }
    assert_eq!(
        caption_ink(&render_frame(task, &start, None).unwrap(), right),
        0
    );
    let captioned = render_captioned_frame(task, &start, None, Some("Episode 2 · step 0/9"));
    assert!(caption_ink(&captioned.unwrap(), right) > 50);
    // Each frame shows the arm at its state's location, in the figure's exact black.
    for (img, (s, _)) in decoded.iter().zip(&frames) {
        assert_eq!(at(img, location_x(task, s.arm_pos), ARM_Y + 20), [0, 0, 0]);
        for loc in (1..=6).filter(|&l| l != s.arm_pos) {
            assert_eq!(at(img, location_x(task, loc), ARM_Y), [255, 255, 255]);
        }
        for i in 0..2 {
            if s.objects_pos[i] > 0 {
                let x = location_x(task, s.objects_pos[i]);
                assert_eq!(at(img, x, OBJECT_Y - 12), rgb(object_colour(i)));
            }
        }
    }
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn captions_of_the_caller_s_own_and_their_count_checked() {
    let dir = tmp("captions");
    let task = Task::new(1, 3).unwrap();
    let s = state(task, &[1, 0, 2, 3]);
    let path = dir.join("plan.gif");
    let frames = [(s, None), (s, Some(-0.01))];
    let captions = ["Plan · step 0/1".to_string(), String::new()];
    write_captioned_gif(task, &frames, &captions, 2.0, &path).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(fs::File::open(&path).unwrap()).unwrap();
    let (w, h) = (decoder.width() as u32, decoder.height() as u32);
    let mut ink = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        let pixels = frame
            .buffer
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]]);
        let img = RgbImage {
            width: w,
            height: h,
            pixels: pixels.collect(),
        };
        ink.push(caption_ink(&img, location_x(task, 3) as u32 + 40));
    }
    // The first frame has its caption, the second (an empty caption) none.
    assert!(ink[0] > 50 && ink[1] == 0, "{ink:?}");
    let e = write_captioned_gif(task, &frames, &captions[..1], 2.0, &path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("1 captions for 2 frames"), "{e}");
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn picture_commands_refuse_an_output_folder_that_does_not_exist() {
    let dir = tmp("missing-folder");
    let missing = dir.join("no-such-folder");
    let out = missing.join("frame.png");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(["render", "--objects", "1", "--locations", "3"])
        .args(["--state", "1,0,2,3", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("the folder {} does not exist", missing.display())),
        "{stderr}"
    );
    assert!(!missing.exists());
    // Into a folder that exists it writes.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(["render", "--objects", "1", "--locations", "3"])
        .args(["--state", "1,0,2,3", "--out"])
        .arg(dir.join("frame.png"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    fs::remove_dir_all(dir).unwrap();
}
