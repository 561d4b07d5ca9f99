//! env › noise: the stochastic PickPlace (issue 11), a pure, enumerable model beside the
//! lesson's deterministic dynamics. All probabilities default to 0, which is the lesson exactly.
//!
//! # One step
//! From the true state `s`, action `a` gives the true next state `s'` in this order:
//! 1. **The action's effect**, with
//!    - *grasp failure* (`grasp`, or `grasp_at[L]` for a pick at location L): a valid pick
//!      fails and the object stays where it is (the state is unchanged);
//!    - *move noise* (`move`): a move to L ≠ the arm's location ends on L − 1 or L + 1 instead,
//!      `move/2` each; a side outside the row gives its share back to L (Taxi's "rainy"
//!      80/10/10 is `move = 0.2`). A move to the arm's own location is no move: the arm does
//!      not set off, so it stays exactly where it is (the lesson's no-op, which action masking
//!      treats as invalid, stays a no-op);
//!    - *slip* (`slip`, or `slip_at[L]` when leaving L): on a move while carrying whose
//!      realised destination is not the arm's location (so not a move to the arm's own
//!      location, nor one that move noise brings back to it), the held object falls onto the
//!      location the arm leaves, when no object lies there (otherwise it cannot slip). It lies
//!      there like a placed object: a slip onto its own target places it there.
//!
//!    Place has no noise; an invalid pick or place changes nothing, as in the lesson.
//! 2. **Push** (`push`), an external disturbance, only if step 1 has not solved the task: one
//!    object chosen uniformly among the *movable* ones moves to one of its *free* neighbouring
//!    locations, chosen uniformly; when none is movable nothing happens. An object is movable
//!    when it lies on the row (is not carried) and L − 1 or L + 1 is a free location of the row;
//!    a location is *free* when no object lies there in the state after step 1 — the arm does
//!    not block a push, with or without a held object (an object can be pushed under the arm,
//!    and the object under the arm can be pushed away).
//! 3. **Is-done and the reward** on the realised `s'`: the lesson's pure functions
//!    ([`super::pick_place::is_done`], [`super::RewardKind::reward`]) on (s, a, s'), the action
//!    part read on `s` exactly as the lesson's code does — so a failed valid pick is rewarded like
//!    a successful one, and a noisy or slipping move earns what the intended move earns.
//!
//! [`outcomes`] enumerates the few possible `s'` with their probabilities (they sum to 1 within
//! 1e-12, and are distinct: the branches differ in the arm's location or load, a push in one
//! object's position); [`sample`] draws from exactly that list with one uniform number, so the
//! model has one source of truth.
//!
//! # Sensor noise
//! `sensor` changes only the observation. Independently per object lying on the row, with
//! probability `sensor`, the object is reported on a location drawn uniformly among the free
//! locations other than its true one; the arm's location, its load and a carried object are
//! observed exactly, targets too. Objects are visited in index order and "free" means no
//! object in the observation being built (objects before this one where they are reported, the
//! others where they truly are, the arm not counting), so an observation is always a valid
//! state ([`Task::check_state`] passes) and, as M ≥ N + 1, there is always a location to
//! report. [`observe`] draws an observation, [`observations`] enumerates them.
//!
//! # Randomness
//! A noisy [`super::PickPlace`] draws from its own generator, the one `reset(Some(seed))`
//! reseeds: per step one uniform `f64` for the outcome when the dynamics are noisy, then per
//! object on the row one uniform `f64` (and, when it fires, one index) for the observation when
//! sensor noise is on; `reset` draws the start as the lesson does, then its observation. With
//! all noise zero nothing is drawn, so every start sequence is the lesson's.

use rand::Rng as _;

use super::Outcome;
use super::pick_place::{Action, MAX_LOCATIONS, MAX_OBJECTS, State, Task, is_done, transition};
use crate::seed;

/// The noise of a PickPlace environment (`[env.noise]`, `--noise grasp=0.1,move=0.2`). Every
/// probability is in [0, 1] and defaults to 0; all zero is the lesson's deterministic task.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Noise {
    /// Probability that a valid pick fails, the object staying where it is.
    pub grasp: f64,
    /// Probability that a carried object slips when the arm leaves its location, falling onto
    /// the location left (when no object lies there).
    pub slip: f64,
    /// Probability that a move to L ≠ the arm's location ends on a neighbour of L instead
    /// (L − 1 or L + 1, half each; a side outside the row gives its share back to L).
    #[serde(rename = "move")]
    pub move_: f64,
    /// Probability, per step that has not solved the task, that one movable object is pushed
    /// to a free neighbouring location.
    pub push: f64,
    /// Probability, per object on the row and per observation, that the object is reported on
    /// a random free location other than its true one.
    pub sensor: f64,
    /// Per-location grasp failure, overriding `grasp`: entry L − 1 is the probability that a
    /// pick at location L fails (length M, location 1 first).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp_at: Option<Vec<f64>>,
    /// Per-location slip, overriding `slip`: entry L − 1 is the probability that the carried
    /// object slips when the arm leaves location L (length M, location 1 first).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub slip_at: Option<Vec<f64>>,
}

/// Why a noise specification was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoiseError {
    #[error("noise.{key} = {value} is not a probability: expected a finite number in [0, 1]")]
    Probability { key: String, value: f64 },

    #[error(
        "noise.{key} has {got} entries, expected {expected}: one probability per location, \
         location 1 first"
    )]
    Length {
        key: &'static str,
        got: usize,
        expected: usize,
    },

    #[error(
        "noise item {item:?}: {problem}; expected comma-separated key=value items with keys \
         grasp, slip, move, push, sensor, grasp_at, slip_at (e.g. \"grasp=0.1,move=0.2\"; \
         per-location arrays colon-separated, location 1 first: \"grasp_at=0:0.5:0\"), or \
         \"none\""
    )]
    Syntax { item: String, problem: String },
}

const KEYS: [&str; 7] = [
    "grasp", "slip", "move", "push", "sensor", "grasp_at", "slip_at",
];

