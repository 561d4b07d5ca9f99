//! env › pick_place: the lesson's `PickPlaceDiscreteEnv` generalised to N objects on M
//! locations — the state, pure dynamics / reward / is-done (which hindsight relabelling calls on
//! made-up states), the reset distribution, observation encodings and an ASCII rendering.
//! [`PickPlace::with_noise`] adds the stochastic model of [`super::noise`]; `PickPlace::new`
//! (all noise zero) is the lesson's deterministic environment, bit for bit.
//!
//! Positions are stored exactly as the lesson writes them: 1-based locations, `0` for an object
//! being carried, `arm_state` 0 (empty) or k (holding object k). Array entries past the task's
//! object count are always 0 in both `objects_pos` and `target_pos`, so the pure functions can
//! loop over a fixed-size array without knowing N: a 0 never matches a location and 0 == 0 is
//! never a misplaced object.

use std::fmt::Write as _;

use rand::Rng as _;

use super::noise::{self, Noise, NoiseError};
use super::{Env, GoalEnv, Outcome, Step};
use crate::error::EnvError;
use crate::seed;

/// Largest number of objects a task may have (the arrays in [`State`] have this length).
pub const MAX_OBJECTS: usize = 8;
/// Largest number of locations a task may have (positions are stored as `u8`).
pub const MAX_LOCATIONS: usize = 250;

/// The size of a task: N objects on M locations, with N ≥ 1 and M ≥ N + 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Task {
    objects: u8,
    locations: u8,
}

impl Task {
    /// Checks the lesson's constraint (`'Not enough valid positions for objects'` when M < N+1).
    pub fn new(objects: usize, locations: usize) -> Result<Task, EnvError> {
        Task::from_i64(objects as i64, locations as i64)
    }

    /// As [`Task::new`], for numbers read from outside (they may be negative).
    pub fn from_i64(objects: i64, locations: i64) -> Result<Task, EnvError> {
        if !(1..=MAX_OBJECTS as i64).contains(&objects) {
            return Err(EnvError::Objects {
                got: objects,
                max: MAX_OBJECTS,
            });
        }
        let min = objects as usize + 1;
        if !(min as i64..=MAX_LOCATIONS as i64).contains(&locations) {
            return Err(EnvError::Locations {
                got: locations,
                min,
                max: MAX_LOCATIONS,
            });
        }
        Ok(Task {
            objects: objects as u8,
            locations: locations as u8,
        })
    }

    /// N, the number of objects.
    pub fn objects(self) -> usize {
        self.objects as usize
    }

    /// M, the number of locations.
    pub fn locations(self) -> usize {
        self.locations as usize
    }

    /// M + 2: pick, place and one move per location.
    pub fn num_actions(self) -> usize {
        self.locations() + 2
    }

    /// 2 + 2N, the length of the lesson's state vector.
    pub fn state_len(self) -> usize {
        2 + 2 * self.objects()
    }

    /// The action the lesson numbers `number` (1 pick, 2 place, k ≥ 3 move to location k − 2).
    pub fn action(self, number: i64) -> Result<Action, EnvError> {
        let max = self.num_actions();
        if (1..=max as i64).contains(&number) {
            Ok(Action::from_index(number as usize - 1))
        } else {
            Err(EnvError::Action { got: number, max })
        }
    }

    /// Reads the lesson's state vector `[arm_pos, arm_state, objects_pos(1..N), target_pos(1..N)]`
    /// and checks it is a state this task can be in.
    pub fn state_from_slice(self, v: &[i64]) -> Result<State, EnvError> {
        let (n, m) = (self.objects(), self.locations() as i64);
        if v.len() != self.state_len() {
            return Err(EnvError::StateLength {
                got: v.len(),
                expected: self.state_len(),
            });
        }
        let range = |field: String, got: i64, lo: i64, hi: i64, what: &str| {
            if (lo..=hi).contains(&got) {
                Ok(got as u8)
            } else {
                Err(EnvError::OutOfRange {
                    field,
                    got,
                    expected: format!("{lo}..={hi} ({what})"),
                })
            }
        };
        let mut state = State {
            arm_pos: range("arm_pos".into(), v[0], 1, m, "a location")?,
            arm_state: range(
                "arm_state".into(),
                v[1],
                0,
                n as i64,
                "0 empty or the held object",
            )?,
            ..State::default()
        };
        for i in 0..n {
            state.objects_pos[i] = range(
                format!("objects_pos({})", i + 1),
                v[2 + i],
                0,
                m,
                "a location, or 0 while carried",
            )?;
            state.target_pos[i] = range(
                format!("target_pos({})", i + 1),
                v[2 + n + i],
                1,
                m,
                "a location",
            )?;
        }
        self.check_state(&state)?;
        Ok(state)
    }

    /// Checks the invariants of a reachable state: at most one object per location, and
    /// `arm_state` agrees with which object (if any) has position 0.
    pub fn check_state(self, s: &State) -> Result<(), EnvError> {
        let n = self.objects();
        for i in 0..n {
            let p = s.objects_pos[i];
            if p == 0 {
                if s.arm_state as usize != i + 1 {
                    return Err(EnvError::CarryMismatch {
                        arm_state: s.arm_state,
                        detail: format!(
                            "objects_pos({}) = 0 (carried) needs arm_state = {}",
                            i + 1,
                            i + 1
                        ),
                    });
                }
            } else if let Some(j) = (0..i).find(|&j| s.objects_pos[j] == p) {
                return Err(EnvError::SharedLocation {
                    first: j + 1,
                    second: i + 1,
                    location: p,
                });
            }
        }
        if s.arm_state > 0 && s.objects_pos[s.arm_state as usize - 1] != 0 {
            return Err(EnvError::CarryMismatch {
                arm_state: s.arm_state,
                detail: format!(
                    "the held object's objects_pos({}) = {}, expected 0",
                    s.arm_state,
                    s.objects_pos[s.arm_state as usize - 1]
                ),
            });
        }
        Ok(())
    }

    /// Whether some state solves `s`'s task: its targets are distinct (every such goal is
    /// reachable, as M ≥ N + 1 leaves a free location to park an object on). Planners and
    /// solvers refuse the rest; the environment steps them (the lesson's code does).
    pub fn check_goal(self, s: &State) -> Result<(), EnvError> {
        let targets = &s.target_pos[..self.objects()];
        for (i, t) in targets.iter().enumerate() {
            if let Some(j) = targets[..i].iter().position(|u| u == t) {
                return Err(EnvError::UnreachableGoal {
                    first: j + 1,
                    second: i + 1,
                    location: *t,
                });
            }
        }
        Ok(())
    }

    /// Draws a start from exactly the lesson's `resetFuncSolution` distribution: the arm uniform
    /// over 1..M and empty; objects on distinct locations other than the arm's, in random order
    /// (`randperm` of the remaining locations); then target i uniform over the locations that are
    /// neither object i's start nor an earlier target.
    pub fn sample_start(self, rng: &mut seed::Rng) -> State {
        let (n, m) = (self.objects(), self.locations());
        let mut state = State {
            arm_pos: rng.random_range(1..=m as u8),
            ..State::default()
        };
        // Partial Fisher–Yates over the locations without the arm: a uniform ordered n-subset.
        let mut free = [0u8; MAX_LOCATIONS];
        let mut len = 0;
        for loc in (1..=m as u8).filter(|&l| l != state.arm_pos) {
            free[len] = loc;
            len += 1;
        }
        for i in 0..n {
            let j = rng.random_range(i..len);
            free.swap(i, j);
            state.objects_pos[i] = free[i];
        }
        for i in 0..n {
            let mut candidates = [0u8; MAX_LOCATIONS];
            let mut count = 0;
            for loc in 1..=m as u8 {
                if loc != state.objects_pos[i] && !state.target_pos[..i].contains(&loc) {
                    candidates[count] = loc;
                    count += 1;
                }
            }
            state.target_pos[i] = candidates[rng.random_range(0..count)];
        }
        state
    }

