//! report › plot: MATLAB's training monitor, drawn from run folders — episode and average
//! reward, Episode Q0, the evaluator's statistic, success rate and mean steps, and ε, against
//! episodes or environment steps. Several runs share one figure; runs whose `config.toml`
//! differs only in `seed` are one group, drawn as its mean with a shaded min–max band over the
//! runs present at each point, each run to its own end. For PickPlace runs the planner's
//! optimum is drawn dashed: the optimal mean steps of the evaluator's starts and V* under the
//! Q0 panel ([`crate::optimum::reference`]).

use std::collections::{BTreeSet, HashMap};
use std::fs;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::prelude::*;
use plotters::style::text_anchor::HPos;

use super::canvas::Canvas;
use super::{
    FAMILY, Format, ReportError, RgbImage, draw_error, fonts, series_colour as colour, text_style,
};
use crate::config::TrainConfig;
use crate::optimum::reference::{self, OptimumReference};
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

impl std::str::FromStr for XAxis {
    type Err = String;
    fn from_str(s: &str) -> Result<XAxis, String> {
        match s {
            "episodes" => Ok(XAxis::Episodes),
            "steps" => Ok(XAxis::Steps),
            other => Err(format!(
                "unknown x axis {other:?}: expected \"episodes\" or \"steps\""
            )),
        }
    }
}

impl XAxis {
    /// The names [`XAxis`] parses from, in order.
    pub const NAMES: [&'static str; 2] = ["episodes", "steps"];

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
    /// The config, when it is one this version reads (for the reference lines).
    config: Option<TrainConfig>,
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
    crate::run::RunFolder::open(dir).map_err(|e| ReportError::RunFormat {
        detail: e.to_string(),
    })?;
    let episodes = read_episodes(&dir.join("episodes.csv"))?;
    let evaluations = read_evaluations(&dir.join("evaluations.csv"))?;
    let path = dir.join("config.toml");
    let (name, key, config) = if path.is_file() {
        let config_error = |detail: String| ReportError::Config {
            path: path.display().to_string(),
            detail,
        };
        let text = fs::read_to_string(&path).map_err(|e| config_error(e.to_string()))?;
        let mut table: toml::Table = text.parse().map_err(|e| config_error(format!("{e}")))?;
        table.remove("seed");
        let name = match table.get("name") {
            Some(toml::Value::String(s)) => s.clone(),
            _ => folder.clone(),
        };
        (name, Some(table), TrainConfig::from_toml(&text).ok())
    } else {
        (folder.clone(), None, None)
    };
    Ok(Run {
        folder,
        name,
        key,
        config,
        episodes,
        evaluations,
    })
}

/// A value per x: the mean over the runs present there, the range they span, and how many
/// they are.
#[derive(Clone, Debug, Default, PartialEq)]
struct Band {
    x: Vec<f64>,
    mean: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    count: Vec<usize>,
}

/// Rows matched across a group's runs: `aligned[i]` holds the row for point i of each run that
/// has one.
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
            band.count.push(rows.len());
        }
        band
    }
}

/// The x of each aligned point: its episode, or the mean step count of the runs present (never
/// decreasing: a run that ends can only lower that mean).
fn x_values<R>(
    aligned: &Aligned<R>,
    x_axis: XAxis,
    episode: fn(&R) -> u64,
    steps: fn(&R) -> u64,
) -> Vec<f64> {
    let mut last = f64::NEG_INFINITY;
    aligned
        .iter()
        .map(|rows| match x_axis {
            XAxis::Episodes => episode(rows[0]) as f64,
            XAxis::Steps => {
                let mean = rows.iter().map(|r| steps(r) as f64).sum::<f64>() / rows.len() as f64;
                last = last.max(mean);
                last
            }
        })
        .collect()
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
    /// The planner's reference lines for the group's config.
    optimum: OptimumReference,
}

impl Group {
    /// Aggregates `runs` (the seeds of one experiment): episodes by index and evaluations by
    /// episode, each point over the runs that have it, so every run is drawn to its end.
    fn new(label: String, runs: &[&Run], x_axis: XAxis, optimum: &mut OptimumOf<'_>) -> Group {
        let len = runs.iter().map(|r| r.episodes.len()).max().unwrap_or(0);
        let episodes: Aligned<EpisodeRecord> = (0..len)
            .map(|i| runs.iter().filter_map(|r| r.episodes.get(i)).collect())
            .collect();
        let by_episode: Vec<HashMap<u64, &EvaluationRecord>> = runs
            .iter()
            .map(|r| r.evaluations.iter().map(|e| (e.episode, e)).collect())
            .collect();
        let after: BTreeSet<u64> = by_episode.iter().flat_map(|m| m.keys().copied()).collect();
        let evaluations: Aligned<EvaluationRecord> = after
            .iter()
            .map(|k| {
                by_episode
                    .iter()
                    .filter_map(|m| m.get(k).copied())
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
            optimum: runs
                .first()
                .and_then(|r| r.config.as_ref())
                .map(optimum)
                .unwrap_or_default(),
        }
    }
}

/// Where the runs of a group end, when not all at once: "; 2 after episode 1210, 1 after 1500"
/// (how many runs the band covers from there on).
fn coverage(runs: &[&Run]) -> String {
    let mut ends: Vec<usize> = runs.iter().map(|r| r.episodes.len()).collect();
    ends.sort_unstable();
    let parts: Vec<String> = ends
        .windows(2)
        .enumerate()
        .filter(|(_, w)| w[0] < w[1])
        .map(|(k, w)| (ends.len() - k - 1, w[0]))
        .enumerate()
        .map(|(j, (left, end))| match j {
            0 => format!("{left} after episode {end}"),
            _ => format!("{left} after {end}"),
        })
        .collect();
    if parts.is_empty() {
        String::new()
    } else {
        format!("; {}", parts.join(", "))
    }
}

/// Groups runs by their config without `seed` (a run without `config.toml` stands alone) and
/// labels each group with its config's name, the run count when several (and where runs end
/// early), and — when two groups would share a label — the folder name instead.
fn group(runs: &[Run], x_axis: XAxis, optimum: &mut OptimumOf<'_>) -> Vec<Group> {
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
        k => format!("{name} ({k} seeds{})", coverage(g)),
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
            Group::new(name, g, x_axis, optimum)
        })
        .collect()
}

