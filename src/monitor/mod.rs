//! monitor: the report/monitor stage of the flow (env → replay → learner → train/eval →
//! optimum → run/session → report/monitor → cli) — MATLAB's Reinforcement Learning Training
//! Monitor as a local web page: live episode and average reward, Episode Q0 against V*, the
//! evaluator's statistic, success rate and mean steps, ε and loss; the run's config and stop
//! rule; the lesson's figure of the latest evaluation episode, step by step; and a Stop button.
//!
//! The server listens on 127.0.0.1 only. Its URL carries a random token that every API request
//! must present, and requests whose `Host` is not this address are refused (so a web page on
//! another origin, even through DNS rebinding, can neither read nor drive it). The training
//! thread only pushes records into a bounded, mutex-guarded [`board`]; the server thread copies
//! what a page has not seen out of it and does all network work, in one event loop over
//! non-blocking sockets whose every connection is bounded in size and time ([`Limits`]; the
//! design and its reasons are in the `http` module): no client, however slow, hostile or
//! numerous, can block the training thread, another client, or [`Monitor::close`]. The page (`page.html`,
//! `page.js`, the vendored uPlot chart library) is compiled into the binary: no network is
//! needed to view it.
//!
//! ```no_run
//! use pickplace_rl::monitor::{Monitor, MonitorOptions, RunStatus};
//!
//! let monitor = Monitor::start(MonitorOptions { port: 0, ..Default::default() })?;
//! println!("open {}", monitor.url());
//! let feed = monitor.add_run("my-run");
//! // feed.on_episode(&record); feed.on_evaluation(&record, frames); ...
//! if monitor.stop_requested() { /* the page's Stop button: end the run */ }
//! feed.finish(RunStatus::Finished("interrupted".into()));
//! monitor.close(std::time::Duration::from_secs(1));
//! # Ok::<(), pickplace_rl::monitor::MonitorError>(())
//! ```

pub mod board;
pub mod describe;
mod http;
mod live;
pub mod runs;
mod server;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::config::TrainConfig;
use crate::train::{EpisodeRecord, EvaluationRecord, StopFlag};

pub use board::{EpisodeFrames, Reference, RunStatus, ServerStats};
pub use describe::{greedy_frames, reference, stop_rule};
pub use http::Limits;
pub use live::LiveRun;
pub use runs::{FinishedRun, read_run, read_runs};

use board::Board;

/// How to start the server.
#[derive(Clone, Debug, Default)]
pub struct MonitorOptions {
    /// TCP port on 127.0.0.1; 0 picks a free one.
    pub port: u16,
    /// Raised by the page's Stop button: pass the run's own flag (`RunOptions::stop`) so the
    /// training loop ends at the next episode boundary, as an interrupt.
    pub stop: StopFlag,
    /// The server's bounds on connections, request heads and the time clients may take.
    pub limits: Limits,
}

/// Why the monitor could not start or a run could not be shown.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error(
        "port {port} on 127.0.0.1 is already in use: choose another with --port, or --port 0 \
         for a free one"
    )]
    PortInUse { port: u16 },
    #[error("cannot listen on 127.0.0.1:{port}")]
    Bind {
        port: u16,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read random bytes for the monitor's token: {0}")]
    Random(String),
    #[error("cannot start the monitor's server: {0}")]
    Server(String),
    #[error("{path}: {detail}")]
    Run { path: String, detail: String },
    #[error("no run folders given: expected at least one")]
    NoRuns,
}

pub(crate) type SharedBoard = Arc<Mutex<Board>>;

fn lock(board: &SharedBoard) -> MutexGuard<'_, Board> {
    // A panic elsewhere while holding the lock leaves the board usable: it is plain data.
    board.lock().unwrap_or_else(|e| e.into_inner())
}

/// A running monitor: the server thread, the board it serves, and the stop flag its page sets.
pub struct Monitor {
    board: SharedBoard,
    stop: StopFlag,
    addr: SocketAddr,
    token: String,
    /// Raised to end the server's loop, which [`Monitor::waker`] wakes to see it.
    quit: Arc<AtomicBool>,
    waker: Arc<mio::Waker>,
    thread: Option<JoinHandle<()>>,
}

/// 16 random bytes from the operating system, as 32 hex digits.
fn new_token() -> Result<String, MonitorError> {
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes).map_err(|e| MonitorError::Random(e.to_string()))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

impl Monitor {
    /// Listens on 127.0.0.1:`port` (0: a free port) and serves the page from a thread of its
    /// own. A busy port is [`MonitorError::PortInUse`], naming it.
    pub fn start(options: MonitorOptions) -> Result<Monitor, MonitorError> {
        let port = options.port;
        let listener =
            http::listen(SocketAddr::from(([127, 0, 0, 1], port))).map_err(|source| {
                if source.kind() == std::io::ErrorKind::AddrInUse {
                    MonitorError::PortInUse { port }
                } else {
                    MonitorError::Bind { port, source }
                }
            })?;
        let addr = listener
            .local_addr()
            .map_err(|source| MonitorError::Bind { port, source })?;
        let token = new_token()?;
        let server_error = |e: std::io::Error| MonitorError::Server(e.to_string());
        let poll = mio::Poll::new().map_err(server_error)?;
        let waker = Arc::new(mio::Waker::new(poll.registry(), http::WAKER).map_err(server_error)?);
        let board: SharedBoard = Arc::default();
        let stop = options.stop;
        let quit = Arc::new(AtomicBool::new(false));
        let thread = {
            let ctx = server::Context {
                board: board.clone(),
                stop: stop.clone(),
                port: addr.port(),
                token: token.clone(),
            };
            let (limits, quit) = (options.limits, quit.clone());
            std::thread::Builder::new()
                .name("pickplace-monitor".into())
                .spawn(move || http::serve(poll, listener, &ctx, &limits, &quit))
                .map_err(server_error)?
        };
        Ok(Monitor {
            board,
            stop,
            addr,
            token,
            quit,
            waker,
            thread: Some(thread),
        })
    }

