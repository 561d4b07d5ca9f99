//! Run folders of earlier builds (`tests/fixtures/runs/`, see its README) read with this one:
//! every one opens as a run of its format, its config, records, summary and agents load, and
//! the training state of this wave's start resumes. A later change of a format bumps its
//! version; these folders must keep loading, or be refused with a message naming the format.

mod common;

use std::fs;
use std::path::{Path, PathBuf};

use pickplace_rl::run::{Agent, AgentKind, RunFolder, RunState, STATE_FILE};
use pickplace_rl::session::{self, RunOptions};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/runs")
        .join(name)
}

/// A copy of a fixture folder in a scratch folder (fixtures are never written).
fn copy_of(name: &str, scratch: &Path) -> PathBuf {
    let to = scratch.join(name);
    let mut stack = vec![(fixture(name), to.clone())];
    while let Some((from, to)) = stack.pop() {
        fs::create_dir_all(&to).unwrap();
        for entry in fs::read_dir(&from).unwrap() {
            let entry = entry.unwrap();
            let target = to.join(entry.file_name());
            if entry.file_type().unwrap().is_dir() {
                stack.push((entry.path(), target));
            } else {
                fs::copy(entry.path(), target).unwrap();
            }
        }
    }
    to
}

/// Every fixture opens as a run of the format it was written in; its config, both CSVs, its
/// summary and both agents load, and the summary's figures are those of its records.
#[test]
fn every_vintage_opens_and_reads() {
    for (name, format, episodes, kind) in [
        ("format0-f9504c1-fast-1obj-5ep", 0, 5, AgentKind::Final),
        ("format1-94d868a-fast-1obj", 1, 50, AgentKind::Best),
        ("format1-94d868a-bit-flip", 1, 20, AgentKind::Final),
        (
            "format1-878142c-fixture-fast-1obj-12ep",
            1,
            12,
            AgentKind::Best,
        ),
    ] {
        let run = RunFolder::open(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(run.format(), format, "{name}");
        let config = run.config().unwrap();
        let rows = run.episodes(Some(&config)).unwrap();
        assert_eq!(rows.len() as u64, episodes, "{name}");
        run.evaluations(Some(&config)).unwrap();
        let summary = run.summary().unwrap().expect("a finished run");
        assert_eq!(
            (summary.episodes, summary.agent.kind),
            (episodes, kind),
            "{name}"
        );
        assert_eq!(
            summary.total_steps,
            rows.last().unwrap().total_steps,
            "{name}"
        );
        assert!(run.is_run_of(&config));
        for agent in ["agent", "agent-final"] {
            let a = Agent::load(&run.root().join(agent)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(a.config, config, "{name}/{agent}");
        }
        assert_eq!(run.has_state(), name.contains("878142c"), "{name}");
    }
}

/// The training state this wave's first build wrote is of state format 1, which stored the
/// replay memory's whole capacity; this build writes format 4 (its filled part, with
/// priorities) and refuses format 1 with a message naming both formats — the run's agents and records still load.
#[test]
fn a_training_state_of_format_1_is_refused_naming_its_format() {
    let scratch = common::scratch("fixtures", "state1");
    let root = copy_of("format1-878142c-fixture-fast-1obj-12ep", &scratch);
    let config = RunFolder::open(&root).unwrap().config().unwrap();
    let e = RunState::read(&root.join(STATE_FILE), &config)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("a training state of format 1; this build reads format 4"),
        "{e}"
    );
    let e = format!(
        "{:#}",
        session::Resume::open(&root, Some(15)).err().unwrap()
    );
    assert!(e.contains("format 1"), "{e}");
    Agent::load(&root).unwrap();
    fs::remove_dir_all(scratch).unwrap();
}

/// A state of this build's format resumes: a fresh 12-episode run of the fixture's config
/// trains on to 15, its first 12 rows kept.
#[test]
fn a_training_state_of_this_build_resumes() {
    let scratch = common::scratch("fixtures", "resume");
    let root = scratch.join("run");
    let config = RunFolder::open(&fixture("format1-878142c-fixture-fast-1obj-12ep"))
        .unwrap()
        .config()
        .unwrap();
    let options = RunOptions {
        holdout: 0,
        keep_state: true,
        ..RunOptions::new(&root)
    };
    session::run(&config, &options, &mut []).unwrap();
    let run = RunFolder::open(&root).unwrap();
    let before = run.episodes(Some(&config)).unwrap();
    let state = RunState::read(&root.join(STATE_FILE), &config).unwrap();
    assert_eq!(state.train.episodes, 12);
    let from = session::Resume::open(&root, Some(15)).unwrap();
    assert_eq!(from.done, 12);
    let report = session::resume(from, &options, &mut []).unwrap();
    assert_eq!(report.outcome.episodes, 15);
    let resumed = RunFolder::open(&root).unwrap();
    let after = resumed.episodes(Some(&resumed.config().unwrap())).unwrap();
    assert_eq!(after.len(), 15);
    for (a, b) in before.iter().zip(&after) {
        assert_eq!(
            (a.episode, a.reward, a.steps),
            (b.episode, b.reward, b.steps)
        );
    }
    fs::remove_dir_all(scratch).unwrap();
}

/// An older run (format 0, no `run.json`) is read but never cleared: a new run into it is
/// refused, naming it, and its files stay.
#[test]
fn an_older_run_is_never_cleared() {
    let scratch = common::scratch("fixtures", "format0");
    let root = copy_of("format0-f9504c1-fast-1obj-5ep", &scratch);
    let config = RunFolder::open(&root).unwrap().config().unwrap();
    let e = format!(
        "{:#}",
        session::run(&config, &RunOptions::new(&root), &mut [])
            .err()
            .unwrap()
    );
    assert!(
        e.contains("older build") && e.contains("never cleared"),
        "{e}"
    );
    assert!(root.join("episodes.csv").is_file() && root.join("agent").is_dir());
    fs::remove_dir_all(scratch).unwrap();
}
