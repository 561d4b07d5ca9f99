//! run › state: `training-state.bin`, everything a run carries from one episode to the next
//! (the training loop's state, the best agent so far, the config it belongs to), from which
//! `pickplace train --resume` continues to the results of a run never stopped. Postcard-encoded
//! with a SHA-256 over the whole file, verified before anything is decoded.

use std::borrow::Cow;
use std::fs;
use std::io::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::atomic::write_atomic_with;
use crate::config::TrainConfig;
use crate::error::WriteError;
use crate::train::TrainSnapshot;

/// The training-state checkpoint of a run folder, from which `pickplace train --resume`
/// continues.
pub const STATE_FILE: &str = "training-state.bin";
/// The training-state format this build writes and reads: 4, whose replay memory is its filled
/// part as byte strings with the priorities of a prioritized memory
/// ([`crate::replay::StoredReplay`]) and which ends with the curriculum's stage (format 3 had
/// no stage, format 2 no priorities, format 1 stored the whole capacity).
pub const STATE_FORMAT: u32 = 4;
/// The first bytes of a training-state file.
const STATE_MAGIC: &[u8; 16] = b"pickplace-state\n";
/// Magic, format, then the payload, then the SHA-256 of everything before it.
const STATE_OVERHEAD: usize = STATE_MAGIC.len() + 4 + 32;

/// Why a training state could not be read.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("cannot read the training state {path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path} is not a valid training state ({detail}): the run cannot resume from it; \
         train anew (--force clears the folder)"
    )]
    Corrupt { path: String, detail: String },
    #[error(
        "{path} is a training state of format {found}; this build reads format {STATE_FORMAT} \
         (format 1, pickplace-rl 0.1, stored the replay memory's whole capacity): resume with \
         the build that wrote it, or train anew — the run's agents and records stay usable"
    )]
    Version { path: String, found: u32 },
}

/// The agent with the best evaluation so far, as the training state keeps it (the run folder's
/// `agent/` is rewritten from it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestAgent<'a> {
    /// Its success rate on the evaluator's starts.
    pub success_rate: f64,
    /// Its evaluator statistic.
    pub statistic: f64,
    /// The training episode after which it was evaluated.
    pub episode: u64,
    /// Its critic's parameters.
    pub params: Cow<'a, [f32]>,
}

/// What `training-state.bin` holds: the training loop's state at an episode boundary, the run
/// session's (the best agent) and the config it belongs to. Written as magic, format, the
/// postcard encoding of this struct and a SHA-256 over all of it, verified on load.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState<'a> {
    /// The run's resolved config (TOML) when it was written.
    pub config: Cow<'a, str>,
    /// The training loop's state.
    pub train: TrainSnapshot<'a>,
    /// The best agent so far (runs with an evaluator).
    pub best: Option<BestAgent<'a>>,
    /// Why the run ended, as `summary.json` writes it (JSON), when this is its last state;
    /// `None` for a state written along the way.
    pub finished: Option<String>,
}

/// An upper bound on the size of a training state of `config` (a larger file is refused before
/// it is read): its replay buffer, five copies of the critic's parameters (online, target, two
/// Adam moments, the best agent) and the rest, with a margin.
pub fn state_bound(config: &TrainConfig) -> u64 {
    let sizes: Vec<u64> = config
        .critic_sizes()
        .unwrap_or_default()
        .into_iter()
        .map(|s| s as u64)
        .collect();
    let (obs, actions) = (
        sizes.first().copied().unwrap_or(0),
        sizes.last().copied().unwrap_or(0),
    );
    let params: u64 = sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
    let capacity = config.agent.experience_buffer_length as u64;
    // Observations, action, reward, flag, mask, discount, priority.
    let row = 2 * obs * 4 + 5 + 4 + 1 + actions + 8;
    let window = config.training.score_averaging_window_length as u64 * 16;
    (1 << 20) + 2 * config.to_toml().len() as u64 + capacity * row + 5 * params * 4 + window
}

