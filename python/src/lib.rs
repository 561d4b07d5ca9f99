//! python: the last stage of the flow (env → replay → learner → train/eval → optimum → run →
//! report → cli, python) — the PyO3 binding `pickplace_rl._pickplace` the Python package wraps:
//! one environment (plain or goal-conditioned), a batch of environments stepped in one call into
//! caller-owned numpy buffers with the GIL released, the batched pure reward hindsight
//! relabelling needs, the optimal planner, the trainer in-process (`training`) and trained
//! agents (`agent`).
//!
//! Every argument from Python is validated before the library sees it, so a bad value is a
//! `ValueError` naming it and never a panic. Actions are Gymnasium indices here (`index =
//! lesson action − 1`, as inside the crate); positions stay the lesson's (1-based, 0 = carried).

use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, ndarray};
use pyo3::exceptions::{PyOverflowError, PyRuntimeError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use pickplace_rl::env::noise::{self as noise_model, Noise};
use pickplace_rl::env::pick_place::{
    self, Action, MAX_LOCATIONS, MAX_OBJECTS, State, Task, goal_one_hot, transition,
};
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, TimeLimit};
use pickplace_rl::plan::{Objective, Planner};
use pickplace_rl::report::frame::render_frame;

mod agent;
mod convert;
mod evaluation;
mod training;

use convert::value_error;

/// The checked settings shared by every environment of this module.
#[derive(Clone, Copy, Debug)]
struct Spec {
    task: Task,
    reward: RewardKind,
    max_steps: u32,
    /// The float32 encoding of the observations, or `None` for the lesson's state vector.
    encoding: Option<Encoding>,
}

impl Spec {
    fn parse(
        objects: i64,
        locations: i64,
        reward: &str,
        max_steps: i64,
        observation: &str,
    ) -> PyResult<Spec> {
        let task = Task::from_i64(objects, locations).map_err(value_error)?;
        let reward = reward.parse::<RewardKind>().map_err(value_error)?;
        if !(1..=u32::MAX as i64).contains(&max_steps) {
            return Err(value_error(format!(
                "max_steps must be a positive integer (at most {}), got {max_steps}",
                u32::MAX
            )));
        }
        let encoding = observation_encoding(observation)?;
        Ok(Spec {
            task,
            reward,
            max_steps: max_steps as u32,
            encoding,
        })
    }

    /// Observations are float32 encodings (not int64 state vectors).
    fn one_hot(&self) -> bool {
        self.encoding.is_some()
    }

    fn env(&self) -> TimeLimit<PickPlace> {
        TimeLimit::new(
            PickPlace::new(self.task, self.reward, Encoding::Raw),
            self.max_steps,
        )
    }

    /// The environment under `noise` (the CLI's `--noise` syntax, checked against the task):
    /// [`Spec::env`] when it is zero, so that the noise-free world stays bit-identical.
    fn env_with(&self, noise: &str) -> PyResult<TimeLimit<PickPlace>> {
        let noise: Noise = noise.parse().map_err(value_error)?;
        if noise.is_zero() {
            return Ok(self.env());
        }
        let env = PickPlace::with_noise(self.task, self.reward, Encoding::Raw, noise)
            .map_err(value_error)?;
        Ok(TimeLimit::new(env, self.max_steps))
    }

    /// The lesson's vector `state` as a state of the task (checked), or `default`.
    fn state_or(&self, state: Option<Vec<i64>>, default: State) -> PyResult<State> {
        match state {
            Some(v) => self.task.state_from_slice(&v).map_err(value_error),
            None => Ok(default),
        }
    }

    fn obs_len(&self) -> usize {
        match self.encoding {
            Some(e) => e.len(self.task),
            None => self.task.state_len(),
        }
    }

    /// Checks a Gymnasium action index.
    fn action(&self, index: i64) -> Result<usize, String> {
        if (0..self.task.num_actions() as i64).contains(&index) {
            Ok(index as usize)
        } else {
            Err(self.action_error(&index.to_string()))
        }
    }

    fn action_error(&self, got: &str) -> String {
        format!(
            "action {got} is out of range: expected 0..={} (index a is the lesson's action \
             a + 1: 0 pick, 1 place, k >= 2 move to location k - 1)",
            self.task.num_actions() - 1
        )
    }
}

/// The lesson's state vector of `s` into `out` (length 2 + 2N).
fn write_state(task: Task, s: &State, out: &mut [i64]) {
    let n = task.objects();
    out[0] = s.arm_pos as i64;
    out[1] = s.arm_state as i64;
    for i in 0..n {
        out[2 + i] = s.objects_pos[i] as i64;
        out[2 + n + i] = s.target_pos[i] as i64;
    }
}

/// The valid-action mask of `s` (1 = the action changes the state) into `out` (length M + 2).
fn write_mask(s: &State, out: &mut [i8]) {
    for (i, m) in out.iter_mut().enumerate() {
        *m = pick_place::is_valid(s, Action::from_index(i)) as i8;
    }
}

