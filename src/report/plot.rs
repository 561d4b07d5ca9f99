//! report › plot: MATLAB's training monitor, drawn from run folders — episode and average
//! reward, Episode Q0, the evaluator's statistic, success rate and mean steps, and ε, against
//! episodes or environment steps. Several runs share one figure; runs whose `config.toml`
//! differs only in `seed` are one group, drawn as its mean with a shaded min–max band.

use std::fs;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::HPos;

use super::canvas::Canvas;
use super::{FAMILY, Format, ReportError, RgbImage, draw_error, fonts, text_style};
use crate::records::{read_episodes, read_evaluations};
use crate::run::write_atomic;
use crate::train::{EpisodeRecord, EvaluationRecord};

/// What the x axis of the progress plot counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum XAxis {
    /// Training episodes (MATLAB's default).
    #[default]
    Episodes,
    /// Environment steps since training began (`total_steps`).
    Steps,
}

impl XAxis {
    fn label(self) -> &'static str {
        match self {
            XAxis::Episodes => "Episode",
            XAxis::Steps => "Environment steps",
        }
    }
}

/// One run folder, read.
struct Run {
    /// The folder's name, or its path when it has none.
    folder: String,
    /// The config's `name`, else the folder name.
    name: String,
    /// The config without `seed`: runs with equal keys are seeds of one experiment.
    key: Option<toml::Table>,
    episodes: Vec<EpisodeRecord>,
    evaluations: Vec<EvaluationRecord>,
}

fn read_run(dir: &Path) -> Result<Run, ReportError> {
    if !dir.is_dir() {
        return Err(ReportError::NotARunFolder {
            path: dir.display().to_string(),
        });
    }
    let folder = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    let episodes = read_episodes(&dir.join("episodes.csv"))?;
    let evaluations = read_evaluations(&dir.join("evaluations.csv"))?;
    let config = dir.join("config.toml");
    let (name, key) = if config.is_file() {
        let config_error = |detail: String| ReportError::Config {
            path: config.display().to_string(),
            detail,
        };
        let text = fs::read_to_string(&config).map_err(|e| config_error(e.to_string()))?;
        let mut table: toml::Table = text.parse().map_err(|e| config_error(format!("{e}")))?;
        table.remove("seed");
        let name = match table.get("name") {
            Some(toml::Value::String(s)) => s.clone(),
            _ => folder.clone(),
        };
        (name, Some(table))
    } else {
        (folder.clone(), None)
    };
    Ok(Run {
        folder,
        name,
        key,
        episodes,
        evaluations,
    })
}