impl Noise {
    /// Checks every probability (finite, in [0, 1]) and the per-location arrays (length M of
    /// `task`).
    pub fn validate(&self, task: Task) -> Result<(), NoiseError> {
        let scalars = [
            ("grasp", self.grasp),
            ("slip", self.slip),
            ("move", self.move_),
            ("push", self.push),
            ("sensor", self.sensor),
        ];
        for (key, value) in scalars {
            check_probability(key.to_string(), value)?;
        }
        for (key, array) in [("grasp_at", &self.grasp_at), ("slip_at", &self.slip_at)] {
            let Some(values) = array else { continue };
            if values.len() != task.locations() {
                return Err(NoiseError::Length {
                    key,
                    got: values.len(),
                    expected: task.locations(),
                });
            }
            for (i, &value) in values.iter().enumerate() {
                check_probability(format!("{key} (location {})", i + 1), value)?;
            }
        }
        Ok(())
    }

    /// The probability that a valid pick at location `loc` (1-based) fails.
    #[inline]
    pub fn grasp_failure(&self, loc: u8) -> f64 {
        self.grasp_at
            .as_ref()
            .map_or(self.grasp, |v| v[loc as usize - 1])
    }

    /// The probability that the carried object slips when the arm leaves location `loc`.
    #[inline]
    pub fn slip_leaving(&self, loc: u8) -> f64 {
        self.slip_at
            .as_ref()
            .map_or(self.slip, |v| v[loc as usize - 1])
    }

    /// Whether the dynamics are noisy (grasp, slip, move or push can happen).
    pub fn has_dynamics(&self) -> bool {
        let any = |scalar: f64, array: &Option<Vec<f64>>| match array {
            Some(v) => v.iter().any(|&p| p != 0.0),
            None => scalar != 0.0,
        };
        any(self.grasp, &self.grasp_at)
            || any(self.slip, &self.slip_at)
            || self.move_ != 0.0
            || self.push != 0.0
    }

    /// Whether observations are noisy.
    pub fn has_sensor(&self) -> bool {
        self.sensor != 0.0
    }

    /// Whether the state is observed exactly (no sensor noise).
    pub fn fully_observed(&self) -> bool {
        !self.has_sensor()
    }

    /// Whether nothing is noisy: the lesson's task exactly.
    pub fn is_zero(&self) -> bool {
        !self.has_dynamics() && !self.has_sensor()
    }
}

fn check_probability(key: String, value: f64) -> Result<(), NoiseError> {
    if value.is_finite() && (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(NoiseError::Probability { key, value })
    }
}

/// The CLI form: `grasp=0.1,slip=0.05,move=0.1,push=0.02,sensor=0.05`, per-location arrays
/// colon-separated (`grasp_at=0:0.5:0`, location 1 first); `none` or an empty string is no
/// noise. Probabilities are range-checked here; array lengths by [`Noise::validate`].
impl std::str::FromStr for Noise {
    type Err = NoiseError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let mut noise = Noise::default();
        let text = text.trim();
        if text.is_empty() || text == "none" {
            return Ok(noise);
        }
        let mut seen = [false; KEYS.len()];
        for item in text.split(',') {
            let syntax = |problem: String| NoiseError::Syntax {
                item: item.trim().to_string(),
                problem,
            };
            let Some((key, value)) = item.split_once('=') else {
                return Err(syntax("no '='".into()));
            };
            let (key, value) = (key.trim(), value.trim());
            let Some(k) = KEYS.iter().position(|&known| known == key) else {
                return Err(syntax(format!("unknown key {key:?}")));
            };
            if std::mem::replace(&mut seen[k], true) {
                return Err(syntax(format!("{key} is given twice")));
            }
            let number = |text: &str, name: String| -> Result<f64, NoiseError> {
                let value: f64 = text
                    .trim()
                    .parse()
                    .map_err(|_| syntax(format!("{text:?} is not a number")))?;
                check_probability(name, value)?;
                Ok(value)
            };
            match key {
                "grasp_at" | "slip_at" => {
                    let values = value
                        .split(':')
                        .enumerate()
                        .map(|(i, v)| number(v, format!("{key} (location {})", i + 1)))
                        .collect::<Result<Vec<f64>, _>>()?;
                    if key == "grasp_at" {
                        noise.grasp_at = Some(values);
                    } else {
                        noise.slip_at = Some(values);
                    }
                }
                _ => {
                    let p = number(value, key.to_string())?;
                    match key {
                        "grasp" => noise.grasp = p,
                        "slip" => noise.slip = p,
                        "move" => noise.move_ = p,
                        "push" => noise.push = p,
                        _ => noise.sensor = p,
                    }
                }
            }
        }
        Ok(noise)
    }
}

/// The CLI form [`Noise::from_str`](std::str::FromStr) reads back: the non-zero scalars and the
/// arrays given, in the order grasp, slip, move, push, sensor, grasp_at, slip_at; `none` when
/// there is nothing to write.
impl std::fmt::Display for Noise {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut items = Vec::new();
        for (key, value) in [
            ("grasp", self.grasp),
            ("slip", self.slip),
            ("move", self.move_),
            ("push", self.push),
            ("sensor", self.sensor),
        ] {
            if value != 0.0 {
                items.push(format!("{key}={value}"));
            }
        }
        for (key, array) in [("grasp_at", &self.grasp_at), ("slip_at", &self.slip_at)] {
            if let Some(values) = array {
                let list: Vec<String> = values.iter().map(|v| v.to_string()).collect();
                items.push(format!("{key}={}", list.join(":")));
            }
        }
        if items.is_empty() {
            f.write_str("none")
        } else {
            f.write_str(&items.join(","))
        }
    }
}

/// Every true next state of (s, a) under `noise` (which must pass [`Noise::validate`] for
/// `task`), with its probability: steps 1 and 2 of the module's model. Zero-probability
/// branches are left out; without noise the one outcome is [`transition`]`(s, a)`.
pub fn outcomes(task: Task, noise: &Noise, s: &State, a: Action) -> Vec<Outcome<State>> {
    let mut out = Vec::new();
    outcomes_into(task, noise, s, a, &mut out);
    out
}