/// The observation `observation` names: "state" (the lesson's state vector, int64) or one of
/// the library's float32 encodings (`Encoding::NAMES` but "raw", which "state" is).
fn observation_encoding(observation: &str) -> PyResult<Option<Encoding>> {
    match observation {
        "state" => Ok(None),
        "raw" => Err(value_error(
            "unknown observation \"raw\": the state vector is observation=\"state\"",
        )),
        name => name.parse::<Encoding>().map(Some).map_err(|_| {
            value_error(format!(
                "unknown observation {name:?}: expected one of {}",
                observation_names()
                    .iter()
                    .map(|n| format!("{n:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        }),
    }
}

/// The observations an environment takes: "state", then the library's float32 encodings.
#[pyfunction]
fn observation_names() -> Vec<&'static str> {
    std::iter::once("state")
        .chain(Encoding::NAMES.into_iter().filter(|&n| n != "raw"))
        .collect()
}

/// The length of an observation of (N, M): the state vector's 2 + 2N, or the encoding's.
#[pyfunction]
fn observation_len(objects: i64, locations: i64, observation: &str) -> PyResult<usize> {
    Ok(Spec::parse(objects, locations, "shaped", 1, observation)?.obs_len())
}

/// The lengths of the goal view's observation and of each goal: (2 + N, N) for "state",
/// the one-hot goal layout's for "one-hot" (`pick_place::goal_one_hot`).
#[pyfunction]
fn goal_lens(objects: i64, locations: i64, observation: &str) -> PyResult<(usize, usize)> {
    let spec = Spec::parse(objects, locations, "shaped", 1, observation)?;
    Ok(goal_layout(&spec))
}

fn goal_layout(spec: &Spec) -> (usize, usize) {
    let n = spec.task.objects();
    if spec.one_hot() {
        goal_one_hot::lens(spec.task)
    } else {
        (2 + n, n)
    }
}

/// The positions one-hot goals name (one row per goal; `pick_place::goal_one_hot::decode`):
/// an int64 array of shape (rows, N); a row whose codes are not one slot at 1 per object is a
/// `ValueError` naming `name`, the row and the object.
#[pyfunction]
fn decode_goals<'py>(
    py: Python<'py>,
    objects: i64,
    locations: i64,
    name: &str,
    codes: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, numpy::PyArray2<i64>>> {
    let task = Task::from_i64(objects, locations).map_err(value_error)?;
    let codes = codes.as_array();
    let n = task.objects();
    let mut out = ndarray::Array2::<i64>::zeros((codes.nrows(), n));
    for (r, row) in codes.rows().into_iter().enumerate() {
        let row: Vec<f64> = row.iter().copied().collect();
        let goal = goal_one_hot::decode(task, &row)
            .map_err(|e| value_error(format!("{name} row {r}, {e}")))?;
        for i in 0..n {
            out[(r, i)] = goal[i] as i64;
        }
    }
    Ok(numpy::PyArray2::from_owned_array(py, out))
}

/// `PickPlace` with its time limit, as one Gymnasium environment (the Python class
/// `PickPlaceEnv` or `PickPlaceGoalEnv` wraps it). `step` returns Gymnasium's 5-tuple.
#[pyclass(module = "pickplace_rl._pickplace", subclass)]
struct EnvCore {
    spec: Spec,
    env: TimeLimit<PickPlace>,
    goal: bool,
    started: bool,
    last_reward: Option<f64>,
    /// The constructor's arguments, for `__reduce__`.
    args: CoreArgs,
}

/// What an environment core was built from: the arguments a pickle calls its class with.
#[derive(Clone, Debug)]
struct CoreArgs {
    objects: i64,
    locations: i64,
    reward: String,
    max_steps: i64,
    observation: String,
    noise: String,
}

impl CoreArgs {
    fn new(
        objects: i64,
        locations: i64,
        reward: &str,
        max_steps: i64,
        observation: &str,
        noise: &str,
    ) -> CoreArgs {
        CoreArgs {
            objects,
            locations,
            reward: reward.to_string(),
            max_steps,
            observation: observation.to_string(),
            noise: noise.to_string(),
        }
    }
}

/// One sub-environment's episode in progress, as a pickle stores it: the observed and the true
/// state (the lesson's vectors), the generator with its position, and the step count.
#[derive(serde::Serialize, serde::Deserialize)]
struct EpisodeSnapshot {
    view: Vec<i64>,
    truth: Vec<i64>,
    rng: pickplace_rl::seed::Rng,
    elapsed: u32,
}

impl EpisodeSnapshot {
    fn of(task: Task, env: &TimeLimit<PickPlace>) -> EpisodeSnapshot {
        let (view, truth, rng) = env.env.snapshot();
        EpisodeSnapshot {
            view: task.state_vec(&view),
            truth: task.state_vec(&truth),
            rng,
            elapsed: env.elapsed(),
        }
    }

    fn restore(self, task: Task, env: &mut TimeLimit<PickPlace>) -> PyResult<()> {
        let view = task.state_from_slice(&self.view).map_err(value_error)?;
        let truth = task.state_from_slice(&self.truth).map_err(value_error)?;
        env.env
            .restore(view, truth, self.rng)
            .map_err(value_error)?;
        env.set_elapsed(self.elapsed);
        Ok(())
    }
}

/// The state a pickle of an `EnvCore` carries.
#[derive(serde::Serialize, serde::Deserialize)]
struct EnvCoreState {
    episode: EpisodeSnapshot,
    started: bool,
    last_reward: Option<f64>,
}

/// The state a pickle of a `VecCore` carries.
#[derive(serde::Serialize, serde::Deserialize)]
struct VecCoreState {
    episodes: Vec<EpisodeSnapshot>,
    needs_reset: Vec<bool>,
    started: bool,
}

fn pickled_state_error(e: impl std::fmt::Display) -> PyErr {
    value_error(format!(
        "not the state of a pickled pickplace_rl environment: {e}"
    ))
}

impl EnvCore {
    fn observation<'py>(&self, py: Python<'py>, s: &State) -> PyResult<Bound<'py, PyAny>> {
        let task = self.spec.task;
        if self.goal {
            let n = task.objects();
            let dict = PyDict::new(py);
            if self.spec.one_hot() {
                let (obs_len, goal_len) = goal_layout(&self.spec);
                let mut obs = vec![0.0f32; obs_len];
                let mut achieved = vec![0.0f32; goal_len];
                let mut desired = vec![0.0f32; goal_len];
                goal_one_hot::encode(task, s, &mut obs, &mut achieved, &mut desired);
                dict.set_item("observation", PyArray1::from_slice(py, &obs))?;
                dict.set_item("achieved_goal", PyArray1::from_slice(py, &achieved))?;
                dict.set_item("desired_goal", PyArray1::from_slice(py, &desired))?;
            } else {
                let mut v = vec![0i64; task.state_len()];
                write_state(task, s, &mut v);
                dict.set_item("observation", PyArray1::from_slice(py, &v[..2 + n]))?;
                dict.set_item("achieved_goal", PyArray1::from_slice(py, &v[2..2 + n]))?;
                dict.set_item("desired_goal", PyArray1::from_slice(py, &v[2 + n..]))?;
            }
            Ok(dict.into_any())
        } else if let Some(encoding) = self.spec.encoding {
            let mut out = vec![0.0f32; self.spec.obs_len()];
            encoding.encode(task, s, &mut out);
            Ok(PyArray1::from_slice(py, &out).into_any())
        } else {
            let mut out = [0i64; 2 + 2 * MAX_OBJECTS];
            write_state(task, s, &mut out);
            Ok(PyArray1::from_slice(py, &out[..task.state_len()]).into_any())
        }
    }

    fn info<'py>(
        &self,
        py: Python<'py>,
        s: &State,
        previous: Option<(&State, usize)>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let info = PyDict::new(py);
        info.set_item("is_success", pick_place::is_done(s))?;
        let mut mask = [0i8; MAX_LOCATIONS + 2];
        let mask = &mut mask[..self.spec.task.num_actions()];
        write_mask(s, mask);
        info.set_item("action_mask", PyArray1::from_slice(py, mask))?;
        if self.env.env.noise().has_sensor() {
            let truth = self.spec.task.state_vec(&self.env.true_state());
            info.set_item("true_state", PyArray1::from_vec(py, truth))?;
        }
        if self.goal {
            let mut v = vec![0i64; self.spec.task.state_len()];
            let action = match previous {
                Some((prev, action)) => {
                    write_state(self.spec.task, prev, &mut v);
                    action as i64
                }
                // A start has no previous state: the start itself, and no action (−1).
                None => {
                    write_state(self.spec.task, s, &mut v);
                    -1
                }
            };
            info.set_item("previous_state", PyArray1::from_slice(py, &v))?;
            info.set_item("action", action)?;
        }
        Ok(info)
    }
}

#[pymethods]
impl EnvCore {
    #[new]
    #[pyo3(signature = (objects, locations, reward, max_steps, observation, goal, noise=""))]
    fn new(
        objects: i64,
        locations: i64,
        reward: &str,
        max_steps: i64,
        observation: &str,
        goal: bool,
        noise: &str,
    ) -> PyResult<EnvCore> {
        let spec = Spec::parse(objects, locations, reward, max_steps, observation)?;
        if goal && !matches!(spec.encoding, None | Some(Encoding::OneHot)) {
            return Err(value_error(format!(
                "observation {observation:?} is not a goal view: the goal-conditioned \
                 environment takes \"state\" or \"one-hot\""
            )));
        }
        Ok(EnvCore {
            spec,
            env: spec.env_with(noise)?,
            goal,
            started: false,
            last_reward: None,
            args: CoreArgs::new(objects, locations, reward, max_steps, observation, noise),
        })
    }

    /// A pickle (and `copy.deepcopy`): the class, its arguments, and the episode in progress
    /// (states, step count, generator position), so the copy continues as the original would.
    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(
        Bound<'py, PyAny>,
        (i64, i64, String, i64, String, bool, String),
        String,
    )> {
        let me = slf.borrow();
        let a = me.args.clone();
        let state = EnvCoreState {
            episode: EpisodeSnapshot::of(me.spec.task, &me.env),
            started: me.started,
            last_reward: me.last_reward,
        };
        let text = serde_json::to_string(&state).map_err(pickled_state_error)?;
        Ok((
            slf.get_type().into_any(),
            (
                a.objects,
                a.locations,
                a.reward,
                a.max_steps,
                a.observation,
                me.goal,
                a.noise,
            ),
            text,
        ))
    }

    /// Restores what `__reduce__` stored.
    fn __setstate__(&mut self, state: &str) -> PyResult<()> {
        let state: EnvCoreState = serde_json::from_str(state).map_err(pickled_state_error)?;
        state.episode.restore(self.spec.task, &mut self.env)?;
        self.started = state.started;
        self.last_reward = state.last_reward;
        Ok(())
    }

    /// Starts an episode: `seed` reseeds the generator (same seed, same start as the Rust
    /// `PickPlace::reset(Some(seed))`), `None` draws the next start. Returns `(obs, info)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        let s = self.env.reset(seed);
        self.started = true;
        self.last_reward = None;
        Ok((self.observation(py, &s)?, self.info(py, &s, None)?))
    }

    /// Applies Gymnasium action `action` (0..M+1). Returns `(obs, reward, terminated,
    /// truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyAny>, f64, bool, bool, Bound<'py, PyDict>)> {
        let a = match action.extract::<i64>() {
            Ok(a) => self.spec.action(a).map_err(value_error)?,
            // An integer beyond i64 is out of range like any other.
            Err(e) if e.is_instance_of::<PyOverflowError>(py) => {
                return Err(value_error(self.spec.action_error(&action.to_string())));
            }
            Err(e) => return Err(e),
        };
        if !self.started {
            return Err(PyRuntimeError::new_err(
                "call reset() before step(): no episode has started",
            ));
        }
        let previous = self.env.state();
        let step = self.env.step(a);
        self.last_reward = Some(step.reward);
        Ok((
            self.observation(py, &step.state)?,
            step.reward,
            step.terminated,
            step.truncated,
            self.info(py, &step.state, Some((&previous, a)))?,
        ))
    }

    /// The lesson's state vector of the current state (the observation under sensor noise).
    fn state(&self) -> Vec<i64> {
        self.spec.task.state_vec(&self.env.state())
    }

    /// The lesson's state vector of the true state, which drives the dynamics.
    fn true_state(&self) -> Vec<i64> {
        self.spec.task.state_vec(&self.env.true_state())
    }

    /// The noise, in the CLI's syntax ("none" without).
    fn noise(&self) -> String {
        self.env.env.noise().to_string()
    }

    /// Every true next state of Gymnasium action `action` from the lesson's vector `state`
    /// (default: the current true state): `(state, probability, reward, terminated)` each,
    /// probabilities summing to 1, as the protocol's `outcomes` answers.
    #[pyo3(signature = (action, state=None))]
    #[allow(clippy::type_complexity)]
    fn outcomes(
        &self,
        action: i64,
        state: Option<Vec<i64>>,
    ) -> PyResult<Vec<(Vec<i64>, f64, f64, bool)>> {
        let a = self.spec.action(action).map_err(value_error)?;
        let s = self.spec.state_or(state, self.env.true_state())?;
        let (task, reward) = (self.spec.task, self.spec.reward);
        let action = Action::from_index(a);
        Ok(
            noise_model::outcomes(task, self.env.env.noise(), &s, action)
                .into_iter()
                .map(|o| {
                    (
                        task.state_vec(&o.state),
                        o.probability,
                        reward.reward(&s, action, &o.state),
                        pick_place::is_done(&o.state),
                    )
                })
                .collect(),
        )
    }

    /// The sensor model's readings of the lesson's vector `state` (default: the current true
    /// state): `(observed state, probability)` each, as the protocol's `observations` answers.
    #[pyo3(signature = (state=None))]
    fn observations(&self, state: Option<Vec<i64>>) -> PyResult<Vec<(Vec<i64>, f64)>> {
        let s = self.spec.state_or(state, self.env.true_state())?;
        let task = self.spec.task;
        Ok(noise_model::observations(task, self.env.env.noise(), &s)
            .into_iter()
            .map(|o| (task.state_vec(&o.state), o.probability))
            .collect())
    }

    /// Puts the environment in the state with the lesson's vector `state` (checked) and starts
    /// an episode there (the step count restarts).
    fn set_state<'py>(
        &mut self,
        py: Python<'py>,
        state: Vec<i64>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        let s = self
            .spec
            .task
            .state_from_slice(&state)
            .map_err(value_error)?;
        // A fresh time limit around the same environment: the generator is left as it was.
        let mut inner = self.env.env.clone();
        inner.set_state(s).map_err(value_error)?;
        self.env = TimeLimit::new(inner, self.spec.max_steps);
        self.started = true;
        self.last_reward = None;
        Ok((self.observation(py, &s)?, self.info(py, &s, None)?))
    }

    /// The valid-action mask of the current state as bools.
    fn action_mask<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        let s = self.env.state();
        let mask: Vec<bool> = (0..self.spec.task.num_actions())
            .map(|i| pick_place::is_valid(&s, Action::from_index(i)))
            .collect();
        PyArray1::from_vec(py, mask)
    }

    /// Steps taken since the last reset.
    fn elapsed(&self) -> u32 {
        self.env.elapsed()
    }

    /// The ASCII frame of the current state (`Task::render`).
    fn render_ansi(&self) -> String {
        self.spec.task.render(&self.env.state())
    }

    /// The lesson-style figure of the current state as an H×W×3 uint8 array, with the last
    /// step's reward ("Current Reward") unless the episode has just started.
    fn render_rgb<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let (task, state, reward) = (self.spec.task, self.env.state(), self.last_reward);
        let img = py
            .detach(|| render_frame(task, &state, reward))
            .map_err(value_error)?;
        let shape = (img.height as usize, img.width as usize, 3);
        let array = ndarray::Array3::from_shape_vec(shape, img.pixels)
            .map_err(|e| PyRuntimeError::new_err(format!("frame of the wrong size: {e}")))?;
        Ok(PyArray3::from_owned_array(py, array))
    }
}