/// A value per x: the mean over a group's runs and the range they span.
#[derive(Clone, Debug, Default, PartialEq)]
struct Band {
    x: Vec<f64>,
    mean: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

/// Rows matched across a group's runs: `aligned[i][k]` is run k's row for point i.
type Aligned<'a, R> = Vec<Vec<&'a R>>;

impl Band {
    /// The band of `value` over `aligned`, at `x`.
    fn new<R>(x: &[f64], aligned: &Aligned<R>, value: impl Fn(&R) -> f64) -> Band {
        let mut band = Band {
            x: x.to_vec(),
            ..Band::default()
        };
        for rows in aligned {
            let at = rows.iter().map(|r| value(r));
            band.mean.push(at.clone().sum::<f64>() / rows.len() as f64);
            band.lo.push(at.clone().fold(f64::INFINITY, f64::min));
            band.hi.push(at.fold(f64::NEG_INFINITY, f64::max));
        }
        band
    }
}

/// The x of each aligned point: the first run's episode, or the runs' mean step count.
fn x_values<R>(
    aligned: &Aligned<R>,
    x_axis: XAxis,
    episode: fn(&R) -> u64,
    steps: fn(&R) -> u64,
) -> Vec<f64> {
    let x = |rows: &Vec<&R>| match x_axis {
        XAxis::Episodes => episode(rows[0]) as f64,
        XAxis::Steps => rows.iter().map(|r| steps(r) as f64).sum::<f64>() / rows.len() as f64,
    };
    aligned.iter().map(x).collect()
}

/// One run, or the seeds of one experiment, as the panels draw it.
struct Group {
    label: String,
    runs: usize,
    reward: Band,
    average_reward: Band,
    q0: Band,
    epsilon: Band,
    statistic: Band,
    success_rate: Band,
    mean_steps: Band,
}

impl Group {
    /// Aggregates `runs` (the seeds of one experiment): episodes by index up to the shortest
    /// run, evaluations after the episodes every run has one for.
    fn new(label: String, runs: &[&Run], x_axis: XAxis) -> Group {
        let len = runs.iter().map(|r| r.episodes.len()).min().unwrap_or(0);
        let episodes: Aligned<EpisodeRecord> = (0..len)
            .map(|i| runs.iter().map(|r| &r.episodes[i]).collect())
            .collect();
        let first = runs.first().map_or(&[][..], |r| r.evaluations.as_slice());
        let evaluations: Aligned<EvaluationRecord> = first
            .iter()
            .filter_map(|row| {
                let after = |e: &&EvaluationRecord| e.episode == row.episode;
                runs.iter()
                    .map(|r| r.evaluations.iter().find(after))
                    .collect()
            })
            .collect();
        let ex = x_values(&episodes, x_axis, |r| r.episode, |r| r.total_steps);
        let vx = x_values(&evaluations, x_axis, |r| r.episode, |r| r.total_steps);
        Group {
            label,
            runs: runs.len(),
            reward: Band::new(&ex, &episodes, |r| r.reward),
            average_reward: Band::new(&ex, &episodes, |r| r.average_reward),
            q0: Band::new(&ex, &episodes, |r| r.q0.into()),
            epsilon: Band::new(&ex, &episodes, |r| r.epsilon),
            statistic: Band::new(&vx, &evaluations, |r| r.statistic),
            success_rate: Band::new(&vx, &evaluations, |r| r.success_rate),
            mean_steps: Band::new(&vx, &evaluations, |r| r.mean_steps),
        }
    }
}

/// Groups runs by their config without `seed` (a run without `config.toml` stands alone) and
/// labels each group with its config's name, the run count when several, and — when two groups
/// would share a label — the folder name instead.
fn group(runs: &[Run], x_axis: XAxis) -> Vec<Group> {
    let mut members: Vec<Vec<&Run>> = Vec::new();
    for run in runs {
        let same = members
            .iter_mut()
            .find(|g| run.key.is_some() && g[0].key == run.key);
        match same {
            Some(g) => g.push(run),
            None => members.push(vec![run]),
        }
    }
    let label = |g: &[&Run], name: &str| match g.len() {
        1 => name.to_string(),
        k => format!("{name} ({k} seeds)"),
    };
    let names: Vec<String> = members.iter().map(|g| label(g, &g[0].name)).collect();
    members
        .iter()
        .zip(&names)
        .map(|(g, name)| {
            let shared = names.iter().filter(|n| *n == name).count() > 1;
            let name = if shared {
                label(g, &g[0].folder)
            } else {
                name.clone()
            };
            Group::new(name, g, x_axis)
        })
        .collect()
}

/// Series colours (matplotlib's tab10).
const COLOURS: [RGBColor; 10] = [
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

fn colour(k: usize) -> RGBColor {
    COLOURS[k % COLOURS.len()]
}

/// Most points one line keeps (longer series are thinned evenly, keeping the last point).
const MAX_POINTS: usize = 3000;

/// The (thinned) indices `0..len` where `ok` holds, in runs of consecutive ones: a NaN (say)
/// breaks a line instead of being drawn.
fn stretches(len: usize, ok: impl Fn(usize) -> bool) -> Vec<Vec<usize>> {
    let stride = len.div_ceil(MAX_POINTS).max(1);
    let mut idx: Vec<usize> = (0..len).step_by(stride).collect();
    if len > 0 && idx.last() != Some(&(len - 1)) {
        idx.push(len - 1);
    }
    let (mut out, mut current) = (Vec::new(), Vec::new());
    for i in idx {
        if ok(i) {
            current.push(i);
        } else if !current.is_empty() {
            out.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

/// How a band is drawn in a panel.
struct Line<'a> {
    band: &'a Band,
    colour: RGBColor,
    /// The min–max range is shaded (groups of several runs).
    shade: bool,
    width: u32,
    /// Opacity of the mean line.
    alpha: f64,
    /// Evaluation points get markers.
    markers: bool,
}

/// A panel: its title, y label, lines, the note shown when nothing is finite, and a fixed y
/// range if it has one.
struct Panel<'a> {
    title: &'a str,
    y_label: &'a str,
    lines: Vec<Line<'a>>,
    empty: &'a str,
    y_range: Option<(f64, f64)>,
}

/// The panels of the figure, in MATLAB's monitor order.
fn panels<'a>(groups: &'a [Group]) -> Vec<Panel<'a>> {
    let line = |k: usize, g: &'a Group, band: fn(&Group) -> &Band| Line {
        band: band(g),
        colour: colour(k),
        shade: g.runs > 1,
        width: 2,
        alpha: 1.0,
        markers: false,
    };
    let each = |band: fn(&Group) -> &Band, markers: bool| -> Vec<Line<'a>> {
        groups
            .iter()
            .enumerate()
            .map(|(k, g)| Line {
                markers,
                ..line(k, g, band)
            })
            .collect()
    };
    let mut rewards = Vec::new();
    for (k, g) in groups.iter().enumerate() {
        rewards.push(Line {
            shade: false,
            width: 1,
            alpha: 0.35,
            ..line(k, g, |g| &g.reward)
        });
        rewards.push(line(k, g, |g| &g.average_reward));
    }
    vec![
        Panel {
            title: "Episode reward (thin) and average reward (thick)",
            y_label: "Reward",
            lines: rewards,
            empty: "no episodes",
            y_range: None,
        },
        Panel {
            title: "Episode Q0",
            y_label: "Q0",
            lines: each(|g| &g.q0, false),
            empty: "no episodes",
            y_range: None,
        },
        Panel {
            title: "Evaluation statistic",
            y_label: "Statistic",
            lines: each(|g| &g.statistic, true),
            empty: "no evaluations",
            y_range: None,
        },
        Panel {
            title: "Evaluation success rate",
            y_label: "Success rate",
            lines: each(|g| &g.success_rate, true),
            empty: "no evaluations",
            y_range: Some((-0.02, 1.02)),
        },
        Panel {
            title: "Evaluation mean steps",
            y_label: "Steps",
            lines: each(|g| &g.mean_steps, true),
            empty: "no evaluations",
            y_range: None,
        },
        Panel {
            title: "Exploration ε",
            y_label: "ε",
            lines: each(|g| &g.epsilon, false),
            empty: "no episodes",
            y_range: None,
        },
    ]
}

