//! error: the typed errors every layer of the flow (env → replay → learner → train/eval → report → cli)
//! returns for bad input. Each message names the bad value and what was expected.

/// Why a task size, a state vector or an action was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvError {
    #[error("number of objects must be between 1 and {max}, got {got}")]
    Objects { got: i64, max: usize },

    #[error(
        "number of locations must be between {min} (objects + 1: not enough valid positions for \
         objects otherwise) and {max}, got {got}"
    )]
    Locations { got: i64, min: usize, max: usize },

    #[error(
        "action {got} is out of range: expected 1..={max} (1 pick, 2 place, k >= 3 move to \
         location k-2)"
    )]
    Action { got: i64, max: usize },

    #[error(
        "state has length {got}, expected {expected} = 2 + 2*objects \
         ([arm_pos, arm_state, objects_pos(1..N), target_pos(1..N)])"
    )]
    StateLength { got: usize, expected: usize },

    #[error("state field {field} = {got} is out of range: expected {expected}")]
    OutOfRange {
        field: String,
        got: i64,
        expected: String,
    },

    #[error("objects {first} and {second} both lie at location {location}")]
    SharedLocation {
        first: usize,
        second: usize,
        location: u8,
    },

    #[error("arm_state = {arm_state} disagrees with objects_pos: {detail}")]
    CarryMismatch { arm_state: u8, detail: String },

    #[error(
        "unreachable goal: objects {first} and {second} both have target {location}, and two \
         objects never lie on one location (a state the environment steps, but no plan solves)"
    )]
    UnreachableGoal {
        first: usize,
        second: usize,
        location: u8,
    },
}

/// Why a training configuration was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("config field {field} = {value} is invalid: expected {expected}")]
    Invalid {
        field: &'static str,
        value: String,
        expected: String,
    },
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Noise(#[from] crate::env::noise::NoiseError),
    #[error("cannot parse the config: {0}")]
    Parse(String),
    #[error("unknown preset {name:?}: expected one of {known}")]
    UnknownPreset { name: String, known: String },
}

/// Why an agent checkpoint could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot read {path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path} is not a valid agent checkpoint (truncated or not a safetensors file): {detail}"
    )]
    Corrupt { path: String, detail: String },
    #[error(
        "{path} was written by pickplace-rl {found}, this is {expected}: retrain or use that version"
    )]
    Version {
        path: String,
        found: String,
        expected: String,
    },
    #[error("{path}: {detail}")]
    Mismatch { path: String, detail: String },
}

/// A file of a run that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {path}")]
pub struct WriteError {
    pub path: String,
    #[source]
    pub source: std::io::Error,
}