/// The reference lines of a config: [`reference::reference`], or a copy kept by a caller that
/// redraws one run's figure many times (the reference costs a V\* per start).
type OptimumOf<'a> = dyn FnMut(&TrainConfig) -> OptimumReference + 'a;

/// `c` a share `t` of the way to white: the light tint per-episode lines are drawn in.
fn tint(c: RGBColor, t: f64) -> RGBColor {
    let mix = |v: u8| (v as f64 + (255.0 - v as f64) * t).round() as u8;
    RGBColor(mix(c.0), mix(c.1), mix(c.2))
}

/// How much lighter a per-episode line is than its group's colour.
const LIGHT: f64 = 0.6;

/// The colour of reference lines shared by every group: a dark grey with a little blue, which
/// no antialiased black text produces.
const REFERENCE_GREY: RGBColor = RGBColor(64, 64, 76);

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

/// The segment from `p` to `q` cut to the box `[x0, x1] × [y0, y1]` (Liang–Barsky), or `None`
/// when no part of it is inside.
fn clip_segment(
    p: (f64, f64),
    q: (f64, f64),
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (q.0 - p.0, q.1 - p.1);
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for (denominator, numerator) in [
        (-dx, p.0 - x0),
        (dx, x1 - p.0),
        (-dy, p.1 - y0),
        (dy, y1 - p.1),
    ] {
        if denominator == 0.0 {
            if numerator < 0.0 {
                return None;
            }
        } else {
            let t = numerator / denominator;
            if denominator < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    let at = |t: f64| (p.0 + t * dx, p.1 + t * dy);
    (t0 <= t1).then(|| (at(t0), at(t1)))
}

/// The parts of the polyline `points` inside the box, each a polyline of its own: nothing is
/// drawn outside a panel's plotting area, over its axes or tick labels.
fn clip(points: &[(f64, f64)], x: (f64, f64), y: (f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let inside = |p: (f64, f64)| p.0 >= x.0 && p.0 <= x.1 && p.1 >= y.0 && p.1 <= y.1;
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    if let [p] = points {
        if inside(*p) {
            out.push(vec![*p]);
        }
        return out;
    }
    let mut open = false;
    for pair in points.windows(2) {
        match clip_segment(pair[0], pair[1], x, y) {
            Some((a, b)) => {
                if !(open && a == pair[0]) {
                    out.push(vec![a]);
                }
                out.last_mut().expect("pushed above").push(b);
                open = b == pair[1];
            }
            None => open = false,
        }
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
    /// Evaluation points get markers.
    markers: bool,
}

impl Line<'_> {
    /// Point `i` has a finite x and mean.
    fn finite(&self, i: usize) -> bool {
        self.band.x[i].is_finite() && self.band.mean[i].is_finite()
    }

    /// The points with a finite x and mean.
    fn points(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.band.x.len()).filter(|&i| self.finite(i))
    }
}

/// A dashed horizontal reference line and its label.
struct ReferenceLine {
    value: f64,
    label: String,
    colour: RGBColor,
}

/// The reference lines `pick` gives each group: one grey line when the groups agree, else one
/// per group in its colour, labelled with the group.
fn reference_lines(
    groups: &[Group],
    pick: fn(&OptimumReference) -> Option<&reference::ReferenceLine>,
) -> Vec<ReferenceLine> {
    let found: Vec<(usize, &reference::ReferenceLine)> = groups
        .iter()
        .enumerate()
        .filter_map(|(k, g)| pick(&g.optimum).map(|r| (k, r)))
        .collect();
    let all_agree = found.windows(2).all(|w| w[0].1 == w[1].1);
    match found.as_slice() {
        [] => Vec::new(),
        [(_, r), ..] if all_agree && found.len() == groups.len() => vec![ReferenceLine {
            value: r.value,
            label: r.label.clone(),
            colour: REFERENCE_GREY,
        }],
        _ => found
            .iter()
            .map(|&(k, r)| ReferenceLine {
                value: r.value,
                label: format!("{}: {}", groups[k].label, r.label),
                colour: colour(k),
            })
            .collect(),
    }
}

/// A panel: its title, y label, lines, reference lines, the note shown when nothing is finite,
/// and a y range it always shows.
struct Panel<'a> {
    title: &'a str,
    y_label: &'a str,
    lines: Vec<Line<'a>>,
    references: Vec<ReferenceLine>,
    empty: &'a str,
    y_include: Option<(f64, f64)>,
}

/// The panels of the figure, in MATLAB's monitor order.
fn panels<'a>(groups: &'a [Group]) -> Vec<Panel<'a>> {
    let line = |k: usize, g: &'a Group, band: fn(&Group) -> &Band| Line {
        band: band(g),
        colour: colour(k),
        shade: g.runs > 1,
        width: 2,
        markers: false,
    };
    let each = |band: fn(&Group) -> &Band, width: u32, markers: bool| -> Vec<Line<'a>> {
        groups
            .iter()
            .enumerate()
            .map(|(k, g)| Line {
                width,
                markers,
                ..line(k, g, band)
            })
            .collect()
    };
    // Every group's light per-episode line first, so that no average is drawn under another
    // group's episodes.
    let mut rewards: Vec<Line<'a>> = groups
        .iter()
        .enumerate()
        .map(|(k, g)| Line {
            colour: tint(colour(k), LIGHT),
            shade: false,
            width: 1,
            ..line(k, g, |g| &g.reward)
        })
        .collect();
    rewards.extend(
        groups
            .iter()
            .enumerate()
            .map(|(k, g)| line(k, g, |g| &g.average_reward)),
    );
    vec![
        Panel {
            title: "Episode reward (light) and average reward (dark)",
            y_label: "Reward",
            lines: rewards,
            references: Vec::new(),
            empty: "no episodes",
            y_include: None,
        },
        Panel {
            title: "Episode Q0",
            y_label: "Q0",
            lines: each(|g| &g.q0, 1, false),
            references: reference_lines(groups, |o| o.v_star.as_ref()),
            empty: "no episodes",
            y_include: None,
        },
        Panel {
            title: "Evaluation statistic",
            y_label: "Statistic",
            lines: each(|g| &g.statistic, 2, true),
            references: Vec::new(),
            empty: "no evaluations",
            y_include: None,
        },
        Panel {
            title: "Evaluation success rate",
            y_label: "Success rate",
            lines: each(|g| &g.success_rate, 2, true),
            references: Vec::new(),
            empty: "no evaluations",
            y_include: Some((0.0, 1.0)),
        },
        Panel {
            title: "Evaluation mean steps",
            y_label: "Steps",
            lines: each(|g| &g.mean_steps, 2, true),
            references: reference_lines(groups, |o| o.mean_steps.as_ref()),
            empty: "no evaluations",
            y_include: None,
        },
        Panel {
            title: "Exploration ε",
            y_label: "ε",
            lines: each(|g| &g.epsilon, 2, false),
            references: Vec::new(),
            empty: "no episodes",
            y_include: None,
        },
    ]
}