/// The range of the finite values, padded by 5 %, or `None` when there are none.
fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    // Bounded well inside f64, so that the axis span (which plotters divides) stays finite.
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .map(|v| v.clamp(-1e300, 1e300))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return None;
    }
    let pad = if hi > lo {
        (hi - lo) * 0.05
    } else {
        0.5_f64.max(lo.abs() * 0.05)
    };
    Some((lo - pad, hi + pad))
}

/// A tick label: six significant digits at most, no trailing zeros, thousands as "k" and
/// millions as "M" from 10,000 on.
fn tick(v: &f64) -> String {
    let short = |v: f64| {
        let rounded: f64 = format!("{v:.5e}").parse().unwrap_or(v);
        if rounded == 0.0 {
            "0".to_string()
        } else {
            rounded.to_string()
        }
    };
    match v.abs() {
        a if a >= 1e7 => format!("{}M", short(v / 1e6)),
        a if a >= 1e4 => format!("{}k", short(v / 1e3)),
        _ => short(*v),
    }
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    x_axis: XAxis,
) -> DrawResult<DB> {
    let xs = panel.lines.iter().flat_map(|l| {
        let b = l.band;
        b.x.iter()
            .zip(&b.mean)
            .filter(|(_, y)| y.is_finite())
            .map(|(x, _)| *x)
    });
    let x_range = range(xs);
    let ys = panel.lines.iter().flat_map(|l| {
        let b = l.band;
        let spread = if l.shade {
            [&b.lo, &b.hi]
        } else {
            [&b.mean, &b.mean]
        };
        b.mean.iter().chain(spread[0]).chain(spread[1]).copied()
    });
    let y_range = panel.y_range.or(range(ys));
    let (x0, x1) = x_range.unwrap_or((0.0, 1.0));
    let (y0, y1) = match (x_range, y_range) {
        (Some(_), Some(r)) => r,
        _ => (0.0, 1.0),
    };
    let mut chart = ChartBuilder::on(area)
        .caption(panel.title, (FAMILY, 20))
        .margin(10)
        .margin_right(24)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    let empty = x_range.is_none() || y_range.is_none();
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_axis.label())
        .y_desc(panel.y_label)
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick);
    if empty {
        // An empty frame: axes without ticks, and the note.
        mesh.disable_mesh().x_labels(0).y_labels(0).draw()?;
        let note = text_style(20.0, RGBColor(120, 120, 120), HPos::Center);
        chart.draw_series(std::iter::once(Text::new(
            panel.empty.to_string(),
            ((x0 + x1) / 2.0, (y0 + y1) / 2.0),
            note,
        )))?;
        return Ok(());
    }
    mesh.x_labels(8).y_labels(6).draw()?;
    for line in &panel.lines {
        let b = line.band;
        let point = |i: usize, y: &[f64]| (b.x[i], y[i]);
        if line.shade {
            let fill = line.colour.mix(0.2).filled();
            let ok = |i: usize| b.x[i].is_finite() && b.lo[i].is_finite() && b.hi[i].is_finite();
            for idx in stretches(b.x.len(), ok) {
                let mut outline: Vec<(f64, f64)> = idx.iter().map(|&i| point(i, &b.hi)).collect();
                outline.extend(idx.iter().rev().map(|&i| point(i, &b.lo)));
                chart.draw_series(std::iter::once(Polygon::new(outline, fill)))?;
            }
        }
        let style = line.colour.mix(line.alpha).stroke_width(line.width);
        let ok = |i: usize| b.x[i].is_finite() && b.mean[i].is_finite();
        for idx in stretches(b.x.len(), ok) {
            let points = idx.iter().map(|&i| point(i, &b.mean));
            let size = if line.markers { 3 } else { 0 };
            chart.draw_series(LineSeries::new(points, style).point_size(size))?;
        }
    }
    Ok(())
}