/// Writable, C-contiguous views of the caller's numpy buffers for what a state shows (its
/// observation, success flag and action mask), checked against the batch.
struct Buffers<'a> {
    obs_i: Option<&'a mut [i64]>,
    obs_f: Option<&'a mut [f32]>,
    success: &'a mut [bool],
    mask: &'a mut [i8],
}

fn contiguous<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    array: &'a mut numpy::PyReadwriteArray<'_, T, D>,
    name: &str,
    len: usize,
) -> PyResult<&'a mut [T]> {
    let slice = array
        .as_slice_mut()
        .map_err(|_| value_error(format!("buffer {name} must be C-contiguous")))?;
    if slice.len() != len {
        return Err(value_error(format!(
            "buffer {name} has {} elements, expected {len}",
            slice.len()
        )));
    }
    Ok(slice)
}

/// A batch of `PickPlace` environments with time limits, stepped together in one call with
/// Gymnasium's next-step autoreset: a sub-environment whose episode ended on the previous step
/// is reset (from its own generator) instead of stepped, with reward 0 and both flags false.
#[pyclass(module = "pickplace_rl._pickplace", subclass)]
struct VecCore {
    spec: Spec,
    envs: Vec<TimeLimit<PickPlace>>,
    needs_reset: Vec<bool>,
    started: bool,
    /// The constructor's arguments, for `__reduce__`.
    args: CoreArgs,
}