/// [`outcomes`] into a reused vector (cleared first). The order is fixed: the action's effect
/// (pick success before failure; for a move the destination L, then L − 1, then L + 1, each
/// without then with a slip), and within each effect no push before the pushes, objects in
/// index order, the lower neighbour first.
pub fn outcomes_into(
    task: Task,
    noise: &Noise,
    s: &State,
    a: Action,
    out: &mut Vec<Outcome<State>>,
) {
    out.clear();
    // At most 3 destinations × (no slip, slip).
    let mut effects = [(State::default(), 0.0f64); 6];
    let mut count = 0;
    let mut effect = |state: State, p: f64| {
        if p > 0.0 {
            effects[count] = (state, p);
            count += 1;
        }
    };
    match a {
        Action::Pick if super::pick_place::valid_pick(s) => {
            let q = noise.grasp_failure(s.arm_pos);
            effect(transition(s, a), 1.0 - q);
            effect(*s, q);
        }
        Action::Pick | Action::Place => effect(transition(s, a), 1.0),
        Action::MoveTo(loc) if loc == s.arm_pos => effect(*s, 1.0),
        Action::MoveTo(loc) => {
            let m = task.locations() as u8;
            let half = noise.move_ / 2.0;
            let mut on_target = 1.0 - noise.move_;
            let below = if loc > 1 {
                half
            } else {
                on_target += half;
                0.0
            };
            let above = if loc < m {
                half
            } else {
                on_target += half;
                0.0
            };
            let carrying = s.arm_state > 0;
            let can_slip = carrying && s.object_at(s.arm_pos).is_none();
            let q = if can_slip {
                noise.slip_leaving(s.arm_pos)
            } else {
                0.0
            };
            for (dest, pd) in [(loc, on_target), (loc - 1, below), (loc + 1, above)] {
                if pd <= 0.0 {
                    continue;
                }
                let arrived = State {
                    arm_pos: dest,
                    ..*s
                };
                if can_slip && dest != s.arm_pos && q > 0.0 {
                    let mut slipped = arrived;
                    slipped.objects_pos[s.arm_state as usize - 1] = s.arm_pos;
                    slipped.arm_state = 0;
                    effect(arrived, pd * (1.0 - q));
                    effect(slipped, pd * q);
                } else {
                    effect(arrived, pd);
                }
            }
        }
    }
    for &(x, px) in &effects[..count] {
        push_outcomes(task, noise.push, &x, px, out);
    }
}

/// Step 2 on the effect `x` (probability `px`): appends `x` and its pushes.
fn push_outcomes(task: Task, push: f64, x: &State, px: f64, out: &mut Vec<Outcome<State>>) {
    let mut emit = |state: State, probability: f64| {
        if probability > 0.0 {
            out.push(Outcome { state, probability });
        }
    };
    if push == 0.0 || is_done(x) {
        emit(*x, px);
        return;
    }
    // Free neighbours of each object on the row: (lower, upper), 0 when not free.
    let mut free = [(0u8, 0u8); MAX_OBJECTS];
    let mut movable = 0usize;
    for (i, f) in free.iter_mut().enumerate().take(task.objects()) {
        *f = free_neighbours(task, x, x.objects_pos[i]);
        movable += (f.0 != 0 || f.1 != 0) as usize;
    }
    if movable == 0 {
        emit(*x, px);
        return;
    }
    emit(*x, px * (1.0 - push));
    let per_object = px * push / movable as f64;
    for (i, &(lo, hi)) in free.iter().enumerate().take(task.objects()) {
        let sides = (lo != 0) as usize + (hi != 0) as usize;
        for to in [lo, hi] {
            if to != 0 {
                let mut y = *x;
                y.objects_pos[i] = to;
                emit(y, per_object / sides as f64);
            }
        }
    }
}

/// The free neighbouring locations (L − 1, L + 1) of an object at `pos` in `x`, 0 for a side
/// that is outside the row or holds an object; (0, 0) for a carried object.
#[inline]
fn free_neighbours(task: Task, x: &State, pos: u8) -> (u8, u8) {
    if pos == 0 {
        return (0, 0);
    }
    let lo = if pos > 1 && x.object_at(pos - 1).is_none() {
        pos - 1
    } else {
        0
    };
    let hi = if (pos as usize) < task.locations() && x.object_at(pos + 1).is_none() {
        pos + 1
    } else {
        0
    };
    (lo, hi)
}

/// Draws the true next state of (s, a) from [`outcomes`] with one uniform number `u` in
/// [0, 1): the first outcome whose cumulative probability exceeds `u` (the last one when
/// rounding leaves `u` beyond the sum). `scratch` holds the enumeration.
pub fn sample(
    task: Task,
    noise: &Noise,
    s: &State,
    a: Action,
    u: f64,
    scratch: &mut Vec<Outcome<State>>,
) -> State {
    outcomes_into(task, noise, s, a, scratch);
    pick(scratch, u)
}

/// The outcome of `list` that uniform `u` selects (see [`sample`]).
#[inline]
fn pick(list: &[Outcome<State>], u: f64) -> State {
    let mut acc = 0.0;
    for o in list {
        acc += o.probability;
        if u < acc {
            return o.state;
        }
    }
    list.last().expect("at least one outcome").state
}

/// The locations an object may be reported on, given the observation being built `obs`
/// (objects before it where they are reported, the others — it included — where they truly
/// are): every location of the row with no object in `obs`, which excludes the object's true
/// one. Writes them in increasing order into `out` and returns their number (≥ 1, as
/// M ≥ N + 1).
fn sensor_candidates(task: Task, obs: &State, out: &mut [u8; MAX_LOCATIONS]) -> usize {
    let mut count = 0;
    for loc in 1..=task.locations() as u8 {
        if obs.object_at(loc).is_none() {
            out[count] = loc;
            count += 1;
        }
    }
    count
}

/// Draws the observation of true state `s` under `noise.sensor` from `rng` (see the module
/// docs); `s` itself, drawing nothing, when there is no sensor noise.
pub fn observe(task: Task, noise: &Noise, s: &State, rng: &mut seed::Rng) -> State {
    let mut obs = *s;
    if !noise.has_sensor() {
        return obs;
    }
    let mut candidates = [0u8; MAX_LOCATIONS];
    for i in 0..task.objects() {
        if s.objects_pos[i] == 0 {
            continue;
        }
        if rng.random::<f64>() < noise.sensor {
            let count = sensor_candidates(task, &obs, &mut candidates);
            obs.objects_pos[i] = candidates[rng.random_range(0..count)];
        }
    }
    obs
}

