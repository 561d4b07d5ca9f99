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
}