impl VecCore {
    fn write(&self, i: usize, s: &State, b: &mut Buffers<'_>) {
        let task = self.spec.task;
        let len = self.spec.obs_len();
        if let Some(obs) = b.obs_i.as_deref_mut() {
            write_state(task, s, &mut obs[i * len..(i + 1) * len]);
        }
        if let (Some(obs), Some(encoding)) = (b.obs_f.as_deref_mut(), self.spec.encoding) {
            encoding.encode(task, s, &mut obs[i * len..(i + 1) * len]);
        }
        let k = task.num_actions();
        write_mask(s, &mut b.mask[i * k..(i + 1) * k]);
        b.success[i] = pick_place::is_done(s);
    }
}

#[pymethods]
impl VecCore {
    #[new]
    #[pyo3(signature = (num_envs, objects, locations, reward, max_steps, observation, noise=""))]
    fn new(
        num_envs: i64,
        objects: i64,
        locations: i64,
        reward: &str,
        max_steps: i64,
        observation: &str,
        noise: &str,
    ) -> PyResult<VecCore> {
        let spec = Spec::parse(objects, locations, reward, max_steps, observation)?;
        if !(1..=1 << 24).contains(&num_envs) {
            return Err(value_error(format!(
                "num_envs must be between 1 and {}, got {num_envs}",
                1 << 24
            )));
        }
        let env = spec.env_with(noise)?;
        Ok(VecCore {
            spec,
            envs: (0..num_envs).map(|_| env.clone()).collect(),
            needs_reset: vec![false; num_envs as usize],
            started: false,
            args: CoreArgs::new(objects, locations, reward, max_steps, observation, noise),
        })
    }