/// The smallest and largest finite values, or `None` when there are none. Values are bounded
/// well inside f64, so that an axis span (which plotters divides) stays finite.
fn extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .map(|v| v.clamp(-1e300, 1e300))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    (lo <= hi).then_some((lo, hi))
}

/// A round tick step near `raw`: 1, 2, 2.5 or 5 times a power of ten.
fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let power = 10f64.powf(raw.log10().floor());
    let mantissa = [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .find(|&m| m * power >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0);
    mantissa * power
}

/// Decimals that write multiples of `step` exactly (at most 6).
fn decimals(step: f64) -> usize {
    (0..=6)
        .find(|&d| {
            let scaled = step * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() <= 1e-6 * scaled.abs().max(1.0)
        })
        .unwrap_or(6)
}

/// One axis: its range, its ticks, and the one format all its tick labels share (the same
/// unit — none, "k" or "M" — and the same number of decimals).
#[derive(Clone, Debug, PartialEq)]
struct Axis {
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
    unit: (f64, &'static str),
    decimals: usize,
}

impl Axis {
    /// An axis over the data range `(lo, hi)`: padded by `pad` of the span at each end, and
    /// widened to the next tick where that adds at most a tenth of the span more, with about
    /// `target` ticks at round numbers.
    fn new((lo, hi): (f64, f64), pad: f64, target: usize) -> Axis {
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            let d = 0.5_f64.max(lo.abs() * 0.05);
            (lo - d, hi + d)
        };
        let span = hi - lo;
        let step = nice_step(span / target as f64);
        let (mut a, mut b) = (lo - pad * span, hi + pad * span);
        let (snap_a, snap_b) = ((a / step).floor() * step, (b / step).ceil() * step);
        if a - snap_a <= 0.1 * span {
            a = snap_a;
        }
        if snap_b - b <= 0.1 * span {
            b = snap_b;
        }
        let (first, last) = ((a / step).ceil(), (b / step).floor());
        let ticks: Vec<f64> = (0..=((last - first).clamp(0.0, 100.0) as usize))
            .map(|k| (first + k as f64) * step)
            .filter(|t| (a..=b).contains(t))
            .collect();
        let big = ticks.iter().fold(0.0_f64, |m, t| m.max(t.abs()));
        let unit = if big >= 1e7 {
            (1e6, "M")
        } else if big >= 1e4 {
            (1e3, "k")
        } else {
            (1.0, "")
        };
        Axis {
            lo: a,
            hi: b,
            ticks,
            unit,
            decimals: decimals(step / unit.0),
        }
    }

    /// The label of tick `v`.
    fn label(&self, v: f64) -> String {
        let d = self.decimals;
        let s = format!("{:.d$}", v / self.unit.0);
        let s = match s.strip_prefix('-') {
            Some(rest) if rest.bytes().all(|b| b == b'0' || b == b'.') => rest.to_string(),
            _ => s,
        };
        if s.bytes().all(|b| b == b'0' || b == b'.') {
            s // zero needs no unit
        } else {
            format!("{s}{}", self.unit.1)
        }
    }
}

/// The axis as plotters' coordinate: a linear map whose key points are exactly the ticks.
impl Ranged for Axis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let share = (v - self.lo) / (self.hi - self.lo);
        let length = (limit.1 - limit.0) as f64;
        // Far outside values (which clipping keeps from being drawn) stay representable.
        limit.0 + (length * share.clamp(-10.0, 10.0) + 1e-3).floor() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() || hint.max_num_points() == 0 {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

impl ValueFormatter<f64> for Axis {
    fn format_ext(&self, v: &f64) -> String {
        self.label(*v)
    }
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A panel's chart: both axes are [`Axis`].
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<Axis, Axis>>;

/// One panel: its frame, axes and mesh, then its lines and reference lines — or, when no point
/// is finite, an empty frame with the panel's note.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    x_axis: XAxis,
) -> DrawResult<DB> {
    let PanelAxes {
        x: xa,
        y: ya,
        empty,
    } = panel_axes(panel);
    let (bx, by) = ((xa.lo, xa.hi), (ya.lo, ya.hi));
    let mut chart = ChartBuilder::on(area)
        .caption(panel.title, (FAMILY, 20))
        .margin(10)
        .margin_right(24)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(xa.clone(), ya.clone())?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_axis.label())
        .y_desc(panel.y_label)
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225));
    if empty {
        // An empty frame: axes without ticks, and the note.
        mesh.disable_mesh().x_labels(0).y_labels(0).draw()?;
        let note = text_style(20.0, RGBColor(120, 120, 120), HPos::Center);
        chart.draw_series(std::iter::once(Text::new(
            panel.empty.to_string(),
            ((bx.0 + bx.1) / 2.0, (by.0 + by.1) / 2.0),
            note,
        )))?;
        return Ok(());
    }
    mesh.draw()?;
    draw_lines(&mut chart, panel, bx, by)?;
    draw_references(&mut chart, panel, bx)
}

/// A panel's axes, and whether it has nothing to draw.
struct PanelAxes {
    x: Axis,
    y: Axis,
    /// No line has a finite point: the axes span 0…1.
    empty: bool,
}