    /// Every start [`Task::sample_start`] can draw, with its probability under the lesson's
    /// reset law (they sum to 1): the arm 1/M; the ordered object tuple
    /// 1/((M−1)(M−2)…(M−N)); target i 1/|locations other than object i's start and earlier
    /// targets|. `None` when there would be more than `limit` starts.
    pub fn starts(self, limit: usize) -> Option<Vec<(State, f64)>> {
        let (n, m) = (self.objects(), self.locations());
        // Upper bound on the count: M · (M−1)!/(M−1−N)! · (M−1)^N.
        let mut bound = m as f64;
        for i in 0..n {
            bound *= ((m - 1 - i) * (m - 1)) as f64;
        }
        if bound > limit as f64 * 4.0 {
            return None;
        }
        let mut out = Vec::new();
        for arm in 1..=m as u8 {
            let base = State {
                arm_pos: arm,
                ..State::default()
            };
            self.place_objects(base, 0, 1.0 / m as f64, &mut out);
        }
        (out.len() <= limit).then_some(out)
    }

    fn place_objects(self, s: State, i: usize, p: f64, out: &mut Vec<(State, f64)>) {
        let (n, m) = (self.objects(), self.locations() as u8);
        if i == n {
            return self.place_targets(s, 0, p, out);
        }
        let free: Vec<u8> = (1..=m)
            .filter(|&l| l != s.arm_pos && !s.objects_pos[..i].contains(&l))
            .collect();
        for &loc in &free {
            let mut next = s;
            next.objects_pos[i] = loc;
            self.place_objects(next, i + 1, p / free.len() as f64, out);
        }
    }

    fn place_targets(self, s: State, i: usize, p: f64, out: &mut Vec<(State, f64)>) {
        if i == self.objects() {
            out.push((s, p));
            return;
        }
        let valid: Vec<u8> = (1..=self.locations() as u8)
            .filter(|&l| l != s.objects_pos[i] && !s.target_pos[..i].contains(&l))
            .collect();
        for &loc in &valid {
            let mut next = s;
            next.target_pos[i] = loc;
            self.place_targets(next, i + 1, p / valid.len() as f64, out);
        }
    }

    /// The lesson's state vector of `s` (length 2 + 2N).
    pub fn state_vec(self, s: &State) -> Vec<i64> {
        let n = self.objects();
        let mut v = Vec::with_capacity(self.state_len());
        v.push(s.arm_pos as i64);
        v.push(s.arm_state as i64);
        v.extend(s.objects_pos[..n].iter().map(|&p| p as i64));
        v.extend(s.target_pos[..n].iter().map(|&p| p as i64));
        v
    }

    /// Lesson numbers of the actions that change `s` (see [`is_valid`]).
    pub fn valid_action_numbers(self, s: &State) -> Vec<usize> {
        (0..self.num_actions())
            .filter(|&i| is_valid(s, Action::from_index(i)))
            .map(|i| i + 1)
            .collect()
    }

    /// A terminal picture of `s`: objects (`o1`), targets (`x1`) and the arm (`[A]`, or `[A1]`
    /// while it carries object 1) over the row of locations, then the lesson figure's status line.
    pub fn render(self, s: &State) -> String {
        let (n, m) = (self.objects(), self.locations());
        let width = 3 + digits(m.max(n)) + 1;
        let row = |label: &str, cell: &dyn Fn(u8) -> String| {
            let mut line = format!("{label:<8}");
            for loc in 1..=m as u8 {
                let _ = write!(line, "{:<width$}", cell(loc));
            }
            line.trim_end().to_string()
        };
        let arm = row("arm", &|loc| match (loc == s.arm_pos, s.arm_state) {
            (false, _) => ".".into(),
            (true, 0) => "[A]".into(),
            (true, k) => format!("[A{k}]"),
        });
        let objects = row("objects", &|loc| match s.object_at(loc) {
            Some(i) => format!("o{}", i + 1),
            None => ".".into(),
        });
        let targets = row("targets", &|loc| {
            let here: Vec<String> = (0..n)
                .filter(|&i| s.target_pos[i] == loc)
                .map(|i| format!("x{}", i + 1))
                .collect();
            if here.is_empty() {
                ".".into()
            } else {
                here.join(",")
            }
        });
        let locs = row("", &|loc| format!("L{loc}"));
        let status = match s.arm_state {
            0 => "Empty".to_string(),
            k => format!("Carrying Object {k}"),
        };
        let placed = (0..n)
            .filter(|&i| s.objects_pos[i] == s.target_pos[i])
            .count();
        format!(
            "{arm}\n{objects}\n{targets}\n{locs}\nArm at Location {} | Status: {status} | On target: {placed}/{n}\n",
            s.arm_pos
        )
    }
}

fn digits(x: usize) -> usize {
    x.to_string().len()
}

/// The lesson's state `[arm_pos, arm_state, objects_pos, target_pos]`, 1-based, 0 = carried.
/// Entries past the task's N are 0 in both arrays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct State {
    /// Location of the arm, 1..=M.
    pub arm_pos: u8,
    /// 0 when the arm is empty, k when it holds object k.
    pub arm_state: u8,
    /// Location of each object, 0 while it is carried.
    pub objects_pos: [u8; MAX_OBJECTS],
    /// Target location of each object.
    pub target_pos: [u8; MAX_OBJECTS],
}

impl State {
    /// Index (0-based) of the first object at location `loc` (≥ 1), as the lesson's
    /// `hasObjectAtPosition` finds it.
    #[inline]
    pub fn object_at(&self, loc: u8) -> Option<usize> {
        self.objects_pos.iter().position(|&p| p == loc)
    }

    /// Number of objects not on their target.
    #[inline]
    pub fn misplaced(&self) -> usize {
        self.objects_pos
            .iter()
            .zip(&self.target_pos)
            .filter(|(p, t)| p != t)
            .count()
    }
}

/// A PickPlace action, lesson numbering `index() + 1`: 1 pick, 2 place, k ≥ 3 move to k − 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Action {
    /// Pick the object under the arm (valid when the arm is empty and an object lies there).
    Pick,
    /// Place the held object (valid when the arm holds one and its location is empty).
    Place,
    /// Move the arm to a location (1-based); always succeeds without move noise.
    MoveTo(u8),
}

impl Action {
    /// The action with 0-based index `index` (0 pick, 1 place, 2 + j move to location j + 1).
    #[inline]
    pub fn from_index(index: usize) -> Action {
        match index {
            0 => Action::Pick,
            1 => Action::Place,
            i => Action::MoveTo((i - 1) as u8),
        }
    }

    /// The 0-based index (the lesson's action number − 1).
    #[inline]
    pub fn index(self) -> usize {
        match self {
            Action::Pick => 0,
            Action::Place => 1,
            Action::MoveTo(loc) => loc as usize + 1,
        }
    }

    /// The lesson's action number.
    pub fn number(self) -> usize {
        self.index() + 1
    }
}

impl std::fmt::Display for Action {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Action::Pick => write!(f, "pick"),
            Action::Place => write!(f, "place"),
            Action::MoveTo(loc) => write!(f, "move to {loc}"),
        }
    }
}

/// A pick changes the state: the arm is empty and an object lies at its location.
#[inline]
pub fn valid_pick(s: &State) -> bool {
    s.arm_state == 0 && s.object_at(s.arm_pos).is_some()
}

/// A place changes the state: the arm holds an object and its location is empty.
#[inline]
pub fn valid_place(s: &State) -> bool {
    s.arm_state > 0 && s.object_at(s.arm_pos).is_none()
}

/// Whether `a` changes `s`: a valid pick or place, or a move to another location. A move to the
/// arm's own location succeeds but changes nothing, so, like an invalid pick or place, it is
/// not a valid action (action masking leaves it out: a greedy policy that chose it would repeat
/// it forever).
#[inline]
pub fn is_valid(s: &State, a: Action) -> bool {
    match a {
        Action::Pick => valid_pick(s),
        Action::Place => valid_place(s),
        Action::MoveTo(loc) => loc != s.arm_pos,
    }
}

/// The lesson's `stepFuncSolution` dynamics; an invalid pick or place leaves `s` unchanged.
#[inline]
pub fn transition(s: &State, a: Action) -> State {
    let mut next = *s;
    match a {
        Action::Pick => {
            if s.arm_state == 0
                && let Some(i) = s.object_at(s.arm_pos)
            {
                next.arm_state = i as u8 + 1;
                next.objects_pos[i] = 0;
            }
        }
        Action::Place => {
            if valid_place(s) {
                next.objects_pos[s.arm_state as usize - 1] = s.arm_pos;
                next.arm_state = 0;
            }
        }
        Action::MoveTo(loc) => next.arm_pos = loc,
    }
    next
}

