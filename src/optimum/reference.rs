//! optimum › reference: the reference lines of a run's pictures — what the exact planner says
//! is best for a run's config: the optimal mean steps over the evaluator's starts (the floor of
//! the "Evaluation mean steps" panel) and V*, the mean optimal discounted value of the training
//! starts (the Episode Q0 a perfect critic would show). PickPlace runs only. The one
//! computation the training-progress plot and the live monitor both draw, computed once per
//! config and process.

use std::sync::Mutex;

use crate::config::{EnvKind, TrainConfig};
use crate::env::{Encoding, Env as _, PickPlace, RewardKind, State};
use crate::plan::{Objective, Planner};

/// Starts of the reset law averaged exactly when there are at most this many.
pub const EXACT_STARTS: usize = 3000;
/// At most this many reset seeds, `1..=k`, stand for the reset law when it has more starts.
pub const SAMPLED_STARTS: u64 = 500;
/// Fewest sampled starts V* is drawn from (a task needing fewer for the budget gets no line).
const MIN_SAMPLED_STARTS: u64 = 100;
/// The work V* may take: starts × states value iteration sweeps over (about a second). The
/// lesson's tasks fit with every start: (2,6) is 2520 starts × 252 states.
const VALUE_BUDGET: f64 = 2e6;
/// Most states one search may hold: a task too large for that gets no reference line.
const MAX_STATES: usize = 200_000;

/// The states value iteration from one start visits, at most: the arm's M places times the
/// objects' (targets stay put) — N distinct places, or one object carried and N − 1 placed.
fn reachable_states(objects: usize, locations: usize) -> f64 {
    let placements = |k: usize| (0..k).map(|i| (locations - i) as f64).product::<f64>();
    let carried = if objects > 0 {
        objects as f64 * placements(objects - 1)
    } else {
        0.0
    };
    locations as f64 * (placements(objects) + carried)
}

/// How many starts' value iterations over `states` states each fit [`VALUE_BUDGET`].
fn affordable_starts(states: f64) -> u64 {
    (VALUE_BUDGET / states) as u64
}

/// A horizontal reference line: its value and what it is, as the plot labels it.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceLine {
    /// Its height.
    pub value: f64,
    /// Its label, e.g. "optimum 8.172 (mean over the evaluator's 1000 starts)".
    pub label: String,
}

/// The reference lines of one run's config (`None` where unknown).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OptimumReference {
    /// Optimal mean steps over the evaluator's starts.
    pub mean_steps: Option<ReferenceLine>,
    /// Mean V*(s0) over the training starts under the training discount.
    pub v_star: Option<ReferenceLine>,
}

/// A value shown in a label: four significant digits at most, without trailing zeros.
fn short(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{}", v.abs());
    }
    let digits = (3 - v.abs().log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{v:.digits$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        &s
    };
    if s == "-0" { "0".into() } else { s.into() }
}

/// The reference lines for `config`: none for bit-flip runs or tasks too large to plan.
/// Remembered for the process's life, by what they depend on (task, reward, discount,
/// evaluator starts): a training run redraws its plots every few evaluations.
pub fn reference(config: &TrainConfig) -> OptimumReference {
    type Key = (EnvKind, usize, usize, RewardKind, u64, Vec<u64>);
    static KNOWN: Mutex<Vec<(Key, OptimumReference)>> = Mutex::new(Vec::new());
    let env = &config.env;
    let key: Key = (
        env.kind,
        env.objects,
        env.locations,
        env.reward,
        config.agent.discount_factor.to_bits(),
        config
            .evaluator
            .as_ref()
            .map_or_else(Vec::new, |e| e.seeds()),
    );
    let known = |k: &Key| {
        let list = KNOWN.lock().unwrap_or_else(|e| e.into_inner());
        list.iter().find(|(x, _)| x == k).map(|(_, o)| o.clone())
    };
    if let Some(o) = known(&key) {
        return o;
    }
    let o = compute(config);
    let mut list = KNOWN.lock().unwrap_or_else(|e| e.into_inner());
    if list.len() >= 64 {
        list.remove(0);
    }
    list.push((key, o.clone()));
    o
}

