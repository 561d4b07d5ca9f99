//! learner: the third stage of the flow (env → replay → learner → train/eval). The Q-network
//! and the DQN update; it sees observations and batches, never environments or files.

#[doc(hidden)]
pub mod bench;
pub mod dqn;
pub mod qnet;
