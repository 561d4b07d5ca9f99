//! monitor › board: what the page shows, shared between the training thread (which only pushes
//! records in, under a short lock, never waiting on the network) and the server thread (which
//! copies out what a client has not seen yet and serialises it after the lock is released).
//!
//! Every change gets the next number of one sequence; a client asks for everything after the
//! last number it saw (`/api/state?since=N`). Each run's curves are bounded: once a series holds
//! [`SERIES_CAP`] points it keeps every other one and from then on records every second push, so
//! a run of any length keeps its whole curve at a resolution that halves as it grows.

use serde::Serialize;

use crate::train::{EpisodeRecord, EvaluationRecord};

/// Most points one series keeps before it halves its resolution.
pub const SERIES_CAP: usize = 20_000;

/// A bounded series of records, each stamped with the sequence number of its push.
#[derive(Clone, Debug)]
pub(crate) struct Series<T> {
    items: Vec<(u64, T)>,
    /// Every `stride`-th push is kept (1, then 2, 4, ... as the cap is reached).
    stride: u64,
    pushed: u64,
    cap: usize,
}

impl<T: Clone> Series<T> {
    pub(crate) fn new(cap: usize) -> Self {
        Series {
            items: Vec::new(),
            stride: 1,
            pushed: 0,
            cap: cap.max(2),
        }
    }

    /// Adds `item`, pushed at sequence number `seq`; keeps it if it falls on the stride.
    pub(crate) fn push(&mut self, seq: u64, item: T) {
        let index = self.pushed;
        self.pushed += 1;
        if !index.is_multiple_of(self.stride) {
            return;
        }
        self.items.push((seq, item));
        if self.items.len() > self.cap {
            // Pushes 0, s, 2s, ... are held; keep 0, 2s, 4s, ...
            let mut k = 0;
            self.items.retain(|_| {
                k += 1;
                k % 2 == 1
            });
            self.stride *= 2;
        }
    }

    /// The kept items pushed after sequence number `since`.
    pub(crate) fn after(&self, since: u64) -> Vec<T> {
        let start = self.items.partition_point(|(seq, _)| *seq <= since);
        self.items[start..].iter().map(|(_, t)| t.clone()).collect()
    }
}

/// Optional reference lines: the optimum the curves can be read against.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Reference {
    /// Mean V*(s₀) (optimal discounted return, the critic's Q0 estimates it) over `starts`.
    pub v_star_mean: Option<f64>,
    /// Mean steps of a shortest plan over `starts` (the evaluator's mean steps at best).
    pub optimal_mean_steps: Option<f64>,
    /// Mean return of a best-return plan over `starts` (the evaluator's mean reward at best).
    pub optimal_mean_return: Option<f64>,
    /// What the means are taken over, e.g. "the evaluator's 10 starts".
    pub starts: String,
}

/// The lesson's figure of one greedy episode, step by step: 1-based state vectors, as the
/// lesson writes them, with the action (lesson number) and reward that led to each.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeFrames {
    /// Objects N.
    pub objects: usize,
    /// Locations M.
    pub locations: usize,
    /// The reset seed of the start.
    pub seed: u64,
    /// The training episode after which this agent was evaluated.
    pub after_episode: u64,
    /// `[arm_pos, arm_state, objects_pos.., target_pos..]`: the start, then one per step.
    pub states: Vec<Vec<i64>>,
    /// The lesson's action number of each step (1 pick, 2 place, k ≥ 3 move to k − 2).
    pub actions: Vec<usize>,
    /// The reward of each step.
    pub rewards: Vec<f64>,
    /// The episode reached the goal.
    pub success: bool,
}

/// Where a run stands.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "state", content = "reason")]
pub enum RunStatus {
    /// Training is going on.
    Running,
    /// The Stop button was pressed; the run is ending.
    Stopping,
    /// Training ended, for the reason given (a stop reason's kind: "max-episodes",
    /// "criterion", "interrupted", ... or a note such as "no summary.json").
    Finished(String),
}

/// The run's description, sent again whenever it changes.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct RunMeta {
    pub name: String,
    pub dir: Option<String>,
    pub status: RunStatus,
    pub config_toml: Option<String>,
    pub stop_rule: Option<String>,
    pub max_episodes: Option<u64>,
    pub reference: Option<Reference>,
    /// `summary.json`, once written (finished runs).
    pub summary: Option<serde_json::Value>,
}

#[derive(Clone, Debug)]
pub(crate) struct RunBoard {
    pub meta: RunMeta,
    pub meta_seq: u64,
    pub episodes: Series<EpisodeRecord>,
    pub evaluations: Series<EvaluationRecord>,
    pub latest_episode: Option<(u64, EpisodeRecord)>,
    pub latest_evaluation: Option<(u64, EvaluationRecord)>,
    pub frames: Option<(u64, EpisodeFrames)>,
}