// Figure layout in pixels.
const WIDTH: u32 = 1400;
const TITLE_H: u32 = 44;
const LEGEND_ROW: u32 = 26;
const LEGEND_LEFT: i32 = 40;
const SWATCH: u32 = 40;
const PANEL_H: u32 = 330;

/// One legend entry: a group's line (and band), or the note on what the shading means.
struct Entry {
    label: String,
    group: Option<usize>,
    row: usize,
    x: i32,
}

/// The legend entries packed into rows of the figure's width.
fn legend(groups: &[Group]) -> Vec<Entry> {
    let mut items: Vec<(String, Option<usize>)> = groups
        .iter()
        .enumerate()
        .map(|(k, g)| (g.label.clone(), Some(k)))
        .collect();
    if groups.iter().any(|g| g.runs > 1) {
        items.push(("shaded: min–max over the seeds".into(), None));
    }
    let font = (FAMILY, 16).into_font();
    let (mut row, mut x) = (0, LEGEND_LEFT);
    let mut entries = Vec::new();
    for (label, group) in items {
        let text_w = font
            .box_size(&label)
            .map_or(10 * label.len() as u32, |(w, _)| w);
        let w = (SWATCH + 8 + text_w + 30) as i32;
        if x > LEGEND_LEFT && x + w > WIDTH as i32 - LEGEND_LEFT {
            row += 1;
            x = LEGEND_LEFT;
        }
        entries.push(Entry {
            label,
            group,
            row,
            x,
        });
        x += w;
    }
    entries
}

fn legend_height(entries: &[Entry]) -> u32 {
    entries.last().map_or(0, |e| e.row as u32 + 1) * LEGEND_ROW + 12
}

