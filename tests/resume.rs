//! Resume after a crash, through the built binary: a run killed with SIGKILL at random moments
//! and resumed with `pickplace train --resume` each time ends with the same `episodes.csv`,
//! `evaluations.csv` (wall times aside) and agents as the same run never interrupted.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use pickplace_rl::config::TrainConfig;

fn tmp(name: &str) -> PathBuf {
    let dir = common::scratch("resume", name);
    let _ = fs::remove_dir_all(&dir);
    dir
}

/// fast-2obj capped to 240 episodes, with a smaller memory and evaluator so that the whole
/// run takes well under a second, and the save criterion on, so that `saved/` is written too.
fn config_file(dir: &Path) -> PathBuf {
    let mut c = TrainConfig::preset("fast-2obj").unwrap();
    c.name = "killed".into();
    c.training.max_episodes = 240;
    c.agent.experience_buffer_length = 5_000;
    c.agent.hidden = vec![64, 64];
    let ev = c.evaluator.as_mut().unwrap();
    ev.evaluation_frequency = 20;
    ev.num_episodes = 50;
    c.training.save_agent_criteria = pickplace_rl::config::Criterion::EpisodeCount;
    c.training.save_agent_value = 230.0;
    fs::create_dir_all(dir).unwrap();
    let path = dir.join("killed.toml");
    fs::write(&path, c.to_toml()).unwrap();
    path
}

fn command(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pickplace"));
    cmd.args(args)
        .arg("--quiet")
        .args(["--holdout", "0", "--state-every", "0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    cmd
}

/// What must be identical: the CSVs without the wall-time column, and the agents' files.
fn results(root: &Path) -> Vec<(String, Vec<u8>)> {
    let episodes = fs::read_to_string(root.join("episodes.csv")).unwrap();
    let timeless: String = episodes
        .lines()
        .map(|l| format!("{}\n", l.rsplit_once(',').unwrap().0))
        .collect();
    let mut out = vec![
        ("episodes.csv".to_string(), timeless.into_bytes()),
        (
            "evaluations.csv".to_string(),
            fs::read(root.join("evaluations.csv")).unwrap(),
        ),
    ];
    for f in [
        "agent/agent.safetensors",
        "agent-final/agent.safetensors",
        "saved/episode-000235/agent.safetensors",
    ] {
        out.push((f.to_string(), fs::read(root.join(f)).unwrap()));
    }
    out
}

/// A fixed sequence of kill times (a small LCG from a fixed seed): 40 to 400 ms after start.
fn kill_times(count: usize) -> Vec<Duration> {
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    (0..count)
        .map(|_| {
            x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            Duration::from_millis(40 + (x >> 33) % 360)
        })
        .collect()
}

#[test]
fn a_run_killed_at_random_moments_and_resumed_ends_as_the_uninterrupted_run() {
    let dir = tmp("kill");
    let config = config_file(&dir);
    let config = config.to_str().unwrap();
    let (straight, killed) = (dir.join("straight"), dir.join("killed"));
    let status = command(&[
        "train",
        "--config",
        config,
        "--out",
        straight.to_str().unwrap(),
    ])
    .status()
    .unwrap();
    assert!(status.success());

    let killed_arg = killed.to_str().unwrap();
    let (mut kills, mut resumed_from, mut finished) = (0, Vec::new(), false);
    // A process killed before it wrote a state made no progress: the next one gets longer (so a
    // loaded machine still sees states written between kills).
    let mut patience = 1;
    let state_time = || {
        fs::metadata(killed.join("training-state.bin"))
            .and_then(|m| m.modified())
            .ok()
    };
    for wait in kill_times(8) {
        let before = state_time();
        // The first process trains anew; later ones resume, unless no training state was
        // written before the kill (then the run starts again).
        let mut cmd = if killed.join("training-state.bin").is_file() {
            command(&["train", "--resume", killed_arg])
        } else {
            command(&["train", "--config", config, "--out", killed_arg, "--force"])
        };
        let mut child = cmd.spawn().unwrap();
        std::thread::sleep(wait * patience);
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL
            kills += 1;
        }
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        resumed_from.extend(resumed_episode(&stderr));
        if out.status.success() {
            finished = true;
            break;
        }
        patience = if state_time() == before {
            patience * 2
        } else {
            1
        };
    }
    if !finished {
        let out = command(&["train", "--resume", killed_arg])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        resumed_from.extend(resumed_episode(&stderr));
    }
    eprintln!("{kills} kills; the resumed processes started after episodes {resumed_from:?}");
    assert!(kills >= 3, "only {kills} kills landed before the run ended");
    assert!(
        resumed_from.iter().any(|&k| k > 0),
        "no process resumed from a checkpoint after episode 0: {resumed_from:?}"
    );
    let (a, b) = (results(&straight), results(&killed));
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(
            x == y,
            "{name} differs after {kills} kills, resumed from {resumed_from:?}"
        );
    }
    // The lock file stays (it is never deleted while its folder exists), free.
    assert!(
        pickplace_rl::run::RunLock::acquire(&killed).is_ok(),
        "the lock was left held"
    );
    fs::remove_dir_all(dir).unwrap();
}