/// The axes of `panel`: x over its lines' finite points, y over their means (and shaded
/// ranges), its reference lines and the range it always shows.
fn panel_axes(panel: &Panel) -> PanelAxes {
    let x_data = extent(
        panel
            .lines
            .iter()
            .flat_map(|l| l.points().map(|i| l.band.x[i])),
    );
    let y_data = extent(panel.lines.iter().flat_map(|l| {
        let b = l.band;
        l.points().flat_map(move |i| {
            if l.shade {
                [b.mean[i], b.lo[i], b.hi[i]]
            } else {
                [b.mean[i]; 3]
            }
        })
    }));
    let (x_data, y_data) = match (x_data, y_data) {
        (Some(x), Some(y)) => (Some(x), Some(y)),
        _ => (None, None),
    };
    let y_shown = y_data.and_then(|(lo, hi)| {
        let refs = panel.references.iter().map(|r| r.value);
        let include = panel.y_include.into_iter().flat_map(|(a, b)| [a, b]);
        extent([lo, hi].into_iter().chain(refs).chain(include))
    });
    PanelAxes {
        x: Axis::new(x_data.unwrap_or((0.0, 1.0)), 0.02, 7),
        y: Axis::new(y_shown.unwrap_or((0.0, 1.0)), 0.06, 6),
        empty: x_data.is_none(),
    }
}

/// The panel's lines inside the plotting area `bx` × `by`: each band's shaded min–max range
/// (groups of several runs), its mean broken at non-finite points and clipped, and markers at
/// evaluation points.
fn draw_lines<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    panel: &Panel,
    bx: (f64, f64),
    by: (f64, f64),
) -> DrawResult<DB> {
    for line in &panel.lines {
        let b = line.band;
        let at = |i: usize, y: &[f64]| (b.x[i], y[i].clamp(by.0, by.1));
        if line.shade {
            let fill = line.colour.mix(0.2).filled();
            let ok = |i: usize| b.x[i].is_finite() && b.lo[i].is_finite() && b.hi[i].is_finite();
            for idx in stretches(b.x.len(), ok) {
                let mut outline: Vec<(f64, f64)> = idx.iter().map(|&i| at(i, &b.hi)).collect();
                outline.extend(idx.iter().rev().map(|&i| at(i, &b.lo)));
                chart.draw_series(std::iter::once(Polygon::new(outline, fill)))?;
            }
        }
        let style = line.colour.stroke_width(line.width);
        for idx in stretches(b.x.len(), |i| line.finite(i)) {
            let points: Vec<(f64, f64)> = idx.iter().map(|&i| (b.x[i], b.mean[i])).collect();
            for part in clip(&points, bx, by) {
                chart.draw_series(LineSeries::new(part, style))?;
            }
            if line.markers {
                let inside = points
                    .iter()
                    .filter(|p| p.1 >= by.0 && p.1 <= by.1)
                    .map(|&p| Circle::new(p, 3, line.colour.filled()));
                chart.draw_series(inside)?;
            }
        }
    }
    Ok(())
}

/// The data points of the panel's lines in pixels, for placing the labels where they hide the
/// least.
fn data_pixels<DB: DrawingBackend>(chart: &Chart<'_, DB>, panel: &Panel) -> Vec<(i32, i32)> {
    panel
        .lines
        .iter()
        .flat_map(|l| {
            let b = l.band;
            stretches(b.x.len(), |i| l.finite(i))
                .into_iter()
                .flatten()
                .map(move |i| (b.x[i], b.mean[i]))
        })
        .map(|p| chart.backend_coord(&p))
        .collect()
}

/// Room for the reference lines' labels: a panel's plotting area in pixels, its data points
/// and the boxes of the labels placed so far.
struct LabelSpace {
    px: std::ops::Range<i32>,
    py: std::ops::Range<i32>,
    data: Vec<(i32, i32)>,
    taken: Vec<[i32; 4]>,
}

impl LabelSpace {
    /// The box of a `w` × `h` label for the line at pixel height `y`: above or below the line,
    /// at its left or right end, the place covering the fewest data points and no other label,
    /// inside the plotting area. The box is taken from then on.
    fn place(&mut self, w: i32, h: i32, y: i32) -> [i32; 4] {
        let (px, py) = (&self.px, &self.py);
        let place = |(left, above): (bool, bool)| {
            let x0 = if left { px.start + 6 } else { px.end - 6 - w };
            let y0 = if above { y - 4 - h } else { y + 4 };
            [x0, y0, x0 + w, y0 + h]
        };
        let cost = |b: &[i32; 4]| {
            let covered = self
                .data
                .iter()
                .filter(|p| p.0 >= b[0] && p.0 <= b[2] && p.1 >= b[1] && p.1 <= b[3])
                .count();
            let outside = b[1] < py.start || b[3] > py.end;
            let overlaps = self
                .taken
                .iter()
                .any(|t| b[0] < t[2] && t[0] < b[2] && b[1] < t[3] && t[1] < b[3]);
            covered + (outside || overlaps) as usize * 1_000_000
        };
        let candidates = [(true, true), (true, false), (false, true), (false, false)];
        let best = candidates
            .into_iter()
            .map(place)
            .min_by_key(cost)
            .expect("four candidates");
        self.taken.push(best);
        best
    }
}

/// The panel's reference lines, dashed across the plotting area `bx`, each labelled on a white
/// box where it hides the least ([`LabelSpace::place`]).
fn draw_references<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    panel: &Panel,
    bx: (f64, f64),
) -> DrawResult<DB> {
    let data = data_pixels(chart, panel);
    let (px, py) = chart.plotting_area().get_pixel_range();
    let font = (FAMILY, LABEL_SIZE).into_font();
    let mut space = LabelSpace {
        px,
        py,
        data,
        taken: Vec::new(),
    };
    for r in &panel.references {
        let style = r.colour.stroke_width(2);
        chart.draw_series(DashedLineSeries::new(
            [(bx.0, r.value), (bx.1, r.value)],
            8,
            5,
            style,
        ))?;
        let (w, h) = font
            .box_size(&r.label)
            .unwrap_or((8 * r.label.len() as u32, 13));
        let (w, h) = (w as i32 + 6, h as i32 + 2);
        let y = chart.backend_coord(&(bx.0, r.value)).1;
        let best = space.place(w, h, y);
        let anchor = (bx.0, r.value);
        let at = chart.backend_coord(&anchor);
        let (dx, dy) = (best[0] - at.0, best[1] - at.1);
        let label = text_style(LABEL_SIZE, r.colour, HPos::Left);
        chart.draw_series(std::iter::once(
            EmptyElement::at(anchor)
                + Rectangle::new([(dx, dy), (dx + w, dy + h)], WHITE.mix(0.85).filled())
                + Text::new(r.label.clone(), (dx + 3, dy + h / 2), label),
        ))?;
    }
    Ok(())
}

