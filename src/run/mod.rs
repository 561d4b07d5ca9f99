//! run: the files of a run, after train/eval and before the session — the one definition of
//! a run folder and its reading ([`RunFolder`], bounded, typed) and writing ([`RunDir`]),
//! `summary.json` ([`RunSummary`]), agent checkpoints ([`Agent`]: safetensors weights with
//! their metadata), the training state a run resumes from ([`RunState`]), the folder's lock
//! ([`RunLock`], released by the kernel when its holder ends) and the cleanup of what
//! interrupted writes leave. Every file is written atomically: a temporary file, then a rename,
//! so a crash never leaves a half-written file in place of the last good one.

mod agent;
mod atomic;
mod folder;
mod lock;
mod state;
mod summary;

pub use agent::{AGENT_FORMAT, Agent, AgentMeta, MAX_CHECKPOINT_BYTES};
pub use atomic::{write_atomic, write_atomic_with};
pub use folder::{
    FolderContents, MAX_RECORDS_BYTES, MAX_SMALL_FILE, PrepareError, RUN_FORMAT, RunDir, RunFolder,
    RunFolderError, RunFormat, clean_leftovers,
};
pub use lock::{LOCK_FILE, LockError, RunLock};
pub use state::{BestAgent, RunState, STATE_FILE, STATE_FORMAT, StateError, state_bound};
pub use summary::{AgentChoice, AgentKind, HoldoutOptimum, HoldoutSummary, RunSummary};

pub use crate::records::{EPISODES_HEADER, EVALUATIONS_HEADER};