    /// A pickle (and `copy.deepcopy`): the class, its arguments, and every sub-environment's
    /// episode in progress.
    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(
        Bound<'py, PyAny>,
        (i64, i64, i64, String, i64, String, String),
        String,
    )> {
        let me = slf.borrow();
        let a = me.args.clone();
        let state = VecCoreState {
            episodes: me
                .envs
                .iter()
                .map(|e| EpisodeSnapshot::of(me.spec.task, e))
                .collect(),
            needs_reset: me.needs_reset.clone(),
            started: me.started,
        };
        let text = serde_json::to_string(&state).map_err(pickled_state_error)?;
        Ok((
            slf.get_type().into_any(),
            (
                me.envs.len() as i64,
                a.objects,
                a.locations,
                a.reward,
                a.max_steps,
                a.observation,
                a.noise,
            ),
            text,
        ))
    }

    /// Restores what `__reduce__` stored.
    fn __setstate__(&mut self, state: &str) -> PyResult<()> {
        let state: VecCoreState = serde_json::from_str(state).map_err(pickled_state_error)?;
        if state.episodes.len() != self.envs.len() || state.needs_reset.len() != self.envs.len() {
            return Err(pickled_state_error(format!(
                "{} episodes for {} sub-environments",
                state.episodes.len(),
                self.envs.len()
            )));
        }
        for (episode, env) in state.episodes.into_iter().zip(&mut self.envs) {
            episode.restore(self.spec.task, env)?;
        }
        self.needs_reset = state.needs_reset;
        self.started = state.started;
        Ok(())
    }