/// K of the "resumed RUN from episode K" line, if the process printed one.
fn resumed_episode(stderr: &str) -> Option<u64> {
    let line = stderr.lines().find(|l| l.starts_with("resumed "))?;
    let rest = &line[line.find("from episode ")? + "from episode ".len()..];
    rest.split_whitespace().next()?.parse().ok()
}

/// Bad resumes exit with 2 and say why: not a run, no training state, a corrupt state, a
/// total not above what is done, flags that do not apply.
#[test]
fn bad_resumes_are_refused_with_a_reason() {
    let dir = tmp("bad");
    let run = dir.join("run");
    let run_arg = run.to_str().unwrap();
    let refused = |args: &[&str], expected: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_pickplace"))
            .args(args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
    };
    refused(&["train", "--resume", run_arg], "no run there");
    let status = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args([
            "train",
            "--preset",
            "fast-1obj",
            "--episodes",
            "12",
            "--out",
            run_arg,
        ])
        .args(["--quiet", "--holdout", "0"])
        .status()
        .unwrap();
    assert!(status.success());
    refused(
        &["train", "--resume", run_arg],
        "the run is complete (12 episodes",
    );
    refused(
        &["train", "--resume", run_arg, "--episodes", "12"],
        "--episodes 12 is not above the 12 episodes",
    );
    refused(
        &["train", "--resume", run_arg, "--seed", "1"],
        "cannot be used with",
    );
    refused(
        &["train", "--resume", run_arg, "--preset", "fast-1obj"],
        "cannot be used with",
    );
    let state = run.join("training-state.bin");
    let mut bytes = fs::read(&state).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 1;
    fs::write(&state, &bytes).unwrap();
    refused(
        &["train", "--resume", run_arg, "--episodes", "20"],
        "is not a valid training state",
    );
    fs::remove_file(&state).unwrap();
    refused(
        &["train", "--resume", run_arg, "--episodes", "20"],
        "has no training state",
    );
    fs::remove_dir_all(dir).unwrap();
}

/// Two processes started together on one run folder: `trials` times, either two `--resume`s of
/// one finished run (each asked to train on) or a `--resume` racing a `--force` restart.
/// Exactly one proceeds (exit 0); the other is refused by the kernel's lock, naming the holder,
/// with exit 2 — never both, never a mixed folder.
fn two_writers(trials: usize) {
    let dir = tmp("race");
    let run = dir.join("run");
    let run_s = run.to_str().unwrap().to_string();
    let make = |extra: &[&str]| {
        let mut args = vec!["train", "--preset", "lesson-1obj-dqn", "--out", &run_s];
        args.extend_from_slice(extra);
        command(&args)
    };
    for trial in 0..trials {
        let _ = fs::remove_dir_all(&run);
        assert!(make(&[]).status().unwrap().success());
        let resume = || {
            let mut c = command(&["train", "--resume", &run_s, "--episodes", "250"]);
            c.spawn().unwrap()
        };
        let racing_force = trial % 2 == 1;
        let first = resume();
        let second = if racing_force {
            make(&["--force"]).spawn().unwrap()
        } else {
            resume()
        };
        let outputs = [
            first.wait_with_output().unwrap(),
            second.wait_with_output().unwrap(),
        ];
        let codes: Vec<Option<i32>> = outputs.iter().map(|o| o.status.code()).collect();
        let refused: Vec<String> = outputs
            .iter()
            .filter(|o| o.status.code() == Some(2))
            .map(|o| String::from_utf8_lossy(&o.stderr).into_owned())
            .collect();
        assert!(
            codes.contains(&Some(0)) && refused.len() == 1,
            "trial {trial} (force: {racing_force}): {codes:?} {refused:?}"
        );
        assert!(refused[0].contains("is being written by"), "{}", refused[0]);
        // The winner's run is whole: resumed to 250 episodes, or restarted and finished.
        let summary = fs::read_to_string(run.join("summary.json")).unwrap();
        assert!(summary.contains("\"episodes\""), "{summary}");
    }
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn two_processes_never_write_one_run() {
    two_writers(4);
}

/// The campaign: 200 trials (about 5 minutes).
#[test]
#[ignore]
fn two_processes_never_write_one_run_200_trials() {
    two_writers(200);
}
