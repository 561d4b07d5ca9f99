//! learner: the third stage of the flow (env → replay → learner → train/eval). The Q-networks
//! (the MLP of `qnet`, the object-centric critic of `entity`) and the DQN update; it sees
//! observations and batches, never environments or files.

#[doc(hidden)]
pub mod bench;
pub mod critic;
pub mod dqn;
pub mod entity;
pub mod qnet;