/// Text size of the reference lines' labels.
const LABEL_SIZE: f64 = 13.0;

// Figure layout in pixels.
const WIDTH: u32 = 1400;
const TITLE_H: u32 = 44;
const LEGEND_ROW: u32 = 26;
const LEGEND_LEFT: i32 = 40;
const SWATCH: u32 = 40;
const PANEL_H: u32 = 330;

/// What a legend entry shows beside its label.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Swatch {
    /// Group k's line (and band).
    Group(usize),
    /// What the shading means.
    Shade,
    /// What the dashed lines mean.
    Dashed,
}

/// One legend entry.
struct Entry {
    label: String,
    swatch: Swatch,
    row: usize,
    x: i32,
}

/// The legend entries packed into rows of the figure's width.
fn legend(groups: &[Group]) -> Vec<Entry> {
    let mut items: Vec<(String, Swatch)> = groups
        .iter()
        .enumerate()
        .map(|(k, g)| (g.label.clone(), Swatch::Group(k)))
        .collect();
    if groups.iter().any(|g| g.runs > 1) {
        items.push((
            "shaded: min–max over the seeds still running".into(),
            Swatch::Shade,
        ));
    }
    let optimum = |g: &Group| g.optimum.mean_steps.is_some() || g.optimum.v_star.is_some();
    if groups.iter().any(optimum) {
        items.push((
            "dashed: optimum by the exact planner".into(),
            Swatch::Dashed,
        ));
    }
    let font = (FAMILY, 16).into_font();
    let (mut row, mut x) = (0, LEGEND_LEFT);
    let mut entries = Vec::new();
    for (label, swatch) in items {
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
            swatch,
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
    let grey = RGBColor(100, 100, 100);
    for e in entries {
        let y = (TITLE_H + e.row as u32 * LEGEND_ROW + LEGEND_ROW / 2) as i32;
        let (x, w) = (e.x, SWATCH as i32);
        let band = |c: RGBAColor| Rectangle::new([(x, y - 8), (x + w, y + 8)], c.filled());
        let ink = match e.swatch {
            Swatch::Group(k) => {
                if groups[k].runs > 1 {
                    root.draw(&band(colour(k).mix(0.2)))?;
                }
                root.draw(&PathElement::new(
                    vec![(x, y), (x + w, y)],
                    colour(k).stroke_width(3),
                ))?;
                BLACK
            }
            Swatch::Shade => {
                root.draw(&band(grey.mix(0.2)))?;
                grey
            }
            Swatch::Dashed => {
                for dash in [(x, x + 14), (x + 20, x + 34)] {
                    root.draw(&PathElement::new(
                        vec![(dash.0, y), (dash.1, y)],
                        REFERENCE_GREY.stroke_width(2),
                    ))?;
                }
                grey
            }
        };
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
    fn read(
        runs: &[PathBuf],
        x_axis: XAxis,
        optimum: &mut OptimumOf<'_>,
    ) -> Result<Figure, ReportError> {
        if runs.is_empty() {
            return Err(ReportError::NoRuns);
        }
        fonts()?;
        let runs = runs
            .iter()
            .map(|r| read_run(r))
            .collect::<Result<Vec<_>, _>>()?;
        let groups = group(&runs, x_axis, optimum);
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
/// each point over the runs that reach it, labelled e.g. "fast-1obj (5 seeds)" (with where
/// runs end early: "(3 seeds; 2 after episode 1210, 1 after 1500)"). PickPlace runs whose
/// config this version reads get the planner's optimum as dashed reference lines.
pub fn plot_runs(runs: &[PathBuf], out: &Path, x: XAxis) -> Result<(), ReportError> {
    let format = Format::of(out)?;
    let bytes = Figure::read(runs, x, &mut reference::reference)?.render(format)?;
    Ok(write_atomic(out, &bytes)?)
}

/// Writes `training-progress.png` and `training-progress.svg` (against episodes) into the run
/// folder `run_dir`.
pub fn write_run_plots(run_dir: &Path) -> Result<(), ReportError> {
    write_plots(run_dir, &mut reference::reference)
}

fn write_plots(run_dir: &Path, optimum: &mut OptimumOf<'_>) -> Result<(), ReportError> {
    let figure = Figure::read(&[run_dir.to_path_buf()], XAxis::Episodes, optimum)?;
    for (name, format) in [
        ("training-progress.png", Format::Png),
        ("training-progress.svg", Format::Svg),
    ] {
        write_atomic(&run_dir.join(name), &figure.render(format)?)?;
    }
    Ok(())
}

/// Refreshes per redraw of the training-progress plots while training.
const PLOT_EVERY: u64 = 4;

/// The training-progress plots of a run as an observer of its session: redrawn at every fourth
/// refresh of the run folder's files (the first included), so a user can open them mid-run,
/// and once more when training has ended, before `summary.json` is written (a process killed
/// after its summary leaves its pictures complete). A plot that cannot be drawn is a warning, kept for the
/// caller to show ([`RunPlots::take_warnings`]), never the end of a run.
#[derive(Debug, Default)]
pub struct RunPlots {
    warnings: Vec<String>,
    /// The run's reference lines, computed once (it was every redraw: 8–9 % of `fast-2obj`'s
    /// time in the performance issue's profile).
    optimum: Option<(TrainConfig, OptimumReference)>,
    /// The reference lines of the run's config being computed on a thread of their own
    /// ([`RunPlots::for_run`]), taken at the first redraw.
    pending: Option<(TrainConfig, std::thread::JoinHandle<OptimumReference>)>,
}

impl RunPlots {
    /// The observer; it computes the reference lines at the first redraw.
    pub fn new() -> RunPlots {
        RunPlots::default()
    }

    /// The observer of a run of `config`: its reference lines (V\* over the reset law's
    /// starts, the planner's optimum — about half a second on (2,6)) are computed at once on a
    /// second thread, beside training, so the first redraw finds them ready. They are a pure
    /// function of the config: the figures are the same as [`RunPlots::new`]'s.
    pub fn for_run(config: &TrainConfig) -> RunPlots {
        let owned = config.clone();
        let handle = std::thread::Builder::new()
            .name("optimum-reference".into())
            .spawn(move || reference::reference(&owned))
            .ok();
        RunPlots {
            warnings: Vec::new(),
            optimum: None,
            pending: handle.map(|h| (config.clone(), h)),
        }
    }

    /// The reference lines of the pending thread, kept as the cached ones (a thread that
    /// panicked leaves them to be computed again where they are needed).
    fn settle_pending(&mut self) {
        if let Some((config, handle)) = self.pending.take()
            && let Ok(o) = handle.join()
        {
            self.optimum = Some((config, o));
        }
    }

    /// The warnings of plots that could not be drawn since the last call.
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    fn draw(&mut self, root: &Path) {
        self.settle_pending();
        let cache = &mut self.optimum;
        let mut optimum = |config: &TrainConfig| match cache {
            Some((c, o)) if c == config => o.clone(),
            _ => {
                let o = reference::reference(config);
                *cache = Some((config.clone(), o.clone()));
                o
            }
        };
        if let Err(e) = write_plots(root, &mut optimum) {
            let warning = format!("training-progress plot not written: {e}");
            if !self.warnings.contains(&warning) {
                self.warnings.push(warning);
            }
        }
    }
}

/// A run that ended before its first redraw still waits for its reference thread: nothing of
/// a run outlives it.
impl Drop for RunPlots {
    fn drop(&mut self) {
        if let Some((_, handle)) = self.pending.take() {
            let _ = handle.join();
        }
    }
}

impl crate::session::Observer for RunPlots {
    fn on_event(&mut self, _event: &crate::train::Event<'_>) -> anyhow::Result<()> {
        Ok(())
    }

    fn on_refresh(&mut self, root: &Path, refresh: crate::session::Refresh) -> anyhow::Result<()> {
        match refresh {
            crate::session::Refresh::During(n) if n % PLOT_EVERY != 1 => {}
            _ => self.draw(root),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::records::{EPISODES_HEADER, EVALUATIONS_HEADER, RecordWriter};

    /// A fresh temporary folder for one test.
    fn tmp(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("pickplace-plot-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Episode `i` of a fixture run: reward rising with `i` and `seed` (the average 3 below),
    /// a NaN loss first.
    fn episode(i: u64, seed: u64, q0: f32) -> EpisodeRecord {
        let r = -20.0 + i as f64 + seed as f64;
        EpisodeRecord {
            episode: i,
            reward: r,
            steps: 10,
            success: false,
            average_reward: r - 3.0,
            average_steps: 10.0,
            total_steps: 10 * i,
            q0,
            epsilon: 0.99_f64.powi(i as i32),
            mean_loss: if i == 1 { f32::NAN } else { 0.5 },
            wall_seconds: 0.001,
        }
    }

    /// Writes a run folder: `episodes`, and `evaluations` unless empty, through the records
    /// writer, with a (1,3) config of `seed`.
    fn write_run(
        root: &Path,
        name: &str,
        seed: u64,
        episodes: &[EpisodeRecord],
        evaluations: &[EvaluationRecord],
    ) -> PathBuf {
        let dir = root.join(name);
        fs::create_dir_all(&dir).unwrap();
        let mut e = RecordWriter::<EpisodeRecord>::in_memory();
        episodes.iter().for_each(|r| e.append(r).unwrap());
        fs::write(dir.join("episodes.csv"), e.bytes()).unwrap();
        let mut v = RecordWriter::<EvaluationRecord>::in_memory();
        evaluations.iter().for_each(|r| v.append(r).unwrap());
        fs::write(dir.join("evaluations.csv"), v.bytes()).unwrap();
        let config =
            format!("name = \"exp\"\nseed = {seed}\n\n[env]\nobjects = 1\nlocations = 3\n");
        fs::write(dir.join("config.toml"), config).unwrap();
        dir
    }

    /// A run folder with `episodes` rows (Q0 falling) and an evaluation every 5 episodes when
    /// `evaluations`.
    fn run(root: &Path, name: &str, seed: u64, episodes: u64, evaluations: bool) -> PathBuf {
        let rows: Vec<EpisodeRecord> = (1..=episodes)
            .map(|i| episode(i, seed, -0.1 * i as f32))
            .collect();
        let evals: Vec<EvaluationRecord> = (1..=episodes)
            .filter(|i| evaluations && i % 5 == 0)
            .map(|i| {
                let r = -20.0 + i as f64 + seed as f64;
                EvaluationRecord {
                    episode: i,
                    total_steps: 10 * i,
                    statistic: r,
                    mean_reward: r,
                    success_rate: i as f64 / episodes as f64,
                    mean_steps: 4.5,
                }
            })
            .collect();
        write_run(root, name, seed, &rows, &evals)
    }

    /// The observer keeps the run's reference lines from its first redraw (counted through the
    /// reference function it is handed) and draws exactly what `write_run_plots` draws.
    #[test]
    fn the_plots_observer_computes_the_optimum_reference_once_and_draws_the_same_figure() {
        let root = tmp("cached");
        let dir = run(&root, "a", 0, 12, true);
        write_run_plots(&dir).unwrap();
        let fresh = fs::read(dir.join("training-progress.svg")).unwrap();
        let mut plots = RunPlots::new();
        for episodes in [12, 14, 16] {
            run(&root, "a", 0, episodes, true);
            plots.draw(&dir);
            assert!(plots.take_warnings().is_empty());
        }
        let (config, cached) = plots.optimum.clone().unwrap();
        assert_eq!(cached, reference::reference(&config));
        assert!(cached.v_star.is_some());
        // Redrawn from the first run's files, the cached figure is byte for byte the fresh one.
        run(&root, "a", 0, 12, true);
        plots.draw(&dir);
        assert_eq!(fs::read(dir.join("training-progress.svg")).unwrap(), fresh);
        let mut calls = 0;
        let mut counted = |c: &TrainConfig| {
            calls += 1;
            reference::reference(c)
        };
        write_plots(&dir, &mut counted).unwrap();
        assert_eq!(calls, 1);
        fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn seeds_of_one_config_form_a_group_drawn_to_each_run_s_end() {
        let root = tmp("group");
        let dirs = [
            run(&root, "a", 0, 12, true),
            run(&root, "b", 1, 10, true),
            run(&root, "c", 2, 11, true),
        ];
        let runs: Vec<Run> = dirs.iter().map(|d| read_run(d).unwrap()).collect();
        let groups = group(&runs, XAxis::Episodes, &mut reference::reference);
        assert_eq!(groups.len(), 1);
        let g = &groups[0];
        assert_eq!(
            (g.label.as_str(), g.runs),
            ("exp (3 seeds; 2 after episode 10, 1 after 11)", 3)
        );
        assert_eq!(g.reward.x, (1..=12).map(|i| i as f64).collect::<Vec<_>>());
        // Episode 1: rewards −19, −18, −17; episode 11 of runs a and c: −9, −7; 12 of a: −8.
        assert_eq!(
            (g.reward.mean[0], g.reward.lo[0], g.reward.hi[0]),
            (-18.0, -19.0, -17.0)
        );
        assert_eq!((g.reward.mean[10], g.reward.lo[10]), (-8.0, -9.0));
        assert_eq!((g.reward.mean[11], g.reward.hi[11]), (-8.0, -8.0));
        assert_eq!(g.reward.count[9..], [3, 2, 1]);
        // Evaluations after episodes 5 and 10 are in all three runs.
        assert_eq!(g.statistic.x, [5.0, 10.0]);
        assert_eq!(g.statistic.count, [3, 3]);
        let steps = group(&runs, XAxis::Steps, &mut reference::reference);
        assert_eq!(steps[0].reward.x[2], 30.0);

        // Two other configs with one name: both fall back to their folder names.
        let mut runs = runs;
        for (name, locations) in [("d", 4), ("e", 5)] {
            let dir = run(&root, name, 0, 5, false);
            let config = format!("name = \"solo\"\nseed = 0\n\n[env]\nlocations = {locations}\n");
            fs::write(dir.join("config.toml"), config).unwrap();
            runs.push(read_run(&dir).unwrap());
        }
        let labels: Vec<String> = group(&runs, XAxis::Episodes, &mut reference::reference)
            .into_iter()
            .map(|g| g.label)
            .collect();
        assert_eq!(
            labels,
            ["exp (3 seeds; 2 after episode 10, 1 after 11)", "d", "e"]
        );
        fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn axes_are_padded_with_one_tick_format_each() {
        let labels = |a: &Axis| a.ticks.iter().map(|&t| a.label(t)).collect::<Vec<_>>();
        // Rewards −156…−12 (a fast-2obj run): ticks every 25, widened to 0 and −175 since that
        // adds less than a tenth of the span beyond the 6 % padding.
        let reward = Axis::new((-156.0, -12.0), 0.06, 6);
        assert_eq!((reward.lo, reward.hi), (-175.0, 0.0));
        assert_eq!(labels(&reward)[..3], ["-175", "-150", "-125"]);
        // 0…12,000 steps: all in thousands, never "8000" beside "10k".
        let steps = Axis::new((30.0, 12_000.0), 0.02, 7);
        assert_eq!(
            labels(&steps),
            ["0", "2k", "4k", "6k", "8k", "10k", "12k"],
            "{steps:?}"
        );
        let episodes = Axis::new((1.0, 2000.0), 0.02, 7);
        assert_eq!(labels(&episodes), ["0", "500", "1000", "1500", "2000"]);
        // A success rate: the same decimals on every tick, padding around 0 and 1.
        let rate = Axis::new((0.0, 1.0), 0.06, 6);
        assert_eq!(labels(&rate), ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        assert!(rate.lo < 0.0 && rate.hi > 1.0);
        // Steps of 2.5 need a decimal everywhere; 35 million is in M.
        let fine = Axis::new((0.0, 14.0), 0.0, 6);
        assert_eq!(labels(&fine)[..3], ["0.0", "2.5", "5.0"]);
        assert_eq!(Axis::new((0.0, 3.5e7), 0.0, 7).label(3.5e7), "35M");
        // A constant series gets a range around it; ticks stay few on huge spans.
        let flat = Axis::new((-3.0, -3.0), 0.06, 6);
        assert!(flat.lo < -3.0 && flat.hi > -3.0);
        assert!(Axis::new((-1e300, 1e300), 0.06, 6).ticks.len() <= 12);
    }

    #[test]
    fn lines_are_clipped_to_the_plotting_area() {
        let (x, y) = ((0.0, 10.0), (0.0, 1.0));
        // Inside: unchanged, one piece.
        let inside = [(1.0, 0.5), (2.0, 0.6), (3.0, 0.4)];
        assert_eq!(clip(&inside, x, y), vec![inside.to_vec()]);
        // Dipping below the box: cut where it leaves and re-enters, two pieces.
        let dip = [(0.0, 0.5), (2.0, -0.5), (4.0, 0.5)];
        assert_eq!(
            clip(&dip, x, y),
            vec![vec![(0.0, 0.5), (1.0, 0.0)], vec![(3.0, 0.0), (4.0, 0.5)]]
        );
        // Wholly outside: nothing.
        assert!(clip(&[(1.0, 2.0), (2.0, 3.0)], x, y).is_empty());
        assert_eq!(clip(&[(1.0, 0.5)], x, y), vec![vec![(1.0, 0.5)]]);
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

    /// The decoded picture: width, height, RGB bytes.
    fn decode(png: &[u8]) -> (u32, u32, Vec<u8>) {
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    }

    /// Pixels of exactly `colour` in rows `rows` (relative to the panel) of the picture's panel
    /// `k` (row-major, 3 × 2).
    fn count_in_panel(
        png: &[u8],
        legend_rows: u32,
        k: u32,
        rows: std::ops::Range<u32>,
        colour: RGBColor,
    ) -> usize {
        count_matching(png, legend_rows, k, rows, |p| {
            p == [colour.0, colour.1, colour.2]
        })
    }

    /// Pixels of `colour` blended at most 40 % with white (a thin line's antialiasing).
    fn count_near(png: &[u8], k: u32, colour: RGBColor) -> usize {
        let c = [colour.0, colour.1, colour.2].map(f64::from);
        count_matching(png, 1, k, ALL, |p| {
            // The share of white, from the channel with the most room for it.
            let j = (0..3)
                .max_by(|&a, &b| c[a].total_cmp(&c[b]).reverse())
                .unwrap();
            let t = (p[j] as f64 - c[j]) / (255.0 - c[j]);
            (0.0..=0.4).contains(&t)
                && (0..3).all(|i| (p[i] as f64 - (c[i] + (255.0 - c[i]) * t)).abs() <= 8.0)
        })
    }

    fn count_matching(
        png: &[u8],
        legend_rows: u32,
        k: u32,
        rows: std::ops::Range<u32>,
        matches: impl Fn([u8; 3]) -> bool,
    ) -> usize {
        let (width, height, buf) = decode(png);
        let top = TITLE_H + legend_rows * LEGEND_ROW + 12;
        assert_eq!((width, height), (WIDTH, top + 3 * PANEL_H));
        let (x0, y0) = ((k % 2) * WIDTH / 2, top + (k / 2) * PANEL_H);
        let mut count = 0;
        for y in rows.start + y0..rows.end + y0 {
            for x in x0..x0 + WIDTH / 2 {
                let i = ((y * WIDTH + x) * 3) as usize;
                count += matches([buf[i], buf[i + 1], buf[i + 2]]) as usize;
            }
        }
        count
    }

    const ALL: std::ops::Range<u32> = 0..PANEL_H;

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
                count_near(&png, k, colour(0)) > 100,
                "panel {k} has no line"
            );
        }
        // The per-episode rewards in the light tint, the average in the full colour.
        assert!(count_near(&png, 0, tint(colour(0), LIGHT)) > 100);
        // The V* line of the (1,3) config, dashed grey in the Q0 panel only.
        assert!(count_in_panel(&png, 1, 1, ALL, REFERENCE_GREY) > 100);
        assert_eq!(count_in_panel(&png, 1, 0, ALL, REFERENCE_GREY), 0);
        plot_runs(&[without], &out, XAxis::Steps).unwrap();
        let png = fs::read(&out).unwrap();
        let note = RGBColor(120, 120, 120);
        for k in [0, 1, 5] {
            assert!(
                count_near(&png, k, colour(0)) > 100,
                "panel {k} has no line"
            );
        }
        for k in [2, 3, 4] {
            assert_eq!(count_in_panel(&png, 1, k, ALL, colour(0)), 0, "panel {k}");
            assert!(
                count_in_panel(&png, 1, k, ALL, note) > 20,
                "panel {k} has no note"
            );
        }
        write_run_plots(&with).unwrap();
        let svg = fs::read_to_string(with.join("training-progress.svg")).unwrap();
        assert!(
            svg.contains("Evaluation success rate") && svg.contains("\nexp\n</text>"),
            "{svg:.300}"
        );
        // V* of (1,3) from its 12 starts; no evaluator, so no optimal mean steps.
        assert!(
            svg.contains("(mean over all 12 starts, exact)") && !svg.contains("evaluator's"),
            "{svg:.300}"
        );
        assert!(svg.contains("dashed: optimum by the exact planner"));
        assert!(with.join("training-progress.png").is_file());
        fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn jagged_q0_stays_inside_its_panel_and_bit_flip_runs_get_no_optimum() {
        // Q0 jumping between 0 and −20 every episode drew spikes far below the x axis.
        let root = tmp("jagged");
        let rows: Vec<EpisodeRecord> = (1..=2000)
            .map(|i| {
                episode(
                    i,
                    0,
                    if i % 2 == 0 {
                        0.0
                    } else {
                        -20.0 + (i % 7) as f32
                    },
                )
            })
            .collect();
        let dir = write_run(&root, "r", 0, &rows, &[]);
        let config = "name = \"flip\"\nseed = 0\n\n[env]\nkind = \"bit-flip\"\nbits = 4\n";
        fs::write(dir.join("config.toml"), config).unwrap();
        let out = root.join("p.png");
        plot_runs(std::slice::from_ref(&dir), &out, XAxis::Episodes).unwrap();
        let png = fs::read(&out).unwrap();
        assert!(count_in_panel(&png, 1, 1, ALL, colour(0)) > 1000);
        // Below the x axis (the bottom margin and the 44-pixel label area): no line.
        let below = PANEL_H - 10 - 44 + 2..PANEL_H;
        assert_eq!(count_in_panel(&png, 1, 1, below, colour(0)), 0);
        assert_eq!(count_in_panel(&png, 1, 1, ALL, REFERENCE_GREY), 0);
        let svg = root.join("p.svg");
        plot_runs(&[dir], &svg, XAxis::Episodes).unwrap();
        assert!(!fs::read_to_string(&svg).unwrap().contains("optimum"));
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
            e.contains("is not a run folder") && e.contains("episodes.csv"),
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
        fs::write(
            dir.join("episodes.csv"),
            format!("{EPISODES_HEADER}\n1,2,3,true,1,1,3,0.5,0.9,NaN,0.1\n2,x,3,true,1,1,3,0.5,0.9,NaN,0.1\n"),
        )
        .unwrap();
        let e = plot_runs(std::slice::from_ref(&dir), &out, XAxis::Episodes)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("episodes.csv line 3: reward = \"x\" is not a number"),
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
            "{EPISODES_HEADER}\n1,1e308,1,false,-1e308,1,1,NaN,inf,NaN,0\n2,-1e308,1,false,1e308,1,2,NaN,-inf,NaN,0\n"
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