    /// Resets every sub-environment where `rows` (if given) is true: sub-environment i from
    /// `seeds[i]` (`None`: its generator's next start). Writes observations, success flags and
    /// action masks of the reset rows into the buffers.
    #[pyo3(signature = (seeds, obs, success, action_mask, rows=None))]
    fn reset(
        &mut self,
        py: Python<'_>,
        seeds: Vec<Option<u64>>,
        obs: &Bound<'_, PyAny>,
        success: &Bound<'_, PyArray1<bool>>,
        action_mask: &Bound<'_, numpy::PyArray2<i8>>,
        rows: Option<PyReadonlyArray1<'_, bool>>,
    ) -> PyResult<()> {
        let n = self.envs.len();
        if seeds.len() != n {
            return Err(value_error(format!(
                "got {} seeds, expected one per sub-environment ({n})",
                seeds.len()
            )));
        }
        let rows: Vec<bool> = match &rows {
            Some(r) => {
                let r = r.as_slice().map_err(value_error)?.to_vec();
                if r.len() != n {
                    return Err(value_error(format!(
                        "reset_mask has length {}, expected {n}",
                        r.len()
                    )));
                }
                if !self.started && r.iter().any(|&x| !x) {
                    return Err(value_error(
                        "the first reset must reset every sub-environment",
                    ));
                }
                r
            }
            None => vec![true; n],
        };
        let mut success = success.readwrite();
        let mut mask = action_mask.readwrite();
        let (mut oi, mut of) = obs_arrays(obs, self.spec.one_hot())?;
        let len = n * self.spec.obs_len();
        let mut b = Buffers {
            obs_i: match oi.as_mut() {
                Some(a) => Some(contiguous(a, "obs", len)?),
                None => None,
            },
            obs_f: match of.as_mut() {
                Some(a) => Some(contiguous(a, "obs", len)?),
                None => None,
            },
            success: contiguous(&mut success, "success", n)?,
            mask: contiguous(&mut mask, "action_mask", n * self.spec.task.num_actions())?,
        };
        py.detach(|| {
            for i in 0..n {
                if rows[i] {
                    let s = self.envs[i].reset(seeds[i]);
                    self.needs_reset[i] = false;
                    self.write(i, &s, &mut b);
                }
            }
        });
        self.started = true;
        Ok(())
    }