/// What the server has met since it started: every client it accepted, and each one it dropped
/// or refused and why, so a page (or a test) can see an attack or a failing `accept`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ServerStats {
    /// Connections open now.
    pub open: usize,
    /// Connections accepted.
    pub accepted: u64,
    /// Requests answered (any status).
    pub answered: u64,
    /// Request heads refused: malformed (400), a request line too long (414), headers too long
    /// or too many (431).
    pub refused_heads: u64,
    /// Connections closed because their request head was not complete in time (idle or slow).
    pub head_timeouts: u64,
    /// Connections dropped because their client did not read the answer in time.
    pub write_timeouts: u64,
    /// Connections closed to make room for a new one (the cap was reached).
    pub evicted: u64,
    /// Failed `accept` calls (e.g. out of descriptors); each is retried, none ends the server.
    pub accept_errors: u64,
    /// The last failure of `accept` or of the event loop, as the system worded it.
    pub last_error: Option<String>,
}

/// Everything the page shows.
#[derive(Debug, Default)]
pub(crate) struct Board {
    /// The last sequence number handed out.
    pub seq: u64,
    pub runs: Vec<RunBoard>,
    /// The page's Stop button was pressed.
    pub stop_requested: bool,
    /// The sequence number the last state answer reached (lets the process wait briefly for
    /// an open page to see a run's end); 0 until a page has asked.
    pub last_served: u64,
    /// A line the page shows above the runs (e.g. that the page is kept open after training).
    pub notice: Option<String>,
    /// The server's counters.
    pub server: ServerStats,
}

/// What a state request answers: every change after `since`.
#[derive(Debug, Serialize)]
pub(crate) struct Snapshot {
    pub seq: u64,
    /// A live run can still be stopped from the page.
    pub can_stop: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub notice: Option<String>,
    pub server: ServerStats,
    pub runs: Vec<RunDelta>,
}

#[derive(Debug, Serialize)]
pub(crate) struct RunDelta {
    pub id: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub meta: Option<RunMeta>,
    pub episodes: Vec<EpisodeRecord>,
    pub evaluations: Vec<EvaluationRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latest_episode: Option<EpisodeRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latest_evaluation: Option<EvaluationRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<EpisodeFrames>,
}