/// Every observation of true state `s` under `noise.sensor`, with its probability (distinct;
/// they sum to 1). The count grows as (M − N + 1)^N: meant for small tasks and tests.
pub fn observations(task: Task, noise: &Noise, s: &State) -> Vec<Outcome<State>> {
    let mut out = Vec::new();
    observe_from(task, noise.sensor, s, *s, 0, 1.0, &mut out);
    out
}

fn observe_from(
    task: Task,
    sensor: f64,
    s: &State,
    obs: State,
    i: usize,
    p: f64,
    out: &mut Vec<Outcome<State>>,
) {
    if p <= 0.0 {
        return;
    }
    if i == task.objects() {
        out.push(Outcome {
            state: obs,
            probability: p,
        });
        return;
    }
    if s.objects_pos[i] == 0 || sensor == 0.0 {
        observe_from(task, sensor, s, obs, i + 1, p, out);
        return;
    }
    observe_from(task, sensor, s, obs, i + 1, p * (1.0 - sensor), out);
    let mut candidates = [0u8; MAX_LOCATIONS];
    let count = sensor_candidates(task, &obs, &mut candidates);
    for &loc in &candidates[..count] {
        let mut moved = obs;
        moved.objects_pos[i] = loc;
        observe_from(
            task,
            sensor,
            s,
            moved,
            i + 1,
            p * sensor / count as f64,
            out,
        );
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::env::pick_place::{RewardKind, is_valid, shaped_reward};
    use crate::env::{Encoding, Env, PickPlace};
    use proptest::prelude::*;
    use std::collections::HashMap;

    /// A state from the lesson's vector `[arm_pos, arm_state, objects_pos, target_pos]`.
    pub(crate) fn st(task: Task, v: &[u8]) -> State {
        let n = task.objects();
        let mut s = State {
            arm_pos: v[0],
            arm_state: v[1],
            ..State::default()
        };
        s.objects_pos[..n].copy_from_slice(&v[2..2 + n]);
        s.target_pos[..n].copy_from_slice(&v[2 + n..2 + 2 * n]);
        task.check_state(&s).unwrap();
        s
    }

    /// A random valid state of `task`: the arm anywhere, a third of the time carrying a random
    /// object, the others on distinct random locations (possibly under the arm or on their
    /// targets), distinct random targets.
    pub(crate) fn random_state(task: Task, rng: &mut seed::Rng) -> State {
        let (n, m) = (task.objects(), task.locations());
        let mut locs: Vec<u8> = (1..=m as u8).collect();
        let mut s = State {
            arm_pos: rng.random_range(1..=m as u8),
            ..State::default()
        };
        for i in 0..n {
            let j = rng.random_range(i..m);
            locs.swap(i, j);
            s.objects_pos[i] = locs[i];
        }
        for i in 0..n {
            let j = rng.random_range(i..m);
            locs.swap(i, j);
            s.target_pos[i] = locs[i];
        }
        if rng.random_range(0..3) == 0 {
            let k = rng.random_range(0..n);
            s.objects_pos[k] = 0;
            s.arm_state = k as u8 + 1;
        }
        task.check_state(&s).unwrap();
        s
    }

    pub(crate) fn mixed() -> Noise {
        "grasp=0.1,slip=0.05,move=0.1,push=0.02,sensor=0.05"
            .parse()
            .unwrap()
    }

    /// Outcomes as (lesson vector, probability), for readable expectations.
    fn listed(task: Task, noise: &Noise, s: &State, a: Action) -> Vec<(Vec<i64>, f64)> {
        outcomes(task, noise, s, a)
            .into_iter()
            .map(|o| (task.state_vec(&o.state), o.probability))
            .collect()
    }

    fn assert_listed(got: Vec<(Vec<i64>, f64)>, expected: &[(&[i64], f64)]) {
        assert_eq!(got.len(), expected.len(), "{got:?}");
        for ((g, p), (e, q)) in got.iter().zip(expected) {
            assert_eq!(g.as_slice(), *e, "{got:?}");
            assert!((p - q).abs() < 1e-15, "{g:?}: {p} vs {q}");
        }
    }

    fn noise(text: &str) -> Noise {
        text.parse().unwrap()
    }

    #[test]
    fn the_cli_form_parses_prints_and_names_bad_values() {
        let n = mixed();
        assert_eq!(
            (n.grasp, n.slip, n.move_, n.push, n.sensor),
            (0.1, 0.05, 0.1, 0.02, 0.05)
        );
        assert_eq!(
            n.to_string(),
            "grasp=0.1,slip=0.05,move=0.1,push=0.02,sensor=0.05"
        );
        assert_eq!(n.to_string().parse::<Noise>().unwrap(), n);
        for zero in ["", "none", " none "] {
            assert!(zero.parse::<Noise>().unwrap().is_zero());
        }
        assert_eq!(Noise::default().to_string(), "none");
        let arrays = noise("move=0.2, grasp_at=0:0.5:0.25, slip_at=1:0:0");
        assert_eq!(arrays.grasp_at, Some(vec![0.0, 0.5, 0.25]));
        assert_eq!(arrays.slip_at, Some(vec![1.0, 0.0, 0.0]));
        assert_eq!(arrays.to_string().parse::<Noise>().unwrap(), arrays);

        let err = |text: &str| text.parse::<Noise>().unwrap_err().to_string();
        assert!(
            err("grasp=1.5").contains(
                "noise.grasp = 1.5 is not a probability: expected a finite number in [0, 1]"
            ),
            "{}",
            err("grasp=1.5")
        );
        assert!(err("move=-0.1").contains("noise.move = -0.1"));
        assert!(err("push=NaN").contains("noise.push = NaN"));
        assert!(err("sensor=inf").contains("noise.sensor = inf"));
        assert!(err("grasp=abc").contains("\"abc\" is not a number"));
        assert!(
            err("wind=0.1").contains("unknown key \"wind\""),
            "{}",
            err("wind=0.1")
        );
        assert!(err("grasp=0.1,grasp=0.2").contains("grasp is given twice"));
        assert!(err("grasp").contains("no '='"));
        assert!(err("slip_at=0:2:0").contains("noise.slip_at (location 2) = 2"));
        assert!(err("grasp=0.1,").contains("no '='"));
    }

    #[test]
    fn validate_checks_ranges_and_array_lengths_and_toml_reads_the_section() {
        let task = Task::new(2, 6).unwrap();
        assert_eq!(mixed().validate(task), Ok(()));
        let short = Noise {
            grasp_at: Some(vec![0.0; 3]),
            ..Noise::default()
        };
        assert_eq!(
            short.validate(task).unwrap_err().to_string(),
            "noise.grasp_at has 3 entries, expected 6: one probability per location, location 1 first"
        );
        let bad = Noise {
            slip_at: Some(vec![0.0, 0.0, 0.0, 0.0, 0.0, f64::NAN]),
            ..Noise::default()
        };
        assert!(
            bad.validate(task)
                .unwrap_err()
                .to_string()
                .contains("noise.slip_at (location 6) = NaN")
        );
        let over = Noise {
            grasp: 1.0 + 1e-12,
            ..Noise::default()
        };
        assert!(over.validate(task).is_err());
        assert!(PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, short).is_err());

        let read: Noise =
            toml::from_str("grasp = 0.1\nmove = 0.2\nslip_at = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]")
                .unwrap();
        assert_eq!(read.move_, 0.2);
        assert_eq!(read.validate(task), Ok(()));
        let text = toml::to_string(&read).unwrap();
        assert!(
            text.contains("move = 0.2") && !text.contains("grasp_at"),
            "{text}"
        );
        assert_eq!(toml::from_str::<Noise>(&text).unwrap(), read);
        let unknown = toml::from_str::<Noise>("wind = 0.1")
            .unwrap_err()
            .to_string();
        assert!(unknown.contains("wind"), "{unknown}");
        assert!(toml::from_str::<Noise>("").unwrap().is_zero());
    }

    #[test]
    fn is_zero_reads_the_arrays_that_override_the_scalars() {
        assert!(Noise::default().is_zero());
        let overridden = Noise {
            grasp: 0.5,
            grasp_at: Some(vec![0.0; 3]),
            ..Noise::default()
        };
        assert!(overridden.is_zero());
        assert_eq!(overridden.grasp_failure(2), 0.0);
        let at = Noise {
            slip_at: Some(vec![0.0, 0.3, 0.0]),
            ..Noise::default()
        };
        assert!(at.has_dynamics() && at.fully_observed());
        assert_eq!((at.slip_leaving(1), at.slip_leaving(2)), (0.0, 0.3));
        assert!(noise("sensor=0.1").has_sensor() && !noise("sensor=0.1").has_dynamics());
    }

    /// By hand: sensor noise is what makes a task partly observed, whatever the dynamics.
    #[test]
    fn sensor_noise_alone_is_not_fully_observed() {
        assert!(!noise("sensor=0.1").fully_observed());
        assert!(!noise("grasp=0.2,sensor=1").fully_observed());
        assert!(noise("grasp=0.2").fully_observed());
    }

    // ---- Hand-derived outcomes, one group per noise kind. ----

    #[test]
    fn grasp_failure_leaves_the_object_and_only_touches_valid_picks() {
        let t = Task::new(1, 3).unwrap();
        let s = st(t, &[2, 0, 2, 3]);
        assert_listed(
            listed(t, &noise("grasp=0.1"), &s, Action::Pick),
            &[(&[2, 1, 0, 3], 0.9), (&[2, 0, 2, 3], 0.1)],
        );
        // The per-location array overrides the scalar: 0.25 at location 2.
        let at = Noise {
            grasp: 0.9,
            grasp_at: Some(vec![0.0, 0.25, 0.0]),
            ..Noise::default()
        };
        assert_listed(
            listed(t, &at, &s, Action::Pick),
            &[(&[2, 1, 0, 3], 0.75), (&[2, 0, 2, 3], 0.25)],
        );
        // An invalid pick changes nothing, noise or not; place has no noise.
        let empty = st(t, &[1, 0, 2, 3]);
        assert_listed(
            listed(t, &noise("grasp=0.5"), &empty, Action::Pick),
            &[(&[1, 0, 2, 3], 1.0)],
        );
        let held = st(t, &[3, 1, 0, 3]);
        assert_listed(
            listed(t, &noise("grasp=0.5"), &held, Action::Place),
            &[(&[3, 0, 3, 3], 1.0)],
        );
        // A failed valid pick earns what a successful one does (+1 − 2).
        assert_eq!(shaped_reward(&s, Action::Pick, &s), -1.0);
        assert_eq!(shaped_reward(&s, Action::Pick, &st(t, &[2, 1, 0, 3])), -1.0);
    }

    #[test]
    fn move_noise_is_rainy_taxi_and_the_row_edges_give_their_share_back() {
        let t = Task::new(1, 5).unwrap();
        let rainy = noise("move=0.2");
        let s = st(t, &[1, 0, 5, 4]);
        assert_listed(
            listed(t, &rainy, &s, Action::MoveTo(3)),
            &[
                (&[3, 0, 5, 4], 0.8),
                (&[2, 0, 5, 4], 0.1),
                (&[4, 0, 5, 4], 0.1),
            ],
        );
        // Location 5 has no right neighbour: 0.8 + 0.1 stays on 5.
        assert_listed(
            listed(t, &rainy, &s, Action::MoveTo(5)),
            &[(&[5, 0, 5, 4], 0.9), (&[4, 0, 5, 4], 0.1)],
        );
        // A move next door may end where it started.
        assert_listed(
            listed(t, &rainy, &s, Action::MoveTo(2)),
            &[
                (&[2, 0, 5, 4], 0.8),
                (&[1, 0, 5, 4], 0.1),
                (&[3, 0, 5, 4], 0.1),
            ],
        );
        // A move to the arm's own location is no move.
        assert_listed(
            listed(t, &rainy, &s, Action::MoveTo(1)),
            &[(&[1, 0, 5, 4], 1.0)],
        );
        // The reward is the intended move's: a move to the object earns +0.5 − 2 wherever it ends.
        for o in outcomes(t, &rainy, &s, Action::MoveTo(5)) {
            assert_eq!(shaped_reward(&s, Action::MoveTo(5), &o.state), -1.5);
        }
    }

    #[test]
    fn slip_drops_the_object_on_the_location_left_when_it_is_free() {
        let t = Task::new(1, 5).unwrap();
        let n = noise("slip=0.3,move=0.2");
        let s = st(t, &[2, 1, 0, 5]);
        // Destination 4 (0.8), 3 (0.1), 5 (0.1), each without (0.7) then with (0.3) a slip
        // that leaves the object on location 2.
        assert_listed(
            listed(t, &n, &s, Action::MoveTo(4)),
            &[
                (&[4, 1, 0, 5], 0.8 * 0.7),
                (&[4, 0, 2, 5], 0.8 * 0.3),
                (&[3, 1, 0, 5], 0.1 * 0.7),
                (&[3, 0, 2, 5], 0.1 * 0.3),
                (&[5, 1, 0, 5], 0.1 * 0.7),
                (&[5, 0, 2, 5], 0.1 * 0.3),
            ],
        );
        // Move noise bringing the arm back to location 2 is no departure: no slip there.
        assert_listed(
            listed(t, &n, &s, Action::MoveTo(3)),
            &[
                (&[3, 1, 0, 5], 0.8 * 0.7),
                (&[3, 0, 2, 5], 0.8 * 0.3),
                (&[2, 1, 0, 5], 0.1),
                (&[4, 1, 0, 5], 0.1 * 0.7),
                (&[4, 0, 2, 5], 0.1 * 0.3),
            ],
        );
        // Nor on a move to the arm's own location, nor without a load.
        assert_listed(
            listed(t, &n, &s, Action::MoveTo(2)),
            &[(&[2, 1, 0, 5], 1.0)],
        );
        // No slip onto an occupied location: object 2 lies under the arm.
        let t2 = Task::new(2, 5).unwrap();
        let blocked = st(t2, &[2, 1, 0, 2, 4, 5]);
        assert_listed(
            listed(t2, &noise("slip=0.9"), &blocked, Action::MoveTo(4)),
            &[(&[4, 1, 0, 2, 4, 5], 1.0)],
        );
        // slip_at reads the location left.
        let at = Noise {
            slip_at: Some(vec![0.0, 0.5, 0.0, 0.0, 0.0]),
            ..Noise::default()
        };
        assert_listed(
            listed(t, &at, &s, Action::MoveTo(4)),
            &[(&[4, 1, 0, 5], 0.5), (&[4, 0, 2, 5], 0.5)],
        );
        let elsewhere = st(t, &[3, 1, 0, 5]);
        assert_listed(
            listed(t, &at, &elsewhere, Action::MoveTo(4)),
            &[(&[4, 1, 0, 5], 1.0)],
        );
        // A slip onto the object's own target places it: done, +2, and no push after it.
        let over_target = st(t, &[5, 1, 0, 5]);
        let out = outcomes(
            t,
            &noise("slip=0.5,push=0.5"),
            &over_target,
            Action::MoveTo(1),
        );
        assert_eq!(out.len(), 2);
        let slipped = out[1].state;
        assert_eq!(t.state_vec(&slipped), [1, 0, 5, 5]);
        assert!(is_done(&slipped));
        assert_eq!(
            shaped_reward(&over_target, Action::MoveTo(1), &slipped),
            2.0
        );
        // The carrying move toward no target earns −0.01 − 2 whether or not it slipped.
        assert_eq!(
            shaped_reward(&s, Action::MoveTo(4), &st(t, &[4, 0, 2, 5])),
            -2.01
        );
    }

    #[test]
    fn push_moves_one_movable_object_to_a_free_neighbour() {
        let t = Task::new(2, 5).unwrap();
        let n = noise("push=0.4");
        // Object 1 at 1 is boxed in (the row ends, object 2 at 2); object 2 can go to 3 only.
        let s = st(t, &[4, 0, 1, 2, 3, 5]);
        assert_listed(
            listed(t, &n, &s, Action::MoveTo(4)),
            &[(&[4, 0, 1, 2, 3, 5], 0.6), (&[4, 0, 1, 3, 3, 5], 0.4)],
        );
        // Two movable objects, 0.2 each; object 2 at 3 has two free sides, 0.1 each. The arm
        // (at 2 here) does not block.
        let s = st(t, &[2, 0, 1, 3, 4, 5]);
        assert_listed(
            listed(t, &n, &s, Action::MoveTo(2)),
            &[
                (&[2, 0, 1, 3, 4, 5], 0.6),
                (&[2, 0, 2, 3, 4, 5], 0.2),
                (&[2, 0, 1, 2, 4, 5], 0.1),
                (&[2, 0, 1, 4, 4, 5], 0.1),
            ],
        );
        // Pushes follow the action's effect: after a valid pick only object 2 is on the row.
        let under = st(t, &[1, 0, 1, 3, 4, 5]);
        assert_listed(
            listed(t, &n, &under, Action::Pick),
            &[
                (&[1, 1, 0, 3, 4, 5], 0.6),
                (&[1, 1, 0, 2, 4, 5], 0.2),
                (&[1, 1, 0, 4, 4, 5], 0.2),
            ],
        );
        // Nothing movable: M = N + 1 with both objects on a full row end... (1,2) carried.
        let t1 = Task::new(1, 2).unwrap();
        let carried = st(t1, &[1, 1, 0, 2]);
        assert_listed(
            listed(t1, &n, &carried, Action::MoveTo(1)),
            &[(&[1, 1, 0, 2], 1.0)],
        );
        // No push after a step that solves the task.
        let almost = st(t1, &[2, 1, 0, 2]);
        assert_listed(
            listed(t1, &n, &almost, Action::Place),
            &[(&[2, 0, 2, 2], 1.0)],
        );
        // A push may solve it: the object at 1 goes to its target 2 (reward +2).
        let near = st(t1, &[2, 0, 1, 2]);
        let out = outcomes(t1, &n, &near, Action::MoveTo(2));
        assert_eq!(t1.state_vec(&out[1].state), [2, 0, 2, 2]);
        assert_eq!(shaped_reward(&near, Action::MoveTo(2), &out[1].state), 2.0);
    }

    /// By hand: at the row's upper end an object has one side, the lower one. On (1,3) with
    /// the object on 3 (target 1) and the arm moving from 1 to 2, push 0.5 moves it to 2 (the
    /// arm there does not block) with 0.5 and nowhere else.
    #[test]
    fn push_at_the_rows_upper_end_has_one_side() {
        let t = Task::new(1, 3).unwrap();
        let s = st(t, &[1, 0, 3, 1]);
        assert_listed(
            listed(t, &noise("push=0.5"), &s, Action::MoveTo(2)),
            &[(&[2, 0, 3, 1], 0.5), (&[2, 0, 2, 1], 0.5)],
        );
    }

    #[test]
    fn kinds_combine_as_a_product_in_the_stated_order() {
        let t = Task::new(1, 3).unwrap();
        // Pick with grasp 0.5, then push 0.5: the failed pick leaves the object at 2 to push.
        let s = st(t, &[2, 0, 2, 3]);
        assert_listed(
            listed(t, &noise("grasp=0.5,push=0.5"), &s, Action::Pick),
            &[
                (&[2, 1, 0, 3], 0.5),
                (&[2, 0, 2, 3], 0.25),
                (&[2, 0, 1, 3], 0.125),
                (&[2, 0, 3, 3], 0.125),
            ],
        );
    }

    /// By hand: a valid pick under grasp 0.5 has two outcomes of ½ each, success first, so the
    /// cumulative sums are ½ and 1. `u` selects the first outcome whose sum *exceeds* it: u =
    /// 0.5 (exactly ½, a double) is the failure, just below ½ the success.
    #[test]
    fn the_sampler_takes_the_first_sum_strictly_above_u() {
        let t = Task::new(1, 3).unwrap();
        let s = st(t, &[2, 0, 2, 3]);
        let (picked, failed) = (st(t, &[2, 1, 0, 3]), s);
        let mut scratch = Vec::new();
        let draw = |u: f64, scratch: &mut Vec<_>| {
            sample(t, &noise("grasp=0.5"), &s, Action::Pick, u, scratch)
        };
        assert_eq!(draw(0.0, &mut scratch), picked);
        assert_eq!(draw(0.5 - f64::EPSILON, &mut scratch), picked);
        assert_eq!(draw(0.5, &mut scratch), failed);
        assert_eq!(draw(0.75, &mut scratch), failed);
    }

    fn arbitrary_noise() -> impl Strategy<Value = Noise> {
        let p = prop_oneof![Just(0.0), Just(1.0), 0.0..=1.0f64];
        (p.clone(), p.clone(), p.clone(), p.clone(), p).prop_map(
            |(grasp, slip, move_, push, sensor)| Noise {
                grasp,
                slip,
                move_,
                push,
                sensor,
                ..Noise::default()
            },
        )
    }

    fn task_strategy() -> impl Strategy<Value = Task> {
        (1usize..=4)
            .prop_flat_map(|n| (Just(n), n + 1..=n + 5))
            .prop_map(|(n, m)| Task::new(n, m).unwrap())
    }

    proptest! {
        #[test]
        fn outcomes_are_a_distribution_over_distinct_valid_states(
            task in task_strategy(),
            noise in arbitrary_noise(),
            seed in any::<u64>(),
            raw_action in 0usize..1000,
        ) {
            let mut rng = seed::episode(seed);
            let s = random_state(task, &mut rng);
            let a = Action::from_index(raw_action % task.num_actions());
            let out = outcomes(task, &noise, &s, a);
            let total: f64 = out.iter().map(|o| o.probability).sum();
            prop_assert!((total - 1.0).abs() < 1e-12, "{total}");
            for (k, o) in out.iter().enumerate() {
                prop_assert!(o.probability > 0.0 && o.probability <= 1.0);
                prop_assert_eq!(task.check_state(&o.state), Ok(()));
                prop_assert_eq!(o.state.target_pos, s.target_pos);
                prop_assert!(out[..k].iter().all(|p| p.state != o.state), "duplicate {:?}", o);
            }
            // An invalid action's outcomes are those of every other invalid action.
            if !is_valid(&s, a) {
                prop_assert_eq!(&out, &outcomes(task, &noise, &s, Action::MoveTo(s.arm_pos)));
            }
            let obs = observations(task, &noise, &s);
            let total: f64 = obs.iter().map(|o| o.probability).sum();
            prop_assert!((total - 1.0).abs() < 1e-12, "{total}");
            let mut rng = seed::episode(seed ^ 1);
            for _ in 0..20 {
                let o = observe(task, &noise, &s, &mut rng);
                prop_assert!(obs.iter().any(|x| x.state == o));
                prop_assert_eq!(task.check_state(&o), Ok(()));
                prop_assert_eq!((o.arm_pos, o.arm_state, o.target_pos), (s.arm_pos, s.arm_state, s.target_pos));
                for i in 0..task.objects() {
                    // A carried object is observed exactly.
                    prop_assert_eq!(o.objects_pos[i] == 0, s.objects_pos[i] == 0);
                }
            }
        }

        #[test]
        fn zero_noise_is_the_lessons_transition(
            task in task_strategy(),
            seed in any::<u64>(),
            raw_action in 0usize..1000,
        ) {
            let mut rng = seed::episode(seed);
            let s = random_state(task, &mut rng);
            let a = Action::from_index(raw_action % task.num_actions());
            let zero = Noise::default();
            prop_assert_eq!(
                outcomes(task, &zero, &s, a),
                vec![Outcome { state: transition(&s, a), probability: 1.0 }]
            );
            let before = rng.clone();
            prop_assert_eq!(observe(task, &zero, &s, &mut rng), s);
            prop_assert!(rng == before, "zero sensor noise draws nothing");
        }
    }

    /// Chi-square of `draws` samples against `expected` (state → probability), cells with an
    /// expected count below 5 pooled into one; returns (statistic, degrees of freedom).
    fn chi_square(
        counts: &HashMap<State, u64>,
        expected: &[Outcome<State>],
        draws: u64,
    ) -> (f64, usize) {
        let mut cells: Vec<(f64, f64)> = Vec::new();
        let (mut rare_obs, mut rare_exp) = (0.0, 0.0);
        for o in expected {
            let e = o.probability * draws as f64;
            let c = counts.get(&o.state).copied().unwrap_or(0) as f64;
            if e < 5.0 {
                rare_obs += c;
                rare_exp += e;
            } else {
                cells.push((c, e));
            }
        }
        if rare_exp > 0.0 {
            cells.push((rare_obs, rare_exp));
        }
        let stat = cells.iter().map(|(c, e)| (c - e) * (c - e) / e).sum();
        (stat, cells.len().saturating_sub(1))
    }

    /// The 0.999 quantile of chi-square with `dof` degrees of freedom, by Wilson–Hilferty
    /// (z = 3.090): a correct sampler exceeds it with probability about 1/1000 per case.
    fn chi_square_999(dof: usize) -> f64 {
        let k = dof as f64;
        let h = 2.0 / (9.0 * k);
        k * (1.0 - h + 3.090 * h.sqrt()).powi(3)
    }

    /// The env's sampler draws its true next states with the frequencies `outcomes` gives:
    /// 20,000 steps per case from a fixed seed, chi-square below its 0.999 quantile.
    #[test]
    fn the_sampler_matches_the_outcome_probabilities() {
        let draws = 20_000u64;
        let t2 = Task::new(2, 5).unwrap();
        let t3 = Task::new(3, 8).unwrap();
        let cases: Vec<(Task, Noise, State, Action)> = vec![
            (
                t2,
                noise("grasp=0.3,push=0.2"),
                st(t2, &[1, 0, 1, 3, 4, 5]),
                Action::Pick,
            ),
            (
                t2,
                noise("move=0.2,slip=0.3,push=0.1"),
                st(t2, &[3, 1, 0, 4, 1, 5]),
                Action::MoveTo(2),
            ),
            (
                t2,
                noise("push=0.5"),
                st(t2, &[2, 0, 1, 3, 4, 5]),
                Action::MoveTo(2),
            ),
            (
                t3,
                mixed(),
                st(t3, &[4, 2, 3, 0, 6, 1, 2, 8]),
                Action::MoveTo(7),
            ),
            (
                t3,
                noise("grasp=0.5,slip=0.5,move=0.5,push=0.5"),
                st(t3, &[5, 0, 5, 6, 4, 1, 2, 3]),
                Action::Pick,
            ),
        ];
        for (task, noise, s, a) in cases {
            let expected = outcomes(task, &noise, &s, a);
            assert!(expected.len() >= 2, "{expected:?}");
            let mut env =
                PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise).unwrap();
            env.reset(Some(99));
            let mut counts = HashMap::new();
            for _ in 0..draws {
                env.set_state(s).unwrap();
                env.step(a.index());
                *counts.entry(env.true_state()).or_insert(0u64) += 1;
            }
            assert!(
                counts
                    .keys()
                    .all(|k| expected.iter().any(|o| o.state == *k))
            );
            let (stat, dof) = chi_square(&counts, &expected, draws);
            assert!(
                stat < chi_square_999(dof),
                "{s:?} {a}: chi2 {stat} with {dof} dof"
            );
        }
    }

    /// Sensor noise draws its observations with the frequencies `observations` gives.
    #[test]
    fn observations_match_their_enumeration() {
        let draws = 20_000u64;
        let t2 = Task::new(2, 4).unwrap();
        let t3 = Task::new(3, 5).unwrap();
        for (task, noise, s) in [
            (t2, noise("sensor=0.3"), st(t2, &[1, 0, 1, 2, 3, 4])),
            (t3, noise("sensor=0.5"), st(t3, &[2, 1, 0, 1, 5, 2, 3, 4])),
            (t3, noise("sensor=1"), st(t3, &[2, 0, 1, 2, 3, 5, 4, 3])),
        ] {
            let expected = observations(task, &noise, &s);
            let mut rng = seed::episode(7);
            let mut counts = HashMap::new();
            for _ in 0..draws {
                *counts
                    .entry(observe(task, &noise, &s, &mut rng))
                    .or_insert(0u64) += 1;
            }
            let (stat, dof) = chi_square(&counts, &expected, draws);
            assert!(
                stat < chi_square_999(dof),
                "{s:?}: chi2 {stat} with {dof} dof"
            );
        }
        // (2,4), both objects on the row, sensor 1: object 1 moves to one of the 2 free
        // locations, then object 2 to one of the 2 then free: 4 observations of 1/4 each.
        let all = observations(t2, &noise("sensor=1"), &st(t2, &[1, 0, 1, 2, 3, 4]));
        assert_eq!(all.len(), 4);
        assert!(all.iter().all(|o| (o.probability - 0.25).abs() < 1e-15));
    }

    #[test]
    fn a_noisy_env_observes_its_start_and_steps_with_noise() {
        let task = Task::new(2, 6).unwrap();
        let plain = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise("sensor=1"))
                .unwrap();
        // The true start is the lesson's (the start is drawn before its observation); every
        // object is reported elsewhere.
        assert_eq!(env.true_state(), plain.true_state());
        let obs = env.state();
        for i in 0..2 {
            assert_ne!(obs.objects_pos[i], env.true_state().objects_pos[i]);
        }
        let first = env.reset(Some(5));
        assert_eq!(env.reset(Some(5)), first);
        assert_eq!(env.state(), first);
        assert_ne!(first, env.true_state());
        // Without sensor noise the observation is the true state.
        let mut env = PickPlace::with_noise(
            task,
            RewardKind::Shaped,
            Encoding::Raw,
            noise("move=0.5,push=0.5"),
        )
        .unwrap();
        env.reset(Some(5));
        for k in 0..200 {
            let step = env.step(k % task.num_actions());
            assert_eq!(step.state, env.true_state());
        }
    }
}