/// The lesson's `IsDoneFunc`, for N objects: every object on its target in `next`.
#[inline]
pub fn is_done(next: &State) -> bool {
    next.objects_pos == next.target_pos
}

/// The lesson's `RewardFunc` generalised to N objects, summed in the lesson's order so every
/// value equals MATLAB's double: +2 exactly if `next` is done; else 0, plus the action part read
/// on `s`, then −2 for each object not on its target in `next`.
#[inline]
pub fn shaped_reward(s: &State, a: Action, next: &State) -> f64 {
    if is_done(next) {
        return 2.0;
    }
    let mut reward = 0.0_f64;
    match a {
        Action::Pick => match s.object_at(s.arm_pos) {
            Some(i) if s.arm_state == 0 => {
                if s.target_pos[i] != s.arm_pos {
                    reward += 1.0;
                } else {
                    // Picking an object off its own target.
                    reward -= 5.0;
                }
            }
            _ => reward -= 5.0,
        },
        Action::Place => {
            if !valid_place(s) {
                reward -= 5.0;
            }
        }
        Action::MoveTo(loc) => {
            let holding = s.arm_state > 0;
            if s.arm_pos == loc {
                reward -= 0.01;
            } else if holding && loc == s.target_pos[s.arm_state as usize - 1] {
                reward += 1.5;
            } else if !holding && s.object_at(loc).is_some_and(|i| s.target_pos[i] != loc) {
                reward += 0.5;
            } else {
                reward -= 0.01;
            }
        }
    }
    for _ in 0..next.misplaced() {
        reward -= 2.0;
    }
    reward
}

/// The sparse companion for HER: +2 if `next` is done; else −0.01, and another −0.01 for an
/// invalid pick, an invalid place or a move to the arm's current location.
#[inline]
pub fn sparse_reward(s: &State, a: Action, next: &State) -> f64 {
    if is_done(next) {
        return 2.0;
    }
    let wasted = match a {
        Action::MoveTo(loc) => loc == s.arm_pos,
        other => !is_valid(s, other),
    };
    let mut reward = -0.01_f64;
    if wasted {
        reward -= 0.01;
    }
    reward
}

/// Which reward function an environment uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardKind {
    /// The lesson's `RewardFunc` ([`shaped_reward`]).
    #[default]
    Shaped,
    /// [`sparse_reward`].
    Sparse,
}

impl RewardKind {
    /// The names [`RewardKind`] parses from (its `Display`), in order.
    pub const NAMES: [&'static str; 2] = ["shaped", "sparse"];

    /// The reward of (s, a, next) under this function.
    #[inline]
    pub fn reward(self, s: &State, a: Action, next: &State) -> f64 {
        match self {
            RewardKind::Shaped => shaped_reward(s, a, next),
            RewardKind::Sparse => sparse_reward(s, a, next),
        }
    }
}

impl std::fmt::Display for RewardKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RewardKind::Shaped => "shaped",
            RewardKind::Sparse => "sparse",
        })
    }
}

impl std::str::FromStr for RewardKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "shaped" => Ok(RewardKind::Shaped),
            "sparse" => Ok(RewardKind::Sparse),
            other => Err(format!(
                "unknown reward {other:?}: expected \"shaped\" or \"sparse\""
            )),
        }
    }
}

/// How a state is turned into a network input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Encoding {
    /// The lesson's state vector as f32 (length 2 + 2N).
    #[default]
    Raw,
    /// Each field one-hot: arm_pos over 1..M (M), arm_state over 0..N (N + 1), each object's
    /// position over 0..M (M + 1, slot 0 = carried), each target over 1..M (M; a target 0,
    /// which only a literal hindsight relabel can make, sets no slot).
    OneHot,
    /// The one-hot encoding with the objects listed in a canonical order (by target, then
    /// position), and the arm state naming the carried object by its rank in that order. The
    /// task is symmetric in its objects (the reward, is-done and every fully observed noise
    /// kind treat them alike; sensor noise draws its misreports in object order, so there the
    /// symmetry holds in distribution only up to that order), so states that differ only by
    /// the objects' numbering get one observation: the critic sees N! times fewer distinct
    /// inputs. Same length as `one-hot`.
    OneHotSorted,
    /// `one-hot-sorted` followed by four relations per object, in the same order: it lies on
    /// its target, the arm is at it, the arm is at its target, another object lies on its
    /// target (4N more inputs). The rules of the task are stated in these relations, which a
    /// critic reading one-hot positions must otherwise learn slot by slot. As equalities of
    /// positions they hold for relabelled states too: a carried object (position 0) is never
    /// "at the arm"; under a literal hindsight relabel with target 0 it is "on its target"
    /// (as `is_done` counts it), and another object then "lies on" a target 0 while carried.
    Relational,
    /// The local facts of every location ([`super::entities`]: [`super::entities::FEATURES`]
    /// 0/1 values per location, location 1 first; M × 12 inputs), the input of the
    /// object-centric critic (`agent.critic = "entity"`). Symmetric in the objects, and the
    /// same features whatever N and M are.
    Entity,
}

impl Encoding {
    /// The names [`Encoding`] parses from (as configs write them), in order.
    pub const NAMES: [&'static str; 5] =
        ["raw", "one-hot", "one-hot-sorted", "relational", "entity"];

    /// The name configs write it as (one of [`Encoding::NAMES`]).
    pub fn name(self) -> &'static str {
        Encoding::NAMES[self as usize]
    }

    /// Length of the encoded observation for `task`.
    pub fn len(self, task: Task) -> usize {
        let (n, m) = (task.objects(), task.locations());
        match self {
            Encoding::Raw => task.state_len(),
            Encoding::OneHot | Encoding::OneHotSorted => m + (n + 1) + n * (m + 1) + n * m,
            Encoding::Relational => m + (n + 1) + n * (m + 1) + n * m + 4 * n,
            Encoding::Entity => m * super::entities::FEATURES,
        }
    }

    /// Writes the observation of `s` into `out` (length `self.len(task)`).
    pub fn encode(self, task: Task, s: &State, out: &mut [f32]) {
        let (n, m) = (task.objects(), task.locations());
        debug_assert_eq!(out.len(), self.len(task));
        match self {
            Encoding::Raw => {
                out[0] = s.arm_pos as f32;
                out[1] = s.arm_state as f32;
                for i in 0..n {
                    out[2 + i] = s.objects_pos[i] as f32;
                    out[2 + n + i] = s.target_pos[i] as f32;
                }
            }
            Encoding::OneHot => one_hot(n, m, s, |i| i, out),
            Encoding::OneHotSorted => {
                let order = canonical_order(n, s);
                one_hot(n, m, s, |k| order[k] as usize, out)
            }
            Encoding::Relational => {
                let order = canonical_order(n, s);
                let split = Encoding::OneHot.len(task);
                let (hot, relations) = out.split_at_mut(split);
                one_hot(n, m, s, |k| order[k] as usize, hot);
                let bit = |b: bool| if b { 1.0 } else { 0.0 };
                for (k, rel) in relations.chunks_exact_mut(4).enumerate() {
                    let i = order[k] as usize;
                    let (pos, target) = (s.objects_pos[i], s.target_pos[i]);
                    rel[0] = bit(pos == target);
                    rel[1] = bit(pos == s.arm_pos);
                    rel[2] = bit(target == s.arm_pos);
                    rel[3] = bit((0..n).any(|j| j != i && s.objects_pos[j] == target));
                }
            }
            Encoding::Entity => super::entities::encode(task, s, out),
        }
    }
}

/// The objects' indices sorted by (target, position): ties only between objects equal in both,
/// whose order cannot show in an encoding.
#[inline]
pub(crate) fn canonical_order(n: usize, s: &State) -> [u8; MAX_OBJECTS] {
    let mut order = [0u8; MAX_OBJECTS];
    for (i, slot) in order[..n].iter_mut().enumerate() {
        *slot = i as u8;
    }
    order[..n].sort_unstable_by_key(|&i| (s.target_pos[i as usize], s.objects_pos[i as usize]));
    order
}

