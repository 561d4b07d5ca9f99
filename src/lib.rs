//! pickplace-rl: reinforcement-learning task planning for a pick-and-place arm, re-implementing
//! the MATLAB lesson "Reinforcement Learning for task planning" exactly. The flow runs one way:
//!
//! ```text
//! env ──► replay ──► learner ──► train / eval ──► optimum ──► run ──► session ──► report / monitor ──► cli
//!  └──► plan, stochastic (the exact optima) ──────────┘        └──► export (ONNX) ──────────────────────┘
//! ```
//!
//! The environment, driven as the lesson's `resetFuncSolution` / `stepFuncSolution` /
//! `RewardFunc` define it (positions and actions 1-based at the edges):
//!
//! ```
//! use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, Task};
//!
//! let task = Task::new(1, 3)?; // one object, three locations
//! let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
//! let start = env.reset(Some(101));
//! assert_eq!(start.arm_state, 0); // the arm starts empty
//!
//! // Lesson action 3 + k − 1 moves the arm to location k; moving where the arm already is
//! // costs 0 − 0.01, then −2 for the misplaced object.
//! let stay = task.action(2 + start.arm_pos as i64)?;
//! let step = env.step(stay.index());
//! assert_eq!(step.reward, -0.01 - 2.0);
//! assert!(!step.terminated && !step.truncated);
//! # Ok::<(), pickplace_rl::error::EnvError>(())
//! ```

#![deny(unsafe_code)]

pub mod aggregate;
pub mod config;
pub mod env;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod export;
pub mod kernels;
pub mod learner;
#[cfg(feature = "monitor")]
pub mod monitor;
pub mod optimum;
pub mod plan;
pub mod policy;
pub mod protocol;
pub mod records;
pub mod replay;
#[cfg(feature = "report")]
pub mod report;
pub mod run;
pub mod seed;
pub mod session;
pub mod stats;
pub mod stochastic;
pub mod train;