fn compute(config: &TrainConfig) -> OptimumReference {
    if config.env.kind != EnvKind::PickPlace {
        return OptimumReference::default();
    }
    let Ok(task) = config.task() else {
        return OptimumReference::default();
    };
    let planner = Planner {
        max_states: MAX_STATES,
        ..Planner::new(task, config.env.reward)
    };
    let mut env = PickPlace::new(task, config.env.reward, Encoding::Raw);
    let mean_steps = config.evaluator.as_ref().and_then(|ev| {
        let seeds = ev.seeds();
        let mut total = 0usize;
        for &seed in &seeds {
            total += planner
                .plan(&env.reset(Some(seed)), Objective::Steps)
                .ok()?
                .steps();
        }
        let value = total as f64 / seeds.len().max(1) as f64;
        let starts = match seeds.len() {
            1 => "start".to_string(),
            n => format!("{n} starts"),
        };
        (!seeds.is_empty()).then(|| ReferenceLine {
            value,
            label: format!(
                "optimum {} (mean over the evaluator's {starts})",
                short(value)
            ),
        })
    });
    let gamma = config.agent.discount_factor;
    // The reset law's starts with their probabilities, or a fixed sample standing for it.
    let affordable = affordable_starts(reachable_states(task.objects(), task.locations()));
    let (starts, exact) = match task.starts(EXACT_STARTS) {
        Some(all) if all.len() as u64 <= affordable => (all, true),
        _ => {
            let sample: Vec<(State, f64)> = (1..=SAMPLED_STARTS.min(affordable))
                .map(|seed| (env.reset(Some(seed)), 1.0))
                .collect();
            (sample, false)
        }
    };
    let v_star = (|| {
        if !exact && (starts.len() as u64) < MIN_SAMPLED_STARTS {
            return None;
        }
        let (mut sum, mut weight) = (0.0, 0.0);
        for (state, w) in &starts {
            sum += w * planner.optimal_value(state, gamma).ok()?;
            weight += w;
        }
        let value = sum / weight;
        let label = if exact {
            format!(
                "V* = {} (mean over all {} starts, exact)",
                short(value),
                starts.len()
            )
        } else {
            let k = starts.len();
            format!(
                "V* ≈ {} (mean over {k} sampled starts, reset seeds 1–{k})",
                short(value)
            )
        };
        value.is_finite().then_some(ReferenceLine { value, label })
    })();
    OptimumReference { mean_steps, v_star }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_short() {
        let s = [8.13, -7.4213, 12.0, 0.5, 1234.6, -0.00001, -0.0];
        assert_eq!(
            s.map(short),
            ["8.13", "-7.421", "12", "0.5", "1235", "-0.00001", "0"]
        );
    }

    #[test]
    fn one_object_on_three_locations_by_hand() {
        // (1,3), shaped reward, γ = 0.5, the evaluator's one start from reset seed 101.
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.agent.discount_factor = 0.5;
        let task = config.task().unwrap();
        let ev = config.evaluator.clone().unwrap();
        let o = reference(&config);
        let planner = Planner::new(task, config.env.reward);
        let mut env = PickPlace::new(task, config.env.reward, Encoding::Raw);
        // Every (1,3) start takes 4 steps: the arm never starts at the object and the target is
        // never where the object lies, so move to it, pick, move to the target, place.
        let steps = o.mean_steps.unwrap();
        assert_eq!(steps.value, 4.0, "{}", steps.label);
        for &seed in &ev.seeds() {
            let plan = planner
                .plan(&env.reset(Some(seed)), Objective::Steps)
                .unwrap();
            assert_eq!(plan.steps(), 4);
        }
        // V*: all 12 starts are exact, weighted by their reset probability (1/12 each).
        let v = o.v_star.unwrap();
        let by_hand: f64 = task
            .starts(100)
            .unwrap()
            .iter()
            .map(|(s, p)| p * planner.optimal_value(s, 0.5).unwrap())
            .sum();
        assert_eq!(v.value, by_hand);
        assert!(
            v.label.contains("mean over all 12 starts, exact"),
            "{}",
            v.label
        );
    }

    #[test]
    fn state_counts_by_hand() {
        // (1,3): arm 3 × (object at 3 places + carried) = 12; (2,6): 6 × (6·5 + 2·6) = 252.
        assert_eq!(reachable_states(1, 3), 12.0);
        assert_eq!(reachable_states(2, 6), 252.0);
        // (4,12): 12 × (12·11·10·9 + 4·12·11·10) = 205,920: fewer than 100 starts fit the
        // budget, so no V* line rather than minutes of value iteration.
        assert_eq!(reachable_states(4, 12), 205_920.0);
        let mut huge = TrainConfig::preset("fast-1obj").unwrap();
        (huge.env.objects, huge.env.locations) = (4, 12);
        huge.evaluator = None;
        assert_eq!(reference(&huge), OptimumReference::default());
    }

    /// By hand: (3,12) has 12 × (12·11·10 + 3·12·11) = 20,592 states, a size value iteration
    /// handles (below MAX_STATES), but the budget affords ⌊2e6 / 20,592⌋ = 97 starts, fewer
    /// than the 100 a sampled V* needs: no line.
    #[test]
    fn too_few_affordable_starts_give_no_v_star_line() {
        assert_eq!(reachable_states(3, 12), 20_592.0);
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        (config.env.objects, config.env.locations) = (3, 12);
        config.evaluator = None;
        assert_eq!(reference(&config), OptimumReference::default());
    }

    /// By hand: (3,8) has 8 × (8·7·6 + 3·8·7) = 4,032 states, so the budget affords ⌊2e6 /
    /// 4,032⌋ = 496 starts, fewer than the 500 sampled for a cheaper task; (2,6)'s 252 states
    /// afford 7,936, more than its 2,520 starts.
    #[test]
    fn the_budget_caps_the_starts() {
        assert_eq!(reachable_states(3, 8), 4_032.0);
        assert_eq!(affordable_starts(4_032.0), 496);
        assert_eq!(affordable_starts(252.0), 7_936);
        // No object: the arm's M places only (the count handles N = 0 itself).
        assert_eq!(reachable_states(0, 5), 5.0);
    }

    /// A sampled V* is the plain mean over its starts: (1,16) has 16 · 15 · 15 = 3,600 starts,
    /// more than are averaged exactly, and its 512 states afford more than 500, so V* is the
    /// mean of the planner's V* over reset seeds 1–500, recomputed here.
    #[test]
    fn a_sampled_v_star_is_the_mean_over_its_seeds() {
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.env.locations = 16;
        config.evaluator = None;
        let task = config.task().unwrap();
        assert!(task.starts(EXACT_STARTS).is_none());
        let v = reference(&config).v_star.unwrap();
        let planner = Planner::new(task, config.env.reward);
        let mut env = PickPlace::new(task, config.env.reward, Encoding::Raw);
        let gamma = config.agent.discount_factor;
        let sum: f64 = (1..=500)
            .map(|seed| {
                planner
                    .optimal_value(&env.reset(Some(seed)), gamma)
                    .unwrap()
            })
            .sum();
        assert!(
            (v.value - sum / 500.0).abs() < 1e-9,
            "{} vs {}",
            v.value,
            sum / 500.0
        );
        assert!(v.label.contains("500 sampled starts"), "{}", v.label);
    }

    #[test]
    fn bit_flip_runs_get_no_lines_and_big_tasks_a_sample() {
        let flip = TrainConfig::preset("bit-flip-her").unwrap();
        assert_eq!(reference(&flip), OptimumReference::default());
        let mut big = TrainConfig::preset("fast-1obj").unwrap();
        // (3,6): more than 3000 starts (6 · 5·4·3 arm and object places · targets).
        big.env.objects = 3;
        big.env.locations = 6;
        big.evaluator = None;
        let o = reference(&big);
        assert!(o.mean_steps.is_none());
        let v = o.v_star.unwrap();
        assert!(v.label.contains("500 sampled starts"), "{}", v.label);
    }
}