/// The one-hot encoding of `s` with the `k`-th object slot showing object `object(k)`; the arm
/// state names the carried object by its slot.
#[inline]
fn one_hot(n: usize, m: usize, s: &State, object: impl Fn(usize) -> usize, out: &mut [f32]) {
    out.fill(0.0);
    out[s.arm_pos as usize - 1] = 1.0;
    let mut base = m;
    let carried_slot = match s.arm_state {
        0 => 0,
        held => (0..n)
            .position(|k| object(k) + 1 == held as usize)
            .map_or(0, |k| k + 1),
    };
    out[base + carried_slot] = 1.0;
    base += n + 1;
    for k in 0..n {
        out[base + s.objects_pos[object(k)] as usize] = 1.0;
        base += m + 1;
    }
    for k in 0..n {
        let target = s.target_pos[object(k)];
        if target > 0 {
            out[base + target as usize - 1] = 1.0;
        }
        base += m;
    }
}

/// The lesson's state vector of a `one-hot` encoding ([`Encoding::OneHot`] of `task`: `values`
/// of its length), or `None` unless every field has exactly one slot at 1 and the rest at 0.
/// (The vector may still not be a valid state: check it with [`Task::state_from_slice`].)
pub fn decode_one_hot(task: Task, values: &[f64]) -> Option<Vec<i64>> {
    let (n, m) = (task.objects(), task.locations());
    if values.len() != Encoding::OneHot.len(task) {
        return None;
    }
    let mut v = vec![0i64; task.state_len()];
    v[0] = one_slot(&values[..m])? as i64 + 1;
    let mut base = m;
    v[1] = one_slot(&values[base..base + n + 1])? as i64;
    base += n + 1;
    for i in 0..n {
        v[2 + i] = one_slot(&values[base..base + m + 1])? as i64;
        base += m + 1;
    }
    for i in 0..n {
        v[2 + n + i] = one_slot(&values[base..base + m])? as i64 + 1;
        base += m;
    }
    Some(v)
}

/// The one slot of a one-hot code at 1, the others at 0; `None` otherwise.
fn one_slot(slots: &[f64]) -> Option<usize> {
    let mut found = None;
    for (i, &v) in slots.iter().enumerate() {
        match v {
            1.0 if found.is_none() => found = Some(i),
            0.0 => {}
            _ => return None,
        }
    }
    found
}

/// The goal view's one-hot observations (the lesson's `goalConditionInfo` as a network reads
/// it): the observation is the arm over 1..M, the arm state over 0..N and each object over
/// 0..M (0 = carried); the achieved goal is each object over 0..M, the desired goal each
/// target over 0..M, `M + 1` slots per object in both.
pub mod goal_one_hot {
    use super::{MAX_OBJECTS, State, Task};

    /// The lengths of the observation and of each goal.
    pub fn lens(task: Task) -> (usize, usize) {
        let (n, m) = (task.objects(), task.locations());
        (m + (n + 1) + n * (m + 1), n * (m + 1))
    }

    /// The observation, achieved goal and desired goal of `s` (each of its length, [`lens`]).
    pub fn encode(
        task: Task,
        s: &State,
        obs: &mut [f32],
        achieved: &mut [f32],
        desired: &mut [f32],
    ) {
        let (n, m) = (task.objects(), task.locations());
        obs.fill(0.0);
        obs[s.arm_pos as usize - 1] = 1.0;
        obs[m + s.arm_state as usize] = 1.0;
        positions(&s.objects_pos[..n], m, &mut obs[m + n + 1..]);
        positions(&s.objects_pos[..n], m, achieved);
        positions(&s.target_pos[..n], m, desired);
    }

    /// One-hot positions `0..=M` of `values`, `M + 1` slots each, into `out`.
    fn positions(values: &[u8], m: usize, out: &mut [f32]) {
        out.fill(0.0);
        for (i, &p) in values.iter().enumerate() {
            out[i * (m + 1) + p as usize] = 1.0;
        }
    }

    /// The positions a goal's one-hot codes name (`codes` of one goal's length); an error
    /// naming the object whose code is not one slot at 1 and the rest at 0.
    pub fn decode(task: Task, codes: &[f64]) -> Result<[u8; MAX_OBJECTS], String> {
        let (n, m) = (task.objects(), task.locations());
        if codes.len() != n * (m + 1) {
            return Err(format!(
                "{} values, expected {} ({n} objects × {} slots)",
                codes.len(),
                n * (m + 1),
                m + 1
            ));
        }
        let mut out = [0u8; MAX_OBJECTS];
        for (i, code) in codes.chunks_exact(m + 1).enumerate() {
            out[i] = super::one_slot(code).ok_or_else(|| {
                format!("object {}: not a one-hot code over 0..{m}: {code:?}", i + 1)
            })? as u8;
        }
        Ok(out)
    }
}

impl std::str::FromStr for Encoding {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "raw" => Ok(Encoding::Raw),
            "one-hot" => Ok(Encoding::OneHot),
            "one-hot-sorted" => Ok(Encoding::OneHotSorted),
            "relational" => Ok(Encoding::Relational),
            "entity" => Ok(Encoding::Entity),
            other => Err(format!(
                "unknown encoding {other:?}: expected \"raw\", \"one-hot\", \"one-hot-sorted\", \
                 \"relational\" or \"entity\""
            )),
        }
    }
}

/// The PickPlace environment: a task, its reward function, observation encoding and noise, the
/// current true state and observation, and the generator starts (and, with noise, outcomes and
/// observations) are drawn from. Without noise (`PickPlace::new`) it is the lesson's
/// environment and draws nothing but starts; with noise see [`super::noise`].
#[derive(Clone, Debug)]
pub struct PickPlace {
    /// N objects on M locations.
    pub task: Task,
    /// The reward function `step` uses.
    pub reward: RewardKind,
    /// The observation encoding `encode` writes.
    pub encoding: Encoding,
    noise: Noise,
    /// `num_actions()` without noise, 0 with: one comparison both checks an action index and
    /// keeps the lesson's path (`action < fast_limit`), so zero noise costs nothing per step.
    fast_limit: usize,
    /// The observation. Without noise it is also the true state, so the lesson's path reads
    /// and writes this one field, as before noise existed.
    view: State,
    /// The true state when there is noise (unused without).
    hidden: State,
    rng: seed::Rng,
    scratch: Vec<Outcome<State>>,
}

impl PickPlace {
    /// A new environment, already in the start `reset(Some(0))` would give.
    pub fn new(task: Task, reward: RewardKind, encoding: Encoding) -> Self {
        let mut rng = seed::episode(0);
        let state = task.sample_start(&mut rng);
        PickPlace {
            task,
            reward,
            encoding,
            noise: Noise::default(),
            fast_limit: task.num_actions(),
            view: state,
            hidden: state,
            rng,
            scratch: Vec::new(),
        }
    }

    /// A new environment with `noise` (checked against the task), already in the start and
    /// observation `reset(Some(0))` would give. With all noise zero it is [`PickPlace::new`].
    pub fn with_noise(
        task: Task,
        reward: RewardKind,
        encoding: Encoding,
        noise: Noise,
    ) -> Result<Self, NoiseError> {
        noise.validate(task)?;
        let mut env = PickPlace::new(task, reward, encoding);
        if !noise.is_zero() {
            env.fast_limit = 0;
        }
        env.noise = noise;
        env.reset(Some(0));
        Ok(env)
    }

    /// The noise this environment applies.
    pub fn noise(&self) -> &Noise {
        &self.noise
    }

    /// Puts the environment in true state `state` (checked against the task), observed exactly:
    /// nothing is drawn, even under sensor noise.
    pub fn set_state(&mut self, state: State) -> Result<(), EnvError> {
        self.task.check_state(&state)?;
        self.view = state;
        self.hidden = state;
        Ok(())
    }

    /// Everything an episode in progress is besides the task: the observation, the true state
    /// and the generator (its position included) — what a copy or a pickle of the environment
    /// carries ([`PickPlace::restore`] puts it back).
    pub fn snapshot(&self) -> (State, State, seed::Rng) {
        (self.view, *self.truth(), self.rng.clone())
    }

    /// Puts back a [`PickPlace::snapshot`] (both states checked against the task): the
    /// environment continues exactly as the one it was taken from.
    pub fn restore(&mut self, view: State, truth: State, rng: seed::Rng) -> Result<(), EnvError> {
        self.task.check_state(&view)?;
        self.task.check_state(&truth)?;
        self.view = view;
        self.hidden = truth;
        self.rng = rng;
        Ok(())
    }

    /// Number of actions that change the current observation, and the n-th of them (moves
    /// elsewhere first, then pick or place — never both): drawing `nth` uniformly below `count`
    /// is a uniformly random valid action in O(1), which the benchmarks and random policies use.
    #[inline]
    pub fn valid_action_count(&self) -> usize {
        let s = &self.view;
        self.task.locations() - 1 + (valid_pick(s) || valid_place(s)) as usize
    }