fn draw_figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    groups: &[Group],
    entries: &[Entry],
    x_axis: XAxis,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let text = text_style;
    root.draw(&Text::new(
        "Training progress",
        (WIDTH as i32 / 2, TITLE_H as i32 / 2 + 2),
        text(26.0, BLACK, HPos::Center),
    ))?;
    for e in entries {
        let y = (TITLE_H + e.row as u32 * LEGEND_ROW + LEGEND_ROW / 2) as i32;
        let (x, w) = (e.x, SWATCH as i32);
        let grey = RGBColor(100, 100, 100);
        let (line, shade) = match e.group {
            Some(k) => (
                Some(colour(k)),
                (groups[k].runs > 1).then(|| colour(k).mix(0.2)),
            ),
            None => (None, Some(grey.mix(0.2))),
        };
        if let Some(fill) = shade {
            root.draw(&Rectangle::new([(x, y - 8), (x + w, y + 8)], fill.filled()))?;
        }
        if let Some(c) = line {
            root.draw(&PathElement::new(
                vec![(x, y), (x + w, y)],
                c.stroke_width(3),
            ))?;
        }
        let ink = if line.is_some() { BLACK } else { grey };
        root.draw(&Text::new(
            e.label.clone(),
            (x + w + 8, y),
            text(16.0, ink, HPos::Left),
        ))?;
    }
    let (_, body) = root.split_vertically(TITLE_H + legend_height(entries));
    for (cell, panel) in body.split_evenly((3, 2)).iter().zip(panels(groups)) {
        draw_panel(cell, &panel, x_axis)?;
    }
    Ok(())
}

/// A figure ready to render in either format.
struct Figure {
    groups: Vec<Group>,
    entries: Vec<Entry>,
    x_axis: XAxis,
}

impl Figure {
    fn read(runs: &[PathBuf], x_axis: XAxis) -> Result<Figure, ReportError> {
        if runs.is_empty() {
            return Err(ReportError::NoRuns);
        }
        fonts()?;
        let runs = runs
            .iter()
            .map(|r| read_run(r))
            .collect::<Result<Vec<_>, _>>()?;
        let groups = group(&runs, x_axis);
        let entries = legend(&groups);
        Ok(Figure {
            groups,
            entries,
            x_axis,
        })
    }

    fn size(&self) -> (u32, u32) {
        (WIDTH, TITLE_H + legend_height(&self.entries) + 3 * PANEL_H)
    }

    fn render(&self, format: Format) -> Result<Vec<u8>, ReportError> {
        let size = self.size();
        match format {
            Format::Png => {
                let mut img = RgbImage::white(size.0, size.1);
                {
                    let root = Canvas::new(&mut img.pixels, size).into_drawing_area();
                    draw_figure(&root, &self.groups, &self.entries, self.x_axis)
                        .map_err(draw_error)?;
                    root.present().map_err(draw_error)?;
                }
                img.to_png()
            }
            Format::Svg => {
                let mut svg = String::new();
                {
                    let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
                    draw_figure(&root, &self.groups, &self.entries, self.x_axis)
                        .map_err(draw_error)?;
                    root.present().map_err(draw_error)?;
                }
                Ok(svg.into_bytes())
            }
        }
    }
}

/// Plots the runs in `runs` (run folders holding `episodes.csv` and `evaluations.csv`) on one
/// figure, written to `out` as PNG or SVG by its extension. Runs whose `config.toml` is the same
/// but for `seed` are drawn as one group: the mean over its runs with a shaded min–max band,
/// over the episodes every run has, labelled e.g. "fast-1obj (5 seeds)".
pub fn plot_runs(runs: &[PathBuf], out: &Path, x: XAxis) -> Result<(), ReportError> {
    let format = Format::of(out)?;
    let bytes = Figure::read(runs, x)?.render(format)?;
    Ok(write_atomic(out, &bytes)?)
}