    /// Steps every sub-environment with its action (Gymnasium indices, checked first), or
    /// resets it if its episode ended on the previous step, writing all results into the
    /// buffers.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArray1<'_, i64>,
        obs: &Bound<'_, PyAny>,
        rewards: &Bound<'_, PyArray1<f64>>,
        terminated: &Bound<'_, PyArray1<bool>>,
        truncated: &Bound<'_, PyArray1<bool>>,
        success: &Bound<'_, PyArray1<bool>>,
        action_mask: &Bound<'_, numpy::PyArray2<i8>>,
    ) -> PyResult<()> {
        let n = self.envs.len();
        if !self.started {
            return Err(PyRuntimeError::new_err(
                "call reset() before step(): no episode has started",
            ));
        }
        let actions = actions.as_slice().map_err(value_error)?;
        if actions.len() != n {
            return Err(value_error(format!(
                "got {} actions, expected one per sub-environment ({n})",
                actions.len()
            )));
        }
        for (i, &a) in actions.iter().enumerate() {
            self.spec
                .action(a)
                .map_err(|e| value_error(format!("sub-environment {i}: {e}")))?;
        }
        let (mut rewards, mut terminated, mut truncated) = (
            rewards.readwrite(),
            terminated.readwrite(),
            truncated.readwrite(),
        );
        let (mut success, mut mask) = (success.readwrite(), action_mask.readwrite());
        let (mut oi, mut of) = obs_arrays(obs, self.spec.one_hot())?;
        let len = n * self.spec.obs_len();
        let mut b = Buffers {
            obs_i: match oi.as_mut() {
                Some(a) => Some(contiguous(a, "obs", len)?),
                None => None,
            },
            obs_f: match of.as_mut() {
                Some(a) => Some(contiguous(a, "obs", len)?),
                None => None,
            },
            success: contiguous(&mut success, "success", n)?,
            mask: contiguous(&mut mask, "action_mask", n * self.spec.task.num_actions())?,
        };
        let rewards = contiguous(&mut rewards, "rewards", n)?;
        let terminated = contiguous(&mut terminated, "terminated", n)?;
        let truncated = contiguous(&mut truncated, "truncated", n)?;
        py.detach(|| {
            for (i, &action) in actions.iter().enumerate() {
                let s = if self.needs_reset[i] {
                    self.needs_reset[i] = false;
                    rewards[i] = 0.0;
                    terminated[i] = false;
                    truncated[i] = false;
                    self.envs[i].reset(None)
                } else {
                    let step = self.envs[i].step(action as usize);
                    rewards[i] = step.reward;
                    terminated[i] = step.terminated;
                    truncated[i] = step.truncated;
                    self.needs_reset[i] = step.terminated || step.truncated;
                    step.state
                };
                self.write(i, &s, &mut b);
            }
        });
        Ok(())
    }

    /// The lesson's state vectors of every sub-environment, one row each.
    fn states(&self) -> Vec<Vec<i64>> {
        self.envs
            .iter()
            .map(|e| self.spec.task.state_vec(&e.state()))
            .collect()
    }

    /// The lesson's vectors of every sub-environment's true state (its observation differs
    /// under sensor noise).
    fn true_states(&self) -> Vec<Vec<i64>> {
        self.envs
            .iter()
            .map(|e| self.spec.task.state_vec(&e.true_state()))
            .collect()
    }

    /// The noise, in the CLI's syntax ("none" without).
    fn noise(&self) -> String {
        self.envs[0].env.noise().to_string()
    }

    /// Whether observations may differ from the true states (sensor noise).
    fn has_sensor(&self) -> bool {
        self.envs[0].env.noise().has_sensor()
    }

    /// The ASCII frame of sub-environment `i`.
    fn render_ansi(&self, i: usize) -> PyResult<String> {
        let env = self.envs.get(i).ok_or_else(|| {
            value_error(format!(
                "sub-environment {i} does not exist: expected 0..{}",
                self.envs.len()
            ))
        })?;
        Ok(self.spec.task.render(&env.state()))
    }
}

type ObsArrays<'py> = (
    Option<numpy::PyReadwriteArray2<'py, i64>>,
    Option<numpy::PyReadwriteArray2<'py, f32>>,
);

/// The observation buffer as int64 (state vectors) or float32 (one-hot).
fn obs_arrays<'py>(obs: &Bound<'py, PyAny>, one_hot: bool) -> PyResult<ObsArrays<'py>> {
    if one_hot {
        let a = obs
            .cast::<numpy::PyArray2<f32>>()
            .map_err(|_| value_error("buffer obs must be a 2-d float32 array (one-hot)"))?;
        Ok((None, Some(a.readwrite())))
    } else {
        let a = obs
            .cast::<numpy::PyArray2<i64>>()
            .map_err(|_| value_error("buffer obs must be a 2-d int64 array (state vectors)"))?;
        Ok((Some(a.readwrite()), None))
    }
}