    /// See [`PickPlace::valid_action_count`]; `nth < valid_action_count()`.
    #[inline]
    pub fn nth_valid_action(&self, nth: usize) -> Action {
        if nth + 1 < self.task.locations() {
            // Moves to every location but the arm's own.
            let loc = nth as u8 + 1;
            Action::MoveTo(if loc < self.view.arm_pos {
                loc
            } else {
                loc + 1
            })
        } else if self.view.arm_state == 0 {
            Action::Pick
        } else {
            Action::Place
        }
    }

    /// The true state: `hidden` with noise, `view` without.
    #[inline]
    fn truth(&self) -> &State {
        if self.fast_limit == 0 {
            &self.hidden
        } else {
            &self.view
        }
    }

    /// The lesson's step, without noise: `view` is the true state.
    #[inline(always)]
    fn step_lesson(&mut self, a: Action) -> Step<State> {
        let next = transition(&self.view, a);
        let reward = self.reward.reward(&self.view, a, &next);
        self.view = next;
        Step {
            state: next,
            reward,
            terminated: is_done(&next),
            truncated: false,
        }
    }

    /// The noisy step (see [`super::noise`]): the true next state drawn from the outcomes, the
    /// reward and termination on the true transition, then the observation. Also where an
    /// out-of-range action index panics, for both paths.
    #[inline(never)]
    fn step_noisy(&mut self, action: usize) -> Step<State> {
        assert!(
            action < self.task.num_actions(),
            "action index {action} out of range"
        );
        let a = Action::from_index(action);
        if self.fast_limit != 0 {
            // No noise, but `task` was replaced by a larger one after construction.
            return self.step_lesson(a);
        }
        let next = if self.noise.has_dynamics() {
            let u = self.rng.random::<f64>();
            noise::sample(
                self.task,
                &self.noise,
                &self.hidden,
                a,
                u,
                &mut self.scratch,
            )
        } else {
            transition(&self.hidden, a)
        };
        let reward = self.reward.reward(&self.hidden, a, &next);
        self.hidden = next;
        self.view = noise::observe(self.task, &self.noise, &next, &mut self.rng);
        Step {
            state: self.view,
            reward,
            terminated: is_done(&next),
            truncated: false,
        }
    }
}

impl Env for PickPlace {
    type State = State;

    fn num_actions(&self) -> usize {
        self.task.num_actions()
    }

    fn obs_len(&self) -> usize {
        self.encoding.len(self.task)
    }

    fn reset(&mut self, seed: Option<u64>) -> State {
        if let Some(seed) = seed {
            self.rng = seed::episode(seed);
        }
        let start = self.task.sample_start(&mut self.rng);
        self.hidden = start;
        self.view = noise::observe(self.task, &self.noise, &start, &mut self.rng);
        self.view
    }

    #[inline]
    fn step(&mut self, action: usize) -> Step<State> {
        if action >= self.fast_limit {
            return self.step_noisy(action);
        }
        self.step_lesson(Action::from_index(action))
    }

    /// The observation (the true state without sensor noise).
    fn state(&self) -> State {
        self.view
    }

    fn true_state(&self) -> State {
        *self.truth()
    }

    fn outcomes(&self, state: &State, action: usize) -> Option<Vec<Outcome<State>>> {
        Some(noise::outcomes(
            self.task,
            &self.noise,
            state,
            Action::from_index(action),
        ))
    }

    fn valid_actions(&self, state: &State, mask: &mut [bool]) {
        for (i, valid) in mask.iter_mut().enumerate() {
            *valid = is_valid(state, Action::from_index(i));
        }
    }

    /// The move to the arm's own location: it changes nothing (but what push noise does).
    fn wait_action(&self, state: &State) -> Option<usize> {
        Some(Action::MoveTo(state.arm_pos).index())
    }

    fn encode(&self, state: &State, out: &mut [f32]) {
        self.encoding.encode(self.task, state, out)
    }

    fn generator(&mut self) -> Option<&mut seed::Rng> {
        Some(&mut self.rng)
    }

    fn reset_to(&mut self, start: &State) -> Option<State> {
        self.set_state(*start).ok()?;
        Some(self.view)
    }
}

/// The lesson's goal condition `{{1,[3..2+N],1,[3+N..2+2N]}}`: achieved goal = `objects_pos`,
/// desired goal = `target_pos`.
impl GoalEnv for PickPlace {
    type Goal = [u8; MAX_OBJECTS];

    fn achieved_goal(&self, state: &State) -> Self::Goal {
        state.objects_pos
    }

    fn desired_goal(&self, state: &State) -> Self::Goal {
        state.target_pos
    }

    fn with_desired_goal(&self, state: &State, goal: Self::Goal) -> State {
        State {
            target_pos: goal,
            ..*state
        }
    }

    fn reward(&self, state: &State, action: usize, next: &State) -> f64 {
        self.reward.reward(state, Action::from_index(action), next)
    }

    fn is_done(&self, _state: &State, _action: usize, next: &State) -> bool {
        is_done(next)
    }

    fn goal_distance(&self, state: &State) -> u32 {
        state.misplaced() as u32
    }