/// Writes `training-progress.png` and `training-progress.svg` (against episodes) into the run
/// folder `run_dir`.
pub fn write_run_plots(run_dir: &Path) -> Result<(), ReportError> {
    let figure = Figure::read(&[run_dir.to_path_buf()], XAxis::Episodes)?;
    for (name, format) in [
        ("training-progress.png", Format::Png),
        ("training-progress.svg", Format::Svg),
    ] {
        write_atomic(&run_dir.join(name), &figure.render(format)?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::records::{EPISODES_HEADER, EVALUATIONS_HEADER};

    /// A fresh temporary folder for one test.
    fn tmp(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("pickplace-plot-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A run folder with `episodes` rows (reward rising, a NaN loss in the first row) and an
    /// evaluation every 5 episodes when `evaluations`.
    fn run(root: &Path, name: &str, seed: u64, episodes: usize, evaluations: bool) -> PathBuf {
        let dir = root.join(name);
        fs::create_dir_all(&dir).unwrap();
        let mut e = format!("{EPISODES_HEADER}\n");
        let mut v = format!("{EVALUATIONS_HEADER}\n");
        for i in 1..=episodes {
            let r = -20.0 + i as f64 + seed as f64;
            let eps = 0.99_f64.powi(i as i32);
            let loss = if i == 1 { f64::NAN } else { 0.5 };
            e.push_str(&format!(
                "{i},{r},10,0,{r},10,{},{},{eps},{loss},0.001\n",
                10 * i,
                -0.1 * i as f64
            ));
            if evaluations && i % 5 == 0 {
                v.push_str(&format!(
                    "{i},{},{r},{r},{},4.5\n",
                    10 * i,
                    i as f64 / episodes as f64
                ));
            }
        }
        fs::write(dir.join("episodes.csv"), e).unwrap();
        fs::write(dir.join("evaluations.csv"), v).unwrap();
        let config =
            format!("name = \"exp\"\nseed = {seed}\n\n[env]\nobjects = 1\nlocations = 3\n");
        fs::write(dir.join("config.toml"), config).unwrap();
        dir
    }

    #[test]
    fn seeds_of_one_config_form_a_group_over_their_common_episodes() {
        let root = tmp("group");
        let dirs = [
            run(&root, "a", 0, 12, true),
            run(&root, "b", 1, 10, true),
            run(&root, "c", 2, 11, true),
        ];
        let runs: Vec<Run> = dirs.iter().map(|d| read_run(d).unwrap()).collect();
        let groups = group(&runs, XAxis::Episodes);
        assert_eq!(groups.len(), 1);
        let g = &groups[0];
        assert_eq!((g.label.as_str(), g.runs), ("exp (3 seeds)", 3));
        assert_eq!(g.reward.x, (1..=10).map(|i| i as f64).collect::<Vec<_>>());
        // Episode 1: rewards −19, −18, −17.
        assert_eq!(
            (g.reward.mean[0], g.reward.lo[0], g.reward.hi[0]),
            (-18.0, -19.0, -17.0)
        );
        // Evaluations after episodes 5 and 10 are in all three runs.
        assert_eq!(g.statistic.x, [5.0, 10.0]);
        let steps = group(&runs, XAxis::Steps);
        assert_eq!(steps[0].reward.x[2], 30.0);

        // Two other configs with one name: both fall back to their folder names.
        let mut runs = runs;
        for (name, locations) in [("d", 4), ("e", 5)] {
            let dir = run(&root, name, 0, 5, false);
            let config = format!("name = \"solo\"\nseed = 0\n\n[env]\nlocations = {locations}\n");
            fs::write(dir.join("config.toml"), config).unwrap();
            runs.push(read_run(&dir).unwrap());
        }
        let labels: Vec<String> = group(&runs, XAxis::Episodes)
            .into_iter()
            .map(|g| g.label)
            .collect();
        assert_eq!(labels, ["exp (3 seeds)", "d", "e"]);
        fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn ticks_are_short() {
        let t = |v: f64| tick(&v);
        assert_eq!(
            [t(50.0), t(-20.0), t(0.2), t(0.30000000000000004), t(-0.0)],
            ["50", "-20", "0.2", "0.3", "0"]
        );
        assert_eq!([t(12000.0), t(12500.0), t(3.5e7)], ["12k", "12.5k", "35M"]);
    }

    #[test]
    fn lines_break_at_nan() {
        let y = [1.0, f64::NAN, 2.0, 3.0, f64::NAN];
        assert_eq!(
            stretches(5, |i| y[i].is_finite()),
            vec![vec![0], vec![2, 3]]
        );
        let long = stretches(10_000, |_| true);
        assert_eq!((long.len(), long[0].len()), (1, 2501));
        assert_eq!((long[0][1], long[0][2500]), (4, 9999));
    }

    /// Pixels in the picture's panel `k` (row-major, 3 × 2) of exactly `colour`.
    fn count_in_panel(png: &[u8], legend_rows: u32, k: u32, colour: RGBColor) -> usize {
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        let top = TITLE_H + legend_rows * LEGEND_ROW + 12;
        assert_eq!((info.width, info.height), (WIDTH, top + 3 * PANEL_H));
        let (x0, y0) = ((k % 2) * WIDTH / 2, top + (k / 2) * PANEL_H);
        let mut count = 0;
        for y in y0..y0 + PANEL_H {
            for x in x0..x0 + WIDTH / 2 {
                let i = ((y * WIDTH + x) * 3) as usize;
                count += (buf[i..i + 3] == [colour.0, colour.1, colour.2]) as usize;
            }
        }
        count
    }

    #[test]
    fn every_panel_shows_its_data_or_says_it_has_none() {
        let root = tmp("panels");
        let with = run(&root, "with", 0, 30, true);
        let without = run(&root, "without", 0, 30, false);
        let out = root.join("p.png");
        plot_runs(std::slice::from_ref(&with), &out, XAxis::Episodes).unwrap();
        let png = fs::read(&out).unwrap();
        for k in 0..6 {
            assert!(
                count_in_panel(&png, 1, k, colour(0)) > 100,
                "panel {k} has no line"
            );
        }
        plot_runs(&[without], &out, XAxis::Steps).unwrap();
        let png = fs::read(&out).unwrap();
        let note = RGBColor(120, 120, 120);
        for k in [0, 1, 5] {
            assert!(
                count_in_panel(&png, 1, k, colour(0)) > 100,
                "panel {k} has no line"
            );
        }
        for k in [2, 3, 4] {
            assert_eq!(count_in_panel(&png, 1, k, colour(0)), 0, "panel {k}");
            assert!(
                count_in_panel(&png, 1, k, note) > 20,
                "panel {k} has no note"
            );
        }
        write_run_plots(&with).unwrap();
        let svg = fs::read_to_string(with.join("training-progress.svg")).unwrap();
        assert!(
            svg.contains("Evaluation success rate") && svg.contains("\nexp\n</text>"),
            "{svg:.300}"
        );
        assert!(with.join("training-progress.png").is_file());
        fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn bad_run_folders_are_named_errors() {
        let root = tmp("bad");
        let out = root.join("p.png");
        let e = plot_runs(&[root.join("missing")], &out, XAxis::Episodes).unwrap_err();
        assert!(e.to_string().contains("missing does not exist"), "{e}");
        let empty = root.join("empty");
        fs::create_dir_all(&empty).unwrap();
        let e = plot_runs(&[empty], &out, XAxis::Episodes)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cannot read") && e.contains("episodes.csv"),
            "{e}"
        );
        let dir = run(&root, "r", 0, 3, true);
        fs::write(dir.join("evaluations.csv"), "episode,reward\n").unwrap();
        let e = plot_runs(std::slice::from_ref(&dir), &out, XAxis::Episodes)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("evaluations.csv line 1: header \"episode,reward\""),
            "{e}"
        );
        run(&root, "r", 0, 3, true);
        fs::write(dir.join("config.toml"), "name = [").unwrap();
        let e = plot_runs(std::slice::from_ref(&dir), &out, XAxis::Episodes)
            .unwrap_err()
            .to_string();
        assert!(e.contains("config.toml is not a readable config"), "{e}");
        let e = plot_runs(&[dir], &root.join("p.pdf"), XAxis::Episodes)
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"pdf\""), "{e}");
        assert!(matches!(
            plot_runs(&[], &out, XAxis::Episodes),
            Err(ReportError::NoRuns)
        ));
        assert!(!out.exists());
        fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn extreme_values_neither_hang_nor_fail() {
        // Infinite axis spans make plotters loop forever; huge and non-finite values must not.
        let dir = tmp("extreme");
        let e = format!(
            "{EPISODES_HEADER}\n1,1e308,1,0,-1e308,1,1,NaN,inf,NaN,0\n2,-1e308,1,0,1e308,1,2,NaN,-inf,NaN,0\n"
        );
        fs::write(dir.join("episodes.csv"), e).unwrap();
        fs::write(
            dir.join("evaluations.csv"),
            format!("{EVALUATIONS_HEADER}\n1,1,1e-300,0,0,1\n"),
        )
        .unwrap();
        plot_runs(
            std::slice::from_ref(&dir),
            &dir.join("p.png"),
            XAxis::Episodes,
        )
        .unwrap();
        plot_runs(std::slice::from_ref(&dir), &dir.join("p.svg"), XAxis::Steps).unwrap();
        fs::remove_dir_all(dir).unwrap();
    }
}