/// The step reward of every row, recomputed by the environment's own pure reward function:
/// State is `previous_states[r]` with its targets replaced by `desired[r]`, NextState is
/// `transition(State, actions[r])` with its object positions replaced by `achieved[r]` (and the
/// same targets). Equal to the step reward bit for bit when the goals are the step's own.
#[pyfunction]
#[pyo3(signature = (objects, locations, reward, previous_states, actions, achieved, desired))]
#[allow(clippy::too_many_arguments)]
fn compute_rewards<'py>(
    py: Python<'py>,
    objects: i64,
    locations: i64,
    reward: &str,
    previous_states: PyReadonlyArray2<'py, i64>,
    actions: PyReadonlyArray1<'py, i64>,
    achieved: PyReadonlyArray2<'py, i64>,
    desired: PyReadonlyArray2<'py, i64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let spec = Spec::parse(objects, locations, reward, 1, "state")?;
    let (task, kind) = (spec.task, spec.reward);
    let (n, m) = (task.objects(), task.locations() as i64);
    let prev = previous_states.as_array();
    let (achieved, desired) = (achieved.as_array(), desired.as_array());
    let actions = actions.as_array();
    let rows = actions.len();
    for (name, shape, cols) in [
        ("previous_states", prev.shape(), task.state_len()),
        ("achieved_goal", achieved.shape(), n),
        ("desired_goal", desired.shape(), n),
    ] {
        if shape != [rows, cols] {
            return Err(value_error(format!(
                "{name} has shape {shape:?}, expected [{rows}, {cols}] (one row per action)"
            )));
        }
    }
    let mut pairs = Vec::with_capacity(rows);
    let mut row = vec![0i64; task.state_len()];
    for r in 0..rows {
        row.iter_mut().zip(prev.row(r)).for_each(|(d, &s)| *d = s);
        let mut state = task
            .state_from_slice(&row)
            .map_err(|e| value_error(format!("previous_state of row {r}: {e}")))?;
        let action = Action::from_index(
            spec.action(actions[r])
                .map_err(|e| value_error(format!("row {r}: {e}")))?,
        );
        let goal = |name: &str, values: ndarray::ArrayView1<'_, i64>| {
            let mut g = [0u8; MAX_OBJECTS];
            for (i, &p) in values.iter().enumerate() {
                if !(0..=m).contains(&p) {
                    return Err(value_error(format!(
                        "{name}[{r}][{i}] = {p} is out of range: expected 0..={m} (a location, \
                         or 0 for a carried object)"
                    )));
                }
                g[i] = p as u8;
            }
            Ok(g)
        };
        let achieved_goal = goal("achieved_goal", achieved.row(r))?;
        state.target_pos = goal("desired_goal", desired.row(r))?;
        let mut next = transition(&state, action);
        next.objects_pos = achieved_goal;
        pairs.push((state, action, next));
    }
    let rewards: Vec<f64> = py.detach(|| {
        pairs
            .iter()
            .map(|(s, a, next)| kind.reward(s, *a, next))
            .collect()
    });
    Ok(PyArray1::from_vec(py, rewards))
}

/// An optimal plan from the lesson's state vector `state`: `(actions, rewards, states)` with
/// the actions as the lesson numbers them (1-based) and the states visited (start first).
#[pyfunction]
#[pyo3(signature = (objects, locations, state, reward, objective))]
#[allow(clippy::type_complexity)]
fn plan(
    py: Python<'_>,
    objects: i64,
    locations: i64,
    state: Vec<i64>,
    reward: &str,
    objective: &str,
) -> PyResult<(Vec<usize>, Vec<f64>, Vec<Vec<i64>>)> {
    let spec = Spec::parse(objects, locations, reward, 1, "state")?;
    let objective = objective.parse::<Objective>().map_err(value_error)?;
    let start = spec.task.state_from_slice(&state).map_err(value_error)?;
    let planner = Planner::new(spec.task, spec.reward);
    let plan = py
        .detach(|| planner.plan(&start, objective))
        .map_err(value_error)?;
    Ok((
        plan.actions.iter().map(|a| a.number()).collect(),
        plan.rewards,
        plan.states.iter().map(|s| spec.task.state_vec(s)).collect(),
    ))
}

/// Panics with `message`: the test that every panic reaches Python as `RuntimeError` (through
/// `pickplace_rl._native`) calls it.
#[pyfunction]
fn _force_panic(message: &str) {
    panic!("{message}");
}

/// The native module of the `pickplace_rl` package.
#[pymodule]
fn _pickplace(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<EnvCore>()?;
    m.add_class::<VecCore>()?;
    m.add_function(wrap_pyfunction!(compute_rewards, m)?)?;
    m.add_function(wrap_pyfunction!(plan, m)?)?;
    m.add_class::<agent::AgentCore>()?;
    m.add_function(wrap_pyfunction!(training::train, m)?)?;
    m.add_function(wrap_pyfunction!(training::resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(training::config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(training::presets, m)?)?;
    m.add_function(wrap_pyfunction!(training::seed_table, m)?)?;
    m.add_function(wrap_pyfunction!(training::parse_seeds, m)?)?;
    m.add_function(wrap_pyfunction!(training::finished_run, m)?)?;
    m.add_function(wrap_pyfunction!(observation_names, m)?)?;
    m.add_function(wrap_pyfunction!(observation_len, m)?)?;
    m.add_function(wrap_pyfunction!(goal_lens, m)?)?;
    m.add_function(wrap_pyfunction!(decode_goals, m)?)?;
    m.add_function(wrap_pyfunction!(evaluation::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(_force_panic, m)?)?;
    m.add(
        "PanicException",
        m.py().get_type::<pyo3::panic::PanicException>(),
    )?;
    m.add("MAX_OBJECTS", MAX_OBJECTS)?;
    m.add("MAX_LOCATIONS", MAX_LOCATIONS)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