    /// A goal with a 0 (an object carried) names no placement.
    fn is_valid_goal(&self, goal: &Self::Goal) -> bool {
        goal[..self.task.objects()].iter().all(|&p| p != 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A state from the lesson's vector, unchecked (some lesson tests use unreachable vectors).
    fn st(task: Task, v: &[u8]) -> State {
        let n = task.objects();
        let mut s = State {
            arm_pos: v[0],
            arm_state: v[1],
            ..State::default()
        };
        s.objects_pos[..n].copy_from_slice(&v[2..2 + n]);
        s.target_pos[..n].copy_from_slice(&v[2 + n..2 + 2 * n]);
        s
    }

    fn one() -> Task {
        Task::new(1, 3).unwrap()
    }
    fn two() -> Task {
        Task::new(2, 6).unwrap()
    }

    // ---- The lesson's TestResetFuncPickPlaceEnv ----

    #[test]
    fn reset_meets_the_lesson_constraints() {
        for (n, m) in [(1, 3), (2, 6), (3, 4), (4, 12)] {
            let task = Task::new(n, m).unwrap();
            let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
            for seed in 0..200 {
                let s = env.reset(Some(seed));
                assert_reset_constraints(task, &s);
                assert_eq!(env.state(), s, "observation == state");
            }
        }
    }

    fn assert_reset_constraints(task: Task, s: &State) {
        let (n, m) = (task.objects(), task.locations() as u8);
        assert!((1..=m).contains(&s.arm_pos), "arm in range: {s:?}");
        assert_eq!(s.arm_state, 0, "arm starts empty");
        for i in 0..n {
            assert!((1..=m).contains(&s.objects_pos[i]));
            assert!((1..=m).contains(&s.target_pos[i]));
            assert_ne!(s.objects_pos[i], s.arm_pos, "object not at the arm: {s:?}");
            assert_ne!(s.objects_pos[i], s.target_pos[i], "target not the start");
            for j in 0..i {
                assert_ne!(s.objects_pos[i], s.objects_pos[j], "objects distinct");
                assert_ne!(s.target_pos[i], s.target_pos[j], "targets distinct");
            }
        }
        assert!(s.objects_pos[n..].iter().all(|&p| p == 0));
        assert!(s.target_pos[n..].iter().all(|&p| p == 0));
        assert_eq!(task.check_state(s), Ok(()));
    }

    #[test]
    fn reset_with_a_seed_repeats_and_without_continues() {
        let mut env = PickPlace::new(two(), RewardKind::Shaped, Encoding::Raw);
        let a = env.reset(Some(42));
        let b = env.reset(None);
        assert_eq!(env.reset(Some(42)), a);
        assert_eq!(env.reset(None), b);
    }

    /// The distribution is the lesson's, not merely valid: on (1,3) each of the 12 starts has
    /// probability 1/3 (arm) · 1/2 (object) · 1/2 (target) = 1/12, checked with a chi-square
    /// bound. On (2,6) targets may land on the arm's start or on another object's start.
    #[test]
    fn reset_distribution_is_the_lessons() {
        let task = one();
        let mut rng = seed::episode(1);
        let mut counts = std::collections::HashMap::new();
        let draws = 120_000;
        for _ in 0..draws {
            *counts.entry(task.sample_start(&mut rng)).or_insert(0u32) += 1;
        }
        assert_eq!(counts.len(), 12);
        let expected = draws as f64 / 12.0;
        let chi2: f64 = counts
            .values()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum();
        // 11 degrees of freedom: P(chi2 > 31.3) ≈ 0.001.
        assert!(chi2 < 31.3, "chi2 = {chi2}");

        let task = two();
        let (mut on_arm, mut on_other) = (0, 0);
        for _ in 0..10_000 {
            let s = task.sample_start(&mut rng);
            on_arm += s.target_pos[..2].contains(&s.arm_pos) as u32;
            on_other +=
                (s.target_pos[0] == s.objects_pos[1] || s.target_pos[1] == s.objects_pos[0]) as u32;
        }
        assert!(on_arm > 0 && on_other > 0);
    }

    #[test]
    fn starts_enumerate_the_reset_law() {
        // (1,3): 3 arms · 2 objects · 2 targets; (2,6): 6 · 20 · 21 (t1 = o2 leaves 5 targets
        // for object 2, otherwise 4).
        for (n, m, count) in [(1, 3, Some(12)), (2, 6, Some(2520)), (3, 5, None)] {
            let task = Task::new(n, m).unwrap();
            let starts = task.starts(100_000).unwrap();
            if let Some(count) = count {
                assert_eq!(starts.len(), count);
            }
            let total: f64 = starts.iter().map(|s| s.1).sum();
            assert!((total - 1.0).abs() < 1e-12, "{total}");
            let mut rng = seed::episode(11);
            let set: std::collections::HashSet<State> = starts.iter().map(|s| s.0).collect();
            for _ in 0..2000 {
                assert!(set.contains(&task.sample_start(&mut rng)));
            }
        }
        // The swap start of (2,6) has probability 1/6 · 1/20 · 1/5 · 1/5.
        let task = two();
        let swap = st(task, &[1, 0, 2, 3, 3, 2]);
        let p = task
            .starts(10_000)
            .unwrap()
            .into_iter()
            .find(|s| s.0 == swap)
            .unwrap()
            .1;
        assert!((p - 1.0 / 3000.0).abs() < 1e-15);
        assert!(Task::new(4, 12).unwrap().starts(100_000).is_none());
    }

    // ---- The lesson's TestStepFuncPickPlaceEnv ----

    fn step_from(task: Task, v: &[u8], action: usize) -> State {
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        env.set_state(st(task, v)).unwrap();
        env.step(task.action(action as i64).unwrap().index()).state
    }

    #[test]
    fn pick_valid() {
        assert_eq!(step_from(one(), &[2, 0, 2, 3], 1), st(one(), &[2, 1, 0, 3]));
    }

    #[test]
    fn pick_invalid_no_object() {
        assert_eq!(step_from(one(), &[1, 0, 2, 3], 1), st(one(), &[1, 0, 2, 3]));
    }

    #[test]
    fn pick_invalid_arm_not_empty() {
        // Holding object 1 at location 2 while object 2 lies there too.
        let s = [2, 1, 0, 2, 4, 5];
        assert_eq!(step_from(two(), &s, 1), st(two(), &s));
    }

    #[test]
    fn place_valid() {
        assert_eq!(step_from(one(), &[3, 1, 0, 3], 2), st(one(), &[3, 0, 3, 3]));
    }

    #[test]
    fn place_invalid_arm_empty() {
        assert_eq!(step_from(one(), &[3, 0, 1, 3], 2), st(one(), &[3, 0, 1, 3]));
    }

    #[test]
    fn place_invalid_location_occupied() {
        let s = [4, 1, 0, 4, 1, 2];
        assert_eq!(step_from(two(), &s, 2), st(two(), &s));
    }

    #[test]
    fn move_action_4_goes_to_location_2() {
        assert_eq!(step_from(one(), &[1, 0, 3, 2], 4), st(one(), &[2, 0, 3, 2]));
    }

    #[test]
    fn move_with_object_action_5_goes_to_location_3() {
        assert_eq!(step_from(one(), &[1, 1, 0, 3], 5), st(one(), &[3, 1, 0, 3]));
    }

    // ---- The lesson's TestIsDoneFuncPickPlaceEnv ----

    #[test]
    fn is_done_cases() {
        for v in [[3, 0, 3, 3], [3, 0, 2, 2], [3, 0, 1, 1]] {
            assert!(is_done(&st(one(), &v)), "{v:?} is done");
        }
        for v in [[3, 0, 1, 3], [3, 0, 2, 3], [3, 0, 0, 3]] {
            assert!(!is_done(&st(one(), &v)), "{v:?} is not done");
        }
    }

    // ---- Hand-derived rewards, one per branch. Values are the f64 sums the lesson computes:
    // start at 0, add the action part, then subtract 2 per misplaced object in NextState. ----

    fn shaped(task: Task, s: &[u8], action: i64) -> f64 {
        let s = st(task, s);
        let a = task.action(action).unwrap();
        shaped_reward(&s, a, &transition(&s, a))
    }

    // The 17-digit literals are how MATLAB prints these doubles (`sprintf('%.17g', x)`).
    #[test]
    #[allow(clippy::excessive_precision)]
    fn shaped_reward_every_branch() {
        let t = one();
        // Done after place: exactly 2 whatever the action part would have been.
        assert_eq!(shaped(t, &[3, 1, 0, 3], 2), 2.0);
        // Valid pick of a misplaced object: 0 + 1 = 1, then carried (0 ≠ 3): 1 − 2 = −1.
        assert_eq!(shaped(t, &[2, 0, 2, 3], 1), -1.0);
        // Pick off its own target, two objects: 0 − 5 = −5; object 1 now carried, object 2
        // misplaced: −5 − 2 − 2 = −9.
        assert_eq!(shaped(two(), &[1, 0, 1, 3, 1, 4], 1), -9.0);
        // Invalid pick (nothing there): 0 − 5 − 2 = −7.
        assert_eq!(shaped(t, &[1, 0, 2, 3], 1), -7.0);
        // Invalid pick (arm full): 0 − 5, object 1 still carried, object 2 misplaced: −9.
        assert_eq!(shaped(two(), &[2, 1, 0, 2, 4, 5], 1), -9.0);
        // Valid place off target: 0 + 0 − 2 = −2.
        assert_eq!(shaped(t, &[2, 1, 0, 3], 2), -2.0);
        // Invalid place (arm empty): 0 − 5 − 2 = −7.
        assert_eq!(shaped(t, &[3, 0, 1, 3], 2), -7.0);
        // Invalid place (occupied): −5 − 2 − 2 = −9.
        assert_eq!(shaped(two(), &[4, 1, 0, 4, 1, 2], 2), -9.0);
        // Move to the arm's own location: 0 − 0.01 = −0.01, then −0.01 − 2: the double MATLAB
        // prints with 17 digits as −2.0099999999999998 (shortest round-trip form: −2.01).
        assert_eq!(shaped(t, &[1, 0, 2, 3], 3), -2.0099999999999998);
        assert_eq!(shaped(t, &[1, 0, 2, 3], 3).to_bits(), 0xc000147ae147ae14);
        // Move holding the object to its target: 0 + 1.5 − 2 = −0.5.
        assert_eq!(shaped(t, &[1, 1, 0, 3], 5), -0.5);
        // Move empty to a misplaced object: 0 + 0.5 − 2 = −1.5.
        assert_eq!(shaped(t, &[1, 0, 2, 3], 4), -1.5);
        // Move empty to an object already on its target: the −0.01 branch; two objects, object 2
        // misplaced: −0.01 − 2 = −2.0099999999999998.
        assert_eq!(shaped(two(), &[2, 0, 1, 3, 1, 4], 3), -2.0099999999999998);
        // Move holding, not to the target: −0.01 − 2.
        assert_eq!(shaped(t, &[1, 1, 0, 3], 4), -2.0099999999999998);
        // Move empty to an empty location, two misplaced: ((0 − 0.01) − 2) − 2, which is the
        // double nearest −4.01 (checked in Python: both are 0xc0100a3d70a3d70a).
        assert_eq!(shaped(two(), &[1, 0, 2, 3, 5, 6], 6), (-0.01 - 2.0) - 2.0);
        assert_eq!(shaped(two(), &[1, 0, 2, 3, 5, 6], 6), -4.01);
    }

    #[test]
    fn sparse_reward_every_branch() {
        let t = one();
        let sparse = |task: Task, v: &[u8], a: i64| {
            let s = st(task, v);
            let a = task.action(a).unwrap();
            sparse_reward(&s, a, &transition(&s, a))
        };
        assert_eq!(sparse(t, &[3, 1, 0, 3], 2), 2.0); // done
        assert_eq!(sparse(t, &[2, 0, 2, 3], 1), -0.01); // valid pick
        assert_eq!(sparse(t, &[1, 0, 2, 3], 1), -0.02); // invalid pick: −0.01 − 0.01
        assert_eq!(sparse(t, &[3, 0, 1, 3], 2), -0.02); // invalid place
        assert_eq!(sparse(t, &[1, 0, 2, 3], 3), -0.02); // move to own location
        assert_eq!(sparse(t, &[1, 0, 2, 3], 4), -0.01); // ordinary move
    }

    #[test]
    fn actions_number_from_one() {
        let t = two();
        assert_eq!(t.action(1), Ok(Action::Pick));
        assert_eq!(t.action(2), Ok(Action::Place));
        assert_eq!(t.action(3), Ok(Action::MoveTo(1)));
        assert_eq!(t.action(8), Ok(Action::MoveTo(6)));
        assert_eq!(t.action(9), Err(EnvError::Action { got: 9, max: 8 }));
        assert_eq!(t.action(0), Err(EnvError::Action { got: 0, max: 8 }));
        for i in 0..t.num_actions() {
            assert_eq!(Action::from_index(i).index(), i);
        }
    }

    #[test]
    fn task_and_state_validation_name_the_value() {
        assert!(Task::new(0, 3).is_err());
        let e = Task::new(2, 2).unwrap_err().to_string();
        assert!(e.contains("got 2") && e.contains("between 3"), "{e}");
        let t = two();
        let err = |v: &[i64]| t.state_from_slice(v).unwrap_err().to_string();
        assert!(err(&[1, 0, 2]).contains("length 3, expected 6"));
        assert!(err(&[7, 0, 2, 3, 4, 5]).contains("arm_pos = 7"));
        assert!(err(&[1, 3, 2, 3, 4, 5]).contains("arm_state = 3"));
        assert!(err(&[1, 0, 2, 9, 4, 5]).contains("objects_pos(2) = 9"));
        assert!(err(&[1, 0, 2, 3, 4, 0]).contains("target_pos(2) = 0"));
        assert!(err(&[1, 0, 2, 2, 4, 5]).contains("objects 1 and 2 both lie at location 2"));
        assert!(err(&[1, 0, 0, 2, 4, 5]).contains("objects_pos(1) = 0"));
        assert!(err(&[1, 2, 1, 2, 4, 5]).contains("arm_state = 2"));
        assert_eq!(
            t.state_from_slice(&[1, 2, 3, 0, 4, 5])
                .map(|s| t.state_vec(&s)),
            Ok(vec![1, 2, 3, 0, 4, 5])
        );
    }

    #[test]
    fn one_hot_decodes_back_to_the_state_and_refuses_other_codes() {
        let task = Task::new(2, 6).unwrap();
        let state = task.state_from_slice(&[3, 2, 4, 0, 1, 6]).unwrap();
        let mut code = vec![0.0f32; Encoding::OneHot.len(task)];
        Encoding::OneHot.encode(task, &state, &mut code);
        let values: Vec<f64> = code.iter().map(|&v| v as f64).collect();
        assert_eq!(decode_one_hot(task, &values), Some(task.state_vec(&state)));
        let mut two = values.clone();
        two[1] = 1.0; // a second arm position
        assert_eq!(decode_one_hot(task, &two), None);
        let mut half = values.clone();
        half[2] = 0.5;
        assert_eq!(decode_one_hot(task, &half), None);
        assert_eq!(decode_one_hot(task, &values[1..]), None);
    }

    /// The goal view's one-hot codes by hand on (2,6) for the state [3, 2, 4, 0, 1, 6]: the
    /// observation sets arm slot 2, arm-state slot 6 + 2 and the objects' slots 4 and 0 of
    /// their 7 each; the goals decode back to the positions (4, 0) and targets (1, 6).
    #[test]
    fn the_goal_view_encodes_and_decodes_positions() {
        let task = Task::new(2, 6).unwrap();
        let state = task.state_from_slice(&[3, 2, 4, 0, 1, 6]).unwrap();
        let (obs_len, goal_len) = goal_one_hot::lens(task);
        assert_eq!((obs_len, goal_len), (6 + 3 + 14, 14));
        let (mut obs, mut achieved, mut desired) =
            (vec![0.0; obs_len], vec![0.0; goal_len], vec![0.0; goal_len]);
        goal_one_hot::encode(task, &state, &mut obs, &mut achieved, &mut desired);
        let ones = |v: &[f32]| -> Vec<usize> { (0..v.len()).filter(|&i| v[i] == 1.0).collect() };
        assert_eq!(ones(&obs), [2, 6 + 2, 9 + 4, 9 + 7]);
        let decode = |v: &[f32]| {
            let v: Vec<f64> = v.iter().map(|&x| x as f64).collect();
            goal_one_hot::decode(task, &v).unwrap()[..2].to_vec()
        };
        assert_eq!(decode(&achieved), [4, 0]);
        assert_eq!(decode(&desired), [1, 6]);
        let mut bad: Vec<f64> = achieved.iter().map(|&x| x as f64).collect();
        bad[8] = 1.0;
        let e = goal_one_hot::decode(task, &bad).unwrap_err();
        assert!(e.contains("object 2: not a one-hot code over 0..6"), "{e}");
    }

    #[test]
    fn one_hot_sets_one_slot_per_field() {
        let t = two();
        let s = st(t, &[2, 1, 0, 3, 4, 5]);
        let mut out = vec![9.0; Encoding::OneHot.len(t)];
        assert_eq!(out.len(), 6 + 3 + 2 * 7 + 2 * 6);
        Encoding::OneHot.encode(t, &s, &mut out);
        let ones: Vec<usize> = (0..out.len()).filter(|&i| out[i] == 1.0).collect();
        // arm_pos 2 → 1; arm_state 1 → 6+1; object 1 carried → 9+0; object 2 at 3 → 16+3;
        // target 1 = 4 → 23+3; target 2 = 5 → 29+4.
        assert_eq!(ones, [1, 7, 9, 19, 26, 33]);
        assert_eq!(out.iter().filter(|&&x| x != 0.0).count(), 6);
        let mut raw = vec![0.0; 6];
        Encoding::Raw.encode(t, &s, &mut raw);
        assert_eq!(raw, [2.0, 1.0, 0.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn sorted_one_hot_lists_objects_by_target() {
        let t = two();
        // Object 1 carried with target 5, object 2 at 3 with target 4: sorted by target, slot 1
        // shows object 2 and slot 2 object 1, so the arm (holding object 1) holds slot 2.
        let s = st(t, &[2, 1, 0, 3, 5, 4]);
        let mut out = vec![9.0; Encoding::OneHotSorted.len(t)];
        Encoding::OneHotSorted.encode(t, &s, &mut out);
        let ones: Vec<usize> = (0..out.len()).filter(|&i| out[i] == 1.0).collect();
        // arm_pos 2 → 1; slot 2 held → 6+2; slot 1 at 3 → 9+3; slot 2 carried → 16+0;
        // slot 1's target 4 → 23+3; slot 2's target 5 → 29+4.
        assert_eq!(ones, [1, 8, 12, 16, 26, 33]);
        // The same state with the objects numbered the other way encodes the same, and it is
        // already in canonical order, so it is also its plain one-hot encoding.
        let swapped = st(t, &[2, 2, 3, 0, 4, 5]);
        let (mut a, mut b) = (vec![0.0; out.len()], vec![0.0; out.len()]);
        Encoding::OneHotSorted.encode(t, &swapped, &mut a);
        Encoding::OneHot.encode(t, &swapped, &mut b);
        assert_eq!((&a, &b), (&out, &out));
        assert_eq!("one-hot-sorted".parse(), Ok(Encoding::OneHotSorted));
        for name in Encoding::NAMES {
            assert_eq!(name.parse::<Encoding>().unwrap().name(), name);
        }
    }

    #[test]
    fn relational_adds_four_relations_per_object_in_sorted_order() {
        let t = two();
        // Arm at 3 holding nothing; object 1 at 3 with target 5 (occupied by object 2), object 2
        // at 5 with target 4. Sorted by target: slot 1 is object 2, slot 2 object 1.
        let s = st(t, &[3, 0, 3, 5, 5, 4]);
        let len = Encoding::Relational.len(t);
        assert_eq!(len, Encoding::OneHot.len(t) + 8);
        let mut out = vec![9.0; len];
        Encoding::Relational.encode(t, &s, &mut out);
        let mut sorted = vec![0.0; Encoding::OneHotSorted.len(t)];
        Encoding::OneHotSorted.encode(t, &s, &mut sorted);
        assert_eq!(&out[..sorted.len()], &sorted[..]);
        // Slot 1 (object 2: at 5, target 4, arm at 3): not on target, arm not at it, arm not
        // at its target, its target 4 free. Slot 2 (object 1: at 3, target 5): not on target,
        // the arm is at it, not at its target, its target holds object 2.
        assert_eq!(
            &out[sorted.len()..],
            &[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0]
        );
        assert_eq!("relational".parse(), Ok(Encoding::Relational));
    }

    #[test]
    fn render_shows_arm_objects_and_targets() {
        let t = two();
        let text = t.render(&st(t, &[2, 1, 0, 3, 2, 5]));
        let expected = "\
arm     .    [A1] .    .    .    .
objects .    .    o2   .    .    .
targets .    x1   .    .    x2   .
        L1   L2   L3   L4   L5   L6
Arm at Location 2 | Status: Carrying Object 1 | On target: 0/2
";
        assert_eq!(text, expected);
    }

    #[test]
    fn nth_valid_action_covers_exactly_the_valid_ones() {
        let t = two();
        let mut env = PickPlace::new(t, RewardKind::Shaped, Encoding::Raw);
        let mut rng = seed::episode(3);
        env.reset(Some(3));
        for _ in 0..2000 {
            let mut listed: Vec<usize> = (0..env.valid_action_count())
                .map(|k| env.nth_valid_action(k).number())
                .collect();
            listed.sort();
            assert_eq!(listed, t.valid_action_numbers(&env.state()));
            env.step(rng.random_range(0..t.num_actions()));
        }
    }

    fn task_strategy() -> impl Strategy<Value = Task> {
        (1usize..=4)
            .prop_flat_map(|n| (Just(n), n + 1..=n + 8))
            .prop_map(|(n, m)| Task::new(n, m).unwrap())
    }

    fn encode_relational(task: Task, s: &State) -> Vec<f32> {
        let mut out = vec![0.0; Encoding::Relational.len(task)];
        Encoding::Relational.encode(task, s, &mut out);
        out
    }

    proptest! {
        #[test]
        fn reset_constraints_hold_for_any_seed(task in task_strategy(), seed in any::<u64>()) {
            let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
            let s = env.reset(Some(seed));
            assert_reset_constraints(task, &s);
        }

        /// Zero noise is the lesson bit for bit: the same observations, rewards (as bits) and
        /// flags as `PickPlace::new`, from resets and from arbitrary states, and not one draw
        /// from the generator (the next start is the same too).
        #[test]
        fn zero_noise_steps_are_the_lessons_bit_for_bit(
            task in task_strategy(),
            seed in any::<u64>(),
            actions in proptest::collection::vec(0usize..1000, 1..100),
            sparse in any::<bool>(),
        ) {
            let kind = if sparse { RewardKind::Sparse } else { RewardKind::Shaped };
            let mut plain = PickPlace::new(task, kind, Encoding::OneHot);
            let mut zero =
                PickPlace::with_noise(task, kind, Encoding::OneHot, Noise::default()).unwrap();
            prop_assert!(plain.rng == zero.rng);
            prop_assert_eq!(plain.reset(Some(seed)), zero.reset(Some(seed)));
            let mut states = seed::episode(seed ^ 0x5eed);
            for (k, raw) in actions.into_iter().enumerate() {
                if k % 7 == 3 {
                    let s = crate::env::noise::tests::random_state(task, &mut states);
                    plain.set_state(s).unwrap();
                    zero.set_state(s).unwrap();
                }
                let a = raw % task.num_actions();
                let (x, y) = (plain.step(a), zero.step(a));
                prop_assert_eq!(x.state, y.state);
                prop_assert_eq!(x.reward.to_bits(), y.reward.to_bits());
                prop_assert_eq!((x.terminated, x.truncated), (y.terminated, y.truncated));
                prop_assert_eq!(zero.true_state(), y.state);
                prop_assert_eq!(zero.state(), y.state);
                prop_assert!(plain.rng == zero.rng, "the zero-noise step drew from the generator");
            }
            prop_assert_eq!(plain.reset(None), zero.reset(None));
        }

        /// Renumbering the objects never changes the sorted or the relational encoding; the plain one-hot
        /// encoding of the renumbering that sorts them by target is the same vector.
        #[test]
        fn sorted_one_hot_is_invariant_under_renumbering(
            task in task_strategy(),
            seed in any::<u64>(),
            shuffle in any::<u64>(),
        ) {
            let n = task.objects();
            let mut draws = seed::episode(seed);
            let mut s = crate::env::noise::tests::random_state(task, &mut draws);
            if draws.random_range(0..2) == 0 {
                // A hindsight relabel: the targets another state's positions, possibly
                // equal to these objects' own or 0 (a carried object's).
                let other = crate::env::noise::tests::random_state(task, &mut draws);
                s.target_pos = other.objects_pos;
            }
            let mut perm: Vec<usize> = (0..n).collect();
            let mut r = seed::episode(shuffle);
            for i in (1..n).rev() {
                perm.swap(i, r.random_range(0..=i));
            }
            let renumber = |perm: &[usize]| {
                let mut t = s;
                for (new, &old) in perm.iter().enumerate() {
                    t.objects_pos[new] = s.objects_pos[old];
                    t.target_pos[new] = s.target_pos[old];
                }
                if s.arm_state > 0 {
                    let held = perm.iter().position(|&o| o + 1 == s.arm_state as usize).unwrap();
                    t.arm_state = held as u8 + 1;
                }
                t
            };
            let len = Encoding::OneHotSorted.len(task);
            let encode = |e: Encoding, x: &State| {
                let mut out = vec![0.0; len];
                e.encode(task, x, &mut out);
                out
            };
            let sorted = encode(Encoding::OneHotSorted, &s);
            prop_assert_eq!(&encode(Encoding::OneHotSorted, &renumber(&perm)), &sorted);
            let relational = encode_relational(task, &s);
            prop_assert_eq!(&encode_relational(task, &renumber(&perm)), &relational);
            let mut by_target: Vec<usize> = (0..n).collect();
            by_target.sort_by_key(|&i| (s.target_pos[i], s.objects_pos[i]));
            prop_assert_eq!(&encode(Encoding::OneHot, &renumber(&by_target)), &sorted);
        }

        #[test]
        fn random_actions_keep_the_state_consistent(
            task in task_strategy(),
            seed in any::<u64>(),
            actions in proptest::collection::vec(0usize..1000, 1..200),
            sparse in any::<bool>(),
        ) {
            let kind = if sparse { RewardKind::Sparse } else { RewardKind::Shaped };
            let mut env = PickPlace::new(task, kind, Encoding::OneHot);
            let start = env.reset(Some(seed));
            let mut mask = vec![false; env.num_actions()];
            for raw in actions {
                let a = raw % env.num_actions();
                let before = env.state();
                env.valid_actions(&before, &mut mask);
                let step = env.step(a);
                let s = step.state;
                // Reachable states pass every check: one object per location, at most one
                // held, arm_state agrees with the carried object, arm in range.
                prop_assert_eq!(task.check_state(&s), Ok(()));
                prop_assert!((1..=task.locations() as u8).contains(&s.arm_pos));
                // Objects are conserved: carried ones plus placed ones make N, targets never move.
                let carried = s.objects_pos[..task.objects()].iter().filter(|&&p| p == 0).count();
                prop_assert!(carried <= 1);
                prop_assert_eq!(s.target_pos, start.target_pos);
                prop_assert_eq!(step.reward, kind.reward(&before, Action::from_index(a), &s));
                if !mask[a] {
                    prop_assert_eq!(s, before);
                }
                if step.terminated {
                    prop_assert_eq!(step.reward, 2.0);
                }
                prop_assert_eq!(step.terminated, is_done(&s));
                prop_assert!(!step.truncated);
            }
        }
    }
}