    /// The page's address, token included: `http://127.0.0.1:PORT/?token=...`.
    pub fn url(&self) -> String {
        format!("http://{}/?token={}", self.addr, self.token)
    }

    /// The address the server listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Raised when the page's Stop button is pressed (the flag of [`MonitorOptions::stop`]).
    pub fn stop_flag(&self) -> StopFlag {
        self.stop.clone()
    }

    /// Adds a run to the page (shown side by side with the others), running until
    /// [`RunFeed::finish`].
    pub fn add_run(&self, name: &str) -> RunFeed {
        let id = lock(&self.board).add_run(name.to_string(), None);
        RunFeed {
            board: self.board.clone(),
            id,
        }
    }

    /// Stops the server after waiting up to `linger` for an open page to fetch the final state
    /// (at once when no page has ever connected, or nothing is left to fetch).
    pub fn close(mut self, linger: Duration) {
        let deadline = Instant::now() + linger;
        loop {
            let (seq, seen) = {
                let b = lock(&self.board);
                (b.seq, b.last_served)
            };
            if seen == 0 || seen >= seq || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.shutdown();
    }

    /// Ends the server's loop and waits for its thread: at once, whatever the clients do (no
    /// socket operation of the loop ever waits on a client).
    fn shutdown(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        // A failed wake leaves the loop to see the flag at its next deadline or event.
        let _ = self.waker.wake();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    /// Shows `notice` above the runs (`None`: nothing), e.g. that the page is kept open.
    pub fn set_notice(&self, notice: Option<String>) {
        let mut b = lock(&self.board);
        b.notice = notice;
        b.next_seq();
    }

    /// The server's counters: connections accepted, dropped and refused, and why.
    pub fn server_stats(&self) -> ServerStats {
        lock(&self.board).server.clone()
    }

    /// A stop was requested (from the page, or by whoever else holds the flag).
    pub fn stop_requested(&self) -> bool {
        self.stop.is_requested()
    }
}

impl Drop for Monitor {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The handle a run feeds its records through. Each call takes the board's lock for a copy of
/// one record: the caller never waits on the network.
#[derive(Clone)]
pub struct RunFeed {
    board: SharedBoard,
    id: usize,
}

impl RunFeed {
    /// The run's config: its TOML, the stop rule in words, and the episode limit.
    pub fn set_config(&self, config: &TrainConfig) {
        self.set_config_text(
            &config.to_toml(),
            &stop_rule(config),
            Some(config.training.max_episodes),
        );
    }

    /// The run's config as text, with its stop rule and episode limit.
    pub fn set_config_text(&self, toml: &str, stop_rule: &str, max_episodes: Option<u64>) {
        lock(&self.board).update_meta(self.id, |m| {
            m.config_toml = Some(toml.to_string());
            m.stop_rule = Some(stop_rule.to_string());
            m.max_episodes = max_episodes;
        });
    }

    /// The run folder, shown under the run's name.
    pub fn set_dir(&self, dir: &str) {
        lock(&self.board).update_meta(self.id, |m| m.dir = Some(dir.to_string()));
    }

    /// The reference lines (V*, optimal steps and return), when known.
    pub fn set_reference(&self, reference: Option<Reference>) {
        lock(&self.board).update_meta(self.id, |m| m.reference = reference);
    }

    /// `summary.json`'s content, shown once the run has ended.
    pub fn set_summary(&self, summary: Option<serde_json::Value>) {
        lock(&self.board).update_meta(self.id, |m| m.summary = summary);
    }

    /// An episode ended.
    pub fn on_episode(&self, record: &EpisodeRecord) {
        lock(&self.board).push_episode(self.id, record);
    }

    /// An evaluation ended; `frames`, when given, is the greedy episode to draw.
    pub fn on_evaluation(&self, record: &EvaluationRecord, frames: Option<EpisodeFrames>) {
        lock(&self.board).push_evaluation(self.id, record, frames);
    }

    /// Replaces the drawn episode without an evaluation record.
    pub fn set_frames(&self, frames: Option<EpisodeFrames>) {
        let mut b = lock(&self.board);
        let seq = b.next_seq();
        b.runs[self.id].frames = frames.map(|f| (seq, f));
    }

    /// Shows the run as stopping (a stop was requested other than from the page, e.g. by
    /// Ctrl-C), unless it has already ended.
    pub fn mark_stopping(&self) {
        let mut b = lock(&self.board);
        if b.runs[self.id].meta.status == RunStatus::Running {
            b.update_meta(self.id, |m| m.status = RunStatus::Stopping);
        }
    }

    /// The run ended (or is ending), as `status` says.
    pub fn finish(&self, status: RunStatus) {
        lock(&self.board).update_meta(self.id, |m| m.status = status);
    }
}

#[cfg(test)]
mod tests;