impl RunState<'_> {
    /// Writes the state to `path` atomically (streamed, through a temporary file and a rename).
    pub fn write(&self, path: &Path) -> Result<(), WriteError> {
        write_atomic_with(path, |out| self.write_to(out))
    }

    /// The file's bytes into `out`: magic, format, the postcard encoding, the SHA-256 of
    /// everything before it. A failed write is the system's error (a full disk: "No space left
    /// on device"), not postcard's.
    fn write_to(&self, out: &mut dyn std::io::Write) -> std::io::Result<()> {
        use sha2::{Digest, Sha256};
        struct Hashing<'w> {
            out: &'w mut dyn std::io::Write,
            hash: Sha256,
            /// The first write error, kept for the message (postcard replaces it by its own).
            failed: Option<(std::io::ErrorKind, String)>,
        }
        impl std::io::Write for Hashing<'_> {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                let n = self.out.write(buf).inspect_err(|e| {
                    self.failed.get_or_insert((e.kind(), e.to_string()));
                })?;
                self.hash.update(&buf[..n]);
                Ok(n)
            }
            fn flush(&mut self) -> std::io::Result<()> {
                self.out.flush()
            }
        }
        {
            let mut w = Hashing {
                out,
                hash: Sha256::new(),
                failed: None,
            };
            w.write_all(STATE_MAGIC)?;
            w.write_all(&STATE_FORMAT.to_le_bytes())?;
            if let Err(e) = postcard::to_io(self, &mut w) {
                // postcard reports a failed write as its own "buffer full"; say what the
                // system said (a full disk: "No space left on device").
                return Err(match w.failed.take() {
                    Some((kind, message)) => std::io::Error::new(kind, message),
                    None => std::io::Error::other(e),
                });
            }
            let digest = w.hash.finalize();
            w.out.write_all(&digest)
        }
    }

    /// Reads and verifies the training state at `path`, written for a run of `config` (which
    /// bounds its size). Anything wrong — not a regular file, larger than such a state can be,
    /// truncated, another format, a checksum that does not match, bytes that do not decode — is
    /// an error naming it.
    pub fn read(path: &Path, config: &TrainConfig) -> Result<RunState<'static>, StateError> {
        use sha2::{Digest, Sha256};
        let shown = path.display().to_string();
        let corrupt = |detail: String| StateError::Corrupt {
            path: shown.clone(),
            detail,
        };
        let io = |source| StateError::Io {
            path: shown.clone(),
            source,
        };
        let stat = fs::metadata(path).map_err(io)?;
        if !stat.is_file() {
            return Err(corrupt("not a regular file".into()));
        }
        let bound = state_bound(config);
        if stat.len() > bound {
            return Err(corrupt(format!(
                "{} bytes, more than a training state of this run's config can be ({bound} at \
                 most)",
                stat.len()
            )));
        }
        let bytes = fs::read(path).map_err(io)?;
        if bytes.len() < STATE_OVERHEAD {
            return Err(corrupt(format!(
                "{} bytes, shorter than any training state ({STATE_OVERHEAD} at least)",
                bytes.len()
            )));
        }
        if &bytes[..STATE_MAGIC.len()] != STATE_MAGIC {
            return Err(corrupt("it does not start as a training state does".into()));
        }
        let at = STATE_MAGIC.len();
        let format = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
        let (body, digest) = bytes.split_at(bytes.len() - 32);
        let expected = Sha256::digest(body);
        if digest != expected.as_slice() {
            return Err(corrupt(
                "its checksum does not match its contents: the file was changed or cut after it \
                 was written"
                    .into(),
            ));
        }
        if format != STATE_FORMAT {
            return Err(StateError::Version {
                path: shown,
                found: format,
            });
        }
        let (state, rest) = postcard::take_from_bytes::<RunState<'static>>(&body[at + 4..])
            .map_err(|e| corrupt(format!("its contents do not decode: {e}")))?;
        if !rest.is_empty() {
            return Err(corrupt(format!("{} bytes after its contents", rest.len())));
        }
        Ok(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer that takes `room` bytes, then fails as a full disk does.
    struct Full {
        room: usize,
    }

    impl std::io::Write for Full {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.room == 0 {
                return Err(std::io::Error::from_raw_os_error(28)); // ENOSPC
            }
            let n = buf.len().min(self.room);
            self.room -= n;
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// A disk that fills up in the middle of the state says so, whatever postcard makes of it.
    #[test]
    fn a_full_disk_is_named_as_such() {
        let config = TrainConfig::preset("fast-1obj").unwrap();
        let mut env = config.env.pick_place().unwrap();
        let mut state = crate::train::TrainState::new(&config, {
            use crate::env::Env as _;
            env.reset(Some(1));
            env
        });
        let snapshot = state.snapshot(std::time::Duration::ZERO);
        let run_state = RunState {
            config: config.to_toml().into(),
            train: snapshot,
            best: None,
            finished: None,
        };
        for room in [0, 100, 5_000] {
            let e = run_state.write_to(&mut Full { room }).unwrap_err();
            assert_eq!(e.kind(), std::io::ErrorKind::StorageFull, "{room}: {e}");
            assert!(
                e.to_string().contains("No space left on device")
                    && !e.to_string().contains("buffer"),
                "{room}: {e}"
            );
        }
    }
}