impl Board {
    pub(crate) fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }

    /// Adds a run named `name`, running, and returns its index.
    pub(crate) fn add_run(&mut self, name: String, dir: Option<String>) -> usize {
        let seq = self.next_seq();
        self.runs.push(RunBoard {
            meta: RunMeta {
                name,
                dir,
                status: RunStatus::Running,
                config_toml: None,
                stop_rule: None,
                max_episodes: None,
                reference: None,
                summary: None,
            },
            meta_seq: seq,
            episodes: Series::new(SERIES_CAP),
            evaluations: Series::new(SERIES_CAP),
            latest_episode: None,
            latest_evaluation: None,
            frames: None,
        });
        self.runs.len() - 1
    }

    /// Changes run `id`'s description with `change`.
    pub(crate) fn update_meta(&mut self, id: usize, change: impl FnOnce(&mut RunMeta)) {
        let seq = self.next_seq();
        let run = &mut self.runs[id];
        change(&mut run.meta);
        run.meta_seq = seq;
    }

    pub(crate) fn push_episode(&mut self, id: usize, record: &EpisodeRecord) {
        let seq = self.next_seq();
        let run = &mut self.runs[id];
        run.episodes.push(seq, record.clone());
        run.latest_episode = Some((seq, record.clone()));
    }

    pub(crate) fn push_evaluation(
        &mut self,
        id: usize,
        record: &EvaluationRecord,
        frames: Option<EpisodeFrames>,
    ) {
        let seq = self.next_seq();
        let run = &mut self.runs[id];
        run.evaluations.push(seq, record.clone());
        run.latest_evaluation = Some((seq, record.clone()));
        if let Some(f) = frames {
            run.frames = Some((seq, f));
        }
    }

    /// Marks every running run as stopping and records the request.
    pub(crate) fn request_stop(&mut self) {
        self.stop_requested = true;
        for id in 0..self.runs.len() {
            if self.runs[id].meta.status == RunStatus::Running {
                self.update_meta(id, |m| m.status = RunStatus::Stopping);
            }
        }
    }

    /// Some run is still training.
    pub(crate) fn any_live(&self) -> bool {
        self.runs
            .iter()
            .any(|r| !matches!(r.meta.status, RunStatus::Finished(_)))
    }

    /// Everything after `since` (a `since` beyond the sequence, e.g. from an earlier server,
    /// is answered in full).
    pub(crate) fn snapshot(&mut self, since: u64) -> Snapshot {
        let since = if since > self.seq { 0 } else { since };
        self.last_served = self.seq;
        let fresh = |seq: u64| seq > since;
        Snapshot {
            seq: self.seq,
            can_stop: self.any_live() && !self.stop_requested,
            notice: self.notice.clone(),
            server: self.server.clone(),
            runs: self
                .runs
                .iter()
                .enumerate()
                .map(|(id, r)| RunDelta {
                    id,
                    meta: fresh(r.meta_seq).then(|| r.meta.clone()),
                    episodes: r.episodes.after(since),
                    evaluations: r.evaluations.after(since),
                    latest_episode: r
                        .latest_episode
                        .as_ref()
                        .filter(|(s, _)| fresh(*s))
                        .map(|(_, e)| e.clone()),
                    latest_evaluation: r
                        .latest_evaluation
                        .as_ref()
                        .filter(|(s, _)| fresh(*s))
                        .map(|(_, e)| e.clone()),
                    frames: r
                        .frames
                        .as_ref()
                        .filter(|(s, _)| fresh(*s))
                        .map(|(_, f)| f.clone()),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn episode(k: u64) -> EpisodeRecord {
        EpisodeRecord {
            episode: k,
            reward: -(k as f64),
            steps: 3,
            success: false,
            average_reward: 0.5,
            average_steps: 3.0,
            total_steps: 3 * k,
            q0: f32::NAN,
            epsilon: 0.9,
            mean_loss: 0.25,
            wall_seconds: 0.0,
        }
    }

    fn evaluation(k: u64) -> EvaluationRecord {
        EvaluationRecord {
            episode: k,
            total_steps: 3 * k,
            statistic: 1.0,
            mean_reward: 1.0,
            success_rate: 0.5,
            mean_steps: 4.0,
        }
    }

    proptest! {
        /// Whatever the number of pushes, a series stays within its cap, keeps its first push,
        /// and keeps pushes on one even grid (push k·stride for k = 0, 1, ...), so the curve
        /// is thinned uniformly.
        #[test]
        fn a_series_is_bounded_and_evenly_thinned(cap in 2usize..40, n in 0u64..2_000) {
            let mut s = Series::new(cap);
            for k in 0..n {
                s.push(k + 1, k);
            }
            let kept = s.after(0);
            prop_assert!(kept.len() <= cap);
            prop_assert_eq!(kept.len(), s.items.len());
            if n > 0 {
                prop_assert_eq!(kept[0], 0);
                let stride = s.stride;
                prop_assert!(kept.iter().enumerate().all(|(i, &k)| k == i as u64 * stride));
                // Thinned only as far as the cap requires: one more halving would not be needed.
                prop_assert!(n.div_ceil(stride) as usize <= cap);
                prop_assert!(stride == 1 || n.div_ceil(stride / 2) as usize > cap);
            }
        }
    }

    #[test]
    fn a_client_gets_each_change_once() {
        let mut b = Board::default();
        let id = b.add_run("r".into(), None);
        let first = b.snapshot(0);
        assert!(first.runs[0].meta.is_some());
        assert!(first.can_stop);
        b.push_episode(id, &episode(1));
        b.push_episode(id, &episode(2));
        let s = b.snapshot(first.seq);
        assert!(s.runs[0].meta.is_none(), "the description did not change");
        let got: Vec<u64> = s.runs[0].episodes.iter().map(|e| e.episode).collect();
        assert_eq!(got, [1, 2]);
        assert_eq!(s.runs[0].latest_episode.as_ref().unwrap().episode, 2);
        b.push_evaluation(id, &evaluation(2), None);
        let t = b.snapshot(s.seq);
        assert!(t.runs[0].episodes.is_empty() && t.runs[0].latest_episode.is_none());
        assert_eq!(t.runs[0].evaluations.len(), 1);
        assert!(t.runs[0].frames.is_none());
        // Nothing new: nothing sent.
        let u = b.snapshot(t.seq);
        assert!(u.runs[0].evaluations.is_empty() && u.runs[0].meta.is_none());
        // A `since` from the future (another server) gets everything.
        assert_eq!(b.snapshot(u.seq + 100).runs[0].episodes.len(), 2);
    }

    #[test]
    fn stop_marks_live_runs_and_is_offered_once() {
        let mut b = Board::default();
        let live = b.add_run("live".into(), None);
        let done = b.add_run("done".into(), None);
        b.update_meta(done, |m| {
            m.status = RunStatus::Finished("max-episodes".into())
        });
        b.request_stop();
        assert_eq!(b.runs[live].meta.status, RunStatus::Stopping);
        assert_eq!(
            b.runs[done].meta.status,
            RunStatus::Finished("max-episodes".into())
        );
        assert!(!b.snapshot(0).can_stop);
        b.update_meta(live, |m| {
            m.status = RunStatus::Finished("interrupted".into())
        });
        assert!(!b.any_live());
    }

    #[test]
    fn the_snapshot_serialises_nan_as_null() {
        // The page draws null as a gap; NaN is not JSON.
        let mut b = Board::default();
        let id = b.add_run("r".into(), None);
        b.push_episode(id, &episode(1));
        let json = serde_json::to_value(b.snapshot(0)).unwrap();
        assert_eq!(
            json["runs"][0]["episodes"][0]["q0"],
            serde_json::Value::Null
        );
        assert_eq!(json["runs"][0]["meta"]["status"]["state"], "running");
    }
}
